"""Classical tuning without Ray: the dev-seed score of a gain vector, the search spaces,
the budgets of the front, the substeps rule and the picks (``lfdo-sweep --classical``
drives them through Ray Tune; :mod:`baselines.sweep`).

**Designs.** ``reference``: the paper's controller over its whole gain vector (``k, l,
tau, kv, f0_rate, f_rate`` in second order, ``k, l, tau, f0_rate`` in first;
:data:`lfdo_env.core.scenario.GAIN_FIELDS`). ``adrc``: linear ADRC
(:func:`lfdo_env.classical.adrc_gains`, bandwidths ``omega_c``, ``omega_o``) with the
leader observers' ``tau`` and ``f0_rate`` tuned too. ``lqr``: LQR on the nominal error
dynamics (:func:`lfdo_env.classical.lqr_gains`, ``Q = diag(q1, q2)``, ``R = 1``: the gains
depend on ``Q/R`` only, so ``r`` adds no freedom) with the ADRC observer (``omega_o``) and
``tau``, ``f0_rate``.

**Score** (:func:`score`): one batched core call over the dev episodes ``seeds`` of a
family (``VALIDATION_SEEDS[:n]``: the draws of ``make_env("paper", family=...,
order=...).reset(seed=s)``), the means over episodes of lfdo-eval's metrics marked
``tuner`` in :data:`lfdo_env.metrics.METRICS` (the same functions): the RMS tracking error,
the total effort ``mean_i int |u_i|^2 dt``, the tracking effort ``mean_i int |g_i u_i + f_i
- u_0 - f_0|^2 dt`` (the part of the input that moves the tracking error; ``g_i`` the
actuator gain, 1 but on the uncertain-gain families), the peak ``|u_i|`` over
the episode and over its first 10% (``peak_u_transient``; the ramps of the follower
disturbances set the overall peak at the end of the horizon, so the peak budgets bound
the transient one), and the number of diverged episodes (any: every mean ``inf``).

**Budgets** (:data:`BUDGETS`): a metric (``total``, ``track``, ``peak`` = total effort,
tracking effort, transient peak ``|u|``) at most ``ratio`` x the paper gains' on the same
dev episodes, or none (``free``). The pick of a budget is the least dev mean RMS among the
feasible trials (no divergence, within the budget), finalised by :func:`finalise`.

**Substeps rule** (:func:`substeps_rule`): trials are scored at ``substeps = 1`` and, if an
episode diverges, again at 4 and then 16 (high gains outrun RK4 on the control step, not
the controller). A pick then ships with the smallest ``substeps`` in ``(1, 2, 4, 8, 16)``
whose mean RMS on the first :data:`RULE_SEEDS` dev episodes is within 1% of
``substeps = 32``'s, and its dev metrics are re-scored there (a pick that leaves its
budget at its shipped substeps gives way to the next best trial).
"""

from __future__ import annotations

import math

import numpy as np

from lfdo_env import classical
from lfdo_env import metrics as lm
from lfdo_env.core.scenario import get_scenario
from lfdo_env.core.simulate import record
from lfdo_env.core.system import Batch, instantiate
from lfdo_env.envs.families import get_family
from lfdo_env.envs.families import refuse_test_seeds as refuse
from lfdo_env.errors import ConfigError, did_you_mean

DESIGNS = ("reference",) + classical.DESIGNS
"""``reference`` (the paper's controller over its whole gain vector) and the classical
designs of :data:`lfdo_env.classical.TABLE`."""
PAPER = {"k": 0.5, "l": 1.0, "tau": 1.0, "kv": 1.0, "f0_rate": 1.0, "f_rate": 1.0}
"""The paper's gain vector (its numerical study; kv, f0_rate, f_rate fixed at 1)."""

SPACES = {
    ("reference", 2): {"k": (0.1, 1024.0), "l": (0.25, 128.0), "tau": (0.01, 100.0),
                       "kv": (0.1, 64.0), "f0_rate": (0.1, 32.0), "f_rate": (0.1, 32.0)},
    ("reference", 1): {"k": (0.1, 128.0), "l": (0.25, 128.0), "tau": (0.01, 100.0),
                       "f0_rate": (0.1, 32.0)},
    **{(d.name, order): box for d in classical.TABLE for order, box in d.space.items()},
}
"""Log-uniform search boxes per (design, order): the paper's controller's here, each
classical design's its :attr:`~lfdo_env.classical.Design.space`. Their tops are where RK4
at 16 substeps per 50 ms control step still integrates the loop (e.g. first order ``k
lambda_max(H) h`` below 2.79): the ``free`` picks sit at that edge, a limit of the sampled
plant, not of the controller."""

METRICS = {"total": "total_effort", "track": "tracking_effort", "peak": "peak_u_transient"}
"""Budget metric -> score key."""
BUDGETS = {"total": (1.0, 1.1, 1.2, 1.5, 2.0), "track": (1.0, 1.1, 1.2, 1.5, 2.0),
           "peak": (1.0, 1.5, 2.0)}
"""The budget ratios of the paper controller's front (plus ``free``, no budget)."""
DESIGN_BUDGETS = {"total": (1.2, 1.5, 2.0), "track": (1.2,), "peak": ()}
"""The budgets of every classical design's front (ADRC, LQR; plus ``free``)."""
FAMILY_BUDGET = ("total", 1.2)
"""Per-family tuning: the paper's controller, total effort <= 1.2x the paper gains' on that
family's dev episodes."""
ROBUSTNESS = ("noisy", "delayed", "switching", "directed", "uncertain-gain", "compound")
SEARCH_SUBSTEPS = (1, 4, 16)
RULE_SUBSTEPS = (1, 2, 4, 8, 16)
RULE_REFERENCE = 32
RULE_SEEDS = 4
RULE_TOLERANCE = 0.01
SCORE_METRICS = tuple(m for m in lm.METRICS if m.tuner)
"""lfdo-eval's metrics the tuner scores (:data:`lfdo_env.metrics.METRICS` marked ``tuner``)."""
SCORE_KEYS = tuple(m.tuner for m in SCORE_METRICS) + ("diverged",)
RESULT_KEYS = SCORE_KEYS + ("substeps",)
"""What a trial reports and the trials' record keeps."""

def budget_name(metric: str | None, ratio: float | None) -> str:
    """``"total1.2"``, ``"track1"``, ``"peak1.5"`` or ``"free"`` (no budget)."""
    return "free" if metric is None else f"{metric}{ratio:g}"


def policy_name(design: str, metric, ratio, family: str = "train") -> str:
    """The registry name of a pick: ``reference-tuned`` is the 1.2x total-effort point of
    the paper's controller, ``reference-tuned@track1.2`` another budget,
    ``reference-tuned-noisy`` a family's; ``adrc-tuned``, ``lqr-tuned`` likewise."""
    stem = f"{design}-tuned" + ("" if family == "train" else f"-{family}")
    b = budget_name(metric, ratio)
    return stem if b == "total1.2" else f"{stem}@{b}"


def refuse_test_seeds(seeds, what: str = "seeds") -> None:
    """ConfigError naming ``what`` if any of ``seeds`` is a sealed test seed: the protocol's
    check, :func:`lfdo_env.envs.families.refuse_test_seeds`."""
    refuse(what, seeds)


# -- the designs' options ------------------------------------------------------------------
def options(design: str, order: int, params: dict) -> dict:
    """The ``make_env`` options (``controller`` and scenario gains) of ``params`` (a point
    of :data:`SPACES`, or a part of one: the paper's values fill the rest for
    ``reference``; a classical design's point goes through
    :func:`lfdo_env.classical.point_options`)."""
    if design not in DESIGNS:
        raise ConfigError(f"design: unknown {design!r}{did_you_mean(design, DESIGNS)}; expected "
                          f"one of {list(DESIGNS)}")
    if design != "reference":
        return classical.point_options(design, order, params)
    p = dict(params)
    bad = sorted(set(p) - set(SPACES[("reference", order)]) - {"substeps"})
    if bad:
        raise ConfigError(f"{bad[0]}: not a gain of the order-{order} reference")
    return {"controller": "reference", **{g: float(v) for g, v in p.items()}}


def paper_params(design: str, order: int) -> dict:
    """The design's point nearest the paper's gains (the broad search's first point):
    reference: the paper's vector; a classical design: its
    :attr:`~lfdo_env.classical.Design.start` (its untuned defaults)."""
    if design == "reference":
        return {g: PAPER[g] for g in SPACES[("reference", order)]}
    return dict(classical.get_design(design).start[order])


def k_line(design: str, order: int, ks=None) -> list:
    """Initial points: the one-dimensional sweep of ``k`` alone (others at the paper's),
    so that the search starts from what a 1-D sweep finds (reference only)."""
    if design != "reference":
        return []
    ks = ks if ks is not None else [2.0 ** (j / 2) for j in range(-2, 19 if order == 2 else 15)]
    return [{**paper_params(design, order), "k": float(k)} for k in ks]


# -- the score ------------------------------------------------------------------------------
def dev_batch(order: int, opts: dict, seeds, family: str = "train", substeps: int = 1):
    """The core Batch of episodes ``seeds`` of ``family`` (on the paper base of ``order``)
    under ``opts`` (:func:`options`): episode ``j`` is what ``make_env("paper",
    family=family, order=order, controller=..., **gains).reset(seed=seeds[j])`` plays."""
    o = dict(opts)
    controller = o.pop("controller", "reference")
    o["substeps"] = int(o.get("substeps", substeps))
    base = get_scenario("paper", order=order, **o)
    fam = get_family(family)
    insts = []
    for s in seeds:
        rng = np.random.default_rng(s)
        insts.append(instantiate(fam.sample(rng, base), rng))
    return Batch(insts, controller=controller), base.n_steps


def episode_scores(tr) -> dict:
    """One trajectory's metrics (:data:`SCORE_KEYS`; the module docstring): lfdo-eval's
    values of :data:`SCORE_METRICS` (:func:`lfdo_env.metrics.metric_values`) under the
    tuner's names, and whether it diverged."""
    got = lm.metric_values(tr, SCORE_METRICS)
    return {**{m.tuner: got[m.name] for m in SCORE_METRICS}, "diverged": bool(tr.diverged)}


def score(design: str, order: int, params: dict, seeds, family: str = "train",
          substeps: int | None = None, allow_test: bool = False) -> dict:
    """Mean metrics of ``params`` over the dev episodes ``seeds`` (module docstring) in one
    batched call. ``substeps``: fixed, or None for the search's rule (1, then 4 and 16
    while an episode diverges). Returns the means (``inf`` when any episode diverged),
    ``diverged`` (count), ``substeps`` and ``per_episode`` rows. Sealed test seeds are a
    ConfigError (:func:`refuse_test_seeds`) unless ``allow_test`` (only the final check of
    benchmarks/one_d_check.py, whose output no decision reads)."""
    seeds = list(seeds)
    if not allow_test:
        refuse_test_seeds(seeds)
    opts = options(design, order, params)
    tries = SEARCH_SUBSTEPS if substeps is None else (int(substeps),)
    for s in tries:
        batch, n_steps = dev_batch(order, opts, seeds, family, substeps=s)
        per = [episode_scores(tr) for tr in record(batch, n_steps)]
        div = sum(p["diverged"] for p in per)
        if div == 0:
            break
    out = {k: (math.inf if div else float(np.mean([p[k] for p in per])))
           for k in SCORE_KEYS[:-1]}
    out.update(diverged=int(div), substeps=int(s), per_episode=per)
    return out


def substeps_rule(design: str, order: int, params: dict, seeds, family: str = "train") -> int:
    """The shipped substeps of a pick: the smallest of :data:`RULE_SUBSTEPS` whose mean RMS
    on ``seeds[:RULE_SEEDS]`` is within 1% of ``substeps = 32``'s (32 if none is)."""
    few = list(seeds)[:RULE_SEEDS]
    ref = score(design, order, params, few, family, substeps=RULE_REFERENCE)["rms"]
    for s in RULE_SUBSTEPS:
        r = score(design, order, params, few, family, substeps=s)["rms"]
        if math.isfinite(r) and math.isfinite(ref) and abs(r - ref) <= RULE_TOLERANCE * ref:
            return s
    return RULE_REFERENCE


def feasible(row: dict, paper: dict, metric, ratio) -> bool:
    """No divergence and, for a budget, ``row[metric] <= ratio * paper[metric]``."""
    if row.get("diverged", 1) or not math.isfinite(row.get("rms", math.inf)):
        return False
    return metric is None or row[METRICS[metric]] <= ratio * paper[METRICS[metric]]


def ranked(rows: list, paper: dict, metric, ratio) -> list:
    """The feasible ``rows`` by mean RMS (ties: the earlier trial)."""
    ok = [r for r in rows if feasible(r, paper, metric, ratio)]
    return sorted(ok, key=lambda r: r["rms"])


def objective(row: dict, paper: dict, metric, ratio, weight: float = 10.0) -> float:
    """What a budget's refinement minimises: ``log rms`` plus ``weight x log`` of the
    budget excess (0 inside it); a diverged trial scores ``log(1e4)``."""
    if row.get("diverged", 1) or not math.isfinite(row.get("rms", math.inf)):
        return math.log(1e4)
    val = math.log(row["rms"])
    if metric is not None:
        m = row[METRICS[metric]] / (ratio * paper[METRICS[metric]])
        val += weight * max(0.0, math.log(m))
    return val


def trust_region(design: str, order: int, centre: dict, factor: float = 8.0) -> dict:
    """A refinement's box: ``centre / factor .. centre * factor`` per parameter, inside
    the design's :data:`SPACES` box."""
    box = SPACES[(design, order)]
    out = {}
    for g, (lo, hi) in box.items():
        c = min(max(centre[g], lo), hi)
        a, b = max(lo, c / factor), min(hi, c * factor)
        out[g] = (a, b) if b > a else (lo, hi)
    return out


def finalise(design: str, order: int, rows: list, paper: dict, metric, ratio, seeds,
             family: str = "train", tries: int = 3) -> dict | None:
    """The pick of a budget: the best feasible trial whose re-score at its shipped substeps
    (:func:`substeps_rule`) stays feasible (the next best otherwise, ``tries`` at most).
    Returns ``{"params", "substeps", "dev"}`` or None."""
    for row in ranked(rows, paper, metric, ratio)[:tries]:
        params = {g: row[g] for g in SPACES[(design, order)]}
        s = substeps_rule(design, order, params, seeds, family)
        dev = score(design, order, params, seeds, family, substeps=s)
        if feasible(dev, paper, metric, ratio):
            return {"params": params, "substeps": s, "dev": public(dev)}
    return None


def public(sc: dict) -> dict:
    """A score without its per-episode rows (what the JSON records)."""
    return {k: sc[k] for k in SCORE_KEYS + ("substeps",) if k in sc}
