"""The JSON config beside a model: what its ``env_kwargs`` may set (:data:`POLICY_KEYS`, the
policy's interface; :data:`TRAINING_KEYS`, metadata of its training), its observation
statistics and layout, read within a cap and checked before anything is built from it."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

from ..core.errors import ConfigError
from ..envs.observation import obs_layout
from ..envs.options import OPTIONS, POLICY, TRAINING, option_names
from ..registry import base_controllers
from .zipio import ALGOS, MAX_CONFIG_BYTES, _is_int, _is_num, _loads, config_spaces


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
    """Whether ``v`` (a JSON value) is one the env takes for ``key``: an env option by its
    own check (:mod:`lfdo_env.envs.options`; ``controller`` among the registry's base
    controllers), a recorded scenario field by its type."""
    option = OPTIONS.get(key)
    if option is not None and option.check is not None:
        try:
            option.validate(v)
        except ConfigError:
            return False
        return True
    if key == "controller":
        return isinstance(v, str) and v in base_controllers()
    if key in ("duration",) + TRAINING_GAINS:
        return _is_num(v) and v > 0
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
    default the one those options give today: 2 with ``obs_integral``, else 1),
    :func:`lfdo_env.envs.observation.obs_layout`."""
    kw = config["env_kwargs"]
    return obs_layout(int(kw.get("order", 2)), int(kw.get("dim", 1)),
                      bool(kw.get("obs_specs", False)), version,
                      obs_integral=bool(kw.get("obs_integral", False)))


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
