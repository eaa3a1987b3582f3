"""The error/effort Pareto fronts of the classical controllers on the evaluation's episodes
(``pareto.csv``, ``pareto.png``): ``reference`` with k alone swept over :data:`PARETO_KS`
(front ``k-sweep``), and every tuned classical policy of ``classical-tuned.json`` (front
``reference``: the paper's controller over its whole gain vector, one point per budget;
``adrc``, ``lqr``: the tuned designs; ``family``: a robustness family's own gains, on that
family only)."""

from __future__ import annotations

import copy
import csv
import io
from pathlib import Path

import numpy as np

import lfdo_env as L
from lfdo_env import metrics as lm
from lfdo_env.checkpoints import atomic_write_text
from lfdo_env.classical import tuned_policies, tuned_policy_options
from lfdo_env.core.simulate import record
from lfdo_env.core.system import Batch, instantiate
from lfdo_env.envs.families import get_family, split_seeds

from .jobs import FIXED

PARETO_KS = tuple(float(k) for k in np.geomspace(0.25, 64.0, 9))
"""The gains k of the sweep: 0.25, 0.5 (the paper's), 1, ..., 64 (log-spaced, x2)."""
METRICS = tuple(m.name for m in lm.METRICS if m.pareto)
"""Per row, the mean and std over episodes of the metrics of
:data:`lfdo_env.metrics.METRICS` marked ``pareto`` (results.csv's functions): RMS tracking
error, total effort ``mean_i int |u_i|^2 dt``, tracking effort ``mean_i int |g_i u_i + f_i
- u_0 - f_0|^2 dt``, peak ``|u_i|`` over the episode and over its first 10%."""
PARETO_COLUMNS = (("scenario", "front", "policy", "budget", "k", "l", "tau", "substeps",
                   "episodes", "diverged")
                  + tuple(c for m in METRICS for c in (m, m + "_std")))
PARETO_TUNED_SEEDS = 32
"""The tuned policies' rows use the first ``min(n_seeds, 32)`` episodes of a family (the
k-sweep all ``n_seeds``): some run at 16 physics sub-steps, and lfdo-eval's main job has a
time budget."""


def _draws(scen: str, n_seeds: int, split: str = "dev"):
    if scen in FIXED:
        return [(L.get_scenario(scen), np.random.default_rng(0))]
    fam, base = get_family(scen), L.get_scenario("paper")
    seeds = split_seeds(split, scen)  # the evaluation's split (dev: the seeds it always used)
    out = []
    for k in range(n_seeds):
        rng = np.random.default_rng(seeds[k])
        out.append((fam.sample(rng, base), rng))
    return out


def _rollout(draws, controller: str, options_list: list) -> list:
    """Per options dict, the per-episode metrics of every draw; one Batch per distinct
    ``substeps`` (a batch shares it)."""
    metrics = [lm.get_metric(m) for m in METRICS]
    out = [[] for _ in options_list]
    by_sub: dict = {}
    for i, opts in enumerate(options_list):
        by_sub.setdefault(int(opts.get("substeps", 1)), []).append(i)
    for idx in by_sub.values():
        insts, tags = [], []
        for sc, rng in draws:
            for i in idx:  # each option set from the same stream state: the same signals
                insts.append(instantiate(L.get_scenario(sc, **options_list[i]),
                                         copy.deepcopy(rng)))
                tags.append(i)
        trajs = record(Batch(insts, controller=controller), draws[0][0].n_steps)
        for i, tr in zip(tags, trajs, strict=True):
            out[i].append({**lm.metric_values(tr, metrics), "diverged": bool(tr.diverged)})
    return out


def _row(scen, front, policy, budget, opts, per) -> dict:
    v = {m: np.array([p[m] for p in per]) for m in METRICS}
    row = dict(scenario=scen, front=front, policy=policy, budget=budget,
               k=float(opts.get("k", 0.5)), l=float(opts.get("l", 1.0)),
               tau=float(np.mean(opts.get("tau", 1.0))), substeps=int(opts.get("substeps", 1)),
               episodes=len(per), diverged=sum(p["diverged"] for p in per))
    for m in METRICS:
        row[m], row[m + "_std"] = float(v[m].mean()), float(v[m].std())
    return row


def tuned_fronts(scen: str, order: int) -> list:
    """``(front, policy, budget, options)`` of the tuned classical policies shown on
    ``scen`` (of ``order``): every ``train`` entry of ``classical-tuned.json`` with gains for
    ``order``, and the per-family entry of ``scen`` itself."""
    out = []
    for name, e in tuned_policies().items():
        if str(order) not in e["orders"] or e["family"] not in ("train", scen):
            continue
        front = e["design"] if e["family"] == "train" else "family"
        out.append((front, name, e["budget"]["name"], tuned_policy_options(name, order)))
    return out


def pareto_sweep(scenarios: list, n_seeds: int, ks=PARETO_KS, tuned: bool = True,
                 split: str = "dev") -> list:
    """The fronts on the evaluation's episodes, one row per (scenario, point) with the mean
    and std over episodes of :data:`METRICS` (same definitions as ``results.csv``; the
    draws use the env's stream, ``default_rng(seed)``, so the k-sweep's row at the
    scenario's own k equals the ``reference`` rows): the ``k-sweep`` (``reference``, k
    over ``ks``, l and tau at the scenario's), then with ``tuned`` every tuned classical
    policy (:func:`tuned_fronts`) on the first ``min(n_seeds, 32)`` episodes."""
    rows = []
    for scen in scenarios:
        draws = _draws(scen, n_seeds, split)
        sc0 = draws[0][0]
        opts = [{"k": float(k)} for k in ks]
        for o, per in zip(opts, _rollout(draws, "reference", opts), strict=True):
            rows.append(_row(scen, "k-sweep", "reference", "", {**o, "l": float(sc0.l),
                                                                "tau": sc0.tau_vec}, per))
        if not tuned:
            continue
        order = L.get_scenario(scen).order if scen in FIXED else 2
        few = draws[:PARETO_TUNED_SEEDS]
        pts = tuned_fronts(scen, order)
        for controller in dict.fromkeys(p[3]["controller"] for p in pts):
            mine = [p for p in pts if p[3]["controller"] == controller]
            opts = [{k: v for k, v in p[3].items() if k != "controller"} for p in mine]
            for (front, name, budget, _), o, per in zip(mine, opts,
                                                        _rollout(few, controller, opts),
                                                        strict=True):
                rows.append(_row(scen, front, name, budget, o, per))
    return rows


def write_pareto(rows: list, path: Path) -> None:
    buf = io.StringIO()
    wr = csv.DictWriter(buf, fieldnames=PARETO_COLUMNS, extrasaction="ignore")
    wr.writeheader()
    for r in rows:
        wr.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    atomic_write_text(path, buf.getvalue())
