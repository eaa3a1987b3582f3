"""Safe zip I/O for SB3 models: atomic writes, saving without pickles, reading a model's
zip within caps and checking every key of its ``data`` (:func:`check_zip`), and loading it
with every pickled attribute rebuilt, never unpickled (:func:`load_sb3`). The package's
docstring (:mod:`lfdo_env.checkpoints`) says why."""

from __future__ import annotations

import io
import json
import math
import os
import re
import tempfile
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path

from ..core.errors import ConfigError
from ..envs import make_env

ALGOS = ("ppo", "sac", "td3")

# Keys SB3 2.x pickles, and how they are rebuilt without unpickling (see _rebuild).
_PICKLED_KEYS = ("policy_class", "observation_space", "action_space", "lr_schedule",
                 "clip_range", "_last_obs", "_last_episode_starts", "_last_original_obs",
                 "ep_info_buffer", "ep_success_buffer", "rollout_buffer_class",
                 "replay_buffer_class", "train_freq", "action_noise")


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
"""Entries in the zip (SB3 writes 6 for PPO, 7 for TD3, 8 for SAC)."""
MAX_PARAMS = 5_000_000
"""Network parameters the zip's ``policy_kwargs`` may describe, counted from ``net_arch``
before any tensor is allocated (the shipped 64x64 networks have ~11,000; ``net_arch``
[6000, 6000] would be 72 million, over a minute and a gigabyte to build)."""
MAX_BUFFER = 10_000_000
"""Transitions in the buffers SB3 allocates on load (PPO ``n_steps * n_envs``, SAC and
TD3 ``buffer_size``)."""
MAX_JSON_DEPTH = 32
"""Nesting of any JSON value this module reads (lfdo-train's configs nest 3 deep)."""

_TEXT_ENTRIES = ("_stable_baselines3_version", "system_info.txt")
_PTH_ENTRIES = {"ppo": ("policy.pth", "policy.optimizer.pth", "pytorch_variables.pth"),
                "sac": ("policy.pth", "actor.optimizer.pth", "critic.optimizer.pth",
                        "ent_coef_optimizer.pth", "pytorch_variables.pth"),
                "td3": ("policy.pth", "actor.optimizer.pth", "critic.optimizer.pth",
                        "pytorch_variables.pth")}
_TORCH_VARIABLES = {"ppo": (), "sac": ("log_ent_coef",), "td3": ()}
_ANY = "/".join(ALGOS)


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
                                      f"{algo or _ANY} ({sorted(known)})")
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
_OFF_POLICY = {  # SAC's and TD3's replay and update keys
    "buffer_size": lambda v: _is_int(v, 1, MAX_BUFFER),
    "learning_starts": _is_int, "tau": _unit,
    "gradient_steps": lambda v: _is_int(v, -1, 10_000),
    "optimize_memory_usage": lambda v: v is False,
    "replay_buffer_class": _rebuilt, "replay_buffer_kwargs": _empty,
    "n_steps": lambda v: _is_int(v, 1, 1000), "train_freq": _rebuilt,
    "use_sde_at_warmup": lambda v: isinstance(v, bool),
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
    "sac": {**_COMMON, **_OFF_POLICY,
            "target_entropy": lambda v: v == "auto" or _is_num(v),
            "ent_coef": lambda v: (_is_num(v) and v > 0) or (
                isinstance(v, str) and _AUTO.fullmatch(v) is not None),
            "target_update_interval": lambda v: _is_int(v, 1, 10**9),
            "batch_norm_stats": lambda v: v == [], "batch_norm_stats_target": lambda v: v == []},
    "td3": {**_COMMON, **_OFF_POLICY,
            # lfdo-train's TD3 explores with a Gaussian action noise (rebuilt from the
            # config's log_std_init, never unpickled)
            "action_noise": _rebuilt_or_null,
            "policy_delay": lambda v: _is_int(v, 1, 10**6),
            "target_policy_noise": lambda v: _is_num(v) and v >= 0,
            "target_noise_clip": lambda v: _is_num(v) and v >= 0,
            "actor_batch_norm_stats": lambda v: v == [],
            "critic_batch_norm_stats": lambda v: v == [],
            "actor_batch_norm_stats_target": lambda v: v == [],
            "critic_batch_norm_stats_target": lambda v: v == []},
}
"""The keys of an SB3 zip's ``data`` that :func:`load_sb3` accepts, per algorithm, each with
the test its JSON value must pass. Any other key (``env``, which SB3 would hand to
``gym.make``, included) is refused. The ``policy_kwargs`` SB3 turns into a network are
checked by :func:`_check_policy_kwargs`."""

_POLICY_KWARGS = {"ppo": ("net_arch", "log_std_init", "ortho_init", "use_sde"),
                  "sac": ("net_arch", "log_std_init", "use_sde", "n_critics"),
                  "td3": ("net_arch", "n_critics")}
_DEFAULT_ARCH = {"ppo": [64, 64], "sac": [256, 256], "td3": [400, 300]}  # SB3's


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
    arch = kw.get("net_arch", _DEFAULT_ARCH[algo])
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
    elif algo == "td3":  # actor and its target + critics and their targets
        n = 2 * mlp(obs_dim, pi, act_dim) + 2 * n_critics * mlp(obs_dim + act_dim, other, 1)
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
    allowed = DATA_KEYS[algo] if algo else {k: v for keys in DATA_KEYS.values()
                                            for k, v in keys.items()}
    for key, value in data.items():
        if key not in allowed:
            why = (" (SB3 would pass it to gym.make, which imports the module it names)"
                   if key == "env" else "")
            raise ConfigError(f"{where}: data key {key!r} is not one lfdo_env loads for "
                              f"{algo or _ANY}{why}")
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
        if algo in ("sac", "td3") and \
                data.get("buffer_size", 1_000_000) * obs_dim > 64 * MAX_BUFFER:
            raise ConfigError(f"{where}: data key 'buffer_size' gives a replay buffer over "
                              f"{64 * MAX_BUFFER} numbers")
    return data


def _rebuild(key: str, algo: str, data: dict, spaces: tuple, args: Mapping):
    """The object SB3 would have unpickled for ``key``, built from trusted code."""
    from stable_baselines3.common.utils import FloatSchedule

    if key == "policy_class":
        return _sb3_class(algo).policy_aliases["MlpPolicy"]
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
    if key == "action_noise":  # as lfdo-train's TD3 makes it: sigma exp(log_std_init)
        import numpy as np
        from stable_baselines3.common.noise import NormalActionNoise

        log_std = args.get("log_std_init", 0.0)
        if not _is_num(log_std) or not -20 <= log_std <= 2:
            raise ConfigError("model: args.log_std_init is not a number in [-20, 2]; the "
                              "action noise cannot be rebuilt")
        dim = int(spaces[1].shape[0])
        return NormalActionNoise(np.zeros(dim), np.full(dim, math.exp(log_std)))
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
    reads from ``data`` is resolved by name. ``env`` and ``kwargs`` go to the class's
    ``load`` (PPO, SAC or TD3). Raises :class:`ConfigError` naming ``model`` for a zip that
    carries a key, a pickle or an entry lfdo_env does not know, or cannot be loaded.
    """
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
        return _sb3_class(algo).load(buf, env=env, device=device, custom_objects=custom, **kwargs)
    except ConfigError:
        raise
    except Exception as exc:  # SB3 and torch raise many kinds for a bad file
        raise ConfigError(f"model: could not load {str(path)!r}: {type(exc).__name__}: "
                          f"{str(exc).splitlines()[0] if str(exc) else ''}") from None


def _sb3_class(algo: str):
    """The stable-baselines3 class of ``algo`` (one of :data:`ALGOS`)."""
    import stable_baselines3 as sb3

    return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[algo]


def config_spaces(config: Mapping) -> tuple:
    """(observation_space, action_space) of one follower in the config's training env."""
    env = make_env(**dict(config["env_kwargs"]))
    agent = env.possible_agents[0]
    return env.observation_space(agent), env.action_space(agent)
