"""Tracking error against measurement noise and against communication delay, per policy.

The README's robustness figure: the held-out family (``heldout``, second order, 5 followers)
with one axis turned up at a time, every other axis off, for the paper's controller
(``reference``), the tuned ones (``reference-tuned``, ``lqr-tuned``) and every shipped
training seed of the residuals on both bases (``residual-ppo``, ``residual-ppo-robust``,
``residual-ppo-lqr``, ``residual-ppo-robust-lqr``).
Each point is the mean RMS tracking error over the episodes (and training seeds) with a
95% bootstrap interval over episodes; a diverged episode is drawn as a cross at the top of
the panel and counted in the CSV. Episodes run through
``lfdo-eval``'s own episode code (:func:`lfdo_env.baselines.evaluate.run_jobs`), so the numbers are
the evaluation's.

    python examples/robustness_curves.py                  # docs/img/robustness_axes.png
    python examples/robustness_curves.py --n-seeds 3 --out /tmp/rc   # quicker
"""

from __future__ import annotations

import argparse
import csv
import os
from pathlib import Path

import numpy as np

from lfdo_env.checkpoints import SHIPPED

NOISE = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0)
DELAY_STEPS = (0, 1, 2, 4, 6, 8)
POLICIES = ("reference", "reference-tuned", "lqr-tuned", "residual-ppo", "residual-ppo-robust",
            "residual-ppo-lqr", "residual-ppo-robust-lqr")


def jobs_for(axis: str, level: float, n_seeds: int, gains) -> list:
    from lfdo_env.baselines import evaluate as ev

    over = (("noise_std", level),) if axis == "noise_std" else (("delay", level * 0.05),)
    jobs = []
    for pol in POLICIES:
        seeds = ev.train_seeds(pol, 2) if pol in SHIPPED else [None]
        for ts in seeds:
            for k in range(n_seeds):
                jobs.append(ev.Job(pol, "heldout", k, ts, gains if pol == ev.TUNED else (),
                                   over if level else ()))
    return jobs


def mean_ci(x, reps: int = 2000, seed: int = 0):
    x = np.asarray(x, float)
    rng = np.random.default_rng(seed)
    boots = rng.choice(x, size=(reps, len(x))).mean(axis=1)
    return float(x.mean()), float(np.quantile(boots, 0.025)), float(np.quantile(boots, 0.975))


def main(argv=None) -> None:
    from lfdo_env.baselines import evaluate as ev

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n-seeds", type=int, default=5, help="held-out episodes per point")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--out", default="docs/img/robustness_axes.png", help="figure path")
    args = p.parse_args(argv)
    gains = ev.tuned_gains(ev.tuned_path()) or ()
    out = Path(args.out)
    records = []
    for axis, levels in (("noise_std", NOISE), ("delay_steps", DELAY_STEPS)):
        for level in levels:
            rows = ev.run_jobs(jobs_for(axis, level, args.n_seeds, gains), args.workers,
                               progress=False)
            for pol in POLICIES:
                mine = [r for r in rows if r["policy"] == pol]
                ok = [r["rms_error"] for r in mine if r.get("status") == "ok"]
                div = sum(1 for r in mine if r.get("status") != "ok")
                m, lo, hi = mean_ci(ok) if ok else (float("nan"),) * 3
                records.append(dict(axis=axis, level=level, policy=pol, episodes=len(mine),
                                    not_ok=div, rms_mean=m, ci_low=lo, ci_high=hi))
                print(f"{axis:11s} {level:5g}  {pol:16s} rms {m:8.3f} [{lo:.3f}, {hi:.3f}]"
                      f"  not ok {div}/{len(mine)}", flush=True)
    csv_path = out.with_suffix(".csv")
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    with open(csv_path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(records[0]))
        w.writeheader()
        w.writerows(records)
    figure(records, out)
    print("wrote", out, "and", csv_path)


def figure(records: list, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    labels = {"noise_std": "measurement noise std (every channel)",
              "delay_steps": "communication delay (control steps of 0.05 s)"}
    for ax, axis in zip(axes, labels, strict=False):
        for pol in POLICIES:
            rs = [r for r in records if r["axis"] == axis and r["policy"] == pol]
            x = np.array([r["level"] for r in rs])
            m = np.array([r["rms_mean"] for r in rs])
            lo = np.array([r["ci_low"] for r in rs])
            hi = np.array([r["ci_high"] for r in rs])
            line, = ax.plot(x, m, marker="o", ms=3, label=pol)
            ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2)
            bad = [r["level"] for r in rs if r["not_ok"]]
            if bad:
                ax.plot(bad, [ax.get_ylim()[1]] * len(bad), "x", color=line.get_color())
        ax.set_yscale("log")
        ax.set(xlabel=labels[axis], ylabel="RMS tracking error")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("heldout family, second order: one axis at a time (mean, 95% CI over "
                 "episodes and training seeds)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
