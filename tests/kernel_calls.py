"""Callers of kernels that lfdo_env compiles without a Python wrapper (``jit(wrapper=False)``:
only other kernels call them, which saves compile time): the tests reach them through
these compiled one-line functions."""

import numba

from lfdo_env.core import kernel as kn


@numba.njit
def rhs(y, sv, order, n, d, idx, w, b, tau, cfg, offset, dy, u, ur):
    kn.rhs(y, sv, order, n, d, idx, w, b, tau, cfg, offset, dy, u, ur)


@numba.njit
def active_set_solve(uh, dd, u0n, n, idx, w, b, h, x, r, mat, vec, active, sigma):
    return kn._active_set_solve(uh, dd, u0n, n, idx, w, b, h, x, r, mat, vec, active, sigma)


@numba.njit
def implicit_u0_step(y0, y1, u0_now, sv_next, n, dim, idx, w, b, tau, h, mat, cur, r_plus, vec,
                     uh, dd, sigma, active, force_fallback):
    kn._implicit_u0_step(y0, y1, u0_now, sv_next, n, dim, idx, w, b, tau, h, mat, cur, r_plus,
                         vec, uh, dd, sigma, active, force_fallback)
