"""What lfdo-eval runs: the policy and scenario names, the columns of ``results.csv``, one
episode's :class:`Job` and the env it runs in."""

from __future__ import annotations

from dataclasses import dataclass, field

import lfdo_env as L
from lfdo_env import metrics as lm
from lfdo_env.envs.families import split_seeds
from lfdo_env.registry import list_policies
from lfdo_env.shipped import REFERENCE_TUNED

CORE_POLICIES = tuple(p.name for p in list_policies()
                      if p.kind in ("classical", "ablation")
                      or (p.kind == "tuned" and p.options is not None))
"""The policies the core runs by name (``make_env(controller=name)``): its controllers at
the scenario's gains (the policy registry's classical and ablation entries), the classical
designs and the tuned entries of ``classical-tuned.json`` (entries with ``options``)."""
TUNED = REFERENCE_TUNED
"""The paper's controller with the gains of ``baselines/models/reference-tuned.json``."""


def default_policies() -> tuple:
    """lfdo-eval's default policies: the registry's entries marked ``evaluate`` (every
    built-in one; a user-added one if registered with ``evaluate=True``)."""
    return tuple(p.name for p in list_policies() if p.evaluate)


DEFAULT_POLICIES = default_policies()
"""The built-in default policies (at import; :func:`default_policies` sees additions)."""
FIXED = ("paper", "paper-first-order")
FAMILIES = ("heldout", "ood-large", "ood-fast")
DEFAULT_SCENARIOS = FIXED + FAMILIES
ROBUSTNESS = ("noisy", "delayed", "switching", "directed", "uncertain-gain", "compound",
              "attack-links", "attack-ramp", "byzantine", "nonlinear")
"""The robustness families, ``--suite robustness``: the robustness axes (measurement noise,
delay and loss, switching and directed graphs, uncertain input gains, all at once), the
cyber attacks (false data on links, a Byzantine follower) and nonlinear followers."""
SUITES = {"default": DEFAULT_SCENARIOS, "robustness": ("heldout",) + ROBUSTNESS,
          "all": DEFAULT_SCENARIOS + ROBUSTNESS, "full": DEFAULT_SCENARIOS,
          "horizon": DEFAULT_SCENARIOS}
"""Named scenario sets. ``full`` is ``default`` with :data:`FULL_SEEDS` seeds per family;
``horizon`` is ``default`` run for twice each scenario's duration (``--horizon-factor 2``)."""
SUITE_SEEDS = {"full": 200}
"""Seeds per family a suite implies (unless ``--n-seeds`` is given)."""
SUITE_HORIZON = {"horizon": 2}
"""Horizon factor a suite implies (unless ``--horizon-factor`` is given)."""
FULL_SEEDS = SUITE_SEEDS["full"]
DEFAULT_SEEDS = 100
"""lfdo-eval's seeds per family (``--n-seeds``)."""
MAX_SEEDS = 10**4
"""The most seeds per family: the length of each split's seed range (``DEV_SEEDS``,
``TEST_SEEDS``, ``VALIDATION_SEEDS``)."""
SPLIT_NAMES = ("dev", "test")
WINDOWS = ("0-T", "T-2T")
"""``results.csv``'s ``window``: the trained horizon ``[0, T]`` and, with
``--horizon-factor 2``, the extension ``[T, 2T]``."""
COLUMNS = lm.COLUMNS
"""The columns of ``results.csv``: :data:`lfdo_env.metrics.COLUMNS` (the key, every metric
of :data:`lfdo_env.metrics.METRICS` in its order, the bound, status and descriptors)."""


def summary_key(scenario: str, window: str = "0-T") -> str:
    """The scenario name of a row in ``summary.json``: the scenario itself for the trained
    horizon, ``SCENARIO@T-2T`` for the extension window."""
    return scenario if window in ("0-T", "", None) else f"{scenario}@{window}"


@dataclass(frozen=True)
class Job:
    """One episode: ``seed`` indexes the family's evaluation seeds; ``train_seed`` the
    learned policy's training seed (None for the deterministic controllers). ``gains``
    (``reference-tuned`` only) are ``(order, k, l, tau)`` entries; not part of the key."""
    policy: str
    scenario: str
    seed: int
    train_seed: int | None = None
    gains: tuple = field(default=(), compare=False)
    overrides: tuple = field(default=(), compare=False)
    """``((name, value), ...)`` scenario overrides on top of the scenario or family draw
    (e.g. ``(("noise_std", 4.0),)``: the axis sweeps of examples/robustness_curves.py)."""
    split: str = "dev"
    """The evaluation split of the family's seeds (``lfdo_env.envs.families.SPLITS``);
    ``dev`` (the default of this class, the seeds it has always used) or ``test``."""
    horizon: int = 1
    """The episode runs for ``horizon`` times the scenario's duration (1 or 2); one row
    per window of :data:`WINDOWS` it covers."""

    @property
    def key(self) -> tuple:
        return (self.policy, self.scenario, self.split, int(self.horizon), int(self.seed),
                None if self.train_seed in (None, "") else int(self.train_seed))

    def row_keys(self) -> list:
        """The results.csv keys (:func:`row_key`) of this episode's rows, one per window."""
        return [self.key[:4] + (w,) + self.key[4:] for w in WINDOWS[:self.horizon]]


def row_key(row: dict) -> tuple:
    ts = row.get("train_seed", "")
    return (row["policy"], row["scenario"], row.get("split") or "dev",
            int(row.get("horizon") or 1), row.get("window") or "0-T", int(row["seed"]),
            None if ts in (None, "") else int(ts))


def is_learned(policy: str) -> bool:
    """A policy that acts through a network (shipped, ``--model`` or :func:`add_policy`)."""
    return policy not in CORE_POLICIES and policy != TUNED


def scenario_order(scenario: str) -> int:
    """The order of a fixed scenario; families are drawn on the (second-order) paper base."""
    return L.get_scenario(scenario).order if scenario in FIXED else 2


def make_eval_env(scenario: str, controller: str = "reference", **env_kw):
    """The env of one evaluation episode; fixed scenarios or a family on the paper base."""
    if scenario in FIXED:
        return L.make_env(scenario, controller=controller, **env_kw)
    return L.make_env("paper", family=scenario, controller=controller, **env_kw)


def episode_seed(scenario: str, seed: int, split: str = "dev") -> int | None:
    """The ``env.reset`` seed of episode ``seed`` of ``scenario``: None for a fixed
    scenario, else ``split_seeds(split, scenario)[seed]`` (``dev``: ``VALIDATION_SEEDS``
    for ``train``, ``DEV_SEEDS`` for the other families; ``test``: ``TEST_SEEDS``)."""
    if scenario in FIXED:
        return None
    return split_seeds(split, scenario)[seed]


def empty_row(job: Job) -> dict:
    """A results.csv row of ``job`` with only its key filled in."""
    row = {c: "" for c in COLUMNS}
    row.update(policy=job.policy, scenario=job.scenario, split=job.split,
               horizon=job.horizon, window=WINDOWS[0], seed=job.seed,
               train_seed="" if job.train_seed is None else job.train_seed)
    return row


def error_row(job: Job, exc: Exception) -> dict:
    """The row of an episode that raised ``exc``: status ``error: Type: first line``."""
    row = empty_row(job)
    row["status"] = f"error: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    return row
