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
def follower_terms(y, out, i, n, dim, order):
    """``(e_pos, e_vel, e_u)``: follower i's squared tracking errors and squared input."""
    ox = 2 * dim
    ov = ox + n * dim
    ep = 0.0
    ev = 0.0
    eu = 0.0
    for a in range(dim):
        p = i * dim + a
        ep += (y[ox + p] - y[a]) ** 2
        if order == 2:
            ev += (y[ov + p] - y[dim + a]) ** 2
        eu += out[lo.OUT_U, i, a] ** 2
    return ep, ev, eu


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
