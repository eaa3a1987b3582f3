"""The closed loop's right-hand side: plant, observers and controller of every follower,
in one pass (one environment; :mod:`lfdo_env.core.integrators` calls it)."""

from __future__ import annotations

from ._jit import jit
from .controller import reference_input
from .layout import (
    CFG_ALPHA,
    CFG_AW,
    CFG_CTRL,
    CFG_DEAD,
    CFG_F0_RATE,
    CFG_F_RATE,
    CFG_K,
    CFG_KV,
    CFG_L,
    CFG_LEAK,
    CFG_USAT,
    CFG_USE_F,
    CFG_USE_F0,
    CFG_USE_U0,
    CTRL_OBSERVER_PD,
    NZ_REL0,
    NZ_RELN,
    NZ_U0,
    NZ_X,
    NZ_X0,
    offsets,
)
from .observers import _degree, estimates, gain_rate, sgn, smooth_observer_rates
from .plant import follower_rates, follower_term, leader_rates


def make_local_sums(axes: bool):
    """:func:`local_sums`, without (``axes=False``) or with noise and sampled links."""

    @jit(inline="always")
    def local_sums(ev, y, i, a, ofs, m):
        """What follower i forms from its neighbours on axis ``a``: ``(ex, r, cons,
        rel_v)`` with ``ex = sum_j a_ij (x_i - x_j) + b_i (x_i - x_0)`` (measured),
        ``r = sum_j a_ij (uh_i - uh_j) + b_i (uh_i - u0)`` (u0-estimation-first-a), the
        consensus term ``cons = sum_j a_ij (hat q_i - hat q_j)`` of the shared estimate
        hat q (hat f0 in first order, hat v0 in second) and the relative velocities
        ``rel_v`` (read only by the privileged consensus baseline; noise-free).

        ``m = (x0, x0_m, u0_m, q_i, g0)``: the true and measured leader position, the
        heard leader input, follower i's own shared estimate and the x_0 gain of the shared
        estimate (``f0_rate`` in first order, where hat f0_j = z_j + f0_rate b_j x_0; 1 in
        second). With sampled links the
        neighbours' estimates are the held received ones ``rx[i, q]`` (relative positions
        are measured: never delayed); with noise each neighbour's estimate carries that
        neighbour's own measurement of x_0."""
        x0, x0_m, u0_m, q_i, g0 = m
        D = ev.dim
        ox, ov, ou = ofs[0], ofs[1], ofs[2]
        zq = ofs[5] if ev.order == 1 else ofs[4]  # z_{f0} (1st order) or z_{v0} (2nd)
        ch = 1 if ev.order == 1 else 2  # its message channel
        p = i * D + a
        bi = ev.b[i]
        xi = y[ox + p]
        uhi = y[ou + p]
        vi = y[ov + p]
        ex = bi * (xi - x0)
        if axes and ev.noisy:
            ex += bi * ev.nz[i, NZ_REL0, a] + ev.nz[i, NZ_RELN, a]
        r = bi * (uhi - u0_m)
        cons = 0.0
        rel_v = bi * (vi - y[D + a])
        for q in range(ev.nbr_idx.shape[1]):
            w = ev.nbr_w[i, q]
            if w == 0.0:
                break
            j = ev.nbr_idx[i, q]
            jp = j * D + a
            ex += w * (xi - y[ox + jp])
            if axes and ev.comm:  # the held received \hat u_{0,j}, \hat q_j
                r += w * (uhi - ev.rx[i, q, 0, a])
                cons += w * (q_i - ev.rx[i, q, ch, a])
            else:
                r += w * (uhi - y[ou + jp])
                x0_j = x0 + ev.nz[j, NZ_X0, a] if axes and ev.noisy else x0
                cons += w * (q_i - (y[zq + jp] + g0 * ev.b[j] * x0_j))
            if ev.order == 2:  # no velocities in first order
                rel_v += w * (vi - y[ov + jp])
        return ex, r, cons, rel_v

    return local_sums


def make_rhs(axes: bool):
    """:func:`rhs` compiled for the paper's system (``axes=False``: no axis code in it,
    nothing of the axes compiled) or with the robustness axes (per environment, each an
    exact no-op at its off value)."""

    @jit(wrapper=False)
    def rhs(ev, y, sv, dy, u, uref):
        """Time derivative of the packed state ``y`` of the environment ``ev`` (an
        :class:`~lfdo_env.core.layout.Env`) into ``dy``; the applied input into ``u`` and
        the reference input into ``uref`` (both (N, D)).

        ``sv`` holds the signal values at the current time (u0, f0, f channels). Follower
        i reads only: its own rows, the rows of its neighbours (positions and *shared
        estimates*), and x0, u0 when ``b[i] > 0``. The true f, f0 and v0 enter only the
        plant rows.

        Robustness axes: the plant receives ``gain[i] * u_i`` (observers and controller
        use the commanded u_i); with an input limit ``u_i`` is the applied input
        ``clip(u_cmd_i, -u_sat, u_sat)`` per axis, what ``u`` receives, and the f_i / v_i
        observers read the commanded input, or the applied one with ``cfg[CFG_AW]``;
        with noise every measurement follower i uses is the true value plus its sample
        ``nz[i]`` of this step (own x_i, x_0, the relative positions
        in e_i, the heard u_0); with sampled links the neighbours' shared estimates are
        the held received values (attacked ones included); ``cfg[CFG_DEAD]``,
        ``cfg[CFG_LEAK]``: the adaptive gain's dead zone / leak; with nonlinear followers
        the plant adds g_i(x_i, v_i) (:func:`~lfdo_env.core.plant.follower_term`), which
        controller and observers do not know (they see it as part of f_i).
        """
        order, n, D = ev.order, ev.n, ev.dim
        ofs = offsets(n, D)
        ox, ov, ou, od = ofs[0], ofs[1], ofs[2], ofs[3]
        cfg = ev.cfg
        k = cfg[CFG_K]
        l = cfg[CFG_L]
        kv = cfg[CFG_KV]
        r0 = cfg[CFG_F0_RATE]
        rf = cfg[CFG_F_RATE]
        g0 = r0 if order == 1 else 1.0  # x_0's gain in the shared leader estimate
        g_u = cfg[CFG_USE_U0]
        g_f0 = cfg[CFG_USE_F0]
        g_f = cfg[CFG_USE_F]
        ctrl = cfg[CFG_CTRL]
        pd = ctrl == CTRL_OBSERVER_PD
        alpha = cfg[CFG_ALPHA]
        dead = 0.0
        leak = 0.0
        remedy = False
        u_sat = 0.0
        aw = False
        if axes:
            dead = cfg[CFG_DEAD]
            leak = cfg[CFG_LEAK]
            remedy = dead > 0.0 or leak > 0.0
            u_sat = cfg[CFG_USAT]
            aw = cfg[CFG_AW] > 0.0
        for a in range(D):
            u0 = sv[a]
            x0 = y[a]
            leader_rates(order, y, a, D, u0, sv[D + a], dy)
            for i in range(n):
                p = i * D + a
                bi = ev.b[i]
                xi = y[ox + p]
                # What follower i measures (true values when noise is off).
                xi_m = xi
                x0_m = x0
                u0_m = u0
                if axes and ev.noisy:
                    xi_m = xi + ev.nz[i, NZ_X, a]
                    x0_m = x0 + ev.nz[i, NZ_X0, a]
                    u0_m = u0 + ev.nz[i, NZ_U0, a]
                f0h_i, v0h_i = estimates(order, y, p, (ofs[4], ofs[5]), g0 * bi, x0_m, r0)
                q_i = f0h_i if order == 1 else v0h_i
                m = (x0, x0_m, u0_m, q_i, g0)
                if axes:
                    ex, r, cons, rel_v = local_sums_axes(ev, y, i, a, ofs, m)
                else:
                    ex, r, cons, rel_v = local_sums_paper(ev, y, i, a, ofs, m)
                fh_i, vh_i = estimates(order, y, p, (ofs[6], ofs[7]), l, xi_m, rf)
                used = (g_u * y[ou + p], g_f0 * f0h_i, g_f * fh_i)
                s_i = _degree(i, ev.nbr_w, ev.b) if pd else 1.0  # b_i + sum_j a_ij
                ur = reference_input(order, ctrl, (k, kv, s_i), ex, rel_v, used, vh_i,
                                     v0h_i)
                ui = alpha * ur + ev.offset[i, a]  # the commanded input
                ua = ui  # the applied input: the actuator clips it to +-u_sat, per axis
                if axes and u_sat > 0.0:
                    ua = min(max(ui, -u_sat), u_sat)
                u_plant = ev.gain[i] * ua if axes else ui
                f_i = sv[2 * D + p]
                if axes and ev.nonlin:  # the plant's own term g_i (true state)
                    f_i += follower_term(ev.gdyn[i], xi, y[ov + p])
                follower_rates(order, dy, ox + p, ov + p, y[ov + p], u_plant, f_i)
                # the f_i / v_i observers read the commanded input, or with anti-windup the
                # applied one (docs/model.md, "Actuator limits")
                smooth_observer_rates(order, dy, y, p, ofs,
                                      (bi, l, x0_m, xi_m, u0_m, cons, r0, rf),
                                      (v0h_i, vh_i), used, ua if aw else ui)
                u[i, a] = ua
                uref[i, a] = ur
                # (u0-estimation-first-a), (adaptive-gain); the semi-implicit integrator
                # overwrites these two rows with its set-valued step.
                di = y[od + p]
                dy[ou + p] = -r - di * sgn(r)
                dy[od + p] = gain_rate(ev.tau[i], r, di, dead, leak, remedy)

    return rhs


# Variants are module globals, never closure cells: numba hashes a kernel's closure into its
# cache key, and a dispatcher pickles with a per-process id (the cache would never hit).
local_sums_paper = make_local_sums(False)
local_sums_axes = make_local_sums(True)
rhs_paper = make_rhs(False)
rhs_axes = make_rhs(True)
