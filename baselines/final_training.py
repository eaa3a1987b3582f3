"""The final training of the shipped residuals: every command, run, selected and shipped here.

    python -m lfdo_env.baselines.final_training list              # the commands, one per line
    python -m lfdo_env.baselines.final_training run --workers 2   # run those not finished yet
    python -m lfdo_env.baselines.final_training select            # score every checkpoint
    python -m lfdo_env.baselines.final_training ship              # copy the selected ones
    python -m lfdo_env.baselines.final_training curves            # docs/img/learning_curves_*

Each shipped seed is one independent run of the whole pipeline (a single ``lfdo-train`` run
from a fresh network, then model selection on validation seeds: nothing is shared between
seeds but the recipe), so the spread over seeds that ``lfdo-eval`` reports is the method's
variance. The recipe (leader_follower_v1, docs/pilots.md for the dev pilots that fixed it):
``lfdo-train``'s defaults (the ``log-tracking`` reward, a zero-initialised residual, the
critic warm-up, ``--residual-scale auto``) plus the error integral (``--obs-integral``),
:data:`STEPS` follower-steps with a checkpoint every :data:`CHECKPOINT_EVERY`; five policies:

- ``residual-ppo-lqr`` / ``residual-ppo``: on ``lqr-tuned`` (the strongest classical
  controller of the dev ranking, the headline) / on the paper's controller, ``train`` family;
- ``residual-ppo-robust-lqr`` / ``residual-ppo-robust``: the same bases on the equal mixture
  of ``train`` and every robustness family (:data:`ROBUST_FAMILY`), with the datasheet
  observations (``--obs-specs``) and frozen observation statistics of the clean family
  (``--obs-norm train``). The v1 reward needs no per-episode normalisation (its return
  lies in one range on every family: docs/reward.md).
- ``residual-ppo-ug``: the clean recipe on ``reference-tuned-uncertain-gain``, the
  strongest classical controller of most robustness families on development seeds (the
  dev ranking and pilots U1/U2 of docs/pilots.md); order 2 only, the one order its base
  was tuned for.
- ``residual-ppo-directed``: the clean recipe on ``reference-tuned-directed`` (the dev
  strongest of ``directed`` and ``compound``), trained on the equal mixture of ``train``
  and ``directed`` (pilot D1 of docs/pilots.md); order 2 only, like its base.

**Selection** (``select``, :mod:`lfdo_env.baselines.selection`): every checkpoint and the
final model of a run are scored on :data:`SELECT_EPISODES` validation episodes
(``VALIDATION_SEEDS``) of each family of :data:`SELECT_FAMILIES`, paired with the zero
residual; ``ship`` copies the candidate with the lowest geometric-mean ratio. When no
candidate beats the zero residual the lowest checkpoint is shipped all the same (the
pipeline count stays three) and its ``.json`` says ``better_than_base: false``, which the
model card prints. The rule was fixed before the final runs; nothing here reads test seeds.

Order 2 is the benchmark's (every family is second order); order 1 (the main job's
``paper-first-order`` scenario) is retrained with the same recipe for the two clean-family
policies and the robust ones alike (:data:`ORDERS`), except ``residual-ppo-ug``, whose base
has order-2 gains only (:data:`ORDERS_OF`). ``--order`` and ``--policy`` limit
``run``, ``select`` and ``ship`` to some orders and policies (a retraining of some keeps
the other files).
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import shlex
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from lfdo_env.baselines.selection import (
    geomean,
    learning_curves,
    learning_curves_csv,
    read_csv,
    select,
)
from lfdo_env.checkpoints import check_zip, config_path, read_config
from lfdo_env.errors import ConfigError
from lfdo_env.shipped import ship_aside

ROBUST_FAMILY = ("train+directed+switching+noisy+delayed+uncertain-gain+compound+attack-links"
                 "+attack-ramp+byzantine+nonlinear")
"""The robust residuals' training mixture: ``train`` and every robustness family of
``lfdo-eval --suite robustness`` (the same set, ``tests/test_final_training.py``), in the
order the shipped runs used (a mixture's order decides which env draws which family)."""
SEEDS = (0, 1, 2)
ORDERS = (2, 1)
"""The orders every policy is trained in, with the same flags in both (the recipe was fixed
by the order-2 dev pilots before either order's final runs; the robust recipes' order-1
runs came a session after the others', ``--policy`` limiting the retraining)."""
STEPS = 12_000_000
CHECKPOINT_EVERY = 2_000_000
COMMON = ("--obs-integral", "--total-timesteps", str(STEPS), "--checkpoint-freq",
          str(CHECKPOINT_EVERY))
ROBUST = ("--family", ROBUST_FAMILY, "--obs-specs", "--obs-norm", "train")
RECIPES = {
    "residual-ppo-lqr": ("--controller", "lqr-tuned") + COMMON,
    "residual-ppo": COMMON,
    "residual-ppo-robust-lqr": ("--controller", "lqr-tuned") + COMMON + ROBUST,
    "residual-ppo-robust": COMMON + ROBUST,
    "residual-ppo-ug": ("--controller", "reference-tuned-uncertain-gain") + COMMON,
    "residual-ppo-directed": ("--controller", "reference-tuned-directed", "--family",
                              "train+directed") + COMMON,
}
"""Policy name -> the ``lfdo-train`` flags beside ``--order``, ``--seed`` and ``--out``."""
ORDERS_OF = {name: ORDERS for name in RECIPES} | {"residual-ppo-ug": (2,),
                                                  "residual-ppo-directed": (2,)}
"""The orders each policy is trained in: :data:`ORDERS`, but order 2 alone for a base tuned
on a second-order family only (``reference-tuned-uncertain-gain`` and
``reference-tuned-directed`` have no order-1 gains)."""
SELECT_FAMILIES = {name: ("train,ood-fast,ood-large" if "--family" not in RECIPES[name] else None)
                   for name in RECIPES}
"""The families each policy is selected on (None: the members of its training mixture)."""
SELECT_EPISODES = 64
MODELS = Path(__file__).resolve().parent / "models"


def commands(runs: Path = Path("runs"), orders=ORDERS, policies=None) -> list:
    """``(name, order, seed, out, argv)`` of every final-training run of ``orders`` (and of
    ``policies``, default every one of :data:`RECIPES`), in the order they run (order 2
    first: the families are second order)."""
    out = []
    for order in (o for o in ORDERS if o in orders):
        for seed in SEEDS:
            for name, flags in RECIPES.items():
                if (policies is not None and name not in policies) or order not in ORDERS_OF[name]:
                    continue
                run = runs / f"{name}-order{order}-seed{seed}"
                argv = (["lfdo-train", "--order", str(order), "--seed", str(seed)]
                        + [str(f) for f in flags] + ["--out", str(run), "--no-progress-bar"])
                out.append((name, order, seed, run, argv))
    return out


def run(workers: int, runs: Path, orders=ORDERS, policies=None) -> int:
    """Run every command of ``orders`` and ``policies`` whose ``OUT/model.zip`` is missing,
    ``workers`` at a time; each run's output goes to ``OUT.log``. Returns the number of
    failed runs."""
    todo = [c for c in commands(runs, orders, policies) if not (c[3] / "model.zip").is_file()]
    runs.mkdir(parents=True, exist_ok=True)

    def one(c) -> int:
        with open(f"{c[3]}.log", "w") as log:
            print("start", shlex.join(c[4]), flush=True)
            # this interpreter's lfdo-train (its venv need not be on PATH)
            cmd = [sys.executable, "-m", "lfdo_env.baselines.train_residual"] + c[4][1:]
            rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT)
            print(f"end rc={rc}", c[3], flush=True)
            return rc

    with ThreadPoolExecutor(max(1, workers)) as pool:
        return sum(rc != 0 for rc in pool.map(one, todo))


def select_runs(runs: Path, orders=ORDERS, policies=None) -> list:
    """Model selection (:func:`lfdo_env.baselines.selection.select`) of every finished run
    of ``orders`` and ``policies``; returns ``(run, validation)`` pairs."""
    done = []
    for name, _order, _seed, run_dir, _argv in commands(runs, orders, policies):
        if (run_dir / "model.zip").is_file():
            res = select(run_dir, families=SELECT_FAMILIES[name], n_episodes=SELECT_EPISODES)
            print(f"selected {run_dir}: {res['best']['checkpoint']} (geomean "
                  f"{res['best']['geomean']:.4g}, better than base: {res['better_than_base']})",
                  flush=True)
            done.append((run_dir, res))
    return done


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as exc:
        raise SystemExit(f"ship: {path} is unreadable or not JSON ({type(exc).__name__}: "
                         f"{exc}); rerun 'select'") from None


def chosen(run_dir: Path) -> tuple:
    """``(model path, validation dict)`` of a selected run: its best candidate, or when the
    zero residual won, its best checkpoint (lowest geometric mean) all the same."""
    path = run_dir / "validation.json"
    if not path.is_file():
        raise SystemExit(f"ship: {run_dir} has not been selected (run 'select' first)")
    val = _read_json(path)
    best = val.get("best") if isinstance(val, dict) else None
    best = best.get("checkpoint", "") if isinstance(best, dict) else ""
    if best is not None and (not isinstance(best, str) or not best):
        raise SystemExit(f"ship: {path} names no best checkpoint; rerun 'select'")
    if best is None:
        try:
            rows = read_csv(run_dir / "validation.csv")
        except (OSError, ValueError, KeyError) as exc:
            raise SystemExit(f"ship: {run_dir / 'validation.csv'} is unreadable "
                             f"({type(exc).__name__}: {exc}); rerun 'select'") from None
        if not rows:
            raise SystemExit(f"ship: {run_dir / 'validation.csv'} has no rows; rerun 'select'")
        by: dict = {}
        for r in rows:
            by.setdefault(r["checkpoint"], []).append(r)
        best = min(by, key=lambda c: geomean([r["ratio"] for r in by[c]]))
        worse = [r["family"] for r in by[best] if r["diverged"] > r["base_diverged"]]
        why = (f"it diverges on more validation episodes than its base on {', '.join(worse)}"
               if worse else "its ratio is not below the zero residual's")
        val = {**val, "shipped_despite": why,
               "shipped_geomean": geomean([r["ratio"] for r in by[best]]),
               "shipped_ratio": {r["family"]: r["ratio"] for r in by[best]}}
    if not (run_dir / best).is_file():
        raise SystemExit(f"ship: {run_dir}: the selected model {best} is missing")
    return run_dir / best, val


def _plan(runs: Path, orders, policies=None) -> list:
    """``(name, order, stem, model, config)`` of every file set :func:`ship` writes, each
    run's chosen model and config checked as ``load_policy`` reads them (the config and
    the env it builds, every key of the zip): reads the runs, writes nothing."""
    plan = []
    for name in (n for n in RECIPES if policies is None or n in policies):
        cmds = [c for c in commands(runs) if c[0] == name and c[1] in orders]
        missing = [str(c[3]) for c in cmds if not (c[3] / "model.zip").is_file()]
        if missing:
            raise SystemExit(f"ship: {name} has unfinished runs: {missing}")
        canonical = {(c[1], c[2]): c[4] for c in commands() if c[0] == name}
        for _, order, seed, run_dir, _argv in cmds:
            model, val = chosen(run_dir)
            try:
                cfg = read_config(config_path(model))
                check_zip(model, cfg)
            except ConfigError as exc:
                raise SystemExit(f"ship: {run_dir}: {exc}") from None
            # the command as `list` prints it (runs/...), whatever --runs this machine used
            cfg["command"] = shlex.join(canonical[(order, seed)])
            cfg["validation"] = val
            plan.append((name, order, f"{name}-order{order}-seed{seed}", model, cfg))
    return plan


def _recover(models: Path) -> None:
    """Finish or clean up what an interrupted :func:`ship` left beside ``models``
    (:func:`lfdo_env.shipped.ship_aside`): killed between its two renames (``models``
    missing, both sets whole beside it), the new set is renamed into place; a staging
    folder never swapped in, or the old set swapped out, is removed."""
    new, old = ship_aside(models)
    if not models.exists() and new.is_dir() and old.is_dir():
        os.rename(new, models)
        print(f"ship: finished an interrupted ship ({new} -> {models})", flush=True)
    if not models.is_dir():
        raise SystemExit(f"ship: {models} is not a folder")
    for leftover, what in ((new, "a staging never swapped in"), (old, "the set replaced")):
        if leftover.exists():
            shutil.rmtree(leftover)
            print(f"ship: removed {leftover}, {what} by an interrupted ship", flush=True)


def _link(src, dst) -> None:
    """A file of the old set that the new one keeps: a hard link (no copy), else a copy."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def ship(runs: Path, models: Path = MODELS, orders=ORDERS, policies=None) -> list:
    """Copy each selected run of ``orders`` and ``policies`` (its chosen model and config, with its
    ``command`` and ``validation`` added) to ``models/NAME-order<k>-seed<s>.zip`` /
    ``.json``, replacing every file of those names and orders; returns the stems.

    Everything is checked first (every run finished and selected, its config and zip as
    ``load_policy`` reads them): a refusal is one line and touches nothing. The new set is
    then built whole in ``models.ship-new`` (the other files of ``models`` hard-linked
    into it) and swapped in by two renames of whole folders (``models`` ->
    ``models.ship-old``, ``models.ship-new`` -> ``models``), so an interrupt at any point
    leaves ``models`` the whole old set or the whole new one, or (between the renames)
    missing with both whole beside it. The next ship finishes or removes what an
    interrupted one left (:func:`_recover`) before it starts."""
    _recover(models)
    plan = _plan(runs, orders, policies)
    new, old = ship_aside(models)
    drop = {f"{name}-order{order}-seed*" for name, order, *_ in plan}  # .tmp leftovers too

    def replaced(folder, names):
        if Path(folder) != models:
            return []
        return [n for n in names if any(fnmatch.fnmatchcase(n, d) for d in drop)]

    shutil.copytree(models, new, copy_function=_link, ignore=replaced)
    for _name, _order, stem, model, cfg in plan:
        shutil.copyfile(model, new / f"{stem}.zip")
        (new / f"{stem}.json").write_text(json.dumps(cfg, indent=1) + "\n")
    for _name, _order, stem, *_ in plan:  # on disk before it is swapped in
        _fsync(new / f"{stem}.zip")
        _fsync(new / f"{stem}.json")
    _fsync(new)
    os.rename(models, old)  # from here to the next rename, both sets are whole beside it
    os.rename(new, models)
    shutil.rmtree(old)
    return sorted(stem for _, _, stem, *_ in plan)


def curves(runs: Path, figures: Path, data: Path) -> list:
    """The learning curves of each policy over its order-2 seeds (their ``validation.csv``;
    order 2 is the benchmark's): ``figures/learning_curves_<name>.png`` and
    ``data/<name>.csv``; returns the paths."""
    out = []
    for name in RECIPES:
        dirs = [c[3] for c in commands(runs, orders=(2,)) if c[0] == name
                and (c[3] / "validation.csv").is_file()]
        if not dirs:
            continue
        png, table = figures / f"learning_curves_{name}.png", data / f"{name}.csv"
        learning_curves(dirs, png, title=f"{name}: validation ratio to its base "
                        f"({len(dirs)} pipelines)")
        learning_curves_csv(dirs, table)
        out += [png, table]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m lfdo_env.baselines.final_training",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("what", choices=("list", "run", "select", "ship", "curves"))
    p.add_argument("--workers", type=int, default=1, help="runs at once (default: 1)")
    p.add_argument("--runs", type=Path, default=Path("runs"), help="run folders (default: runs)")
    p.add_argument("--order", type=int, choices=(1, 2), nargs="+", default=list(ORDERS),
                   help="run, select or ship only these orders (default: "
                        f"{' '.join(map(str, ORDERS))})")
    p.add_argument("--policy", choices=tuple(RECIPES), nargs="+", default=None,
                   help="list, run, select or ship only these policies (default: all)")
    a = p.parse_args(argv)
    pol = None if a.policy is None else tuple(a.policy)
    if a.what == "list":
        for c in commands(a.runs, tuple(a.order), pol):
            print(shlex.join(c[4]))
        return 0
    if a.what == "run":
        return 1 if run(a.workers, a.runs, tuple(a.order), pol) else 0
    if a.what == "select":
        select_runs(a.runs, tuple(a.order), pol)
        return 0
    if a.what == "curves":
        docs = Path(__file__).resolve().parents[1] / "docs"
        for path in curves(a.runs, docs / "img", docs / "data" / "curves"):
            print("wrote", path)
        return 0
    for stem in ship(a.runs, orders=tuple(a.order), policies=pol):
        print("shipped", stem)
    return 0


if __name__ == "__main__":
    sys.exit(main())
