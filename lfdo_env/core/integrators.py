"""Integrators: one control step of one environment, the closed loop's sub-steps.

``SEMI_IMPLICIT`` (default) splits the closed loop along its structure: the u0 observer
(uh, d) is driven by u0 and the neighbours' uh only, so over each RK4 sub-step h it is
advanced first, by ``2 * n_obs`` set-valued backward-Euler steps of h / (2 n_obs)
(:func:`lfdo_env.core.observers.make_implicit_u0_step`); the rest (leader, plant, the
smooth observers) then takes a classical RK4 step that reads uh at the stage times (start,
middle, end) from that observer path. ``EULER`` and ``RK4`` treat the sign explicitly
(they chatter; kept for comparison).

Each kernel here is written once and compiled in two variants (``make_*(axes)``): the
paper's system, which holds no code of the robustness axes, and the one with them.
Variants call each other as module globals (``*_paper`` / ``*_axes``), never through
closure cells: numba hashes a kernel's closure into its cache key, and a dispatcher
pickles with a per-process id, so the cache would never hit.
"""

from __future__ import annotations

from ._jit import jit
from .comm import step_axes
from .controller import write_outputs_axes, write_outputs_paper
from .layout import EULER, SEMI_IMPLICIT, env_view
from .observers import implicit_u0_step_axes, implicit_u0_step_paper
from .plant import eval_signals
from .rhs import rhs_axes, rhs_paper


@jit(inline="always")
def scratch(work, S, C, n, dim):
    """Carve one environment's scratch row ``work`` (``layout.work_size``) into
    ``(stages, signals, inputs, implicit)``: the RK4 stage derivatives and states
    ``(k1, k2, k3, k4, ytmp, y_mid, y_end)``, the signal values ``(sv, sv_mid, sv_end,
    sv_a, sv_b)``, ``(u, uref)`` (N, D) and the implicit step's scratch ``(mat, cur,
    r_plus, vec, uh, dd, sigma, active, u0v)`` (``mat``: N * N + 4 N floats, which
    :func:`~lfdo_env.core.observers.active_set_solve` reads as the matrix and its
    envelope). No allocation per call."""
    st = (work[0:S], work[S:2 * S], work[2 * S:3 * S], work[3 * S:4 * S], work[4 * S:5 * S],
          work[5 * S:6 * S], work[6 * S:7 * S])
    o = 7 * S
    sv = (work[o:o + C], work[o + C:o + 2 * C], work[o + 2 * C:o + 3 * C],
          work[o + 3 * C:o + 4 * C], work[o + 4 * C:o + 5 * C])
    o += 5 * C
    nd = n * dim
    inputs = (work[o:o + nd].reshape((n, dim)), work[o + nd:o + 2 * nd].reshape((n, dim)))
    o += 2 * nd
    mat = work[o:o + n * n + 4 * n]  # the matrix and its envelope: active_set_solve's
    o += n * n + 4 * n
    imp = (mat, work[o:o + n], work[o + n:o + 2 * n], work[o + 2 * n:o + 3 * n],
           work[o + 3 * n:o + 4 * n], work[o + 4 * n:o + 5 * n], work[o + 5 * n:o + 6 * n],
           work[o + 6 * n:o + 7 * n], work[o + 7 * n:o + 8 * n])
    return st, sv, inputs, imp


@jit(wrapper=False)
def rk4_stage_state(y, k, c, out, n, dim, y_u, hold_u0):
    """out = y + c * k; with ``hold_u0`` the u0-observer rows are copied from ``y_u``."""
    for s in range(y.shape[0]):
        out[s] = y[s] + c * k[s]
    if hold_u0:
        nd = n * dim
        ou = 2 * dim + 2 * nd
        for s in range(ou, ou + 2 * nd):
            out[s] = y_u[s]


def make_observer_path(axes: bool):
    """:func:`observer_path` without (``axes=False``) or with the axes."""

    # inline="always" (here, in rk4_step and the implicit step): as separate calls, the
    # tuples of scratch views they take cost 20 % of a paper environment's step (measured
    # against the previous release's single-function loop; inlined, 5 % faster than it)
    @jit(inline="always")
    def observer_path(s_, e, ev, at, y, st, sv5, imp):
        """The u0 observer over the sub-step that starts at ``at = (t, q0)`` (time and
        first extra-grid index): its uh and d rows at t + h/2 into ``y_mid`` and at t + h
        into ``y_end`` (``st[5]``, ``st[6]``), by ``2 n_obs`` implicit steps (in place:
        each step reads a row's old values before it writes them)."""
        t, q0 = at
        y_mid, y_end = st[5], st[6]
        sv, sv_mid, sv_end, sv_a, sv_b = sv5
        n_obs, dim = s_.n_obs, ev.dim
        g = 2 * n_obs  # extra-grid points per sub-step
        h_obs = s_.dt / s_.n_sub / g
        nd = ev.n * dim
        ou = 2 * dim + 2 * nd
        for s in range(ou, ou + 2 * nd):
            y_end[s] = y[s]
        for c in range(dim):
            sv_a[c] = sv[c]
        for q in range(1, g + 1):
            if q == g:
                for c in range(dim):
                    sv_b[c] = sv_end[c]
            elif q == n_obs:
                for c in range(dim):
                    sv_b[c] = sv_mid[c]
            else:
                eval_signals(s_.sig[e], s_.n_sin, s_.n_step, t + q * h_obs, s_.extra[e, q0 + q],
                             s_.has_extra, sv_b, dim)
            if axes:
                implicit_u0_step_axes(ev, y_end, sv_a, sv_b, h_obs, imp, False)
            else:
                implicit_u0_step_paper(ev, y_end, sv_a, sv_b, h_obs, imp, False)
            for c in range(dim):
                sv_a[c] = sv_b[c]
            if q == n_obs:
                for s in range(ou, ou + 2 * nd):
                    y_mid[s] = y_end[s]

    return observer_path


def make_rk4_step(axes: bool):
    """:func:`rk4_step` without (``axes=False``) or with the axes."""

    @jit(inline="always")
    def rk4_step(ev, y, h, st, sv5, inputs, semi):
        """One classical RK4 sub-step of ``y`` in place; with ``semi`` the u0-observer
        rows are held on the observer path (``y_mid``, ``y_end``) at the stage times and
        set to its end value."""
        k1, k2, k3, k4, ytmp, y_mid, y_end = st
        ks = (k1, k2, k3, k4)
        ys = (y, ytmp, ytmp, ytmp)
        svs = (sv5[0], sv5[1], sv5[1], sv5[2])
        u, uref = inputs
        n, dim = ev.n, ev.dim
        for stage in range(4):
            if axes:
                rhs_axes(ev, ys[stage], svs[stage], ks[stage], u, uref)
            else:
                rhs_paper(ev, ys[stage], svs[stage], ks[stage], u, uref)
            if stage < 2:
                rk4_stage_state(y, ks[stage], 0.5 * h, ytmp, n, dim, y_mid, semi)
            elif stage == 2:
                rk4_stage_state(y, k3, h, ytmp, n, dim, y_end, semi)
        for s in range(y.shape[0]):
            y[s] += h / 6.0 * (k1[s] + 2.0 * k2[s] + 2.0 * k3[s] + k4[s])
        if semi:
            nd = n * dim
            ou = 2 * dim + 2 * nd
            for s in range(ou, ou + 2 * nd):
                y[s] = y_end[s]

    return rk4_step


def make_advance_one(axes: bool):
    """:func:`advance_one` for the paper's system (``axes=False``) or with the axes."""

    @jit(wrapper=False)
    def advance_one(s_, e):
        """One control step of environment ``e`` of the bundle ``s_`` (module docstring).
        ``extra`` holds the callable-signal samples on the grid ``t0 + q h / (2 n_obs)``.
        With the axes, the measurements and messages of the next step (its noise sample,
        what arrives at its start) are taken at the end, so that the outputs and the
        observation show them."""
        ev = env_view(s_, e)
        y, sig, extra = s_.y[e], s_.sig[e], s_.extra[e]
        n_sin, n_step, has_extra = s_.n_sin, s_.n_step, s_.has_extra
        C = sig.shape[0]
        t0 = s_.step_idx[e] * s_.dt
        h = s_.dt / s_.n_sub
        semi = s_.integrator == SEMI_IMPLICIT
        g = 2 * s_.n_obs  # extra-grid points per sub-step
        st, sv5, inputs, imp = scratch(s_.work[e], y.shape[0], C, ev.n, ev.dim)
        sv, sv_mid, sv_end = sv5[0], sv5[1], sv5[2]
        u, uref = inputs
        k1 = st[0]
        # sv: signals at the sub-step start, sv_mid at its middle, sv_end at its end; the
        # end values are reused as the next start (each time is evaluated once). At the
        # step's start they are the ones the last step (or observe) evaluated at this very
        # time, the same call with the same arguments (Sys.sv_now).
        if not has_extra and s_.sv_at[e] == s_.step_idx[e]:
            for c in range(C):
                sv[c] = s_.sv_now[e, c]
        else:
            eval_signals(sig, n_sin, n_step, t0, extra[0], has_extra, sv, C)
        for j in range(s_.n_sub):
            t = t0 + j * h
            q0 = j * g
            if s_.integrator == EULER:
                if axes:
                    rhs_axes(ev, y, sv, k1, u, uref)
                else:
                    rhs_paper(ev, y, sv, k1, u, uref)
                for s in range(y.shape[0]):
                    y[s] += h * k1[s]
                eval_signals(sig, n_sin, n_step, t + h, extra[q0 + g], has_extra, sv, C)
                continue
            eval_signals(sig, n_sin, n_step, t + 0.5 * h, extra[q0 + s_.n_obs], has_extra,
                         sv_mid, C)
            eval_signals(sig, n_sin, n_step, t + h, extra[q0 + g], has_extra, sv_end, C)
            if axes:
                if semi:
                    observer_path_axes(s_, e, ev, (t, q0), y, st, sv5, imp)
                rk4_step_axes(ev, y, h, st, sv5, inputs, semi)
            else:
                if semi:
                    observer_path_paper(s_, e, ev, (t, q0), y, st, sv5, imp)
                rk4_step_paper(ev, y, h, st, sv5, inputs, semi)
            for c in range(C):
                sv[c] = sv_end[c]
        # Outputs at the end of the step (time t0 + dt); sv holds the signals there.
        if has_extra:  # not kept with callables (Sys.sv_now): stale
            s_.sv_at[e] = -1
        else:  # the signals at the next step's start time, (k + 1) dt
            k1_idx = s_.step_idx[e] + 1
            eval_signals(sig, n_sin, n_step, k1_idx * s_.dt, extra[0], has_extra, s_.sv_now[e],
                         C)
            s_.sv_at[e] = k1_idx
        if axes:
            step_axes(s_, e, ev, s_.step_idx[e] + 1)
            rhs_axes(ev, y, sv, k1, u, uref)
            write_outputs_axes(ev, y, u, uref, s_.out[e])
        else:
            rhs_paper(ev, y, sv, k1, u, uref)
            write_outputs_paper(ev, y, u, uref, s_.out[e])

    return advance_one


observer_path_paper = make_observer_path(False)
observer_path_axes = make_observer_path(True)
rk4_step_paper = make_rk4_step(False)
rk4_step_axes = make_rk4_step(True)
advance_one_paper = make_advance_one(False)
advance_one_axes = make_advance_one(True)
