"""Model files that cannot run code: how lfdo_env saves and loads SB3 models.

A stable-baselines3 ``.zip`` keeps most of its attributes as JSON, but some (the policy
class, the spaces, the learning-rate schedule, buffers) as base64 *cloudpickle* in its
``data`` entry. ``PPO.load`` unpickles them, and unpickling runs whatever code the file's
author chose. lfdo_env therefore never lets SB3 unpickle:

- :func:`load_sb3` reads ``data`` as plain JSON itself and passes SB3 a ``custom_objects``
  entry for every key: each pickled one rebuilt from what we know (the algorithm's
  ``MlpPolicy``, the spaces of the env the model was trained on, constant schedules,
  empty buffers), each other one its checked JSON value. A pickled key it does not know
  is refused, not loaded. The tensors (``*.pth``) are read
  by SB3 with ``torch.load(weights_only=True)``, which loads tensors and plain containers
  only.
- :func:`save_sb3` writes SB3's zip with every pickled payload removed (its ``:type:``
  label is kept for the reader), to a temporary name first and then ``os.replace``: the
  file is whole or absent, and it holds no pickle at all.

So a model file may hold weights and JSON; it cannot execute anything when loaded here.
Nor can its JSON make SB3 import anything (SB3 hands ``data["env"]``, a plain string, to
``gym.make``, which imports the module named before ``:``): :func:`check_zip` type-checks
every key of ``data`` against :data:`DATA_KEYS` (an unknown key, or ``env``, is refused)
and :func:`load_sb3` gives SB3 an in-memory copy of the checked entries whose every
``data`` key is replaced through ``custom_objects`` by the checked value. The file is read
within caps, before any tensor is allocated: :data:`MAX_ENTRY_BYTES` per entry,
:data:`MAX_ZIP_BYTES` in all, :data:`MAX_PARAMS` network parameters, :data:`MAX_BUFFER`
buffer transitions.

The JSON config beside a model (``config.json`` or ``<checkpoint>.json``) is checked by
:func:`check_config` before anything is built from it. Its ``env_kwargs`` may set only the
policy's interface (:data:`POLICY_KEYS`: control mode, action scale, observation options),
which is what :class:`LearnedPolicy` applies to an env; the training options
(:data:`TRAINING_KEYS`: scenario, family, order, dim, duration, reward weights) are kept as
metadata and never applied to an evaluation env; anything else (a scenario field such as
``leader_disturbance``, ``x_init``, ``k`` or ``graph``) is refused: the scenario, its
signals, graph and initial conditions come from the evaluation alone.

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
import re
import tempfile
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path

from .envs.options import POLICY, TRAINING, option_names
from .errors import ConfigError
from .registry import policy_names
from .shipped import models_dir, read_tuned
from .shipped import reference_tuned_path as tuned_path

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


# -- caps on what a model file may make us read or allocate ----------------------------------
MAX_CONFIG_BYTES = 1 << 20
"""A model's JSON config: lfdo-train writes ~3 KB (obs_norm holds one number per input)."""
MAX_DATA_BYTES = 1 << 20
"""The zip's ``data`` entry (JSON): SB3 writes ~2 KB for these models."""
MAX_ENTRY_BYTES = 64 << 20
"""Any other entry of the zip, uncompressed: a ``.pth`` of :data:`MAX_PARAMS` float32
parameters is 20 MB, its Adam state 40 MB. A bigger entry (a zip bomb) is refused while
it is read, whatever size its header claims."""
MAX_ZIP_BYTES = 160 << 20
"""The zip file on disk, and all its entries uncompressed together."""
MAX_ENTRIES = 16
"""Entries in the zip (SB3 writes 6 for PPO, 8 for SAC)."""
MAX_PARAMS = 5_000_000
"""Network parameters the zip's ``policy_kwargs`` may describe, counted from ``net_arch``
before any tensor is allocated (the shipped 64x64 networks have ~11,000; ``net_arch``
[6000, 6000] would be 72 million, over a minute and a gigabyte to build)."""
MAX_BUFFER = 10_000_000
"""Transitions in the buffers SB3 allocates on load (PPO ``n_steps * n_envs``, SAC
``buffer_size``)."""
MAX_JSON_DEPTH = 32
"""Nesting of any JSON value this module reads (lfdo-train's configs nest 3 deep)."""

_TEXT_ENTRIES = ("_stable_baselines3_version", "system_info.txt")
_PTH_ENTRIES = {"ppo": ("policy.pth", "policy.optimizer.pth", "pytorch_variables.pth"),
                "sac": ("policy.pth", "actor.optimizer.pth", "critic.optimizer.pth",
                        "ent_coef_optimizer.pth", "pytorch_variables.pth")}
_TORCH_VARIABLES = {"ppo": (), "sac": ("log_ent_coef",)}


def _json_depth_ok(value, limit: int = MAX_JSON_DEPTH) -> bool:
    stack = [(value, 0)]
    while stack:
        v, d = stack.pop()
        if d > limit:
            return False
        if isinstance(v, dict):
            stack.extend((x, d + 1) for x in v.values())
        elif isinstance(v, list):
            stack.extend((x, d + 1) for x in v)
    return True


def _loads(text, what: str):
    """``json.loads`` whose every failure (bad JSON, nesting deep enough to exhaust the
    recursion limit, or deeper than :data:`MAX_JSON_DEPTH`) is a one-line ConfigError."""
    try:
        value = json.loads(text)
    except RecursionError:
        raise ConfigError(f"{what} nests JSON too deeply (at most {MAX_JSON_DEPTH} levels)") \
            from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{what} is not JSON ({type(exc).__name__}: "
                          f"{str(exc).splitlines()[0] if str(exc) else ''})") from None
    if not _json_depth_ok(value):
        raise ConfigError(f"{what} nests JSON too deeply (at most {MAX_JSON_DEPTH} levels)")
    return value


def _read_entries(path, algo: str | None = None) -> dict:
    """``{name: bytes}`` of the zip at ``path``, read within the caps: at most
    :data:`MAX_ENTRIES` entries, each at most its cap however much its header claims,
    :data:`MAX_ZIP_BYTES` in all; only the entries SB3 writes (for ``algo``, or either).
    Raises ConfigError naming ``model`` and the entry."""
    where = f"model: {str(path)!r}"
    known = set(_TEXT_ENTRIES) | {"data"} | set(
        _PTH_ENTRIES[algo] if algo in _PTH_ENTRIES else sum(_PTH_ENTRIES.values(), ()))
    try:
        size = os.path.getsize(path)
        if size > MAX_ZIP_BYTES:
            raise ConfigError(f"{where} is {size} bytes, over the cap of {MAX_ZIP_BYTES}")
        out, total = {}, 0
        with zipfile.ZipFile(path) as z:
            infos = z.infolist()
            if len(infos) > MAX_ENTRIES:
                raise ConfigError(f"{where} has {len(infos)} entries, over the cap of "
                                  f"{MAX_ENTRIES}")
            for info in infos:
                name = info.filename
                if name not in known:
                    raise ConfigError(f"{where}: entry {name!r} is not one SB3 writes for "
                                      f"{algo or 'ppo/sac'} ({sorted(known)})")
                if name in out:
                    raise ConfigError(f"{where}: entry {name!r} appears twice")
                cap = MAX_DATA_BYTES if name == "data" else \
                    (1 << 16) if name in _TEXT_ENTRIES else MAX_ENTRY_BYTES
                with z.open(info) as fh:
                    payload = fh.read(cap + 1)
                if len(payload) > cap:
                    raise ConfigError(f"{where}: entry {name!r} is over its cap of {cap} "
                                      "bytes uncompressed")
                total += len(payload)
                if total > MAX_ZIP_BYTES:
                    raise ConfigError(f"{where}: entries over {MAX_ZIP_BYTES} bytes in all")
                out[name] = payload
    except ConfigError:
        raise
    except (OSError, ValueError, EOFError, NotImplementedError, RuntimeError,
            zipfile.BadZipFile, zlib.error) as exc:
        raise ConfigError(f"{where} is not a readable SB3 zip ({type(exc).__name__}: "
                          f"{str(exc).splitlines()[0] if str(exc) else ''})") from None
    if "data" not in out:
        raise ConfigError(f"{where} is not a readable SB3 zip (no 'data' entry)")
    for name, payload in out.items():
        if name.endswith(".pth"):
            _check_pth(where, name, payload)
    return out


def _check_pth(where: str, name: str, payload: bytes) -> None:
    """A ``.pth`` entry must be torch's zip format with stored (uncompressed) records
    that add up to its own size: torch then allocates no more than the entry holds (the
    legacy format and compressed records allocate what they declare)."""
    import io

    try:
        with zipfile.ZipFile(io.BytesIO(payload)) as inner:
            infos = inner.infolist()
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise ConfigError(f"{where}: entry {name!r} is not a torch zip file "
                          f"({type(exc).__name__})") from None
    if len(infos) > 10_000 or any(i.compress_type != zipfile.ZIP_STORED for i in infos) \
            or sum(i.file_size for i in infos) > len(payload):
        raise ConfigError(f"{where}: entry {name!r} holds compressed or oversized records")


def _read_data(path) -> dict:
    data = _loads(_read_entries(path)["data"],
                  f"model: {str(path)!r} is not a readable SB3 zip: entry 'data'")
    if not isinstance(data, dict):
        raise ConfigError(f"model: {str(path)!r} has a malformed 'data' entry")
    return data


# -- the keys of the zip's data, and what each may hold ------------------------------------
def _is_num(v) -> bool:
    """A finite JSON number (not a bool; an int too big for a float is not one)."""
    import math

    if not isinstance(v, (int, float)) or isinstance(v, bool):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def _is_int(v, low=0, high=None) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= low and \
        (high is None or v <= high)


def _unit(v) -> bool:
    return _is_num(v) and 0 <= v <= 1


def _rebuilt(v) -> bool:  # a pickled (or stripped) value lfdo_env rebuilds itself
    return _is_pickled(v)


def _rebuilt_or_null(v) -> bool:
    return v is None or _is_pickled(v)


def _empty(v) -> bool:
    return v == {} or v is None


_COMMON = {
    "policy_class": _rebuilt, "observation_space": _rebuilt, "action_space": _rebuilt,
    "lr_schedule": _rebuilt,
    "verbose": lambda v: _is_int(v, 0, 2), "policy_kwargs": lambda v: isinstance(v, dict),
    "num_timesteps": _is_int, "_total_timesteps": _is_int, "_num_timesteps_at_start": _is_int,
    "_episode_num": _is_int, "_n_updates": _is_int,
    "seed": lambda v: v is None or _is_int(v, 0, 2**32 - 1),  # SB3 seeds numpy with it
    "action_noise": lambda v: v is None, "start_time": _is_num,
    "learning_rate": lambda v: _is_num(v) and v >= 0,
    "tensorboard_log": lambda v: v is None or isinstance(v, str),
    "_last_obs": _rebuilt_or_null, "_last_episode_starts": _rebuilt_or_null,
    "_last_original_obs": _rebuilt_or_null, "ep_info_buffer": _rebuilt_or_null,
    "ep_success_buffer": _rebuilt_or_null,
    "use_sde": lambda v: isinstance(v, bool), "sde_sample_freq": lambda v: _is_int(v, -1),
    "_current_progress_remaining": _is_num,
    "_stats_window_size": lambda v: _is_int(v, 1, 1_000_000),
    "n_envs": lambda v: _is_int(v, 1, MAX_BUFFER), "gamma": _unit,
    "batch_size": lambda v: _is_int(v, 1, MAX_BUFFER),
}
DATA_KEYS = {
    "ppo": {**_COMMON,
            "n_steps": lambda v: _is_int(v, 1, MAX_BUFFER), "gae_lambda": _unit,
            "ent_coef": _is_num, "vf_coef": _is_num,
            "max_grad_norm": lambda v: _is_num(v) and v > 0,
            "rollout_buffer_class": _rebuilt, "rollout_buffer_kwargs": _empty,
            "n_epochs": lambda v: _is_int(v, 1, 10_000), "clip_range": _rebuilt,
            "clip_range_vf": lambda v: v is None or (_is_num(v) and v > 0),
            "normalize_advantage": lambda v: isinstance(v, bool),
            "target_kl": lambda v: v is None or (_is_num(v) and v > 0)},
    "sac": {**_COMMON,
            "buffer_size": lambda v: _is_int(v, 1, MAX_BUFFER),
            "learning_starts": _is_int, "tau": _unit,
            "gradient_steps": lambda v: _is_int(v, -1, 10_000),
            "optimize_memory_usage": lambda v: v is False,
            "replay_buffer_class": _rebuilt, "replay_buffer_kwargs": _empty,
            "n_steps": lambda v: _is_int(v, 1, 1000), "train_freq": _rebuilt,
            "use_sde_at_warmup": lambda v: isinstance(v, bool),
            "target_entropy": lambda v: v == "auto" or _is_num(v),
            "ent_coef": lambda v: (_is_num(v) and v > 0) or (
                isinstance(v, str) and _AUTO.fullmatch(v) is not None),
            "target_update_interval": lambda v: _is_int(v, 1, 10**9),
            "batch_norm_stats": lambda v: v == [], "batch_norm_stats_target": lambda v: v == []},
}
"""The keys of an SB3 zip's ``data`` that :func:`load_sb3` accepts, per algorithm, each with
the test its JSON value must pass. Any other key (``env``, which SB3 would hand to
``gym.make``, included) is refused. The ``policy_kwargs`` SB3 turns into a network are
checked by :func:`_check_policy_kwargs`."""

_POLICY_KWARGS = {"ppo": ("net_arch", "log_std_init", "ortho_init", "use_sde"),
                  "sac": ("net_arch", "log_std_init", "use_sde", "n_critics")}


_AUTO = re.compile(r"auto(_\d+(\.\d*)?(e-?\d+)?)?")


def _widths(v) -> bool:
    return isinstance(v, list) and len(v) <= 16 and all(_is_int(x, 1, 1 << 20) for x in v)


def _check_policy_kwargs(kw: dict, algo: str, obs_dim: int, act_dim: int) -> int:
    """The parameter count of the network ``kw`` describes (checked: known keys with plain
    values only); ConfigError naming ``policy_kwargs`` and the key otherwise."""
    bad = sorted(set(kw) - set(_POLICY_KWARGS[algo]))
    if bad:
        raise ConfigError(f"policy_kwargs.{bad[0]}: not an option lfdo_env loads for {algo} "
                          f"(it accepts {list(_POLICY_KWARGS[algo])})")
    if "log_std_init" in kw and not _is_num(kw["log_std_init"]):
        raise ConfigError("policy_kwargs.log_std_init: expected a finite number")
    for flag in ("ortho_init", "use_sde"):
        if flag in kw and not isinstance(kw[flag], bool):
            raise ConfigError(f"policy_kwargs.{flag}: expected true or false")
    n_critics = kw.get("n_critics", 2)
    if not _is_int(n_critics, 1, 16):
        raise ConfigError("policy_kwargs.n_critics: expected an integer in [1, 16]")
    arch = kw.get("net_arch", [64, 64] if algo == "ppo" else [256, 256])
    second = "vf" if algo == "ppo" else "qf"
    if isinstance(arch, dict) and set(arch) <= {"pi", second} and all(
            _widths(v) for v in arch.values()):
        pi, other = arch.get("pi", []), arch.get(second, [])
    elif _widths(arch):
        pi = other = arch
    else:
        raise ConfigError(f"policy_kwargs.net_arch: expected a list of layer widths or "
                          f"{{'pi': [...], '{second}': [...]}}, got {arch!r}"[:300])

    def mlp(n_in, widths, n_out):
        total, last = 0, n_in
        for w in list(widths) + [n_out]:
            total += last * w + w
            last = w
        return total

    if algo == "ppo":
        n = mlp(obs_dim, pi, act_dim) + act_dim + mlp(obs_dim, other, 1)
    else:  # actor (mean and log std heads) + critics and their targets
        n = mlp(obs_dim, pi, 2 * act_dim) + 2 * n_critics * mlp(obs_dim + act_dim, other, 1)
    if n > MAX_PARAMS:
        raise ConfigError(f"policy_kwargs.net_arch: {arch!r} has {n} parameters, over the "
                          f"cap of {MAX_PARAMS}")
    return n


def check_zip(path, config: Mapping | None = None, entries: dict | None = None) -> dict:
    """The zip's ``data`` (plain JSON, nothing unpickled), checked: the zip within the caps
    (:data:`MAX_ZIP_BYTES`, :data:`MAX_ENTRY_BYTES`), every key of ``data`` one of
    :data:`DATA_KEYS` with a value of its type, every pickled key one :func:`load_sb3`
    rebuilds itself. With the model's checked ``config``: the keys of its ``algo``, and the
    network and buffers it describes within :data:`MAX_PARAMS` and :data:`MAX_BUFFER`,
    all before any tensor is allocated. Raises :class:`ConfigError` naming ``model`` and
    the key."""
    algo = config["algo"] if config is not None else None
    if entries is None:
        entries = _read_entries(path, algo)
    where = f"model: {str(path)!r}"
    data = _loads(entries["data"], f"{where} is not a readable SB3 zip: entry 'data'")
    if not isinstance(data, dict):
        raise ConfigError(f"{where} has a malformed 'data' entry")
    unknown = sorted(k for k, v in data.items() if _is_pickled(v) and k not in _PICKLED_KEYS)
    if unknown:
        raise ConfigError(f"{where} carries pickled objects {unknown} that lfdo_env "
                          "does not rebuild; refusing to unpickle them (they could run code)")
    allowed = DATA_KEYS[algo] if algo else {**DATA_KEYS["sac"], **DATA_KEYS["ppo"]}
    for key, value in data.items():
        if key not in allowed:
            why = (" (SB3 would pass it to gym.make, which imports the module it names)"
                   if key == "env" else "")
            raise ConfigError(f"{where}: data key {key!r} is not one lfdo_env loads for "
                              f"{algo or 'ppo/sac'}{why}")
        if not allowed[key](value):
            raise ConfigError(f"{where}: data key {key!r} has a value lfdo_env does not load: "
                              f"{json.dumps(value)[:120]}")
    for key in ("policy_class", "observation_space", "action_space"):
        if key not in data:
            raise ConfigError(f"model: could not load {str(path)!r}: data key {key!r} is "
                              "missing")
    if config is not None:
        obs_space, act_space = config_spaces(config)
        obs_dim, act_dim = int(obs_space.shape[0]), int(act_space.shape[0])
        try:
            _check_policy_kwargs(data.get("policy_kwargs", {}), algo, obs_dim, act_dim)
        except ConfigError as exc:
            raise ConfigError(f"{where}: data key {exc}") from None
        n_envs = data.get("n_envs", 1)
        if algo == "ppo" and data.get("n_steps", 2048) * n_envs > MAX_BUFFER:
            raise ConfigError(f"{where}: data keys 'n_steps' * 'n_envs' "
                              f"({data.get('n_steps', 2048)} * {n_envs}) are over the cap of "
                              f"{MAX_BUFFER} buffered transitions")
        if algo == "sac" and data.get("buffer_size", 1_000_000) * obs_dim > 64 * MAX_BUFFER:
            raise ConfigError(f"{where}: data key 'buffer_size' gives a replay buffer over "
                              f"{64 * MAX_BUFFER} numbers")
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
    """Load the SB3 model at ``path`` without unpickling or importing anything the file
    names.

    ``config`` is the model's checked config (:func:`check_config`); its ``algo``, its
    ``args`` and the spaces of its ``env_kwargs`` rebuild the pickled attributes. The zip
    is read once, within the caps, and checked (:func:`check_zip`); SB3 then loads an
    in-memory copy of exactly those entries, with every key of ``data`` given through
    ``custom_objects`` (the checked JSON value, or the rebuilt object), so nothing SB3
    reads from ``data`` is resolved by name. ``env`` and ``kwargs`` go to ``PPO.load`` /
    ``SAC.load``. Raises :class:`ConfigError` naming ``model`` for a zip that carries a
    key, a pickle or an entry lfdo_env does not know, or cannot be loaded.
    """
    import io

    path = Path(path)
    algo = config["algo"]
    entries = _read_entries(path, algo)
    data = check_zip(path, config, entries)
    spaces = config_spaces(config)
    args = config.get("args") or {}
    custom = {k: _rebuild(k, algo, data, spaces, args) if _is_pickled(v) else v
              for k, v in data.items()}
    custom["tensorboard_log"] = None  # never a folder the file chose; kwargs may set one
    for key in ("_last_obs", "_last_episode_starts", "_last_original_obs"):
        custom[key] = None
    from stable_baselines3 import PPO, SAC

    try:
        if "pytorch_variables.pth" in entries:
            import torch

            variables = torch.load(io.BytesIO(entries["pytorch_variables.pth"]),
                                   map_location="cpu", weights_only=True)
            if not isinstance(variables, dict) or not set(variables) <= set(
                    _TORCH_VARIABLES[algo]) or not all(
                    v is None or isinstance(v, torch.Tensor) for v in variables.values()):
                raise ConfigError(f"model: {str(path)!r}: entry 'pytorch_variables.pth' holds "
                                  f"variables other than {list(_TORCH_VARIABLES[algo])}")
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
            for name, payload in entries.items():
                z.writestr(name, payload)
        buf.seek(0)
        cls = PPO if algo == "ppo" else SAC
        return cls.load(buf, env=env, device=device, custom_objects=custom, **kwargs)
    except ConfigError:
        raise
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
    if not isinstance(value, list) or len(value) != length or not all(
            _is_num(x) and (not nonneg or x >= 0) for x in value):
        raise ConfigError(f"{name}: expected a list of {length} finite"
                          f"{' non-negative' if nonneg else ''} numbers")


def _positive(name: str, value) -> None:
    if not _is_num(value) or value <= 0:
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
    if any(abs(m) > MAX_STAT for m in stats["mean"]):
        raise ConfigError(f"{name}.mean: expected numbers within +-{MAX_STAT:g}")
    if with_clip:
        _positive(f"{name}.clip", stats["clip"])
        _positive(f"{name}.eps", stats["eps"])
        if stats["clip"] > MAX_STAT:
            raise ConfigError(f"{name}.clip: expected at most {MAX_STAT:g}")
        for i, v in enumerate(stats["var"]):
            scale = v + stats["eps"]
            if not MIN_NORM_VAR <= scale <= MAX_STAT:
                raise ConfigError(f"{name}.var[{i}] + {name}.eps = {scale!r}: the normalised "
                                  f"scale 1/sqrt(var + eps) must be finite and non-zero in "
                                  f"float32; expected var + eps in [{MIN_NORM_VAR:g}, "
                                  f"{MAX_STAT:g}]")


MIN_NORM_VAR = 1e-16
"""Least ``var + eps`` of an observation statistic: 1/sqrt of it is at most 1e8, finite in
float32 for any observation (lfdo-train's eps is 1e-8, so a constant input passes)."""
MAX_STAT = 1e30
"""Largest mean, clip or ``var + eps`` of a statistic (float32 holds it, with room)."""


POLICY_KEYS = option_names(POLICY)
"""The ``env_kwargs`` of a model's config that are the policy's interface: how its action
is applied (``control``: residual or direct; ``controller``: the base controller a residual
corrects, a classical or tuned registry entry, absent for the paper's; ``residual_scale``;
``u_max``, direct mode's bound) and what it observes (``obs_specs``, ``obs_scale``).
The env options of role ``policy`` in :mod:`lfdo_env.envs.options`.
These, and only these, are :attr:`LearnedPolicy.env_options`, applied to every env the
policy runs in."""

TRAINING_KEYS = option_names(TRAINING) + ("order", "dim", "duration")
"""``env_kwargs`` of a model's config that describe its training, not its interface: the
env options of role ``training`` in :mod:`lfdo_env.envs.options` (the training scenario,
family and reward weights) and the scenario fields lfdo-train records (``order`` and
``dim``, which also fix the observation layout that :meth:`LearnedPolicy.check_env`
checks, and the episode length).
Kept as :attr:`LearnedPolicy.training_options`; never applied to an evaluation env."""

TRAINING_GAINS = ("k", "l", "tau")
"""Base-controller gains lfdo-train records when given ``--k``/``--l``/``--tau``: scenario
fields, so accepted only where a config is read to continue training (``--resume``,
``--init-from``: ``check_config(..., use="training")``), refused for a policy to evaluate."""

SCENARIO_KEYS = TRAINING_KEYS + TRAINING_GAINS
"""Every accepted ``env_kwargs`` entry that is not :data:`POLICY_KEYS` (the name
:mod:`lfdo_env.baselines.evaluation.schedule` filters by)."""


def _env_kwarg_ok(key: str, v) -> bool:
    if key == "control":
        return v in ("residual", "direct")
    if key == "controller":
        from .registry import base_controllers

        return isinstance(v, str) and v in base_controllers()
    if key in ("residual_scale", "u_max", "obs_scale", "duration") + TRAINING_GAINS:
        return _is_num(v) and v > 0
    if key in ("obs_specs", "shared_reward"):
        return isinstance(v, bool)
    if key in ("w_pos", "w_vel", "w_u"):
        return _is_num(v) and v >= 0
    if key == "scenario":
        return isinstance(v, str) and len(v) <= 200
    if key == "family":
        return v is None or (isinstance(v, str) and len(v) <= 1000)
    if key == "order":
        return v in (1, 2) and not isinstance(v, bool)
    if key == "dim":
        return _is_int(v, 1, 16)
    return False


def check_env_kwargs(kw: Mapping, use: str = "policy") -> None:
    """The ``env_kwargs`` of a model's config: :data:`POLICY_KEYS` and
    :data:`TRAINING_KEYS` (plus :data:`TRAINING_GAINS` for ``use="training"``), each of
    its type. Anything else is a ConfigError naming ``env_kwargs: <key>``: a config may not
    set the scenario, its signals, graph or initial conditions."""
    allowed = POLICY_KEYS + TRAINING_KEYS + (TRAINING_GAINS if use == "training" else ())
    for key, v in kw.items():
        if key not in allowed:
            kind = ("a base-controller gain (a scenario field)" if key in TRAINING_GAINS
                    else "not an option of the policy")
            raise ConfigError(f"env_kwargs: {key}: {kind}; a model's config may set only its "
                              f"interface {list(POLICY_KEYS)} (and record its training "
                              f"{list(TRAINING_KEYS)}): the scenario, its signals, graph and "
                              "initial conditions come from the evaluation")
        if not _env_kwarg_ok(key, v):
            raise ConfigError(f"env_kwargs: {key}: value {json.dumps(v)[:80]} is not one "
                              "lfdo_env accepts")


def check_config(config, where: str = "config", use: str = "policy") -> dict:
    """Check a model's JSON config (as lfdo-train writes it); returns it.

    Every problem is a :class:`ConfigError` whose message starts with ``where`` and names
    the field. ``env_kwargs`` may hold only :data:`POLICY_KEYS` and :data:`TRAINING_KEYS`
    (:func:`check_env_kwargs`; ``use="training"``, for ``lfdo-train --resume`` and
    ``--init-from``, also accepts :data:`TRAINING_GAINS`); they are then checked by
    building the env they describe.
    """
    if use not in ("policy", "training"):
        raise ValueError(f"use: expected 'policy' or 'training', got {use!r}")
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
        check_env_kwargs(kw, use)
        args = config.get("args", {})
        if not isinstance(args, Mapping):
            raise ConfigError(f"args: expected a mapping, got {type(args).__name__}")
        if "learning_rate" in args and not (_is_num(args["learning_rate"])
                                            and args["learning_rate"] >= 0):
            raise ConfigError("args.learning_rate: expected a finite number >= 0")
        if "clip_range" in args and not (_is_num(args["clip_range"]) and args["clip_range"] > 0):
            raise ConfigError("args.clip_range: expected a positive finite number")
        if "train_freq" in args and not _is_int(args["train_freq"], 1, 10**9):
            raise ConfigError("args.train_freq: expected a positive integer")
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


def read_config(path, use: str = "policy") -> dict:
    """Read (at most :data:`MAX_CONFIG_BYTES`) and check the JSON config at ``path``
    (``use``: see :func:`check_config`)."""
    path = Path(path)
    where = f"model: config {str(path)!r}"
    try:
        with open(path, "rb") as fh:
            text = fh.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"{where} is unreadable ({type(exc).__name__}: {exc})") from None
    if len(text) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{where} is over the cap of {MAX_CONFIG_BYTES} bytes")
    config = _loads(text, where)
    return check_config(config, where=where, use=use)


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
    policy's interface among the :func:`lfdo_env.make_env` options it was trained with
    (:data:`POLICY_KEYS`: control mode, action scale, observation options);
    :meth:`make_env` builds an env with them. The training scenario and reward weights
    are in ``training_options``, never applied.

    ``threads``: torch CPU threads while the policy acts (1 is fastest for these small
    networks and keeps a many-core machine from oversubscribing; None leaves torch's
    setting alone). The process-wide setting is restored after each call.
    """

    def __init__(self, model, config: dict, path, threads: int | None = 1):
        self.model, self.config, self.path = model, config, Path(path)
        self.threads = threads
        kw = config["env_kwargs"]
        self.env_options = {k: v for k, v in kw.items() if k in POLICY_KEYS}
        """The policy's interface (:data:`POLICY_KEYS`), applied to every env it runs in."""
        self.training_options = {k: v for k, v in kw.items() if k not in POLICY_KEYS}
        """The rest of its training env's options (:data:`TRAINING_KEYS`): metadata, never
        applied to an env by :meth:`make_env` or ``lfdo-eval``."""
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




def load_classical(name: str, tuned=None):
    """The :class:`~lfdo_env.envs.policies.ClassicalPolicy` ``name`` (one of
    :data:`~lfdo_env.envs.policies.CLASSICAL`); ``reference-tuned`` reads its gains from
    ``tuned`` (default :func:`tuned_path`), checked as ``lfdo-eval`` checks them."""
    from .envs.policies import TUNED, TUNED_GAINS, ClassicalPolicy

    if name != TUNED:
        if tuned is not None:
            raise ConfigError(f"tuned: only {TUNED!r} reads tuned gains, not {name!r}")
        return ClassicalPolicy(name)
    path = Path(tuned_path() if tuned is None else tuned)
    if not path.is_file():
        raise ConfigError(f"tuned: no tuned gains at {str(path)!r} (lfdo-sweep --classical "
                          "--json PATH writes them)")
    gains = {o: {g: v[g] for g in TUNED_GAINS + ("substeps",) if g in v}
             for o, v in read_tuned(path).items()}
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
    - the shipped learned policies ``"residual-ppo"``, ``"residual-ppo-lqr"``,
      ``"residual-ppo-robust"``, ``"residual-ppo-robust-lqr"`` (for ``order`` and
      ``train_seed``; None: seed 0, or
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
           "config_path", "config_layout", "policy_layout", "check_env_kwargs", "POLICY_KEYS",
           "TRAINING_KEYS", "TRAINING_GAINS", "SCENARIO_KEYS", "DATA_KEYS", "MAX_PARAMS",
           "MAX_ENTRY_BYTES", "MAX_ZIP_BYTES", "MAX_CONFIG_BYTES", "MAX_DATA_BYTES",
           "MAX_BUFFER", "MIN_NORM_VAR",
           "config_spaces"]
