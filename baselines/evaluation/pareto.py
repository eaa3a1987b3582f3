"""The effort/error Pareto front of the classical controller: ``reference`` with k swept
over :data:`PARETO_KS` on the evaluation's episodes (``pareto.csv``, ``pareto.png``)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .jobs import FIXED

PARETO_KS = tuple(float(k) for k in np.geomspace(0.25, 64.0, 9))
"""The gains k of the sweep: 0.25, 0.5 (the paper's), 1, ..., 64 (log-spaced, x2)."""
CHUNK = 16
"""Episodes (each with every k) per batched run of :func:`pareto_sweep`."""
PARETO_COLUMNS = ("scenario", "k", "l", "tau", "episodes", "diverged", "rms_error",
                  "rms_error_std", "effort", "effort_std", "peak_u", "peak_u_std")


def pareto_sweep(scenarios: list, n_seeds: int, ks=PARETO_KS, split: str = "dev") -> list:
    """The paper's controller (``reference``) with k swept over ``ks``, l and tau at the
    scenario's values (the paper's l = 1, tau = 1), on the same episodes as the
    evaluation: one row per (scenario, k) with the mean over episodes of RMS error,
    effort and peak |u| (same definitions as ``results.csv``). Every (episode, k) of a
    scenario runs in one :class:`~lfdo_env.core.system.Batch`: the family draw and the
    signals' random parts use the env's stream (``default_rng(seed)``), so the row at
    the scenario's own k equals the ``reference`` rows. ``split``: the families' seeds
    (``lfdo_env.envs.families.split_seeds``; ``dev``, the default, the seeds it has always
    used). The episodes run in chunks of :data:`CHUNK` (memory)."""
    import copy

    import lfdo_env as L
    from lfdo_env.core.simulate import record
    from lfdo_env.core.system import Batch, instantiate
    from lfdo_env.envs.families import get_family, split_seeds

    rows = []
    for scen in scenarios:
        insts, tags = [], []
        if scen in FIXED:
            draws = [(None, L.get_scenario(scen), np.random.default_rng(0))]
        else:
            fam, base = get_family(scen), L.get_scenario("paper")
            seeds = split_seeds(split, scen)
            draws = []
            for k in range(n_seeds):
                rng = np.random.default_rng(seeds[k])
                draws.append((k, fam.sample(rng, base), rng))
        for _ep, sc, rng in draws:
            for kk in ks:  # each gain from the same stream state: the same signals
                insts.append(instantiate(L.get_scenario(sc, k=float(kk)), copy.deepcopy(rng)))
                tags.append(kk)
        sc0 = draws[0][1]
        per: dict = {}
        step = CHUNK * len(ks)
        trajs = (tr for c in range(0, len(insts), step)
                 for tr in record(Batch(insts[c:c + step], controller="reference"), sc0.n_steps))
        for kk, tr in zip(tags, trajs, strict=False):
            err = np.linalg.norm(tr.x - tr.x0[:, None], axis=-1)
            u2 = (tr.u ** 2).sum(axis=-1)
            per.setdefault(kk, []).append((
                float(np.sqrt(np.mean(err ** 2))),
                float(((u2[:-1] + u2[1:]) * (sc0.dt / 2)).sum(axis=0).mean()),
                float(np.sqrt(u2.max())), tr.diverged))
        for kk in ks:
            v = np.array([p[:3] for p in per[kk]])
            rows.append(dict(scenario=scen, k=kk, l=float(sc0.l), tau=float(np.mean(sc0.tau_vec)),
                             episodes=len(v), diverged=sum(p[3] for p in per[kk]),
                             rms_error=v[:, 0].mean(), rms_error_std=v[:, 0].std(),
                             effort=v[:, 1].mean(), effort_std=v[:, 1].std(),
                             peak_u=v[:, 2].mean(), peak_u_std=v[:, 2].std()))
    return rows


def write_pareto(rows: list, path: Path) -> None:
    import io

    from lfdo_env.checkpoints import atomic_write_text

    buf = io.StringIO()
    wr = csv.DictWriter(buf, fieldnames=PARETO_COLUMNS)
    wr.writeheader()
    for r in rows:
        wr.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    atomic_write_text(path, buf.getvalue())
