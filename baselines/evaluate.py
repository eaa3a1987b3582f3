"""Baseline evaluation: the paper's controller, its ablations and learned residuals, side
by side on the paper's scenarios and on held-out scenario families.

    lfdo-eval                                  # the whole default evaluation (< 2 min)
    lfdo-eval --policies reference residual-ppo --scenarios paper heldout
    lfdo-eval --model runs/my-residual/model.zip --out results/mine

Policies: ``consensus``, ``no-u0-observer``, ``no-f0-observer``, ``no-fi-observer``
(the core's baselines), ``reference`` (the paper's observer-based controller),
``residual-ppo`` (the shipped residual, trained by ``lfdo-train``; see README) and any
model given with ``--model PATH`` (an SB3 ``model.zip`` with its ``config.json``).

Scenarios: ``paper`` (second order), ``paper-first-order`` (deterministic: one run each)
and the families ``heldout``, ``ood-large``, ``ood-fast`` (second order, evaluated on
the fixed seeds ``HELDOUT_SEEDS[:n_seeds]``, disjoint from training seeds). For model
selection use ``--scenarios train``: the training family on ``VALIDATION_SEEDS``.

Writes to ``--out`` (default ``results/``): ``results.csv`` (one row per policy, scenario
and seed), ``summary.json`` (mean and std over seeds, and ratios to ``reference``),
``tracking_error_paper.png`` (RMS tracking error against time, every policy, paper
scenario), ``paper_figure_reference.png`` (the paper's figure for the reference) and
``summary.png`` (mean RMS error per policy and scenario).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lfdo_env.models import SHIPPED  # learned policies shipped with the package

CORE_POLICIES = ("consensus", "no-u0-observer", "no-f0-observer", "no-fi-observer", "reference")
DEFAULT_POLICIES = CORE_POLICIES + tuple(SHIPPED)
FIXED = ("paper", "paper-first-order")
FAMILIES = ("heldout", "ood-large", "ood-fast")
DEFAULT_SCENARIOS = FIXED + FAMILIES
MAX_SEEDS = 10**4
"""The most seeds per family: the length of ``HELDOUT_SEEDS`` and ``VALIDATION_SEEDS``."""
COLUMNS = ("policy", "scenario", "seed", "order", "n_followers", "rms_error", "max_error",
           "final_rms_error", "vel_rms_error", "effort", "u0_est_error", "f0_est_error",
           "f_est_error", "v0_est_error", "v_est_error", "bound", "bound_held", "diverged",
           "status")


@dataclass(frozen=True)
class Job:
    policy: str
    scenario: str
    seed: int


def check_model(policy: str, order: int) -> dict | None:
    """The checked config of a model, or None when a shipped policy has no model for
    ``order``. Fast (no torch): reads the config, builds its env, and reads the zip's JSON
    to refuse pickles lfdo_env does not rebuild. Raises ``ConfigError`` naming ``model``."""
    from lfdo_env.errors import ConfigError
    from lfdo_env.models import check_zip, config_path, read_config, resolve_model

    try:
        zip_path = resolve_model(policy, order)
    except ConfigError:
        if policy in SHIPPED:
            return None
        raise
    cfg_path = config_path(zip_path)
    if not cfg_path.is_file():
        raise ConfigError(f"model: no config beside {str(zip_path)!r} (expected "
                          f"{str(cfg_path)!r}, written by lfdo-train)")
    config = read_config(cfg_path)
    check_zip(zip_path)
    return config


def load_policy(policy: str, order: int):
    """The :class:`~lfdo_env.models.LearnedPolicy` of a shipped name or a path, or None
    when a shipped policy has no model for ``order`` (cached per process)."""
    from lfdo_env.models import load_policy as load

    key = (policy, order)
    if key not in _CACHE:
        _CACHE[key] = load(policy, order) if check_model(policy, order) is not None else None
    return _CACHE[key]


_CACHE: dict = {}


def make_eval_env(scenario: str, controller: str = "reference", **env_kw):
    """The env of one evaluation episode; fixed scenarios or a family on the paper base."""
    from lfdo_env import make_env

    if scenario in FIXED:
        return make_env(scenario, controller=controller, **env_kw)
    return make_env("paper", family=scenario, controller=controller, **env_kw)


def rms_error(err) -> float:
    """RMS tracking error of one episode: ``err`` (T, N) holds ``||x_i - x_0||`` per step
    and follower; the root of its mean square over both (``results.csv``'s ``rms_error``)."""
    return float(np.sqrt(np.mean(np.asarray(err) ** 2)))


def effort(u2, dt: float) -> float:
    """Control effort ``mean_i int |u_i|^2 dt`` of one episode (trapezoid rule): ``u2``
    (T, N) holds ``|u_i|^2`` per step and follower (``results.csv``'s ``effort``)."""
    u2 = np.asarray(u2)
    return float(((u2[:-1] + u2[1:]) * (dt / 2)).sum(axis=0).mean())


def run_episode(job: Job) -> dict:
    """Roll one episode and compute its metrics (a row of results.csv)."""
    import lfdo_env as L
    from lfdo_env.core import kernel as kn
    from lfdo_env.envs.families import HELDOUT_SEEDS, VALIDATION_SEEDS

    order = L.get_scenario(job.scenario).order if job.scenario in FIXED else 2
    row = {c: "" for c in COLUMNS}
    row.update(policy=job.policy, scenario=job.scenario, seed=job.seed, order=order)
    policy = None
    env_kw: dict = {}
    if job.policy not in CORE_POLICIES:
        policy = load_policy(job.policy, order)
        if policy is None:
            row["status"] = f"no shipped model for order {order}"
            return row
        env_kw = policy.env_options
    controller = job.policy if job.policy in CORE_POLICIES else "reference"
    env = make_eval_env(job.scenario, controller=controller, **env_kw)
    if policy is not None and policy.obs_dim != env.observation_space(env.possible_agents[0]).shape[0]:
        row["status"] = "observation shape mismatch (model trained for another order/dim)"
        return row
    seeds = VALIDATION_SEEDS if job.scenario == "train" else HELDOUT_SEEDS
    seed = seeds[job.seed] if job.scenario not in FIXED else None
    obs, _ = env.reset(seed=seed)
    b = env.batch
    sc = env.scenario
    T = sc.n_steps + 1
    n, d = b.n, b.dim
    err = np.zeros((T, n))
    verr = np.zeros((T, n))
    u2 = np.zeros((T, n))
    est = {k: np.zeros(T) for k in ("u0", "f0", "f", "v0", "v")}
    agents = env.possible_agents
    zero = {a: np.zeros(d, np.float32) for a in agents}

    def snap(k):
        x0, x = b.block("x0")[0], b.block("x")[0]
        err[k] = np.linalg.norm(x - x0, axis=1)
        u2[k] = (b.out[0, kn.OUT_U] ** 2).sum(axis=1)
        sv = b.signal_values(0, b.t[:1])[0]  # (N + 2, D): u0, f0, f_i
        est["u0"][k] = np.sqrt(np.mean((b.out[0, kn.OUT_U0] - sv[0]) ** 2))
        est["f0"][k] = np.sqrt(np.mean((b.out[0, kn.OUT_F0] - sv[1]) ** 2))
        est["f"][k] = np.sqrt(np.mean((b.out[0, kn.OUT_F] - sv[2:]) ** 2))
        if b.order == 2:
            v0, v = b.block("v0")[0], b.block("v")[0]
            verr[k] = np.linalg.norm(v - v0, axis=1)
            est["v0"][k] = np.sqrt(np.mean((b.out[0, kn.OUT_V0] - v0) ** 2))
            est["v"][k] = np.sqrt(np.mean((b.out[0, kn.OUT_V] - v) ** 2))

    snap(0)
    diverged = False
    k = 0
    while env.agents:
        actions = zero if policy is None else policy(obs)
        obs, _, term, _, _ = env.step(actions)
        k += 1
        snap(k)
        if any(term.values()):
            diverged = True
            break
    k1 = k + 1
    err, verr, u2 = err[:k1], verr[:k1], u2[:k1]
    tail = slice(int(0.8 * (T - 1)), k1)  # the last 20% of the horizon
    reached = k1 > int(0.8 * (T - 1))  # a diverged episode may stop before it
    row.update(
        n_followers=n,
        rms_error=rms_error(err),
        max_error=float(err.max()),
        final_rms_error=float(np.sqrt(np.mean(err[tail] ** 2))) if reached else float("nan"),
        vel_rms_error=float(np.sqrt(np.mean(verr ** 2))) if b.order == 2 else "",
        effort=effort(u2, sc.dt),
        u0_est_error=float(np.sqrt(np.mean(est["u0"][:k1] ** 2))),
        f0_est_error=float(np.sqrt(np.mean(est["f0"][:k1] ** 2))),
        f_est_error=float(np.sqrt(np.mean(est["f"][:k1] ** 2))),
        v0_est_error=float(np.sqrt(np.mean(est["v0"][:k1] ** 2))) if b.order == 2 else "",
        v_est_error=float(np.sqrt(np.mean(est["v"][:k1] ** 2))) if b.order == 2 else "",
        diverged=diverged, status="ok" if not diverged else "diverged")
    if b.order == 1 and reached:
        try:
            bound = L.theory.first_order_bound(sc)
            total = np.sqrt((err[tail] ** 2).sum(axis=1))  # ||e(t)|| stacked over followers
            row.update(bound=float(bound), bound_held=bool(total.max() <= bound))
        except ValueError:  # no finite rate bound (e.g. a step or a callable): no bound
            pass
    row["_curve"] = np.sqrt(np.mean(err ** 2, axis=1))  # RMS over followers, per time
    row["_dt"] = sc.dt
    return row


def _init_worker():
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def _safe_episode(job: Job) -> dict:
    """:func:`run_episode`, with a failure turned into a row (status ``error: ...``) so that
    one bad job cannot take the others' results down with it."""
    try:
        return run_episode(job)
    except Exception as exc:  # reported per row and in the exit status
        row = {c: "" for c in COLUMNS}
        row.update(policy=job.policy, scenario=job.scenario, seed=job.seed,
                   status=f"error: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}")
        return row


def run_jobs(jobs: list, workers: int, progress: bool = True, on_row=None) -> list:
    """Run every job, spread over ``workers`` processes, with a progress bar.

    ``on_row(row)`` is called as each episode finishes (in completion order); the returned
    rows are in job order.
    """
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm comes with the sb3 extra
        def tqdm(it, **_):
            return it
    order = {j: k for k, j in enumerate(jobs)}
    rows: list = [None] * len(jobs)

    def keep(row):
        rows[order[Job(row["policy"], row["scenario"], int(row["seed"]))]] = row
        if on_row is not None:
            on_row(row)

    if workers <= 1:
        _init_worker()
        for j in tqdm(jobs, desc="episodes", disable=not progress):
            keep(_safe_episode(j))
        return rows
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # safe with torch and numba threads
    with ctx.Pool(workers, initializer=_init_worker) as pool:
        for row in tqdm(pool.imap_unordered(_safe_episode, jobs, chunksize=1), total=len(jobs),
                        desc="episodes", disable=not progress):
            keep(row)
    return rows


class RowWriter:
    """``results.csv`` written as episodes finish (one flushed line each), so an interrupted
    or crashed evaluation keeps every finished row; :meth:`finish` rewrites it in job order."""

    def __init__(self, out: Path, previous: list):
        self.path = out / "results.csv"
        self.curves = out / "curves"
        self.fh = open(self.path, "w", newline="")
        self.wr = csv.DictWriter(self.fh, fieldnames=COLUMNS, extrasaction="ignore")
        self.wr.writeheader()
        for r in previous:
            self.write(r)

    def write(self, row: dict) -> None:
        self.wr.writerow(_csv_row(row))
        self.fh.flush()
        if "_curve" in row and row["scenario"] == "paper":
            self.curves.mkdir(exist_ok=True)
            np.save(self.curves / f"{_slug(row['policy'])}.npy",
                    np.stack([np.arange(len(row["_curve"])) * row["_dt"], row["_curve"]]))

    def finish(self, rows: list) -> None:
        from lfdo_env.models import atomic_write_text
        import io

        self.fh.close()
        buf = io.StringIO()
        wr = csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore")
        wr.writeheader()
        for r in rows:
            wr.writerow(_csv_row(r))
        atomic_write_text(self.path, buf.getvalue())


def _csv_row(r: dict) -> dict:
    return {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items() if k in COLUMNS}


def _slug(policy: str) -> str:
    import re

    return re.sub(r"[^A-Za-z0-9_.-]+", "_", policy).strip("_") or "policy"


_BOOL_COLUMNS = ("diverged", "bound_held")
_TEXT_COLUMNS = ("policy", "scenario", "status")


def read_rows(path: Path) -> list:
    """Rows of an earlier ``results.csv`` with their types back (floats, ints, bools, "")."""
    from lfdo_env.errors import ConfigError

    try:
        with open(path, newline="") as fh:
            rd = csv.DictReader(fh)
            if rd.fieldnames is None or list(rd.fieldnames) != list(COLUMNS):
                raise ConfigError(f"resume: {str(path)!r} does not have this version's columns")
            raw = list(rd)
    except OSError as exc:
        raise ConfigError(f"resume: cannot read {str(path)!r} ({exc})") from None
    rows = []
    for r in raw:
        if None in r.values():  # a line cut short by a crash
            continue
        row = {}
        try:
            for k, v in r.items():
                if k in _TEXT_COLUMNS or v == "":
                    row[k] = v
                elif k in _BOOL_COLUMNS:
                    row[k] = v == "True"
                elif k in ("seed", "order", "n_followers"):
                    row[k] = int(v)
                else:
                    row[k] = float(v)
        except ValueError:  # a malformed line: run that episode again
            continue
        rows.append(row)
    return rows


def _load_curves(out: Path, rows: list) -> None:
    """Attach the paper-scenario curves of resumed rows (saved by :class:`RowWriter`)."""
    for r in rows:
        f = out / "curves" / f"{_slug(r['policy'])}.npy"
        if r["scenario"] == "paper" and "_curve" not in r and f.is_file():
            t, c = np.load(f)
            r["_curve"], r["_dt"] = c, (t[1] - t[0] if len(t) > 1 else 0.05)


def summarise(rows: list) -> dict:
    """Mean and std over seeds per (policy, scenario), and ratios to the reference."""
    metrics = ("rms_error", "max_error", "final_rms_error", "vel_rms_error", "effort",
               "u0_est_error", "f0_est_error", "f_est_error")
    out: dict = {}
    for r in rows:
        if r["status"] not in ("ok", "diverged"):
            continue
        cell = out.setdefault(r["policy"], {}).setdefault(r["scenario"], {"seeds": 0, "diverged": 0})
        cell["seeds"] += 1
        cell["diverged"] += int(r["diverged"])
        for m in metrics:
            if r[m] != "" and np.isfinite(r[m]):
                cell.setdefault("_" + m, []).append(r[m])
        if r["bound_held"] != "":
            cell.setdefault("_bound_held", []).append(bool(r["bound_held"]))
    for pol in out.values():
        for cell in pol.values():
            for key in [k for k in cell if k.startswith("_")]:
                vals = cell.pop(key)
                if key == "_bound_held":
                    cell["bound_held"] = all(vals)
                else:
                    cell[key[1:]] = {"mean": float(np.mean(vals)), "std": float(np.std(vals))}
    ref = out.get("reference", {})
    for name, pol in out.items():
        for scen, cell in pol.items():
            if scen in ref and "rms_error" in cell:
                r = ref[scen]
                cell["rms_ratio_to_reference"] = cell["rms_error"]["mean"] / r["rms_error"]["mean"]
                cell["effort_ratio_to_reference"] = cell["effort"]["mean"] / r["effort"]["mean"]
    return out


def print_table(summary: dict, scenarios: list, file=sys.stdout) -> None:
    """Mean RMS tracking error (+- std over seeds) and its ratio to the reference."""
    cols = [s for s in scenarios if any(s in p for p in summary.values())]
    w = 27
    print("\nRMS position tracking error, mean +- std over seeds (x ratio to reference; "
          "effort ratio in brackets)", file=file)
    print("policy".ljust(18) + "".join(c.rjust(w) for c in cols), file=file)
    for name, pol in summary.items():
        line = name.ljust(18)
        for c in cols:
            cell = pol.get(c)
            if cell is None or "rms_error" not in cell:
                line += "n/a".rjust(w)
                continue
            m = cell["rms_error"]
            txt = f"{m['mean']:.3g}+-{m['std']:.2g}"
            if "rms_ratio_to_reference" in cell and name != "reference":
                txt += f" x{cell['rms_ratio_to_reference']:.2f}[{cell['effort_ratio_to_reference']:.2f}]"
            if cell.get("diverged"):
                txt += f" !{cell['diverged']}div"
            line += txt.rjust(w)
        print(line, file=file)


def write_outputs(rows: list, summary: dict, out: Path, scenarios: list) -> None:
    """``summary.json`` (atomic) and the plots; ``results.csv`` is :class:`RowWriter`'s."""
    from lfdo_env.models import atomic_write_text

    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    try:
        from lfdo_env import plotting
    except ImportError:
        return
    curves = {r["policy"]: (np.arange(len(r["_curve"])) * r["_dt"], r["_curve"])
              for r in rows if r["scenario"] == "paper" and "_curve" in r}
    if curves:
        plotting.plot_tracking_errors(curves, out / "tracking_error_paper.png",
                                      title="paper scenario: RMS tracking error over followers")
    _summary_plot(summary, scenarios, out / "summary.png")


def _summary_plot(summary: dict, scenarios: list, path: Path) -> None:
    from matplotlib.figure import Figure

    pols = list(summary)
    cols = [s for s in scenarios if any(s in summary[p] for p in pols)]
    if not pols or not cols:
        return
    fig = Figure(figsize=(1.6 + 1.7 * len(cols), 4))
    ax = fig.add_subplot()
    width = 0.8 / len(pols)
    for k, p in enumerate(pols):
        means = [summary[p].get(c, {}).get("rms_error", {}).get("mean", np.nan) for c in cols]
        stds = [summary[p].get(c, {}).get("rms_error", {}).get("std", 0.0) for c in cols]
        ax.bar(np.arange(len(cols)) + (k - (len(pols) - 1) / 2) * width, means, width,
               yerr=stds, label=p, capsize=2)
    ax.set_xticks(np.arange(len(cols)), cols)
    ax.set_yscale("log")
    ax.set_ylabel("RMS tracking error (mean over seeds)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="lfdo-eval", description=__doc__.split("\n\n")[0])
    p.add_argument("--policies", nargs="+", default=list(DEFAULT_POLICIES),
                   help=f"policy names (default: all of {list(DEFAULT_POLICIES)})")
    p.add_argument("--model", action="append", default=[],
                   help="path of an SB3 model.zip trained by lfdo-train (repeatable)")
    p.add_argument("--scenarios", nargs="+", default=list(DEFAULT_SCENARIOS),
                   help=f"scenarios and families (default: {list(DEFAULT_SCENARIOS)})")
    p.add_argument("--n-seeds", type=int, default=5,
                   help=f"seeds per family (default 5, at most {MAX_SEEDS})")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="processes (default: all cores)")
    p.add_argument("--out", default="results", help="output directory (default results/)")
    p.add_argument("--resume", action="store_true",
                   help="keep the rows already in OUT/results.csv and run only the missing ones")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--no-figure", action="store_true", help="skip the paper figure")
    return p.parse_args(argv)


def check_out(path: str) -> Path:
    """Create ``--out`` and prove it writable before any episode runs."""
    import tempfile

    from lfdo_env.errors import ConfigError

    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"out: {path!r} exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise ConfigError(f"out: cannot write to {path!r} ({exc.strerror or exc})") from None
    return out


def validate(args) -> list:
    """Check every argument, model and config before the first episode; returns the
    policies. Raises ``ConfigError`` naming the argument."""
    from lfdo_env.envs.families import list_families
    from lfdo_env.errors import ConfigError

    known = set(FIXED) | set(list_families())
    for s in args.scenarios:
        if s not in known:
            raise ConfigError(f"scenarios: unknown scenario {s!r}; expected some of {sorted(known)}")
    policies = list(dict.fromkeys(args.policies + args.model))
    for p in policies:
        if p not in DEFAULT_POLICIES and p not in args.model:
            raise ConfigError(f"policies: unknown policy {p!r}; expected some of "
                              f"{list(DEFAULT_POLICIES)} or a model path via --model")
    if not 1 <= args.n_seeds <= MAX_SEEDS:
        raise ConfigError(f"n_seeds: expected an integer in [1, {MAX_SEEDS}] (the held-out "
                          f"and validation seed ranges), got {args.n_seeds}")
    if args.workers < 1:
        raise ConfigError(f"workers: expected a positive integer, got {args.workers}")
    for p in policies:  # every model and config, before spawning workers
        if p in CORE_POLICIES:
            continue
        for order in ((1, 2) if p in SHIPPED else (2,)):  # a path's order is its config's
            check_model(p, order)
    check_out(args.out)
    if args.resume and (Path(args.out) / "results.csv").is_file():
        read_rows(Path(args.out) / "results.csv")  # refuse a foreign file now
    return policies


def main(argv=None) -> None:
    """Console entry point (``lfdo-eval``); see :func:`evaluate` for the Python API."""
    evaluate(argv)


def evaluate(argv=None) -> dict:
    """Run the evaluation with command-line style ``argv``; returns the summary.

    Bad arguments, models or configs end with one line ``lfdo-eval: error: ...`` and exit
    status 2, before any episode runs. Episodes that fail are reported (status ``error``)
    and make the exit status 1; Ctrl-C keeps the finished rows (exit status 130).
    """
    args = parse_args(argv)
    try:
        policies = validate(args)
        out = Path(args.out)
        previous = read_rows(out / "results.csv") if args.resume and \
            (out / "results.csv").is_file() else []
    except ValueError as exc:
        print(f"lfdo-eval: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    previous = [r for r in previous if not str(r["status"]).startswith("error")]
    jobs = [Job(p, s, k) for p in policies for s in args.scenarios
            for k in (range(1) if s in FIXED else range(args.n_seeds))]
    done = {Job(r["policy"], r["scenario"], int(r["seed"])): r for r in previous}
    todo = [j for j in jobs if j not in done]
    if args.resume:
        print(f"resuming: {len(jobs) - len(todo)} of {len(jobs)} episodes already in "
              f"{out / 'results.csv'}")
    t0 = time.perf_counter()
    writer = RowWriter(out, previous)
    try:
        new = run_jobs(todo, max(1, min(args.workers, len(todo))), not args.no_progress,
                       on_row=writer.write) if todo else []
    except KeyboardInterrupt:
        writer.fh.close()
        print(f"\nlfdo-eval: interrupted; the finished rows are in {out / 'results.csv'}; "
              "run the same command with --resume to finish", file=sys.stderr)
        raise SystemExit(130) from None
    fresh = dict(zip(todo, new))
    wanted = set(jobs)
    extra = [r for j, r in done.items() if j not in wanted]  # earlier rows kept as they are
    rows = [fresh[j] if j in fresh else done[j] for j in jobs] + extra
    writer.finish(rows)
    _load_curves(out, rows)
    summary = summarise(rows)
    write_outputs(rows, summary, out, args.scenarios)
    if not args.no_figure and "paper" in args.scenarios and "reference" in policies:
        try:
            import lfdo_env as L
            from lfdo_env import plotting

            plotting.paper_figure(L.simulate("paper"), out / "paper_figure_reference.png")
        except ImportError:
            pass
    print_table(summary, args.scenarios)
    skipped = sorted({(r["policy"], r["status"]) for r in rows if r["status"] not in ("ok", "diverged")})
    for pol, why in skipped:
        print(f"note: {pol}: {why}")
    print(f"\n{len(new)} episodes in {time.perf_counter() - t0:.0f} s ({len(rows)} rows); wrote "
          f"{out}/results.csv, summary.json and plots")
    if any(str(r["status"]).startswith("error") for r in rows):
        print("lfdo-eval: some episodes failed (status 'error' in results.csv)", file=sys.stderr)
        raise SystemExit(1)
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
