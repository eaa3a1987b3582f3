"""The closed-loop leader-follower system, written once, compiled with numba.

Everything that moves in lfdo_env goes through :func:`advance`: plant, reference
controller (or a baseline variant), the followers' observers and the integrator. It is
batched over environments; a single environment is a batch of one, so "batched equals
looped" holds by construction (and is still tested).

Packed state ``y`` of one environment (``S = 2*D + 8*N*D`` floats, all axes of one
quantity contiguous)::

    x0 (D)  v0 (D)                      leader position / velocity (v0 unused in 1st order)
    x  (N,D) v (N,D)                    follower positions / velocities
    uh (N,D)                            u0 observer estimates  \\hat u_{0,i}   (u0-estimation-first-a)
    d  (N,D)                            adaptive gains d_i                   (adaptive-gain)
    zv0 (N,D)                           internal state z_{v0,i}              (v0-estimation), 2nd order
    zf0 (N,D)                           internal state z_{f0,i}  (f0-estimation-first / -2nd-order)
    zv (N,D)                            internal state z_{v,i}               (vi-estimation), 2nd order
    zf (N,D)                            internal state z_{f,i}   (fi-estimation-first / -2nd-order)

Labels in comments refer to the equation labels of the paper's .tex source.

Signal channels (per environment, ``C = (2 + N) * D``): ``u0`` axes, ``f0`` axes, then
``f_i`` axes follower by follower. Each channel is the parametric signal

    s(t) = c + r t + sum_m A_m sin(w_m t + phi_m) + sum_p h_p [t >= t_p]

packed as ``sig[c] = [c, r, A_1, w_1, phi_1, ..., A_M, w_M, phi_M, t_1, h_1, ..., t_P, h_P]``
plus, for user callables, tabulated samples ``extra`` on the half-sub-step grid.

The batch's arrays and batch-wide scalars travel as one bundle, :class:`Sys` (a
``typing.NamedTuple``; numba compiles it as a tuple with attribute access), built by
:class:`lfdo_env.core.system.Batch` and rebuilt only when it reallocates an array. With
``E`` environments, ``S`` state floats, ``K`` neighbour slots, ``C`` channels, ``W``
floats per channel and ``G = 2 n_obs n_sub + 1`` extra-grid points:

    y (E, S)            packed states (see above), advanced in place
    step_idx (E,) int   control steps taken (time = step_idx * dt), incremented
    nbr_idx (E, N, K)   int neighbour indices, zero-weight padded
    nbr_w (E, N, K)     neighbour weights a_ij (0.0 ends a row)
    b (E, N)            leader links b_i
    tau (E, N)          adaptive-gain rates tau_i
    cfg (E, N_CFG)      per-environment config (CFG_* entries)
    offset (E, N, D)    input added to alpha * u_ref, held over the step
    sig (E, C, W)       parametric signal coefficients
    extra (E, G, C)     tabulated callable-signal samples (zeros when unused)
    out (E, N_OUT, N, D)  outputs at the end of the step (OUT_* rows)
    work (E, work_size(N, D))  scratch
    gain (E, N)         actuator gains g_i (the plant receives g_i u_i; 1.0 when off)
    noise_seed (E,) uint64  seed of the counter-based noise / loss generator
    nz (E, N, N_NZ, D)  measurement noise of the current control step (NZ_* channels)
    msg (E, R, N, 3, D) ring buffer of sent estimates (uh, f0h, v0h) by step mod R
    rx (E, N, K, 3, D)  the estimates each follower last received from each neighbour slot
    dt float, n_sub int, n_obs int, integrator int, order int, n int, dim int,
    n_sin int, n_step int, has_extra bool   same for the whole batch

Numba specialises on the fields' types, not their values: changing a scalar does not
recompile. **To add an axis: add a field here, fill it in Batch, read it in the kernel.**

Robustness axes (noise, delay / packet loss, input gains, the adaptive-gain remedy;
docs/model.md): an environment with any axis on has ``cfg[e, CFG_AXES] = 1`` and is
advanced by :func:`_advance_one_ax` (with :func:`rhs_ax`, :func:`_implicit_u0_step_ax`);
every other one by the paper's :func:`_advance_one`, whose code has no axis in it. A batch
without any axis on runs (and compiles) only the latter (:func:`advance`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import prange

from ._jit import jit

# Integrator ids (see lfdo_env.core.scenario.INTEGRATORS for the public names).
SEMI_IMPLICIT = 0
EULER = 1
RK4 = 2

# Controller ids.
CTRL_REFERENCE = 0
CTRL_CONSENSUS = 1

# Rows of the per-step output block ``out[e, row]`` (each (N, D)).
OUT_U = 0  # applied input u_i at the end of the step
OUT_UREF = 1  # reference (paper) input at the end of the step
OUT_U0 = 2  # \hat u_{0,i}
OUT_F0 = 3  # \hat f_{0,i}
OUT_F = 4  # \hat f_i
OUT_GAIN = 5  # d_i
OUT_V0 = 6  # \hat v_{0,i} (2nd order; zeros in 1st order)
OUT_V = 7  # \hat v_i (2nd order; zeros in 1st order)
N_OUT = 8

# Entries of the per-environment config vector ``cfg`` (float64).
CFG_K, CFG_L, CFG_USE_U0, CFG_USE_F0, CFG_USE_F, CFG_CTRL, CFG_ALPHA = range(7)
# Robustness axes (issue 8; all 0.0 = off): noise standard deviations of the three
# measurement channels, delay in whole control steps, packet-loss probability, and the
# adaptive gain's remedy (dead zone delta, leak sigma).
CFG_NOISE_X, CFG_NOISE_REL, CFG_NOISE_U0, CFG_DELAY, CFG_LOSS, CFG_DEAD, CFG_LEAK = range(7, 14)
CFG_AXES = 14  # 1.0 when any axis is on (input gain included): the environment runs the
# axes kernel (_advance_one_ax); 0.0 runs the paper's kernel (_advance_one) unchanged
N_CFG = 15

# Channels of the per-step noise block ``nz[e, i, :, a]`` (sample-and-hold over a step).
NZ_X = 0  # own position x_i
NZ_X0 = 1  # leader position x_0 (used where b_i > 0)
NZ_RELN = 2  # sum_j a_ij n_ij: the noise of the measured x_i - x_j, weighted as in e_i
NZ_REL0 = 3  # noise of the measured x_i - x_0 (used where b_i > 0)
NZ_U0 = 4  # noise of the heard u_0 (used where b_i > 0)
N_NZ = 5
N_MSG = 3  # a message: \hat u_{0,j}, \hat f_{0,j}, \hat v_{0,j} (per axis)


def state_size(n: int, dim: int) -> int:
    return 2 * dim + 8 * n * dim


def work_size(n: int, dim: int) -> int:
    """Scratch floats one environment needs in :func:`advance`."""
    return 7 * state_size(n, dim) + 5 * (2 + n) * dim + 2 * n * dim + n * n + 8 * n


def block_slices(n: int, dim: int) -> dict:
    """Name -> slice of the packed state (see module docstring)."""
    nd = n * dim
    names = ["x", "v", "uh", "d", "zv0", "zf0", "zv", "zf"]
    out = {"x0": slice(0, dim), "v0": slice(dim, 2 * dim)}
    for b, name in enumerate(names):
        out[name] = slice(2 * dim + b * nd, 2 * dim + (b + 1) * nd)
    return out


class Sys(NamedTuple):
    """Everything :func:`advance` and :func:`observe` read: the batch's arrays and its
    batch-wide scalars (field by field in the module docstring). To add an axis: add a
    field here, fill it in Batch, read it in the kernel."""

    y: np.ndarray  # (E, S)
    step_idx: np.ndarray  # (E,) int64
    nbr_idx: np.ndarray  # (E, N, K) int64
    nbr_w: np.ndarray  # (E, N, K)
    b: np.ndarray  # (E, N)
    tau: np.ndarray  # (E, N)
    cfg: np.ndarray  # (E, N_CFG)
    offset: np.ndarray  # (E, N, D)
    sig: np.ndarray  # (E, C, W)
    extra: np.ndarray  # (E, 2 n_obs n_sub + 1, C)
    out: np.ndarray  # (E, N_OUT, N, D)
    work: np.ndarray  # (E, work_size(N, D))
    gain: np.ndarray  # (E, N)
    noise_seed: np.ndarray  # (E,) uint64
    nz: np.ndarray  # (E, N, N_NZ, D)
    msg: np.ndarray  # (E, R, N, N_MSG, D)
    rx: np.ndarray  # (E, N, K, N_MSG, D)
    dt: float
    n_sub: int
    n_obs: int
    integrator: int
    order: int
    n: int
    dim: int
    n_sin: int
    n_step: int
    has_extra: bool


@jit(inline="always")
def _sgn(v):
    # sgn(0) = 0, the project's convention (docs/model.md).
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return 0.0


# -- counter-based random numbers (measurement noise, packet loss) -------------------------
# A stateless generator: every random number is a hash of (seed, step, follower, channel,
# index, axis), so a run is deterministic whatever the batch size, the environments' order
# or the threads, and nothing has to be stored or advanced (splitmix64's finaliser).
_G = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_TWO_M53 = 1.0 / 9007199254740992.0  # 2**-53

CH_LOSS = 5  # channel id of the packet-loss draws (noise channels are NZ_* / 0..4)


@jit(inline="always")
def _mix(z):
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@jit()
def rand_bits(seed, step, i, ch, j, a):
    """64 random bits, a function of its (non-negative integer) arguments only."""
    z = _mix(seed + _G)
    z = _mix(z ^ (np.uint64(step) + _G))
    z = _mix(z ^ (np.uint64(i) + _G))
    z = _mix(z ^ (np.uint64(ch) + _G))
    z = _mix(z ^ (np.uint64(j) + _G))
    return _mix(z ^ (np.uint64(a) + _G))


@jit()
def rand_uniform(seed, step, i, ch, j, a):
    """A uniform number in [0, 1) (53 bits)."""
    return np.float64(rand_bits(seed, step, i, ch, j, a) >> _S11) * _TWO_M53


@jit()
def rand_normal(seed, step, i, ch, j, a):
    """A standard normal number (Box-Muller on two uniforms, u1 in (0, 1])."""
    h1 = rand_bits(seed, step, i, ch, j, a)
    h2 = _mix(h1 ^ _G)
    u1 = (np.float64(h1 >> _S11) + 1.0) * _TWO_M53
    u2 = np.float64(h2 >> _S11) * _TWO_M53
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)


@jit(wrapper=False)
def fill_noise(seed, step, n, dim, nbr_idx, nbr_w, cfg, nz):
    """The measurement noise of control step ``step`` of one environment into ``nz``
    (N, N_NZ, D): n_k, drawn once per step, follower, channel (and neighbour, for the
    relative positions: each follower measures each neighbour separately) and axis, and
    held over the step (sample-and-hold at the control rate). Standard deviations:
    ``cfg[CFG_NOISE_X]`` own / leader position, ``CFG_NOISE_REL`` relative positions,
    ``CFG_NOISE_U0`` the heard leader input."""
    sx = cfg[CFG_NOISE_X]
    sr = cfg[CFG_NOISE_REL]
    su = cfg[CFG_NOISE_U0]
    K = nbr_idx.shape[1]
    for i in range(n):
        for a in range(dim):
            nz[i, NZ_X, a] = sx * rand_normal(seed, step, i, NZ_X, 0, a) if sx > 0.0 else 0.0
            nz[i, NZ_X0, a] = sx * rand_normal(seed, step, i, NZ_X0, 0, a) if sx > 0.0 else 0.0
            reln = 0.0
            rel0 = 0.0
            if sr > 0.0:
                for q in range(K):
                    w = nbr_w[i, q]
                    if w == 0.0:
                        break
                    reln += w * sr * rand_normal(seed, step, i, NZ_RELN, nbr_idx[i, q], a)
                rel0 = sr * rand_normal(seed, step, i, NZ_REL0, 0, a)
            nz[i, NZ_RELN, a] = reln
            nz[i, NZ_REL0, a] = rel0
            nz[i, NZ_U0, a] = su * rand_normal(seed, step, i, NZ_U0, 0, a) if su > 0.0 else 0.0


@jit(inline="always")
def noisy_cfg(cfg):
    return cfg[CFG_NOISE_X] > 0.0 or cfg[CFG_NOISE_REL] > 0.0 or cfg[CFG_NOISE_U0] > 0.0


@jit(inline="always")
def comm_cfg(cfg):
    """Sampled (delayed / lossy) communication instead of the continuous one."""
    return cfg[CFG_DELAY] > 0.0 or cfg[CFG_LOSS] > 0.0


@jit(wrapper=False)
def exchange(y, k, order, n, dim, nbr_idx, nbr_w, b, cfg, nz, noisy, seed, msg, rx):
    """Communication at the boundary t_k of control step ``k`` of one environment.

    Every follower j sends its shared estimates (uh_j, hat f_{0,j}, hat v_{0,j}, as it
    computes them from its own, possibly noisy, measurement of x_0) into the ring slot
    ``k mod R`` of ``msg``; every follower i then receives, from each neighbour slot q,
    the message that neighbour sent at step ``k - delay`` (``delay`` in whole control
    steps), unless that message is lost (probability ``cfg[CFG_LOSS]``, drawn per
    directed edge and sending step). ``rx`` keeps the last value received (zeros, the
    initial estimates, before anything arrives); the kernel uses it over step k.
    """
    D = dim
    nd = n * D
    ou = 2 * D + 2 * nd
    ozv0 = ou + 2 * nd
    ozf0 = ozv0 + nd
    R = msg.shape[0]
    slot = k % R
    for j in range(n):
        for a in range(D):
            p = j * D + a
            x0j = y[a] + nz[j, NZ_X0, a] if noisy else y[a]
            msg[slot, j, 0, a] = y[ou + p]
            if order == 1:
                msg[slot, j, 1, a] = y[ozf0 + p] + b[j] * x0j
                msg[slot, j, 2, a] = 0.0
            else:
                v0h = y[ozv0 + p] + b[j] * x0j
                msg[slot, j, 1, a] = y[ozf0 + p] + v0h
                msg[slot, j, 2, a] = v0h
    m = k - int(cfg[CFG_DELAY])
    if m < 0:
        return
    src = m % R
    loss = cfg[CFG_LOSS]
    K = nbr_idx.shape[1]
    for i in range(n):
        for q in range(K):
            if nbr_w[i, q] == 0.0:
                break
            j = nbr_idx[i, q]
            if loss > 0.0 and rand_uniform(seed, m, i, CH_LOSS, j, 0) < loss:
                continue
            for c in range(N_MSG):
                for a in range(D):
                    rx[i, q, c, a] = msg[src, j, c, a]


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


@jit(wrapper=False)
def rhs(y, sv, order, n, dim, nbr_idx, nbr_w, b, tau, cfg, offset, dy, u, uref):
    """Time derivative of the packed state of one environment.

    ``sv`` holds the signal values at the current time (u0, f0, f channels). Writes the
    derivative into ``dy``, the applied input into ``u`` and the reference input into
    ``uref`` (both (N, D)). Follower i reads only: its own rows, the rows of its
    neighbours ``nbr_idx[i]`` (positions and *shared estimates*), and x0, u0 when
    ``b[i] > 0``. The true f, f0 and v0 enter only the plant rows.
    """
    D = dim
    nd = n * D
    ox = 2 * D
    ov = ox + nd
    ou = ov + nd
    od = ou + nd
    ozv0 = od + nd
    ozf0 = ozv0 + nd
    ozv = ozf0 + nd
    ozf = ozv + nd
    k = cfg[CFG_K]
    l = cfg[CFG_L]
    g_u = cfg[CFG_USE_U0]
    g_f0 = cfg[CFG_USE_F0]
    g_f = cfg[CFG_USE_F]
    consensus = cfg[CFG_CTRL] == CTRL_CONSENSUS
    alpha = cfg[CFG_ALPHA]
    K = nbr_idx.shape[1]

    for a in range(D):
        u0 = sv[a]
        f0 = sv[D + a]
        x0 = y[a]
        # Leader (follower-dynamics-first / leader-follower-dynamics-second, i = 0).
        if order == 1:
            dy[a] = u0 + f0
            dy[D + a] = 0.0
        else:
            dy[a] = y[D + a]
            dy[D + a] = u0 + f0
        for i in range(n):
            p = i * D + a
            bi = b[i]
            xi = y[ox + p]
            uhi = y[ou + p]
            # Relative-position term sum_j a_ij (x_i - x_j) + b_i (x_i - x_0).
            ex = bi * (xi - x0)
            # r_i = sum_j a_ij (uh_i - uh_j) + b_i (uh_i - u0)   (u0-estimation-first-a)
            r = bi * (uhi - u0)
            if order == 1:
                # \hat f_{0,i} = z_{f0,i} + b_i x_0                  (f0-estimation-first)
                f0h_i = y[ozf0 + p] + bi * x0
                cons_f0 = 0.0
                for q in range(K):
                    w = nbr_w[i, q]
                    if w == 0.0:
                        break
                    jp = nbr_idx[i, q] * D + a
                    ex += w * (xi - y[ox + jp])
                    r += w * (uhi - y[ou + jp])
                    cons_f0 += w * (f0h_i - (y[ozf0 + jp] + b[nbr_idx[i, q]] * x0))
                # \hat f_i = z_{f,i} + l x_i                         (fi-estimation-first)
                fh_i = y[ozf + p] + l * xi
                if consensus:
                    ur = -k * ex
                else:
                    # (controller-first)
                    ur = -k * ex + g_u * uhi + g_f0 * f0h_i - g_f * fh_i
                ui = alpha * ur + offset[i, a]
                dy[ox + p] = ui + sv[2 * D + p]
                dy[ov + p] = 0.0
                # (f0-estimation-first)
                dy[ozf0 + p] = -bi * y[ozf0 + p] - bi * bi * x0 - cons_f0 - bi * u0
                # (fi-estimation-first), as its error dynamics (fi_estimation_error_dynamics)
                # require: z' = -l z - l^2 x - l u. The printed equation has "+ u_i"; with it
                # the error obeys e_f' = -l e_f + (1 + l) u_i - f_i' instead. See docs/paper-notes.
                dy[ozf + p] = -l * y[ozf + p] - l * l * xi - l * ui
                dy[ozv0 + p] = 0.0
                dy[ozv + p] = 0.0
            else:
                vi = y[ov + p]
                # \hat v_{0,i} = z_{v0,i} + b_i x_0                  (v0-estimation)
                v0h_i = y[ozv0 + p] + bi * x0
                # \hat f_{0,i} = z_{f0,i} + \hat v_{0,i}             (f0-estimation-2nd-order)
                f0h_i = y[ozf0 + p] + v0h_i
                cons_v0 = 0.0
                rel_v = bi * (vi - y[D + a])
                for q in range(K):
                    w = nbr_w[i, q]
                    if w == 0.0:
                        break
                    j = nbr_idx[i, q]
                    jp = j * D + a
                    ex += w * (xi - y[ox + jp])
                    r += w * (uhi - y[ou + jp])
                    cons_v0 += w * (v0h_i - (y[ozv0 + jp] + b[j] * x0))
                    rel_v += w * (vi - y[ov + jp])
                # \hat v_i = z_{v,i} + l x_i                          (vi-estimation)
                vh_i = y[ozv + p] + l * xi
                # \hat f_i = z_{f,i} + \hat v_i                        (fi-estimation-2nd-order)
                fh_i = y[ozf + p] + vh_i
                uh_used = g_u * uhi
                f0_used = g_f0 * f0h_i
                f_used = g_f * fh_i
                if consensus:
                    # Classical second-order leader-following consensus (no observers). It
                    # needs relative velocities, which the paper's agents cannot measure:
                    # this baseline is privileged, documented as such.
                    ur = -k * ex - rel_v
                else:
                    # (controller-second)
                    ur = -k * ex - (vh_i - v0h_i) + uh_used + f0_used - f_used
                ui = alpha * ur + offset[i, a]
                dy[ox + p] = vi
                dy[ov + p] = ui + sv[2 * D + p]
                # (v0-estimation)
                dy[ozv0 + p] = -bi * y[ozv0 + p] - bi * bi * x0 - cons_v0 + f0_used + uh_used
                # (f0-estimation-2nd-order)
                dy[ozf0 + p] = -y[ozf0 + p] - v0h_i - uh_used
                # (vi-estimation)
                dy[ozv + p] = -l * y[ozv + p] - l * l * xi + f_used + ui
                # (fi-estimation-2nd-order)
                dy[ozf + p] = -y[ozf + p] - vh_i - ui
            u[i, a] = ui
            uref[i, a] = ur
            # (u0-estimation-first-a), (adaptive-gain); the semi-implicit integrator
            # overwrites these two rows with its set-valued step.
            di = y[od + p]
            dy[ou + p] = -r - di * _sgn(r)
            dy[od + p] = tau[i] * abs(r)


@jit(wrapper=False)
def rhs_ax(y, sv, order, n, dim, nbr_idx, nbr_w, b, tau, cfg, offset, dy, u, uref, gain, nz,
           rx, noisy, comm):
    """Time derivative of the packed state of one environment.

    ``sv`` holds the signal values at the current time (u0, f0, f channels). Writes the
    derivative into ``dy``, the applied input into ``u`` and the reference input into
    ``uref`` (both (N, D)). Follower i reads only: its own rows, the rows of its
    neighbours ``nbr_idx[i]`` (positions and *shared estimates*), and x0, u0 when
    ``b[i] > 0``. The true f, f0 and v0 enter only the plant rows.

    Robustness axes (each exact no-op when off, so the axes-off system is bitwise the
    paper's): the plant receives ``gain[i] * u_i`` (observers and controller use the
    commanded u_i); with ``noisy`` every measurement follower i uses is the true value
    plus its sample ``nz[i]`` of this step (own x_i, x_0, the relative positions in e_i,
    the heard u_0; a neighbour's shared estimate carries the neighbour's own noise); with
    ``comm`` the neighbours' shared estimates are the held received values ``rx[i, q]``
    instead of their current ones (relative positions are measured: never delayed).
    ``cfg[CFG_DEAD]``, ``cfg[CFG_LEAK]``: the adaptive gain's dead zone / leak.
    """
    D = dim
    nd = n * D
    ox = 2 * D
    ov = ox + nd
    ou = ov + nd
    od = ou + nd
    ozv0 = od + nd
    ozf0 = ozv0 + nd
    ozv = ozf0 + nd
    ozf = ozv + nd
    k = cfg[CFG_K]
    l = cfg[CFG_L]
    g_u = cfg[CFG_USE_U0]
    g_f0 = cfg[CFG_USE_F0]
    g_f = cfg[CFG_USE_F]
    consensus = cfg[CFG_CTRL] == CTRL_CONSENSUS
    alpha = cfg[CFG_ALPHA]
    dead = cfg[CFG_DEAD]
    leak = cfg[CFG_LEAK]
    remedy = dead > 0.0 or leak > 0.0
    K = nbr_idx.shape[1]

    for a in range(D):
        u0 = sv[a]
        f0 = sv[D + a]
        x0 = y[a]
        # Leader (follower-dynamics-first / leader-follower-dynamics-second, i = 0).
        if order == 1:
            dy[a] = u0 + f0
            dy[D + a] = 0.0
        else:
            dy[a] = y[D + a]
            dy[D + a] = u0 + f0
        for i in range(n):
            p = i * D + a
            bi = b[i]
            xi = y[ox + p]
            uhi = y[ou + p]
            # What follower i measures (true values when noise is off).
            xi_m = xi
            x0_m = x0
            u0_m = u0
            if noisy:
                xi_m = xi + nz[i, NZ_X, a]
                x0_m = x0 + nz[i, NZ_X0, a]
                u0_m = u0 + nz[i, NZ_U0, a]
            # Relative-position term sum_j a_ij (x_i - x_j) + b_i (x_i - x_0), measured.
            ex = bi * (xi - x0)
            if noisy:
                ex += bi * nz[i, NZ_REL0, a] + nz[i, NZ_RELN, a]
            # r_i = sum_j a_ij (uh_i - uh_j) + b_i (uh_i - u0)   (u0-estimation-first-a)
            r = bi * (uhi - u0_m)
            if order == 1:
                # \hat f_{0,i} = z_{f0,i} + b_i x_0                  (f0-estimation-first)
                f0h_i = y[ozf0 + p] + bi * x0_m
                cons_f0 = 0.0
                for q in range(K):
                    w = nbr_w[i, q]
                    if w == 0.0:
                        break
                    j = nbr_idx[i, q]
                    jp = j * D + a
                    ex += w * (xi - y[ox + jp])
                    if comm:  # the held received \hat u_{0,j}, \hat f_{0,j}
                        r += w * (uhi - rx[i, q, 0, a])
                        cons_f0 += w * (f0h_i - rx[i, q, 1, a])
                    else:
                        r += w * (uhi - y[ou + jp])
                        x0_j = x0 + nz[j, NZ_X0, a] if noisy else x0
                        cons_f0 += w * (f0h_i - (y[ozf0 + jp] + b[j] * x0_j))
                # \hat f_i = z_{f,i} + l x_i                         (fi-estimation-first)
                fh_i = y[ozf + p] + l * xi_m
                if consensus:
                    ur = -k * ex
                else:
                    # (controller-first)
                    ur = -k * ex + g_u * uhi + g_f0 * f0h_i - g_f * fh_i
                ui = alpha * ur + offset[i, a]
                dy[ox + p] = gain[i] * ui + sv[2 * D + p]
                dy[ov + p] = 0.0
                # (f0-estimation-first)
                dy[ozf0 + p] = -bi * y[ozf0 + p] - bi * bi * x0_m - cons_f0 - bi * u0_m
                # (fi-estimation-first), as its error dynamics (fi_estimation_error_dynamics)
                # require: z' = -l z - l^2 x - l u. The printed equation has "+ u_i"; with it
                # the error obeys e_f' = -l e_f + (1 + l) u_i - f_i' instead. See docs/paper-notes.
                # u_i is the commanded input: the observer does not know the gain g_i.
                dy[ozf + p] = -l * y[ozf + p] - l * l * xi_m - l * ui
                dy[ozv0 + p] = 0.0
                dy[ozv + p] = 0.0
            else:
                vi = y[ov + p]
                # \hat v_{0,i} = z_{v0,i} + b_i x_0                  (v0-estimation)
                v0h_i = y[ozv0 + p] + bi * x0_m
                # \hat f_{0,i} = z_{f0,i} + \hat v_{0,i}             (f0-estimation-2nd-order)
                f0h_i = y[ozf0 + p] + v0h_i
                cons_v0 = 0.0
                # relative velocities: only the privileged consensus baseline reads them
                # (not a measurement of the paper's agents; noise-free)
                rel_v = bi * (vi - y[D + a])
                for q in range(K):
                    w = nbr_w[i, q]
                    if w == 0.0:
                        break
                    j = nbr_idx[i, q]
                    jp = j * D + a
                    ex += w * (xi - y[ox + jp])
                    if comm:  # the held received \hat u_{0,j}, \hat v_{0,j}
                        r += w * (uhi - rx[i, q, 0, a])
                        cons_v0 += w * (v0h_i - rx[i, q, 2, a])
                    else:
                        r += w * (uhi - y[ou + jp])
                        x0_j = x0 + nz[j, NZ_X0, a] if noisy else x0
                        cons_v0 += w * (v0h_i - (y[ozv0 + jp] + b[j] * x0_j))
                    rel_v += w * (vi - y[ov + jp])
                # \hat v_i = z_{v,i} + l x_i                          (vi-estimation)
                vh_i = y[ozv + p] + l * xi_m
                # \hat f_i = z_{f,i} + \hat v_i                        (fi-estimation-2nd-order)
                fh_i = y[ozf + p] + vh_i
                uh_used = g_u * uhi
                f0_used = g_f0 * f0h_i
                f_used = g_f * fh_i
                if consensus:
                    # Classical second-order leader-following consensus (no observers). It
                    # needs relative velocities, which the paper's agents cannot measure:
                    # this baseline is privileged, documented as such.
                    ur = -k * ex - rel_v
                else:
                    # (controller-second)
                    ur = -k * ex - (vh_i - v0h_i) + uh_used + f0_used - f_used
                ui = alpha * ur + offset[i, a]
                dy[ox + p] = vi
                dy[ov + p] = gain[i] * ui + sv[2 * D + p]
                # (v0-estimation)
                dy[ozv0 + p] = -bi * y[ozv0 + p] - bi * bi * x0_m - cons_v0 + f0_used + uh_used
                # (f0-estimation-2nd-order)
                dy[ozf0 + p] = -y[ozf0 + p] - v0h_i - uh_used
                # (vi-estimation); u_i commanded (the gain g_i is unknown to the observer)
                dy[ozv + p] = -l * y[ozv + p] - l * l * xi_m + f_used + ui
                # (fi-estimation-2nd-order)
                dy[ozf + p] = -y[ozf + p] - vh_i - ui
            u[i, a] = ui
            uref[i, a] = ur
            # (u0-estimation-first-a), (adaptive-gain); the semi-implicit integrator
            # overwrites these two rows with its set-valued step.
            di = y[od + p]
            dy[ou + p] = -r - di * _sgn(r)
            if remedy:
                # d' = tau_i (max(|r_i| - delta, 0) - sigma d_i): dead zone delta and leak
                # (sigma-modification) sigma, the option against noise (docs/model.md)
                dy[od + p] = tau[i] * (max(abs(r) - dead, 0.0) - leak * di)
            else:
                dy[od + p] = tau[i] * abs(r)


@jit(wrapper=False)
def _active_set_solve_u(uh, dd, u0v, n, nbr_idx, nbr_w, b, h, x, r_plus, mat, vec, active, sigma):
    """Exact solution of one axis's implicit u0-observer step by an active-set method.
    ``u0v`` (N,): the leader input each follower hears at the step's end (one value for
    all without noise).

    Unknowns ``x = uh^+`` (N,). Sliding followers (``active``) satisfy ``r_i^+ = 0``:
    ``s_i x_i - sum_j a_ij x_j = b_i u0``; the others, with ``sigma_i = sign(r_i^+)``:
    ``(1 + h s_i) x_i - h sum_j a_ij x_j = uh_i + h b_i u0 - h d_i sigma_i``. The guess
    starts from the soft-threshold test at the warm start and is corrected until
    consistent: a sliding follower needs ``|uh_i - x_i| <= h d_i`` (its Filippov sign in
    [-1, 1]), a non-sliding one ``sigma_i r_i^+ > 0``. ``active`` holds 1.0 for sliding. Each guess is one N x N solve of an
    irreducibly diagonally dominant system (no pivoting needed). Returns False when no
    consistent guess is found within ``2 N + 2`` solves (the caller then iterates).
    """
    K = nbr_idx.shape[1]
    # Fast path: if every follower can slide, x = u0 1 solves H x = b u0 (H 1 = b). It
    # needs one u0 for all: with noisy u0 each linked follower hears its own u0 + n_i
    # (u0v[i]; the caller puts the plain u0 where b_i = 0, whose u0 is never read) and
    # all-sliding means H x = diag(b) u0v, whose solution is not constant in general.
    every = True
    for i in range(n):
        if u0v[i] != u0v[0] or abs(uh[i] - u0v[i]) > h * dd[i]:
            every = False
            break
    if every:
        for i in range(n):
            x[i] = u0v[i]
            r_plus[i] = 0.0
        return True
    for i in range(n):  # warm start guess: shifted estimates, soft-threshold test
        s = b[i]
        c = b[i] * u0v[i]
        for q in range(K):
            w = nbr_w[i, q]
            if w == 0.0:
                break
            s += w
            c += w * x[nbr_idx[i, q]]
        r = s * uh[i] - c
        active[i] = 1.0 if abs(r) <= s * h * dd[i] else 0.0
        sigma[i] = 1.0 if r > 0.0 else -1.0
    for it in range(2 * n + 2):
        for i in range(n):
            for j in range(n):
                mat[i, j] = 0.0
            s = b[i]
            for q in range(K):
                w = nbr_w[i, q]
                if w == 0.0:
                    break
                s += w
            if active[i] != 0.0:
                mat[i, i] = s
                vec[i] = b[i] * u0v[i]
                for q in range(K):
                    w = nbr_w[i, q]
                    if w == 0.0:
                        break
                    mat[i, nbr_idx[i, q]] -= w
            else:
                mat[i, i] = 1.0 + h * s
                vec[i] = uh[i] + h * b[i] * u0v[i] - h * dd[i] * sigma[i]
                for q in range(K):
                    w = nbr_w[i, q]
                    if w == 0.0:
                        break
                    mat[i, nbr_idx[i, q]] -= h * w
        for k in range(n):  # Gaussian elimination (diagonally dominant: no pivoting)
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
        ok = True
        for i in range(n):
            s = b[i]
            c = b[i] * u0v[i]
            for q in range(K):
                w = nbr_w[i, q]
                if w == 0.0:
                    break
                s += w
                c += w * x[nbr_idx[i, q]]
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
        if ok:
            return True
    return False


@jit(wrapper=False)
def _active_set_solve(uh, dd, u0n, n, nbr_idx, nbr_w, b, h, x, r_plus, mat, vec, active, sigma):
    """Exact solution of one axis's implicit u0-observer step by an active-set method.

    Unknowns ``x = uh^+`` (N,). Sliding followers (``active``) satisfy ``r_i^+ = 0``:
    ``s_i x_i - sum_j a_ij x_j = b_i u0``; the others, with ``sigma_i = sign(r_i^+)``:
    ``(1 + h s_i) x_i - h sum_j a_ij x_j = uh_i + h b_i u0 - h d_i sigma_i``. The guess
    starts from the soft-threshold test at the warm start and is corrected until
    consistent: a sliding follower needs ``|uh_i - x_i| <= h d_i`` (its Filippov sign in
    [-1, 1]), a non-sliding one ``sigma_i r_i^+ > 0``. ``active`` holds 1.0 for sliding. Each guess is one N x N solve of an
    irreducibly diagonally dominant system (no pivoting needed). Returns False when no
    consistent guess is found within ``2 N + 2`` solves (the caller then iterates).
    """
    K = nbr_idx.shape[1]
    # Fast path: if every follower can slide, x = u0 1 solves H x = b u0 (H 1 = b).
    every = True
    for i in range(n):
        if abs(uh[i] - u0n) > h * dd[i]:
            every = False
            break
    if every:
        for i in range(n):
            x[i] = u0n
            r_plus[i] = 0.0
        return True
    for i in range(n):  # warm start guess: shifted estimates, soft-threshold test
        s = b[i]
        c = b[i] * u0n
        for q in range(K):
            w = nbr_w[i, q]
            if w == 0.0:
                break
            s += w
            c += w * x[nbr_idx[i, q]]
        r = s * uh[i] - c
        active[i] = 1.0 if abs(r) <= s * h * dd[i] else 0.0
        sigma[i] = 1.0 if r > 0.0 else -1.0
    for it in range(2 * n + 2):
        for i in range(n):
            for j in range(n):
                mat[i, j] = 0.0
            s = b[i]
            for q in range(K):
                w = nbr_w[i, q]
                if w == 0.0:
                    break
                s += w
            if active[i] != 0.0:
                mat[i, i] = s
                vec[i] = b[i] * u0n
                for q in range(K):
                    w = nbr_w[i, q]
                    if w == 0.0:
                        break
                    mat[i, nbr_idx[i, q]] -= w
            else:
                mat[i, i] = 1.0 + h * s
                vec[i] = uh[i] + h * b[i] * u0n - h * dd[i] * sigma[i]
                for q in range(K):
                    w = nbr_w[i, q]
                    if w == 0.0:
                        break
                    mat[i, nbr_idx[i, q]] -= h * w
        for k in range(n):  # Gaussian elimination (diagonally dominant: no pivoting)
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
        ok = True
        for i in range(n):
            s = b[i]
            c = b[i] * u0n
            for q in range(K):
                w = nbr_w[i, q]
                if w == 0.0:
                    break
                s += w
                c += w * x[nbr_idx[i, q]]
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
        if ok:
            return True
    return False


@jit(wrapper=False)
def _implicit_u0_step(y0, y1, u0_now, sv_next, n, dim, nbr_idx, nbr_w, b, tau, h, mat, cur,
                      r_plus, vec, uh, dd, sigma, active, force_fallback):
    """Backward-Euler step of the u0 observer with the set-valued sign (Filippov).

    Solves, for all followers at once, the implicit inclusion of
    (u0-estimation-first-a)-(adaptive-gain) over one sub-step h:

        uh_i^+ = uh_i + h (-r_i^+ - d_i Sgn(r_i^+)),
        r_i^+  = sum_j a_ij (uh_i^+ - uh_j^+) + b_i (uh_i^+ - u0(t+h)),
        d_i^+  = d_i + h tau_i |r_i^+|,

    exactly, by :func:`_active_set_solve` (the sliding set and the signs of the rest are
    found by a few linear solves). Should that fail (or with ``force_fallback``, which
    the tests use to exercise this path), Gauss-Seidel sweeps of each follower's
    closed-form soft-threshold solution
    r_i^+ = soft(s_i uh_i - c_i, s_i h d_i) / (1 + s_i h), c_i = sum_j a_ij uh_j^+ + b_i u0,
    iterate to round-off. Inside the sliding set r^+ = 0 exactly: the estimates then equal
    u0 (H e_u = 0) and d stops growing instead of feeding on chatter (docs/model.md,
    "Numerics of the signum term"). The step couples all followers (each one's implicit
    equation reads its neighbours' *new* estimates): a device of the discretisation, whose
    continuous-time limit is the paper's local observer. Writes the uh and d rows of
    ``y1``; ``y0`` is the state at t (``y1`` may be ``y0``: an axis's rows are all read
    before any of them is written). ``mat`` (N, N) and the (N,) arrays from ``cur`` on are
    scratch space.
    """
    D = dim
    nd = n * D
    ou = 2 * D + 2 * nd
    od = ou + nd
    K = nbr_idx.shape[1]
    for a in range(D):
        u0n = sv_next[a]
        # Warm start: shift every estimate by the leader input's change over the step,
        # which is the exact solution when every follower slides.
        du0 = u0n - u0_now[a]
        for i in range(n):
            uh[i] = y0[ou + i * D + a]
            dd[i] = y0[od + i * D + a]
            cur[i] = uh[i] + du0
        if force_fallback or not _active_set_solve(uh, dd, u0n, n, nbr_idx, nbr_w, b, h, cur,
                                                   r_plus, mat, vec, active, sigma):
            for i in range(n):
                cur[i] = uh[i] + du0
            for it in range(1000):
                delta = 0.0
                for i in range(n):  # Gauss-Seidel sweep: cur[j] already updated for j < i
                    s = b[i]
                    c = b[i] * u0n
                    for q in range(K):
                        w = nbr_w[i, q]
                        if w == 0.0:
                            break
                        s += w
                        c += w * cur[nbr_idx[i, q]]
                    r = s * uh[i] - c
                    mag = abs(r) - s * h * dd[i]
                    rp = 0.0
                    if mag > 0.0:
                        rp = (mag if r > 0.0 else -mag) / (1.0 + s * h)
                    v = (rp + c) / s
                    delta = max(delta, abs(v - cur[i]))
                    cur[i] = v
                    r_plus[i] = rp
                if delta <= 1e-14 * (1.0 + abs(u0n)):
                    break
        for i in range(n):
            p = i * D + a
            y1[ou + p] = cur[i]
            y1[od + p] = dd[i] + h * tau[i] * abs(r_plus[i])


@jit(wrapper=False)
def _implicit_u0_step_ax(y0, y1, u0_now, sv_next, n, dim, nbr_idx, nbr_w, b, tau, h, mat, cur,
                         r_plus, vec, uh, dd, sigma, active, force_fallback, u0v, nz, noisy,
                         rx, comm, dead, leak):
    """Backward-Euler step of the u0 observer with the set-valued sign (Filippov).

    Solves, for all followers at once, the implicit inclusion of
    (u0-estimation-first-a)-(adaptive-gain) over one sub-step h:

        uh_i^+ = uh_i + h (-r_i^+ - d_i Sgn(r_i^+)),
        r_i^+  = sum_j a_ij (uh_i^+ - uh_j^+) + b_i (uh_i^+ - u0(t+h)),
        d_i^+  = d_i + h tau_i |r_i^+|,

    exactly, by :func:`_active_set_solve` (the sliding set and the signs of the rest are
    found by a few linear solves). Should that fail (or with ``force_fallback``, which
    the tests use to exercise this path), Gauss-Seidel sweeps of each follower's
    closed-form soft-threshold solution
    r_i^+ = soft(s_i uh_i - c_i, s_i h d_i) / (1 + s_i h), c_i = sum_j a_ij uh_j^+ + b_i u0,
    iterate to round-off. Inside the sliding set r^+ = 0 exactly: the estimates then equal
    u0 (H e_u = 0) and d stops growing instead of feeding on chatter (docs/model.md,
    "Numerics of the signum term"). The step couples all followers (each one's implicit
    equation reads its neighbours' *new* estimates): a device of the discretisation, whose
    continuous-time limit is the paper's local observer. Writes the uh and d rows of
    ``y1``; ``y0`` is the state at t (``y1`` may be ``y0``: an axis's rows are all read
    before any of them is written). ``mat`` (N, N) and the (N,) arrays from ``cur`` on are
    scratch space.

    Robustness axes. With ``noisy`` follower i hears u0 + nz[i, NZ_U0] (held over the
    control step): the coupled solve takes the per-follower values ``u0v`` (scratch, (N,)),
    and its all-sliding fast path applies only when they agree. With ``comm`` follower i
    reads its neighbours' held *received* estimates ``rx[i, q, 0]``, constants over the
    step, so the step decouples: c_i = sum_j a_ij rx_ij + b_i u0_i is known and the
    inclusion s_i uh_i^+ - c_i = r_i^+, uh_i^+ = uh_i - h r_i^+ - h d_i Sgn(r_i^+) gives
    (multiply the second by s_i, subtract c_i) (1 + h s_i) r_i^+ + h s_i d_i Sgn(r_i^+) =
    s_i uh_i - c_i, whose exact solution is the soft threshold
    r_i^+ = soft(s_i uh_i - c_i, h s_i d_i) / (1 + h s_i), uh_i^+ = (r_i^+ + c_i) / s_i.
    The remedy (``dead`` delta, ``leak`` sigma; both 0 = the paper's law) updates
    d_i^+ = (d_i + h tau_i max(|r_i^+| - delta, 0)) / (1 + h tau_i sigma): the rhs's
    d' = tau_i (max(|r_i| - delta, 0) - sigma d_i), backward Euler (never negative).
    """
    D = dim
    nd = n * D
    ou = 2 * D + 2 * nd
    od = ou + nd
    K = nbr_idx.shape[1]
    remedy = dead > 0.0 or leak > 0.0
    for a in range(D):
        u0n = sv_next[a]
        for i in range(n):
            u0v[i] = u0n + nz[i, NZ_U0, a] if noisy and b[i] > 0.0 else u0n
        # Warm start: shift every estimate by the leader input's change over the step,
        # which is the exact solution when every follower slides.
        du0 = u0n - u0_now[a]
        for i in range(n):
            uh[i] = y0[ou + i * D + a]
            dd[i] = y0[od + i * D + a]
            cur[i] = uh[i] + du0
        if comm:
            # decoupled: each follower's exact soft-threshold solution (docstring)
            for i in range(n):
                s = b[i]
                c = b[i] * u0v[i]
                for q in range(K):
                    w = nbr_w[i, q]
                    if w == 0.0:
                        break
                    s += w
                    c += w * rx[i, q, 0, a]
                r = s * uh[i] - c
                mag = abs(r) - s * h * dd[i]
                rp = 0.0
                if mag > 0.0:
                    rp = (mag if r > 0.0 else -mag) / (1.0 + s * h)
                cur[i] = (rp + c) / s
                r_plus[i] = rp
        elif force_fallback or not _active_set_solve_u(uh, dd, u0v, n, nbr_idx, nbr_w, b, h,
                                                       cur, r_plus, mat, vec, active, sigma):
            for i in range(n):
                cur[i] = uh[i] + du0
            for it in range(1000):
                delta = 0.0
                for i in range(n):  # Gauss-Seidel sweep: cur[j] already updated for j < i
                    s = b[i]
                    c = b[i] * u0v[i]
                    for q in range(K):
                        w = nbr_w[i, q]
                        if w == 0.0:
                            break
                        s += w
                        c += w * cur[nbr_idx[i, q]]
                    r = s * uh[i] - c
                    mag = abs(r) - s * h * dd[i]
                    rp = 0.0
                    if mag > 0.0:
                        rp = (mag if r > 0.0 else -mag) / (1.0 + s * h)
                    v = (rp + c) / s
                    delta = max(delta, abs(v - cur[i]))
                    cur[i] = v
                    r_plus[i] = rp
                if delta <= 1e-14 * (1.0 + abs(u0n)):
                    break
        for i in range(n):
            p = i * D + a
            y1[ou + p] = cur[i]
            if remedy:
                y1[od + p] = ((dd[i] + h * tau[i] * max(abs(r_plus[i]) - dead, 0.0))
                              / (1.0 + h * tau[i] * leak))
            else:
                y1[od + p] = dd[i] + h * tau[i] * abs(r_plus[i])


@jit(wrapper=False)
def _rk4_stage_state(y, k, c, out, n, dim, y_u, hold_u0):
    """out = y + c * k; with ``hold_u0`` the u0-observer rows are copied from ``y_u``."""
    for s in range(y.shape[0]):
        out[s] = y[s] + c * k[s]
    if hold_u0:
        nd = n * dim
        ou = 2 * dim + 2 * nd
        for s in range(ou, ou + 2 * nd):
            out[s] = y_u[s]


@jit(wrapper=False)
def _advance_one(s_, e):
    """One control step of environment ``e`` of the bundle ``s_``; see :func:`advance`.

    ``SEMI_IMPLICIT`` (default) splits the closed loop along its structure: the u0
    observer (uh, d) is driven by u0 and the neighbours' uh only, so over each RK4
    sub-step h it is advanced first, by ``2 * n_obs`` set-valued backward-Euler steps
    of h / (2 n_obs) (:func:`_implicit_u0_step`); the rest (leader, plant, the smooth
    observers) then takes a classical RK4 step that reads uh at the stage times
    (start, middle, end) from that observer path. ``EULER`` and ``RK4`` treat the sign
    explicitly (they chatter; kept for comparison).

    ``extra`` holds the callable-signal samples on the grid ``t0 + q h / (2 n_obs)``.
    """
    dt, n_sub, n_obs, integrator = s_.dt, s_.n_sub, s_.n_obs, s_.integrator
    order, n, dim = s_.order, s_.n, s_.dim
    n_sin, n_step, has_extra = s_.n_sin, s_.n_step, s_.has_extra
    y = s_.y[e]
    t0 = s_.step_idx[e] * dt
    nbr_idx = s_.nbr_idx[e]
    nbr_w = s_.nbr_w[e]
    b = s_.b[e]
    tau = s_.tau[e]
    cfg = s_.cfg[e]
    offset = s_.offset[e]
    sig = s_.sig[e]
    extra = s_.extra[e]
    out = s_.out[e]
    work = s_.work[e]
    S = y.shape[0]
    C = sig.shape[0]
    nd = n * dim
    h = dt / n_sub
    semi = integrator == SEMI_IMPLICIT
    g = 2 * n_obs  # extra-grid points per sub-step
    h_obs = h / g
    # Scratch space, carved out of the caller's ``work`` row (no allocation per call).
    k1 = work[0:S]
    k2 = work[S:2 * S]
    k3 = work[2 * S:3 * S]
    k4 = work[3 * S:4 * S]
    ytmp = work[4 * S:5 * S]
    y_mid = work[5 * S:6 * S]
    y_end = work[6 * S:7 * S]
    o = 7 * S
    sv = work[o:o + C]
    sv_mid = work[o + C:o + 2 * C]
    sv_end = work[o + 2 * C:o + 3 * C]
    sv_a = work[o + 3 * C:o + 4 * C]
    sv_b = work[o + 4 * C:o + 5 * C]
    o += 5 * C
    u = work[o:o + nd].reshape((n, dim))
    uref = work[o + nd:o + 2 * nd].reshape((n, dim))
    o += 2 * nd
    mat = work[o:o + n * n].reshape((n, n))  # scratch of the implicit observer step
    o += n * n
    cur = work[o:o + n]
    r_plus = work[o + n:o + 2 * n]
    vec = work[o + 2 * n:o + 3 * n]
    uh = work[o + 3 * n:o + 4 * n]
    dd = work[o + 4 * n:o + 5 * n]
    sigma = work[o + 5 * n:o + 6 * n]
    active = work[o + 6 * n:o + 7 * n]  # 1.0: sliding
    ou = 2 * dim + 2 * nd
    # sv: signals at the sub-step start, sv_mid at its middle, sv_end at its end; the
    # end values are reused as the next start (each time is evaluated once).
    eval_signals(sig, n_sin, n_step, t0, extra[0], has_extra, sv, C)
    for j in range(n_sub):
        t = t0 + j * h
        q0 = j * g
        if integrator == EULER:
            rhs(y, sv, order, n, dim, nbr_idx, nbr_w, b, tau, cfg, offset, k1, u, uref)
            for s in range(S):
                y[s] += h * k1[s]
            eval_signals(sig, n_sin, n_step, t + h, extra[q0 + g], has_extra, sv, C)
            continue
        eval_signals(sig, n_sin, n_step, t + 0.5 * h, extra[q0 + n_obs], has_extra, sv_mid,
                     C)
        eval_signals(sig, n_sin, n_step, t + h, extra[q0 + g], has_extra, sv_end, C)
        if semi:
            # Observer path over the sub-step: y_mid at t + h/2, y_end at t + h.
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
                    eval_signals(sig, n_sin, n_step, t + q * h_obs, extra[q0 + q],
                                 has_extra, sv_b, dim)
                # in place: the step reads a row's old values before it writes them
                _implicit_u0_step(y_end, y_end, sv_a, sv_b, n, dim, nbr_idx, nbr_w, b, tau,
                                  h_obs, mat, cur, r_plus, vec, uh, dd, sigma, active, False)
                for c in range(dim):
                    sv_a[c] = sv_b[c]
                if q == n_obs:
                    for s in range(ou, ou + 2 * nd):
                        y_mid[s] = y_end[s]
        rhs(y, sv, order, n, dim, nbr_idx, nbr_w, b, tau, cfg, offset, k1, u, uref)
        _rk4_stage_state(y, k1, 0.5 * h, ytmp, n, dim, y_mid, semi)
        rhs(ytmp, sv_mid, order, n, dim, nbr_idx, nbr_w, b, tau, cfg, offset, k2, u, uref)
        _rk4_stage_state(y, k2, 0.5 * h, ytmp, n, dim, y_mid, semi)
        rhs(ytmp, sv_mid, order, n, dim, nbr_idx, nbr_w, b, tau, cfg, offset, k3, u, uref)
        _rk4_stage_state(y, k3, h, ytmp, n, dim, y_end, semi)
        rhs(ytmp, sv_end, order, n, dim, nbr_idx, nbr_w, b, tau, cfg, offset, k4, u, uref)
        for s in range(S):
            y[s] += h / 6.0 * (k1[s] + 2.0 * k2[s] + 2.0 * k3[s] + k4[s])
        if semi:
            for s in range(ou, ou + 2 * nd):
                y[s] = y_end[s]
        for c in range(C):
            sv[c] = sv_end[c]
    # Outputs at the end of the step (time t0 + dt); sv holds the signals there.
    rhs(y, sv, order, n, dim, nbr_idx, nbr_w, b, tau, cfg, offset, k1, u, uref)
    write_outputs(y, order, n, dim, b, cfg, u, uref, out)


@jit(wrapper=False)
def write_outputs(y, order, n, dim, b, cfg, u, uref, out):
    """Fill ``out`` (N_OUT, N, D) with inputs and the estimates the controller uses."""
    D = dim
    nd = n * D
    ox = 2 * D
    ou = ox + 2 * nd
    od = ou + nd
    ozv0 = od + nd
    ozf0 = ozv0 + nd
    ozv = ozf0 + nd
    ozf = ozv + nd
    l = cfg[CFG_L]
    obs = cfg[CFG_CTRL] != CTRL_CONSENSUS
    g_u = cfg[CFG_USE_U0] if obs else 0.0
    g_f0 = cfg[CFG_USE_F0] if obs else 0.0
    g_f = cfg[CFG_USE_F] if obs else 0.0
    for i in range(n):
        for a in range(D):
            p = i * D + a
            x0 = y[a]
            out[OUT_U, i, a] = u[i, a]
            out[OUT_UREF, i, a] = uref[i, a]
            out[OUT_U0, i, a] = g_u * y[ou + p]
            out[OUT_GAIN, i, a] = y[od + p] if g_u != 0.0 else 0.0
            if order == 1:
                out[OUT_F0, i, a] = g_f0 * (y[ozf0 + p] + b[i] * x0)
                out[OUT_F, i, a] = g_f * (y[ozf + p] + l * y[ox + p])
                out[OUT_V0, i, a] = 0.0
                out[OUT_V, i, a] = 0.0
            else:
                v0h = y[ozv0 + p] + b[i] * x0
                vh = y[ozv + p] + l * y[ox + p]
                out[OUT_F0, i, a] = g_f0 * (y[ozf0 + p] + v0h)
                out[OUT_F, i, a] = g_f * (y[ozf + p] + vh)
                out[OUT_V0, i, a] = v0h if obs else 0.0
                out[OUT_V, i, a] = vh if obs else 0.0


@jit(wrapper=False)
def _advance_one_ax(s_, e):
    """One control step of environment ``e`` of the bundle ``s_``; see :func:`advance`.

    ``SEMI_IMPLICIT`` (default) splits the closed loop along its structure: the u0
    observer (uh, d) is driven by u0 and the neighbours' uh only, so over each RK4
    sub-step h it is advanced first, by ``2 * n_obs`` set-valued backward-Euler steps
    of h / (2 n_obs) (:func:`_implicit_u0_step`); the rest (leader, plant, the smooth
    observers) then takes a classical RK4 step that reads uh at the stage times
    (start, middle, end) from that observer path. ``EULER`` and ``RK4`` treat the sign
    explicitly (they chatter; kept for comparison).

    ``extra`` holds the callable-signal samples on the grid ``t0 + q h / (2 n_obs)``.
    """
    dt, n_sub, n_obs, integrator = s_.dt, s_.n_sub, s_.n_obs, s_.integrator
    order, n, dim = s_.order, s_.n, s_.dim
    n_sin, n_step, has_extra = s_.n_sin, s_.n_step, s_.has_extra
    y = s_.y[e]
    t0 = s_.step_idx[e] * dt
    nbr_idx = s_.nbr_idx[e]
    nbr_w = s_.nbr_w[e]
    b = s_.b[e]
    tau = s_.tau[e]
    cfg = s_.cfg[e]
    offset = s_.offset[e]
    sig = s_.sig[e]
    extra = s_.extra[e]
    out = s_.out[e]
    work = s_.work[e]
    gain = s_.gain[e]
    nz = s_.nz[e]
    rx = s_.rx[e]
    noisy = noisy_cfg(cfg)
    comm = comm_cfg(cfg)
    dead = cfg[CFG_DEAD]
    leak = cfg[CFG_LEAK]
    S = y.shape[0]
    C = sig.shape[0]
    nd = n * dim
    h = dt / n_sub
    semi = integrator == SEMI_IMPLICIT
    g = 2 * n_obs  # extra-grid points per sub-step
    h_obs = h / g
    # Scratch space, carved out of the caller's ``work`` row (no allocation per call).
    k1 = work[0:S]
    k2 = work[S:2 * S]
    k3 = work[2 * S:3 * S]
    k4 = work[3 * S:4 * S]
    ytmp = work[4 * S:5 * S]
    y_mid = work[5 * S:6 * S]
    y_end = work[6 * S:7 * S]
    o = 7 * S
    sv = work[o:o + C]
    sv_mid = work[o + C:o + 2 * C]
    sv_end = work[o + 2 * C:o + 3 * C]
    sv_a = work[o + 3 * C:o + 4 * C]
    sv_b = work[o + 4 * C:o + 5 * C]
    o += 5 * C
    u = work[o:o + nd].reshape((n, dim))
    uref = work[o + nd:o + 2 * nd].reshape((n, dim))
    o += 2 * nd
    mat = work[o:o + n * n].reshape((n, n))  # scratch of the implicit observer step
    o += n * n
    cur = work[o:o + n]
    r_plus = work[o + n:o + 2 * n]
    vec = work[o + 2 * n:o + 3 * n]
    uh = work[o + 3 * n:o + 4 * n]
    dd = work[o + 4 * n:o + 5 * n]
    sigma = work[o + 5 * n:o + 6 * n]
    active = work[o + 6 * n:o + 7 * n]  # 1.0: sliding
    u0v = work[o + 7 * n:o + 8 * n]  # the u0 each follower hears (implicit step)
    ou = 2 * dim + 2 * nd
    # sv: signals at the sub-step start, sv_mid at its middle, sv_end at its end; the
    # end values are reused as the next start (each time is evaluated once).
    eval_signals(sig, n_sin, n_step, t0, extra[0], has_extra, sv, C)
    for j in range(n_sub):
        t = t0 + j * h
        q0 = j * g
        if integrator == EULER:
            rhs_ax(y, sv, order, n, dim, nbr_idx, nbr_w, b, tau, cfg, offset, k1, u, uref,
                   gain, nz, rx, noisy, comm)
            for s in range(S):
                y[s] += h * k1[s]
            eval_signals(sig, n_sin, n_step, t + h, extra[q0 + g], has_extra, sv, C)
            continue
        eval_signals(sig, n_sin, n_step, t + 0.5 * h, extra[q0 + n_obs], has_extra, sv_mid,
                     C)
        eval_signals(sig, n_sin, n_step, t + h, extra[q0 + g], has_extra, sv_end, C)
        if semi:
            # Observer path over the sub-step: y_mid at t + h/2, y_end at t + h.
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
                    eval_signals(sig, n_sin, n_step, t + q * h_obs, extra[q0 + q],
                                 has_extra, sv_b, dim)
                # in place: the step reads a row's old values before it writes them
                _implicit_u0_step_ax(y_end, y_end, sv_a, sv_b, n, dim, nbr_idx, nbr_w, b,
                                     tau, h_obs, mat, cur, r_plus, vec, uh, dd, sigma, active,
                                     False, u0v, nz, noisy, rx, comm, dead, leak)
                for c in range(dim):
                    sv_a[c] = sv_b[c]
                if q == n_obs:
                    for s in range(ou, ou + 2 * nd):
                        y_mid[s] = y_end[s]
        rhs_ax(y, sv, order, n, dim, nbr_idx, nbr_w, b, tau, cfg, offset, k1, u, uref, gain,
               nz, rx, noisy, comm)
        _rk4_stage_state(y, k1, 0.5 * h, ytmp, n, dim, y_mid, semi)
        rhs_ax(ytmp, sv_mid, order, n, dim, nbr_idx, nbr_w, b, tau, cfg, offset, k2, u, uref,
               gain, nz, rx, noisy, comm)
        _rk4_stage_state(y, k2, 0.5 * h, ytmp, n, dim, y_mid, semi)
        rhs_ax(ytmp, sv_mid, order, n, dim, nbr_idx, nbr_w, b, tau, cfg, offset, k3, u, uref,
               gain, nz, rx, noisy, comm)
        _rk4_stage_state(y, k3, h, ytmp, n, dim, y_end, semi)
        rhs_ax(ytmp, sv_end, order, n, dim, nbr_idx, nbr_w, b, tau, cfg, offset, k4, u, uref,
               gain, nz, rx, noisy, comm)
        for s in range(S):
            y[s] += h / 6.0 * (k1[s] + 2.0 * k2[s] + 2.0 * k3[s] + k4[s])
        if semi:
            for s in range(ou, ou + 2 * nd):
                y[s] = y_end[s]
        for c in range(C):
            sv[c] = sv_end[c]
    # Outputs at the end of the step (time t0 + dt); sv holds the signals there. The
    # measurements and messages of the next step (its noise sample, what arrives at its
    # start) are taken now, so that the outputs and the observation show them.
    step_axes(s_, e, s_.step_idx[e] + 1, noisy, comm)
    rhs_ax(y, sv, order, n, dim, nbr_idx, nbr_w, b, tau, cfg, offset, k1, u, uref, gain, nz,
           rx, noisy, comm)
    write_outputs_ax(y, order, n, dim, b, cfg, u, uref, out, nz, noisy)


@jit(wrapper=False)
def step_axes(s_, e, k, noisy, comm):
    """Environment ``e`` at the start of control step ``k``: its noise sample n_k and the
    messages that arrive then (:func:`fill_noise`, :func:`exchange`); nothing when off."""
    if noisy:
        fill_noise(s_.noise_seed[e], k, s_.n, s_.dim, s_.nbr_idx[e], s_.nbr_w[e], s_.cfg[e],
                   s_.nz[e])
    if comm:
        exchange(s_.y[e], k, s_.order, s_.n, s_.dim, s_.nbr_idx[e], s_.nbr_w[e], s_.b[e],
                 s_.cfg[e], s_.nz[e], noisy, s_.noise_seed[e], s_.msg[e], s_.rx[e])


@jit(wrapper=False)
def write_outputs_ax(y, order, n, dim, b, cfg, u, uref, out, nz, noisy):
    """Fill ``out`` (N_OUT, N, D) with inputs and the estimates the controller uses (from
    the noisy measurements of x_i, x_0 when ``noisy``)."""
    D = dim
    nd = n * D
    ox = 2 * D
    ou = ox + 2 * nd
    od = ou + nd
    ozv0 = od + nd
    ozf0 = ozv0 + nd
    ozv = ozf0 + nd
    ozf = ozv + nd
    l = cfg[CFG_L]
    obs = cfg[CFG_CTRL] != CTRL_CONSENSUS
    g_u = cfg[CFG_USE_U0] if obs else 0.0
    g_f0 = cfg[CFG_USE_F0] if obs else 0.0
    g_f = cfg[CFG_USE_F] if obs else 0.0
    for i in range(n):
        for a in range(D):
            p = i * D + a
            x0 = y[a]
            xi = y[ox + p]
            if noisy:
                x0 = x0 + nz[i, NZ_X0, a]
                xi = xi + nz[i, NZ_X, a]
            out[OUT_U, i, a] = u[i, a]
            out[OUT_UREF, i, a] = uref[i, a]
            out[OUT_U0, i, a] = g_u * y[ou + p]
            out[OUT_GAIN, i, a] = y[od + p] if g_u != 0.0 else 0.0
            if order == 1:
                out[OUT_F0, i, a] = g_f0 * (y[ozf0 + p] + b[i] * x0)
                out[OUT_F, i, a] = g_f * (y[ozf + p] + l * xi)
                out[OUT_V0, i, a] = 0.0
                out[OUT_V, i, a] = 0.0
            else:
                v0h = y[ozv0 + p] + b[i] * x0
                vh = y[ozv + p] + l * xi
                out[OUT_F0, i, a] = g_f0 * (y[ozf0 + p] + v0h)
                out[OUT_F, i, a] = g_f * (y[ozf + p] + vh)
                out[OUT_V0, i, a] = v0h if obs else 0.0
                out[OUT_V, i, a] = vh if obs else 0.0


PARALLEL_MIN_WORK = 1280
"""Batches with at least this many follower slots (environments x followers, 256 paper
environments) run on numba's threads (:func:`advance_parallel`); smaller ones serially.
Handing a step to the threads costs about 130 us on the fork-safe ``workqueue`` layer
(TBB or workqueue unless the user chose one, :mod:`lfdo_env.core._jit`), and a paper
environment's step about 1.3 us: on 2 cores threads broke even near 230 paper
environments (``python benchmarks/benchmark.py core`` prints both paths for a small and a
large batch). One environment gains nothing from threads, and on a loaded machine the
hand-off collapsed a single env from 45 000 to 130 steps/s."""


_THREADS: list = []  # [n] once chosen


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask, e.g. a container's CPU set)."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def threads() -> int:
    """Threads of the batched path: :func:`set_threads`'s value, else ``NUMBA_NUM_THREADS``
    if set, else the CPUs this process may use (numba's own default counts every CPU of
    the machine, which oversubscribes a CPU-limited container). 1 means serial."""
    if not _THREADS:
        import os

        import numba

        n = numba.config.NUMBA_NUM_THREADS
        if "NUMBA_NUM_THREADS" not in os.environ:
            n = min(n, usable_cpus())
        set_threads(n)
    return _THREADS[0]


def set_threads(num_threads: int) -> None:
    """Run batches of :data:`PARALLEL_MIN_WORK` or more follower slots on ``num_threads``
    threads (1: always serial). Results do not depend on it (tested)."""
    import numba

    from ..errors import check_int

    n = check_int("num_threads", num_threads, 1, numba.config.NUMBA_NUM_THREADS)
    _THREADS[:] = [n]
    if n > 1:
        numba.set_num_threads(n)


def threaded_batch(num_envs: int, n_followers: int) -> bool:
    """Whether a batch of ``num_envs`` environments of ``n_followers`` runs on numba's
    threads (:data:`PARALLEL_MIN_WORK`, :func:`threads`)."""
    return num_envs * n_followers >= PARALLEL_MIN_WORK and threads() > 1


def advance(s_, entries=None, axes=False):
    """Advance every environment of the batch bundle ``s_`` (a :class:`Sys`) by one
    control step ``dt``, in place.

    Fields of ``s_`` (``E`` environments, ``S`` state floats, ``K`` neighbour slots, ``C``
    channels, ``W`` floats per channel):

    - ``y (E, S)``: packed states, advanced in place;
    - ``step_idx (E,)`` int: time = step_idx * dt; incremented;
    - ``nbr_idx (E, N, K)`` int and ``nbr_w (E, N, K)``: neighbours, zero-weight padded;
    - ``b (E, N)``, ``tau (E, N)``: leader links and adaptive-gain rates;
    - ``cfg (E, N_CFG)``: gains, controller flags, alpha (``CFG_*``);
    - ``offset (E, N, D)``: the input added to ``alpha * u_ref``;
    - ``sig (E, C, W)``: parametric signal coefficients;
    - ``extra (E, 2 n_obs n_sub + 1, C)``: callable-signal samples (read if ``has_extra``);
    - ``out (E, N_OUT, N, D)``: outputs at the end of the step;
    - ``work (E, work_size(N, D))``: scratch;
    - scalars ``dt, n_sub, n_obs, integrator, order, n, dim, n_sin, n_step, has_extra``.

    To add an axis: add a field to :class:`Sys`, fill it in Batch, read it in the kernel.

    ``axes``: some environment has a robustness axis on (``cfg[e, CFG_AXES]``). Then the
    ``*_ax`` entry points run, which advance each such environment with
    :func:`_advance_one_ax` and every other with the paper's :func:`_advance_one`; without,
    only the paper's kernel is compiled and run (so the axes cost nothing when off: no
    branch in its inner loops, no compile time; tests/test_axes.py checks it bitwise).

    ``entries``, a dict the caller keeps for this bundle (and empties when it rebuilds
    the bundle), caches the compiled entry points so that repeated calls skip numba's
    type dispatch; None dispatches every call. Both paths run the same per-environment
    code, so results do not depend on the batch size.
    """
    threaded = threaded_batch(s_.y.shape[0], s_.n)
    if axes:
        fn = advance_parallel_ax if threaded else advance_serial_ax
    else:
        fn = advance_parallel if threaded else advance_serial
    if entries is None:
        fn(s_)
        return
    ep = entries.get(fn)
    if ep is not None:
        ep(s_)
        return
    fn(s_)  # compiles (or loads from the cache) on first use
    entries[fn] = _entry_point(fn, s_)


def _entry_point(fn, s_):
    """``fn``'s compiled entry for the type of ``s_``, or None (e.g. ``NUMBA_DISABLE_JIT``).

    Calling it skips the dispatcher's per-call ``typeof`` of the bundle, which for a
    NamedTuple runs in Python: about 1.5 us per call, some 10 % of a one-env step."""
    import numba

    cres = getattr(fn, "overloads", {}).get((numba.typeof(s_),))
    return cres.entry_point if cres is not None else None


@jit(parallel=True)
def advance_parallel(s_):
    """:func:`advance` over numba's threads (one environment per iteration)."""
    # The increment goes through a local: numba's parfor lowering drops a setitem on an
    # array reached as ``s_.step_idx[e]`` inside the prange body (the counts stayed 0).
    step_idx = s_.step_idx
    for e in prange(s_.y.shape[0]):
        _advance_one(s_, e)
        step_idx[e] += 1


@jit()
def advance_serial(s_):
    """:func:`advance` on the calling thread."""
    for e in range(s_.y.shape[0]):
        _advance_one(s_, e)
        s_.step_idx[e] += 1


@jit(parallel=True)
def advance_parallel_ax(s_):
    """:func:`advance_parallel` for a batch with robustness axes (per environment)."""
    step_idx = s_.step_idx
    for e in prange(s_.y.shape[0]):
        if s_.cfg[e, CFG_AXES] > 0.0:
            _advance_one_ax(s_, e)
        else:
            _advance_one(s_, e)
        step_idx[e] += 1


@jit()
def advance_serial_ax(s_):
    """:func:`advance_serial` for a batch with robustness axes (per environment)."""
    for e in range(s_.y.shape[0]):
        if s_.cfg[e, CFG_AXES] > 0.0:
            _advance_one_ax(s_, e)
        else:
            _advance_one(s_, e)
        s_.step_idx[e] += 1


@jit()
def observe_ax(s_, e):
    """:func:`observe` for an environment with robustness axes on. Fill ``s_.out[e]`` at environment ``e``'s current time without advancing (used at
    reset); ``s_.extra[e, 0]`` holds its callable-signal samples at that time."""
    n, dim = s_.n, s_.dim
    C = s_.sig.shape[1]
    sv = np.empty(C)
    dy = np.empty(s_.y.shape[1])
    u = np.empty((n, dim))
    uref = np.empty((n, dim))
    eval_signals(s_.sig[e], s_.n_sin, s_.n_step, s_.step_idx[e] * s_.dt, s_.extra[e, 0],
                 s_.has_extra, sv, C)
    cfg = s_.cfg[e]
    noisy = noisy_cfg(cfg)
    comm = comm_cfg(cfg)
    step_axes(s_, e, s_.step_idx[e], noisy, comm)  # idempotent: same draws, same messages
    rhs_ax(s_.y[e], sv, s_.order, n, dim, s_.nbr_idx[e], s_.nbr_w[e], s_.b[e], s_.tau[e],
           cfg, s_.offset[e], dy, u, uref, s_.gain[e], s_.nz[e], s_.rx[e], noisy, comm)
    write_outputs_ax(s_.y[e], s_.order, n, dim, s_.b[e], cfg, u, uref, s_.out[e], s_.nz[e],
                     noisy)


@jit()
def observe(s_, e):
    """Fill ``s_.out[e]`` at environment ``e``'s current time without advancing (used at
    reset); ``s_.extra[e, 0]`` holds its callable-signal samples at that time."""
    n, dim = s_.n, s_.dim
    C = s_.sig.shape[1]
    sv = np.empty(C)
    dy = np.empty(s_.y.shape[1])
    u = np.empty((n, dim))
    uref = np.empty((n, dim))
    eval_signals(s_.sig[e], s_.n_sin, s_.n_step, s_.step_idx[e] * s_.dt, s_.extra[e, 0],
                 s_.has_extra, sv, C)
    rhs(s_.y[e], sv, s_.order, n, dim, s_.nbr_idx[e], s_.nbr_w[e], s_.b[e], s_.tau[e],
        s_.cfg[e], s_.offset[e], dy, u, uref)
    write_outputs(s_.y[e], s_.order, n, dim, s_.b[e], s_.cfg[e], u, uref, s_.out[e])
