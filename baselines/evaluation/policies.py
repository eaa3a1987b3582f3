"""The policies lfdo-eval rolls besides the core controllers: ``reference-tuned``'s gains
(``reference-tuned.json``, checked), the learned models (shipped names and ``--model``
paths, checked before any episode and cached per process) and their training seeds."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lfdo_env.checkpoints import (
    SHIPPED,
    check_zip,
    config_path,
    read_config,
    resolve_model,
    shipped_models,
)
from lfdo_env.checkpoints import load_policy as load
from lfdo_env.errors import ConfigError
from lfdo_env.registry import list_policies, policy_names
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
           "train_seeds", "dev_scores", "HEADLINE_BUDGET", "pipeline_info"]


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
    try:
        zip_path = resolve_model(policy, order)
    except ConfigError:
        if policy in SHIPPED:
            return None
        raise
    cfg_path = config_path(zip_path)
    if not cfg_path.is_file():
        raise ConfigError(f"model: no config beside {str(zip_path)!r} (expected "
                          f"{str(cfg_path)!r}, written by lfdo-train)")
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
        cfg = json.loads(config_path(resolve_model(policy, order)).read_text())
        seed = (cfg.get("args") or {}).get("seed", 0)
        return [seed if isinstance(seed, int) and not isinstance(seed, bool) else 0]
    except Exception:  # a broken path fails in its episode, as a row
        return [0]


_CACHE: dict = {}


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
