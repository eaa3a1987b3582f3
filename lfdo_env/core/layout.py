"""Memory layout of the compiled core: the packed state, the per-environment config, the
output and noise blocks, and the two bundles every kernel reads (:class:`Sys`, :class:`Env`).

Packed state ``y`` of one environment (``S = 2*D + 8*N*D`` floats, all axes of one
quantity contiguous)::

    x0 (D)  v0 (D)          leader position / velocity (v0 unused in 1st order)
    x  (N,D) v (N,D)        follower positions / velocities
    uh (N,D)                u0 observer estimates  \\hat u_{0,i}   (u0-estimation-first-a)
    d  (N,D)                adaptive gains d_i                   (adaptive-gain)
    zv0 (N,D)               internal state z_{v0,i}              (v0-estimation), 2nd order
    zf0 (N,D)               internal state z_{f0,i}  (f0-estimation-first / -2nd-order)
    zv (N,D)                internal state z_{v,i}               (vi-estimation), 2nd order
    zf (N,D)                internal state z_{f,i}   (fi-estimation-first / -2nd-order)

Labels in comments throughout the core refer to the equation labels of the paper's .tex
source (restated in docs/model.md).

Signal channels (per environment, ``C = (2 + N) * D``): ``u0`` axes, ``f0`` axes, then
``f_i`` axes follower by follower (:mod:`lfdo_env.core.plant`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import axes as _axes
from ._jit import jit

# Integrator ids (see lfdo_env.core.scenario.INTEGRATORS for the public names).
SEMI_IMPLICIT = 0
EULER = 1
RK4 = 2

# Controller ids.
CTRL_REFERENCE = 0
CTRL_CONSENSUS = 1
CTRL_OBSERVER_PD = 2  # the degree-normalised PD on the paper's estimates (docs/model.md)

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

# Entries of the per-environment config vector ``cfg`` (float64): the controller's ...
CFG_K, CFG_L, CFG_USE_U0, CFG_USE_F0, CFG_USE_F, CFG_CTRL, CFG_ALPHA = range(7)
# ... the rest of the gain vector (Scenario.kv, f0_rate, f_rate; 1.0 = the paper's) ...
CFG_KV, CFG_F0_RATE, CFG_F_RATE = range(7, 10)
CFG_FIRST_AXIS = 10
# ... then one slot per robustness-axis value, numbered from the axes table (all 0.0 = off)
AXIS_CFG = {name: CFG_FIRST_AXIS + i for i, name in enumerate(_axes.SLOTS)}
"""Config slot of each axis value (:data:`lfdo_env.core.axes.SLOTS`)."""
# noise standard deviations of the three measurement channels, delay in whole control
# steps, packet-loss probability, and the adaptive gain's remedy (dead zone delta, leak
# sigma): the names the kernels read
CFG_NOISE_X, CFG_NOISE_REL, CFG_NOISE_U0 = (AXIS_CFG[k] for k in ("noise_x", "noise_rel",
                                                                  "noise_u0"))
CFG_DELAY, CFG_LOSS, CFG_DEAD, CFG_LEAK = (AXIS_CFG[k] for k in ("delay", "loss", "dead",
                                                                 "leak"))
# cyber attacks (lfdo_env.core.comm.exchange) and nonlinear followers (plant.follower_term)
CFG_ATK_FRAC, CFG_ATK_MODE, CFG_ATK_MAG, CFG_ATK_START = (
    AXIS_CFG[k] for k in ("atk_frac", "atk_mode", "atk_mag", "atk_start"))
CFG_BYZ, CFG_BYZ_MODE, CFG_BYZ_MAG, CFG_NONLIN = (
    AXIS_CFG[k] for k in ("byz", "byz_mode", "byz_mag", "nonlin"))
# actuator limits (rhs): the input limit u_sat (0.0: none) and the anti-windup flag
CFG_USAT, CFG_AW = AXIS_CFG["usat"], AXIS_CFG["aw"]
CFG_AXES = CFG_FIRST_AXIS + len(AXIS_CFG)  # 1.0 when any axis is on (input gain included):
# the environment runs the axes variant of the kernel; 0.0 the paper's, with no axis code
N_CFG = CFG_AXES + 1

# Channels of the per-step noise block ``nz[e, i, :, a]`` (sample-and-hold over a step).
NZ_X = 0  # own position x_i
NZ_X0 = 1  # leader position x_0 (used where b_i > 0)
NZ_RELN = 2  # sum_j a_ij n_ij: the noise of the measured x_i - x_j, weighted as in e_i
NZ_REL0 = 3  # noise of the measured x_i - x_0 (used where b_i > 0)
NZ_U0 = 4  # noise of the heard u_0 (used where b_i > 0)
N_NZ = 5
N_MSG = 3  # a message: \hat u_{0,j}, \hat f_{0,j}, \hat v_{0,j} (per axis)
CH_LOSS = 5  # random-stream channel of the packet-loss draws (noise channels are NZ_*)
CH_ATTACK = 6  # random-stream channels of a "random" link attack, + message entry (6, 7, 8)
CH_BYZ = 9  # ... and of a "random" Byzantine broadcast (9, 10, 11)
ATK_LINK = 1.0  # attack-mask entries atk[i, j] of the link j -> i: a link attack ...
ATK_BYZ = 2.0  # ... or the Byzantine sender's broadcast (0.0: a trusted link)


def state_size(n: int, dim: int) -> int:
    return 2 * dim + 8 * n * dim


def work_size(n: int, dim: int) -> int:
    """Scratch floats one environment needs in :func:`lfdo_env.core.kernel.advance`."""
    return 7 * state_size(n, dim) + 5 * (2 + n) * dim + 2 * n * dim + n * n + 12 * n


def block_slices(n: int, dim: int) -> dict:
    """Name -> slice of the packed state (see module docstring)."""
    nd = n * dim
    names = ["x", "v", "uh", "d", "zv0", "zf0", "zv", "zf"]
    out = {"x0": slice(0, dim), "v0": slice(dim, 2 * dim)}
    for b, name in enumerate(names):
        out[name] = slice(2 * dim + b * nd, 2 * dim + (b + 1) * nd)
    return out


@jit(inline="always")
def offsets(n, dim):
    """Start of each follower block of the packed state: ``(x, v, uh, d, zv0, zf0, zv,
    zf)``; the leader's ``x0`` starts at 0, ``v0`` at ``dim``."""
    nd = n * dim
    ox = 2 * dim
    return (ox, ox + nd, ox + 2 * nd, ox + 3 * nd, ox + 4 * nd, ox + 5 * nd, ox + 6 * nd,
            ox + 7 * nd)


class Sys(NamedTuple):
    """The batch bundle: everything :func:`lfdo_env.core.kernel.advance` and ``observe``
    read, built by :class:`lfdo_env.core.system.Batch` and rebuilt only when it reallocates
    an array (numba compiles it as a tuple with attribute access and specialises on the
    fields' types, not their values: changing a scalar does not recompile). With ``E``
    environments, ``S`` state floats, ``K`` neighbour slots, ``C`` channels, ``W`` floats
    per channel and ``G = 2 n_obs n_sub + 1`` extra-grid points:"""

    y: np.ndarray  # (E, S) packed states (module docstring), advanced in place
    step_idx: np.ndarray  # (E,) int64 control steps taken (time = step_idx * dt)
    nbr_idx: np.ndarray  # (E, N, K) int64 neighbour indices, zero-weight padded
    nbr_w: np.ndarray  # (E, N, K) neighbour weights a_ij (0.0 ends a row)
    b: np.ndarray  # (E, N) leader links b_i
    tau: np.ndarray  # (E, N) adaptive-gain rates tau_i
    cfg: np.ndarray  # (E, N_CFG) per-environment config (CFG_* entries)
    offset: np.ndarray  # (E, N, D) input added to alpha * u_ref, held over the step
    sig: np.ndarray  # (E, C, W) parametric signal coefficients (plant.eval_signals)
    extra: np.ndarray  # (E, G, C) tabulated callable-signal samples (zeros when unused)
    out: np.ndarray  # (E, N_OUT, N, D) outputs at the end of the step (OUT_* rows)
    work: np.ndarray  # (E, work_size(N, D)) scratch
    gain: np.ndarray  # (E, N) actuator gains g_i (the plant receives g_i u_i)
    noise_seed: np.ndarray  # (E,) uint64 seed of the counter-based noise / loss stream
    nz: np.ndarray  # (E, N, N_NZ, D) measurement noise of the current control step
    msg: np.ndarray  # (E, R, N, N_MSG, D) ring buffer of sent estimates, by step mod R
    rx: np.ndarray  # (E, N, K, N_MSG, D) what each follower last received per neighbour
    atk: np.ndarray  # (E, N, N) attack mask of the link j -> i (ATK_LINK, ATK_BYZ, or 0.0)
    inj: np.ndarray  # (E, N_MSG, D) external injection on attacked links ("external" mode)
    gdyn: np.ndarray  # (E, N, 3) follower terms (id, p1, p2) (plant.follower_term)
    # (E, C) every signal channel at the environment's current time step_idx * dt, valid
    # where sv_at[e] == step_idx[e] (E,) int64, and only without callable signals: written
    # by observe and at the end of each step, read by the next step's start and by the
    # features (one evaluation of the signals per time instead of two). Whoever writes
    # sig or step_idx outside the kernels calls observe after (Batch does).
    sv_now: np.ndarray
    sv_at: np.ndarray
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


class Env(NamedTuple):
    """One environment's rows of a :class:`Sys` (views, no copies) and the batch-wide
    scalars the right-hand side needs: what the inner kernels take instead of long
    argument lists. Built once per control step by :func:`env_view`."""

    nbr_idx: np.ndarray  # (N, K)
    nbr_w: np.ndarray  # (N, K)
    b: np.ndarray  # (N,)
    tau: np.ndarray  # (N,)
    cfg: np.ndarray  # (N_CFG,)
    offset: np.ndarray  # (N, D)
    gain: np.ndarray  # (N,)
    nz: np.ndarray  # (N, N_NZ, D)
    rx: np.ndarray  # (N, K, N_MSG, D)
    order: int
    n: int
    dim: int
    noisy: bool  # some measurement-noise std > 0
    comm: bool  # sampled (delayed / lossy / attacked) communication, not the continuous one
    atk: np.ndarray  # (N, N)
    inj: np.ndarray  # (N_MSG, D)
    gdyn: np.ndarray  # (N, 3)
    nonlin: bool  # some follower has a nonlinear term g_i


@jit(inline="always")
def noisy_cfg(cfg):
    return cfg[CFG_NOISE_X] > 0.0 or cfg[CFG_NOISE_REL] > 0.0 or cfg[CFG_NOISE_U0] > 0.0


@jit(inline="always")
def comm_cfg(cfg):
    """Sampled (delayed / lossy) communication instead of the continuous one; an attack
    (on links or a Byzantine follower) acts on messages, so it samples them too."""
    return (cfg[CFG_DELAY] > 0.0 or cfg[CFG_LOSS] > 0.0 or cfg[CFG_ATK_FRAC] > 0.0
            or cfg[CFG_BYZ] > 0.0)


@jit(inline="always")
def env_view(s_, e):
    """Environment ``e`` of the bundle ``s_`` as an :class:`Env`."""
    cfg = s_.cfg[e]
    return Env(s_.nbr_idx[e], s_.nbr_w[e], s_.b[e], s_.tau[e], cfg, s_.offset[e], s_.gain[e],
               s_.nz[e], s_.rx[e], s_.order, s_.n, s_.dim, noisy_cfg(cfg), comm_cfg(cfg),
               s_.atk[e], s_.inj[e], s_.gdyn[e], cfg[CFG_NONLIN] > 0.0)
