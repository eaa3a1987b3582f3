"""The followers' rewards, the divergence criterion and the float32 guard, compiled.

Each follower's reward is the sum of three (non-positive) terms, reported separately
(``reward_pos``, ``reward_vel``, ``reward_u``), from its squared position error
``e_pos = ||x_i - x_0||^2``, its squared velocity error ``e_vel = ||v_i - v_0||^2`` (second
order) and a squared input measure ``e_u``, all at the end of the step. The env option
``reward`` picks one of :data:`REWARDS` (declared once here):

``"log-tracking"`` (the default of ``leader_follower_v1``)
    ``r_i = -(w_pos l(e_pos) + w_vel l(e_vel) + w_u l(e_u)) dt`` with ``l(e) = log(1 + e /
    LOG_FLOOR^2)`` and ``e_u = ||g_i u_i + f_i - u_0 - f_0||^2`` the *tracking effort* the
    benchmark scores (:func:`lfdo_env.metrics.tracking_effort`): the input that tracking
    takes, zero once follower i moves as the leader does, never the cancellation of ``f_i``
    that every controller must pay (with nonlinear followers ``f_i`` is the total
    disturbance, ``f_i`` plus the follower's nonlinear term: ``plant.total_signals``). The
    logarithm makes a halved error worth the same in the steady state as in the first
    second, so that the steady state carries a signal; and it bounds the return: each term
    is at most ``w * log(1 + bound^2 / LOG_FLOOR^2)`` per second at the divergence bound.
``"tracking"``
    ``r_i = -(w_pos e_pos + w_vel e_vel + w_u e_u) dt``, the same tracking effort, squared
    errors (the transient dominates: two thirds of a tuned controller's error is in its
    first second).
``"input"`` (``leader_follower_v0``, kept so that old models and numbers reproduce)
    ``r_i = -(w_pos e_pos + w_vel e_vel + w_u ||u_i||^2) dt``: the applied input itself,
    98% of which is, under a tuned controller, the disturbance cancellation no residual
    can change.

An environment *diverged* when its closed loop is unstable, not merely large
(:class:`lfdo_env.envs.features.Features`).
"""

from __future__ import annotations

import numpy as np

from ..core import layout as lo
from ..core._jit import jit
from ..errors import FLOAT32_SAFE

REWARDS = ("log-tracking", "tracking", "input")
"""The reward functions of the env option ``reward`` (module docstring); the code the
compiled kernels take is the position in this tuple."""
REWARD_V0, REWARD_V1 = "input", "log-tracking"
"""The reward of each env version (``leader_follower_v0``, ``leader_follower_v1``)."""
LOG_FLOOR = 1e-3
"""``"log-tracking"``: the error scale below which ``l(e) = log(1 + e / LOG_FLOOR^2)`` is
quadratic (``e / LOG_FLOOR^2``): a position error of 1e-3 (the paper's units) and less."""
LOG, TRACKING, INPUT = range(3)


def reward_code(name: str) -> int:
    """The kernels' code of the reward ``name`` (one of :data:`REWARDS`)."""
    return REWARDS.index(name)


@jit(inline="always")
def state_blocks(y, out, n, dim):
    """One environment's ``(x0, v0, x, v, u)`` as views of its state ``y`` and outputs
    ``out``: leader position and velocity (D,), followers' positions and velocities
    (N * D,), applied inputs (N, D) (``v0``, ``v`` are meaningful in second order only)."""
    ox = 2 * dim
    ov = ox + n * dim
    return y[:dim], y[dim:ox], y[ox:ov], y[ov:ov + n * dim], out[lo.OUT_U]


@jit(inline="always")
def follower_terms(x0, v0, x, v, u, sig, g, i, dim, order, code):
    """``(e_pos, e_vel, e_u)``: follower i's squared tracking errors and squared input
    measure, from the blocks of :func:`state_blocks` (or a recorded trajectory's row):
    ``e_u = ||u_i||^2`` for the ``"input"`` reward, else the tracking effort ``||g u_i +
    f_i - u_0 - f_0||^2`` from the true signal channels ``sig`` (u0, f0, f_1..N axes, the
    f_i channels holding the total disturbance with nonlinear followers) and
    follower i's actuator gain ``g``."""
    ep = 0.0
    ev = 0.0
    eu = 0.0
    for a in range(dim):
        p = i * dim + a
        ep += (x[p] - x0[a]) ** 2
        if order == 2:
            ev += (v[p] - v0[a]) ** 2
        if code == INPUT:
            eu += u[i, a] ** 2
        else:
            eu += (g * u[i, a] + sig[2 * dim + p] - sig[a] - sig[dim + a]) ** 2
    return ep, ev, eu


@jit(inline="always")
def reward_terms(ep, ev, eu, w_pos, w_vel, w_u, dt, code):
    """The three (non-positive) reward terms of one follower and step from its squared
    errors: ``(-w_pos dt l(e_pos), -w_vel dt l(e_vel), -w_u dt l(e_u))``, ``l`` the identity
    or, for ``"log-tracking"``, ``log(1 + e / LOG_FLOOR^2)``; the reward is their sum."""
    if code == LOG:
        s = 1.0 / (LOG_FLOOR * LOG_FLOOR)
        ep, ev, eu = np.log1p(ep * s), np.log1p(ev * s), np.log1p(eu * s)
    return -w_pos * dt * ep, -w_vel * dt * ev, -w_u * dt * eu


@jit()
def _trajectory_terms(x0, v0, x, v, u, sig, gain, order, w_pos, w_vel, w_u, dt, code, terms):
    n, dim = u.shape[1], u.shape[2]
    for t in range(u.shape[0]):
        for i in range(n):
            ep, ev, eu = follower_terms(x0[t], v0[t], x[t], v[t], u[t], sig[t], gain[i], i,
                                        dim, order, code)
            terms[t, 0, i], terms[t, 1, i], terms[t, 2, i] = reward_terms(
                ep, ev, eu, w_pos, w_vel, w_u, dt, code)


def trajectory_terms(x0, x, u, v0=None, v=None, *, w_pos: float, w_vel: float, w_u: float,
                     dt: float, reward: str = REWARD_V0, u0=None, f0=None, f=None,
                     gain=None) -> np.ndarray:
    """The reward terms ``(T, 3, N)`` (``reward_pos``, ``reward_vel``, ``reward_u``) that the
    env gives at each of ``T`` recorded rows: leader positions ``x0`` (T, D), follower
    positions ``x`` (T, N, D), applied inputs ``u`` (T, N, D) and, in second order, the
    velocities ``v0``, ``v`` (as :class:`~lfdo_env.core.simulate.Trajectory` holds them).
    The tracking rewards also need the true signals ``u0``, ``f0`` (T, D), ``f`` (T, N, D)
    and the actuator gains ``gain`` (N,) (None: 1). The same compiled terms as the env's
    step (:func:`follower_terms`, :func:`reward_terms`); no float32 guard (an overflowing
    row gives inf or NaN)."""
    T, n, dim = np.shape(u)
    fl = np.float64
    code = reward_code(reward)
    x0 = np.ascontiguousarray(x0, dtype=fl).reshape(T, dim)
    x = np.ascontiguousarray(x, dtype=fl).reshape(T, n * dim)
    u = np.ascontiguousarray(u, dtype=fl).reshape(T, n, dim)
    order = 1 if v is None else 2
    v0 = x0 if v0 is None else np.ascontiguousarray(v0, dtype=fl).reshape(T, dim)
    v = x if v is None else np.ascontiguousarray(v, dtype=fl).reshape(T, n * dim)
    sig = np.zeros((T, (2 + n) * dim))
    if code != INPUT:
        if u0 is None or f0 is None or f is None:
            raise ValueError(f"trajectory_terms: the {reward!r} reward needs the true signals "
                             "u0, f0 and f")
        sig[:, :dim] = np.reshape(u0, (T, dim))
        sig[:, dim:2 * dim] = np.reshape(f0, (T, dim))
        sig[:, 2 * dim:] = np.reshape(f, (T, n * dim))
    g = np.ones(n) if gain is None else np.ascontiguousarray(gain, dtype=fl).reshape(n)
    terms = np.zeros((T, 3, n))
    _trajectory_terms(x0, v0, x, v, u, sig, g, order, float(w_pos), float(w_vel), float(w_u),
                      float(dt), code, terms)
    return terms


def trajectory_reward_terms(tr, rows=slice(None), **weights) -> np.ndarray:
    """:func:`trajectory_terms` of the rows ``rows`` of a recorded
    :class:`~lfdo_env.core.simulate.Trajectory` ``tr`` under ``weights`` (``w_pos``,
    ``w_vel``, ``w_u``, ``dt``, ``reward``): its states, inputs, true signals and gains."""
    second = tr.v is not None
    return trajectory_terms(tr.x0[rows], tr.x[rows], tr.u[rows],
                            tr.v0[rows] if second else None, tr.v[rows] if second else None,
                            u0=tr.u0[rows], f0=tr.f0[rows], f=tr.f_total[rows],
                            gain=tr.scenario.input_gain_vec, **weights)


@jit(inline="always")
def unstable(y, out, u0, cfg, n, dim, order, scale, bound):
    """Whether one environment diverged (before the float32 guard of its observations):
    a non-finite value, a tracking error or an estimation error beyond ``bound`` (only the
    estimates the controller uses), or a true signal or velocity that float32 could not
    carry once scaled. ``u0`` holds every true signal channel (u0, f0, f_i)."""
    D = dim
    ox = 2 * D
    ov = ox + n * D
    lim = FLOAT32_SAFE
    bad = False
    for s in range(y.shape[0]):
        if not (abs(y[s]) < np.inf):
            bad = True
    for r in range(out.shape[0]):
        for i in range(n):
            for a in range(D):
                if not (abs(out[r, i, a]) < np.inf):
                    bad = True
    watch = cfg[lo.CFG_CTRL] != lo.CTRL_CONSENSUS
    w_u0 = watch and cfg[lo.CFG_USE_U0] != 0.0
    w_f0 = watch and cfg[lo.CFG_USE_F0] != 0.0
    w_f = watch and cfg[lo.CFG_USE_F] != 0.0
    for i in range(n):
        for a in range(D):
            p = i * D + a
            if not (abs(y[ox + p] - y[a]) <= bound):
                bad = True
            if w_u0 and not (abs(out[lo.OUT_U0, i, a] - u0[a]) <= bound):
                bad = True
            if w_f0 and not (abs(out[lo.OUT_F0, i, a] - u0[D + a]) <= bound):
                bad = True
            if w_f and not (abs(out[lo.OUT_F, i, a] - u0[2 * D + p]) <= bound):
                bad = True
            if not (scale * abs(u0[2 * D + p]) <= lim):
                bad = True
            if order == 2:
                v0 = y[D + a]
                vi = y[ov + p]
                if not (abs(vi - v0) <= bound and scale * abs(vi) <= lim):
                    bad = True
                if watch and not (abs(out[lo.OUT_V0, i, a] - v0) <= bound
                                  and abs(out[lo.OUT_V, i, a] - vi) <= bound):
                    bad = True
    for a in range(D):
        if not (scale * abs(u0[D + a]) <= lim and scale * abs(y[D + a]) <= lim):
            bad = True
    return bad


@jit(inline="always")
def float32_guard(obs, rew, terms, bad):
    """One environment's observations (N, obs_dim), rewards (N,) and terms (3, N): True
    if any is beyond ``FLOAT32_SAFE`` (or ``bad`` already); then clip them (never NaN or
    inf: NaN observations become 0)."""
    lim = FLOAT32_SAFE
    n, od = obs.shape[0], obs.shape[1]
    for i in range(n):
        if not (rew[i] >= -lim):
            bad = True
        for k in range(3):
            if not (terms[k, i] >= -lim):
                bad = True
        for c in range(od):
            if not (abs(obs[i, c]) <= lim):
                bad = True
    if bad:
        for i in range(n):
            if not (rew[i] >= -lim):
                rew[i] = -lim
            for k in range(3):
                if not (terms[k, i] >= -lim):
                    terms[k, i] = -lim
            for c in range(od):
                v = obs[i, c]
                if v != v:
                    obs[i, c] = 0.0
                elif v > lim:
                    obs[i, c] = lim
                elif v < -lim:
                    obs[i, c] = -lim
    return bad
