"""The followers' distributed observers: their output equations (the estimates), the
smooth observers' right-hand sides, and the set-valued u0 observer with its adaptive gain
(explicit right-hand side and the exact implicit step the default integrator uses).

Follower i's estimates, from its internal states (:mod:`lfdo_env.core.layout`), with the
observer rates ``r0 = f0_rate`` and ``r = f_rate`` of the scenario (both 1 in the paper;
docs/model.md, "The gain vector", derives the generalised observers):

- first order:  ``hat f0_i = z_{f0,i} + r0 b_i x_0``  (f0-estimation-first),
  ``hat f_i = z_{f,i} + l x_i``  (fi-estimation-first);
- second order: ``hat v0_i = z_{v0,i} + b_i x_0``  (v0-estimation),
  ``hat f0_i = z_{f0,i} + r0 hat v0_i``  (f0-estimation-2nd-order),
  ``hat v_i = z_{v,i} + l x_i``  (vi-estimation), ``hat f_i = z_{f,i} + r hat v_i``
  (fi-estimation-2nd-order);
- ``hat u0_i`` is a state itself (u0-estimation-first-a), with the adaptive gain ``d_i``
  (adaptive-gain).

``x_0``, ``x_i`` are what follower i measures (the true values unless measurement noise is
on).
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit
from .layout import CFG_DEAD, CFG_LEAK, NZ_U0


@jit(inline="always")
def sgn(v):
    """sgn(0) = 0, the project's convention (docs/model.md)."""
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return 0.0


@jit(inline="always")
def estimates(order, y, p, oz, gain, x_m, rate):
    """``(hat f, hat v)`` of one observer pair at flat index ``p``: the leader's (``oz =
    (z_{v0} start, z_{f0} start)``, ``gain = b_i`` (first order: ``f0_rate * b_i``),
    ``rate = f0_rate``, ``x_m`` the measured x_0) or follower i's own (``oz = (z_v, z_f)``
    starts, ``gain = l``, ``rate = f_rate``, ``x_m`` the measured x_i); both have one shape
    (module docstring). ``hat v = 0`` in first order, where ``rate`` is not read (the
    first-order rate is in ``gain``). At rate 1 the products are exact: the paper's bits."""
    oz_v, oz_f = oz
    if order == 1:
        # (f0-estimation-first) / (fi-estimation-first)
        return y[oz_f + p] + gain * x_m, 0.0
    v = y[oz_v + p] + gain * x_m  # (v0-estimation) / (vi-estimation)
    # (f0-estimation-2nd-order) / (fi-estimation-2nd-order), rate-scaled
    return y[oz_f + p] + rate * v, v


@jit(inline="always")
def smooth_observer_rates(order, dy, y, p, ofs, m, est, used, u_i):
    """The f0 / v0 / f / v observers' rows of the derivative at flat index ``p``.

    ``m = (b_i, l, x0_m, xi_m, u0_m, cons, r0, r)``: leader link, observer gain, the
    measured x_0, x_i, u_0, the consensus term ``sum_j a_ij (hat q_i - hat q_j)`` of the
    shared estimate (hat f0 in first order, hat v0 in second) and the observer rates
    ``f0_rate``, ``f_rate``; ``est = (hat v0_i, hat v_i)``; ``used = (uh, f0, f)``: the
    estimates the controller uses (times its use flags); ``u_i`` the commanded input (the
    observers do not know an actuator gain).

    The rates generalise the printed observers so that their error dynamics are the
    printed ones with the rate scaled (docs/model.md derives them); at rate 1 every
    product below is a multiplication by 1.0 and every ``-r (a + b + c)`` the printed
    ``-a - b - c``, bit for bit (IEEE rounding is symmetric under negation)."""
    ozv0, ozf0, ozv, ozf = ofs[4], ofs[5], ofs[6], ofs[7]
    b_i, l, x0_m, xi_m, u0_m, cons, r0, r = m
    if order == 1:
        # (f0-estimation-first) with the gain beta_i = r0 b_i and the consensus term
        # scaled by r0: e_f0' = -r0 H e_f0 - f0' (every error pole times r0)
        beta = r0 * b_i
        dy[ozf0 + p] = -beta * y[ozf0 + p] - beta * beta * x0_m - r0 * cons - beta * u0_m
        # (fi-estimation-first), as its error dynamics (fi_estimation_error_dynamics)
        # require: z' = -l z - l^2 x - l u. The printed equation has "+ u_i"; with it the
        # error obeys e_f' = -l e_f + (1 + l) u_i - f_i' instead. See docs/paper-notes.
        dy[ozf + p] = -l * y[ozf + p] - l * l * xi_m - l * u_i
        dy[ozv0 + p] = 0.0
        dy[ozv + p] = 0.0
        return
    v0h_i, vh_i = est
    uh_used, f0_used, f_used = used
    # (v0-estimation)
    dy[ozv0 + p] = -b_i * y[ozv0 + p] - b_i * b_i * x0_m - cons + f0_used + uh_used
    # (f0-estimation-2nd-order), rate r0: z' = -r0 (z + r0 hat v0 + hat u0)
    dy[ozf0 + p] = -r0 * (y[ozf0 + p] + r0 * v0h_i + uh_used)
    dy[ozv + p] = -l * y[ozv + p] - l * l * xi_m + f_used + u_i  # (vi-estimation)
    # (fi-estimation-2nd-order), rate r: z' = -r (z + r hat v + u), poles s^2 + l s + l r
    dy[ozf + p] = -r * (y[ozf + p] + r * vh_i + u_i)


@jit(inline="always")
def gain_rate(tau_i, r, d_i, dead, leak, remedy):
    """(adaptive-gain) ``d_i' = tau_i |r_i|``; with the remedy (``remedy``: dead zone
    ``dead`` or leak ``leak`` on) ``tau_i (max(|r_i| - delta, 0) - sigma d_i)``, the option
    against noise (docs/model.md)."""
    if remedy:
        return tau_i * (max(abs(r) - dead, 0.0) - leak * d_i)
    return tau_i * abs(r)


# -- the implicit u0-observer step ----------------------------------------------------------
@jit(inline="always")
def _row(i, nbr_idx, nbr_w, b, u0v, x):
    """``(s_i, c_i)``: ``s_i = b_i + sum_j a_ij`` and ``c_i = b_i u0_i + sum_j a_ij x_j``."""
    s = b[i]
    c = b[i] * u0v[i]
    for q in range(nbr_idx.shape[1]):
        w = nbr_w[i, q]
        if w == 0.0:
            break
        s += w
        c += w * x[nbr_idx[i, q]]
    return s, c


@jit(inline="always")
def _degree(i, nbr_w, b):
    """``s_i = b_i + sum_j a_ij``."""
    s = b[i]
    for q in range(nbr_w.shape[1]):
        w = nbr_w[i, q]
        if w == 0.0:
            break
        s += w
    return s


@jit(inline="always")
def _soft(r, s, h, d):
    """The exact r^+ of ``(1 + h s) r^+ + h s d Sgn(r^+) = r``: a soft threshold."""
    mag = abs(r) - s * h * d
    if mag > 0.0:
        return (mag if r > 0.0 else -mag) / (1.0 + s * h)
    return 0.0


@jit(inline="always")
def _profile(n, nbr_idx, nbr_w, prof):
    """The envelope of the implicit step's matrix, whose entries are its diagonal and the
    ``a_ij > 0`` (:func:`_assemble`), into ``prof = (first, head, nxt, act)`` (int64 (N,)
    each; ``act`` is the solve's): ``first[i]`` the lowest index of an entry in row i or
    column i, and the lists ``head[k], nxt[head[k]], ...`` of the rows i > k with
    ``first[i] == k``. Elimination without pivoting fills nothing outside the envelope
    (entries (i, j) with ``first[max(i, j)] <= min(i, j)``): on a ring or a line it is
    O(N), the coupling's edges; on a star centred at follower 0 or a complete graph it is
    every entry. Returns its entries below the diagonal (as many as above)."""
    first, head, nxt = prof[0], prof[1], prof[2]
    for i in range(n):
        first[i] = i
        head[i] = -1
    for i in range(n):
        for q in range(nbr_idx.shape[1]):
            w = nbr_w[i, q]
            if w == 0.0:
                break
            j = nbr_idx[i, q]
            if j < first[i]:
                first[i] = j
            if i < first[j]:
                first[j] = i
    size = 0
    for i in range(n - 1, -1, -1):
        k = first[i]
        size += i - k
        if k < i:
            nxt[i] = head[k]
            head[k] = i
    return size


@jit(inline="always")
def _assemble(n, nbr_idx, nbr_w, b, h, uh, dd, u0v, active, sigma, mat, vec, first,
              envelope):
    """The linear system of one active-set guess (see :func:`active_set_solve`): zeros,
    then the entries; with ``envelope`` zeros only inside the envelope ``first``
    (:func:`_profile`), outside which :func:`_solve_envelope` reads nothing."""
    K = nbr_idx.shape[1]
    for i in range(n):
        if envelope:
            for j in range(first[i], i):  # row i left of the diagonal, column i above it
                mat[i, j] = 0.0
                mat[j, i] = 0.0
        else:
            for j in range(n):
                mat[i, j] = 0.0
    for i in range(n):
        s = _degree(i, nbr_w, b)
        sliding = active[i] != 0.0
        mat[i, i] = s if sliding else 1.0 + h * s
        if sliding:
            vec[i] = b[i] * u0v[i]
        else:
            vec[i] = uh[i] + h * b[i] * u0v[i] - h * dd[i] * sigma[i]
        for q in range(K):
            w = nbr_w[i, q]
            if w == 0.0:
                break
            mat[i, nbr_idx[i, q]] -= w if sliding else h * w


@jit(inline="always")
def _solve_dominant(n, mat, vec, x):
    """``x = mat^-1 vec`` by Gaussian elimination without pivoting (``mat`` is irreducibly
    diagonally dominant), in place."""
    for k in range(n):
        piv = mat[k, k]
        for i in range(k + 1, n):
            f = mat[i, k] / piv
            if f != 0.0:
                for j in range(k, n):
                    mat[i, j] -= f * mat[k, j]
                vec[i] -= f * vec[k]
    for i in range(n - 1, -1, -1):
        acc = vec[i]
        for j in range(i + 1, n):
            acc -= mat[i, j] * x[j]
        x[i] = acc / mat[i, i]


DENSE_MAX = 32
"""Followers up to which the implicit step solves densely (:func:`_solve_dominant`, the
fastest on a few); beyond, inside the envelope (:func:`_solve_envelope`, the same bits)
unless it covers half the matrix or more (a complete graph, a star centred on follower 0:
the dense loops, contiguous, are faster there)."""


@jit(inline="always")
def _solve_envelope(n, mat, vec, x, prof):
    """:func:`_solve_dominant` inside the envelope ``prof`` (:func:`_profile`): the work
    of the fill, O(N) per solve on a ring, not O(N^2).

    The bits are those of the dense elimination (every row, every column), whose extra
    operations only subtract zeros: a multiplier ``f = 0`` skips its row there too, and
    ``mat`` never holds -0.0 (no operation makes one from +0.0 entries), so ``mat[i, j] -=
    f * 0.0`` leaves an entry as it is. Its back substitution subtracts ``0.0 * x[j]``
    outside the envelope, which changes an accumulated sum only where it is -0.0 (to
    +0.0 if some such x[j] has its sign bit set) or some x[j] is not finite (NaN): those
    rows replay those terms. (Multipliers beyond float64, from weights some 1e300 apart,
    would make the dense one's zeros NaN.)"""
    first, head, nxt, act = prof[0], prof[1], prof[2], prof[3]
    m = 0  # act[:m]: the rows (= columns) i > k with first[i] <= k, in any order
    for k in range(n):
        p = 0
        while p < m:
            if act[p] == k:
                m -= 1
                act[p] = act[m]
            else:
                p += 1
        i = head[k]
        while i >= 0:
            act[m] = i
            m += 1
            i = nxt[i]
        piv = mat[k, k]
        if m == n - 1 - k:  # every later row and column: contiguous loops (vectorised)
            for i in range(k + 1, n):
                f = mat[i, k] / piv
                if f != 0.0:
                    for j in range(k + 1, n):
                        mat[i, j] -= f * mat[k, j]
                    vec[i] -= f * vec[k]
            continue
        for p in range(m):
            i = act[p]
            f = mat[i, k] / piv
            if f != 0.0:
                for r in range(m):
                    j = act[r]
                    mat[i, j] -= f * mat[k, j]
                vec[i] -= f * vec[k]
    m = 0  # act[:m]: the columns j > i with first[j] <= i, in descending order
    bad = False  # some x[j], j > i, is not finite
    for i in range(n - 1, -1, -1):
        if i + 1 < n:
            kept = 0
            for p in range(m):
                j = act[p]
                if first[j] <= i:
                    act[kept] = j
                    kept += 1
            m = kept
            if first[i + 1] <= i:
                act[m] = i + 1
                m += 1
        acc = vec[i]
        if m == n - 1 - i:
            for j in range(i + 1, n):
                acc -= mat[i, j] * x[j]
        else:
            for p in range(m - 1, -1, -1):  # ascending j, as the dense one
                j = act[p]
                acc -= mat[i, j] * x[j]
        if bad or (acc == 0.0 and math.copysign(1.0, acc) < 0.0):
            for j in range(i + 1, n):
                if first[j] > i:
                    acc -= 0.0 * x[j]
        x[i] = acc / mat[i, i]
        if not math.isfinite(x[i]):
            bad = True


@jit(inline="always")
def _consistent(n, nbr_idx, nbr_w, b, h, uh, dd, u0v, x, r_plus, active, sigma):
    """Whether the guess's solution ``x`` is consistent; corrects the guess if not."""
    ok = True
    for i in range(n):
        s, c = _row(i, nbr_idx, nbr_w, b, u0v, x)
        if active[i] != 0.0:
            r_plus[i] = 0.0
            du = uh[i] - x[i]
            if abs(du) > h * dd[i] * (1.0 + 1e-12) + 1e-300:
                active[i] = 0.0
                sigma[i] = 1.0 if du > 0.0 else -1.0
                ok = False
        else:
            r_plus[i] = s * x[i] - c
            if r_plus[i] * sigma[i] <= 0.0:
                active[i] = 1.0
                ok = False
    return ok


@jit(wrapper=False)
def active_set_solve(uh, dd, u0v, n, nbr_idx, nbr_w, b, h, x, r_plus, scr, uniform):
    """Exact solution of one axis's implicit u0-observer step by an active-set method.
    ``u0v`` (N,): the leader input each follower hears at the step's end; ``uniform``: one
    value for all, then only ``u0v[0]`` need be set on entry (the rest is filled if the
    fast path fails). The caller puts the plain u0 where b_i = 0, whose u0 is never read.

    Unknowns ``x = uh^+`` (N,). Sliding followers (``active``) satisfy ``r_i^+ = 0``:
    ``s_i x_i - sum_j a_ij x_j = b_i u0``; the others, with ``sigma_i = sign(r_i^+)``:
    ``(1 + h s_i) x_i - h sum_j a_ij x_j = uh_i + h b_i u0 - h d_i sigma_i``. The guess
    starts from the soft-threshold test at the warm start ``x`` and is corrected until
    consistent: a sliding follower needs ``|uh_i - x_i| <= h d_i`` (its Filippov sign in
    [-1, 1]), a non-sliding one ``sigma_i r_i^+ > 0``. Each guess is one N x N solve of an
    irreducibly diagonally dominant system (no pivoting needed); beyond
    :data:`DENSE_MAX` followers, inside the envelope of its entries where it is sparse
    (:func:`_profile`, :func:`_solve_envelope`: the dense solve's bits at the cost of the
    fill). Returns
    False when no consistent guess is found within ``2 N + 2`` solves (the caller then
    iterates). ``scr = (buf, vec, active, sigma)``: scratch, ``N * N + 4 N`` floats (the
    matrix, then the int64 (4, N) envelope: carved here, past the fast path) and (N,)
    each (active 1.0: sliding). Numba: the arguments are the caller's views (no bundle
    to unpack per call on this hot path).
    """
    buf, vec, active, sigma = scr
    # Fast path: if every follower can slide on one u0, x = u0 1 solves H x = b u0
    # (H 1 = b). With noisy u0 each linked follower hears its own u0 + n_i, and
    # all-sliding means H x = diag(b) u0v, whose solution is not constant in general.
    every = True
    u0 = u0v[0]
    for i in range(n):
        if (not uniform and u0v[i] != u0) or abs(uh[i] - u0) > h * dd[i]:
            every = False
            break
    if every:
        for i in range(n):
            x[i] = u0
            r_plus[i] = 0.0
        return True
    if uniform:
        for i in range(1, n):
            u0v[i] = u0
    for i in range(n):  # warm start guess: shifted estimates, soft-threshold test
        s, c = _row(i, nbr_idx, nbr_w, b, u0v, x)
        r = s * uh[i] - c
        active[i] = 1.0 if abs(r) <= s * h * dd[i] else 0.0
        sigma[i] = 1.0 if r > 0.0 else -1.0
    mat = buf[:n * n].reshape((n, n))
    prof = buf[n * n:n * n + 4 * n].view(np.int64).reshape((4, n))
    envelope = n > DENSE_MAX and 4 * _profile(n, nbr_idx, nbr_w, prof) < n * n
    for _it in range(2 * n + 2):
        _assemble(n, nbr_idx, nbr_w, b, h, uh, dd, u0v, active, sigma, mat, vec, prof[0],
                  envelope)
        if envelope:
            _solve_envelope(n, mat, vec, x, prof)
        else:
            _solve_dominant(n, mat, vec, x)
        if _consistent(n, nbr_idx, nbr_w, b, h, uh, dd, u0v, x, r_plus, active, sigma):
            return True
    return False


@jit(wrapper=False)
def gauss_seidel(uh, dd, u0v, n, nbr_idx, nbr_w, b, h, cur, r_plus, tol):
    """The fallback of :func:`active_set_solve`: Gauss-Seidel sweeps of each follower's
    closed-form soft-threshold solution ``r_i^+ = soft(s_i uh_i - c_i, s_i h d_i) / (1 +
    s_i h)``, ``c_i = sum_j a_ij uh_j^+ + b_i u0``, to round-off (``tol``), from ``cur``."""
    for _it in range(1000):
        delta = 0.0
        for i in range(n):  # Gauss-Seidel sweep: cur[j] already updated for j < i
            s, c = _row(i, nbr_idx, nbr_w, b, u0v, cur)
            rp = _soft(s * uh[i] - c, s, h, dd[i])
            v = (rp + c) / s
            delta = max(delta, abs(v - cur[i]))
            cur[i] = v
            r_plus[i] = rp
        if delta <= tol:
            break


@jit(wrapper=False)
def decoupled_step(uh, dd, u0v, n, nbr_idx, nbr_w, b, h, rx_a, cur, r_plus):
    """The implicit step when followers read their neighbours' held *received* estimates
    ``rx_a[i, q]`` (delayed or lossy links): constants over the step, so the step
    decouples. ``c_i = sum_j a_ij rx_ij + b_i u0_i`` is known and the inclusion
    ``s_i uh_i^+ - c_i = r_i^+``, ``uh_i^+ = uh_i - h r_i^+ - h d_i Sgn(r_i^+)`` gives
    (multiply the second by s_i, subtract c_i) ``(1 + h s_i) r_i^+ + h s_i d_i Sgn(r_i^+)
    = s_i uh_i - c_i``, whose exact solution is the soft threshold
    ``r_i^+ = soft(s_i uh_i - c_i, h s_i d_i) / (1 + h s_i)``, ``uh_i^+ = (r_i^+ + c_i) /
    s_i``."""
    for i in range(n):
        s = _degree(i, nbr_w, b)
        c = b[i] * u0v[i]
        for q in range(nbr_idx.shape[1]):  # the held values, by neighbour slot
            w = nbr_w[i, q]
            if w == 0.0:
                break
            c += w * rx_a[i, q]
        rp = _soft(s * uh[i] - c, s, h, dd[i])
        cur[i] = (rp + c) / s
        r_plus[i] = rp


def make_implicit_u0_step(axes: bool):
    """The implicit u0-observer step, compiled for the paper's system (``axes=False``: no
    axis code in it) or with the robustness axes (noise, sampled links, the remedy)."""

    @jit(inline="always")
    def implicit_u0_step(ev, y, u0_now, sv_next, h, scr, force_fallback):
        """Backward-Euler step of the u0 observer with the set-valued sign (Filippov).

        Solves, for all followers at once, the implicit inclusion of
        (u0-estimation-first-a)-(adaptive-gain) over one sub-step h:

            uh_i^+ = uh_i + h (-r_i^+ - d_i Sgn(r_i^+)),
            r_i^+  = sum_j a_ij (uh_i^+ - uh_j^+) + b_i (uh_i^+ - u0(t+h)),
            d_i^+  = d_i + h tau_i |r_i^+|,

        exactly, by :func:`active_set_solve` (the sliding set and the signs of the rest
        are found by a few linear solves); should that fail (or with ``force_fallback``,
        which the tests use to exercise this path), by :func:`gauss_seidel`. Inside the
        sliding set r^+ = 0 exactly: the estimates then equal u0 (H e_u = 0) and d stops
        growing instead of feeding on chatter (docs/model.md, "Numerics of the signum
        term"). The step couples all followers (each one's implicit equation reads its
        neighbours' *new* estimates): a device of the discretisation, whose
        continuous-time limit is the paper's local observer. Updates the uh and d rows of
        ``y`` in place (an axis's rows are all read before any of them is written).
        ``scr = (buf, cur, r_plus, vec, uh, dd, sigma, active, u0v)``: scratch, ``N * N
        + 4 N`` floats (:func:`active_set_solve`'s) and (N,) each.

        Robustness axes: with noise follower i hears u0 + nz[i, NZ_U0] (held over the
        control step): the solve takes the per-follower values ``u0v``; with sampled
        links the step decouples (:func:`decoupled_step`); the remedy (dead zone delta,
        leak sigma; both 0 = the paper's law) updates d_i^+ = (d_i + h tau_i max(|r_i^+|
        - delta, 0)) / (1 + h tau_i sigma): the rhs's d' = tau_i (max(|r_i| - delta, 0) -
        sigma d_i), backward Euler (never negative).
        """
        buf, cur, r_plus, vec, uh, dd, sigma, active, u0v = scr
        n, D = ev.n, ev.dim
        nbr_idx, nbr_w, b, tau = ev.nbr_idx, ev.nbr_w, ev.b, ev.tau
        ou = 2 * D + 2 * n * D
        od = ou + n * D
        dead = 0.0
        leak = 0.0
        remedy = False
        if axes:
            dead = ev.cfg[CFG_DEAD]
            leak = ev.cfg[CFG_LEAK]
            remedy = dead > 0.0 or leak > 0.0
        for a in range(D):
            u0n = sv_next[a]
            u0v[0] = u0n
            uniform = True
            if axes and (ev.noisy or ev.comm):  # the u0 each follower hears
                uniform = not ev.noisy
                for i in range(n):
                    u0v[i] = u0n + ev.nz[i, NZ_U0, a] if ev.noisy and b[i] > 0.0 else u0n
            # Warm start: shift every estimate by the leader input's change over the
            # step, which is the exact solution when every follower slides.
            du0 = u0n - u0_now[a]
            for i in range(n):
                uh[i] = y[ou + i * D + a]
                dd[i] = y[od + i * D + a]
                cur[i] = uh[i] + du0
            if axes and ev.comm:
                decoupled_step(uh, dd, u0v, n, nbr_idx, nbr_w, b, h, ev.rx[:, :, 0, a], cur,
                               r_plus)
            elif force_fallback or not active_set_solve(uh, dd, u0v, n, nbr_idx, nbr_w, b, h,
                                                        cur, r_plus, (buf, vec, active, sigma),
                                                        uniform):
                for i in range(n):
                    if uniform:
                        u0v[i] = u0n
                    cur[i] = uh[i] + du0
                gauss_seidel(uh, dd, u0v, n, nbr_idx, nbr_w, b, h, cur, r_plus,
                             1e-14 * (1.0 + abs(u0n)))
            for i in range(n):
                p = i * D + a
                y[ou + p] = cur[i]
                if axes and remedy:
                    y[od + p] = ((dd[i] + h * tau[i] * max(abs(r_plus[i]) - dead, 0.0))
                                 / (1.0 + h * tau[i] * leak))
                else:
                    y[od + p] = dd[i] + h * tau[i] * abs(r_plus[i])

    return implicit_u0_step


implicit_u0_step_paper = make_implicit_u0_step(False)
implicit_u0_step_axes = make_implicit_u0_step(True)
