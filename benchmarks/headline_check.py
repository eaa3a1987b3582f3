"""A reviewer's check of the README's headline: the headline pair of
``docs/data/default/summary.json`` on ``heldout`` episodes that no docs run used (dev split,
indices 1000-1099 of ``DEV_SEEDS``, the range of the independent audit), with the same
paired statistic (ratio of means over episodes, episodes resampled; a learned policy's
training seeds averaged per episode). Compare its interval with the README's::

    python benchmarks/headline_check.py
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lfdo_env.baselines import evaluate as ev
from lfdo_env.baselines.evaluation.policies import train_seeds

SEEDS = range(1000, 1100)


def main() -> None:
    summary = json.loads((Path(__file__).resolve().parents[1] / "docs" / "data" / "default"
                          / "summary.json").read_text())
    learned, classical = summary["headline"]["learned"], summary["headline"]["classical"]
    jobs = [ev.Job(classical, "heldout", k, None, split="dev") for k in SEEDS]
    jobs += [ev.Job(learned, "heldout", k, ts, split="dev") for ts in train_seeds(learned, 2)
             for k in SEEDS]
    per: dict = {}
    for r in ev.run_jobs(jobs, workers=1, progress=False):
        per.setdefault(r["policy"], {}).setdefault(int(r["seed"]), []).append(
            float(r["rms_error"]))
    x = np.array([np.mean(per[learned][s]) for s in SEEDS])
    y = np.array([per[classical][s][0] for s in SEEDS])
    idx = np.random.default_rng(0).integers(0, len(x), (2000, len(x)))
    boot = x[idx].mean(1) / y[idx].mean(1)
    stated = summary["paired"][f"{learned}/{classical}"]["heldout"]["rms_error"]
    print(f"{learned} / {classical} on heldout, DEV_SEEDS indices {SEEDS.start}-"
          f"{SEEDS.stop - 1}: {x.mean() / y.mean():.3f} [{np.quantile(boot, 0.025):.3f}, "
          f"{np.quantile(boot, 0.975):.3f}], P(learned better) {np.mean(x < y):.2f}; the "
          f"README's (test split): {stated['ratio']} [{stated['ci_low']}, "
          f"{stated['ci_high']}], P {stated['poi']}")


if __name__ == "__main__":
    main()
