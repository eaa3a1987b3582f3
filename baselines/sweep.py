"""Sweeps on Ray Tune: ``lfdo-train`` configurations, or the paper controller's gains.

    lfdo-sweep --smoke                                         # 2 tiny training trials
    lfdo-sweep --seeds 0 1 2 3 4 --grid learning_rate=1e-4,3e-4 --family train ood-large \\
        --set total_timesteps=2000000 --out runs/sweep
    lfdo-sweep --seeds 0 1 2 3 4 ... --out runs/sweep --resume  # finish an interrupted one
    lfdo-sweep --classical --order 1 2 --out runs/classical   # tune k, l, tau (reference-tuned)

**Training sweeps.** Every combination of ``--seeds`` x ``--family`` x each ``--grid
NAME=V1,V2,...`` is one trial, with the ``--set NAME=VALUE`` options fixed; NAME is any
``lfdo-train`` option (``learning_rate`` or ``learning-rate``). A trial is an ordinary
``lfdo-train`` run (:func:`lfdo_env.baselines.train_residual.train`, in-process in a Ray
worker, one torch and one numba thread) in ``OUT/trials/<trial-name>/``, scored by the mean
RMS tracking error of its policy on ``--val-episodes`` validation episodes of the ``train``
family (``VALIDATION_SEEDS``, never the held-out seeds; ``lfdo-eval``'s episode code).
``OUT/trials.csv``: one row per trial (parameters, ``val_rms``, ``mean_episode_return``,
run directory, status), appended as trials finish and rewritten in trial order at the end.
``--asha``: ASHA early stopping on the training curve's mean episode return (reported
during training as episodes end); a stopped trial's row says ``stopped``.

**Classical tuning** (``--classical``). The ``reference`` controller's gains k, l, tau for
the ``train`` family: each trial rolls ``--n-seeds`` validation episodes (seeds
``VALIDATION_SEEDS[:n]``, the same draws as ``lfdo-eval --scenarios train``) in one batched
core call and reports their mean RMS tracking error and mean effort (``lfdo-eval``'s
:func:`~lfdo_env.baselines.evaluate.rms_error` and :func:`~lfdo_env.baselines.evaluate.effort`).
A log grid (k 0.25..64 and l 0.25..8 every octave, tau 0.1..10 every half decade), then
finer grids (quarter octaves, eighths of a decade) around the best feasible point while
it moves, inside the same ranges; feasible means no episode diverged and mean effort <=
``--effort-budget`` (1.2) x the paper gains' (k=0.5, l=1, tau=1) mean effort on the same
seeds. The chosen
gains go to ``OUT/reference-tuned.json`` (``--json PATH`` writes them elsewhere), with the
command that wrote it (the file holds the orders that command swept, so that it reproduces
the whole file: sweep both orders in one command); ``OUT/classical-order<o>.json`` also
records the unconstrained optimum (no effort budget). The installed package is never
written by default: the gains shipped with it
(``baselines/models/reference-tuned.json``, :data:`SHIPPED_JSON`, what ``lfdo-eval``'s
``reference-tuned`` and ``load_policy("reference-tuned")`` read by default) change only
with ``--json`` naming that file; ``lfdo-eval --tuned PATH`` and
``load_policy("reference-tuned", tuned=PATH)`` use a sweep's file where it is.

Local Ray is started in-process (``--address ADDR`` attaches to a running cluster
instead); Tune's experiment state is in ``OUT/tune/`` (``--storage URI``: Tune's
``storage_path``) and ``--resume`` restores it (``Tuner.restore``; give the same options
again), running only the trials that had not finished. On a cluster whose nodes do not
all see ``--out``, trials there send their run folders back (one warning says so:
:mod:`lfdo_env.baselines.raycluster`). Ray is optional:
``pip install .[sweep]``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import itertools
import json
import math
import os
import re
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from lfdo_env.errors import ConfigError

PAPER_GAINS = {"k": 0.5, "l": 1.0, "tau": 1.0}
"""The paper's gains (its numerical study), the classical baseline's reference point."""
EFFORT_BUDGET = 1.2
"""Mean effort allowed to ``reference-tuned``, as a multiple of the paper gains' effort."""
CLASSICAL_SEEDS = 32
"""Validation episodes per classical trial (seeds ``VALIDATION_SEEDS[:32]``)."""
LATTICE = {"k": (2.0, 4), "l": (2.0, 4), "tau": (10.0, 8)}
"""Gains live on a log lattice: gain = base ** (e / per) for an integer e (k and l in
quarter octaves, tau in eighths of a decade), so that every grid, coarse or fine, names
its points exactly and a rerun reproduces them bit for bit."""
RANGES = {"k": (-8, 24), "l": (-8, 12), "tau": (-8, 8)}
"""The lattice exponents searched: k 0.25..64, l 0.25..8, tau 0.1..10 (both ends in)."""
COARSE = {"k": range(-8, 25, 4), "l": range(-8, 13, 4), "tau": range(-8, 9, 4)}
"""The first grid, in lattice exponents: k and l every octave, tau every half decade (it
contains the paper gains: exponent 0 is 1, k = 0.5 is -4)."""


def gain(name: str, e: int) -> float:
    """The value of lattice exponent ``e`` of gain ``name`` (see :data:`LATTICE`)."""
    base, per = LATTICE[name]
    q, r = divmod(e, per)
    return float(base ** q) if r == 0 else float(base ** (e / per))


FINE_ROUNDS = 3
"""At most this many refinements, each around the best feasible point so far; they stop
early when one leaves the best point where it was."""
SHIPPED_JSON = Path(__file__).resolve().parent / "models" / "reference-tuned.json"
"""The tuned gains shipped with the package; ``--classical`` writes it only when ``--json``
names it (:func:`json_path`)."""


def json_path(args) -> Path:
    """Where ``--classical`` writes its ``reference-tuned.json``: ``--json`` if given, else
    ``OUT/reference-tuned.json`` (never the installed package's file by default)."""
    return Path(args.json) if args.json is not None else Path(args.out) / "reference-tuned.json"

MANAGED = ("out", "resume", "overwrite", "progress_bar", "threads")
"""``lfdo-train`` options the sweep sets itself (one directory, no bar, one thread each)."""
TRIAL_COLUMNS = ("trial", "status", "val_rms", "mean_episode_return", "follower_steps",
                 "run_dir", "params")
CLASSICAL_COLUMNS = ("trial", "status", "stage", "order", "k", "l", "tau", "rms", "effort",
                     "effort_ratio", "diverged", "feasible")
SMOKE = dict(seeds=[0, 1], set={"total_timesteps": 1280, "num_envs": 2, "n_steps": 64,
                                "batch_size": 320, "n_epochs": 1, "duration": 5.0,
                                "checkpoint_freq": 0}, val_episodes=1)
"""``--smoke``: 2 trials of 1280 follower-steps (2 rollouts of 10 slots x 64 steps) on
5-second episodes, each scored on one validation episode."""


# -- the classical controller on validation seeds ---------------------------------------
def validation_batch(order: int, gains: dict, n_seeds: int, family: str = "train"):
    """The core :class:`~lfdo_env.core.system.Batch` of ``n_seeds`` validation episodes
    under the ``reference`` controller with ``gains``: episode ``j`` is exactly what
    ``make_env("paper", family=family, order=order, **gains).reset(seed=VALIDATION_SEEDS[j])``
    plays (the family draw, then the signals' random parts, from one RNG)."""
    from lfdo_env.core.scenario import get_scenario
    from lfdo_env.core.system import Batch, instantiate
    from lfdo_env.envs.families import VALIDATION_SEEDS, get_family

    base = get_scenario("paper", order=order, **gains)
    fam = get_family(family)
    insts = []
    for s in VALIDATION_SEEDS[:n_seeds]:
        rng = np.random.default_rng(s)
        insts.append(instantiate(fam.sample(rng, base), rng))
    return Batch(insts, controller="reference"), base.n_steps


def evaluate_gains(order: int, k: float, l: float, tau: float,
                   n_seeds: int = CLASSICAL_SEEDS) -> dict:
    """Mean RMS tracking error and mean effort of the reference controller with gains
    (k, l, tau) over ``n_seeds`` validation episodes of the ``train`` family, rolled in one
    batched call; ``rms_per_seed``/``effort_per_seed`` and ``diverged`` (count) too.
    A diverged episode makes both means ``inf``."""
    from lfdo_env.baselines.evaluate import effort, rms_error
    from lfdo_env.core.simulate import record

    batch, n_steps = validation_batch(order, {"k": k, "l": l, "tau": tau}, n_seeds)
    rms, eff, div = [], [], 0
    for tr in record(batch, n_steps):
        err = np.linalg.norm(tr.x - tr.x0[:, None, :], axis=-1)  # (T, N) ||x_i - x_0||
        rms.append(rms_error(err))
        eff.append(effort((tr.u ** 2).sum(axis=-1), tr.scenario.dt))
        div += int(tr.diverged)
    bad = div > 0
    return {"rms": math.inf if bad else float(np.mean(rms)),
            "effort": math.inf if bad else float(np.mean(eff)),
            "diverged": div, "rms_per_seed": rms, "effort_per_seed": eff}


def select(rows: list, paper_effort: float, budget: float = EFFORT_BUDGET) -> tuple:
    """(best feasible row, best row regardless of effort) among classical ``rows``
    (dicts with ``rms``, ``effort``, ``diverged``): feasible means no divergence and
    ``effort <= budget * paper_effort``; best means the least ``rms`` (ties: the least
    effort, then the row order). Either is None when no row qualifies."""
    ok = [r for r in rows if r.get("diverged") == 0 and math.isfinite(r["rms"])]
    feasible = [r for r in ok if r["effort"] <= budget * paper_effort]
    key = lambda r: (r["rms"], r["effort"])  # noqa: E731 - min() is stable on ties
    return (min(feasible, key=key) if feasible else None, min(ok, key=key) if ok else None)


def fine_grid(best: dict) -> dict:
    """The refinement around ``best`` (lattice exponents ``e_k``, ``e_l``, ``e_tau``): each
    exponent -2..+2 steps (half the coarse spacing on either side), kept in :data:`RANGES`."""
    return {g: [e for e in range(best["e_" + g] - 2, best["e_" + g] + 3)
                if RANGES[g][0] <= e <= RANGES[g][1]] for g in ("k", "l", "tau")}


# -- Ray ---------------------------------------------------------------------------------
def _import_ray():
    try:
        import ray
        from ray import tune
    except ImportError:
        raise ConfigError("ray: Ray Tune is not installed; pip install .[sweep] "
                          "(or pip install 'lfdo_env[sweep]')") from None
    return ray, tune


def _report(metrics: dict) -> None:
    from ray import tune

    tune.report(metrics)


def _one_thread() -> None:
    """One torch thread and one numba thread in this trial (trials run side by side)."""
    try:
        import numba

        numba.set_num_threads(1)
    except (ImportError, ValueError):
        pass
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def classical_trial(config: dict) -> None:
    """Tune trainable: one (order, k, l, tau) point on the validation seeds."""
    _one_thread()
    p = config["trial"]
    r = evaluate_gains(p["order"], p["k"], p["l"], p["tau"], p["n_seeds"])
    _report({"rms": r["rms"], "effort": r["effort"], "diverged": r["diverged"]})


def train_trial(config: dict) -> None:
    """Tune trainable: one ``lfdo-train`` run in ``run_dir`` (resumed from its latest
    checkpoint, or started afresh, if an earlier attempt was cut short), then scored on
    validation episodes."""
    _one_thread()
    from lfdo_env.baselines import train_residual as tr

    p = config["trial"]
    from lfdo_env.baselines.raycluster import bring_back, trial_folder

    run = trial_folder(p)  # --out/trials/<name>, or this node's folder without shared storage
    argv = list(p["argv"]) + ["--out", str(run), "--no-progress-bar", "--threads", "1"]
    done = (run / "model.zip").is_file() and (run / "config.json").is_file() and \
        json.loads((run / "config.json").read_text()).get("interrupted") is None
    if not done:
        ckpts = sorted(run.glob("checkpoints/ckpt_*_steps.zip"),
                       key=lambda f: int(f.stem.split("_")[1]))
        argv += ["--resume", str(ckpts[-1])] if ckpts else ["--overwrite"]
        from stable_baselines3.common.callbacks import BaseCallback

        class Report(BaseCallback):  # defined here: SB3 is imported in the worker only
            """Reports the curve's mean episode return as episodes end (for ASHA)."""

            def _on_step(self) -> bool:
                eps = [i["episode"]["r"] for i in self.locals["infos"] if "episode" in i]
                if eps:
                    _report({"mean_episode_return": float(np.mean(eps)),
                             "follower_steps": int(self.num_timesteps)})
                return True

        tr.train(argv, callbacks=[Report()] if p.get("asha") else [])
    cfg = json.loads((run / "config.json").read_text())
    curve = np.loadtxt(run / "training_curve.csv", delimiter=",", skiprows=1, ndmin=2)
    ret = float(curve[-max(1, len(curve) // 10):, 1].mean()) if curve.size else math.nan
    val = validation_rms(run / "model.zip", p["val_episodes"])
    stayed = bring_back(p, run)  # None: the run folder is in --out/trials/<name>
    _report({"val_rms": val, "mean_episode_return": ret,
             "follower_steps": int(cfg["follower_steps"]), "trained": 1,
             **({"run_dir": stayed} if stayed else {})})


def validation_rms(model: Path, n: int) -> float:
    """Mean RMS tracking error of a trained model on ``n`` validation episodes of the
    ``train`` family (``lfdo-eval --model MODEL --scenarios train --n-seeds n``)."""
    from lfdo_env.baselines import evaluate as ev

    rows = [ev.run_episode(ev.Job(str(model), "train", j)) for j in range(n)]
    vals = [r["rms_error"] for r in rows if r["status"] in ("ok", "diverged")]
    return float(np.mean(vals)) if len(vals) == n else math.nan


class Interrupted(RuntimeError):
    """A sweep stopped before all its trials reported (Ctrl-C, or failed trials)."""


def _callback_base():
    """Tune's Callback class (Ray is optional: imported only when a sweep runs)."""
    from ray.tune import Callback

    return Callback


class TrialsCSV:
    """``trials.csv`` appended as trials finish (a Tune callback, pickled with the tuner so
    that a restored sweep keeps appending), rewritten in trial order by :func:`write_csv`.
    Made a :class:`ray.tune.Callback` by :func:`trials_csv`."""

    def __init__(self, path: str, columns: tuple, stage: str = ""):
        super().__init__()
        self.path, self.columns, self.stage = path, columns, stage

    def on_trial_complete(self, iteration, trials, trial, **info):
        self._append(trial, "completed")

    def on_trial_error(self, iteration, trials, trial, **info):
        self._append(trial, "error")

    def _append(self, trial, status):
        row = trial_row(trial.config["trial"], trial.last_result or {}, status, self.stage)
        new = not os.path.isfile(self.path)
        with open(self.path, "a", newline="") as fh:
            wr = csv.DictWriter(fh, fieldnames=self.columns, extrasaction="ignore")
            if new:
                wr.writeheader()
            wr.writerow(row)


def trials_csv(path: str, columns: tuple, stage: str = ""):
    """A :class:`TrialsCSV` that is a Tune callback."""
    return sys.modules[__name__]._TrialsCSVCallback(path, columns, stage)


def __getattr__(name):  # the Callback subclass is built on first use (Ray is optional)
    if name == "_TrialsCSVCallback":
        cls = type("_TrialsCSVCallback", (TrialsCSV, _callback_base()),
                   {"__module__": __name__, "__qualname__": "_TrialsCSVCallback"})
        globals()[name] = cls
        return cls
    raise AttributeError(name)


def trial_row(p: dict, result: dict, status: str, stage: str = "") -> dict:
    """One trials.csv row from a trial's parameters and last result."""
    def num(x):
        return f"{x:.6g}" if isinstance(x, float) else ("" if x is None else x)

    if "k" in p:  # classical
        row = {"trial": p["name"], "status": status, "stage": stage, "order": p["order"],
               "k": num(p["k"]), "l": num(p["l"]), "tau": num(p["tau"])}
        for m in ("rms", "effort", "diverged"):
            row[m] = num(result.get(m))
        return row
    if status == "completed" and "trained" not in result:
        status = "stopped"  # by the scheduler (ASHA) before the end of training
    return {"trial": p["name"], "status": status, "val_rms": num(result.get("val_rms")),
            "mean_episode_return": num(result.get("mean_episode_return")),
            "follower_steps": num(result.get("follower_steps")),
            "run_dir": result.get("run_dir", p["run_dir"]),
            "params": json.dumps(p["params"], sort_keys=True)}


def write_csv(path: Path, columns: tuple, rows: list) -> None:
    from lfdo_env.checkpoints import atomic_write_text

    buf = io.StringIO()
    wr = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore")
    wr.writeheader()
    for r in rows:
        wr.writerow(r)
    atomic_write_text(path, buf.getvalue())


def run_tune(name: str, trainable, trials: list, args, metric: str, mode: str,
             columns: tuple, stage: str = "", scheduler=None) -> list:
    """Run (or, with ``--resume``, restore and finish) the Tune experiment ``name`` over
    the trial dicts ``trials``; returns (trial dict, last result, status) per trial."""
    ray, tune = _import_ray()
    storage = _storage(args) or str(Path(args.out).resolve() / "tune")
    path = os.path.join(storage, name)
    fn = tune.with_resources(trainable, {"cpu": 1})
    csv_path = str(Path(args.out).resolve() / "trials.csv")
    if args.resume and tune.Tuner.can_restore(path):
        tuner = tune.Tuner.restore(path, trainable=fn, resume_unfinished=True,
                                   restart_errored=True)
    else:
        tuner = tune.Tuner(
            fn, param_space={"trial": tune.grid_search(trials)},
            tune_config=tune.TuneConfig(
                metric=metric, mode=mode, scheduler=scheduler,
                max_concurrent_trials=args.max_concurrent, reuse_actors=True,
                trial_name_creator=_trial_name, trial_dirname_creator=_trial_name),
            run_config=tune.RunConfig(name=name, storage_path=storage, verbose=0,
                                      callbacks=[trials_csv(csv_path, columns, stage)]))
    grid = tuner.fit()
    by_name = {}
    for res in grid:
        p = res.config["trial"]
        metrics = res.metrics or {}
        if res.error is not None:
            status = "error"
        elif metric is not None and metric not in metrics and "mean_episode_return" not in metrics:
            status = "unfinished"  # the sweep was interrupted before this trial reported
        else:
            status = "completed"
        by_name[p["name"]] = (p, metrics, status)
    return [by_name.get(t["name"], (t, {}, "missing")) for t in trials]


def _trial_name(trial) -> str:
    """The trial's name, also its folder under ``--out/tune`` (bounded: a long value
    would make a file name the filesystem refuses)."""
    from lfdo_env.baselines.rundir import bounded_name

    return bounded_name(trial.config["trial"]["name"])


def _storage(args) -> str | None:
    """``--storage``: a URI as given, a local path made absolute (None: --out/tune)."""
    st = getattr(args, "storage", None)
    return st if st is None or "://" in st else str(Path(st).resolve())


def _token(out) -> str:
    from lfdo_env.baselines.raycluster import sweep_token

    return sweep_token(out)


def start_ray(args):
    ray, _ = _import_ray()
    env = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    if args.address:
        ray.init(address=args.address, runtime_env={"env_vars": env}, log_to_driver=False)
        from lfdo_env.baselines.raycluster import check_sweep_storage

        check_sweep_storage(ray, args.out, _storage(args))  # a warning without shared storage
    else:
        ray.init(num_cpus=args.max_concurrent, include_dashboard=False, log_to_driver=False,
                 runtime_env={"env_vars": env})
    return ray


# -- training sweeps -----------------------------------------------------------------------
def _train_fields() -> dict:
    from lfdo_env.baselines.train_residual import Args

    return {f.name: f for f in dataclasses.fields(Args)}


def _parse_value(name: str, text: str, field):
    typ = str(field.type)
    try:
        if typ == "bool":
            low = text.strip().lower()
            if low not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError
            return low in ("true", "1", "yes")
        if typ == "int":
            v = float(text)
            if v != int(v):
                raise ValueError
            return int(v)
        if typ == "float":
            return float(text)
    except ValueError:
        raise ConfigError(f"{name}: expected a {typ} value, got {text!r}") from None
    return text


def parse_option(spec: str, what: str, many: bool) -> tuple:
    """``NAME=VALUE`` (``--set``) or ``NAME=V1,V2,...`` (``--grid``) -> (name, values)."""
    fields = _train_fields()
    if "=" not in spec:
        raise ConfigError(f"{what}: expected NAME={'V1,V2,...' if many else 'VALUE'}, got {spec!r}")
    raw, text = spec.split("=", 1)
    name = raw.strip().lstrip("-").replace("-", "_")
    if name not in fields:
        raise ConfigError(f"{what}: unknown lfdo-train option {raw!r}; expected one of "
                          f"{sorted(set(fields) - set(MANAGED))}")
    if name in MANAGED:
        raise ConfigError(f"{what}: {name} is set by lfdo-sweep itself (one run directory per "
                          "trial under --out/trials, no progress bar, one thread)")
    parts = text.split(",") if many else [text]
    if any(not p.strip() for p in parts):
        raise ConfigError(f"{what}: empty value in {spec!r} (expected NAME=V1,V2,...)")
    vals = [_parse_value(name, p.strip(), fields[name]) for p in parts]
    if len(set(map(repr, vals))) != len(vals):
        raise ConfigError(f"{what}: repeated value in {spec!r}")
    return name, vals


def _slug(v) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", f"{v:g}" if isinstance(v, float) else str(v))


def training_trials(args) -> list:
    """The trial dicts of a training sweep, each checked by ``lfdo-train``'s own
    :func:`~lfdo_env.baselines.train_residual.check_args` (nothing runs if one is bad)."""
    from lfdo_env import make_env
    from lfdo_env.baselines import train_residual as tr
    from lfdo_env.baselines.rundir import bounded_name
    from lfdo_env.envs.families import get_family

    fixed: dict = {}
    for spec in args.set:
        name, (val,) = parse_option(spec, "set", many=False)
        fixed[name] = val
    grid: dict = {}
    for spec in args.grid:
        name, vals = parse_option(spec, "grid", many=True)
        if name in grid or name in fixed:
            raise ConfigError(f"grid: {name} is given twice")
        grid[name] = vals
    for name, vals in (("seed", args.seeds), ("family", args.family)):
        if vals:
            if name in grid or name in fixed:
                raise ConfigError(f"{name}: given both as --{name}"
                                  f"{'s' if name == 'seed' else ''} and in --grid/--set")
            if len(set(vals)) != len(vals):
                raise ConfigError(f"{name}: repeated value in {vals}")
            grid[name] = list(vals)
    names = list(grid)
    trials = []
    out = Path(args.out).resolve()
    for combo in itertools.product(*(grid[n] for n in names)):
        params = {**fixed, **dict(zip(names, combo, strict=False))}
        label = ",".join(f"{n}={_slug(v)}" for n, v in zip(names, combo, strict=False)) or "run"
        argv = []
        for n, v in params.items():
            flag = "--" + n.replace("_", "-")
            if isinstance(v, bool):
                argv.append(flag if v else "--no-" + flag[2:])
            else:
                argv += [flag, str(v)]
        run_dir = out / "trials" / bounded_name(label)  # long values: a hashed name
        targs = tr.parse_args(argv + ["--out", str(run_dir), "--overwrite"])
        try:
            tr.check_args(targs)
            if targs.family.lower() != "none":
                get_family(targs.family)
            make_env(**tr.env_kwargs(targs)).close()  # every env option, as lfdo-train builds it
        except ConfigError as exc:
            raise ConfigError(f"trial {label}: {exc}") from None
        trials.append({"name": label, "params": params, "argv": argv, "run_dir": str(run_dir),
                       "val_episodes": args.val_episodes, "asha": bool(args.asha),
                       **({"token": _token(out)} if args.address else {})})
    return trials


def sweep_training(args) -> list:
    trials = training_trials(args)
    print(f"lfdo-sweep: {len(trials)} training trials -> {Path(args.out) / 'trials'}")
    scheduler = None
    _, tune = _import_ray()
    if args.asha:
        from ray.tune.schedulers import ASHAScheduler

        max_t = max(int(t["params"].get("total_timesteps", _train_fields()[
            "total_timesteps"].default)) for t in trials)
        scheduler = ASHAScheduler(time_attr="follower_steps", metric="mean_episode_return",
                                  mode="max", max_t=max_t, grace_period=max(1, max_t // 8),
                                  reduction_factor=2)
    out = run_tune("train", train_trial, trials, args, metric="val_rms" if not args.asha else None,
                   mode="min" if not args.asha else None, columns=TRIAL_COLUMNS,
                   scheduler=scheduler)
    rows = [trial_row(p, res, st) for p, res, st in out]
    write_csv(Path(args.out) / "trials.csv", TRIAL_COLUMNS, rows)
    for r in rows:
        print(f"  {r['trial']:40s} {r['status']:10s} val_rms={r['val_rms']} "
              f"return={r['mean_episode_return']}")
    return rows


# -- classical sweep ------------------------------------------------------------------------
def classical_trials(order: int, grid: dict, n_seeds: int, stage: str) -> list:
    """Trial dicts for the lattice exponents in ``grid`` (see :data:`LATTICE`)."""
    out = []
    for ek, el, et in itertools.product(grid["k"], grid["l"], grid["tau"]):
        k, l, tau = gain("k", ek), gain("l", el), gain("tau", et)
        out.append({"name": f"o{order}-k={k:.6g},l={l:.6g},tau={tau:.6g}", "order": order,
                    "k": k, "l": l, "tau": tau, "e_k": ek, "e_l": el, "e_tau": et,
                    "n_seeds": n_seeds})
    return out


def _tune_order(args, order: int, n: int) -> tuple:
    """``(rows, entry)``: every trial of ``order``'s coarse and fine grids, and the gains
    selected under the effort budget (written to ``classical-order<k>.json`` too)."""
    paper = evaluate_gains(order, n_seeds=n, **PAPER_GAINS)
    if paper["diverged"]:
        raise RuntimeError(f"order {order}: the paper gains diverge on the validation seeds")
    budget = args.effort_budget * paper["effort"]
    rows = []
    best = last = None
    for stage in ("coarse",) + tuple(f"fine{j}" for j in range(1, args.fine_rounds + 1)):
        if stage == "coarse":
            grid = args.coarse_grid or COARSE
        else:
            if best is None or (stage != "fine1" and best is last):
                break  # nothing feasible, or the last refinement kept its centre
            last = best
            grid = fine_grid(best)
        trials = classical_trials(order, grid, n, stage)
        seen = {r["name"] for r in rows}
        trials = [t for t in trials if t["name"] not in seen]
        print(f"lfdo-sweep: order {order}, {stage} grid: {len(trials)} trials")
        out = run_tune(f"classical-order{order}-{stage}", classical_trial, trials, args,
                       metric="rms", mode="min", columns=CLASSICAL_COLUMNS, stage=stage)
        for p, res, st in out:
            r = {**p, "rms": float(res.get("rms", math.inf)),
                 "effort": float(res.get("effort", math.inf)),
                 "diverged": int(res.get("diverged", -1)), "status": st, "stage": stage}
            rows.append(r)
        missing = [r["name"] for r in rows if r["status"] != "completed"]
        if missing:
            raise Interrupted(f"order {order}, {stage} grid: {len(missing)} trials did not "
                              f"finish (e.g. {missing[0]}); run the same command with "
                              "--resume to finish them")
        best, _ = select(rows, paper["effort"], args.effort_budget)
    best, free = select(rows, paper["effort"], args.effort_budget)
    if best is None:
        raise RuntimeError(f"order {order}: no feasible gains in the grid")
    for r in rows:
        r["effort_ratio"] = r["effort"] / paper["effort"]
        r["feasible"] = r["diverged"] == 0 and r["effort"] <= budget
    entry = {"k": best["k"], "l": best["l"], "tau": best["tau"], "rms": best["rms"],
             "effort": best["effort"], "paper_rms": paper["rms"],
             "paper_effort": paper["effort"]}
    report = {"order": order, "selected": entry,
              "unconstrained": {g: free[g] for g in ("k", "l", "tau", "rms", "effort")},
              "unconstrained_effort_ratio": free["effort"] / paper["effort"],
              "selected_effort_ratio": best["effort"] / paper["effort"],
              "trials": len(rows), "feasible_trials": sum(r["feasible"] for r in rows)}
    from lfdo_env.checkpoints import atomic_write_text

    atomic_write_text(Path(args.out) / f"classical-order{order}.json",
                      json.dumps(report, indent=2))
    print(f"order {order}: paper gains rms={paper['rms']:.4g} effort={paper['effort']:.6g}; "
          f"selected k={best['k']:.4g} l={best['l']:.4g} tau={best['tau']:.4g} "
          f"rms={best['rms']:.4g} (x{best['rms'] / paper['rms']:.3f}) effort "
          f"x{best['effort'] / paper['effort']:.3f}; unconstrained optimum k={free['k']:.4g} "
          f"l={free['l']:.4g} tau={free['tau']:.4g} rms={free['rms']:.4g} effort "
          f"x{free['effort'] / paper['effort']:.3f}")
    return rows, entry


def sweep_classical(args, argv_text: str) -> dict:
    """Tune k, l, tau for each ``--order``; write the JSON; return its ``orders`` entries."""
    from lfdo_env.envs.families import VALIDATION_SEEDS

    n = args.n_seeds
    orders = {}
    all_rows = []
    for order in args.order:
        rows, entry = _tune_order(args, order, n)
        all_rows += rows
        orders[str(order)] = entry
    csv_rows = [{**trial_row(r, r, r["status"], r["stage"]),
                 "effort_ratio": f"{r['effort_ratio']:.6g}", "feasible": r["feasible"]}
                for r in all_rows]
    write_csv(Path(args.out) / "trials.csv", CLASSICAL_COLUMNS, csv_rows)
    lo = VALIDATION_SEEDS[0]
    doc = {"policy": "reference-tuned", "command": argv_text, "family": "train",
           "selection": f"validation seeds {lo}..{lo + n - 1}, mean RMS subject to mean "
                        f"effort <= {args.effort_budget:g}x paper gains",
           "effort_budget": args.effort_budget, "orders": {}}
    path = json_path(args)
    doc["orders"].update(orders)
    doc["orders"] = dict(sorted(doc["orders"].items()))
    from lfdo_env.checkpoints import atomic_write_text

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(doc, indent=2) + "\n")
    print(f"wrote {path} and {Path(args.out) / 'trials.csv'}")
    return orders


# -- command line ---------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """lfdo-sweep's arguments; every help text states the true default."""
    from lfdo_env.baselines.train_residual import _plain

    p = argparse.ArgumentParser(prog="lfdo-sweep", description=_plain(__doc__.split("\n\n")[0]),
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=_plain(__doc__.split("\n\n", 1)[1]))
    p.add_argument("--out", default="runs/sweep",
                   help="output directory (default: runs/sweep)")
    p.add_argument("--seeds", type=int, nargs="+", default=[],
                   help="training seeds, a grid (default: none)")
    p.add_argument("--family", nargs="+", default=[],
                   help="training families, a grid (default: none)")
    p.add_argument("--grid", action="append", default=[], metavar="NAME=V1,V2,...",
                   help="an lfdo-train option swept over values (repeatable; default: none)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="an lfdo-train option fixed for every trial (repeatable; default: "
                        "none)")
    p.add_argument("--val-episodes", type=int, default=4,
                   help="validation episodes scoring each trained trial (default: 4)")
    p.add_argument("--smoke", action="store_true", help="2 tiny training trials (< 3 min)")
    p.add_argument("--asha", action="store_true",
                   help="ASHA early stopping on the training curve's mean episode return")
    p.add_argument("--classical", action="store_true",
                   help="tune the reference controller's k, l, tau instead of training")
    p.add_argument("--order", type=int, nargs="+", default=[2], choices=(1, 2),
                   help="--classical: the orders to tune (default: 2)")
    p.add_argument("--n-seeds", type=int, default=CLASSICAL_SEEDS,
                   help=f"--classical: validation episodes per trial (default: {CLASSICAL_SEEDS})")
    p.add_argument("--effort-budget", type=float, default=EFFORT_BUDGET,
                   help=f"--classical: mean effort allowed, x the paper gains' (default: "
                        f"{EFFORT_BUDGET})")
    for g in ("k", "l", "tau"):  # a reduced coarse grid, in lattice exponents (tests)
        p.add_argument(f"--grid-{g}", type=int, nargs="+", default=None, metavar="E",
                       help=f"--classical: the coarse grid's {g} as lattice exponents "
                            f"({g} = {LATTICE[g][0]:g}**(E/{LATTICE[g][1]}); default: the "
                            "full coarse grid)")
    p.add_argument("--fine-rounds", type=int, default=FINE_ROUNDS,
                   help=f"--classical: refinements at most (0: the coarse grid only; default: "
                        f"{FINE_ROUNDS})")
    p.add_argument("--json", default=None,
                   help="--classical: the JSON to write (default: reference-tuned.json in "
                        "--out; name the package's baselines/models/reference-tuned.json "
                        "to replace the shipped gains)")
    p.add_argument("--address", default=None,
                   help="attach to a running Ray cluster (default: start Ray in-process)")
    p.add_argument("--storage", default=None, metavar="URI",
                   help="Tune's storage_path: a URI (s3://..., gs://...) or a path every node "
                        "reaches, for a cluster without a shared filesystem (default: "
                        "tune/ in --out)")
    p.add_argument("--max-concurrent", type=int, default=os.cpu_count() or 1,
                   help=f"trials at once (default: this machine's CPUs, {os.cpu_count() or 1})")
    p.add_argument("--resume", action="store_true",
                   help="restore the sweep in --out/tune and run only what had not finished")
    return p


def parse_args(argv=None):
    args = build_parser().parse_args(argv)
    args.coarse_grid = None
    if any(g is not None for g in (args.grid_k, args.grid_l, args.grid_tau)):
        args.coarse_grid = {g: list(COARSE[g]) if v is None else v for g, v in
                            (("k", args.grid_k), ("l", args.grid_l), ("tau", args.grid_tau))}
    return args


def validate(args) -> None:
    from lfdo_env.errors import check_int, check_positive

    check_int("max_concurrent", args.max_concurrent, 1)
    if args.storage is not None and not args.storage.strip():
        raise ConfigError("storage: --storage is empty; expected a URI (s3://...) or a path")
    if args.classical:
        if args.smoke or args.asha or args.seeds or args.family or args.grid or args.set:
            raise ConfigError("classical: --smoke, --asha, --seeds, --family, --grid and --set "
                              "are for training sweeps")
        check_int("n_seeds", args.n_seeds, 1, 10**4)
        check_int("fine_rounds", args.fine_rounds, 0, 10)
        check_positive("effort_budget", args.effort_budget)
        if args.coarse_grid:
            for g, vals in args.coarse_grid.items():
                for v in vals:
                    check_int(f"grid_{g}", v, RANGES[g][0], RANGES[g][1])
    else:
        check_int("val_episodes", args.val_episodes, 1, 10**4)
        if args.smoke:
            if args.seeds or args.set or args.grid:
                raise ConfigError("smoke: --smoke fixes the trials; drop --seeds/--set/--grid")
            args.seeds = SMOKE["seeds"]
            args.set = [f"{k}={v}" for k, v in SMOKE["set"].items()]
            args.val_episodes = SMOKE["val_episodes"]
        if not (args.seeds or args.family or args.grid or args.set):
            raise ConfigError("grid: nothing to sweep; give --seeds, --family, --grid or --set "
                              "(or --smoke, or --classical)")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"out: {args.out!r} exists and is not a directory")
    if not args.resume and (out / "tune").is_dir() and any((out / "tune").iterdir()):
        raise ConfigError(f"out: {args.out!r} holds an earlier sweep; pass --resume to finish "
                          "it, or another --out")


def main(argv=None) -> None:
    """Console entry point (``lfdo-sweep``). Bad arguments end with one line
    ``lfdo-sweep: error: ...`` and exit status 2, before Ray starts."""
    from lfdo_env.baselines.rundir import check_writable, claim, os_error_line, release

    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    try:
        if not str(args.out).strip():
            raise ConfigError("out: --out is empty; expected an output directory")
        claim(args.out, "lfdo-sweep")  # one sweep per directory (its trials are inside)
        check_writable(args.out)
        validate(args)
        trials = None if args.classical else training_trials(args)
        _import_ray()
    except ConfigError as exc:
        release(args.out)
        print(f"lfdo-sweep: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    del trials
    try:
        _sweep(args, argv)
    except OSError as exc:  # a disk that fills during the sweep
        print(f"lfdo-sweep: error: {os_error_line(exc)}", file=sys.stderr)
        raise SystemExit(1) from None
    finally:
        release(args.out)


def _sweep(args, argv: list) -> None:
    """:func:`main` once ``--out`` is this process's and the trials are checked."""
    Path(args.out).mkdir(parents=True, exist_ok=True)
    if not args.resume:
        (Path(args.out) / "trials.csv").unlink(missing_ok=True)
    t0 = time.perf_counter()
    ray = start_ray(args)
    try:
        if args.classical:
            cmd = "lfdo-sweep " + " ".join(shlex.quote(a) for a in argv
                                           if a != "--resume")
            try:
                sweep_classical(args, cmd)
            except Interrupted as exc:
                print(f"lfdo-sweep: {exc}", file=sys.stderr)
                raise SystemExit(1) from None
        else:
            rows = sweep_training(args)
            bad = [r for r in rows if r["status"] not in ("completed", "stopped")]
            if bad:
                print(f"lfdo-sweep: {len(bad)} trials did not complete (see trials.csv)",
                      file=sys.stderr)
                raise SystemExit(1)
    finally:
        ray.shutdown()
    print(f"lfdo-sweep: done in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
