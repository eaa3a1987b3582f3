"""The final training of the shipped residuals: every command, run and shipped by one script.

    python -m lfdo_env.baselines.final_training list              # the commands, one per line
    python -m lfdo_env.baselines.final_training run --workers 2   # run those not finished yet
    python -m lfdo_env.baselines.final_training ship              # copy the runs into models/

Each shipped seed is one independent run of the whole pipeline (a single ``lfdo-train`` run
from a fresh network: nothing is shared between seeds but the recipe), so the spread over
seeds that ``lfdo-eval`` reports is the method's variance. Two recipes on two bases:

- ``residual-ppo`` / ``residual-ppo-lqr``: ``lfdo-train``'s defaults on the ``train``
  family, on the paper's controller / on ``lqr-tuned``, the strongest classical controller
  of the dev ranking (``--controller lqr-tuned``);
- ``residual-ppo-robust`` / ``residual-ppo-robust-lqr``: the same on the equal mixture of
  ``train`` and every robustness family (:data:`ROBUST_FAMILY`: the recalibrated axes,
  ``compound``, the link attacks, the Byzantine follower and the nonlinear followers), with
  the datasheet observations (``--obs-specs``), per-episode reward normalisation by the
  base controller's own cost (``--reward-norm reference``) and frozen observation statistics
  of the clean family (``--obs-norm train``): the recipe of the earlier robust residual.

``residual-ppo`` (five seeds per order) was trained before the families were recalibrated;
``train``'s draws did not change (the same scenarios and observations on 50 seeds each of
``train``, ``heldout``, ``ood-large`` and ``ood-fast`` before and after commit 96ebcfb), so
its runs are kept and not listed here. Every other policy gets :data:`SEEDS` per order.
No choice here read test seeds: the recipe is ``lfdo-train``'s and the earlier robust
residual's, unchanged, and the seed count is the protocol's minimum of three pipelines.
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROBUST_FAMILY = ("train+directed+switching+noisy+delayed+uncertain-gain+compound+attack-links"
                 "+attack-ramp+byzantine+nonlinear")
"""The robust residuals' training mixture: ``train`` and every robustness family of
``lfdo-eval --suite robustness`` (the same set, ``tests/test_final_training.py``), in the
order the shipped runs used (a mixture's order decides which env draws which family)."""
SEEDS = (0, 1, 2)
ROBUST = ("--family", ROBUST_FAMILY, "--reward-norm", "reference", "--obs-specs",
          "--obs-norm", "train")
RECIPES = {
    "residual-ppo-lqr": ("--controller", "lqr-tuned"),
    "residual-ppo-robust": ROBUST,
    "residual-ppo-robust-lqr": ("--controller", "lqr-tuned") + ROBUST,
}
"""Policy name -> the ``lfdo-train`` flags beside ``--order``, ``--seed`` and ``--out``."""
MODELS = Path(__file__).resolve().parent / "models"


def commands(runs: Path = Path("runs")) -> list:
    """``(name, order, seed, out, argv)`` of every final-training run, in the order they run
    (order 2 first: the families are second order)."""
    out = []
    for order in (2, 1):
        for seed in SEEDS:
            for name, flags in RECIPES.items():
                run = runs / f"{name}-order{order}-seed{seed}"
                argv = (["lfdo-train", "--order", str(order), "--seed", str(seed)]
                        + [str(f) for f in flags] + ["--out", str(run), "--no-progress-bar"])
                out.append((name, order, seed, run, argv))
    return out


def run(workers: int, runs: Path) -> int:
    """Run every command whose ``OUT/model.zip`` is missing, ``workers`` at a time; each
    run's output goes to ``OUT.log``. Returns the number of failed runs."""
    todo = [c for c in commands(runs) if not (c[3] / "model.zip").is_file()]
    runs.mkdir(parents=True, exist_ok=True)

    def one(c) -> int:
        with open(f"{c[3]}.log", "w") as log:
            print("start", shlex.join(c[4]), flush=True)
            rc = subprocess.call(c[4], stdout=log, stderr=subprocess.STDOUT)
            print(f"end rc={rc}", c[3], flush=True)
            return rc

    with ThreadPoolExecutor(max(1, workers)) as pool:
        return sum(rc != 0 for rc in pool.map(one, todo))


def ship(runs: Path, models: Path = MODELS, orders=(1, 2)) -> list:
    """Copy each finished run of ``orders`` (its ``model.zip`` and ``config.json``, with
    its ``command`` added) to ``models/NAME-order<k>-seed<s>.zip`` / ``.json``, after
    removing that name's earlier files of those orders; refuses while any run of a name
    and order is missing."""
    done = []
    for name in RECIPES:
        cmds = [c for c in commands(runs) if c[0] == name and c[1] in orders]
        missing = [str(c[3]) for c in cmds if not (c[3] / "model.zip").is_file()]
        if missing:
            raise SystemExit(f"ship: {name} has unfinished runs: {missing}")
        for old in models.glob(f"{name}-order*-seed*.*"):
            stem, rest = old.stem.rsplit("-order", 1)
            if stem == name and int(rest.split("-seed")[0]) in orders:
                old.unlink()
        for _, order, seed, run_dir, argv in cmds:
            stem = models / f"{name}-order{order}-seed{seed}"
            cfg = json.loads((run_dir / "config.json").read_text())
            cfg["command"] = shlex.join(argv)
            shutil.copyfile(run_dir / "model.zip", f"{stem}.zip")
            Path(f"{stem}.json").write_text(json.dumps(cfg, indent=1) + "\n")
            done.append(stem.name)
    return done


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m lfdo_env.baselines.final_training",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("what", choices=("list", "run", "ship"))
    p.add_argument("--workers", type=int, default=1, help="runs at once (default: 1)")
    p.add_argument("--runs", type=Path, default=Path("runs"), help="run folders (default: runs)")
    p.add_argument("--order", type=int, choices=(1, 2), nargs="+", default=[1, 2],
                   help="ship only these orders (default: both)")
    a = p.parse_args(argv)
    if a.what == "list":
        for c in commands(a.runs):
            print(shlex.join(c[4]))
        return 0
    if a.what == "run":
        return 1 if run(a.workers, a.runs) else 0
    for stem in ship(a.runs, orders=tuple(a.order)):
        print("shipped", stem)
    return 0


if __name__ == "__main__":
    sys.exit(main())
