"""The followers' controller (the paper's observer-based law, its ablations and the
classical consensus baseline) and the per-step outputs (inputs and the estimates the
controller uses)."""

from __future__ import annotations

from ._jit import jit
from .layout import (
    CFG_CTRL,
    CFG_F0_RATE,
    CFG_F_RATE,
    CFG_L,
    CFG_USE_F,
    CFG_USE_F0,
    CFG_USE_U0,
    CTRL_CONSENSUS,
    CTRL_OBSERVER_PD,
    NZ_X,
    NZ_X0,
    OUT_F,
    OUT_F0,
    OUT_GAIN,
    OUT_U,
    OUT_U0,
    OUT_UREF,
    OUT_V,
    OUT_V0,
    offsets,
)
from .observers import estimates


@jit(inline="always")
def reference_input(order, ctrl, gains, ex, rel_v, used, vh_i, v0h_i):
    """Follower i's reference input ``u_ref_i``: the law written once.

    ``ctrl``: the controller id (``CTRL_*``); ``gains = (k, kv, s_i)``: the position gain,
    the velocity-error gain (1 in the paper) and ``s_i = b_i + sum_j a_ij`` (read by the
    observer-PD law only). ``ex = sum_j a_ij (x_i - x_j) + b_i (x_i - x_0)`` (as
    measured); ``used = (uh, f0, f)``: the estimates hat u0_i, hat f0_i, hat f_i times the
    controller's use flags (all 1 for the paper's controller, 0 for an ablated one);
    ``vh_i``, ``v0h_i`` the velocity estimates (second order). ``CTRL_CONSENSUS``: the
    classical leader-following consensus, which needs the relative velocities ``rel_v``
    that the paper's agents cannot measure (a privileged baseline, documented as such).
    ``CTRL_OBSERVER_PD``: the degree-normalised PD on the same estimates,
    ``-(k / s_i) ex - kv (vh_i - v0h_i) + uh + f0 - f`` (docs/model.md). At ``kv = 1``
    the products ``kv * (...)`` are exact: the paper's bits."""
    k, kv, s_i = gains
    uh_used, f0_used, f_used = used
    if ctrl == CTRL_CONSENSUS:
        if order == 1:
            return -k * ex
        return -k * ex - kv * rel_v
    if ctrl == CTRL_OBSERVER_PD:
        k = k / s_i
    if order == 1:
        return -k * ex + uh_used + f0_used - f_used  # (controller-first)
    return -k * ex - kv * (vh_i - v0h_i) + uh_used + f0_used - f_used  # (controller-second)


def make_write_outputs(axes: bool):
    """:func:`write_outputs`, compiled without (``axes=False``) or with measurement noise."""

    @jit(wrapper=False)
    def write_outputs(ev, y, u, uref, out):
        """Fill ``out`` (N_OUT, N, D) with the inputs and the estimates the controller
        uses (from follower i's measurements of x_i, x_0: noisy when noise is on)."""
        order, n, D = ev.order, ev.n, ev.dim
        ofs = offsets(n, D)
        ox, ou, od = ofs[0], ofs[2], ofs[3]
        cfg = ev.cfg
        l = cfg[CFG_L]
        r0 = cfg[CFG_F0_RATE]
        rf = cfg[CFG_F_RATE]
        g0 = r0 if order == 1 else 1.0
        obs = cfg[CFG_CTRL] != CTRL_CONSENSUS
        g_u = cfg[CFG_USE_U0] if obs else 0.0
        g_f0 = cfg[CFG_USE_F0] if obs else 0.0
        g_f = cfg[CFG_USE_F] if obs else 0.0
        for i in range(n):
            for a in range(D):
                p = i * D + a
                x0 = y[a]
                xi = y[ox + p]
                if axes and ev.noisy:
                    x0 = x0 + ev.nz[i, NZ_X0, a]
                    xi = xi + ev.nz[i, NZ_X, a]
                out[OUT_U, i, a] = u[i, a]
                out[OUT_UREF, i, a] = uref[i, a]
                out[OUT_U0, i, a] = g_u * y[ou + p]
                out[OUT_GAIN, i, a] = y[od + p] if g_u != 0.0 else 0.0
                f0h, v0h = estimates(order, y, p, (ofs[4], ofs[5]), g0 * ev.b[i], x0, r0)
                fh, vh = estimates(order, y, p, (ofs[6], ofs[7]), l, xi, rf)
                out[OUT_F0, i, a] = g_f0 * f0h
                out[OUT_F, i, a] = g_f * fh
                out[OUT_V0, i, a] = v0h if obs else 0.0
                out[OUT_V, i, a] = vh if obs else 0.0

    return write_outputs


write_outputs_paper = make_write_outputs(False)
write_outputs_axes = make_write_outputs(True)
