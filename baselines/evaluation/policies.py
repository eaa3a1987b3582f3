"""The policies lfdo-eval rolls besides the core controllers: ``reference-tuned``'s gains
(``reference-tuned.json``, checked), the learned models (shipped names and ``--model``
paths, checked before any episode and cached per process) and their training seeds."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from lfdo_env.checkpoints import (
    ALGOS,
    SHIPPED,
    LearnedPolicy,
    check_config,
    check_zip,
    config_layout,
    config_path,
    load_sb3,
    read_config,
    resolve_model,
    shipped_models,
)
from lfdo_env.checkpoints import load_policy as load
from lfdo_env.errors import ConfigError
from lfdo_env.registry import FORMULA_START, list_policies, policy_names
from lfdo_env.shipped import (
    TUNED_GAINS,
    TUNED_KEYS,
    TUNED_ORDER_KEYS,
    TUNED_REQUIRED,
    TUNED_SETTINGS,
    read_tuned,
)
from lfdo_env.shipped import reference_tuned_path as tuned_path

from .jobs import TUNED

# reference-tuned: its file and reader are the library's (lfdo_env.shipped); re-exported
__all__ = ["TUNED_GAINS", "TUNED_KEYS", "TUNED_ORDER_KEYS", "TUNED_REQUIRED", "TUNED_SETTINGS",
           "read_tuned", "tuned_path", "tuned_gains", "check_model", "load_policy", "add_policy",
           "train_seeds", "dev_scores", "HEADLINE_BUDGET", "pipeline_info", "MODELS_ENV",
           "parse_models", "set_models", "models", "model_files", "model_label", "SIDECAR"]


def tuned_gains(path) -> tuple | None:
    """``((order, k, l, tau, kv, f0_rate, f_rate, substeps), ...)``
    (:data:`TUNED_SETTINGS`; 1.0 for a gain the file does not set, 1 for substeps) for
    :class:`Job`, or None (one warning line) when the file is missing."""
    if not Path(path).is_file():
        print(f"lfdo-eval: warning: no tuned gains at {str(path)!r} (written by lfdo-sweep "
              f"--classical); skipping {TUNED!r}", file=sys.stderr)
        return None
    return tuple((o,) + tuple(g.get(name, 1.0) for name in TUNED_GAINS)
                 + (int(g.get("substeps", 1)),) for o, g in sorted(read_tuned(path).items()))


def check_model(policy: str, order: int) -> dict | None:
    """The checked config of a model, or None when a shipped policy has no model for
    ``order``. Fast (no torch): reads the config, builds its env, and reads the zip within
    its caps, checking every key of its JSON (:func:`lfdo_env.checkpoints.check_zip`).
    Raises ``ConfigError`` naming ``model`` and the key."""
    if policy in _MODELS:  # a --model NAME=PATH: its config beside it or from the command line
        zip_path, config = _model_source(policy)
        check_zip(zip_path, config)
        return config
    try:
        zip_path = resolve_model(policy, order)
    except ConfigError:
        if policy in SHIPPED:
            return None
        raise
    cfg_path = config_path(zip_path)
    if not cfg_path.is_file():
        raise ConfigError(_no_config(zip_path))
    config = read_config(cfg_path)  # refuses env_kwargs that set the scenario
    check_zip(zip_path, config)  # every data key, the entries' sizes and the network's
    return config


def load_policy(policy: str, order: int, train_seed: int | None = None):
    """The :class:`~lfdo_env.checkpoints.LearnedPolicy` of a shipped name (for ``train_seed``)
    or a path, or None when a shipped policy has no model for ``order`` (cached per
    process)."""
    key = (policy, order, train_seed)
    user = {p.name: p for p in list_policies(("user",))}
    if key not in _CACHE and policy in user:
        _CACHE[key] = user[policy].load(order, train_seed)
    if key not in _CACHE and policy in _MODELS:
        zip_path, config = _model_source(policy)
        try:
            model = load_sb3(zip_path, config)
        except ConfigError as exc:
            if _MODELS[policy]["config"] is None:
                raise
            raise ConfigError(f"{exc} (are the --model-option values the env options it was "
                              f"trained with? {config['env_kwargs']})") from None
        _CACHE[key] = LearnedPolicy(model, config, zip_path)
    if key not in _CACHE:
        if check_model(policy, order) is None:
            _CACHE[key] = None
        else:
            _CACHE[key] = load(policy, order, train_seed if policy in SHIPPED else None)
    return _CACHE[key]


def add_policy(name: str, order: int, policy, train_seed: int = 0) -> None:
    """Make an in-process policy object (observation array -> actions, with
    ``env_options`` and ``obs_dim`` like :class:`~lfdo_env.checkpoints.LearnedPolicy`)
    available to :func:`run_group` as ``Job(name, ..., train_seed=train_seed)``, for
    scripts that score a policy no file describes (``examples/ensemble_teachers.py``).
    In-process only: worker processes do not see it."""
    if name in policy_names():
        raise ValueError(f"name: {name!r} is a built-in policy (or registered: "
                         "lfdo_env.registry)")
    _CACHE[(name, order, train_seed)] = policy


def train_seeds(policy: str, order: int) -> list:
    """The training seeds ``lfdo-eval`` rolls for a learned policy: every shipped seed of a
    shipped name (``[None]`` when it has none for ``order``), and for a ``--model`` path its
    config's ``args.seed`` (0 if absent): a user's model counts as one seed."""
    if policy in SHIPPED:
        return list(shipped_models(policy, order)) or [None]
    try:
        cfg = _model_source(policy)[1] if policy in _MODELS else \
            json.loads(config_path(resolve_model(policy, order)).read_text())
        seed = (cfg.get("args") or {}).get("seed", 0)
        return [seed if isinstance(seed, int) and not isinstance(seed, bool) else 0]
    except Exception:  # a broken path fails in its episode, as a row
        return [0]


_CACHE: dict = {}


# -- --model NAME=PATH: a model's label, its zip and its config ---------------------------------
MODELS_ENV = "LFDO_EVAL_MODELS"
"""The run's ``--model`` table (:func:`models`, JSON) for the worker processes, which
inherit the environment and read it at start (:func:`set_models`)."""

_MODELS: dict = {}
"""label -> ``{"path": zip path, "config": the config from --model-option, or None for the
config beside the zip}``: the ``--model`` policies of this process's run."""

SIDECAR = ('{"algo": "ppo", "env_kwargs": {}}: the algorithm (ppo, sac or td3) and the '
           'lfdo_env.make_vec_env / make_env options the model was trained with')
"""The smallest config beside a model saved by plain SB3 (README, "Evaluate your own
policy")."""


def _no_config(zip_path) -> str:
    cfg = config_path(zip_path)
    return (f"model: no config beside {str(zip_path)!r} (expected {str(cfg)!r}, written by "
            f"lfdo-train); for a model saved by plain SB3 write {cfg.name} as {SIDECAR}, or "
            "give them as --model-option algo=ppo --model-option KEY=VALUE")


def model_label(path: str) -> str:
    """The default label of a ``--model`` path in the tables and results.csv: the zip's
    stem, or for an ``lfdo-train`` run (``RUN/model.zip`` or the folder ``RUN``) the run's
    folder name."""
    p = Path(path)
    if p.name == "model.zip" or p.suffix != ".zip" and p.is_dir():
        p = p.parent if p.name == "model.zip" else p
        return p.resolve().name or str(p)
    return p.stem if p.suffix == ".zip" else p.name


def _split_model(arg: str) -> tuple:
    """``(label, path)`` of a ``--model`` argument: ``NAME=PATH`` (NAME without ``/``), or a
    path (an existing path is always one, whatever ``=`` it holds)."""
    name, eq, path = arg.partition("=")
    if eq and name and "/" not in name and "\\" not in name and not Path(arg).exists():
        return name, path
    return model_label(arg), arg


def _option_value(text: str):
    try:
        return json.loads(text)
    except ValueError:
        return text


def _cli_config(zip_path: Path, options: dict) -> dict:
    """The config of a model with no config beside it, from ``--model-option``: ``algo``
    (default: the one whose keys the zip's ``data`` has, :func:`_algo_of`) and the env
    options."""
    kw = {k: v for k, v in options.items() if k != "algo"}
    algo = options.get("algo") or _algo_of(zip_path, kw)
    config = {"algo": str(algo).lower(), "env_kwargs": kw}
    config = check_config(config, where=f"model_option: for {str(zip_path)!r}")
    config["obs_layout"] = config_layout(config)  # trained today, on today's layout
    return config


def _algo_of(zip_path: Path, env_kwargs: dict) -> str:
    """The algorithm of an SB3 zip: the one of :data:`~lfdo_env.checkpoints.ALGOS` whose
    keys its ``data`` has (PPO's ``n_epochs``, SAC's ``target_entropy``, TD3's
    ``policy_delay``), by :func:`~lfdo_env.checkpoints.check_zip` (JSON only, nothing
    unpickled)."""
    why = {}
    for algo in ALGOS:
        config = check_config({"algo": algo, "env_kwargs": env_kwargs},
                              where=f"model_option: for {str(zip_path)!r}")
        try:
            check_zip(zip_path, config)
            return algo
        except ConfigError as exc:
            why[algo] = str(exc)
    raise ConfigError(f"model_option: cannot tell the algorithm of {str(zip_path)!r} (as "
                      f"ppo: {why['ppo']}); pass --model-option algo=NAME (one of "
                      f"{list(ALGOS)})")


def parse_models(args: list, options: list = ()) -> dict:
    """The ``--model`` table of a run (:data:`_MODELS`' form) from ``--model`` arguments
    (``NAME=PATH`` or ``PATH``, labelled :func:`model_label`) and ``--model-option
    KEY=VALUE`` (the config of every model without one beside it). Checked: labels
    unique, not a policy name, not read as a formula by a spreadsheet; each zip's config
    (beside it, or from the options). Raises ``ConfigError`` naming ``model`` or
    ``model_option``."""
    opts: dict = {}
    for o in options:
        key, eq, value = o.partition("=")
        if not eq or not key:
            raise ConfigError(f"model_option: expected KEY=VALUE (an env option of the model, or "
                              f"algo), got {o!r}")
        opts[key] = _option_value(value)
    table: dict = {}
    needs_options = False
    for arg in args:
        label, path = _split_model(arg)
        if label.startswith(FORMULA_START) or not label:
            raise ConfigError(f"model: the label {label!r} of {arg!r} starts with "
                              f"{label[:1]!r}, which a spreadsheet reads as a formula in "
                              "results.csv; name it: --model NAME=PATH")
        if label in table:
            raise ConfigError(f"model: two models are labelled {label!r}; name them: --model "
                              "NAME=PATH")
        if label in policy_names():
            raise ConfigError(f"model: the label {label!r} of {arg!r} is a built-in or "
                              "registered policy; name it: --model NAME=PATH")
        zip_path = resolve_model(path)
        config = None
        if not config_path(zip_path).is_file():
            if not opts:
                raise ConfigError(_no_config(zip_path))
            config = _cli_config(zip_path, opts)
            needs_options = True
        table[label] = {"path": str(zip_path.resolve()), "config": config}
    if opts and not needs_options:
        raise ConfigError("model_option: every --model has its config beside it; "
                          "--model-option sets the config of a model without one")
    return table


def set_models(table: dict | None) -> None:
    """Make ``table`` (:func:`parse_models`) this process's ``--model`` policies; None
    reads :data:`MODELS_ENV` (a worker; nothing changes where it is unset); ``{}`` forgets
    them (and their loaded models)."""
    if table is None:
        if MODELS_ENV not in os.environ:
            return
        table = json.loads(os.environ[MODELS_ENV])
    if table == _MODELS:
        return
    for key in [k for k in _CACHE if k[0] in _MODELS]:
        del _CACHE[key]
    _MODELS.clear()
    _MODELS.update(table)


def models() -> dict:
    """This process's ``--model`` table (a copy)."""
    return json.loads(json.dumps(_MODELS))


def _model_source(label: str) -> tuple:
    """``(zip path, checked config)`` of a ``--model`` label."""
    entry = _MODELS[label]
    zip_path = Path(entry["path"])
    if entry["config"] is not None:
        return zip_path, entry["config"]
    cfg = config_path(zip_path)
    if not cfg.is_file():
        raise ConfigError(_no_config(zip_path))
    return zip_path, read_config(cfg)


def model_files(policy: str, order: int, train_seed=None) -> tuple:
    """``(zip path, config bytes)`` of a learned policy lfdo-eval loads from a file: a
    shipped name (for ``order`` and ``train_seed``), a ``--model`` label (its config from
    the command line written out) or a path (for Ray's workers on other nodes)."""
    if policy in _MODELS:
        zip_path, config = _model_source(policy)
        return zip_path, json.dumps(config).encode()
    zip_path = resolve_model(policy, order, train_seed if policy in SHIPPED else None)
    return zip_path, config_path(zip_path).read_bytes()


def dev_scores(tuned=None) -> dict:
    """Development scores recorded in shipped data, never on test seeds: policy -> the
    mean RMS error on the ``train`` family's validation seeds (``VALIDATION_SEEDS``) that
    ``lfdo-sweep --classical`` wrote in ``reference-tuned.json`` (order 2, the order of the
    families): ``reference-tuned``'s ``rms`` and ``reference``'s ``paper_rms`` (the paper's
    gains on the same seeds), and with the shipped file every ``classical-tuned.json`` design
    tuned on ``train`` at :data:`HEADLINE_BUDGET` (``adrc-tuned``, ``lqr-tuned``: their
    recorded order-2 dev RMS). What :func:`~.stats.strongest_classical` ranks; empty if the
    file is missing or has no order 2. ``tuned``: the file (default: the shipped one)."""
    path = Path(tuned) if tuned else tuned_path()
    if not path.is_file():
        return {}
    entry = read_tuned(path).get(2)
    if not entry:
        return {}
    out = {}
    if "rms" in entry:
        out[TUNED] = entry["rms"]
    if "paper_rms" in entry:
        out["reference"] = entry["paper_rms"]
    if tuned is None:  # the shipped fronts: every design's point at reference-tuned's budget
        from lfdo_env.classical import tuned_policies

        for name, e in tuned_policies(check=False).items():
            dev = e["orders"].get("2", {}).get("dev", {})
            if (e["family"] == "train" and (e["budget"] or {}).get("name") == HEADLINE_BUDGET
                    and "rms" in dev):
                out[name] = dev["rms"]
    return out


HEADLINE_BUDGET = "total1.2"
"""The budget of the headline's classical opponent: the designs' tuned points at total effort
<= 1.2x the paper gains' (``reference-tuned``'s budget), ranked by their recorded dev RMS."""


def pipeline_info(policies: list) -> dict:
    """Per shipped learned policy and order, what its training seeds share, read from the
    models' JSON metadata (``baselines/models/NAME-order<k>-seed<s>.json``): ``seeds``; for a
    distilled policy the teacher files every seed was distilled from (``shared_teachers``)
    and the network each starts from (``init_from``, at its own seed). A policy whose seeds
    share nothing but the recipe has ``shared_teachers`` empty. The intervals over training
    seeds of a policy with shared teachers do not count the teachers' own variance."""
    out: dict = {}
    for p in policies:
        if p not in SHIPPED:
            continue
        for order in (1, 2):
            seeds = list(shipped_models(p, order))
            if not seeds:
                continue
            shared = None
            init = set()
            for s in seeds:
                try:
                    cfg = json.loads(config_path(resolve_model(p, order, s)).read_text())
                except Exception:
                    continue
                d = cfg.get("distill") or {}
                files = {f for fs in (d.get("teachers") or {}).values() for f in fs}
                shared = files if shared is None else shared & files
                if d.get("init_from"):
                    init.add(d["init_from"])
            out.setdefault(p, {})[str(order)] = {
                "seeds": seeds, "shared_teachers": sorted(shared or ()),
                "init_from": sorted(init)}
    return out
