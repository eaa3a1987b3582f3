"""Model files that cannot run code: how lfdo_env saves and loads SB3 models.

A stable-baselines3 ``.zip`` keeps most of its attributes as JSON, but some (the policy
class, the spaces, the learning-rate schedule, buffers) as base64 *cloudpickle* in its
``data`` entry. ``PPO.load`` unpickles them, and unpickling runs whatever code the file's
author chose. lfdo_env therefore never lets SB3 unpickle:

- :func:`load_sb3` reads ``data`` as plain JSON itself and passes SB3 a ``custom_objects``
  entry for every pickled key, rebuilt from what we know (the algorithm's ``MlpPolicy``,
  the spaces of the env the model was trained on, constant schedules, empty buffers).
  A pickled key it does not know is refused, not loaded. The tensors (``*.pth``) are read
  by SB3 with ``torch.load(weights_only=True)``, which loads tensors and plain containers
  only.
- :func:`save_sb3` writes SB3's zip with every pickled payload removed (its ``:type:``
  label is kept for the reader), to a temporary name first and then ``os.replace``: the
  file is whole or absent, and it holds no pickle at all.

So a model file may hold weights and JSON; it cannot execute anything when loaded here.
The JSON config beside a model (``config.json`` or ``<checkpoint>.json``) is checked by
:func:`check_config` before anything is built from it.

:func:`load_policy` turns a shipped name or an ``lfdo-train`` run into a plain policy
object (observations dict -> actions dict, like
:class:`~lfdo_env.envs.policies.ReferencePolicy`) that carries its env options and
observation statistics; ``lfdo-eval`` rolls its learned policies through it. It takes the
classical controllers' names too (``reference``, ``reference-tuned``, ``consensus``, the
observer ablations), as a :class:`~lfdo_env.envs.policies.ClassicalPolicy` with the same
interface.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from collections.abc import Mapping
from pathlib import Path

from .errors import ConfigError
from .registry import policy_names

ALGOS = ("ppo", "sac")

# Keys SB3 2.x pickles, and how they are rebuilt without unpickling (see _rebuild).
_PICKLED_KEYS = ("policy_class", "observation_space", "action_space", "lr_schedule",
                 "clip_range", "_last_obs", "_last_episode_starts", "_last_original_obs",
                 "ep_info_buffer", "ep_success_buffer", "rollout_buffer_class",
                 "replay_buffer_class", "train_freq")


_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same directory and
    ``os.replace``: a reader (or a kill -9) sees the old file, the new one, or none."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the usual permissions
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def _is_pickled(value) -> bool:
    return isinstance(value, dict) and (":serialized:" in value or ":stripped:" in value)


def save_sb3(model, path) -> Path:
    """``model.save`` to ``path`` (a ``.zip``) atomically, with no pickle left in it."""
    path = Path(path)
    fd, raw = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".raw.tmp")
    os.close(fd)
    try:
        model.save(raw)
        buf = _strip(raw)
    finally:
        os.unlink(raw)
    atomic_write_bytes(path, buf)
    return path


def _strip(zip_path) -> bytes:
    """The bytes of ``zip_path`` rewritten with every pickled ``data`` entry replaced by
    ``{":type:": ..., ":stripped:": true}``."""
    import io

    out = io.BytesIO()
    with zipfile.ZipFile(zip_path) as zin, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            payload = zin.read(item.filename)
            if item.filename == "data":
                data = json.loads(payload)
                for key, value in data.items():
                    if isinstance(value, dict) and ":serialized:" in value:
                        data[key] = {":type:": value.get(":type:", "?"), ":stripped:": True}
                payload = json.dumps(data, indent=4).encode()
            zout.writestr(item, payload)
    return out.getvalue()


def pickled_keys(path) -> list[str]:
    """Keys of the zip's ``data`` that hold (or held, before stripping) a pickle."""
    data = _read_data(path)
    return [k for k, v in data.items() if _is_pickled(v)]


def has_pickles(path) -> bool:
    """True if the zip's ``data`` still carries any cloudpickle payload."""
    data = _read_data(path)
    return any(isinstance(v, dict) and ":serialized:" in v for v in data.values())


def check_zip(path) -> dict:
    """The zip's ``data`` (plain JSON, nothing unpickled), after checking that every pickled
    key is one :func:`load_sb3` rebuilds itself. Raises :class:`ConfigError` naming
    ``model`` otherwise, or for a file that is not an SB3 zip."""
    data = _read_data(path)
    unknown = sorted(k for k, v in data.items() if _is_pickled(v) and k not in _PICKLED_KEYS)
    if unknown:
        raise ConfigError(f"model: {str(path)!r} carries pickled objects {unknown} that lfdo_env "
                          "does not rebuild; refusing to unpickle them (they could run code)")
    return data


def _read_data(path) -> dict:
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise ConfigError(f"model: {str(path)!r} is not a readable SB3 zip ({type(exc).__name__}: "
                          f"{exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"model: {str(path)!r} has a malformed 'data' entry")
    return data


def _rebuild(key: str, algo: str, data: dict, spaces: tuple, args: Mapping):
    """The object SB3 would have unpickled for ``key``, built from trusted code."""
    from stable_baselines3.common.utils import FloatSchedule

    if key == "policy_class":
        from stable_baselines3 import PPO, SAC

        return (PPO if algo == "ppo" else SAC).policy_aliases["MlpPolicy"]
    if key == "observation_space":
        return spaces[0]
    if key == "action_space":
        return spaces[1]
    if key == "lr_schedule":
        lr = data.get("learning_rate", args.get("learning_rate", 3e-4))
        if isinstance(lr, bool) or not isinstance(lr, (int, float)):
            raise ConfigError("model: learning_rate is not a number; only constant learning "
                              "rates load safely")
        return FloatSchedule(float(lr))
    if key == "clip_range":
        return FloatSchedule(float(args.get("clip_range", 0.2)))
    if key in ("_last_obs", "_last_episode_starts", "_last_original_obs", "ep_info_buffer",
               "ep_success_buffer"):
        return None  # rebuilt by SB3 at the next learn()
    if key == "rollout_buffer_class":
        from stable_baselines3.common.buffers import RolloutBuffer

        return RolloutBuffer
    if key == "replay_buffer_class":
        from stable_baselines3.common.buffers import ReplayBuffer

        return ReplayBuffer
    if key == "train_freq":
        from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

        return TrainFreq(int(args.get("train_freq", 1)), TrainFrequencyUnit.STEP)
    raise KeyError(key)


def load_sb3(path, config: Mapping, env=None, device: str = "cpu", **kwargs):
    """Load the SB3 model at ``path`` without unpickling anything from the file.

    ``config`` is the model's checked config (:func:`check_config`); its ``algo``, its
    ``args`` and the spaces of its ``env_kwargs`` rebuild the pickled attributes. ``env``
    and ``kwargs`` go to ``PPO.load`` / ``SAC.load``. Raises :class:`ConfigError` naming
    ``model`` for a zip that carries a pickle lfdo_env does not know, or cannot be loaded.
    """
    from stable_baselines3 import PPO, SAC

    path = Path(path)
    algo = config["algo"]
    data = check_zip(path)
    spaces = config_spaces(config)
    args = config.get("args") or {}
    custom = {k: _rebuild(k, algo, data, spaces, args) for k, v in data.items() if _is_pickled(v)}
    cls = PPO if algo == "ppo" else SAC
    try:
        return cls.load(path, env=env, device=device, custom_objects=custom, **kwargs)
    except Exception as exc:  # SB3 and torch raise many kinds for a bad file
        raise ConfigError(f"model: could not load {str(path)!r}: {type(exc).__name__}: "
                          f"{str(exc).splitlines()[0] if str(exc) else ''}") from None


def config_spaces(config: Mapping) -> tuple:
    """(observation_space, action_space) of one follower in the config's training env."""
    from .envs import make_env

    env = make_env(**dict(config["env_kwargs"]))
    agent = env.possible_agents[0]
    return env.observation_space(agent), env.action_space(agent)


def _finite_list(name: str, value, length: int, nonneg: bool = False) -> None:
    import math

    if not isinstance(value, list) or len(value) != length or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
            and (not nonneg or x >= 0) for x in value):
        raise ConfigError(f"{name}: expected a list of {length} finite"
                          f"{' non-negative' if nonneg else ''} numbers")


def _positive(name: str, value) -> None:
    import math

    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or value <= 0:
        raise ConfigError(f"{name}: expected a positive finite number, got {value!r}")


def check_stats(name: str, stats, length: int, with_clip: bool) -> None:
    """Running mean/var statistics as lfdo-train saves them (``obs_norm``, ``ret_norm``)."""
    if stats is None:
        return
    if not isinstance(stats, Mapping):
        raise ConfigError(f"{name}: expected a mapping or null, got {type(stats).__name__}")
    need = ("mean", "var", "count") + (("clip", "eps") if with_clip else ())
    missing = [k for k in need if k not in stats]
    if missing:
        raise ConfigError(f"{name}: missing field {missing[0]!r}")
    _finite_list(f"{name}.mean", stats["mean"], length)
    _finite_list(f"{name}.var", stats["var"], length, nonneg=True)
    _positive(f"{name}.count", stats["count"])
    if with_clip:
        _positive(f"{name}.clip", stats["clip"])
        _positive(f"{name}.eps", stats["eps"])


def check_config(config, where: str = "config") -> dict:
    """Check a model's JSON config (as lfdo-train writes it); returns it.

    Every problem is a :class:`ConfigError` whose message starts with ``where`` and names
    the field. The env options are checked by building the env they describe.
    """
    try:
        if not isinstance(config, Mapping):
            raise ConfigError(f"expected a JSON object, got {type(config).__name__}")
        algo = config.get("algo")
        if algo not in ALGOS:
            raise ConfigError(f"algo: expected one of {list(ALGOS)}, got {algo!r}")
        kw = config.get("env_kwargs")
        if not isinstance(kw, Mapping):
            raise ConfigError(f"env_kwargs: expected a mapping of make_env options, got "
                              f"{type(kw).__name__}")
        args = config.get("args", {})
        if not isinstance(args, Mapping):
            raise ConfigError(f"args: expected a mapping, got {type(args).__name__}")
        try:
            obs_space, _ = config_spaces(config)
        except (ValueError, TypeError, KeyError) as exc:
            raise ConfigError(f"env_kwargs: {exc}") from None
        od = int(obs_space.shape[0])
        if "obs_dim" in config and config["obs_dim"] != od:
            raise ConfigError(f"obs_dim: {config['obs_dim']!r} does not match the env's {od}")
        layout = config.get("obs_layout")
        if layout is not None and layout != config_layout(config):
            raise ConfigError(f"obs_layout: {layout!r} is not the layout this config's "
                              f"env_kwargs build with this lfdo_env ({config_layout(config)!r}); "
                              "the model was trained on observations this version does not "
                              "produce")
        check_stats("obs_norm", config.get("obs_norm"), od, with_clip=True)
        check_stats("ret_norm", config.get("ret_norm"), 1, with_clip=False)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return dict(config)


def config_layout(config: Mapping, version: int | None = None) -> str:
    """The observation layout a config's env options give (``version``: the layout version;
    default today's), :func:`lfdo_env.envs.observation.obs_layout`."""
    from .envs.observation import OBS_LAYOUT_VERSION, obs_layout

    kw = config["env_kwargs"]
    return obs_layout(int(kw.get("order", 2)), int(kw.get("dim", 1)),
                      bool(kw.get("obs_specs", False)),
                      OBS_LAYOUT_VERSION if version is None else version)


def policy_layout(config: Mapping) -> str:
    """The observation layout a model was trained on: its config's ``obs_layout``, or for
    configs written before layouts were recorded, layout version 1 (the only one then)."""
    layout = config.get("obs_layout")
    return layout if isinstance(layout, str) else config_layout(config, version=1)


def read_config(path) -> dict:
    """Read and check the JSON config at ``path``."""
    path = Path(path)
    try:
        config = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"model: config {str(path)!r} is unreadable or not JSON "
                          f"({type(exc).__name__}: {exc})") from None
    return check_config(config, where=f"model: config {str(path)!r}")


def config_path(model_path) -> Path:
    """The config beside a model: ``config.json`` for ``model.zip``, else ``<stem>.json``."""
    p = Path(model_path)
    return p.with_name("config.json") if p.name == "model.zip" else p.with_suffix(".json")


# -- policies ---------------------------------------------------------------------------------
SHIPPED = {name: name for name in policy_names(("learned",))}
"""Learned policies shipped with the package (the ``learned`` entries of the policy
registry, :mod:`lfdo_env.registry`): name -> file stem in ``lfdo_env.baselines``'
``models/``. The model for order k and training seed s is ``<stem>-order<k>-seed<s>.zip``
(its ``.json`` beside it); every shipped training seed is evaluated by ``lfdo-eval``."""

SCENARIO_KEYS = ("scenario", "family", "order", "dim", "duration")
"""``env_kwargs`` entries that describe the training scenarios, not the policy's interface."""


def models_dir() -> Path:
    """Folder of the shipped models."""
    from . import baselines

    return Path(baselines.__file__).resolve().parent / "models"


def shipped_models(name: str, order: int) -> dict:
    """``{train_seed: zip path}`` of a shipped policy for ``order``, in increasing seed
    order (files ``<stem>-order<order>-seed<s>.zip``; other names are ignored)."""
    import re

    stem = SHIPPED[name]
    pat = re.compile(rf"{re.escape(stem)}-order{int(order)}-seed(\d+)\.zip")
    found = {}
    for z in models_dir().glob(f"{stem}-order{order}-seed*.zip"):
        m = pat.fullmatch(z.name)
        if m:
            found[int(m.group(1))] = z
    return dict(sorted(found.items()))


def default_seed(name: str, order: int) -> int | None:
    """The training seed :func:`load_policy` picks when none is given: 0 if shipped, else
    the lowest shipped seed (None when the policy has no model for ``order``)."""
    found = shipped_models(name, order)
    if not found:
        return None
    return 0 if 0 in found else min(found)


def resolve_model(name_or_path, order: int = 2, train_seed: int | None = None) -> Path:
    """The model zip of a shipped name (for ``order`` and ``train_seed``; None: seed 0, or
    the lowest shipped seed), an ``lfdo-train`` run directory (its ``model.zip``) or a zip
    path. Raises :class:`ConfigError`."""
    if isinstance(name_or_path, str) and name_or_path in SHIPPED:
        found = shipped_models(name_or_path, order)
        if not found:
            raise ConfigError(f"order: no shipped {name_or_path!r} model for order {order}")
        if train_seed is None:
            return found[default_seed(name_or_path, order)]
        if isinstance(train_seed, bool) or not isinstance(train_seed, int) \
                or train_seed not in found:
            raise ConfigError(f"train_seed: no shipped {name_or_path!r} model for order {order} "
                              f"and train_seed {train_seed!r} (shipped seeds: {list(found)})")
        return found[train_seed]
    from .envs.policies import CLASSICAL

    path = Path(name_or_path)
    if isinstance(name_or_path, str) and name_or_path in CLASSICAL and not path.exists():
        raise ConfigError(f"model: {name_or_path!r} is a classical controller, with no model "
                          f"file; load_policy({name_or_path!r}) runs it")
    if path.is_dir():
        path = path / "model.zip"
    if not path.is_file():
        raise ConfigError(f"model: no model file at {str(path)!r}, and {str(name_or_path)!r} is "
                          f"not a policy name; expected one of {policy_names()} or an "
                          "lfdo-train run directory or model .zip")
    return path




class LearnedPolicy:
    """A trained follower policy as a plain callable: ``policy(obs) -> actions``.

    ``obs`` is a dict agent -> observation (as :class:`~lfdo_env.envs.parallel.
    LeaderFollowerParallelEnv` returns it; the result is a dict agent -> action) or an
    array ``(..., obs_dim)`` (the result is an array of actions). The saved observation
    statistics are applied first; actions are deterministic. ``env_options`` are the
    :func:`lfdo_env.make_env` options the policy was trained with (control mode, residual
    scale, reward weights); :meth:`make_env` builds an env with them.

    ``threads``: torch CPU threads while the policy acts (1 is fastest for these small
    networks and keeps a many-core machine from oversubscribing; None leaves torch's
    setting alone). The process-wide setting is restored after each call.
    """

    def __init__(self, model, config: dict, path, threads: int | None = 1):
        self.model, self.config, self.path = model, config, Path(path)
        self.threads = threads
        kw = config["env_kwargs"]
        self.env_options = {k: v for k, v in kw.items() if k not in SCENARIO_KEYS}
        self.order, self.dim = int(kw.get("order", 2)), int(kw.get("dim", 1))
        self.obs_dim = int(model.observation_space.shape[0])
        self.obs_layout = policy_layout(config)
        """The observation layout the policy was trained on (:func:`policy_layout`)."""
        norm = config.get("obs_norm")
        if norm:
            import numpy as np

            self._mean = np.asarray(norm["mean"])
            self._std = np.sqrt(np.asarray(norm["var"]) + norm["eps"])
            self._clip = float(norm["clip"])
        else:
            self._mean = None

    def normalize(self, obs):
        """The saved observation normalisation (identity if the model had none)."""
        import numpy as np

        obs = np.asarray(obs, dtype=np.float64)
        if self._mean is None:
            return obs.astype(np.float32)
        return np.clip((obs - self._mean) / self._std, -self._clip, self._clip).astype(np.float32)

    @property
    def obs_specs(self) -> bool:
        """Whether the policy reads the obs-specs entries (``make_env(obs_specs=True)``)."""
        return bool(self.env_options.get("obs_specs", False))

    def _layout_error(self, shape) -> str:
        from .envs.policies import describe_layout

        got = shape[-1] if len(shape) else None
        mine = f"order {self.order}, dim {self.dim}, obs_specs={self.obs_specs}"
        return (f"obs: expected observations of length {self.obs_dim} (the layout this policy "
                f"was trained on: {mine}), got shape {tuple(shape)} ({describe_layout(got)}); "
                f"build the env with policy.make_env(scenario, ...), which applies the "
                f"policy's env options {self.env_options}, or pass obs_specs={self.obs_specs} "
                f"to lfdo_env.make_env with a scenario of order {self.order}, dim {self.dim}")

    def check_env(self, env):
        """``env`` if its observations have this policy's layout, else a ConfigError that
        names both layouts and how to get the right env."""
        got = getattr(env, "obs_layout", None)
        if got != self.obs_layout:
            raise ConfigError(f"env: produces observation layout {got!r}, but this policy "
                              f"was trained on {self.obs_layout!r}; build the env with "
                              f"policy.make_env(scenario, ...), which applies the policy's "
                              f"env options {self.env_options} (obs_specs="
                              f"{self.obs_specs}, a scenario of order {self.order}, dim "
                              f"{self.dim})")
        return env

    def act(self, obs):
        import numpy as np

        as_dict = isinstance(obs, Mapping)
        arr = np.stack([np.asarray(obs[a]) for a in obs]) if as_dict else np.asarray(obs)
        if arr.shape[-1:] != (self.obs_dim,):
            raise ConfigError(self._layout_error(arr.shape))
        if self.threads:
            import torch

            before = torch.get_num_threads()
            torch.set_num_threads(self.threads)
        try:
            act, _ = self.model.predict(self.normalize(arr), deterministic=True)
        finally:
            if self.threads:
                torch.set_num_threads(before)
        return dict(zip(obs, act, strict=False)) if as_dict else act

    __call__ = act

    def make_env(self, scenario="paper", **options):
        """:func:`lfdo_env.make_env` with the policy's env options (``options`` win)."""
        from .envs import make_env

        env = make_env(scenario, **{**self.env_options, **options})
        if (env.order, env.dim) != (self.order, self.dim):
            raise ConfigError(f"scenario: has order {env.order}, dim {env.dim}; the policy "
                              f"was trained for order {self.order}, dim {self.dim}")
        return self.check_env(env)

    def __repr__(self) -> str:
        return (f"LearnedPolicy({str(self.path)!r}, algo={self.config['algo']!r}, "
                f"order={self.order}, dim={self.dim}, {self.env_options})")


def tuned_path() -> Path:
    """The shipped gains of ``reference-tuned``: ``models/reference-tuned.json`` of
    ``lfdo_env.baselines`` (``lfdo-sweep --classical --json PATH`` writes such a file)."""
    return models_dir() / "reference-tuned.json"


def load_classical(name: str, tuned=None):
    """The :class:`~lfdo_env.envs.policies.ClassicalPolicy` ``name`` (one of
    :data:`~lfdo_env.envs.policies.CLASSICAL`); ``reference-tuned`` reads its gains from
    ``tuned`` (default :func:`tuned_path`), checked as ``lfdo-eval`` checks them."""
    from .envs.policies import TUNED, ClassicalPolicy

    if name != TUNED:
        if tuned is not None:
            raise ConfigError(f"tuned: only {TUNED!r} reads tuned gains, not {name!r}")
        return ClassicalPolicy(name)
    from .baselines.evaluate import read_tuned  # the file's one reader, shared with lfdo-eval

    path = Path(tuned_path() if tuned is None else tuned)
    if not path.is_file():
        raise ConfigError(f"tuned: no tuned gains at {str(path)!r} (lfdo-sweep --classical "
                          "--json PATH writes them)")
    gains = {o: {g: v[g] for g in ("k", "l", "tau")} for o, v in read_tuned(path).items()}
    return ClassicalPolicy(TUNED, gains, path)


def _registered(name_or_path):
    """The registry entry of a name (None for anything else, e.g. a path)."""
    from .registry import list_policies

    if not isinstance(name_or_path, str):
        return None
    return next((p for p in list_policies() if p.name == name_or_path), None)


def load_policy(name_or_path="residual-ppo", order: int = 2, train_seed: int | None = None,
                threads: int | None = 1, tuned=None, env=None):
    """A policy by name, or an ``lfdo-train`` run (its directory, ``model.zip`` or a
    checkpoint ``.zip``), as a plain ``policy(obs) -> actions`` object with
    ``env_options`` and ``make_env(scenario, **options)``.

    Names (:func:`policy_names`):

    - the classical controllers ``"reference"`` (the paper's), ``"reference-tuned"`` (the
      same at the gains of ``tuned``, default the shipped ``reference-tuned.json``: k, l,
      tau per order, applied to whatever scenario the policy runs on, as ``lfdo-eval``
      does), ``"consensus"`` and the observer ablations ``"no-u0-observer"``,
      ``"no-f0-observer"``, ``"no-fi-observer"``: a
      :class:`~lfdo_env.envs.policies.ClassicalPolicy`, for any scenario (``order`` is
      not used; ``train_seed`` must be None);
    - the shipped learned policies ``"residual-ppo"``, ``"residual-ppo-robust"``,
      ``"residual-ppo-distilled"`` (for ``order`` and ``train_seed``; None: seed 0, or
      the lowest shipped), and paths: a :class:`LearnedPolicy`, loaded without
      unpickling anything (:func:`load_sb3`).

    - a policy added with :func:`lfdo_env.register_policy`: what its loader returns for
      ``order`` and ``train_seed``.

    ``env``: refuse, before anything runs, an env whose observation layout is not the
    one the learned policy was trained on (:meth:`LearnedPolicy.check_env`).

    Every name is an entry of the policy registry (:mod:`lfdo_env.registry`). Anything
    else is a :class:`ConfigError` listing the names.

    >>> policy = load_policy("residual-ppo", order=2)          # doctest: +SKIP
    >>> env = policy.make_env("paper", graph="star")           # doctest: +SKIP
    >>> obs, _ = env.reset(seed=0); actions = policy(obs)      # doctest: +SKIP
    >>> tuned = load_policy("reference-tuned")                 # doctest: +SKIP
    >>> env = tuned.make_env("paper", n_followers=8, graph="ring", dim=2)  # doctest: +SKIP
    """
    from .envs.policies import CLASSICAL

    entry = _registered(name_or_path)
    if entry is not None and entry.kind == "user":
        if tuned is not None:
            raise ConfigError(f"tuned: only 'reference-tuned' reads tuned gains, not "
                              f"{name_or_path!r}")
        return entry.load(order, train_seed)
    if isinstance(name_or_path, str) and name_or_path in CLASSICAL:
        if train_seed is not None:
            raise ConfigError(f"train_seed: {name_or_path!r} is a classical controller with no "
                              f"training seeds; got {train_seed!r}")
        return load_classical(name_or_path, tuned)
    if tuned is not None:
        raise ConfigError(f"tuned: only 'reference-tuned' reads tuned gains, not "
                          f"{str(name_or_path)!r}")
    if order not in (1, 2) or isinstance(order, bool):
        raise ConfigError(f"order: expected 1 or 2, got {order!r}")
    path = resolve_model(name_or_path, order, train_seed)
    cfg = config_path(path)
    if not cfg.is_file():
        raise ConfigError(f"model: no config beside {str(path)!r} (expected {str(cfg)!r}, "
                          "written by lfdo-train)")
    config = read_config(cfg)
    policy = LearnedPolicy(load_sb3(path, config), config, path, threads=threads)
    if env is not None:
        policy.check_env(env)
    return policy


__all__ = ["LearnedPolicy", "load_policy", "load_classical", "policy_names", "tuned_path",
           "resolve_model", "shipped_models", "default_seed", "SHIPPED",
           "atomic_write_bytes", "atomic_write_text", "save_sb3", "load_sb3", "check_zip",
           "has_pickles", "pickled_keys", "check_config", "check_stats", "read_config",
           "config_path", "config_layout", "policy_layout", "config_spaces"]
