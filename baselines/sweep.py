"""Sweeps on Ray Tune: ``lfdo-train`` configurations, or the paper controller's gains.

    lfdo-sweep --smoke                                         # 2 tiny training trials
    lfdo-sweep --seeds 0 1 2 3 4 --grid learning_rate=1e-4,3e-4 --family train ood-large \\
        --set total_timesteps=2000000 --out runs/sweep
    lfdo-sweep --seeds 0 1 2 3 4 ... --out runs/sweep --resume  # finish an interrupted one
    lfdo-sweep --classical --order 1 2 --out runs/classical   # the classical fronts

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

**Classical tuning** (``--classical``). The paper's controller over its whole gain vector,
linear ADRC and LQR (:mod:`lfdo_env.baselines.tuning`: boxes, scores, budgets, picks), per
``--order`` on ``--n-seeds`` dev episodes of the ``train`` family (``VALIDATION_SEEDS[:n]``,
the draws of ``lfdo-eval --scenarios train``; the sealed test seeds are refused), and the
paper's controller per robustness family (``--families``, second order). One Tune
experiment per design and order: :func:`budget_searcher` holds one Optuna TPE study per
budget of the front (total effort, tracking effort and transient peak ``|u|`` at most a
ratio x the paper gains', or none), ``--trials`` each, every trial told to every study;
the initial points are the paper's gains and the 1-D line of ``k``. A budget's pick is the
least dev mean RMS among the feasible trials, re-scored at its shipped substeps
(:func:`lfdo_env.baselines.tuning.finalise`). ``OUT/classical-tuned.json`` (``--json
PATH`` writes it elsewhere) holds every pick with its parameters, make_env options,
substeps, budget, dev metrics, the search and the command; ``reference-tuned.json`` beside
it is the 1.2x total-effort point in the format ``lfdo-eval --tuned`` reads;
``OUT/trials.csv`` has one row per trial and ``OUT/stages/`` each experiment's trials
(``--resume`` reuses the finished ones). Ctrl-C stops the running experiment's trials
and ends the sweep with status 130, writing no JSON; the same command with ``--resume``
then reuses the finished experiments and the stopped one's finished trials, runs the
missing trials and writes the picks an uninterrupted run writes (exactly so at
``--max-concurrent 1``; trials side by side finish in an order that varies between runs
anyway). The installed package is never written by
default: the shipped files (``baselines/models/classical-tuned.json``,
:data:`SHIPPED_JSON`, read by the policy registry, and ``reference-tuned.json``) change
only with ``--json`` naming the first.

Local Ray is started in-process (``--address ADDR`` attaches to a running cluster
instead); Tune's experiment state is in ``OUT/tune/`` (``--storage URI``: Tune's
``storage_path``) and ``--resume`` restores a training sweep's (``Tuner.restore``; give
the same options again), running only the trials that had not finished. On a cluster
whose nodes do not all see ``--out``, trials there send their run folders back (one
warning says so: :mod:`lfdo_env.baselines.raycluster`). Ray is optional:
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
import signal
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from lfdo_env import classical, make_env
from lfdo_env.baselines import evaluate as ev
from lfdo_env.baselines import train_residual as tr
from lfdo_env.baselines import tuning
from lfdo_env.baselines.evaluate import effort, rms_error
from lfdo_env.baselines.helpformat import RawDescriptionHelpFormatter
from lfdo_env.baselines.raycluster import (
    bring_back,
    check_sweep_storage,
    sweep_token,
    trial_folder,
)
from lfdo_env.baselines.rundir import (
    bounded_name,
    check_writable,
    claim,
    missing_dirs,
    os_error_line,
    release,
    remove_created,
)
from lfdo_env.checkpoints import atomic_write_text
from lfdo_env.core.simulate import record
from lfdo_env.envs.families import VALIDATION_SEEDS, get_family, refuse_test_seeds
from lfdo_env.errors import ConfigError, check_int, did_you_mean
from lfdo_env.shipped import check_tuned

PAPER_GAINS = {"k": 0.5, "l": 1.0, "tau": 1.0}
"""The paper's gains (its numerical study), the classical baseline's reference point."""
CLASSICAL_SEEDS = 16
"""Dev episodes per classical trial (seeds ``VALIDATION_SEEDS[:16]`` of the family)."""
TRIALS = {"reference": 28, **{d.name: d.trials for d in classical.TABLE}}
"""TPE trials per budget of each design's search per order (its studies share every
trial), beyond the initial points (the paper's gains and, for the paper's controller, the
1-D line of ``k``): the paper's controller's here, each classical design's its
:attr:`~lfdo_env.classical.Design.trials`. Also the designs ``--designs`` takes."""
FAMILY_TRIALS = 40
"""TPE trials of each robustness family's search (the paper's controller, order 2, one
budget)."""
SHIPPED_JSON = Path(__file__).resolve().parent / "models" / "classical-tuned.json"
"""The tuned policies shipped with the package; ``--classical`` writes it only when
``--json`` names it (:func:`json_path`). ``reference-tuned.json`` beside it (the
``reference-tuned`` entry in the format ``lfdo-eval --tuned`` reads) is written with it."""
LEGACY_NAME = "reference-tuned.json"


ROBUSTNESS_FAMILIES = ("noisy", "delayed", "switching", "directed", "uncertain-gain", "compound")


def json_path(args) -> Path:
    """Where ``--classical`` writes its ``classical-tuned.json``: ``--json`` if given, else
    ``OUT/classical-tuned.json`` (never the installed package's file by default); its
    ``reference-tuned.json`` goes beside it."""
    return Path(args.json) if args.json is not None else Path(args.out) / "classical-tuned.json"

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
def validation_batch(order: int, gains: dict, n_seeds: int, family: str = "train",
                     seeds=None):
    """The core :class:`~lfdo_env.core.system.Batch` of ``n_seeds`` validation episodes
    under the ``reference`` controller with ``gains``: episode ``j`` is exactly what
    ``make_env("paper", family=family, order=order, **gains).reset(seed=VALIDATION_SEEDS[j])``
    plays (the family draw, then the signals' random parts, from one RNG). ``seeds``: the
    episodes' seeds instead (default: ``VALIDATION_SEEDS[:n_seeds]``); a seed of the sealed
    test split is refused (ConfigError naming ``seeds``): tuning never reads it."""
    seeds = VALIDATION_SEEDS[:n_seeds] if seeds is None else seeds
    refuse_test_seeds("seeds", seeds)
    return tuning.dev_batch(order, {"controller": "reference", **gains}, seeds, family)


def evaluate_gains(order: int, k: float, l: float, tau: float,
                   n_seeds: int = CLASSICAL_SEEDS, seeds=None) -> dict:
    """Mean RMS tracking error and mean effort of the reference controller with gains
    (k, l, tau) over ``n_seeds`` validation episodes of the ``train`` family, rolled in one
    batched call; ``rms_per_seed``/``effort_per_seed`` and ``diverged`` (count) too.
    A diverged episode makes both means ``inf``. ``seeds``: as :func:`validation_batch`'s
    (default: ``VALIDATION_SEEDS[:n_seeds]``; test seeds are refused)."""
    batch, n_steps = validation_batch(order, {"k": k, "l": l, "tau": tau}, n_seeds, seeds=seeds)
    rms, eff, div = [], [], 0
    for traj in record(batch, n_steps):
        err = np.linalg.norm(traj.x - traj.x0[:, None, :], axis=-1)  # (T, N) ||x_i - x_0||
        rms.append(rms_error(err))
        eff.append(effort((traj.u ** 2).sum(axis=-1), traj.scenario.dt))
        div += int(traj.diverged)
    bad = div > 0
    return {"rms": math.inf if bad else float(np.mean(rms)),
            "effort": math.inf if bad else float(np.mean(eff)),
            "diverged": div, "rms_per_seed": rms, "effort_per_seed": eff}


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


def classical_trial(config: dict, ctx: dict | None = None) -> None:
    """Tune trainable: one point of a design's search box scored on the dev episodes
    (:func:`lfdo_env.baselines.tuning.score`), reporting the stage's ``objective`` and
    the metrics."""
    _one_thread()
    params = {g: float(config[g]) for g in ctx["space"]}
    r = tuning.score(ctx["design"], ctx["order"], params, ctx["seeds"], ctx["family"])
    _report({"objective": tuning.objective(r, ctx["paper"], ctx["metric"], ctx["ratio"]),
             **tuning.public(r)})


def train_trial(config: dict) -> None:
    """Tune trainable: one ``lfdo-train`` run in ``run_dir`` (resumed from its latest
    checkpoint, or started afresh, if an earlier attempt was cut short), then scored on
    validation episodes."""
    _one_thread()
    p = config["trial"]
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
    curve = tr.read_curve(run)  # (0, 3) for a run that finished no episode: no file
    ret = float(curve[-max(1, len(curve) // 10):, 1].mean()) if curve.size else math.nan
    val = validation_rms(run / "model.zip", p["val_episodes"])
    stayed = bring_back(p, run)  # None: the run folder is in --out/trials/<name>
    _report({"val_rms": val, "mean_episode_return": ret,
             "follower_steps": int(cfg["follower_steps"]), "trained": 1,
             **({"run_dir": stayed} if stayed else {})})


def validation_rms(model: Path, n: int) -> float:
    """Mean RMS tracking error of a trained model on ``n`` validation episodes of the
    ``train`` family (``lfdo-eval --model MODEL --scenarios train --n-seeds n``)."""
    refuse_test_seeds("val_episodes", VALIDATION_SEEDS[:n])
    rows = [ev.run_episode(ev.Job(str(model), "train", j, split="dev")) for j in range(n)]
    vals = [r["rms_error"] for r in rows if r["status"] in ("ok", "diverged")]
    return float(np.mean(vals)) if len(vals) == n else math.nan


class Interrupted(RuntimeError):
    """A sweep stopped before all its trials reported (Ctrl-C, or failed trials)."""


_CTRL_C = {"seen": False}
"""Set by :class:`_CtrlC` on the first SIGINT of a ``--classical`` sweep; read by the
stage's stopper and searcher (a plain dict: they are pickled with the tuner)."""


def interrupted() -> bool:
    """True once Ctrl-C has asked the ``--classical`` sweep to stop."""
    return _CTRL_C["seen"]


class _CtrlC:
    """Ctrl-C during ``--classical``: the first SIGINT asks the sweep to stop (the running
    stage's Tune loop ends through :func:`_stopper`, keeping its finished trials for
    ``--resume``; no later stage starts, no JSON is written), a second raises
    KeyboardInterrupt at once. Tune's own SIGINT handler is off meanwhile: it ends the
    stage's loop as if the search had finished, and stays installed after it, so that a
    Ctrl-C between stages did nothing."""

    def __enter__(self):
        def handler(signum, frame):
            if _CTRL_C["seen"]:
                raise KeyboardInterrupt
            _CTRL_C["seen"] = True
            print("\nlfdo-sweep: SIGINT received; stopping the running trials (Ctrl-C again "
                  "to abort at once)", file=sys.stderr, flush=True)

        _CTRL_C["seen"] = False
        self._env = os.environ.get("TUNE_DISABLE_SIGINT_HANDLER")
        try:
            self._old = signal.signal(signal.SIGINT, handler)
        except ValueError:  # not the main thread: leave the handlers (and Tune's) alone
            self._old = None
            return self
        os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = "1"
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            if self._env is None:
                os.environ.pop("TUNE_DISABLE_SIGINT_HANDLER", None)
            else:
                os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = self._env
        return False


def _stopper():
    """A Tune stopper that ends the experiment once :func:`interrupted`."""
    from ray.tune.stopper import Stopper

    class OnCtrlC(Stopper):
        def __call__(self, trial_id, result):
            return False

        def stop_all(self):
            return interrupted()

    return OnCtrlC()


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
    """One trials.csv row of a training trial from its parameters and last result."""
    def num(x):
        return f"{x:.6g}" if isinstance(x, float) else ("" if x is None else x)

    if status == "completed" and "trained" not in result:
        status = "stopped"  # by the scheduler (ASHA) before the end of training
    return {"trial": p["name"], "status": status, "val_rms": num(result.get("val_rms")),
            "mean_episode_return": num(result.get("mean_episode_return")),
            "follower_steps": num(result.get("follower_steps")),
            "run_dir": result.get("run_dir", p["run_dir"]),
            "params": json.dumps(p["params"], sort_keys=True)}


def write_csv(path: Path, columns: tuple, rows: list) -> None:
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
    return bounded_name(trial.config["trial"]["name"])


def _storage(args) -> str | None:
    """``--storage``: a URI as given, a local path made absolute (None: --out/tune)."""
    st = getattr(args, "storage", None)
    return st if st is None or "://" in st else str(Path(st).resolve())


def _token(out) -> str:
    return sweep_token(out)


def start_ray(args):
    ray, _ = _import_ray()
    env = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    if args.address:
        ray.init(address=args.address, runtime_env={"env_vars": env}, log_to_driver=False)
        check_sweep_storage(ray, args.out, _storage(args))  # a warning without shared storage
    else:
        ray.init(num_cpus=args.max_concurrent, include_dashboard=False, log_to_driver=False,
                 runtime_env={"env_vars": env})
    return ray


# -- training sweeps -----------------------------------------------------------------------
def _train_fields() -> dict:
    return {f.name: f for f in dataclasses.fields(tr.Args)}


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
        valid = sorted(set(fields) - set(MANAGED))
        raise ConfigError(f"{what}: unknown lfdo-train option {raw!r}{did_you_mean(name, valid)}; "
                          "expected one of the options of lfdo-train --help")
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
def classical_groups(args) -> list:
    """The searches of ``--classical``, one Tune experiment each: per design and order on
    the ``train`` family every budget of its front; per robustness family (``--families``,
    second order) the paper's controller under that family's one budget."""
    groups = []
    for design in args.designs:
        fronts = tuning.BUDGETS if design == "reference" else tuning.DESIGN_BUDGETS
        budgets = [(m, r) for m, rs in fronts.items() for r in rs] + [(None, None)]
        for order in args.order:
            groups.append({"design": design, "order": order, "family": "train",
                           "budgets": budgets, "trials": args.trials[design]})
    if 2 in args.order and "reference" in args.designs:
        for fam in args.families:
            groups.append({"design": "reference", "order": 2, "family": fam,
                           "budgets": [tuning.FAMILY_BUDGET], "trials": args.family_trials})
    return groups


def budget_searcher(space: dict, budgets: list, paper: dict, points: list, trials: int,
                    seed: int):
    """A Tune searcher holding one Optuna TPE study (multivariate, seeded ``seed + j``) per
    budget ``j`` over the log-uniform box ``space``: ``points`` first (scored once, told to
    every study), then ``trials`` per budget, the studies asking in turn. Every finished
    trial is told to *every* study with that study's objective
    (:func:`lfdo_env.baselines.tuning.objective`), so that each budget's sampler learns
    from all the evaluations of the group.

    ``log`` records every suggestion and every result in the order the studies saw them;
    ``replay(log)`` on a fresh searcher (the same arguments) repeats those calls, so an
    interrupted stage continues where it stopped: the suggestions that had no result
    (running at Ctrl-C) are handed out again first, and the studies end as they would
    have without the interrupt (the same picks where trials run one at a time). Results
    that arrive after Ctrl-C (:func:`interrupted`) are not taken."""
    import optuna
    from optuna.distributions import FloatDistribution
    from ray.tune.search import Searcher

    class BudgetStudies(Searcher):
        def __init__(self):
            super().__init__(metric="objective", mode="min")
            self.dists = {g: FloatDistribution(lo, hi, log=True) for g, (lo, hi) in space.items()}
            self.studies = [optuna.create_study(direction="minimize", sampler=optuna.samplers.
                                                TPESampler(seed=seed + j, multivariate=True,
                                                           n_startup_trials=4))
                            for j in range(len(budgets))]
            self.queue = [{g: min(max(float(p[g]), lo), hi) for g, (lo, hi) in space.items()}
                          for p in points]
            self.limit = len(self.queue) + trials * len(budgets)
            self.count, self.live, self.rows = 0, {}, []
            self.log, self.redo = [], []

        @property
        def finished(self) -> bool:
            """Every trial of the stage suggested and told."""
            return self.count >= self.limit and not self.live and not self.redo

        def set_search_properties(self, metric, mode, config, **spec):
            return True

        def suggest(self, trial_id):
            if self.redo:  # suggested before an interrupt, never told
                self.live[trial_id] = self.redo.pop(0)
                return dict(self.live[trial_id][2])
            if self.count >= self.limit:
                return Searcher.FINISHED
            if self.queue:
                j, ot, params = None, None, self.queue.pop(0)
            else:
                j = self.count % len(self.studies)
                ot = self.studies[j].ask(self.dists)
                params = dict(ot.params)
            self.live[trial_id] = (j, ot, params, self.count)
            self.log.append(["suggest", params])
            self.count += 1
            return dict(params)

        def on_trial_complete(self, trial_id, result=None, error=False):
            if interrupted():  # stopped by Ctrl-C: run again on --resume
                return
            j, ot, params, n = self.live.pop(trial_id)
            ok = not error and result is not None and "rms" in result
            if ok:  # the group's record of every trial (Tune's own files are off)
                result = {k: result[k] for k in tuning.RESULT_KEYS}
                self.rows.append({**params, **result})
            self.log.append(["result", n, result if ok else None])
            for i, study in enumerate(self.studies):
                val = tuning.objective(result, paper, *budgets[i]) if ok else math.log(1e4)
                if i == j:
                    study.tell(ot, val)
                else:
                    study.add_trial(optuna.trial.create_trial(
                        params=params, distributions=self.dists, value=val))

        def replay(self, log: list) -> None:
            ids = []
            for event in log:
                if event[0] == "suggest":
                    ids.append(f"replay-{len(ids)}")
                    if self.suggest(ids[-1]) != event[1]:
                        raise ConfigError("resume: the interrupted stage was run with other "
                                          "options; give the same options again")
                else:
                    self.on_trial_complete(ids[event[1]], event[2], error=event[2] is None)
            self.redo = list(self.live.values())
            self.live = {}

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return BudgetStudies()


def run_search(name: str, ctx: dict, searcher, args) -> list:
    """One Tune experiment of :func:`classical_trial` under ``searcher``
    (:func:`budget_searcher`), at most ``--max-concurrent`` trials at once; one row
    (params and metrics, as the searcher was told them) per trial that reported. With
    ``--resume``, a finished experiment's rows come from ``OUT/stages/<name>.json``.

    Stopped by Ctrl-C (or with trials the searcher was never told), the stage writes its
    searcher's log to ``OUT/stages/<name>.partial.json`` and raises :class:`Interrupted`;
    ``--resume`` replays that log (``searcher.replay``) and runs only the missing trials."""
    stage_file = Path(args.out) / "stages" / f"{name}.json"
    partial = stage_file.with_suffix(".partial.json")
    if args.resume and stage_file.is_file():
        return json.loads(stage_file.read_text())
    if args.resume and partial.is_file():
        searcher.replay(json.loads(partial.read_text()))
    _, tune = _import_ray()
    import optuna
    from ray.tune.search import ConcurrencyLimiter

    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    os.environ["TUNE_DISABLE_AUTO_CALLBACK_LOGGERS"] = "1"  # no TensorBoard/CSV per trial
    storage = _storage(args) or str(Path(args.out).resolve() / "tune")  # --storage URI
    fn = tune.with_resources(tune.with_parameters(classical_trial, ctx=ctx), {"cpu": 1})
    tuner = tune.Tuner(
        fn, tune_config=tune.TuneConfig(
            search_alg=ConcurrencyLimiter(searcher, max_concurrent=args.max_concurrent),
            num_samples=-1, reuse_actors=True,
            trial_dirname_creator=lambda t: f"t{t.trial_id}"),
        run_config=tune.RunConfig(name=name, storage_path=storage, verbose=0,
                                  stop=_stopper()))
    tuner.fit()
    stage_file.parent.mkdir(parents=True, exist_ok=True)
    if interrupted() or not searcher.finished:
        atomic_write_text(partial, json.dumps(searcher.log))
        told = sum(e[0] == "result" for e in searcher.log)
        raise Interrupted(f"stage {name} stopped after {told} of {searcher.limit} trials")
    rows = [{**r, "stage": name} for r in searcher.rows]
    atomic_write_text(stage_file, json.dumps(rows))
    partial.unlink(missing_ok=True)
    return rows


def _finalise_all(jobs: list) -> list:
    """:func:`lfdo_env.baselines.tuning.finalise` for each job, as Ray tasks side by side."""
    import ray

    def run(job):
        _one_thread()
        return tuning.finalise(**job)

    task = ray.remote(num_cpus=1)(run)
    return ray.get([task.remote(j) for j in jobs])


def tune_group(g: dict, args, seeds: list, start: dict | None = None) -> tuple:
    """``(rows, paper, picks)`` of one group (:func:`classical_groups`): the paper gains'
    dev score (every budget's unit), every trial, and the pick of each budget
    (``{budget name: finalise(...) or None}``)."""
    design, order, fam = g["design"], g["order"], g["family"]
    space = tuning.SPACES[(design, order)]
    paper = tuning.public(tuning.score("reference", order, tuning.paper_params("reference", order),
                                       seeds, fam, substeps=1))
    if paper["diverged"]:
        if fam != "train":  # no effort unit to budget against (e.g. compound, by design)
            return None, paper, None
        raise RuntimeError(f"order {order}, {fam}: the paper gains diverge on dev seeds")
    ctx = {"design": design, "order": order, "family": fam, "seeds": seeds,
           "paper": paper, "metric": None, "ratio": None, "space": list(space)}
    points = [tuning.paper_params(design, order)] + tuning.k_line(design, order)
    if start is not None:
        points.append(start)
    searcher = budget_searcher(space, g["budgets"], paper, points, g["trials"],
                               args.search_seed)
    rows = run_search(f"{design}-o{order}-{fam}", ctx, searcher, args)
    jobs = [{"design": design, "order": order, "rows": rows, "paper": paper,
             "metric": m, "ratio": r, "seeds": seeds, "family": fam}
            for m, r in g["budgets"]]
    picks = _finalise_all(jobs)
    return rows, paper, {tuning.budget_name(m, r): p
                         for (m, r), p in zip(g["budgets"], picks, strict=True)}


DEFAULT_EVALUATED = ("reference-tuned", "reference-tuned@track1.2", "reference-tuned@free",
                     *(tuning.policy_name(d.name, "total", 1.2) for d in classical.TABLE))
"""The tuned policies among ``lfdo-eval``'s defaults (``evaluate`` in the JSON): the
1.2x total- and tracking-effort points and the unconstrained one of the paper's
controller, and each classical design's 1.2x total-effort point (``adrc-tuned``,
``lqr-tuned``). The rest of the front and the
per-family gains run when named (``lfdo-eval --policies ...``) and on the Pareto figure."""


def sweep_classical(args, argv_text: str) -> dict:
    """Tune every group (:func:`classical_groups`); write ``classical-tuned.json`` (and
    ``reference-tuned.json`` beside it), ``trials.csv``; return the JSON document."""
    seeds = list(VALIDATION_SEEDS[:args.n_seeds])
    tuning.refuse_test_seeds(seeds)
    t0 = time.perf_counter()
    doc = {"format": "lfdo-classical-tuned/1", "command": argv_text,
           "dev_seeds": {"name": "VALIDATION_SEEDS", "first": seeds[0], "count": len(seeds)},
           "search": {"algorithm": "Optuna TPE (multivariate, seeded), one study per "
                                   "budget sharing every trial, through a Ray Tune searcher "
                                   "(sweep.budget_searcher), log-uniform boxes",
                      "trials_per_budget": dict(args.trials),
                      "family_trials": args.family_trials, "search_seed": args.search_seed,
                      "max_concurrent": args.max_concurrent},
           "substeps_rule": (f"smallest of {list(tuning.RULE_SUBSTEPS)} whose mean RMS on the "
                             f"first {tuning.RULE_SEEDS} dev episodes is within "
                             f"{tuning.RULE_TOLERANCE:.0%} of substeps="
                             f"{tuning.RULE_REFERENCE}'s"),
           "paper": {}, "policies": {}}
    all_rows = []
    start = None
    for g in classical_groups(args):
        if interrupted():  # Ctrl-C between two stages' Tune loops
            raise Interrupted("stopped between stages")
        design, order, fam = g["design"], g["order"], g["family"]
        print(f"lfdo-sweep: {design} order {order} on {fam}")
        t1 = time.perf_counter()
        rows, paper, picks = tune_group(g, args, seeds, start if fam != "train" else None)
        doc["paper"].setdefault(fam, {})[str(order)] = paper
        if rows is None:
            why = (f"the paper gains diverge on {paper['diverged']} of its dev episodes: no "
                   "effort unit for the family's budget")
            doc["search"].setdefault("skipped", {})[fam] = why
            print(f"  {fam}: not tuned ({why})")
            continue
        for r in rows:
            all_rows.append({"design": design, "order": order, "family": fam, **r})
        for bname, pick in picks.items():
            metric = None if bname == "free" else bname.rstrip("0123456789.")
            ratio = None if metric is None else float(bname[len(metric):])
            name = tuning.policy_name(design, metric, ratio, fam)
            if pick is None:
                print(f"  {name}: no feasible trial")
                continue
            entry = doc["policies"].setdefault(name, {
                "design": design, "family": fam,
                "budget": {"metric": metric, "ratio": ratio, "name": bname},
                "evaluate": name in DEFAULT_EVALUATED, "orders": {}})
            entry["orders"][str(order)] = {
                "params": pick["params"], "substeps": pick["substeps"],
                "options": {**tuning.options(design, order, pick["params"]),
                            "substeps": pick["substeps"]},
                "dev": pick["dev"], "trials": len(rows)}
            d = pick["dev"]
            print(f"  {name:28s} rms {d['rms']:.4g} (paper {paper['rms']:.4g}) total "
                  f"x{d['total_effort'] / paper['total_effort']:.3f} track "
                  f"x{d['tracking_effort'] / paper['tracking_effort']:.2f} peak10% "
                  f"x{d['peak_u_transient'] / paper['peak_u_transient']:.2f} substeps "
                  f"{pick['substeps']}")
            if (design, fam, bname) == ("reference", "train", "total1.2") and order == 2:
                start = pick["params"]
        doc["search"].setdefault("groups", []).append(
            {"design": design, "order": order, "family": fam, "trials": len(rows),
             "wall_s": round(time.perf_counter() - t1, 1)})
    if interrupted():
        raise Interrupted("stopped after the last stage")
    doc["search"]["trials"] = len(all_rows)
    doc["search"]["wall_s"] = round(time.perf_counter() - t0, 1)
    path = json_path(args)
    write_json(path, doc)
    cols = ("design", "order", "family", "stage") + tuple(sorted(
        {k for r in all_rows for k in r} - {"design", "order", "family", "stage"}))
    write_csv(Path(args.out) / "trials.csv", cols, all_rows)
    print(f"wrote {path} ({len(doc['policies'])} policies, {len(all_rows)} trials) and "
          f"{Path(args.out) / 'trials.csv'}")
    return doc


def write_json(path: Path, doc: dict) -> None:
    """Write ``doc`` to ``path`` (a ``classical-tuned.json``) and, when it has
    ``reference-tuned``, its :func:`legacy_document` to ``reference-tuned.json`` beside it.
    Both are checked first, as their readers will read them (:func:`lfdo_env.classical.
    check_tuned_document`, :func:`lfdo_env.shipped.check_tuned`): a document they would
    refuse is a ConfigError naming the field, and nothing is written. Each file goes to a
    temporary name and is renamed into place (an interrupt leaves it whole, old or new)."""
    texts = {path: json.dumps(doc, indent=2) + "\n"}
    classical.check_tuned_document(json.loads(texts[path]), f"tuned: {str(path)!r}")
    if "reference-tuned" in doc["policies"]:
        legacy = path.parent / LEGACY_NAME
        texts[legacy] = json.dumps(legacy_document(doc), indent=2) + "\n"
        check_tuned(json.loads(texts[legacy]), f"tuned: {str(legacy)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    for p, text in texts.items():
        atomic_write_text(p, text)


def legacy_document(doc: dict) -> dict:
    """The ``reference-tuned`` entry of a ``classical-tuned.json`` in the format of
    ``reference-tuned.json`` (what ``lfdo-eval --tuned`` and ``load_policy("reference-tuned",
    tuned=...)`` read): per order the gains, ``substeps`` and its dev RMS and total effort
    beside the paper gains'."""
    e = doc["policies"]["reference-tuned"]
    d = doc["dev_seeds"]
    out = {"policy": "reference-tuned", "command": doc["command"], "family": "train",
           "selection": f"validation seeds {d['first']}..{d['first'] + d['count'] - 1}, "
                        "mean RMS subject to mean total effort <= 1.2x paper gains, "
                        "the whole gain vector (classical-tuned.json)",
           "effort_budget": 1.2, "orders": {}}
    for o, v in sorted(e["orders"].items()):
        paper = doc["paper"]["train"][o]
        out["orders"][o] = {**v["params"], "substeps": v["substeps"], "rms": v["dev"]["rms"],
                            "effort": v["dev"]["total_effort"], "paper_rms": paper["rms"],
                            "paper_effort": paper["total_effort"]}
    return out

# -- command line ---------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """lfdo-sweep's arguments; every help text states the true default."""
    p = argparse.ArgumentParser(prog="lfdo-sweep", description=tr._plain(__doc__.split("\n\n")[0]),
                                formatter_class=RawDescriptionHelpFormatter,
                                epilog=tr._plain(__doc__.split("\n\n", 1)[1]))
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
                   help="tune the classical controllers (the paper's over its whole gain "
                        "vector, ADRC, LQR) instead of training")
    p.add_argument("--order", type=int, nargs="+", default=[2], choices=(1, 2),
                   help="--classical: the orders to tune (default: 2)")
    p.add_argument("--designs", nargs="+", default=list(TRIALS), choices=tuple(TRIALS),
                   help="--classical: the designs to tune (default: "
                        + " ".join(TRIALS) + ")")
    p.add_argument("--families", nargs="*", default=list(ROBUSTNESS_FAMILIES),
                   help="--classical: robustness families to tune the paper's controller "
                        "on (second order; default: " + " ".join(ROBUSTNESS_FAMILIES)
                        + "; none: give the option alone)")
    p.add_argument("--n-seeds", type=int, default=CLASSICAL_SEEDS,
                   help=f"--classical: dev episodes per trial (default: {CLASSICAL_SEEDS})")
    p.add_argument("--trials", type=int, nargs=len(TRIALS), default=None,
                   metavar=tuple(name.upper() for name in TRIALS),
                   help="--classical: TPE trials per budget of each design's search "
                        "(default: " + ", ".join(f"{k} {v}" for k, v in TRIALS.items()) + ")")
    p.add_argument("--family-trials", type=int, default=FAMILY_TRIALS,
                   help=f"--classical: TPE trials per robustness family (default: "
                        f"{FAMILY_TRIALS})")
    p.add_argument("--search-seed", type=int, default=0,
                   help="--classical: the samplers' seed (default: 0)")
    p.add_argument("--json", default=None,
                   help="--classical: the JSON to write (default: classical-tuned.json in "
                        "--out; name the package's baselines/models/classical-tuned.json "
                        "to replace the shipped policies; reference-tuned.json is written "
                        "beside it)")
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
    t = args.trials
    args.trials = dict(TRIALS) if t is None else dict(zip(TRIALS, t, strict=True))
    return args


def validate(args) -> None:
    check_int("max_concurrent", args.max_concurrent, 1)
    if args.storage is not None and not args.storage.strip():
        raise ConfigError("storage: --storage is empty; expected a URI (s3://...) or a path")
    if args.classical:
        if args.smoke or args.asha or args.seeds or args.family or args.grid or args.set:
            raise ConfigError("classical: --smoke, --asha, --seeds, --family, --grid and --set "
                              "are for training sweeps")
        check_int("n_seeds", args.n_seeds, 1, 10**4)
        for name, v in args.trials.items():
            check_int(f"trials ({name})", v, 0, 10**5)
        check_int("family_trials", args.family_trials, 1, 10**5)
        for fam in args.families:
            if fam == "train":
                raise ConfigError("families: 'train' is tuned anyway; name robustness families")
            get_family(fam)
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
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    created = []
    try:
        if not str(args.out).strip():
            raise ConfigError("out: --out is empty; expected an output directory")
        created = missing_dirs(args.out)
        claim(args.out, "lfdo-sweep")  # one sweep per directory (its trials are inside)
        check_writable(args.out)
        validate(args)
        trials = None if args.classical else training_trials(args)
        _import_ray()
    except ConfigError as exc:
        release(args.out)
        remove_created(created)  # a refused sweep leaves no --out behind
        print(f"lfdo-sweep: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    del trials
    try:
        _sweep(args, argv)
    except ConfigError as exc:  # --resume with other options than the stage it finishes
        print(f"lfdo-sweep: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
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
                with _CtrlC():
                    sweep_classical(args, cmd)
            except (Interrupted, KeyboardInterrupt) as exc:
                why = str(exc) or "aborted by a second Ctrl-C"
                print(f"lfdo-sweep: interrupted ({why}); {json_path(args)} not written; the "
                      "same command with --resume runs the missing trials", file=sys.stderr)
                raise SystemExit(130 if interrupted() else 1) from None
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
