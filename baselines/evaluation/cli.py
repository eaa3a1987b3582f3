"""Baseline evaluation: the paper's controller (at the paper's and at tuned gains), its
ablations and learned residuals (every shipped training seed), side by side on the paper's
scenarios and on held-out scenario families, with rliable intervals and the classical
controller's effort/error Pareto front.

    lfdo-eval                                  # the whole default evaluation (< 3 min)
    lfdo-eval --policies reference residual-ppo --scenarios paper heldout
    lfdo-eval --model runs/my-residual/model.zip --out results/mine
    lfdo-eval --ray                            # the episodes on a local Ray (or --ray ADDRESS)

Policies: ``consensus``, ``no-u0-observer``, ``no-f0-observer``, ``no-fi-observer``
(the core's baselines), ``reference`` (the paper's observer-based controller at the
scenario's gains), ``reference-tuned`` (the same controller with its gain vector and
substeps per order from ``baselines/models/reference-tuned.json``, written by ``lfdo-sweep
--classical``, or ``--tuned PATH``; on every scenario and family draw; skipped with one
warning when the shipped file is missing, while a ``--tuned PATH`` that is missing or
malformed is an error before any episode), the other tuned classical policies of
``classical-tuned.json`` (``reference-tuned@free``, ``adrc-tuned``, ...: by name, an order
they have no gains for skipped), the shipped learned
residuals, every training seed (files ``NAME-order<k>-seed<s>.zip``; docs/model-cards.md):
``residual-ppo`` (on the paper's controller, trained on ``train``), ``residual-ppo-lqr``
(the same on ``lqr-tuned``), ``residual-ppo-robust`` and ``residual-ppo-robust-lqr``
(trained on ``train`` and every robustness family, with the obs-specs entries),
``residual-ppo-ug`` (the first recipe on ``reference-tuned-uncertain-gain``) and
``residual-ppo-directed`` (the same on ``reference-tuned-directed``, trained on ``train`` and
``directed``; both order 2 only, by name, not defaults), and any
model given with ``--model [NAME=]PATH`` (an SB3 zip with its config beside it: an
``lfdo-train`` run's ``config.json``, or for a zip saved by plain SB3 a sidecar
``<stem>.json`` holding ``{"algo": ..., "env_kwargs": {...}}``, or that config from
``--model-option``; labelled NAME, by default the zip's stem or the run's folder name; one
training seed, its config's). A policy of the user's (registered, ``--import``, or a
``--model``) is checked once per order before any episode
(:func:`~lfdo_env.checkpoints.check_policy`).

Scenarios: ``paper`` (second order), ``paper-first-order`` (deterministic: one episode
each) and the families ``heldout``, ``ood-large``, ``ood-fast`` (second order, evaluated
on ``--n-seeds`` seeds of ``--split``: ``test``, the default, the sealed ``TEST_SEEDS``
that no training, tuning or selection reads; ``dev``, ``DEV_SEEDS``, for decisions). For
model selection use ``--scenarios train --split dev``: the training family on
``VALIDATION_SEEDS``. ``--horizon-factor 2`` (``--suite horizon``) runs every scenario for
twice its duration, with a row per window ``[0, T]`` and ``[T, 2T]``.

Writes to ``--out`` (default ``results/``), which must be empty or absent unless
``--resume`` (keep the rows of this run's plan, run the missing ones; a row of another
plan is dropped, one of another split refused: :func:`resumable`) or ``--overwrite``
(first remove an earlier run's outputs, :data:`~.output.OUTPUT_FILES`; other files stay),
and is held by one run at a time (``OUT/.lfdo.lock``, :mod:`~lfdo_env.baselines.rundir`: a
second run there exits at once, naming the holder):

- ``results.csv``: one row per policy, scenario, split, window, episode seed and training
  seed (``train_seed``, empty for the deterministic controllers);
- ``summary.json``: per policy, scenario and metric ``mean``, ``std``, ``iqm``,
  ``median``, ``p90``, ``max`` with their 95% intervals (a stratified bootstrap over
  training seeds x episodes; a deterministic controller is one run, so its interval comes
  from the episodes only; see :mod:`~.stats`), the divergence rate, a learned policy's
  within- and between-pipeline spread, the mean ratios to ``reference``; ``paired``: every
  learned or tuned policy against `reference` and every tuned one on the same episodes (ratio of
  means and probability of improvement, paired intervals); ``headline``; ``pipelines``;
- ``pareto.csv`` / ``pareto.png``: the classical fronts (``reference`` with k alone swept
  over ``PARETO_KS``, l and tau at the scenario's, i.e. the paper's, values; every tuned
  classical policy of ``classical-tuned.json``) against total effort, tracking effort and
  transient peak |u|, every policy a point with its interval (:func:`pareto_sweep`);
- ``iqm_ci.png`` (rliable's interval estimates), ``performance_profile.png`` (rliable's
  profile of reference RMS / policy RMS per episode), ``tracking_error_paper.png``,
  ``paper_figure_reference.png`` and ``summary.png``.
"""


from __future__ import annotations

import argparse
import json
import os
import sys
import textwrap
import time
from pathlib import Path

from lfdo_env import plotting
from lfdo_env.checkpoints import SHIPPED, PolicyLayoutError, atomic_write_text, check_policy
from lfdo_env.envs.families import FAMILIES as FAMILY_TABLE
from lfdo_env.envs.families import list_families
from lfdo_env.errors import ConfigError, unknown_name
from lfdo_env.registry import get_policy, list_policies, policy_names
from lfdo_env.simulation import simulate

from ..helpformat import HelpFormatter
from ..rundir import check_writable, claim, entries, os_error_line, release
from .jobs import (
    DEFAULT_POLICIES,
    DEFAULT_SCENARIOS,
    DEFAULT_SEEDS,
    FIXED,
    MAX_SEEDS,
    ROBUSTNESS,
    SPLIT_NAMES,
    SUITE_HORIZON,
    SUITE_SEEDS,
    SUITES,
    TUNED,
    Job,
    is_learned,
    row_key,
    scenario_order,
)
from .output import RowWriter, _load_curves, clear_outputs, print_table, read_rows, write_outputs
from .pareto import PARETO_KS, pareto_sweep
from .policies import (
    MODELS_ENV,
    TUNED_SETTINGS,
    check_model,
    dev_scores,
    load_policy,
    models,
    parse_models,
    pipeline_info,
    read_tuned,
    set_models,
    train_seeds,
    tuned_gains,
    tuned_path,
)
from .schedule import IMPORTS_ENV, import_ray, run_all
from .stats import summarise
from .table import fitted
from .worker import import_user_module

PARETO_SEEDS = 20
"""Episodes per family of the k-sweep (``pareto.csv``): the first 20 of the evaluation's
(the sweep rolls nine gains per episode; the front's shape needs no more)."""


def build_parser() -> argparse.ArgumentParser:
    """lfdo-eval's arguments; every help text states the true default."""
    p = argparse.ArgumentParser(prog="lfdo-eval", description=__doc__.split("\n\n")[0],
                                formatter_class=HelpFormatter)
    p.add_argument("--policies", nargs="+", default=list(DEFAULT_POLICIES),
                   help="policy names (default: all of " + " ".join(DEFAULT_POLICIES) + ")")
    p.add_argument("--import", dest="imports", action="append", default=[], metavar="MODULE",
                   help="import MODULE first (repeatable): a module name, a module in the "
                        "current directory (mypol) or a file (./mypol.py), e.g. one that "
                        "registers user policies with lfdo_env.register_policy, so that "
                        "--policies can name them; the workers import it too (default: none)")
    p.add_argument("--model", action="append", default=[], metavar="[NAME=]PATH",
                   help="an SB3 model .zip (or an lfdo-train run folder) labelled NAME in "
                        "the tables and results.csv (default label: the zip's stem, a run's "
                        "folder name), its config beside it (lfdo-train's, or a sidecar "
                        "STEM.json {\"algo\": \"ppo\", \"env_kwargs\": {...}}) or "
                        "from --model-option (repeatable; default: none)")
    p.add_argument("--model-option", dest="model_options", action="append", default=[],
                   metavar="KEY=VALUE",
                   help="the config of each --model without one beside it: algo=ppo|sac|td3 "
                        "(default: read from the zip) or an env option it was trained with, "
                        "VALUE as JSON or a string, e.g. control=direct (repeatable; default: "
                        "none, the env's defaults)")
    p.add_argument("--scenarios", nargs="+", default=None,
                   help="scenarios and families, added to --suite's (default: none beyond "
                        "the suite's; without --suite and --scenarios: the default suite)")
    p.add_argument("--suite", choices=sorted(SUITES), default=None,
                   help="a named set of scenarios: default: " + ", ".join(DEFAULT_SCENARIOS)
                        + "; robustness: heldout and " + ", ".join(ROBUSTNESS)
                        + "; all: both; full: the default suite with "
                        f"{SUITE_SEEDS['full']} seeds per family; horizon: the default suite "
                        "for twice each scenario's duration (default: default, unless "
                        "--scenarios is given alone)")
    p.add_argument("--n-seeds", type=int, default=None,
                   help=f"seeds per family, at most {MAX_SEEDS} (default: the suite's, "
                        f"{DEFAULT_SEEDS} but {SUITE_SEEDS['full']} with --suite full)")
    p.add_argument("--split", choices=SPLIT_NAMES, default="test",
                   help="the families' seeds: test (the sealed TEST_SEEDS, which no training "
                        "or tuning reads; what the README reports) or dev (DEV_SEEDS, and "
                        "VALIDATION_SEEDS for the train family: for decisions) (default: test)")
    p.add_argument("--horizon-factor", type=int, default=None,
                   help="run each scenario for this many times its duration (1 or 2); with "
                        "2 every episode has a row for [0, T] and one for [T, 2T] (results.csv"
                        "'s window column; summary.json's SCENARIO@T-2T) (default: the suite's, 1 "
                        "but 2 with --suite horizon)")
    cores = os.cpu_count() or 1
    p.add_argument("--workers", type=int, default=None,
                   help=f"processes (default: this machine's cores, {cores}; with --ray, one "
                        "per CPU of the Ray cluster)")
    p.add_argument("--out", default="results",
                   help="output directory, empty or absent unless --resume or --overwrite "
                        "(default: results)")
    p.add_argument("--resume", action="store_true",
                   help="keep the rows already in OUT/results.csv that this run plans (its "
                        "policies, scenarios, split, seeds and horizon; rows of another split "
                        "are refused) and run only the missing ones")
    p.add_argument("--overwrite", action="store_true",
                   help="allow a non-empty --out: first remove an earlier lfdo-eval run's "
                        "outputs there (results.csv, summary.json, pareto.csv, the figures "
                        "and curves/); other files stay")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--wide", action="store_true",
                   help="print the tables with one row per policy and a column per scenario, "
                        "lines as long as they need (by default they fit 100 columns: a table "
                        "per scenario)")
    p.add_argument("--no-figure", action="store_true", help="skip the paper figure")
    p.add_argument("--no-pareto", action="store_true",
                   help="skip the k-sweep of the classical controller (pareto.csv/png)")
    p.add_argument("--tuned", default=None,
                   help="gains of reference-tuned (default: the shipped "
                        "baselines/models/reference-tuned.json); must exist")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run the episodes on Ray: in-process without ADDRESS, else "
                        "ray.init(address=ADDRESS) (needs pip install .[sweep]; default: "
                        "no Ray, a process pool)")
    p.add_argument("--list", action="store_true",
                   help="print every policy and scenario name (after --import), one a line, "
                        "and exit")
    return p


LIST_HINT = "lfdo-eval --list"
"""Where a refused policy or scenario name points for every valid one."""

LIST_WIDTH = 100
"""Widest line of ``lfdo-eval --list``."""


def _listed(name: str, width: int, what: str) -> str:
    """One name and what it is, wrapped under its description (a name is never broken)."""
    indent = " " * (width + 4 + 12)
    return textwrap.fill(f"  {name:<{width}}  {what}", LIST_WIDTH, subsequent_indent=indent,
                         break_on_hyphens=False)


def list_names() -> str:
    """``lfdo-eval --list``: every name ``--policies`` and ``--scenarios`` take, one each,
    with its kind and summary (``*``: in the default run), wrapped at :data:`LIST_WIDTH`
    characters."""
    entries = list_policies()
    width = max(len(n) for n in [*(p.name for p in entries), *FIXED, *list_families()])
    lines = ["policies (--policies NAME ...; * in the default run):"]
    lines += [_listed(p.name, width, f"{'*' if p.name in DEFAULT_POLICIES else ' '} "
                                     f"{p.kind:<9} {p.summary}") for p in entries]
    lines.append("scenarios (--scenarios NAME ...; * in the default run):")
    lines += [_listed(s, width, f"{'*' if s in DEFAULT_SCENARIOS else ' '} fixed     "
                                "one deterministic episode") for s in FIXED]
    lines += [_listed(f, width, f"{'*' if f in DEFAULT_SCENARIOS else ' '} family    "
                                f"{FAMILY_TABLE[f].description}") for f in list_families()]
    return "\n".join(lines)


def parse_args(argv=None):
    args = build_parser().parse_args(argv)
    if args.list:  # like --help: print and exit, the user's --import first
        try:
            import_modules(args.imports)
        except ConfigError as exc:
            print(f"lfdo-eval: error: {exc}", file=sys.stderr)
            raise SystemExit(2) from None
        print(list_names())
        raise SystemExit(0)
    if args.workers is None:  # 0: one per CPU of the Ray cluster (lfdo_env.baselines.raycluster)
        args.workers = 0 if args.ray is not None else (os.cpu_count() or 1)
    if args.suite is None and args.scenarios is None:
        args.suite = "default"
    args.scenarios = list(dict.fromkeys(list(SUITES.get(args.suite, ())) + (args.scenarios or [])))
    if args.n_seeds is None:
        args.n_seeds = SUITE_SEEDS.get(args.suite, DEFAULT_SEEDS)
    if args.horizon_factor is None:
        args.horizon_factor = SUITE_HORIZON.get(args.suite, 1)
    return args


def check_out(path: str, resume: bool = False, overwrite: bool = False) -> Path:
    """Check ``--out``, claim it and prove it writable before any episode runs: refused
    when empty (``''``), when not a directory, when another run holds it (its lock file,
    :mod:`~lfdo_env.baselines.rundir`), when a non-empty directory without ``resume`` or
    ``overwrite`` (it is then left exactly as it was), and when it is read-only or has
    less than a few MB free. Creates it if absent; this process holds its lock from here
    until the evaluation ends."""
    if not str(path).strip():
        raise ConfigError("out: --out is empty; expected an output directory (e.g. --out results)")
    if resume and overwrite:
        raise ConfigError("out: --resume keeps the rows in --out, --overwrite removes them: "
                          "not both")
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"out: {path!r} exists and is not a directory")
    existed = out.is_dir() and bool(entries(out))
    claim(out, "lfdo-eval")
    try:
        if existed and not (resume or overwrite):
            raise ConfigError(f"out: {path!r} is not empty; pass --resume to finish the run "
                              "there or --overwrite to replace its lfdo-eval outputs")
        check_writable(out)
    except ConfigError:
        release(out)
        raise
    return out


def import_modules(imports: list) -> list:
    """Import each ``--import`` (:func:`~.worker.import_user_module`); returns what the
    workers import (module names, or the files' absolute paths). Raises ``ConfigError``
    naming ``--import`` and the first one that fails."""
    resolved = []
    for m in imports:
        try:
            resolved.append(import_user_module(m))
        except Exception as exc:
            raise ConfigError(f"import: cannot import {m!r} with --import (a module name, a "
                              f"module in the current directory or a .py file): "
                              f"{type(exc).__name__}: {_first_line(exc)}") from None
    return resolved


def validate(args) -> list:
    """Check every argument, model and config before the first episode; returns the
    policies. Raises ``ConfigError`` naming the argument."""
    known = set(FIXED) | set(list_families())
    for s in args.scenarios:
        if s not in known:
            raise ConfigError(unknown_name("scenarios", s, sorted(known), "scenario", LIST_HINT))
    args.imports = import_modules(args.imports)  # for the workers: names, or absolute paths
    models = parse_models(args.model, args.model_options)  # label -> zip and config
    set_models(models)
    policies = list(dict.fromkeys(args.policies + list(models)))
    known = policy_names()  # the policy registry (lfdo_env.registry), user additions too
    for p in policies:
        if p not in known and p not in models:
            raise ConfigError(unknown_name("policies", p, known, "policy", LIST_HINT,
                                           " or a model via --model NAME=PATH"))
    if not 1 <= args.n_seeds <= MAX_SEEDS:
        raise ConfigError(f"n_seeds: expected an integer in [1, {MAX_SEEDS}] (the held-out "
                          f"and validation seed ranges), got {args.n_seeds}")
    if args.workers < (0 if args.ray is not None else 1):
        raise ConfigError(f"workers: expected a positive integer, got {args.workers}")
    if args.horizon_factor not in (1, 2):
        raise ConfigError(f"horizon_factor: expected 1 or 2, got {args.horizon_factor}")
    if args.split not in SPLIT_NAMES:
        raise ConfigError(f"split: expected one of {list(SPLIT_NAMES)}, got {args.split!r}")
    try:  # summary.json's intervals: fail now, not after the episodes
        import rliable  # noqa: F401
    except ImportError:
        raise ConfigError("rliable is not installed (summary.json's intervals need it); "
                          "pip install .[eval]") from None
    args.gains = ()
    if args.tuned is not None:  # named: it must be there, and right, whatever runs
        if not Path(args.tuned).is_file():
            raise ConfigError(f"tuned: --tuned {args.tuned!r}: no such file (a "
                              "reference-tuned.json, written by lfdo-sweep --classical)")
        read_tuned(args.tuned)
    if TUNED in policies:
        gains = tuned_gains(args.tuned or tuned_path())
        if gains is None:
            policies.remove(TUNED)
        else:
            args.gains = gains
    if args.ray is not None:
        import_ray()
    for p in policies:  # every model and config, before spawning workers
        if not is_learned(p):
            continue
        if p in SHIPPED:
            for order in (1, 2):
                check_model(p, order)
            continue
        if p in models:
            check_model(p, 2)  # its zip and config (the order is its config's)
        check_runs(p, args.scenarios)  # a user's policy or model acts, once, on each order
    check_out(args.out, args.resume, args.overwrite)
    if args.resume and (Path(args.out) / "results.csv").is_file():
        read_rows(Path(args.out) / "results.csv")  # refuse a foreign file now
    return policies


def _first_line(exc) -> str:
    return str(exc).splitlines()[0] if str(exc) else ""


def check_runs(policy: str, scenarios: list) -> None:
    """:func:`~lfdo_env.checkpoints.check_policy` of a user's policy (registered, or a
    ``--model``) for each order of ``scenarios``, before any episode: its loader, env
    options, call and actions. An order whose observations the policy does not read (its
    ``obs_dim`` or layout) is skipped, as its episodes are, unless no order fits."""
    misfits = []
    fits = 0
    for order in sorted({scenario_order(s) for s in scenarios}):
        try:
            pol = load_policy(policy, order, train_seeds(policy, order)[0])
        except ConfigError:
            raise
        except Exception as exc:
            raise ConfigError(f"policy {policy!r}: its loader raised {type(exc).__name__} "
                              f"({_first_line(exc)}) for order {order}") from None
        if pol is None:
            continue
        try:
            check_policy(pol, policy, order)
        except PolicyLayoutError as exc:
            misfits.append(exc)
            continue
        fits += 1
    if misfits and not fits:
        raise misfits[0]


def main(argv=None) -> None:
    """Console entry point (``lfdo-eval``); see :func:`evaluate` for the Python API. A
    write that fails during the run (a disk that fills) ends in one line naming the path,
    exit status 1; the rows already in results.csv are whole and ``--resume`` goes on. A
    reader that stops early (``lfdo-eval --list | head``) ends the printing quietly: every
    file was written before the tables are printed."""
    try:
        evaluate(argv)
    except BrokenPipeError:  # stdout closed by its reader, not a failed write of ours
        _quiet_stdout()
        raise SystemExit(1) from None
    except OSError as exc:
        print(f"lfdo-eval: error: {os_error_line(exc)}", file=sys.stderr)
        raise SystemExit(1) from None


def _quiet_stdout() -> None:
    """Point stdout at /dev/null, so that Python's flush at exit does not fail again on the
    closed pipe (the recipe of the ``signal`` module's documentation, "Note on SIGPIPE")."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # not a file (a test's stream)
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)


def plan(args, policies: list) -> list:
    """Every episode of the evaluation, in results.csv's order: policy, scenario, episode
    seed, training seed."""
    seeds = {(p, o): train_seeds(p, o) if is_learned(p) else [None]
             for p in policies for o in (1, 2)}
    return [Job(p, s, k, ts, args.gains if p == TUNED else (), split=args.split,
                horizon=args.horizon_factor)
            for p in policies for s in args.scenarios
            for k in (range(1) if s in FIXED else range(args.n_seeds))
            for ts in seeds[(p, scenario_order(s))]]


def resumable(rows: list, jobs: list, split: str, path: Path) -> list:
    """The rows of an earlier ``results.csv`` (:func:`~.output.read_rows`) that ``--resume``
    keeps: those of this run's plan ``jobs`` (its policies, scenarios, split, seeds,
    training seeds and horizon) with status ``ok`` or ``diverged``. A skip or an error runs
    again (a skip costs no episode, so a forged one hides none); a row outside the plan is
    dropped, with a note, so that the summary is of this run's episodes only. Rows of
    another split are refused (ConfigError): one ``--out`` holds one split."""
    other = sorted({r["split"] for r in rows} - {split})
    if other:
        raise ConfigError(f"resume: {str(path)!r} holds episodes of split {other[0]!r}; this "
                          f"run is --split {split}: one --out holds one split (use another "
                          "--out, or --overwrite)")
    wanted = {k for j in jobs for k in j.row_keys()}
    kept = [r for r in rows if row_key(r) in wanted]
    gone = [r for r in rows if row_key(r) not in wanted]
    if gone:
        r = gone[0]
        print(f"note: resume: dropped {len(gone)} rows of {path} outside this run's plan "
              f"(e.g. policy {r['policy']!r}, scenario {r['scenario']!r}, seed {r['seed']}, "
              f"horizon {r['horizon']})")
    return [r for r in kept if r["status"] in ("ok", "diverged")]


def _prepare_out(args) -> tuple:
    """``(policies, out, previous rows)`` after :func:`validate`; with ``--overwrite``,
    the earlier outputs are removed here, once everything else is known to be right;
    with ``--resume``, the earlier rows it keeps (:func:`resumable`). A bad argument ends
    here: one line ``lfdo-eval: error: ...``, exit status 2."""
    try:
        policies = validate(args)
        out = Path(args.out)
        previous = []
        if args.resume and (out / "results.csv").is_file():
            previous = resumable(read_rows(out / "results.csv"), plan(args, policies),
                                 args.split, out / "results.csv")
        if args.overwrite:
            clear_outputs(out)
    except ValueError as exc:
        release(args.out)
        print(f"lfdo-eval: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    return policies, out, previous


def _run(args, todo: list, writer: RowWriter) -> tuple:
    """``(new rows, pareto rows)``: the missing episodes and the Pareto sweep beside them;
    Ctrl-C keeps the finished rows (exit status 130)."""
    before = os.environ.get(IMPORTS_ENV)
    before_models = os.environ.get(MODELS_ENV)
    if args.imports:  # the workers inherit it and import the user's modules
        os.environ[IMPORTS_ENV] = ",".join(args.imports)
    os.environ[MODELS_ENV] = json.dumps(models())  # and load the --model labels
    try:
        side = None if args.no_pareto else (pareto_sweep, (
            list(args.scenarios), min(args.n_seeds, PARETO_SEEDS), PARETO_KS, True, args.split))
        if todo:  # the Pareto sweep runs on the same workers, beside the episodes
            return run_all(todo, min(args.workers, len(todo)) if args.workers else 0,
                           not args.no_progress,
                           on_row=writer.write, ray_address=args.ray, side=side)
        return [], side[0](*side[1]) if side else None
    except KeyboardInterrupt:
        writer.fh.close()
        print(f"\nlfdo-eval: interrupted; the finished rows are in {writer.path}; "
              "run the same command with --resume to finish", file=sys.stderr)
        raise SystemExit(130) from None
    finally:
        for name, value in ((IMPORTS_ENV, before), (MODELS_ENV, before_models)):
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _paper_figure(args, policies: list, out: Path) -> None:
    if not args.no_figure and "paper" in args.scenarios and "reference" in policies:
        try:
            plotting.paper_figure(simulate("paper"), out / "paper_figure_reference.png")
        except ImportError:  # matplotlib (the plot extra): no figure without it
            pass


def evaluate(argv=None) -> dict:
    """Run the evaluation with command-line style ``argv``; returns the summary.

    Bad arguments, models or configs end with one line ``lfdo-eval: error: ...`` and exit
    status 2, before any episode runs (and before ``--overwrite`` removes anything).
    Episodes that fail are reported (status ``error``) and make the exit status 1; Ctrl-C
    keeps the finished rows (exit status 130).
    """
    args = parse_args(argv)
    try:
        policies, out, previous = _prepare_out(args)
        try:
            return _evaluate(args, policies, out, previous)
        finally:
            release(out)
    finally:
        set_models({})  # this run's --model labels end with it


def policy_gains(args, policies: list) -> dict:
    """``{policy: {order: {gain: value}}}``: the gains each classical policy of the run set
    on top of the scenario: ``reference-tuned``'s (its file's, the whole gain vector) and
    the classical designs' (``adrc``, ``lqr``: the core controller and its gains)."""
    out: dict = {}
    for p in policies:
        if p == TUNED:
            out[p] = {str(g[0]): dict(zip(TUNED_SETTINGS, g[1:], strict=True)) for g in args.gains}
        elif p in policy_names() and get_policy(p).options is not None:
            out[p] = {}
            for order in (1, 2):
                try:
                    out[p][str(order)] = get_policy(p).options(order)
                except Exception as exc:  # e.g. python-control missing: its rows say so too
                    out[p][str(order)] = {"error": f"{type(exc).__name__}: {exc}"}
    return out


def write_gains(out: Path, args, policies: list) -> None:
    """``gains.json``: :func:`policy_gains` of the run (the record of what the tuned and
    designed classical policies ran with)."""
    atomic_write_text(out / "gains.json", json.dumps(policy_gains(args, policies), indent=2))


def _evaluate(args, policies: list, out: Path, previous: list) -> dict:
    """:func:`evaluate` once ``out`` is this process's."""
    jobs = plan(args, policies)
    done = {row_key(r): r for r in previous}
    todo = [j for j in jobs if not all(k in done for k in j.row_keys())]
    if args.resume:
        print(f"resuming: {len(jobs) - len(todo)} of {len(jobs)} episodes already in "
              f"{out / 'results.csv'}")
    t0 = time.perf_counter()
    writer = RowWriter(out, previous)
    new, pareto = _run(args, todo, writer)
    fresh = {row_key(r): r for r in new if r is not None}
    rows = [fresh[k] if k in fresh else done[k] for j in jobs for k in j.row_keys()
            if k in fresh or k in done]
    writer.finish(rows)
    _load_curves(out, rows)
    summary = summarise(rows, dev_scores(args.tuned), pipeline_info(policies))
    write_outputs(rows, summary, out, args.scenarios, pareto)
    write_gains(out, args, policies)
    _paper_figure(args, policies, out)
    print_table(summary, args.scenarios, wide=args.wide)
    skipped = sorted({(r["policy"], r["status"]) for r in rows
                      if r["status"] not in ("ok", "diverged")})
    for pol, why in skipped:
        print(fitted(f"note: {pol}: {why}"))
    print("\n" + fitted(f"{len(todo)} episodes in {time.perf_counter() - t0:.0f} s ({len(rows)} "
                        f"rows); wrote {out}/results.csv, summary.json"
                        f"{', pareto.csv' if pareto else ''} and plots"))
    if any(str(r["status"]).startswith("error") for r in rows):
        print("lfdo-eval: some episodes failed (status 'error' in results.csv)", file=sys.stderr)
        raise SystemExit(1)
    return summary
