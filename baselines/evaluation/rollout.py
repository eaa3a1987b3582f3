"""Rolling episodes: one :class:`~.jobs.Job` as a generator that asks for actions
(:func:`episode`), and several in lockstep with one policy call per step for all the
episodes that share a policy (:func:`run_group`)."""

from __future__ import annotations

import numpy as np

from .jobs import (
    CORE_POLICIES,
    TUNED,
    Job,
    empty_row,
    episode_seed,
    error_row,
    make_eval_env,
    scenario_order,
)
from .metrics import EpisodeRecorder, episode_metrics, error_curve
from .policies import TUNED_SETTINGS, load_policy


def prepare(job: Job) -> tuple:
    """``(row, policy, env)`` of one episode before it runs: the key columns and order
    in ``row``, the learned policy (None for a core controller) and the env. ``env`` is
    None when the episode cannot run; ``row["status"]`` then says why."""
    order = scenario_order(job.scenario)
    row = empty_row(job)
    row["order"] = order
    policy = None
    env_kw: dict = {}
    if job.policy == TUNED:
        gains = {g[0]: g[1:] for g in job.gains}
        if order not in gains:
            row["status"] = f"no tuned gains for order {order}"
            return row, None, None
        # on every scenario and family draw
        env_kw = dict(zip(TUNED_SETTINGS, gains[order], strict=False))
    elif job.policy not in CORE_POLICIES:
        policy = load_policy(job.policy, order, job.train_seed)
        if policy is None:
            row["status"] = f"no shipped model for order {order}"
            return row, None, None
        env_kw = policy.env_options
    elif job.policy in CORE_POLICIES and not _has_order(job.policy, order):
        row["status"] = f"no tuned gains for order {order}"  # e.g. a family's (order 2)
        return row, None, None
    controller = job.policy if job.policy in CORE_POLICIES else "reference"
    env_kw = dict(env_kw)
    if policy is not None:
        _check_options(job.policy, env_kw)
    controller = env_kw.pop("controller", controller)  # a user policy's, from its options
    env = make_eval_env(job.scenario, controller=controller, **env_kw, **dict(job.overrides))
    if policy is not None and not _fits(policy, env):
        row["status"] = "observation layout mismatch (model trained for another order/dim/specs)"
        return row, None, None
    return row, policy, env


def _has_order(policy: str, order: int) -> bool:
    """Whether a tuned entry of ``classical-tuned.json`` has gains for ``order`` (any other
    core policy runs on both orders)."""
    from lfdo_env.registry import get_policy

    entry = get_policy(policy)
    if entry.kind != "tuned":
        return True
    from lfdo_env.classical import tuned_policies

    return str(order) in tuned_policies(check=False).get(policy, {}).get("orders", {})


def _check_options(name: str, options: dict) -> None:
    """A policy's env options may set only its interface (and a user policy's base
    ``controller``), never the scenario the evaluation runs: ConfigError naming the key."""
    from lfdo_env.checkpoints import POLICY_KEYS
    from lfdo_env.errors import ConfigError

    for key in options:
        if key not in POLICY_KEYS + ("controller",):
            raise ConfigError(f"env_options.{key}: policy {name!r} may set only "
                              f"{list(POLICY_KEYS)} and 'controller'; the scenario comes from "
                              "the evaluation")


def _fits(policy, env) -> bool:
    """Whether ``policy`` reads ``env``'s observations: its layout check where it has one
    (a learned policy), else its observation length (None: any)."""
    from lfdo_env.errors import ConfigError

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
        return row
    rec = EpisodeRecorder(env)
    obs, _ = rec.reset(seed=episode_seed(job.scenario, job.seed))
    zero = {a: np.zeros(env.batch.dim, np.float32) for a in env.possible_agents}
    while env.agents:
        actions = yield policy, obs
        obs, _, term, _, _ = rec.step(zero if actions is None else actions)
        if any(term.values()):
            break
    tr = rec.trajectory()
    row = episode_metrics(tr, policy=job.policy, scenario=job.scenario, seed=job.seed,
                          train_seed=job.train_seed)
    row["_curve"] = error_curve(tr)  # RMS over followers, per time
    row["_dt"] = tr.scenario.dt
    return row


_episode = episode  # the name before the split


def run_episode(job: Job) -> dict:
    """Roll one episode and compute its metrics (a row of results.csv)."""
    return run_group([job])[0]


def _act(pol, obs: list) -> list:
    """The actions of one policy for several episodes' observations, in one call."""
    if pol is None:
        return [None] * len(obs)
    flat = pol(np.concatenate([np.stack(list(o.values())) for o in obs]))
    cuts = np.cumsum([len(o) for o in obs])[:-1]
    return [dict(zip(o, a, strict=False)) for o, a in zip(obs, np.split(flat, cuts), strict=False)]


def run_group(jobs: list) -> list:
    """Roll several episodes in lockstep, one policy call per step for all the episodes
    that share a policy (a learned policy acts per follower, so their observations stack
    into one batch: one torch call instead of one per episode); the rows, in job order,
    equal :func:`run_episode`'s per job. An episode that fails becomes an ``error`` row;
    the others run on."""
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
                    rows[i] = error_row(jobs[i], exc)
                    del live[i]
                continue
            for i, a in zip(idx, acts, strict=False):
                _send(i, a, live, rows, jobs[i], pol)
    return rows


def _start(i: int, g, live: dict, rows: list, job: Job) -> None:
    try:
        pol, obs = next(g)
        live[i] = (g, pol, obs)
    except StopIteration as stop:
        rows[i] = stop.value
    except Exception as exc:
        rows[i] = error_row(job, exc)


def _send(i: int, action, live: dict, rows: list, job: Job, pol) -> None:
    g = live[i][0]
    try:
        _, obs = g.send(action)
        live[i] = (g, pol, obs)
    except StopIteration as stop:
        rows[i] = stop.value
        del live[i]
    except Exception as exc:
        rows[i] = error_row(job, exc)
        del live[i]
