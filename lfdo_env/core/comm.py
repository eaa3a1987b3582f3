"""What followers measure and hear: measurement noise and the exchange of estimates
(delayed, lossy, attacked), with the counter-based random stream behind them. Robustness
axes, all off by default (docs/model.md, "Robustness axes"; the attacks:
docs/robustness.md, "Cyber attacks")."""

from __future__ import annotations

import numpy as np

from ._jit import jit
from .layout import (
    ATK_BYZ,
    CFG_ATK_FRAC,
    CFG_ATK_MAG,
    CFG_ATK_MODE,
    CFG_ATK_START,
    CFG_BYZ,
    CFG_BYZ_MAG,
    CFG_BYZ_MODE,
    CFG_DELAY,
    CFG_F0_RATE,
    CFG_LOSS,
    CFG_NOISE_REL,
    CFG_NOISE_U0,
    CFG_NOISE_X,
    CH_ATTACK,
    CH_BYZ,
    CH_LOSS,
    N_MSG,
    NZ_REL0,
    NZ_RELN,
    NZ_U0,
    NZ_X,
    NZ_X0,
    offsets,
)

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
def fill_noise(seed, step, ev):
    """The measurement noise of control step ``step`` of the environment ``ev`` (an
    :class:`~lfdo_env.core.layout.Env`) into ``ev.nz`` (N, N_NZ, D): n_k, drawn once per
    step, follower, channel (and neighbour, for the relative positions: each follower
    measures each neighbour separately) and axis, and held over the step (sample-and-hold
    at the control rate). Standard deviations: ``cfg[CFG_NOISE_X]`` own / leader position,
    ``CFG_NOISE_REL`` relative positions, ``CFG_NOISE_U0`` the heard leader input."""
    cfg, nz, nbr_idx, nbr_w = ev.cfg, ev.nz, ev.nbr_idx, ev.nbr_w
    sx = cfg[CFG_NOISE_X]
    sr = cfg[CFG_NOISE_REL]
    su = cfg[CFG_NOISE_U0]
    K = nbr_idx.shape[1]
    for i in range(ev.n):
        for a in range(ev.dim):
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


@jit(wrapper=False)
def send(y, k, ev, msg):
    """Every follower j sends its shared estimates (uh_j, hat f_{0,j}, hat v_{0,j}, as it
    computes them from its own, possibly noisy, measurement of x_0) into the ring slot
    ``k mod R`` of ``msg``."""
    D = ev.dim
    _, _, ou, _, ozv0, ozf0, _, _ = offsets(ev.n, D)
    slot = k % msg.shape[0]
    r0 = ev.cfg[CFG_F0_RATE]  # the f0 observer's rate (1 in the paper: exact products)
    for j in range(ev.n):
        for a in range(D):
            p = j * D + a
            x0j = y[a] + ev.nz[j, NZ_X0, a] if ev.noisy else y[a]
            msg[slot, j, 0, a] = y[ou + p]
            if ev.order == 1:  # (f0-estimation-first): hat f0_j = z_j + r0 b_j x0
                msg[slot, j, 1, a] = y[ozf0 + p] + r0 * ev.b[j] * x0j
                msg[slot, j, 2, a] = 0.0
            else:  # (v0-estimation), (f0-estimation-2nd-order): hat f0_j = z_j + r0 hat v0_j
                v0h = y[ozv0 + p] + ev.b[j] * x0j
                msg[slot, j, 1, a] = y[ozf0 + p] + r0 * v0h
                msg[slot, j, 2, a] = v0h


# attack modes (axes.ATTACK_MODES, index + 1)
_BIAS, _RAMP, _REPLAY, _RANDOM, _EXTERNAL = 1.0, 2.0, 3.0, 4.0, 5.0


@jit(wrapper=False)
def exchange(y, k, ev, seed, msg, dt):
    """Communication at the boundary t_k of control step ``k`` of one environment.

    Every follower sends (:func:`send`); every follower i then receives, from each
    neighbour slot q, the message that neighbour sent at step ``k - delay`` (``delay`` in
    whole control steps), unless that message is lost (probability ``cfg[CFG_LOSS]``,
    drawn per directed edge and sending step). ``ev.rx`` keeps the last value received
    (zeros, the initial estimates, before anything arrives); the kernel uses it over
    step k.

    Attacks act on what arrives (a lost message stays lost): on a link j -> i with
    ``ev.atk[i, j]`` set (a link attack, or j the Byzantine follower) and from step
    ``cfg[CFG_ATK_START]`` on, every entry of the message the kernel reads (hat u_{0,j},
    hat f_{0,j}, and hat v_{0,j} in second order) is, with magnitude ``m``: ``"bias"``
    the sent value + m; ``"ramp"`` + m (t_k - attack_start); ``"random"`` + m n, n a
    standard normal drawn per step, link (a Byzantine sender broadcasts one draw to all
    its receivers), entry and axis; ``"replay"``: the link keeps delivering what it
    delivered just before attack_start (a recorded message replayed, which the
    receiver's hold makes indistinguishable from a frozen sender); ``"external"`` (link
    attacks only, from t = 0): + ``ev.inj[entry, axis]``, written by the caller each step
    (the attacker agent of ``make_env(attacker=True)``).
    """
    send(y, k, ev, msg)
    m = k - int(ev.cfg[CFG_DELAY])
    if m < 0:
        return
    src = m % msg.shape[0]
    cfg = ev.cfg
    loss = cfg[CFG_LOSS]
    attacked = cfg[CFG_ATK_FRAC] > 0.0 or cfg[CFG_BYZ] > 0.0
    n_ch = 2 if ev.order == 1 else 3  # the message entries the kernel reads
    s0 = cfg[CFG_ATK_START]
    nbr_idx, nbr_w, rx = ev.nbr_idx, ev.nbr_w, ev.rx
    for i in range(ev.n):
        for q in range(nbr_idx.shape[1]):
            if nbr_w[i, q] == 0.0:
                break
            j = nbr_idx[i, q]
            if loss > 0.0 and rand_uniform(seed, m, i, CH_LOSS, j, 0) < loss:
                continue
            kind = ev.atk[i, j] if attacked else 0.0
            mode = 0.0
            byz = False
            if kind != 0.0:
                byz = kind == ATK_BYZ
                mode = cfg[CFG_BYZ_MODE] if byz else cfg[CFG_ATK_MODE]
                if mode != _EXTERNAL and k < s0:
                    mode = 0.0  # not yet
            if mode == _REPLAY:
                continue
            for c in range(N_MSG):
                for a in range(ev.dim):
                    v = msg[src, j, c, a]
                    if mode != 0.0 and c < n_ch:
                        mag = cfg[CFG_BYZ_MAG] if byz else cfg[CFG_ATK_MAG]
                        if mode == _BIAS:
                            v += mag
                        elif mode == _RAMP:
                            v += mag * ((k - s0) * dt)
                        elif mode == _RANDOM:
                            if byz:
                                v += mag * rand_normal(seed, k, j, CH_BYZ + c, 0, a)
                            else:
                                v += mag * rand_normal(seed, k, i, CH_ATTACK + c, j, a)
                        else:
                            v += ev.inj[c, a]
                    rx[i, q, c, a] = v


@jit(wrapper=False)
def step_axes(s_, e, ev, k):
    """Environment ``e`` at the start of control step ``k``: its noise sample n_k and the
    messages that arrive then (:func:`fill_noise`, :func:`exchange`); nothing when off."""
    if ev.noisy:
        fill_noise(s_.noise_seed[e], k, ev)
    if ev.comm:
        exchange(s_.y[e], k, ev, s_.noise_seed[e], s_.msg[e], s_.dt)
