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
scenario's gains), ``reference-tuned`` (the same controller with k, l, tau per order from
``baselines/models/reference-tuned.json``, written by ``lfdo-sweep --classical``, or
``--tuned PATH``; on every scenario and family draw; skipped with one warning when the
file is missing), ``residual-ppo`` (the shipped residual, trained on ``train``, every
training seed ``residual-ppo-order<k>-seed<s>.zip``; see README), ``residual-ppo-robust``
(the shipped residual trained on ``train+hard`` with the obs-specs entries, files
``residual-ppo-robust-order<k>-seed<s>.zip``), ``residual-ppo-distilled`` (both distilled
into one network by ``lfdo-distill``, files ``residual-ppo-distilled-order<k>-seed<s>.zip``)
and any model given with ``--model
PATH`` (an SB3 ``model.zip`` with its ``config.json``; one training seed, its config's).

Scenarios: ``paper`` (second order), ``paper-first-order`` (deterministic: one episode
each) and the families ``heldout``, ``ood-large``, ``ood-fast`` (second order, evaluated
on the fixed seeds ``HELDOUT_SEEDS[:n_seeds]``, disjoint from training seeds). For model
selection use ``--scenarios train``: the training family on ``VALIDATION_SEEDS``.

Writes to ``--out`` (default ``results/``):

- ``results.csv``: one row per policy, scenario, episode seed and training seed
  (``train_seed``, empty for the deterministic controllers);
- ``summary.json``: per policy, scenario and metric ``mean``, ``std``, ``iqm``,
  ``ci_low``, ``ci_high`` (95% stratified bootstrap with rliable over a score matrix of
  training seeds x episodes; a deterministic controller is one run, so its interval comes
  from the episodes only; see :func:`intervals`), the mean ratios to ``reference`` and
  ``poi_over_reference`` / ``poi_over_reference-tuned``: rliable's probability that the
  policy's RMS error is the lower, with its interval (:func:`improvement`);
- ``pareto.csv`` / ``pareto.png``: ``reference`` with k swept over ``PARETO_KS`` (l and
  tau at the scenario's, i.e. the paper's, values) against effort and peak |u|, every
  policy a point with its interval (:func:`pareto_sweep`);
- ``iqm_ci.png`` (rliable's interval estimates), ``performance_profile.png`` (rliable's
  profile of reference RMS / policy RMS per episode), ``tracking_error_paper.png``,
  ``paper_figure_reference.png`` and ``summary.png``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lfdo_env.models import SHIPPED  # learned policies shipped with the package

CORE_POLICIES = ("consensus", "no-u0-observer", "no-f0-observer", "no-fi-observer", "reference")
TUNED = "reference-tuned"
"""The paper's controller with the gains of ``baselines/models/reference-tuned.json``."""
DEFAULT_POLICIES = CORE_POLICIES + (TUNED,) + tuple(SHIPPED)
FIXED = ("paper", "paper-first-order")
FAMILIES = ("heldout", "ood-large", "ood-fast")
DEFAULT_SCENARIOS = FIXED + FAMILIES
ROBUSTNESS = ("noisy", "delayed", "switching", "directed", "uncertain-gain", "hard")
"""The robustness families (issue axes: measurement noise, delay and loss, switching and
directed graphs, uncertain input gains, all at once), ``--suite robustness``."""
SUITES = {"default": DEFAULT_SCENARIOS, "robustness": ("heldout",) + ROBUSTNESS,
          "all": DEFAULT_SCENARIOS + ROBUSTNESS}
MAX_SEEDS = 10**4
"""The most seeds per family: the length of ``HELDOUT_SEEDS`` and ``VALIDATION_SEEDS``."""
COLUMNS = ("policy", "scenario", "seed", "train_seed", "order", "n_followers", "rms_error",
           "max_error", "final_rms_error", "vel_rms_error", "effort", "peak_u", "u0_est_error", "f0_est_error",
           "f_est_error", "v0_est_error", "v_est_error", "bound", "bound_held", "diverged",
           "status")


@dataclass(frozen=True)
class Job:
    """One episode: ``seed`` indexes the family's evaluation seeds; ``train_seed`` the
    learned policy's training seed (None for the deterministic controllers). ``gains``
    (``reference-tuned`` only) are ``(order, k, l, tau)`` entries; not part of the key."""
    policy: str
    scenario: str
    seed: int
    train_seed: int | None = None
    gains: tuple = field(default=(), compare=False)
    overrides: tuple = field(default=(), compare=False)
    """``((name, value), ...)`` scenario overrides on top of the scenario or family draw
    (e.g. ``(("noise_std", 4.0),)``: the axis sweeps of examples/robustness_curves.py)."""

    @property
    def key(self) -> tuple:
        return (self.policy, self.scenario, int(self.seed),
                None if self.train_seed in (None, "") else int(self.train_seed))


def row_key(row: dict) -> tuple:
    ts = row.get("train_seed", "")
    return (row["policy"], row["scenario"], int(row["seed"]), None if ts in (None, "") else int(ts))


# -- reference-tuned ----------------------------------------------------------------------
TUNED_KEYS = ("policy", "command", "family", "selection", "effort_budget", "orders")
TUNED_ORDER_KEYS = ("k", "l", "tau", "rms", "effort", "paper_rms", "paper_effort")
TUNED_GAINS = ("k", "l", "tau")


def tuned_path() -> Path:
    """Where ``lfdo-sweep --classical`` writes the tuned gains shipped with the package."""
    from lfdo_env.models import models_dir

    return models_dir() / "reference-tuned.json"


def read_tuned(path) -> dict:
    """The tuned gains ``{order: {"k", "l", "tau", ...}}`` of a ``reference-tuned.json``,
    checked: known keys only, the gains positive and finite, the other numbers finite.
    Raises ``ConfigError`` naming the file and the field."""
    import math

    from lfdo_env.errors import ConfigError

    where = f"tuned: {str(path)!r}"
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{where} is unreadable or not JSON ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a JSON object, got {type(data).__name__}")
    unknown = sorted(set(data) - set(TUNED_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown field {unknown[0]!r}; expected {list(TUNED_KEYS)}")
    if data.get("policy", TUNED) != TUNED:
        raise ConfigError(f"{where}: policy: expected {TUNED!r}, got {data.get('policy')!r}")
    orders = data.get("orders")
    if not isinstance(orders, dict) or not orders:
        raise ConfigError(f"{where}: orders: expected a non-empty mapping of order -> gains")

    def number(name, v, positive):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or (positive and v <= 0):
            raise ConfigError(f"{where}: {name}: expected a {'positive ' if positive else ''}"
                              f"finite number, got {v!r}")
        return float(v)

    if "effort_budget" in data:
        number("effort_budget", data["effort_budget"], True)
    out = {}
    for o, entry in orders.items():
        if o not in ("1", "2"):
            raise ConfigError(f"{where}: orders: unknown order {o!r}; expected '1' or '2'")
        if not isinstance(entry, dict):
            raise ConfigError(f"{where}: orders.{o}: expected a mapping, got {type(entry).__name__}")
        bad = sorted(set(entry) - set(TUNED_ORDER_KEYS))
        if bad:
            raise ConfigError(f"{where}: orders.{o}.{bad[0]}: unknown field; expected "
                              f"{list(TUNED_ORDER_KEYS)}")
        for g in TUNED_GAINS:
            if g not in entry:
                raise ConfigError(f"{where}: orders.{o}.{g}: missing")
        out[int(o)] = {key: number(f"orders.{o}.{key}", v, key in TUNED_GAINS)
                       for key, v in entry.items() if v is not None}
    return out


def tuned_gains(path) -> tuple | None:
    """``((order, k, l, tau), ...)`` for :class:`Job`, or None (one warning line) when the
    file is missing."""
    if not Path(path).is_file():
        print(f"lfdo-eval: warning: no tuned gains at {str(path)!r} (written by lfdo-sweep "
              f"--classical); skipping {TUNED!r}", file=sys.stderr)
        return None
    return tuple((o, g["k"], g["l"], g["tau"]) for o, g in sorted(read_tuned(path).items()))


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


def load_policy(policy: str, order: int, train_seed: int | None = None):
    """The :class:`~lfdo_env.models.LearnedPolicy` of a shipped name (for ``train_seed``)
    or a path, or None when a shipped policy has no model for ``order`` (cached per
    process)."""
    from lfdo_env.models import load_policy as load

    key = (policy, order, train_seed)
    if key not in _CACHE:
        if check_model(policy, order) is None:
            _CACHE[key] = None
        else:
            _CACHE[key] = load(policy, order, train_seed if policy in SHIPPED else None)
    return _CACHE[key]


def add_policy(name: str, order: int, policy, train_seed: int = 0) -> None:
    """Make an in-process policy object (observation array -> actions, with
    ``env_options`` and ``obs_dim`` like :class:`~lfdo_env.models.LearnedPolicy`)
    available to :func:`run_group` as ``Job(name, ..., train_seed=train_seed)``, for
    scripts that score a policy no file describes (``examples/ensemble_teachers.py``).
    In-process only: worker processes do not see it."""
    if name in CORE_POLICIES or name == TUNED or name in SHIPPED:
        raise ValueError(f"name: {name!r} is a built-in policy")
    _CACHE[(name, order, train_seed)] = policy


def train_seeds(policy: str, order: int) -> list:
    """The training seeds ``lfdo-eval`` rolls for a learned policy: every shipped seed of a
    shipped name (``[None]`` when it has none for ``order``), and for a ``--model`` path its
    config's ``args.seed`` (0 if absent): a user's model counts as one seed."""
    from lfdo_env.models import config_path, resolve_model, shipped_models

    if policy in SHIPPED:
        return list(shipped_models(policy, order)) or [None]
    try:
        cfg = json.loads(config_path(resolve_model(policy, order)).read_text())
        seed = (cfg.get("args") or {}).get("seed", 0)
        return [seed if isinstance(seed, int) and not isinstance(seed, bool) else 0]
    except Exception:  # a broken path fails in its episode, as a row
        return [0]


_CACHE: dict = {}


def scenario_order(scenario: str) -> int:
    """The order of a fixed scenario; families are drawn on the (second-order) paper base."""
    import lfdo_env as L

    return L.get_scenario(scenario).order if scenario in FIXED else 2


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
    return run_group([job])[0]


def run_group(jobs: list) -> list:
    """Roll several episodes in lockstep, one policy call per step for all the episodes
    that share a policy (a learned policy acts per follower, so their observations stack
    into one batch: one torch call instead of one per episode); the rows, in job order,
    equal :func:`run_episode`'s per job. An episode that fails becomes an ``error`` row;
    the others run on."""
    rows: list = [None] * len(jobs)
    live = {}  # index -> (generator, policy, obs)
    for i, job in enumerate(jobs):
        g = _episode(job)
        try:
            pol, obs = next(g)
            live[i] = (g, pol, obs)
        except StopIteration as stop:
            rows[i] = stop.value
        except Exception as exc:
            rows[i] = _error_row(job, exc)
    while live:
        by_policy: dict = {}
        for i, (_, pol, _) in live.items():
            by_policy.setdefault(id(pol), []).append(i)
        for idx in by_policy.values():
            pol = live[idx[0]][1]
            try:
                if pol is None:
                    acts = [None] * len(idx)
                else:
                    obs = [live[i][2] for i in idx]
                    flat = pol(np.concatenate([np.stack(list(o.values())) for o in obs]))
                    cuts = np.cumsum([len(o) for o in obs])[:-1]
                    acts = [dict(zip(o, a)) for o, a in zip(obs, np.split(flat, cuts))]
            except Exception as exc:  # the policy itself failed: every episode it drives
                for i in idx:
                    rows[i] = _error_row(jobs[i], exc)
                    del live[i]
                continue
            for i, a in zip(idx, acts):
                g = live[i][0]
                try:
                    _, obs_i = g.send(a)
                    live[i] = (g, pol, obs_i)
                except StopIteration as stop:
                    rows[i] = stop.value
                    del live[i]
                except Exception as exc:
                    rows[i] = _error_row(jobs[i], exc)
                    del live[i]
    return rows


def _episode(job: Job):
    """One episode as a generator: yields ``(policy, obs)`` and takes the actions (None:
    zero residual) until the episode ends; returns its row."""
    import lfdo_env as L
    from lfdo_env.core import kernel as kn
    from lfdo_env.envs.families import HELDOUT_SEEDS, VALIDATION_SEEDS

    order = scenario_order(job.scenario)
    row = {c: "" for c in COLUMNS}
    row.update(policy=job.policy, scenario=job.scenario, seed=job.seed, order=order,
               train_seed="" if job.train_seed is None else job.train_seed)
    policy = None
    env_kw: dict = {}
    if job.policy == TUNED:
        gains = {g[0]: g[1:] for g in job.gains}
        if order not in gains:
            row["status"] = f"no tuned gains for order {order}"
            return row
        env_kw = dict(zip(TUNED_GAINS, gains[order]))  # on every scenario and family draw
    elif job.policy not in CORE_POLICIES:
        policy = load_policy(job.policy, order, job.train_seed)
        if policy is None:
            row["status"] = f"no shipped model for order {order}"
            return row
        env_kw = policy.env_options
    controller = job.policy if job.policy in CORE_POLICIES else "reference"
    env = make_eval_env(job.scenario, controller=controller, **env_kw, **dict(job.overrides))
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
    ys = np.zeros((T, b.y.shape[1]))  # the packed state and the outputs of every step,
    outs = np.zeros((T,) + b.out.shape[1:])  # reduced to metrics after the episode
    agents = env.possible_agents
    zero = {a: np.zeros(d, np.float32) for a in agents}

    def snap(k):
        ys[k] = b.y[0]
        outs[k] = b.out[0]

    snap(0)
    diverged = False
    k = 0
    while env.agents:
        actions = yield policy, obs
        obs, _, term, _, _ = env.step(zero if actions is None else actions)
        k += 1
        snap(k)
        if any(term.values()):
            diverged = True
            break
    k1 = k + 1
    ys, outs = ys[:k1], outs[:k1]

    def block(name):
        v = ys[:, b.slices[name]]
        return v if name in ("x0", "v0") else v.reshape(k1, n, d)

    def rms_t(a):  # (T, N, D) -> (T,): RMS over followers and axes, per time
        return np.sqrt(np.mean(a.reshape(k1, -1) ** 2, axis=1))

    sv = b.signal_values(0, np.arange(k1) * sc.dt)  # (T, N + 2, D): true u0, f0, f_i
    err = np.linalg.norm(block("x") - block("x0")[:, None], axis=2)
    u2 = (outs[:, kn.OUT_U] ** 2).sum(axis=2)
    est = {"u0": rms_t(outs[:, kn.OUT_U0] - sv[:, None, 0]),
           "f0": rms_t(outs[:, kn.OUT_F0] - sv[:, None, 1]),
           "f": rms_t(outs[:, kn.OUT_F] - sv[:, 2:])}
    verr = np.zeros((k1, n))
    if b.order == 2:
        v0, v = block("v0"), block("v")
        verr = np.linalg.norm(v - v0[:, None], axis=2)
        est["v0"] = rms_t(outs[:, kn.OUT_V0] - v0[:, None])
        est["v"] = rms_t(outs[:, kn.OUT_V] - v)
    tail = slice(int(0.8 * (T - 1)), k1)  # the last 20% of the horizon
    reached = k1 > int(0.8 * (T - 1))  # a diverged episode may stop before it
    row.update(
        n_followers=n,
        rms_error=rms_error(err),
        max_error=float(err.max()),
        final_rms_error=float(np.sqrt(np.mean(err[tail] ** 2))) if reached else float("nan"),
        vel_rms_error=float(np.sqrt(np.mean(verr ** 2))) if b.order == 2 else "",
        effort=effort(u2, sc.dt),
        peak_u=float(np.sqrt(u2[:k1].max())),  # max_i,t |u_i(t)|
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


def _error_row(job: Job, exc: Exception) -> dict:
    row = {c: "" for c in COLUMNS}
    row.update(policy=job.policy, scenario=job.scenario, seed=job.seed,
               train_seed="" if job.train_seed is None else job.train_seed,
               status=f"error: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}")
    return row


def _safe_episode(job: Job) -> dict:
    """:func:`run_episode`, with a failure turned into a row (status ``error: ...``) so that
    one bad job cannot take the others' results down with it."""
    try:
        return run_episode(job)
    except Exception as exc:  # reported per row and in the exit status
        return _error_row(job, exc)


def _safe_group(jobs: tuple) -> list:
    """:func:`run_group` (failures already rows), with a failure outside any episode
    turned into error rows too."""
    try:
        return run_group(list(jobs))
    except Exception as exc:
        return [_error_row(j, exc) for j in jobs]


def group_jobs(jobs: list) -> list:
    """Work units for the pool: the episodes of one learned policy and training seed (and
    order) together, so :func:`run_group` batches their policy calls; every other episode
    alone. Learned groups first: they are the long ones."""
    groups: dict = {}
    for j in jobs:
        learned = j.policy not in CORE_POLICIES and j.policy != TUNED
        key = (j.policy, j.train_seed, scenario_order(j.scenario)) if learned else j.key
        groups.setdefault((not learned, key), []).append(j)
    return [tuple(v) for k, v in sorted(groups.items(), key=lambda kv: kv[0][0])]


def run_jobs(jobs: list, workers: int, progress: bool = True, on_row=None,
             ray_address: str | None = None, batch: bool = True) -> list:
    """The rows of :func:`run_all` (without a side task)."""
    return run_all(jobs, workers, progress, on_row, ray_address, batch)[0]


def run_all(jobs: list, workers: int, progress: bool = True, on_row=None,
            ray_address: str | None = None, batch: bool = True, side=None) -> tuple:
    """Run every job, spread over ``workers`` processes, with a progress bar.

    ``on_row(row)`` is called as each episode finishes (in completion order); the returned
    rows are in job order. ``ray_address``: run the episodes on Ray instead (``"local"``:
    a Ray started in this process with ``workers`` CPUs; else ``ray.init(address=...)``)
    through ``ray.util.multiprocessing.Pool``, the same map as the process pool.
    ``batch``: run a learned policy's episodes together (:func:`group_jobs`,
    :func:`run_group`); False runs every episode alone (the rows are the same).
    ``side``: ``(func, args)`` run once on the same workers beside the episodes (the
    Pareto sweep); returns ``(rows, func(*args) or None)``.
    """
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm comes with the sb3 extra
        tqdm = None
    order = {j.key: k for k, j in enumerate(jobs)}
    rows: list = [None] * len(jobs)

    def keep(row):
        rows[order[row_key(row)]] = row
        if on_row is not None:
            on_row(row)

    groups = group_jobs(jobs) if batch else [(j,) for j in jobs]
    bar = tqdm(total=len(jobs), desc="episodes" + (" (ray)" if ray_address else ""),
               ) if progress and tqdm is not None else None

    def take(rows_of_group):
        for row in rows_of_group:
            keep(row)
        if bar is not None:
            bar.update(len(rows_of_group))

    try:
        if ray_address is not None:
            ray, Pool = import_ray()
            started = not ray.is_initialized()
            if started:
                if ray_address == "local":
                    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
                else:
                    ray.init(address=ray_address, log_to_driver=False)
            try:
                with Pool(workers, initializer=_init_worker) as pool:
                    pending = pool.apply_async(side[0], side[1]) if side else None
                    for got in pool.imap_unordered(_safe_group, groups, chunksize=1):
                        take(got)
                    extra = pending.get() if side else None
            finally:
                if started:
                    ray.shutdown()
        elif workers <= 1:
            _init_worker()
            for g in groups:
                take(_safe_group(g))
            extra = side[0](*side[1]) if side else None
        else:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")  # safe with torch and numba threads
            with ctx.Pool(min(workers, max(1, len(groups))), initializer=_init_worker) as pool:
                pending = pool.apply_async(side[0], side[1]) if side else None
                for got in pool.imap_unordered(_safe_group, groups, chunksize=1):
                    take(got)
                extra = pending.get() if side else None
    finally:
        if bar is not None:
            bar.close()
    return rows, extra


def import_ray():
    """``(ray, ray.util.multiprocessing.Pool)``, or a ``ConfigError`` saying how to get it."""
    from lfdo_env.errors import ConfigError

    try:
        import ray
        from ray.util.multiprocessing import Pool
    except ImportError:
        raise ConfigError("ray: Ray is not installed; pip install .[sweep]") from None
    return ray, Pool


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
            np.save(self.curves / f"{_curve_name(row)}.npy",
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


def _curve_name(row: dict) -> str:
    ts = row.get("train_seed", "")
    return _slug(row["policy"]) + ("" if ts in ("", None) else f"-seed{int(ts)}")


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
                elif k in ("seed", "train_seed", "order", "n_followers"):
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
        f = out / "curves" / f"{_curve_name(r)}.npy"
        if r["scenario"] == "paper" and "_curve" not in r and f.is_file():
            t, c = np.load(f)
            r["_curve"], r["_dt"] = c, (t[1] - t[0] if len(t) > 1 else 0.05)


METRICS = ("rms_error", "max_error", "final_rms_error", "vel_rms_error", "effort", "peak_u",
           "u0_est_error", "f0_est_error", "f_est_error")
BOOTSTRAP_REPS = 2000
BOOTSTRAP_SEED = 0
POI_BASELINES = ("reference", TUNED)


def score_matrix(rows: list, metric: str, tasks=None) -> tuple:
    """``(scores, tasks)``: the metric of one (policy, scenario) cell as rliable's matrix,
    shape ``(n_runs, n_tasks)``, runs = training seeds and tasks = evaluation episodes
    (their seeds, sorted). A deterministic controller has one run (train_seed empty): all
    its episodes are tasks of that run. Only episodes with a finite value in every run are
    kept (and, with ``tasks`` given, only those)."""
    by = {}
    for r in rows:
        v = r.get(metric, "")
        by.setdefault(r.get("train_seed", ""), {})[int(r["seed"])] = \
            float(v) if v != "" else float("nan")
    runs = sorted(by, key=lambda t: -1 if t == "" else int(t))
    common = set.intersection(*(set(by[t]) for t in runs)) if runs else set()
    if tasks is not None:
        common &= set(tasks)
    keep = sorted(e for e in common if all(np.isfinite(by[t][e]) for t in runs))
    return np.array([[by[t][e] for e in keep] for t in runs]).reshape(len(runs), len(keep)), keep


def _rng():
    return np.random.RandomState(BOOTSTRAP_SEED)  # a fresh, fixed stream per estimate


def iqm(scores: np.ndarray) -> np.ndarray:
    """rliable's ``aggregate_iqm`` (the 25%-trimmed mean of every score, as
    ``scipy.stats.trim_mean(scores, 0.25, axis=None)``), vectorised over a trailing metric
    axis: ``(runs, tasks)`` -> ``(1,)``, ``(runs, tasks, M)`` -> ``(M,)``. Equal to rliable's
    (tested); rliable's own goes through scipy's per-call machinery, ~100x slower, and the
    bootstrap calls it thousands of times."""
    a = np.sort(scores.reshape(-1, scores.shape[2]) if scores.ndim == 3 else scores.reshape(-1, 1),
                axis=0)
    n = a.shape[0]
    cut = int(0.25 * n)
    return a[cut:n - cut].mean(axis=0)


def poi(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """rliable's ``probability_of_improvement(x, y)``, P(X > Y) averaged over tasks (per
    task the Mann-Whitney U statistic / (n_x n_y): pairs with x > y plus half the ties),
    vectorised; equal to rliable's (tested). ``(1,)``."""
    gt = (x[:, None, :] > y[None, :, :]).sum(axis=(0, 1))
    eq = (x[:, None, :] == y[None, :, :]).sum(axis=(0, 1))
    p = (gt + 0.5 * eq) / (x.shape[0] * y.shape[0])
    if x.shape == y.shape:  # rliable: a task whose columns are identical counts 0.5
        p = np.where(np.all(x == y, axis=0), 0.5, p)
    return np.array([p.mean()])


def _bootstrap(scores, func, task_bootstrap=False):
    """rliable's percentile interval (95%) of ``func`` with the fixed bootstrap seed."""
    import warnings

    from rliable import library as rly

    # rliable 1.2's StratifiedBootstrap draws its indices from numpy's global stream, not
    # from random_state: seed that too (and put it back) so that summary.json is the same
    # on every run
    saved = np.random.get_state()
    np.random.seed(BOOTSTRAP_SEED)
    try:
        with warnings.catch_warnings():  # arch's notice that random_state is deprecated
            warnings.simplefilter("ignore", FutureWarning)
            _, cis = rly.get_interval_estimates({"p": scores}, func, reps=BOOTSTRAP_REPS,
                                                task_bootstrap=task_bootstrap,
                                                random_state=_rng())
    finally:
        np.random.set_state(saved)
    return cis["p"]  # (2, M)


def intervals(scores: np.ndarray) -> list:
    """``mean``, ``std``, ``iqm``, ``ci_low``, ``ci_high`` per metric of a score array
    ``(runs, tasks, M)`` (one bootstrap for all M metrics, so they share resamples).

    The 95% interval of the IQM is rliable's percentile bootstrap, stratified over tasks
    (episodes: runs resampled within each) and, with ``task_bootstrap=True``, over the
    tasks themselves as well: the episodes are draws of a family, not fixed tasks, so the
    interval must count their spread. For a deterministic controller (one run) the
    interval therefore comes from the episodes only; for one episode (``paper``) from the
    training seeds only (a single value has a zero-width interval). ``mean``/``std`` are
    over every score of the metric."""
    R, T, M = scores.shape
    flat = scores.reshape(-1, M)
    centre = iqm(scores)
    if R * T == 1:
        cis = np.stack([centre, centre])
    else:
        cis = _bootstrap(scores, iqm, task_bootstrap=T > 1)
    return [{"mean": float(flat[:, m].mean()), "std": float(flat[:, m].std()),
             "iqm": float(centre[m]), "ci_low": float(min(cis[0, m], centre[m])),
             "ci_high": float(max(cis[1, m], centre[m]))} for m in range(M)]


def interval(scores: np.ndarray) -> dict:
    """:func:`intervals` of one metric's ``(runs, tasks)`` matrix."""
    return intervals(scores[:, :, None])[0]


def improvement(x: np.ndarray, y: np.ndarray) -> dict:
    """rliable's probability of improvement P(X < Y) of an error metric (lower is better:
    both matrices are negated, since rliable counts P(X > Y)), over the tasks both share,
    with its 95% bootstrap interval (runs resampled within each task, independently for X
    and Y). Two deterministic controllers (one run each) have nothing to resample."""
    value = float(poi(-x, -y)[0])
    if x.shape[0] == 1 and y.shape[0] == 1:
        return {"value": value, "ci_low": value, "ci_high": value}
    cis = _bootstrap((-x, -y), poi)
    return {"value": value, "ci_low": float(min(cis[0, 0], value)),
            "ci_high": float(max(cis[1, 0], value))}


def summarise(rows: list) -> dict:
    """Per policy and scenario: counts, and per metric ``mean``, ``std``, ``iqm``,
    ``ci_low``, ``ci_high`` (:func:`interval`, over training seeds x evaluation episodes);
    ratios of the mean RMS error and effort to ``reference``; the probability that the
    policy's RMS error is lower than ``reference``'s and ``reference-tuned``'s
    (``poi_over_<baseline>``, :func:`improvement`). Deterministic: fixed bootstrap seed."""
    groups: dict = {}
    for r in rows:
        if r["status"] not in ("ok", "diverged"):
            continue
        groups.setdefault(r["policy"], {}).setdefault(r["scenario"], []).append(r)
    out: dict = {}
    for pol, scens in groups.items():
        for scen, rs in scens.items():
            cell = {"seeds": len({int(r["seed"]) for r in rs}),
                    "runs": len({r.get("train_seed", "") for r in rs}), "episodes": len(rs),
                    "diverged": sum(int(bool(r["diverged"])) for r in rs)}
            mats = {m: score_matrix(rs, m) for m in METRICS}
            mats = {m: v for m, v in mats.items() if v[0].size}
            full = max((v[1] for v in mats.values()), key=len, default=[])
            joint = [m for m, v in mats.items() if v[1] == full]  # one bootstrap for these
            if joint:
                stack = np.stack([mats[m][0] for m in joint], axis=2)
                cell.update(zip(joint, intervals(stack)))
            for m, (scores, _) in mats.items():  # metrics missing on some episodes
                if m not in joint:
                    cell[m] = interval(scores)
            cell = {k: cell[k] for k in ["seeds", "runs", "episodes", "diverged"]
                    + [m for m in METRICS if m in cell]}
            held = [bool(r["bound_held"]) for r in rs if r["bound_held"] != ""]
            if held:
                cell["bound_held"] = all(held)
            out.setdefault(pol, {})[scen] = cell
    for name, pol in out.items():
        for scen, cell in pol.items():
            ref = out.get("reference", {}).get(scen)
            if ref and "rms_error" in cell and "rms_error" in ref:
                cell["rms_ratio_to_reference"] = cell["rms_error"]["mean"] / ref["rms_error"]["mean"]
                cell["effort_ratio_to_reference"] = cell["effort"]["mean"] / ref["effort"]["mean"]
            for base in POI_BASELINES:
                if base == name or scen not in groups.get(base, {}) or "rms_error" not in cell:
                    continue
                y, tasks = score_matrix(groups[base][scen], "rms_error")
                x, tasks = score_matrix(groups[name][scen], "rms_error", tasks)
                if x.size and tasks:
                    y, _ = score_matrix(groups[base][scen], "rms_error", tasks)
                    cell[f"poi_over_{base}"] = improvement(x, y)
    return out


def fmt_iqm(m: dict) -> str:
    """``IQM [ci_low, ci_high]`` of a summary metric, 3 significant digits."""
    return f"{m['iqm']:.3g} [{m['ci_low']:.3g}, {m['ci_high']:.3g}]"


def print_table(summary: dict, scenarios: list, file=sys.stdout) -> None:
    """RMS tracking error, IQM [95% CI] over training seeds x episodes, with the ratio of
    the means to the reference (and the effort ratio in brackets)."""
    cols = [s for s in scenarios if any(s in p for p in summary.values())]
    w = 36
    print("\nRMS position tracking error, IQM [95% CI] over training seeds x episodes "
          "(x mean ratio to reference; effort ratio in brackets)", file=file)
    print("policy".ljust(18) + "".join(c.rjust(w) for c in cols), file=file)
    for name, pol in summary.items():
        line = name.ljust(18)
        for c in cols:
            cell = pol.get(c)
            if cell is None or "rms_error" not in cell:
                line += "n/a".rjust(w)
                continue
            txt = fmt_iqm(cell["rms_error"])
            if "rms_ratio_to_reference" in cell and name != "reference":
                txt += f" x{cell['rms_ratio_to_reference']:.2f}[{cell['effort_ratio_to_reference']:.2f}]"
            if cell.get("diverged"):
                txt += f" !{cell['diverged']}div"
            line += txt.rjust(w)
        print(line, file=file)


# -- the effort/error Pareto front of the classical controller ----------------------------
PARETO_KS = tuple(float(k) for k in np.geomspace(0.25, 64.0, 9))
"""The gains k of the sweep: 0.25, 0.5 (the paper's), 1, ..., 64 (log-spaced, x2)."""
PARETO_COLUMNS = ("scenario", "k", "l", "tau", "episodes", "diverged", "rms_error",
                  "rms_error_std", "effort", "effort_std", "peak_u", "peak_u_std")


def pareto_sweep(scenarios: list, n_seeds: int, ks=PARETO_KS) -> list:
    """The paper's controller (``reference``) with k swept over ``ks``, l and tau at the
    scenario's values (the paper's l = 1, tau = 1), on the same episodes as the
    evaluation: one row per (scenario, k) with the mean over episodes of RMS error,
    effort and peak |u| (same definitions as ``results.csv``). Every (episode, k) of a
    scenario runs in one :class:`~lfdo_env.core.system.Batch`: the family draw and the
    signals' random parts use the env's stream (``default_rng(seed)``), so the row at
    the scenario's own k equals the ``reference`` rows."""
    import copy

    import lfdo_env as L
    from lfdo_env.core.simulate import record
    from lfdo_env.core.system import Batch, instantiate
    from lfdo_env.envs.families import HELDOUT_SEEDS, VALIDATION_SEEDS, get_family

    rows = []
    for scen in scenarios:
        insts, tags = [], []
        if scen in FIXED:
            draws = [(None, L.get_scenario(scen), np.random.default_rng(0))]
        else:
            fam, base = get_family(scen), L.get_scenario("paper")
            seeds = VALIDATION_SEEDS if scen == "train" else HELDOUT_SEEDS
            draws = []
            for k in range(n_seeds):
                rng = np.random.default_rng(seeds[k])
                draws.append((k, fam.sample(rng, base), rng))
        for ep, sc, rng in draws:
            for kk in ks:  # each gain from the same stream state: the same signals
                insts.append(instantiate(L.get_scenario(sc, k=float(kk)), copy.deepcopy(rng)))
                tags.append(kk)
        sc0 = draws[0][1]
        trajs = record(Batch(insts, controller="reference"), sc0.n_steps)
        per: dict = {}
        for kk, tr in zip(tags, trajs):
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
    from lfdo_env.models import atomic_write_text
    import io

    buf = io.StringIO()
    wr = csv.DictWriter(buf, fieldnames=PARETO_COLUMNS)
    wr.writeheader()
    for r in rows:
        wr.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    atomic_write_text(path, buf.getvalue())


def write_outputs(rows: list, summary: dict, out: Path, scenarios: list,
                  pareto: list | None = None) -> None:
    """``summary.json`` (atomic), ``pareto.csv`` and the plots (``pareto.png``,
    ``iqm_ci.png``, ``performance_profile.png`` with rliable); ``results.csv`` is
    :class:`RowWriter`'s."""
    from lfdo_env.models import atomic_write_text

    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    if pareto:
        write_pareto(pareto, out / "pareto.csv")
    try:
        from lfdo_env import plotting
    except ImportError:
        return
    curves = {}
    for r in rows:  # one curve per policy: its lowest training seed
        if r["scenario"] == "paper" and "_curve" in r and r["policy"] not in curves:
            curves[r["policy"]] = (np.arange(len(r["_curve"])) * r["_dt"], r["_curve"])
    if curves:
        plotting.plot_tracking_errors(curves, out / "tracking_error_paper.png",
                                      title="paper scenario: RMS tracking error over followers")
    _summary_plot(summary, scenarios, out / "summary.png")
    if pareto:
        points = {sc: {p: summary[p][sc] for p in summary if sc in summary[p]}
                  for sc in dict.fromkeys(r["scenario"] for r in pareto)}
        plotting.pareto_figure(pareto, points, out / "pareto.png")
    try:
        import rliable  # noqa: F401
    except ImportError:
        return
    if summary:
        plotting.interval_figure(summary, scenarios, out / "iqm_ci.png")
    scores = profile_scores(rows, [sc for sc in scenarios if sc not in FIXED])
    if scores:
        plotting.performance_profile_figure(scores, out / "performance_profile.png")


def profile_scores(rows: list, scenarios: list) -> dict:
    """Per policy (reference excluded), a (runs x tasks) matrix of reference RMS error /
    policy RMS error on the same episode (higher is better), tasks = every episode of
    ``scenarios`` the reference ran: the input of the performance profile."""
    ok = [r for r in rows if r["status"] in ("ok", "diverged") and r["scenario"] in scenarios
          and r["rms_error"] != ""]
    ref = {(r["scenario"], int(r["seed"])): float(r["rms_error"]) for r in ok
           if r["policy"] == "reference"}
    out = {}
    for pol in dict.fromkeys(r["policy"] for r in ok):
        if pol == "reference":
            continue
        by: dict = {}
        for r in ok:
            if r["policy"] == pol and (r["scenario"], int(r["seed"])) in ref:
                by.setdefault(r.get("train_seed", ""), {})[(r["scenario"], int(r["seed"]))] = \
                    ref[(r["scenario"], int(r["seed"]))] / max(float(r["rms_error"]), 1e-12)
        if not by:
            continue
        tasks = sorted(set.intersection(*(set(v) for v in by.values())))
        m = np.array([[v[t] for t in tasks] for v in by.values()])
        if m.size and np.all(np.isfinite(m)):
            out[pol] = m
    return out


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
    p.add_argument("--scenarios", nargs="+", default=None,
                   help=f"scenarios and families (default: {list(DEFAULT_SCENARIOS)})")
    p.add_argument("--suite", choices=sorted(SUITES), default=None,
                   help="a named set of scenarios: default (" + ", ".join(DEFAULT_SCENARIOS)
                        + "), robustness (heldout and " + ", ".join(ROBUSTNESS)
                        + ") or all; --scenarios adds to it")
    p.add_argument("--n-seeds", type=int, default=5,
                   help=f"seeds per family (default 5, at most {MAX_SEEDS})")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="processes (default: all cores)")
    p.add_argument("--out", default="results", help="output directory (default results/)")
    p.add_argument("--resume", action="store_true",
                   help="keep the rows already in OUT/results.csv and run only the missing ones")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--no-figure", action="store_true", help="skip the paper figure")
    p.add_argument("--no-pareto", action="store_true",
                   help="skip the k-sweep of the classical controller (pareto.csv/png)")
    p.add_argument("--tuned", default=None,
                   help="gains of reference-tuned (default: the shipped "
                        "baselines/models/reference-tuned.json)")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run the episodes on Ray: in-process without ADDRESS, else "
                        "ray.init(address=ADDRESS) (needs pip install .[sweep])")
    args = p.parse_args(argv)
    if args.suite is None and args.scenarios is None:
        args.suite = "default"
    args.scenarios = list(dict.fromkeys(list(SUITES.get(args.suite, ())) + (args.scenarios or [])))
    return args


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
    try:  # summary.json's intervals: fail now, not after the episodes
        import rliable  # noqa: F401
    except ImportError:
        raise ConfigError("rliable is not installed (summary.json's intervals need it); "
                          "pip install .[eval]") from None
    args.gains = ()
    if TUNED in policies:
        gains = tuned_gains(args.tuned or tuned_path())
        if gains is None:
            policies.remove(TUNED)
        else:
            args.gains = gains
    if args.ray is not None:
        import_ray()
    for p in policies:  # every model and config, before spawning workers
        if p in CORE_POLICIES or p == TUNED:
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
    seeds = {(p, o): train_seeds(p, o) if p not in CORE_POLICIES and p != TUNED else [None]
             for p in policies for o in (1, 2)}
    jobs = [Job(p, s, k, ts, args.gains if p == TUNED else ())
            for p in policies for s in args.scenarios
            for k in (range(1) if s in FIXED else range(args.n_seeds))
            for ts in seeds[(p, scenario_order(s))]]
    done = {row_key(r): r for r in previous}
    todo = [j for j in jobs if j.key not in done]
    if args.resume:
        print(f"resuming: {len(jobs) - len(todo)} of {len(jobs)} episodes already in "
              f"{out / 'results.csv'}")
    t0 = time.perf_counter()
    writer = RowWriter(out, previous)
    try:
        side = None if args.no_pareto else (pareto_sweep, (list(args.scenarios), args.n_seeds))
        if todo:  # the Pareto sweep runs on the same workers, beside the episodes
            new, pareto = run_all(todo, max(1, min(args.workers, len(todo))),
                                  not args.no_progress, on_row=writer.write,
                                  ray_address=args.ray, side=side)
        else:
            new, pareto = [], side[0](*side[1]) if side else None
    except KeyboardInterrupt:
        writer.fh.close()
        print(f"\nlfdo-eval: interrupted; the finished rows are in {out / 'results.csv'}; "
              "run the same command with --resume to finish", file=sys.stderr)
        raise SystemExit(130) from None
    fresh = {j.key: r for j, r in zip(todo, new)}
    wanted = {j.key for j in jobs}
    extra = [r for j, r in done.items() if j not in wanted]  # earlier rows kept as they are
    rows = [fresh[j.key] if j.key in fresh else done[j.key] for j in jobs] + extra
    writer.finish(rows)
    _load_curves(out, rows)
    summary = summarise(rows)
    write_outputs(rows, summary, out, args.scenarios, pareto)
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
          f"{out}/results.csv, summary.json{', pareto.csv' if pareto else ''} and plots")
    if any(str(r["status"]).startswith("error") for r in rows):
        print("lfdo-eval: some episodes failed (status 'error' in results.csv)", file=sys.stderr)
        raise SystemExit(1)
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
