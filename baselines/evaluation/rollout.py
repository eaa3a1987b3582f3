"""Rolling episodes: one :class:`~.jobs.Job` as a generator that asks for actions
(:func:`episode`), and several in lockstep with one policy call per step for all the
episodes that share a policy (:func:`run_group`)."""

from __future__ import annotations

import hashlib
import pickle

import numpy as np

import lfdo_env as L
from lfdo_env.checkpoints import POLICY_KEYS
from lfdo_env.core import kernel as kn
from lfdo_env.core.simulate import Trajectory
from lfdo_env.core.system import Batch, instantiate
from lfdo_env.envs import features as ft
from lfdo_env.envs.parallel import LeaderFollowerParallelEnv
from lfdo_env.errors import ConfigError
from lfdo_env.metrics import METRIC_COLUMNS, EpisodeRecorder, episode_metrics, error_curve, window
from lfdo_env.registry import get_policy

from .jobs import (
    CORE_POLICIES,
    FIXED,
    TUNED,
    WINDOWS,
    Job,
    empty_row,
    episode_seed,
    error_row,
    make_eval_env,
    scenario_order,
)
from .policies import TUNED_SETTINGS, load_policy


def _setup(job: Job) -> tuple:
    """``(row, policy, controller, env options)`` of one episode before any env exists: the
    key columns and order in ``row``, the learned policy (None for a core controller), the
    core controller and the env options (the policy's interface, tuned gains, overrides,
    the doubled duration). ``controller`` is None when the episode cannot run;
    ``row["status"]`` then says why."""
    order = scenario_order(job.scenario)
    row = empty_row(job)
    row["order"] = order
    policy = None
    env_kw: dict = {}
    if job.policy == TUNED or (job.gains and job.policy not in CORE_POLICIES):
        gains = {g[0]: g[1:] for g in job.gains}
        if order not in gains:
            row["status"] = f"no tuned gains for order {order}"
            return row, None, None, None
        # on every scenario and family draw
        env_kw = dict(zip(TUNED_SETTINGS, gains[order], strict=False))
    elif job.policy not in CORE_POLICIES:
        policy = load_policy(job.policy, order, job.train_seed)
        if policy is None:
            row["status"] = f"no shipped model for order {order}"
            return row, None, None, None
        env_kw = policy.env_options
    elif job.policy in CORE_POLICIES and not _has_order(job.policy, order):
        row["status"] = f"no tuned gains for order {order}"  # e.g. a family's (order 2)
        return row, None, None, None
    controller = job.policy if job.policy in CORE_POLICIES else "reference"
    env_kw = dict(env_kw)
    if policy is not None:
        _check_options(job.policy, env_kw)
    controller = env_kw.pop("controller", controller)  # a user policy's, from its options
    env_kw.update(dict(job.overrides))
    if job.horizon != 1:
        env_kw["duration"] = job.horizon * _duration(job.scenario, env_kw)
    return row, policy, controller, env_kw


def _duration(scenario: str, env_kw: dict) -> float:
    """The trained (single) duration of ``scenario`` under ``env_kw``."""
    if "duration" in env_kw:
        return float(env_kw["duration"])
    return float(L.get_scenario(scenario if scenario in FIXED else "paper").duration)


def prepare(job: Job) -> tuple:
    """``(row, policy, env)`` of one episode before it runs: the key columns and order
    in ``row``, the learned policy (None for a core controller) and the env. ``env`` is
    None when the episode cannot run; ``row["status"]`` then says why."""
    row, policy, controller, env_kw = _setup(job)
    if controller is None:
        return row, None, None
    env = make_eval_env(job.scenario, controller=controller, **env_kw)
    if policy is not None and not _fits(policy, env):
        row["status"] = LAYOUT_MISMATCH
        return row, None, None
    return row, policy, env


def _has_order(policy: str, order: int) -> bool:
    """Whether a tuned entry (of ``classical-tuned.json``, or an anti-windup sibling of one)
    has gains for ``order``: its options say ``order: ...`` when not (any other core
    policy runs on both orders)."""
    entry = get_policy(policy)
    if entry.kind != "tuned" or entry.options is None:
        return True
    try:
        entry.options(order)
    except ConfigError as e:
        if str(e).startswith("order:"):
            return False
        raise
    return True


LAYOUT_MISMATCH = "observation layout mismatch (model trained for another order/dim/specs)"


def _check_options(name: str, options: dict) -> None:
    """A policy's env options may set only its interface (and a user policy's base
    ``controller``), never the scenario the evaluation runs: ConfigError naming the key."""
    for key in options:
        if key not in POLICY_KEYS + ("controller",):
            raise ConfigError(f"env_options.{key}: policy {name!r} may set only "
                              f"{list(POLICY_KEYS)} and 'controller'; the scenario comes from "
                              "the evaluation")


def _fits(policy, env) -> bool:
    """Whether ``policy`` reads ``env``'s observations: its layout check where it has one
    (a learned policy), else its observation length (None: any)."""
    if hasattr(policy, "check_env"):
        try:
            policy.check_env(env)
        except ConfigError:
            return False
        return True
    od = getattr(policy, "obs_dim", None)
    return od is None or od == env.observation_space(env.possible_agents[0]).shape[0]


def episode(job: Job):
    """One episode as a generator: yields ``(policy, obs)`` and takes the actions (None:
    zero residual) until the episode ends; returns its row (:func:`episode_metrics` of
    the recorded episode, plus ``_curve`` and ``_dt`` for the paper-scenario curves)."""
    row, policy, env = prepare(job)
    if env is None:
        return skip_rows(row, job)
    rec = EpisodeRecorder(env)
    obs, _ = rec.reset(seed=episode_seed(job.scenario, job.seed, job.split))
    if job.horizon != 1:
        env.feats.duration[:] = env.scenario.duration / job.horizon
        obs = env._observations()
    zero = {a: np.zeros(env.batch.dim, np.float32) for a in env.possible_agents}
    while env.agents:
        actions = yield policy, obs
        obs, _, term, _, _ = rec.step(zero if actions is None else actions)
        if any(term.values()):
            break
    return window_rows(job, rec.trajectory())


def window_rows(job: Job, tr) -> list:
    """The rows of one recorded episode, one per window of ``job.horizon``: the metrics of
    ``[0, T]`` (with ``_curve`` and ``_dt``, the paper-scenario curves) and, for a doubled
    horizon, of ``[T, 2T]`` (all NaN, status ``diverged``, when it diverged before ``T``)."""
    n = int(round(tr.scenario.n_steps / job.horizon))
    rows = []
    for w, name in enumerate(WINDOWS[:job.horizon]):
        part = tr if job.horizon == 1 else window(tr, w * n, n)
        if len(part.t) >= 1 and (w == 0 or len(tr.t) > n + 1):
            row = episode_metrics(part, policy=job.policy, scenario=job.scenario, seed=job.seed,
                                  train_seed=job.train_seed)
        else:  # diverged before this window began
            row = empty_row(job)
            row.update({c: float("nan") for c in METRIC_COLUMNS}, order=tr.scenario.order,
                       n_followers=tr.x.shape[1], diverged=True, status="diverged")
        row.update(split=job.split, horizon=job.horizon, window=name)
        if w == 0:
            row["_curve"] = error_curve(tr)  # RMS over followers, per time
            row["_dt"] = tr.scenario.dt
        rows.append(row)
    return rows


_episode = episode  # the name before the split


def run_episode(job: Job) -> dict:
    """Roll one episode and compute its metrics (a row of results.csv; with a doubled
    horizon, the row of ``[0, T]``: :func:`run_group` returns every window's)."""
    return run_group([job])[0]


def _act(pol, obs: list) -> list:
    """The actions of one policy for several episodes' observations, in one call."""
    if pol is None:
        return [None] * len(obs)
    flat = pol(np.concatenate([np.stack(list(o.values())) for o in obs]))
    cuts = np.cumsum([len(o) for o in obs])[:-1]
    return [dict(zip(o, a, strict=False)) for o, a in zip(obs, np.split(flat, cuts), strict=False)]


def run_group_envs(jobs: list) -> list:
    """:func:`run_group` the slow way, one PettingZoo env per episode stepped in lockstep
    (:func:`episode`), one policy call per step for the episodes that share a policy; the
    reference that :func:`run_group`'s batched rows are tested against. Flat rows, every
    window of each job in job order."""
    rows: list = [None] * len(jobs)
    live = {}  # index -> (generator, policy, obs)
    for i, job in enumerate(jobs):
        _start(i, episode(job), live, rows, job)
    while live:
        by_policy: dict = {}
        for i, (_, pol, _) in live.items():
            by_policy.setdefault(id(pol), []).append(i)
        for idx in by_policy.values():
            pol = live[idx[0]][1]
            try:
                acts = _act(pol, [live[i][2] for i in idx])
            except Exception as exc:  # the policy itself failed: every episode it drives
                for i in idx:
                    rows[i] = error_rows(jobs[i], exc)
                    del live[i]
                continue
            for i, a in zip(idx, acts, strict=False):
                _send(i, a, live, rows, jobs[i], pol)
    return [r for rs in rows for r in (rs if isinstance(rs, list) else [rs])]


def error_rows(job: Job, exc: Exception) -> list:
    """The rows (one per window) of an episode that raised ``exc``."""
    out = []
    for w in WINDOWS[:job.horizon]:
        row = error_row(job, exc)
        row["window"] = w
        out.append(row)
    return out


def skip_rows(row: dict, job: Job) -> list:
    """The rows (one per window) of an episode that cannot run (``row["status"]``)."""
    return [{**row, "window": w} for w in WINDOWS[:job.horizon]]


def group_key(job: Job, controller: str, env_kw: dict) -> tuple:
    """Episodes with equal keys share one :class:`~lfdo_env.envs.batched.BatchedEnv`:
    same scenario, split, horizon, core controller and env options."""
    return (job.scenario, job.split, job.horizon, controller, repr(sorted(env_kw.items())))


def run_group(jobs: list) -> list:
    """Roll several episodes at once: the episodes that share a scenario, controller and
    env options (:func:`group_key`) step together in one
    :class:`~lfdo_env.envs.batched.BatchedEnv` (one core call per step for all of them),
    with one policy call per step per learned model for all its episodes. Every episode
    plays exactly what :func:`episode` plays in its own env (same draws, observations and
    actions; tested), so the rows equal :func:`run_group_envs`'s. Flat rows, every window
    of each job in job order. An episode that fails becomes an ``error`` row; a group whose
    policy or env fails, ``error`` rows for all its episodes."""
    rows: list = [None] * len(jobs)
    groups: dict = {}
    for i, job in enumerate(jobs):
        try:
            row, policy, controller, env_kw = _setup(job)
        except Exception as exc:
            rows[i] = error_rows(job, exc)
            continue
        if controller is None:
            rows[i] = skip_rows(row, job)
            continue
        groups.setdefault(group_key(job, controller, env_kw), (controller, env_kw, []))[2] \
            .append((i, policy))
    for controller, env_kw, members in groups.values():
        idx = [i for i, _ in members]
        try:
            got = _lockstep([jobs[i] for i in idx], [p for _, p in members], controller, env_kw)
        except Exception as exc:
            got = [error_rows(jobs[i], exc) for i in idx]
        for i, rs in zip(idx, got, strict=True):
            rows[i] = rs
    return [r for rs in rows for r in rs]


_DRAWS: dict = {}
"""Per process: (base scenario, family, seed) -> the episode's drawn Instance."""


def _base_key(proto) -> str:
    """A digest of every field of ``proto``'s base scenario (the draws depend on it)."""
    return hashlib.sha1(pickle.dumps(proto.base_scenario)).hexdigest()


def _instance(proto, base: str, scen: str, seed):
    """The Instance that ``proto.reset(seed=seed)`` plays (cached per base scenario)."""
    key = (base, scen, seed)
    if key not in _DRAWS:
        if len(_DRAWS) > 4096:
            _DRAWS.clear()
        rng = proto._rng if seed is None else np.random.default_rng(seed)
        sc = proto._draw_scenario() if seed is None else \
            (proto.base_scenario if proto.family is None
             else proto.family.sample(rng, proto.base_scenario))
        _DRAWS[key] = instantiate(sc, rng)
    return _DRAWS[key]


def _lockstep(jobs: list, policies: list, controller: str, env_kw: dict) -> list:
    """Rows (a list per job) of episodes sharing a scenario, controller and env options,
    rolled in one batch; ``policies[e]`` acts in env ``e`` (None: zero residual)."""
    scen = jobs[0].scenario
    # the env that validates the options, defines the spaces and draws like every episode
    if scen in FIXED:
        proto = LeaderFollowerParallelEnv(scen, controller=controller, **env_kw)
    else:
        proto = LeaderFollowerParallelEnv("paper", family=scen, controller=controller, **env_kw)
    out: list = [None] * len(jobs)
    fit = {}
    for pol in policies:
        if pol is not None and id(pol) not in fit:
            fit[id(pol)] = _fits(pol, proto)
    runnable = [e for e, pol in enumerate(policies) if pol is None or fit[id(pol)]]
    for e, pol in enumerate(policies):
        if pol is not None and not fit[id(pol)]:
            row = empty_row(jobs[e])
            row.update(order=scenario_order(scen), status=LAYOUT_MISMATCH)
            out[e] = skip_rows(row, jobs[e])
    if runnable:
        sub = [jobs[e] for e in runnable]
        for e, tr in zip(runnable, _roll(proto, sub, [policies[e] for e in runnable]),
                         strict=True):
            out[e] = window_rows(jobs[e], tr)
    return out


def _roll(proto, jobs: list, policies: list) -> list:
    """The Trajectory of each job, rolled in one core Batch with the features of ``proto``
    (what :class:`~lfdo_env.envs.batched.BatchedEnv` steps: clip to the action box, scale,
    one core call, the features), one policy call per step per learned model."""
    E, scen = len(jobs), jobs[0].scenario
    # env e plays what make_env(...).reset(seed=episode_seed) plays (episode()): the
    # family draw, then the instance's random parts, from one stream; drawn once per
    # process and base scenario, shared by every policy that plays the episode
    base = _base_key(proto)
    insts = [_instance(proto, base, scen, episode_seed(scen, j.seed, j.split)) for j in jobs]
    b = Batch(insts, controller=proto.controller, alpha=proto.alpha)
    feats = ft.Features.from_options(b, proto.options)
    if jobs[0].horizon != 1:  # the time feature keeps the trained duration: t / T runs to 2
        feats.duration[:] = feats.duration / jobs[0].horizon
    feats.compute()
    by_model: dict = {}
    for e, pol in enumerate(policies):
        if pol is not None:
            by_model.setdefault(id(pol), (pol, []))[1].append(e)
    models = [(pol, np.array(es)) for pol, es in by_model.values()]
    n_steps = int(max(i.scenario.n_steps for i in insts))
    rec = _Recording(b, n_steps + 1)
    alive = np.ones(E, bool)
    actions = np.zeros((E, b.n, b.dim))
    for k in range(n_steps):
        actions[...] = 0.0
        o32 = feats.obs.astype(np.float32)
        for pol, es in models:
            actions[es] = np.asarray(pol(o32[es].reshape(-1, o32.shape[-1]))).reshape(
                len(es), b.n, b.dim)
        actions[~alive] = 0.0
        b.step(np.clip(actions, -proto._act_hi, proto._act_hi) * proto._act_scale)
        feats.compute()
        rec.snap(k + 1)
        newly = feats.div & alive
        if newly.any():
            rec.end(newly, k)
            alive &= ~newly
        if not alive.any():
            break
    return [rec.trajectory(e) for e in range(E)]


class _Recording:
    """Every step of a Batch's slots (positions, velocities, the core's outputs) and, per
    slot, how many steps it recorded before it diverged."""

    def __init__(self, b, T: int):
        self.b, self.second = b, b.order == 2
        E = b.E
        self.x0 = np.empty((T, E, b.dim))
        self.x = np.empty((T, E, b.n, b.dim))
        self.v0 = np.empty((T, E, b.dim)) if self.second else None
        self.v = np.empty((T, E, b.n, b.dim)) if self.second else None
        self.outs = np.empty((T,) + b.out.shape)
        self.length = np.full(E, T)
        self.diverged = np.zeros(E, bool)
        self.snap(0)

    def snap(self, k: int) -> None:
        b = self.b
        self.x0[k] = b.block("x0")
        self.x[k] = b.block("x")
        if self.second:
            self.v0[k] = b.block("v0")
            self.v[k] = b.block("v")
        self.outs[k] = b.out

    def end(self, newly, k: int) -> None:
        """The slots ``newly`` (a mask) diverged at step ``k``: their trajectories end with
        the row :meth:`snap` took at ``k + 1``."""
        self.diverged |= newly
        self.length[newly] = k + 2

    def trajectory(self, e: int):
        """Slot ``e``'s recording as EpisodeRecorder.trajectory() builds it."""
        b, k1, second = self.b, int(self.length[e]), self.second
        t = np.arange(k1) * b.dt
        sv = b.signal_values(e, t)
        rows = {"u0": kn.OUT_U0, "f0": kn.OUT_F0, "f": kn.OUT_F, "gain": kn.OUT_GAIN}
        if second:
            rows.update(v0=kn.OUT_V0, v=kn.OUT_V)
        div = bool(self.diverged[e])
        return Trajectory(
            t=t, x0=self.x0[:k1, e], x=self.x[:k1, e],
            v0=self.v0[:k1, e] if second else None, v=self.v[:k1, e] if second else None,
            u=self.outs[:k1, e, kn.OUT_U], u0=sv[:, 0], f0=sv[:, 1], f=sv[:, 2:],
            estimates={n: self.outs[:k1, e, r] for n, r in rows.items()},
            scenario=b.instances[e].scenario, controller=b.controller,
            graph=b.instances[e].graph, diverged=div, t_diverged=float(t[-1]) if div else None)


def _start(i: int, g, live: dict, rows: list, job: Job) -> None:
    try:
        pol, obs = next(g)
        live[i] = (g, pol, obs)
    except StopIteration as stop:
        rows[i] = stop.value if isinstance(stop.value, list) else [stop.value]
    except Exception as exc:
        rows[i] = error_rows(job, exc)


def _send(i: int, action, live: dict, rows: list, job: Job, pol) -> None:
    g = live[i][0]
    try:
        _, obs = g.send(action)
        live[i] = (g, pol, obs)
    except StopIteration as stop:
        rows[i] = stop.value if isinstance(stop.value, list) else [stop.value]
        del live[i]
    except Exception as exc:
        rows[i] = error_rows(job, exc)
        del live[i]
