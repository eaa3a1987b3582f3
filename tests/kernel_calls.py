"""Callers of kernels that lfdo_env compiles without a Python wrapper (``jit(wrapper=False)``:
only other kernels call them, which saves compile time): the tests reach them through
these compiled functions, with the flat argument lists the tests build."""

import numba
import numpy as np

from lfdo_env.core import layout as lo
from lfdo_env.core import observers as ob
from lfdo_env.core import rhs as rh


@numba.njit
def _env(idx, w, b, tau, cfg, offset, order, n, d):
    K = idx.shape[1]
    return lo.Env(idx, w, b, tau, cfg, offset, np.ones(n), np.zeros((n, lo.N_NZ, d)),
                  np.zeros((n, K, lo.N_MSG, d)), order, n, d, False, False, np.zeros((n, n)),
                  np.zeros((lo.N_MSG, d)), np.zeros((n, 3)), False)


@numba.njit
def rhs(y, sv, order, n, d, idx, w, b, tau, cfg, offset, dy, u, ur):
    """The paper's right-hand side (no axis) of one environment."""
    rh.rhs_paper(_env(idx, w, b, tau, cfg, offset, order, n, d), y, sv, dy, u, ur)


@numba.njit
def active_set_solve(uh, dd, u0n, n, idx, w, b, h, x, r, mat, vec, active, sigma):
    """The active-set solve with one leader input ``u0n`` heard by every follower."""
    u0v = np.full(n, u0n)
    buf = np.zeros(n * n + 4 * n)  # the matrix, then its envelope
    buf[:n * n] = mat.ravel()
    return ob.active_set_solve(uh, dd, u0v, n, idx, w, b, h, x, r, (buf, vec, active, sigma),
                               True)


@numba.njit
def envelope(n, idx, w):
    """The kernel's envelope of the implicit step's matrix: ``first`` (N,)."""
    prof = np.zeros((4, n), np.int64)
    ob._profile(n, idx, w, prof)
    return prof[0].copy()


@numba.njit
def solve(n, idx, w, b, h, uh, dd, u0v, active, sigma, mat, envelope):
    """One active-set guess's system assembled and solved as the kernel does, in the
    scratch ``mat`` (whatever it holds): densely, or inside its envelope (any N here;
    the kernel's choice is ``N > DENSE_MAX``): ``(x, vec)``."""
    prof = np.zeros((4, n), np.int64)
    vec = np.zeros(n)
    x = np.zeros(n)
    if envelope:
        ob._profile(n, idx, w, prof)
    ob._assemble(n, idx, w, b, h, uh, dd, u0v, active, sigma, mat, vec, prof[0], envelope)
    if envelope:
        ob._solve_envelope(n, mat, vec, x, prof)
    else:
        ob._solve_dominant(n, mat, vec, x)
    return x, vec


@numba.njit
def implicit_u0_step(y0, y1, u0_now, sv_next, n, dim, idx, w, b, tau, h, mat, cur, r_plus, vec,
                     uh, dd, sigma, active, force_fallback):
    """The paper's implicit u0-observer step from ``y0`` into the uh and d rows of ``y1``
    (``mat``: N * N + 4 N floats, the matrix and its envelope)."""
    ou = 2 * dim + 2 * n * dim
    for s in range(ou, ou + 2 * n * dim):
        y1[s] = y0[s]
    cfg = np.zeros(lo.N_CFG)
    ev = _env(idx, w, b, tau, cfg, np.zeros((n, dim)), 2, n, dim)
    scr = (mat, cur, r_plus, vec, uh, dd, sigma, active, np.zeros(n))
    ob.implicit_u0_step_paper(ev, y1, u0_now, sv_next, h, scr, force_fallback)


def u0_step(g, uh, dd, u0_now, u0_next, h, force):
    """One paper implicit u0-observer step on graph ``g`` (dim 1, tau = 1) from estimates
    ``uh`` and gains ``dd``: the new ``(uh, d)``."""
    from lfdo_env.core import kernel as kn

    n = g.n
    idx, w = g.padded_neighbors
    sl = kn.block_slices(n, 1)
    y0 = np.zeros(kn.state_size(n, 1))
    y0[sl["uh"]] = uh
    y0[sl["d"]] = dd
    y1 = y0.copy()
    z = [np.zeros(n) for _ in range(7)]
    implicit_u0_step(y0, y1, np.array([u0_now]), np.array([u0_next]), n, 1, idx, w,
                     g.leader_links.copy(), np.ones(n), h, np.zeros(n * n + 4 * n), *z, force)
    return y1[sl["uh"]], y1[sl["d"]]
