"""Scheduling episodes: work units (:func:`group_jobs`), a process pool or Ray
(:func:`run_all`), the workers' set-up and the parent's warm-up, so that numba's compile
notice is printed once, by the parent, before the progress bar."""

from __future__ import annotations

import multiprocessing as mp

import numpy as np

import lfdo_env as L
from lfdo_env.checkpoints import SCENARIO_KEYS
from lfdo_env.envs.families import get_family
from lfdo_env.errors import ConfigError
from lfdo_env.registry import policy_names

from ..raycluster import run_on_ray
from .jobs import (
    CORE_POLICIES,
    FIXED,
    TUNED,
    episode_seed,
    is_learned,
    make_eval_env,
    row_key,
    scenario_order,
)
from .policies import _CACHE, TUNED_GAINS, check_model
from .worker import IMPORTS_ENV, import_user_modules, init_worker, safe_group

__all__ = ["IMPORTS_ENV", "import_user_modules", "warm_up", "unit_size", "group_jobs",
           "import_ray", "run_jobs", "run_all", "UNIT_BYTES"]


def _env_options(job) -> dict:
    """The env options of ``job``'s policy as its episode will build them, without torch:
    ``reference-tuned``'s gains, a learned policy's from its config (or the in-process
    object of :func:`~.policies.add_policy`)."""
    order = scenario_order(job.scenario)
    if job.policy == TUNED:
        gains = {g[0]: g[1:] for g in job.gains}
        return dict(zip(TUNED_GAINS, gains[order], strict=False)) if order in gains else {}
    if not is_learned(job.policy):  # the controller is a flag, not another kernel
        return {}
    cached = _CACHE.get((job.policy, order, job.train_seed))
    if cached is not None:
        return dict(cached.env_options)
    if job.policy in policy_names(("user",)):  # its loader may need torch: warm nothing
        return {}
    config = check_model(job.policy, order) or {"env_kwargs": {}}
    return {k: v for k, v in config["env_kwargs"].items() if k not in SCENARIO_KEYS}


def warm_up(jobs: list) -> None:
    """Build, reset and step once, in this process, one env per distinct scenario,
    overrides and env options of ``jobs``: numba compiles here, or loads from its cache,
    the kernels the episodes run, so lfdo_env's compile notice comes here, once, before
    the progress bar (and the workers load the compiled kernels from numba's cache). A
    failure is left to the episode, which reports it in its row."""
    seen, options = set(), {}
    for j in jobs:
        try:
            pk = (j.policy, scenario_order(j.scenario), j.gains)
            if pk not in options:
                options[pk] = _env_options(j)
            kw = {**options[pk], **dict(j.overrides)}
            key = (j.scenario, repr(sorted(kw.items())))
            if key in seen:
                continue
            seen.add(key)
            env = make_eval_env(j.scenario, **kw)
            env.reset(seed=episode_seed(j.scenario, j.seed, j.split))
            env.step({a: np.zeros(env.batch.dim, np.float32) for a in env.possible_agents})
        except Exception:  # the episode itself reports it
            pass


UNIT_BYTES = 2 * 10**8
"""About the most memory one work unit's recording may take (its episodes' states and
outputs at every step): :func:`unit_size`."""


def unit_size(job) -> int:
    """The most episodes like ``job`` one work unit holds: its recording (positions,
    velocities and the core's outputs of every step) within :data:`UNIT_BYTES`."""
    sc = L.get_scenario(job.scenario if job.scenario in FIXED else "paper")
    n = sc.n if job.scenario in FIXED else get_family(job.scenario).n_followers
    per_step = 8 * (9 * n * sc.dim + 4 * sc.dim)
    return max(1, int(UNIT_BYTES // (per_step * (job.horizon * sc.n_steps + 1))))


def group_jobs(jobs: list) -> list:
    """Work units for the pool: the episodes that can share one batched env (same
    scenario, split, horizon, controller and env options; :func:`~.rollout.run_group`),
    in units of at most :func:`unit_size` episodes, the episodes of one learned model
    together where they fit (one policy call per step per model). Learned units first:
    they are the long ones."""
    groups: dict = {}
    options: dict = {}
    for j in jobs:
        pk = (j.policy, scenario_order(j.scenario), j.gains)
        if pk not in options:
            try:
                options[pk] = repr(sorted(_env_options(j).items()))
            except Exception:  # reported by the episode itself
                options[pk] = repr(pk)
        ctrl = j.policy if j.policy in CORE_POLICIES else "reference"
        key = (j.scenario, j.split, j.horizon, ctrl, options[pk], j.overrides)
        groups.setdefault(key, []).append(j)
    units = []
    for js in groups.values():
        learned = is_learned(js[0].policy)
        units += [(not learned, -len(u), tuple(u)) for u in _pack(js, unit_size(js[0]))]
    units.sort(key=lambda u: u[:2])
    return [u[2] for u in units]


def _pack(jobs: list, cap: int) -> list:
    """``jobs`` in units of at most ``cap``, one model's (policy and training seed) episodes
    in one unit where they fit, so that each model acts once per step per unit."""
    models: dict = {}
    for j in jobs:
        models.setdefault((j.policy, j.train_seed), []).append(j)
    units, unit = [], []
    for key in sorted(models, key=lambda m: (m[0], -1 if m[1] is None else m[1])):
        mine = models[key]
        if unit and len(unit) + len(mine) > cap:
            units.append(unit)
            unit = []
        for k in range(0, len(mine), cap):
            unit += mine[k:k + cap]
            if len(unit) >= cap:
                units.append(unit)
                unit = []
    return units + ([unit] if unit else [])


def import_ray():
    """``(ray, ray.util.multiprocessing.Pool)``, or a ``ConfigError`` saying how to get it."""
    try:
        import ray
        from ray.util.multiprocessing import Pool
    except ImportError:
        raise ConfigError("ray: Ray is not installed; pip install .[sweep]") from None
    return ray, Pool


def run_jobs(jobs: list, workers: int, progress: bool = True, on_row=None,
             ray_address: str | None = None, batch: bool = True) -> list:
    """The rows of :func:`run_all` (without a side task)."""
    return run_all(jobs, workers, progress, on_row, ray_address, batch)[0]


def _on_pool(pool, groups: list, take, side):
    """Map the groups over ``pool`` (results in completion order), ``side`` beside them."""
    pending = pool.apply_async(side[0], side[1]) if side else None
    for got in pool.imap_unordered(safe_group, groups, chunksize=1):
        take(got)
    return pending.get() if side else None


def _on_ray(ray_address: str, workers: int, groups: list, take, side):
    """One CPU-reserving Ray actor per worker slot of the cluster, spread over its nodes
    (:func:`lfdo_env.baselines.raycluster.run_on_ray`); ``workers``: at most this many."""
    import_ray()
    return run_on_ray(ray_address, workers, groups, take, side)


def _dispatch(groups: list, workers: int, take, ray_address, side):
    """Run the groups on Ray, in this process (``workers <= 1``) or on a spawn pool."""
    if ray_address is not None:
        return _on_ray(ray_address, workers, groups, take, side)
    if workers <= 1:
        init_worker()
        for g in groups:
            take(safe_group(g))
        return side[0](*side[1]) if side else None
    ctx = mp.get_context("spawn")  # safe with torch and numba threads
    with ctx.Pool(min(workers, max(1, len(groups))), initializer=init_worker,
                  initargs=(True,)) as pool:
        return _on_pool(pool, groups, take, side)


def run_all(jobs: list, workers: int, progress: bool = True, on_row=None,
            ray_address: str | None = None, batch: bool = True, side=None) -> tuple:
    """Run every job, spread over ``workers`` processes, with a progress bar.

    ``on_row(row)`` is called as each row comes (in completion order); the returned rows
    are in job order (each job's windows in turn). ``ray_address``: run the episodes on
    Ray instead (``"local"``: a Ray started in this process with ``workers`` CPUs; else
    ``ray.init(address=...)``) on one CPU-reserving actor per slot of the cluster, at most
    ``workers`` (0: every slot), spread over its nodes (:mod:`lfdo_env.baselines.raycluster`).
    ``batch``: run the episodes that share an env together (:func:`group_jobs`,
    :func:`run_group`); False runs every episode alone (the rows are the same up to the
    float32 rounding of a learned policy's batched call).
    ``side``: ``(func, args)`` run once on the same workers beside the episodes (the
    Pareto sweep; with ``workers <= 1`` it runs here, before the episodes); returns
    ``(rows, func(*args) or None)``. Numba's compile notice, if any, comes once, before
    the bar (:func:`warm_up`); the workers print none.
    """
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm comes with the sb3 extra
        tqdm = None
    order = {k: i for i, k in enumerate(key for j in jobs for key in j.row_keys())}
    rows: list = [None] * len(order)
    groups = group_jobs(jobs) if batch else [(j,) for j in jobs]
    warm_up(jobs)
    serial = ray_address is None and workers <= 1
    # in this process, the side task runs first: its compile notices too precede the bar
    extra = side[0](*side[1]) if serial and side else None
    bar = tqdm(total=len(jobs), desc="episodes" + (" (ray)" if ray_address else ""),
               ) if progress and tqdm is not None else None

    def take(rows_of_group):
        for row in rows_of_group:
            rows[order[row_key(row)]] = row
            if on_row is not None:
                on_row(row)
        if bar is not None:
            bar.update(len({row_key(r)[:4] + row_key(r)[5:] for r in rows_of_group}))

    try:
        got = _dispatch(groups, workers, take, ray_address, None if serial else side)
    finally:
        if bar is not None:
            bar.close()
    return rows, extra if serial else got
