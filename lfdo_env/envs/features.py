"""Batched observations, rewards, divergence checks and global states of a :class:`Batch`.

Written once for ``E`` environments so that the PettingZoo ``ParallelEnv`` (``E = 1``)
and a vectorised SB3 ``VecEnv`` (``E`` environments, ``E * N`` agent slots) share them.
The hot path (observation + reward + divergence, one call) is a single compiled loop
(:func:`_compute`, numba, like the core), so its cost does not grow with Python
overhead per agent; ``state()`` and :func:`laplacian` / :func:`eval_channels` are NumPy.

Usage::

    feats = Features(batch, duration=sc.duration, obs_scale=0.1, w_pos=1.0, w_vel=0.1,
                     w_u=0.01, shared_reward=False, divergence_bound=1e4)
    feats.refresh()            # after every batch.set_instance(e, ...) (or refresh(e))
    batch.step(offset)
    feats.compute()            # fills the buffers below in one call
    feats.obs                  # (E, N, obs_dim) float64 (reused buffer: copy to keep)
    feats.rew, feats.terms     # (E, N); (E, 3, N) = reward_pos, reward_vel, reward_u
    feats.div                  # (E,) bool: diverged
    st = feats.state()         # (E, state_dim)

Observation of follower i (every block has D entries unless noted; ``obs_scale`` multiplies
every block except the last two scalars). Only quantities follower i may know under the
paper's communication model (own rows, neighbours' relative positions and shared
estimates, the leader's position and input when ``b_i > 0``):

====  =========================================================  ==========================
 #    entry                                                      notes
====  =========================================================  ==========================
 0    ``x_i``                                                    own position
 1    ``sum_j a_ij (x_i - x_j)``                                 neighbours' rel. positions
 2    ``b_i (x_i - x_0)``                                        0 unless linked
 3    ``1[b_i > 0] x_0``                                         leader position, masked
 4    ``1[b_i > 0] u_0``                                         leader input, masked
 5    ``sum_j a_ij (hat u0_i - hat u0_j)``                       shared u0 estimates
 6    ``sum_j a_ij (hat f0_i - hat f0_j)``                       shared f0 estimates
 7    ``sum_j a_ij (hat v0_i - hat v0_j)``                       second order only
 .    ``u_ref_i``                                                the paper's input,
                                                                 (controller-first/-second)
 .    ``hat u0_i``, ``hat f0_i``, ``hat f_i``, ``d_i``           own estimates / gain
 .    ``hat v0_i``, ``hat v_i``                                  second order only
 .    ``1[b_i > 0]``                                             scalar, unscaled
 .    ``t / duration``                                           scalar, unscaled
====  =========================================================  ==========================

Robustness axes (docs/model.md): with measurement noise, entries 0-4 are what follower i
measures, the very samples its controller and observers use over the coming step (the
kernel's ``Batch.nz`` of the current ``step_idx``): ``x_i + n``, ``sum_j a_ij (x_i - x_j +
n_ij)``, ``b_i (x_i - x_0 + n_i0)``, ``x_0 + n_0``, ``u_0 + n_u``. With delayed or lossy
communication, entries 5-7 use the neighbours' estimates as received (``Batch.rx``).

With ``obs_specs=True`` five scalars follow (:data:`SPEC_NAMES`): the scenario's noise
standard deviations (position, relative positions, leader input; times ``obs_scale``),
its delay in seconds and its packet-loss probability, known to a follower from its
datasheets, not measured.

``obs_dim = 12 D + 2`` (first order) or ``15 D + 2`` (second order), plus 5 with
``obs_specs``. The true ``f_i``, ``f_0``, ``v_0``, the velocities ``v_i`` (unmeasured in
the paper) and non-neighbours never enter. ``u_ref_i`` itself depends only on local quantities (see
:func:`lfdo_env.core.kernel.rhs`).
"""

from __future__ import annotations

import numpy as np
from ..core._jit import jit

from ..core import kernel as kn
from ..core import signals as sg
from ..errors import FLOAT32_SAFE, ConfigError, check_bool, check_nonneg, check_positive

MAX_DIVERGENCE_BOUND = 1e15
"""Largest ``divergence_bound``: squared errors at the bound (1e30) still fit float32."""

_EST1 = (kn.OUT_UREF, kn.OUT_U0, kn.OUT_F0, kn.OUT_F, kn.OUT_GAIN)
_EST2 = _EST1 + (kn.OUT_V0, kn.OUT_V)


SPEC_NAMES = ("noise_std_position", "noise_std_relative", "noise_std_leader_input",
              "delay_s", "packet_loss")
"""The ``obs_specs`` entries: what a follower's datasheets state about its sensors and its
links (the three noise standard deviations, times ``obs_scale``; the delay in seconds;
the loss probability). The input gain is not among them: it is the unknown."""
_SPEC_CFG = (kn.CFG_NOISE_X, kn.CFG_NOISE_REL, kn.CFG_NOISE_U0, kn.CFG_DELAY, kn.CFG_LOSS)


def obs_dim(order: int, dim: int, obs_specs: bool = False) -> int:
    """Length of one follower's observation."""
    return (12 if order == 1 else 15) * dim + 2 + (len(SPEC_NAMES) if obs_specs else 0)


def obs_names(order: int, dim: int, obs_specs: bool = False) -> list[str]:
    """Names of the observation entries, in order (for docs and debugging)."""
    blocks = ["x", "rel_nbr_x", "rel_leader_x", "leader_x0", "leader_u0", "rel_nbr_u0hat",
              "rel_nbr_f0hat"] + (["rel_nbr_v0hat"] if order == 2 else [])
    blocks += ["u_ref", "u0hat", "f0hat", "fhat", "gain"] + (["v0hat", "vhat"] if order == 2 else [])
    names = [f"{b}[{a}]" if dim > 1 else b for b in blocks for a in range(dim)]
    return names + ["leader_linked", "time_fraction"] + (list(SPEC_NAMES) if obs_specs else [])


def laplacian(nbr_idx: np.ndarray, nbr_w: np.ndarray) -> np.ndarray:
    """Followers' Laplacians ``L`` (E, N, N) from padded neighbour lists (E, N, K)."""
    E, n, _ = nbr_idx.shape
    a = np.zeros((E, n, n))
    e_i, i_i, _ = np.indices(nbr_idx.shape)
    np.add.at(a, (e_i, i_i, nbr_idx), nbr_w)
    lap = -a
    idx = np.arange(n)
    lap[:, idx, idx] += a.sum(axis=2)
    return lap


def eval_channels(batch, t: np.ndarray, c_hi: int | None = None) -> np.ndarray:
    """True signal channels (E, C') at times ``t`` (E,): u0 axes, f0 axes, f_i axes.

    Vectorised over the packed parametric form of :mod:`lfdo_env.core.signals`; slots
    with user callables add their Python-evaluated values.
    """
    sig = batch.sig if c_hi is None else batch.sig[:, :c_hi]
    tt = t[:, None]
    val = sig[:, :, 0] + sig[:, :, 1] * tt
    ns = batch.n_sin
    if ns:
        amp = sig[:, :, 2:2 + 3 * ns:3]
        w = sig[:, :, 3:3 + 3 * ns:3]
        ph = sig[:, :, 4:4 + 3 * ns:3]
        val = val + (amp * np.sin(w * tt[:, :, None] + ph)).sum(axis=2)
    if batch.n_step:
        base = 2 + 3 * ns
        tp = sig[:, :, base::2]
        h = sig[:, :, base + 1::2]
        val = val + (h * (tt[:, :, None] >= tp)).sum(axis=2)
    for e in batch._callable:  # slow path, user callables only
        d = batch.dim
        for k, s in enumerate(batch.instances[e].signals):
            if not isinstance(s, sg.Parametric) and k * d < val.shape[1]:
                val[e, k * d:(k + 1) * d] += s(np.atleast_1d(t[e]), d)[0][: val.shape[1] - k * d]
    return val


@jit()
def _eval_u0(sig, n_sin, n_step, step_idx, dt, dim, u0, no_extra):
    """Parametric part of the true signals at the batch's current times: ``u0`` is
    (E, C'), the first C' channels (u0 axes, then f0 axes, then f_i axes; C' = D gives
    the leader input alone). ``no_extra`` is False, passed from Python so that numba
    types it ``bool`` and reuses the kernel's one compiled ``eval_signals``."""
    for e in range(sig.shape[0]):
        kn.eval_signals(sig[e], n_sin, n_step, step_idx[e] * dt, sig[e, 0], no_extra, u0[e],
                        u0.shape[1])


@jit()
def _compute(y, out, u0, step_idx, dt, duration, order, n, dim, nbr_idx, nbr_w, b, scale,
             w_pos, w_vel, w_u, shared, bound, obs, rew, terms, div, cfg):
    """Observations, rewards (and terms) and divergence flags of every env, in place.

    See the module docstring for the observation layout. Follower i reads its own rows,
    its neighbours' positions and shared estimates (nbr_idx[i], weight 0 = padding) and
    x0, u0 only when b_i > 0. ``u0`` (E, C) holds every true signal channel (u0, f0,
    f_i), used only for the divergence criterion (see :class:`Features`).
    """
    E = y.shape[0]
    D = dim
    nd = n * D
    ox = 2 * D
    ov = ox + nd
    K = nbr_idx.shape[2]
    od = obs.shape[2]
    n_rel = 3 if order == 1 else 4
    n_rows = 5 if order == 1 else 7
    o_rows = (5 + n_rel - 1) * D
    big = np.inf
    lim = FLOAT32_SAFE
    for e in range(E):
        tf = step_idx[e] * dt / duration[e]
        # divergence (instability, not size): a non-finite value, a tracking error or an
        # estimation error beyond the bound, or a value that float32 could not carry
        bad = False
        for s in range(y.shape[1]):
            if not (abs(y[e, s]) < big):
                bad = True
        for r in range(out.shape[1]):
            for i in range(n):
                for a in range(D):
                    if not (abs(out[e, r, i, a]) < big):
                        bad = True
        watch = cfg[e, kn.CFG_CTRL] != kn.CTRL_CONSENSUS
        w_u0 = watch and cfg[e, kn.CFG_USE_U0] != 0.0
        w_f0 = watch and cfg[e, kn.CFG_USE_F0] != 0.0
        w_f = watch and cfg[e, kn.CFG_USE_F] != 0.0
        for i in range(n):
            for a in range(D):
                p = i * D + a
                if not (abs(y[e, ox + p] - y[e, a]) <= bound):
                    bad = True
                if w_u0 and not (abs(out[e, kn.OUT_U0, i, a] - u0[e, a]) <= bound):
                    bad = True
                if w_f0 and not (abs(out[e, kn.OUT_F0, i, a] - u0[e, D + a]) <= bound):
                    bad = True
                if w_f and not (abs(out[e, kn.OUT_F, i, a] - u0[e, 2 * D + p]) <= bound):
                    bad = True
                if not (scale * abs(u0[e, 2 * D + p]) <= lim):
                    bad = True
                if order == 2:
                    v0 = y[e, D + a]
                    vi = y[e, ov + p]
                    if not (abs(vi - v0) <= bound and scale * abs(vi) <= lim):
                        bad = True
                    if watch and not (abs(out[e, kn.OUT_V0, i, a] - v0) <= bound
                                      and abs(out[e, kn.OUT_V, i, a] - vi) <= bound):
                        bad = True
        for a in range(D):
            if not (scale * abs(u0[e, D + a]) <= lim and scale * abs(y[e, D + a]) <= lim):
                bad = True
        mean = 0.0
        for i in range(n):
            bi = b[e, i]
            link = 1.0 if bi > 0.0 else 0.0
            ep = 0.0
            ev = 0.0
            eu = 0.0
            for a in range(D):
                p = i * D + a
                xi = y[e, ox + p]
                x0 = y[e, a]
                relx = 0.0
                relu = 0.0
                relf = 0.0
                relv = 0.0
                for q in range(K):
                    w = nbr_w[e, i, q]
                    if w == 0.0:
                        break
                    j = nbr_idx[e, i, q]
                    relx += w * (xi - y[e, ox + j * D + a])
                    relu += w * (out[e, kn.OUT_U0, i, a] - out[e, kn.OUT_U0, j, a])
                    relf += w * (out[e, kn.OUT_F0, i, a] - out[e, kn.OUT_F0, j, a])
                    relv += w * (out[e, kn.OUT_V0, i, a] - out[e, kn.OUT_V0, j, a])
                obs[e, i, a] = scale * xi
                obs[e, i, D + a] = scale * relx
                obs[e, i, 2 * D + a] = scale * bi * (xi - x0)
                obs[e, i, 3 * D + a] = scale * link * x0
                obs[e, i, 4 * D + a] = scale * link * u0[e, a]
                obs[e, i, 5 * D + a] = scale * relu
                obs[e, i, 6 * D + a] = scale * relf
                if order == 2:
                    obs[e, i, 7 * D + a] = scale * relv
                obs[e, i, o_rows + a] = scale * out[e, kn.OUT_UREF, i, a]
                obs[e, i, o_rows + D + a] = scale * out[e, kn.OUT_U0, i, a]
                obs[e, i, o_rows + 2 * D + a] = scale * out[e, kn.OUT_F0, i, a]
                obs[e, i, o_rows + 3 * D + a] = scale * out[e, kn.OUT_F, i, a]
                obs[e, i, o_rows + 4 * D + a] = scale * out[e, kn.OUT_GAIN, i, a]
                if n_rows == 7:
                    obs[e, i, o_rows + 5 * D + a] = scale * out[e, kn.OUT_V0, i, a]
                    obs[e, i, o_rows + 6 * D + a] = scale * out[e, kn.OUT_V, i, a]
                ep += (xi - x0) ** 2
                if order == 2:
                    ev += (y[e, ov + p] - y[e, D + a]) ** 2
                eu += out[e, kn.OUT_U, i, a] ** 2
            obs[e, i, o_rows + n_rows * D] = link
            obs[e, i, o_rows + n_rows * D + 1] = tf
            terms[e, 0, i] = -w_pos * dt * ep
            terms[e, 1, i] = -w_vel * dt * ev
            terms[e, 2, i] = -w_u * dt * eu
            rew[e, i] = terms[e, 0, i] + terms[e, 1, i] + terms[e, 2, i]
            mean += rew[e, i]
        if shared:
            for i in range(n):
                rew[e, i] = mean / n
        # float32 safety: what the agents (and state()) see must fit float32 with room
        for i in range(n):
            if not (rew[e, i] >= -lim):
                bad = True
            for k in range(3):
                if not (terms[e, k, i] >= -lim):
                    bad = True
            for c in range(od):
                if not (abs(obs[e, i, c]) <= lim):
                    bad = True
        div[e] = bad
        if bad:  # never NaN / inf: clip what the agents see
            for i in range(n):
                if not (rew[e, i] >= -lim):
                    rew[e, i] = -lim
                for k in range(3):
                    if not (terms[e, k, i] >= -lim):
                        terms[e, k, i] = -lim
                for c in range(od):
                    v = obs[e, i, c]
                    if v != v:
                        obs[e, i, c] = 0.0
                    elif v > lim:
                        obs[e, i, c] = lim
                    elif v < -lim:
                        obs[e, i, c] = -lim


@jit()
def _compute_ax(y, out, u0, step_idx, dt, duration, order, n, dim, nbr_idx, nbr_w, b, scale,
             w_pos, w_vel, w_u, shared, bound, obs, rew, terms, div, cfg, nz, rx):
    """:func:`_compute` for a batch with robustness axes on (noisy measurements in
    entries 0-4, received estimates in 5-7). Observations, rewards (and terms) and
    divergence flags of every env, in place.

    See the module docstring for the observation layout. Follower i reads its own rows,
    its neighbours' positions and shared estimates (nbr_idx[i], weight 0 = padding) and
    x0, u0 only when b_i > 0. ``u0`` (E, C) holds every true signal channel (u0, f0,
    f_i), used only for the divergence criterion (see :class:`Features`).
    """
    E = y.shape[0]
    D = dim
    nd = n * D
    ox = 2 * D
    ov = ox + nd
    K = nbr_idx.shape[2]
    od = obs.shape[2]
    n_rel = 3 if order == 1 else 4
    n_rows = 5 if order == 1 else 7
    o_rows = (5 + n_rel - 1) * D
    big = np.inf
    lim = FLOAT32_SAFE
    for e in range(E):
        tf = step_idx[e] * dt / duration[e]
        # divergence (instability, not size): a non-finite value, a tracking error or an
        # estimation error beyond the bound, or a value that float32 could not carry
        bad = False
        for s in range(y.shape[1]):
            if not (abs(y[e, s]) < big):
                bad = True
        for r in range(out.shape[1]):
            for i in range(n):
                for a in range(D):
                    if not (abs(out[e, r, i, a]) < big):
                        bad = True
        watch = cfg[e, kn.CFG_CTRL] != kn.CTRL_CONSENSUS
        w_u0 = watch and cfg[e, kn.CFG_USE_U0] != 0.0
        w_f0 = watch and cfg[e, kn.CFG_USE_F0] != 0.0
        w_f = watch and cfg[e, kn.CFG_USE_F] != 0.0
        for i in range(n):
            for a in range(D):
                p = i * D + a
                if not (abs(y[e, ox + p] - y[e, a]) <= bound):
                    bad = True
                if w_u0 and not (abs(out[e, kn.OUT_U0, i, a] - u0[e, a]) <= bound):
                    bad = True
                if w_f0 and not (abs(out[e, kn.OUT_F0, i, a] - u0[e, D + a]) <= bound):
                    bad = True
                if w_f and not (abs(out[e, kn.OUT_F, i, a] - u0[e, 2 * D + p]) <= bound):
                    bad = True
                if not (scale * abs(u0[e, 2 * D + p]) <= lim):
                    bad = True
                if order == 2:
                    v0 = y[e, D + a]
                    vi = y[e, ov + p]
                    if not (abs(vi - v0) <= bound and scale * abs(vi) <= lim):
                        bad = True
                    if watch and not (abs(out[e, kn.OUT_V0, i, a] - v0) <= bound
                                      and abs(out[e, kn.OUT_V, i, a] - vi) <= bound):
                        bad = True
        for a in range(D):
            if not (scale * abs(u0[e, D + a]) <= lim and scale * abs(y[e, D + a]) <= lim):
                bad = True
        mean = 0.0
        noisy = kn.noisy_cfg(cfg[e])
        comm = kn.comm_cfg(cfg[e])
        g_u = cfg[e, kn.CFG_USE_U0] if watch else 0.0
        g_f0 = cfg[e, kn.CFG_USE_F0] if watch else 0.0
        g_v0 = 1.0 if watch else 0.0
        for i in range(n):
            bi = b[e, i]
            link = 1.0 if bi > 0.0 else 0.0
            ep = 0.0
            ev = 0.0
            eu = 0.0
            for a in range(D):
                p = i * D + a
                xi = y[e, ox + p]
                x0 = y[e, a]
                relx = 0.0
                relu = 0.0
                relf = 0.0
                relv = 0.0
                for q in range(K):
                    w = nbr_w[e, i, q]
                    if w == 0.0:
                        break
                    j = nbr_idx[e, i, q]
                    relx += w * (xi - y[e, ox + j * D + a])
                    if comm:  # the estimates as received (held, delayed, lost)
                        relu += w * (out[e, kn.OUT_U0, i, a] - g_u * rx[e, i, q, 0, a])
                        relf += w * (out[e, kn.OUT_F0, i, a] - g_f0 * rx[e, i, q, 1, a])
                        relv += w * (out[e, kn.OUT_V0, i, a] - g_v0 * rx[e, i, q, 2, a])
                    else:
                        relu += w * (out[e, kn.OUT_U0, i, a] - out[e, kn.OUT_U0, j, a])
                        relf += w * (out[e, kn.OUT_F0, i, a] - out[e, kn.OUT_F0, j, a])
                        relv += w * (out[e, kn.OUT_V0, i, a] - out[e, kn.OUT_V0, j, a])
                if noisy:  # what follower i measures (kn.fill_noise), as its controller
                    obs[e, i, a] = scale * (xi + nz[e, i, kn.NZ_X, a])
                    obs[e, i, D + a] = scale * (relx + nz[e, i, kn.NZ_RELN, a])
                    obs[e, i, 2 * D + a] = scale * bi * (xi - x0 + nz[e, i, kn.NZ_REL0, a])
                    obs[e, i, 3 * D + a] = scale * link * (x0 + nz[e, i, kn.NZ_X0, a])
                    obs[e, i, 4 * D + a] = scale * link * (u0[e, a] + nz[e, i, kn.NZ_U0, a])
                else:
                    obs[e, i, a] = scale * xi
                    obs[e, i, D + a] = scale * relx
                    obs[e, i, 2 * D + a] = scale * bi * (xi - x0)
                    obs[e, i, 3 * D + a] = scale * link * x0
                    obs[e, i, 4 * D + a] = scale * link * u0[e, a]
                obs[e, i, 5 * D + a] = scale * relu
                obs[e, i, 6 * D + a] = scale * relf
                if order == 2:
                    obs[e, i, 7 * D + a] = scale * relv
                obs[e, i, o_rows + a] = scale * out[e, kn.OUT_UREF, i, a]
                obs[e, i, o_rows + D + a] = scale * out[e, kn.OUT_U0, i, a]
                obs[e, i, o_rows + 2 * D + a] = scale * out[e, kn.OUT_F0, i, a]
                obs[e, i, o_rows + 3 * D + a] = scale * out[e, kn.OUT_F, i, a]
                obs[e, i, o_rows + 4 * D + a] = scale * out[e, kn.OUT_GAIN, i, a]
                if n_rows == 7:
                    obs[e, i, o_rows + 5 * D + a] = scale * out[e, kn.OUT_V0, i, a]
                    obs[e, i, o_rows + 6 * D + a] = scale * out[e, kn.OUT_V, i, a]
                ep += (xi - x0) ** 2
                if order == 2:
                    ev += (y[e, ov + p] - y[e, D + a]) ** 2
                eu += out[e, kn.OUT_U, i, a] ** 2
            obs[e, i, o_rows + n_rows * D] = link
            obs[e, i, o_rows + n_rows * D + 1] = tf
            terms[e, 0, i] = -w_pos * dt * ep
            terms[e, 1, i] = -w_vel * dt * ev
            terms[e, 2, i] = -w_u * dt * eu
            rew[e, i] = terms[e, 0, i] + terms[e, 1, i] + terms[e, 2, i]
            mean += rew[e, i]
        if shared:
            for i in range(n):
                rew[e, i] = mean / n
        # float32 safety: what the agents (and state()) see must fit float32 with room
        for i in range(n):
            if not (rew[e, i] >= -lim):
                bad = True
            for k in range(3):
                if not (terms[e, k, i] >= -lim):
                    bad = True
            for c in range(od):
                if not (abs(obs[e, i, c]) <= lim):
                    bad = True
        div[e] = bad
        if bad:  # never NaN / inf: clip what the agents see
            for i in range(n):
                if not (rew[e, i] >= -lim):
                    rew[e, i] = -lim
                for k in range(3):
                    if not (terms[e, k, i] >= -lim):
                        terms[e, k, i] = -lim
                for c in range(od):
                    v = obs[e, i, c]
                    if v != v:
                        obs[e, i, c] = 0.0
                    elif v > lim:
                        obs[e, i, c] = lim
                    elif v < -lim:
                        obs[e, i, c] = -lim


class Features:
    """Observation, reward, divergence and state functions bound to one :class:`Batch`.

    Parameters
    ----------
    batch : Batch
    duration : float or array (E,)
        Episode length(s) for the time fraction (re-read from each slot's scenario by
        :meth:`refresh`).
    obs_scale : float
        Multiplies every observation block (not the two scalars) and every state entry.
    w_pos, w_vel, w_u : float
        Reward weights (``w_vel`` is unused in first order).
    shared_reward : bool
        Replace each follower's reward by the team mean of its environment.
    obs_specs : bool
        Append the five :data:`SPEC_NAMES` entries to every observation: the noise
        standard deviations of the three measurement channels (times ``obs_scale``), the
        communication delay in seconds and the packet-loss probability of the slot's
        current scenario, as a follower's datasheets would state them (zeros with the axes
        off). Lets one policy tell a noisy or lossy episode from a clean one.
    divergence_bound : float
        A slot is *diverged* when the closed loop is unstable, not merely large: any
        non-finite value, a tracking error (``x_i - x_0``, and ``v_i - v_0`` in second
        order) or an estimation error (estimate minus the true quantity: ``u0``, ``f0``,
        ``f_i``, and ``v0``, ``v_i`` in second order; only the estimates the controller
        uses) beyond ``divergence_bound`` in magnitude, or an observation, reward or
        state entry beyond ``FLOAT32_SAFE`` (1e30, so that everything fits float32).
        Large but correct values (the paper's ramp ``f_i = c_i t`` over a long horizon,
        a leader far from the origin) do not count. Set it above the largest transient
        you accept (initial errors included: an initial state already beyond it is
        diverged at reset); at most ``MAX_DIVERGENCE_BOUND`` (1e15), and
        ``obs_scale * divergence_bound`` at most 1e30.
    """

    TERMS = ("reward_pos", "reward_vel", "reward_u")

    def __init__(self, batch, duration=1.0, obs_scale: float = 0.1, w_pos: float = 1.0,
                 w_vel: float = 0.1, w_u: float = 0.01, shared_reward: bool = False,
                 divergence_bound: float = 1e4, obs_specs: bool = False):
        self.batch = batch
        self.obs_specs = check_bool("obs_specs", obs_specs)
        self.obs_scale = check_positive("obs_scale", obs_scale)
        self.divergence_bound = check_positive("divergence_bound", divergence_bound,
                                               MAX_DIVERGENCE_BOUND)
        if self.obs_scale * self.divergence_bound > FLOAT32_SAFE:
            raise ConfigError(f"obs_scale: obs_scale * divergence_bound must be at most "
                              f"{FLOAT32_SAFE:g} so that observations fit float32, got "
                              f"{self.obs_scale:g} * {self.divergence_bound:g}")
        self.w_pos, self.w_vel, self.w_u = (check_nonneg("w_pos", w_pos), check_nonneg("w_vel", w_vel),
                                            check_nonneg("w_u", w_u))
        self.shared_reward = check_bool("shared_reward", shared_reward)
        E, n, D = batch.E, batch.n, batch.dim
        self.order = batch.order
        self.obs_dim = obs_dim(self.order, D, self.obs_specs)
        self._spec_at = obs_dim(self.order, D)  # first spec entry
        self._spec_mult = np.array([self.obs_scale] * 3 + [batch.dt, 1.0])
        self.duration = np.broadcast_to(np.asarray(duration, float), (E,)).copy()
        self._rows = np.array(_EST1 if self.order == 1 else _EST2)
        self.obs = np.zeros((E, n, self.obs_dim))
        self.rew = np.zeros((E, n))
        self.terms = np.zeros((E, 3, n))
        self.div = np.zeros(E, dtype=np.bool_)
        self._u0 = np.zeros((E, batch.C))  # true signals now: u0, f0, f_i channels
        self._u0_at = None  # step_idx at which _u0 was computed (None: stale)
        self.refresh()

    def refresh(self, e: int | None = None) -> None:
        """Re-read slot ``e``'s duration (all slots if None) after ``set_instance``."""
        b = self.batch
        self._u0_at = None  # a new instance has other signals
        for k in range(b.E) if e is None else (e,):
            inst = b.instances[k]
            if inst is not None:
                self.duration[k] = inst.scenario.duration

    def _true_signals(self) -> np.ndarray:
        """(E, C) true signal channels at the batch's current times, into ``_u0``."""
        b = self.batch
        _eval_u0(b.sig, b.n_sin, b.n_step, b.step_idx, b.dt, b.dim, self._u0, False)
        d = b.dim
        for e in b._callable:  # user callables (slow path): add their Python values
            for k, s in enumerate(b.instances[e].signals):
                if not isinstance(s, sg.Parametric):
                    self._u0[e, k * d:(k + 1) * d] += s(np.atleast_1d(b.step_idx[e] * b.dt), d)[0]
        self._u0_at = b.step_idx.copy()
        return self._u0

    def compute(self) -> None:
        """Fill ``obs``, ``rew``, ``terms`` and ``div`` at the batch's current state."""
        b = self.batch
        self._true_signals()
        args = (b.y, b.out, self._u0, b.step_idx, b.dt, self.duration, b.order, b.n, b.dim,
                b.nbr_idx, b.nbr_w, b.b, self.obs_scale, self.w_pos, self.w_vel, self.w_u,
                self.shared_reward, self.divergence_bound, self.obs, self.rew, self.terms,
                self.div, b.cfg)
        if b._axes_slots:  # some slot has a robustness axis on
            _compute_ax(*args, b.nz, b.rx)
        else:  # the paper's observation, nothing of the axes compiled or run
            _compute(*args)
        if self.obs_specs:  # constant over an episode; re-read: slots reset at any step
            self.obs[:, :, self._spec_at:] = (b.cfg[:, _SPEC_CFG] * self._spec_mult)[:, None, :]

    # -- convenience views (each recomputes) ---------------------------------------------
    def observe(self) -> np.ndarray:
        """(E, N, obs_dim) observations now (the reused buffer ``obs``)."""
        self.compute()
        return self.obs

    def reward(self):
        """Rewards (E, N) at the current state and a dict of their terms (each (E, N)).

        ``r_i = -(w_pos ||x_i - x_0||^2 + w_vel ||v_i - v_0||^2 + w_u ||u_i||^2) dt``,
        ``u_i`` the applied input at the end of the step (in direct mode the held action);
        the terms are the three (non-positive) contributions.
        """
        self.compute()
        return self.rew, {k: self.terms[:, j] for j, k in enumerate(self.TERMS)}

    def diverged(self) -> np.ndarray:
        """(E,) True where the slot diverged (criterion: see the class docstring)."""
        self.compute()
        return self.div

    # -- global state -----------------------------------------------------------------
    def state_dim(self) -> int:
        n, D = self.batch.n, self.batch.dim
        per = 2 if self.order == 2 else 1
        return per * D + per * n * D + (2 + n) * D + (4 if self.order == 1 else 6) * n * D + 1

    def state(self) -> np.ndarray:
        """(E, state_dim) privileged global state, scaled by ``obs_scale`` (time unscaled):
        x0, (v0,) x_1..N, (v_1..N,), true u0, f0, f_1..N, then every follower's
        hat u0, hat f0, hat f, d (, hat v0, hat v), then t / duration."""
        b, E, s = self.batch, self.batch.E, self.obs_scale
        parts = [b.block("x0")]
        if self.order == 2:
            parts.append(b.block("v0"))
        parts.append(b.block("x").reshape(E, -1))
        if self.order == 2:
            parts.append(b.block("v").reshape(E, -1))
        # the true signals compute() evaluated at this very time (the kernel's own sin,
        # not NumPy's: equal to 1 ulp), else evaluated now
        fresh = self._u0_at is not None and np.array_equal(self._u0_at, b.step_idx)
        parts.append(self._u0 if fresh else self._true_signals())
        parts.append(b.out[:, self._rows[1:]].reshape(E, -1))
        st = np.concatenate(parts, axis=1) * s
        return np.concatenate([st, (b.t / self.duration)[:, None]], axis=1)
