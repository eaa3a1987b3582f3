"""The plant: the leader's and the followers' dynamics, and the signals that drive them
(leader input u0, leader disturbance f0, follower disturbances f_i).

(follower-dynamics-first)  x_i' = u_i + f_i,            i = 0 (leader, u_0) .. N
(leader-follower-dynamics-second)  x_i' = v_i,  v_i' = u_i + f_i

With the ``follower_dynamics`` axis a follower's plant has a nonlinear term g_i
(:func:`follower_term`): ``x_i' = g_i(x_i) + u_i + f_i`` or ``v_i' = g_i(x_i, v_i) + u_i +
f_i``, per axis (docs/model.md, "Nonlinear followers").

Signal channels (per environment, ``C = (2 + N) * D``): ``u0`` axes, ``f0`` axes, then
``f_i`` axes follower by follower. Each channel is the parametric signal

    s(t) = c + r t + sum_m A_m sin(w_m t + phi_m) + sum_p h_p [t >= t_p]

packed as ``sig[c] = [c, r, A_1, w_1, phi_1, ..., A_M, w_M, phi_M, t_1, h_1, ..., t_P, h_P]``
(:func:`lfdo_env.core.signals.pack`) plus, for user callables, tabulated samples ``extra``
on the half-sub-step grid.
"""

from __future__ import annotations

import numpy as np

from ._jit import jit


@jit(wrapper=False)
def eval_signals(sig, n_sin, n_step, t, extra_row, has_extra, out, c_hi):
    """Evaluate the signal channels ``[0, c_hi)`` of one environment at time ``t`` into
    ``out``. (``c_hi`` is always passed: one compiled specialisation serves every call.)"""
    for c in range(c_hi):
        s = sig[c, 0] + sig[c, 1] * t
        for m in range(n_sin):
            a = sig[c, 2 + 3 * m]
            if a != 0.0:
                s += a * np.sin(sig[c, 3 + 3 * m] * t + sig[c, 4 + 3 * m])
        base = 2 + 3 * n_sin
        for p in range(n_step):
            if t >= sig[c, base + 2 * p]:
                s += sig[c, base + 2 * p + 1]
        if has_extra:
            s += extra_row[c]
        out[c] = s


@jit(inline="always")
def leader_rates(order, y, a, dim, u0, f0, dy):
    """Axis ``a`` of the leader's derivative (the i = 0 rows of the dynamics above)."""
    if order == 1:
        dy[a] = u0 + f0
        dy[dim + a] = 0.0
    else:
        dy[a] = y[dim + a]
        dy[dim + a] = u0 + f0


@jit(inline="always")
def follower_rates(order, dy, ox_p, ov_p, v_i, u_plant, f_i):
    """Follower rows ``x_i``, ``v_i`` of the derivative at flat indices ``ox_p``, ``ov_p``:
    ``u_plant`` is what the actuator delivers (``g_i u_i``), ``f_i`` the disturbance."""
    if order == 1:
        dy[ox_p] = u_plant + f_i
        dy[ov_p] = 0.0
    else:
        dy[ox_p] = v_i
        dy[ov_p] = u_plant + f_i


@jit(inline="always")
def follower_term(g, x, v):
    """The nonlinear term ``g_i(x, v)`` of one follower on one axis, from its row ``g =
    (id, p1, p2)`` of the bundle's ``gdyn`` (ids: :data:`lfdo_env.core.axes.FOLLOWER_TERMS`):
    0 linear (0), 1 pendulum ``-a sin x``, 2 Duffing ``-a x - b x^3``, 3 quadratic drag
    ``-c v |v|``."""
    tid = g[0]
    if tid == 1.0:
        return -g[1] * np.sin(x)
    if tid == 2.0:
        return -g[1] * x - g[2] * (x * x * x)
    if tid == 3.0:
        return -g[1] * v * abs(v)
    return 0.0


@jit(inline="always")
def total_signals(sig, gdyn, x, v, n, dim, order):
    """A copy of one environment's true signal channels ``sig`` (u0, f0, f_1..N axes)
    whose f_i channels hold the *total* disturbance ``f_i + g_i(x_i, v_i)`` of follower
    i's plant: what its f_i observer estimates and what its relative drive contains
    (``x``, ``v``: the followers' blocks of :func:`lfdo_env.envs.reward.state_blocks`)."""
    out = sig.copy()
    for i in range(n):
        for a in range(dim):
            p = i * dim + a
            out[2 * dim + p] += follower_term(gdyn[i], x[p], v[p] if order == 2 else 0.0)
    return out


def nonlinear_terms(gdyn, x, v=None) -> np.ndarray:
    """:func:`follower_term` on whole recordings: ``gdyn`` (N, 3) the followers' rows,
    ``x`` and ``v`` (..., N, D) their positions and velocities (``v`` None in first order,
    where the plant has no velocity) -> ``g_i(x_i, v_i)`` (..., N, D)."""
    x = np.asarray(x, float)
    v = np.zeros_like(x) if v is None else np.asarray(v, float)
    tid, p1, p2 = (np.asarray(gdyn, float)[:, k].reshape(-1, 1) for k in range(3))
    g = np.zeros(np.broadcast_shapes(x.shape, tid.shape))
    # a diverged recording's states overflow the cubic; np.where evaluates every branch
    with np.errstate(over="ignore", invalid="ignore"):
        g = np.where(tid == 1.0, -p1 * np.sin(x), g)
        g = np.where(tid == 2.0, -p1 * x - p2 * (x * x * x), g)
        return np.where(tid == 3.0, -p1 * v * np.abs(v), g)
