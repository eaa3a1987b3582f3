"""The followers' rewards, the divergence criterion and the float32 guard, compiled.

``r_i = -(w_pos ||x_i - x_0||^2 + w_vel ||v_i - v_0||^2 + w_u ||u_i||^2) dt`` with ``u_i``
the applied input at the end of the step; the three (non-positive) terms are reported
separately (``reward_pos``, ``reward_vel``, ``reward_u``). An environment *diverged* when
its closed loop is unstable, not merely large (:class:`lfdo_env.envs.features.Features`).
"""

from __future__ import annotations

import numpy as np

from ..core import layout as lo
from ..core._jit import jit
from ..errors import FLOAT32_SAFE


@jit(inline="always")
def state_blocks(y, out, n, dim):
    """One environment's ``(x0, v0, x, v, u)`` as views of its state ``y`` and outputs
    ``out``: leader position and velocity (D,), followers' positions and velocities
    (N * D,), applied inputs (N, D) (``v0``, ``v`` are meaningful in second order only)."""
    ox = 2 * dim
    ov = ox + n * dim
    return y[:dim], y[dim:ox], y[ox:ov], y[ov:ov + n * dim], out[lo.OUT_U]


@jit(inline="always")
def follower_terms(x0, v0, x, v, u, i, dim, order):
    """``(e_pos, e_vel, e_u)``: follower i's squared tracking errors and squared input,
    from the blocks of :func:`state_blocks` (or a recorded trajectory's row)."""
    ep = 0.0
    ev = 0.0
    eu = 0.0
    for a in range(dim):
        p = i * dim + a
        ep += (x[p] - x0[a]) ** 2
        if order == 2:
            ev += (v[p] - v0[a]) ** 2
        eu += u[i, a] ** 2
    return ep, ev, eu


@jit(inline="always")
def reward_terms(ep, ev, eu, w_pos, w_vel, w_u, dt):
    """The three (non-positive) reward terms of one follower and step from its squared
    errors: ``(-w_pos dt e_pos, -w_vel dt e_vel, -w_u dt e_u)``; the reward is their sum."""
    return -w_pos * dt * ep, -w_vel * dt * ev, -w_u * dt * eu


@jit()
def _trajectory_terms(x0, v0, x, v, u, order, w_pos, w_vel, w_u, dt, terms):
    n, dim = u.shape[1], u.shape[2]
    for t in range(u.shape[0]):
        for i in range(n):
            ep, ev, eu = follower_terms(x0[t], v0[t], x[t], v[t], u[t], i, dim, order)
            terms[t, 0, i], terms[t, 1, i], terms[t, 2, i] = reward_terms(
                ep, ev, eu, w_pos, w_vel, w_u, dt)


def trajectory_terms(x0, x, u, v0=None, v=None, *, w_pos: float, w_vel: float, w_u: float,
                     dt: float) -> np.ndarray:
    """The reward terms ``(T, 3, N)`` (``reward_pos``, ``reward_vel``, ``reward_u``) that the
    env gives at each of ``T`` recorded rows: leader positions ``x0`` (T, D), follower
    positions ``x`` (T, N, D), applied inputs ``u`` (T, N, D) and, in second order, the
    velocities ``v0``, ``v`` (as :class:`~lfdo_env.core.simulate.Trajectory` holds them).
    The same compiled terms as the env's step (:func:`follower_terms`,
    :func:`reward_terms`); no float32 guard (an overflowing row gives inf or NaN)."""
    T, n, dim = np.shape(u)
    f = np.float64
    x0 = np.ascontiguousarray(x0, dtype=f).reshape(T, dim)
    x = np.ascontiguousarray(x, dtype=f).reshape(T, n * dim)
    u = np.ascontiguousarray(u, dtype=f).reshape(T, n, dim)
    order = 1 if v is None else 2
    v0 = x0 if v0 is None else np.ascontiguousarray(v0, dtype=f).reshape(T, dim)
    v = x if v is None else np.ascontiguousarray(v, dtype=f).reshape(T, n * dim)
    terms = np.zeros((T, 3, n))
    _trajectory_terms(x0, v0, x, v, u, order, float(w_pos), float(w_vel), float(w_u),
                      float(dt), terms)
    return terms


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
