"""Compiled family draws: a family reset of many environments without building a
:class:`~lfdo_env.core.scenario.Scenario` per environment.

:meth:`Family.sample <lfdo_env.envs.families.Family.sample>` followed by
:func:`~lfdo_env.core.system.instantiate` is the reference: it draws an episode's graph,
leader links, signals, initial states and robustness axes from the environment's
``np.random.Generator``, then validates everything (a Scenario, a Graph with its
eigenvalues, each signal's parameters) and formats labels. That costs 1.5-2.5 ms per
environment, while the draws themselves are a hundred random numbers.

:func:`draw_family` makes the SAME calls on the same Generator, in the same order, inside
one numba function (numba's ``Generator`` methods are NumPy's algorithms on the same bit
generator, so every number is bitwise the one NumPy draws; ``rng.choice`` and
``rng.dirichlet``, which numba lacks, are written out as NumPy computes them: Floyd's
sampling plus a shuffle, and normalised standard exponentials). :class:`FastReset` then
writes the batch's arrays for all reset environments at once (graph, links, signals,
config, initial state) and leaves the Scenario and Instance of each environment to be
built only when someone reads them (:class:`LazyList`): they are then exactly the objects
the reference builds. A family's ranges are validated once (its first draws go through the
reference path when the batch is built), so the draws need no validation; every drawn graph
still lets the leader reach every follower by construction (presets are connected, every
draw links at least one follower, :func:`~lfdo_env.core.graph.orient` keeps a spanning
forest), and :func:`_reach_ok` checks it anyway, compiled, for every drawn graph.

Covered: every family, so also ``random_digraph``'s draws, the SNR (std =
``CHANNEL_SCALE / SNR``), adversarial switching, whose schedule draws nothing (its first
graph is ``worst_graph`` at the initial state, :func:`_worst_at_start` with the same
operations; the later ones are the batch's, ``Batch._sync_graphs``, as on the reference
path), and the attack and nonlinear draws (``families._attack_draws``, then
``system.attack_mask`` after the noise seed; the batch's ``atk``, ``gdyn`` and their config
slots are written as ``Batch.set_instance`` writes them). A *base* scenario with an attack
or a nonlinear term on still takes the reference path (:func:`_params`).

``tests/test_fastdraw.py`` holds the fast path to the reference, bitwise, for every family.
"""

from __future__ import annotations

import numpy as np

from ..core import kernel as kn
from ..core import signals as sg
from ..core._jit import jit
from ..core.axes import ATTACK_MODES, AXES, FOLLOWER_TERMS
from ..core.layout import ATK_BYZ, ATK_LINK, AXIS_CFG
from ..core.system import Instance
from ..errors import GraphError
from .families import CHANNEL_SCALE, snr_noise

DRAW_VERSION = 2
"""Version of the family draws (``Family.sample`` + ``instantiate``, which this module
replicates bitwise for the families it covers); a change to what a seed draws must bump it.
1: the first families. 2 (issue 22, docs/robustness.md "Draw versions"): ``directed``
draws general digraphs (``random_digraph``), ``switching`` switches adversarially among
sparse graphs every 0.1-0.5 s, ``noisy`` draws a signal-to-noise ratio, ``uncertain-gain``
U(0.3, 1), ``hard`` became ``compound``; ``train``, ``heldout``, ``ood-*``, ``delayed``
and the attack and nonlinear families draw what they drew in version 1."""

_PRESET_CODE = {"paper": 0, "ring": 0, "line": 1, "star": 2, "complete": 3, "random": 4}
_N_TERMS = 3  # the families' smooth_random(n_terms=3)

# float parameters of draw_family, by index
(P_LEAD_LO, P_LEAD_HI, P_DIST_LO, P_DIST_HI, P_FR_LO, P_FR_HI, P_SPEED, P_RAMP, P_X, P_V,
 P_DWELL_LO, P_DWELL_HI, P_DT, P_NOISE_LO, P_NOISE_HI, P_LOSS_LO, P_LOSS_HI, P_GAIN_LO,
 P_GAIN_HI, P_SR_LO, P_SR_HI, P_ARC, P_W_LO, P_W_HI, P_SNR_LO, P_SNR_HI, P_AF_LO, P_AF_HI,
 P_AM_LO, P_AM_HI, P_AS_LO, P_AS_HI, P_BM_LO, P_BM_HI, P_BS_LO, P_BS_HI, N_P) = range(37)
# integer parameters, by index
(I_N, I_D, I_MAX_LINKS, I_DIRECTED, I_SWITCHING, I_NOISE, I_DELAY, I_DELAY_LO, I_DELAY_HI,
 I_LOSS, I_GAIN, I_N_STEPS, I_BASE_RANDOM, I_N_GRAPHS, I_DIGRAPH, I_DIGRAPH_W, I_SNR,
 I_ADVERSARIAL, I_ATTACK, I_BYZ, I_N_TERMS, N_I) = range(22)
# the attack and nonlinear draws (families._attack_draws) written into out_a, by index
(A_FRAC, A_MAG, A_START, A_BYZ, A_BYZ_MAG, N_A) = range(6)


@jit()
def _preset(code, n, rng, a):
    """``preset_adjacency`` into ``a`` (zeroed here), same draws for ``"random"``."""
    a[:] = 0.0
    if code == 0:  # ring / paper
        if n == 2:
            a[0, 1] = 1.0
            a[1, 0] = 1.0
        elif n > 2:
            for i in range(n):
                a[i, (i + 1) % n] = 1.0
                a[(i + 1) % n, i] = 1.0
    elif code == 1:  # line
        for i in range(n - 1):
            a[i, i + 1] = 1.0
            a[i + 1, i] = 1.0
    elif code == 2:  # star
        for i in range(1, n):
            a[0, i] = 1.0
            a[i, 0] = 1.0
    elif code == 3:  # complete
        for i in range(n):
            for j in range(n):
                if i != j:
                    a[i, j] = 1.0
    else:  # random: a random spanning tree, then edges with probability 0.3
        order = rng.permutation(n)
        for k in range(1, n):
            j = order[rng.integers(0, k)]
            a[order[k], j] = 1.0
            a[j, order[k]] = 1.0
        r = rng.random((n, n))
        for i in range(n):
            for j in range(i + 1, n):
                if r[i, j] < 0.3:
                    a[i, j] = 1.0
                    a[j, i] = 1.0


@jit()
def _choice(rng, n, k):
    """``rng.choice(n, size=k, replace=False)`` for n <= 10000: NumPy's Floyd sampling
    (its hash set only tests membership), then its shuffle of the k picks."""
    idx = np.empty(k, dtype=np.int64)
    for t in range(k):  # Floyd: j = n - k, ..., n - 1
        j = n - k + t
        val = rng.integers(0, j + 1)
        seen = False
        for u in range(t):
            if idx[u] == val:
                seen = True
        idx[t] = j if seen else val
    for i in range(k - 1, 0, -1):  # choice's own shuffle (Lemire draws, not shuffle's)
        j = rng.integers(0, i + 1)
        t = idx[j]
        idx[j] = idx[i]
        idx[i] = t
    return idx


@jit()
def _graph(rng, n, codes, max_links, a, links):
    """``Family._graph``: a preset drawn uniformly, then 1..max_links leader links drawn
    as ``rng.choice(n, size=k, replace=False)`` (NumPy's Floyd sampling + shuffle)."""
    code = codes[rng.integers(0, codes.shape[0])]
    _preset(code, n, rng, a)
    k = rng.integers(1, max_links + 1)
    idx = _choice(rng, n, k)
    links[:] = 0.0
    for t in range(k):
        links[idx[t]] = 1.0


@jit()
def _orient(a, links, rng, out):
    """:func:`lfdo_env.core.graph.orient` with an RNG, into ``out``."""
    n = a.shape[0]
    depth = np.full(n, -1, dtype=np.int64)
    parent = np.full(n, -1, dtype=np.int64)
    order = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        if links[i] > 0:
            order[m] = i
            depth[i] = 0
            m += 1
    k = 0
    while k < m:
        j = order[k]
        k += 1
        for i in range(n):
            if a[j, i] > 0 and depth[i] < 0:
                depth[i] = depth[j] + 1
                parent[i] = j
                order[m] = i
                m += 1
    out[:] = 0.0
    for i in range(n):
        for j in range(i + 1, n):
            if a[i, j] == 0.0:
                continue
            if parent[j] == i:
                out[j, i] = a[j, i]
            elif parent[i] == j:
                out[i, j] = a[i, j]
            elif rng.random() < 0.5:
                out[j, i] = a[j, i]
            else:
                out[i, j] = a[i, j]


@jit()
def _round_half_even(v):
    """Python's ``round(v)`` of a float (ties to even), as an int."""
    r = np.floor(v)
    f = v - r
    k = int(r)
    if f > 0.5 or (f == 0.5 and k % 2 == 1):
        k += 1
    return k


@jit()
def _uniform(rng, lo, hi):
    """``rng.uniform(lo, hi)``: ``lo + (hi - lo) * next_double`` (NumPy's formula)."""
    return lo + (hi - lo) * rng.random()


@jit()
def _digraph(rng, n, arc, weighted, w_lo, w_hi, a, links):
    """:func:`lfdo_env.core.graph.random_digraph` into ``a``, ``links``, its draws in its
    order: a permutation, the arborescence's parents, ``random((n, n))``, then (weighted)
    ``uniform(w_lo, w_hi, size=(n + 1, n))`` in C order."""
    perm = rng.permutation(n)
    links[:] = 0.0
    links[perm[0]] = 1.0
    a[:] = 0.0
    for k in range(1, n):
        a[perm[k], perm[rng.integers(0, k)]] = 1.0
    if n > 1:
        a[perm[0], perm[n - 1]] = 1.0
    r = rng.random((n, n))
    for i in range(n):
        for j in range(n):
            if i != j and a[i, j] == 0.0 and r[i, j] < arc:
                a[i, j] = 1.0
    if weighted:
        for i in range(n):  # a * w[:n]
            for j in range(n):
                a[i, j] = a[i, j] * _uniform(rng, w_lo, w_hi)
        for j in range(n):  # links * w[n]
            links[j] = links[j] * _uniform(rng, w_lo, w_hi)


@jit()
def _smooth(rng, rate, fr_lo, fr_hi, d, w, wt, sign, ph, amp):
    """``SmoothRandom(rate, 3, (fr_lo, fr_hi)).sample(rng, d)``: frequencies ``w`` (3,),
    Dirichlet weights, signs and phases (3, d) and the amplitudes (3, d)."""
    nt = w.shape[0]
    for m in range(nt):
        w[m] = _uniform(rng, fr_lo, fr_hi)
    for r in range(d):  # dirichlet(ones(3), size=d): row r = axis r, normalised gammas
        acc = 0.0
        for m in range(nt):
            wt[m, r] = rng.standard_exponential()
            acc = acc + wt[m, r]
        inv = 1.0 / acc
        for m in range(nt):
            wt[m, r] = wt[m, r] * inv
    for m in range(nt):  # choice([-1, 1], size=(3, d)): integers(0, 2)
        for r in range(d):
            sign[m, r] = -1.0 if rng.integers(0, 2) == 0 else 1.0
    two_pi = 2 * np.pi
    for m in range(nt):
        for r in range(d):
            ph[m, r] = 0.0 + (two_pi - 0.0) * rng.random()
    c = rate / np.sqrt(d)
    for m in range(nt):
        for r in range(d):
            amp[m, r] = sign[m, r] * wt[m, r] * c / w[m]


@jit()
def draw_family(rng, p, ip, codes, adj, links, slope, rates, x, v, sw, wt, sign, ph, amp,
                gain, sched, out_i, out_f, lib_i, lib_f, out_a, term, gdyn, atk):
    """One environment's draws of ``Family.sample(rng, base)`` then ``instantiate``, in
    their order. Writes ``adj`` (G, N, N), ``links`` (G, N), ``slope`` (N, d), ``rates``
    (N + 2,) (rate of u0, f0, f_1..f_N), ``x``, ``v`` (N + 1, d), the signals' ``sw``
    (N + 2, 3), ``wt``, ``sign``, ``ph``, ``amp`` (N + 2, 3, d), ``gain`` (N,), ``sched``
    (P,); ``out_i`` = (dwell steps, periods, delay steps, random axes), ``out_f`` =
    (noise std, packet loss, SNR); returns the
    noise seed (0 when no axis draws). The attack and nonlinear draws
    (``families._attack_draws``, after every other draw of the family): ``out_a`` (see
    ``A_*``; the start is the raw uniform of the last start drawn), per follower the
    term ``term`` (N,) (an index into the library ``lib_i`` (T, 4) = kernel id, number of
    drawn parameters, their slots; ``lib_f`` (T, 6) = the two slots' defaults, then each
    drawn parameter's range) and its ``gdyn`` row (N, 3); the attack mask ``atk`` (N, N)
    (``system.attack_mask``, after the noise seed)."""
    n, d = ip[I_N], ip[I_D]
    speed = p[P_SPEED]
    fr_lo, fr_hi = p[P_FR_LO], p[P_FR_HI]
    a0 = np.empty((n, n))
    _graph(rng, n, codes, ip[I_MAX_LINKS], a0, links[0])
    for i in range(n):
        for r in range(d):
            slope[i, r] = _uniform(rng, -p[P_RAMP], p[P_RAMP])
        rates[2 + i] = _uniform(rng, p[P_DIST_LO], p[P_DIST_HI]) * speed
    for i in range(n + 1):
        for r in range(d):
            x[i, r] = _uniform(rng, -p[P_X], p[P_X])
    for i in range(n + 1):
        for r in range(d):
            v[i, r] = _uniform(rng, -p[P_V], p[P_V])
    rates[0] = _uniform(rng, p[P_LEAD_LO], p[P_LEAD_HI]) * speed
    rates[1] = _uniform(rng, p[P_LEAD_LO], p[P_LEAD_HI]) * speed
    n_sw = ip[I_SWITCHING]
    tmp = np.empty((n, n))
    for g in range(1, n_sw + 1):
        _graph(rng, n, codes, ip[I_MAX_LINKS], adj[g], links[g])
    dwell = 0
    if n_sw:
        dwell = max(1, int(np.rint(_uniform(rng, p[P_DWELL_LO], p[P_DWELL_HI]) / p[P_DT])))
    if ip[I_DIGRAPH]:  # general digraphs (DRAW_VERSION 2), in place of orient
        w_on = ip[I_DIGRAPH_W] != 0
        _digraph(rng, n, p[P_ARC], w_on, p[P_W_LO], p[P_W_HI], adj[0], links[0])
        for g in range(1, n_sw + 1):
            _digraph(rng, n, p[P_ARC], w_on, p[P_W_LO], p[P_W_HI], adj[g], links[g])
    elif ip[I_DIRECTED]:
        _orient(a0, links[0], rng, adj[0])
        for g in range(1, n_sw + 1):
            tmp[:] = adj[g]
            _orient(tmp, links[g], rng, adj[g])
    else:
        adj[0] = a0
    noise = 0.0
    loss = 0.0
    delay = 0
    if ip[I_NOISE]:
        noise = _uniform(rng, p[P_NOISE_LO], p[P_NOISE_HI])
    snr = 0.0
    if ip[I_SNR]:  # std = CHANNEL_SCALE[c] / snr per channel (FastReset, _Episode)
        snr = _uniform(rng, p[P_SNR_LO], p[P_SNR_HI])
    if ip[I_DELAY]:
        delay = rng.integers(ip[I_DELAY_LO], ip[I_DELAY_HI] + 1)
    if ip[I_LOSS]:
        loss = _uniform(rng, p[P_LOSS_LO], p[P_LOSS_HI])
    if ip[I_GAIN]:
        for i in range(n):
            gain[i] = _uniform(rng, p[P_GAIN_LO], p[P_GAIN_HI])
    # families._attack_draws: link attack, Byzantine follower, nonlinear terms
    out_a[:] = 0.0
    out_a[A_BYZ] = -1.0
    if ip[I_ATTACK]:
        out_a[A_FRAC] = _uniform(rng, p[P_AF_LO], p[P_AF_HI])
        out_a[A_MAG] = _uniform(rng, p[P_AM_LO], p[P_AM_HI])
        out_a[A_START] = _uniform(rng, p[P_AS_LO], p[P_AS_HI])
    if ip[I_BYZ]:
        out_a[A_BYZ] = rng.integers(0, n)
        out_a[A_BYZ_MAG] = _uniform(rng, p[P_BM_LO], p[P_BM_HI])
        out_a[A_START] = _uniform(rng, p[P_BS_LO], p[P_BS_HI])
    gdyn[:] = 0.0
    term[:] = -1
    if ip[I_N_TERMS]:
        for i in range(n):
            t = rng.integers(0, ip[I_N_TERMS])
            term[i] = t
            gdyn[i, 0] = lib_i[t, 0]
            gdyn[i, 1] = lib_f[t, 0]
            gdyn[i, 2] = lib_f[t, 1]
            for q in range(lib_i[t, 1]):
                gdyn[i, 1 + lib_i[t, 2 + q]] = _uniform(rng, lib_f[t, 2 + 2 * q],
                                                        lib_f[t, 3 + 2 * q])
    # instantiate: u0, f0, f_1..f_N, then the switching schedule, then the noise seed
    for k in range(n + 2):
        _smooth(rng, rates[k], fr_lo, fr_hi, d, sw[k], wt[k], sign[k], ph[k], amp[k])
    periods = 0
    if n_sw:
        periods = -(-ip[I_N_STEPS] // dwell)
        if not ip[I_ADVERSARIAL]:  # adversarial: no draw (worst graph, FastReset)
            for q in range(periods):
                sched[q] = rng.integers(0, n_sw + 1)
    # the axes that draw (noise, packet loss): the family's draw, else the base's value
    # (I_BASE_RANDOM bit 0: the base's noise is on, bit 1: its packet loss)
    noise_on = noise > 0 if ip[I_NOISE] else (ip[I_BASE_RANDOM] & 1) != 0
    if ip[I_SNR]:
        noise_on = snr > 0
    loss_on = loss > 0 if ip[I_LOSS] else (ip[I_BASE_RANDOM] & 2) != 0
    attacked = out_a[A_FRAC] > 0 or out_a[A_BYZ] >= 0
    random_axes = noise_on or loss_on or attacked
    seed = np.int64(0)
    if random_axes:
        seed = rng.integers(np.int64(1), np.int64(9223372036854775807), endpoint=True)
    atk[:] = 0.0
    if attacked:  # system.attack_mask: over the union of the episode's graphs
        union = np.zeros((n, n), dtype=np.bool_)
        for g in range(n_sw + 1):
            for i in range(n):
                for j in range(n):
                    if adj[g, i, j] > 0:
                        union[i, j] = True
        if out_a[A_FRAC] > 0:
            n_links = 0
            for i in range(n):
                for j in range(n):
                    if union[i, j]:
                        n_links += 1
            m = max(1, _round_half_even(out_a[A_FRAC] * n_links))
            pick = _choice(rng, n_links, m)
            q = 0
            for i in range(n):  # np.argwhere: row-major
                for j in range(n):
                    if union[i, j]:
                        for u in range(m):
                            if pick[u] == q:
                                atk[i, j] = ATK_LINK
                        q += 1
        if out_a[A_BYZ] >= 0:
            z = int(out_a[A_BYZ])
            for i in range(n):
                if union[i, z]:
                    atk[i, z] = ATK_BYZ
    out_i[0] = dwell
    out_i[1] = periods
    out_i[2] = delay
    out_i[3] = 1 if random_axes else 0
    out_f[0] = noise
    out_f[1] = loss
    out_f[2] = snr
    return seed


_DRAWING_AXES = {"noise_std", "packet_loss", "attack_fraction", "byzantine"}
"""The axes that draw random numbers when on, as of this module: draw_family knows them
all (the attack axes as a family draws them)."""
_REFERENCE_ONLY = ("attack_fraction", "byzantine", "follower_dynamics")
"""Axes that a *base* scenario with them on sends to the reference path (draw_family fills
the attack mask and the nonlinear terms only from a family's own draws)."""


_BASE_ONLY = ("gain_dead_zone", "gain_leak", "input_limit", "anti_windup")
"""Axes no family draws on the fast path: their config slots come from the base scenario
(``FastReset``'s shared row), and one on in the base turns on the axes variant."""


def _library(fam, base):
    """``_attack_draws``' term library for the base's order, as draw_family's ``lib_i``,
    ``lib_f``, and the entries themselves (name, params)."""
    lib = [t for t in (fam.nonlinear or ()) if base.order in t[2]
           and (base.order == 2 or not FOLLOWER_TERMS[t[0]][2])]
    lib_i = np.zeros((max(1, len(lib)), 4), dtype=np.int64)
    lib_f = np.zeros((max(1, len(lib)), 6))
    for t, (name, params, _) in enumerate(lib):
        tid, defaults, _ = FOLLOWER_TERMS[name]
        names = list(defaults)
        if len(params) > 2 or any(k not in names for k, _ in params):
            return None  # what _term would reject: the reference path says so
        lib_i[t, 0], lib_i[t, 1] = tid, len(params)
        lib_f[t, : len(names)] = [float(defaults[k]) for k in names]
        for q, (k, (lo, hi)) in enumerate(params):
            lib_i[t, 2 + q] = names.index(k)
            lib_f[t, 2 + 2 * q], lib_f[t, 3 + 2 * q] = float(lo), float(hi)
    return lib_i, lib_f, lib


def _params(fam, base):
    """(float params, int params, preset codes) of ``fam`` on ``base`` for draw_family,
    or None where the fast path does not apply (the reference path draws instead)."""
    if any(g not in _PRESET_CODE for g in fam.graphs):
        return None
    if {ax.field for ax in AXES if ax.draws} != _DRAWING_AXES:
        return None  # a new drawing axis: teach draw_family first
    lib = _library(fam, base)
    if lib is None:
        return None
    if fam.switching and fam.switching_mode not in ("random", "adversarial"):
        return None  # a schedule mode draw_family does not know
    if any(ax.on(base.axis_value(ax.field)) for ax in AXES if ax.field in _REFERENCE_ONLY):
        return None  # an attacked or nonlinear base: its arrays come from instantiate
    if fam.input_limit is not None:
        return None  # saturated's limit reads the realised signals (families._limit_draw)
    p = np.zeros(N_P)
    ip = np.zeros(N_I, dtype=np.int64)
    sp = fam.speed
    fr = (fam.freq_range[0] * sp, fam.freq_range[1] * sp)
    p[P_LEAD_LO], p[P_LEAD_HI] = map(float, fam.leader_rate)
    p[P_DIST_LO], p[P_DIST_HI] = map(float, fam.disturbance_rate)
    p[P_FR_LO], p[P_FR_HI] = map(float, fr)
    p[P_SPEED], p[P_RAMP] = float(sp), float(fam.ramp_slope)
    p[P_X], p[P_V] = float(fam.x_range), float(fam.v_range)
    p[P_DWELL_LO], p[P_DWELL_HI] = map(float, fam.dwell_range)
    p[P_DT] = float(base.dt)
    ip[I_N], ip[I_D] = fam.n_followers, base.dim
    ip[I_MAX_LINKS] = fam.max_leader_links
    ip[I_DIRECTED] = 1 if fam.directed else 0
    ip[I_SWITCHING] = fam.switching
    ip[I_ADVERSARIAL] = 1 if fam.switching_mode == "adversarial" else 0
    if fam.digraph is not None:
        ip[I_DIGRAPH] = 1
        p[P_ARC] = float(fam.digraph)
        if fam.digraph_weights is not None:
            ip[I_DIGRAPH_W] = 1
            p[P_W_LO], p[P_W_HI] = map(float, fam.digraph_weights)
    if fam.noise_snr is not None:
        ip[I_SNR] = 1
        p[P_SNR_LO], p[P_SNR_HI] = map(float, fam.noise_snr)
    ip[I_N_STEPS] = base.n_steps
    if fam.attack is not None:
        _, frac, mag, start = fam.attack
        ip[I_ATTACK] = 1
        p[P_AF_LO], p[P_AF_HI] = map(float, frac)
        p[P_AM_LO], p[P_AM_HI] = map(float, mag)
        p[P_AS_LO], p[P_AS_HI] = map(float, start)
    if fam.byzantine is not None:
        _, mag, start = fam.byzantine
        ip[I_BYZ] = 1
        p[P_BM_LO], p[P_BM_HI] = map(float, mag)
        p[P_BS_LO], p[P_BS_HI] = map(float, start)
    ip[I_N_TERMS] = len(lib[2])
    if fam.noise_range is not None:
        ip[I_NOISE] = 1
        p[P_NOISE_LO], p[P_NOISE_HI] = map(float, fam.noise_range)
    if fam.delay_steps is not None:
        ip[I_DELAY] = 1
        ip[I_DELAY_LO], ip[I_DELAY_HI] = fam.delay_steps
    if fam.loss_range is not None:
        ip[I_LOSS] = 1
        p[P_LOSS_LO], p[P_LOSS_HI] = map(float, fam.loss_range)
    if fam.gain_range is not None:
        ip[I_GAIN] = 1
        p[P_GAIN_LO], p[P_GAIN_HI] = map(float, fam.gain_range)
    ip[I_BASE_RANDOM] = ((1 if np.any(base.noise_vec > 0) else 0)
                         | (2 if base.axis_value("packet_loss") > 0 else 0))
    ip[I_N_GRAPHS] = 1 + fam.switching
    codes = np.array([_PRESET_CODE[g] for g in fam.graphs], dtype=np.int64)
    return p, ip, codes, lib


class Draws:
    """Per-environment buffers of :func:`draw_family` for ``E`` environments drawing
    from ``family`` (a Family or a Mixture of them) on ``base``; ``ok`` is False where
    the fast path does not apply."""

    def __init__(self, family, base, E: int):
        members = getattr(family, "members", None)
        self.mixture = members is not None
        self.members = tuple(members) if self.mixture else (family,)
        self.base = base
        self.params = [_params(f, base) for f in self.members]
        self.ok = all(pr is not None for pr in self.params)
        if not self.ok:
            return
        n, d = self.members[0].n_followers, base.dim
        G = 1 + max(f.switching for f in self.members)
        P = 1
        for f in self.members:
            if f.switching:
                lo = max(1, int(np.rint(float(f.dwell_range[0]) / base.dt)))
                P = max(P, -(-base.n_steps // lo))
        self.n, self.d, self.G, self.P = n, d, G, P
        self.adj = np.zeros((E, G, n, n))
        self.links = np.zeros((E, G, n))
        self.slope = np.zeros((E, n, d))
        self.rates = np.zeros((E, n + 2))
        self.x = np.zeros((E, n + 1, d))
        self.v = np.zeros((E, n + 1, d))
        self.sw = np.zeros((E, n + 2, _N_TERMS))
        shape = (E, n + 2, _N_TERMS, d)
        self.wt, self.sign, self.ph, self.amp = (np.zeros(shape) for _ in range(4))
        self.gain = np.ones((E, n))
        self.sched = np.zeros((E, P), dtype=np.int64)
        self.out_i = np.zeros((E, 4), dtype=np.int64)
        self.out_f = np.zeros((E, 3))
        self.seed = np.zeros(E, dtype=np.uint64)
        self.out_a = np.zeros((E, N_A))
        self.term = np.zeros((E, n), dtype=np.int64)
        self.gdyn = np.zeros((E, n, 3))
        self.atk = np.zeros((E, n, n))
        self.member = np.zeros(E, dtype=np.int64)

    def draw(self, e: int, rng) -> None:
        """Environment ``e``'s draws from ``rng`` into slot ``e`` of the buffers."""
        m = int(rng.integers(len(self.members))) if self.mixture else 0
        self.member[e] = m
        p, ip, codes, (lib_i, lib_f, _) = self.params[m]
        self.gain[e] = 1.0
        self.seed[e] = draw_family(rng, p, ip, codes, self.adj[e], self.links[e],
                                   self.slope[e], self.rates[e], self.x[e], self.v[e],
                                   self.sw[e], self.wt[e], self.sign[e], self.ph[e],
                                   self.amp[e], self.gain[e], self.sched[e], self.out_i[e],
                                   self.out_f[e], lib_i, lib_f, self.out_a[e], self.term[e],
                                   self.gdyn[e], self.atk[e])


# -- the batch's arrays, for every reset environment at once ---------------------------
@jit()
def _pad_graphs(adj, es, n_graphs, nbr_idx, nbr_w, sw_idx, sw_w, first):
    """Padded neighbour lists (ascending j with ``a_ij > 0``, weight ``a_ij``, zeros
    after) of environment ``es[m]``'s graph ``first[m]`` into ``nbr_idx/nbr_w[es[m]]``
    and, when ``sw_idx`` has room for graphs (switching), of each of its graphs into
    ``sw_idx/sw_w[es[m], g]``."""
    n = adj.shape[2]
    for m in range(es.shape[0]):
        e = es[m]
        nbr_idx[e] = 0
        nbr_w[e] = 0.0
        g0 = first[m]
        for i in range(n):
            c = 0
            for j in range(n):
                if adj[m, g0, i, j] > 0:
                    nbr_idx[e, i, c] = j
                    nbr_w[e, i, c] = adj[m, g0, i, j]
                    c += 1
        if n_graphs[m] > 1:
            sw_idx[e] = 0
            sw_w[e] = 0.0
            for g in range(n_graphs[m]):
                for i in range(n):
                    c = 0
                    for j in range(n):
                        if adj[m, g, i, j] > 0:
                            sw_idx[e, g, i, c] = j
                            sw_w[e, g, i, c] = adj[m, g, i, j]
                            c += 1


@jit()
def _reach_ok(adj, links, n_graphs):
    """Every graph of every drawn environment lets the leader reach every follower (row i
    of ``adj`` lists what i hears; undirected graphs are symmetric)."""
    n = adj.shape[2]
    seen = np.empty(n, dtype=np.bool_)
    stack = np.empty(n, dtype=np.int64)
    for m in range(adj.shape[0]):
        for g in range(n_graphs[m]):
            top = 0
            for i in range(n):
                seen[i] = links[m, g, i] > 0
                if seen[i]:
                    stack[top] = i
                    top += 1
            count = top
            while top:
                top -= 1
                j = stack[top]
                for i in range(n):
                    if not seen[i] and adj[m, g, i, j] > 0:
                        seen[i] = True
                        stack[top] = i
                        top += 1
                        count += 1
            if count < n:
                return False
    return True


def _worst_at_start(adj, links, x, n_graphs) -> np.ndarray:
    """:func:`~lfdo_env.core.system.worst_graph` of each drawn environment at its initial
    state (what ``instantiate`` puts in an adversarial schedule), vectorised with the same
    operations: ``H = (diag(rowsum A) - A) + diag(b)``, ``e = x_i - x_0``, score
    ``sum(e * (H @ e))`` over the (N, D) block (matmul per graph, one pairwise sum over
    the contiguous block), the lowest index on ties; graphs past an environment's own set
    are never picked. ``adj`` (M, G, N, N), ``links`` (M, G, N), ``x`` (M, N + 1, D)."""
    score = _start_scores(adj, links, x)
    score[np.arange(adj.shape[1])[None, :] >= n_graphs[:, None]] = np.inf
    return np.argmin(score, axis=1)


def _start_scores(adj, links, x) -> np.ndarray:
    """(M, G) ``worst_graph``'s scores ``sum(e * (H_g @ e))`` at the initial states."""
    n = adj.shape[2]
    eye = np.eye(n)
    lap = eye * adj.sum(axis=3)[..., None, :] - adj  # Graph.laplacian: diag(rowsum) - A
    h = lap + eye * links[..., None, :]  # Graph.h_matrix: L + diag(b)
    e = x[:, 1:] - x[:, :1]  # (M, N, D)
    he = np.matmul(h, e[:, None])  # (M, G, N, D), one matmul per graph
    return np.ascontiguousarray(e[:, None] * he).sum(axis=(2, 3))


@jit()
def _max_degree(adj, n_graphs):
    k = 1
    for m in range(adj.shape[0]):
        for g in range(n_graphs[m]):
            for i in range(adj.shape[2]):
                c = 0
                for j in range(adj.shape[3]):
                    if adj[m, g, i, j] > 0:
                        c += 1
                k = max(k, c)
    return k


@jit()
def _observe_paper(s_, es):
    for m in range(es.shape[0]):
        kn.observe(s_, es[m])


@jit()
def _observe_axes(s_, es):
    for m in range(es.shape[0]):
        kn.observe_axes(s_, es[m])


class _Episode:
    """One environment's drawn episode (slot ``e`` of a :class:`Draws`), its Scenario and
    Instance built on first use, as ``Family.sample`` + ``instantiate`` build them. The
    environment's next reset overwrites slot ``e`` and replaces this episode in the lists
    at once, so it never reads another episode's numbers."""

    __slots__ = ("member", "m", "base", "e", "data", "_scenario", "_instance")

    def __init__(self, draws: Draws, e: int):
        self.m = int(draws.member[e])
        self.member = draws.members[self.m]
        self.base = draws.base
        self.data = draws
        self.e = e
        self._scenario = None
        self._instance = None

    def _get(self, k):
        return getattr(self.data, k)[self.e].copy()

    @property
    def scenario(self):
        if self._scenario is None:
            self._scenario = self._build_scenario()
        return self._scenario

    @property
    def instance(self):
        if self._instance is None:
            self._instance = self._build_instance()
        return self._instance

    def _build_scenario(self):
        fam, base = self.member, self.base
        adj, links, rates = self._get("adj"), self._get("links"), self._get("rates")
        slope, out_i, out_f = self._get("slope"), self._get("out_i"), self._get("out_f")
        fr = (fam.freq_range[0] * fam.speed, fam.freq_range[1] * fam.speed)

        def smooth(rate):
            return sg.smooth_random(float(rate), n_terms=_N_TERMS, freq_range=fr)

        n = fam.n_followers
        follower = tuple(sg.ramp(slope[i]) + smooth(rates[2 + i]) for i in range(n))
        axes = dict(directed=False, switching=None, switching_dwell=None,
                    switching_mode="cycle")
        if fam.switching:
            axes.update(switching_dwell=int(out_i[0]) * base.dt,
                        switching_mode=fam.switching_mode,
                        switching=[{"graph": adj[g], "leader_links": links[g]}
                                   for g in range(1, fam.switching + 1)])
        if fam.directed or fam.digraph is not None:
            axes["directed"] = True
        if fam.noise_range is not None:
            axes["noise_std"] = float(out_f[0])
        if fam.noise_snr is not None:
            axes["noise_std"] = snr_noise(float(out_f[2]))
        if fam.delay_steps is not None:
            axes["delay"] = int(out_i[2]) * base.dt
        if fam.loss_range is not None:
            axes["packet_loss"] = float(out_f[1])
        if fam.gain_range is not None:
            axes["input_gain"] = self._get("gain")
        out_a = self._get("out_a")
        start = round(float(out_a[A_START]) / base.dt) * base.dt  # families._start
        if fam.attack is not None:
            axes.update(attack_fraction=float(out_a[A_FRAC]), attack_mode=fam.attack[0],
                        attack_magnitude=float(out_a[A_MAG]), attack_start=start)
        if fam.byzantine is not None:
            axes.update(byzantine=int(out_a[A_BYZ]), byzantine_mode=fam.byzantine[0],
                        byzantine_magnitude=float(out_a[A_BYZ_MAG]), attack_start=start)
        if fam.nonlinear is not None:
            lib = self.data.params[self.m][3][2]
            term, gdyn = self._get("term"), self._get("gdyn")
            terms = []
            for i in range(n if lib else 0):
                name, params, _ = lib[int(term[i])]
                names = list(FOLLOWER_TERMS[name][1])
                terms.append({"name": name, **{k: float(gdyn[i, 1 + names.index(k)])
                                               for k, _ in params}})
            axes["follower_dynamics"] = terms or None
        return base.replace(
            name=f"{base.name}/{fam.name}", graph=adj[0], n_followers=None,
            leader_links=links[0], leader_input=smooth(rates[0]),
            leader_disturbance=smooth(rates[1]), follower_disturbances=follower,
            x_init=self._get("x"), v_init=self._get("v"), **axes)

    def _build_instance(self):
        sc = self.scenario
        d = sc.dim
        sw, amp, ph = self._get("sw"), self._get("amp"), self._get("ph")
        raw = (sc.leader_input, sc.leader_disturbance) + tuple(sc.follower_disturbances)
        signals = []
        for k, s in enumerate(raw):
            tmpl = s if isinstance(s, sg.SmoothRandom) else s.terms[1]
            sampled = sg.Parametric(
                const=np.full(1, float(tmpl.offset)),
                sines=tuple((amp[k, m], float(sw[k, m]), ph[k, m]) for m in range(_N_TERMS)),
                label=f"smooth_random(rate={tmpl.rate:g}, sampled)")
            signals.append(sampled if s is tmpl else sg._merge([s.terms[0], sampled], d))
        schedule = None
        graph = sc.graph_obj
        if sc.dwell_steps is not None:
            schedule = self._get("sched")[: int(self._get("out_i")[1])].astype(np.int64)
            schedule.setflags(write=False)
            graph = sc.graphs[schedule[0]]
        attack = None
        if sc.attacked:
            attack = self._get("atk")
            attack.setflags(write=False)
        return Instance(sc, graph, tuple(signals), sc.x_init_arr, sc.v_init_arr, schedule,
                        int(self._get("seed")), attack)


class _Lazy:
    __slots__ = ("episode", "what")

    def __init__(self, episode: _Episode, what: str):
        self.episode, self.what = episode, what

    def build(self):
        return getattr(self.episode, self.what)


class LazyList(list):
    """A list whose entries may be :class:`_Lazy`: built (and stored) when read."""

    def __getitem__(self, i):
        v = list.__getitem__(self, i)
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        if isinstance(v, _Lazy):
            v = v.build()
            list.__setitem__(self, i, v)
        return v

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]


class FastReset:
    """Family resets of a :class:`~lfdo_env.envs.batched.BatchedEnv`'s batch, all reset
    environments in one pass (see the module doc). Built after the batch (whose first
    draws, through the reference path, fixed its shapes); ``ok`` False: not applicable."""

    def __init__(self, benv):
        self.benv = benv
        b = benv.batch
        base = benv.base_scenario
        self.draws = Draws(benv.family, base, benv.E)
        self.ok = self.draws.ok and b.n == self.draws.n
        if not self.ok:
            return
        # what every family draw shares: slot 0's config row (the reference built it) with
        # every axis slot set from the base; the family's axes are written per draw
        sc0 = b.instances[0].scenario
        self.cfg = b.cfg[0].copy()
        n, dt = b.n, base.dt
        resolved = {ax.field: ax.resolve(getattr(base, ax.field), n, dt)[1] for ax in AXES}
        for ax in AXES:
            if ax.slots:
                self.cfg[[AXIS_CFG[k] for k in ax.slots]] = ax.values(resolved[ax.field])
        self.base_on = {ax.field: ax.on(resolved[ax.field]) for ax in AXES}
        self.base_gain = np.asarray(resolved["input_gain"], dtype=float)
        self.tau = sc0.tau_vec.copy()
        self.l = float(sc0.l)
        self.duration = float(base.duration)
        self.n_steps = base.n_steps
        self.noise_slots = [AXIS_CFG[k] for k in ("noise_x", "noise_rel", "noise_u0")]
        self.scales = np.array([CHANNEL_SCALE[c] for c in ("position", "relative",
                                                           "leader_input")])
        self.f0_rate = float(sc0.f0_rate)
        self.dt = float(base.dt)

    def reset(self, es: np.ndarray) -> None:
        """Reset the environments ``es`` (int64 indices, distinct) from their RNGs."""
        benv, b, D = self.benv, self.benv.batch, self.draws
        rngs = benv._rngs
        for e in es.tolist():
            D.draw(e, rngs[e])
        M = len(es)
        mem = D.member[es]
        sw_n = np.array([f.switching for f in D.members], dtype=np.int64)[mem]
        n_graphs = 1 + sw_n
        adj, links = D.adj[es], D.links[es]
        if not _reach_ok(adj, links, n_graphs):  # pragma: no cover - impossible by construction
            raise GraphError("family: a drawn graph leaves a follower unreached from the leader")
        adv_f = np.array([f.switching > 0 and f.switching_mode == "adversarial"
                          for f in D.members])
        adv = adv_f[mem]
        if adv.any():  # instantiate: period 0's worst graph at the initial state, no draw
            ea = es[adv]
            w0 = _worst_at_start(adj[adv], links[adv], D.x[ea], n_graphs[adv])
            for e, w, per in zip(ea.tolist(), w0.tolist(), D.out_i[ea, 1].tolist(),
                                 strict=True):
                D.sched[e, :per] = w
        out_i, out_f = D.out_i[es], D.out_f[es]
        switching = sw_n > 0
        sched0 = np.where(switching, D.sched[es, 0], 0)
        # graphs (the graph active first: schedule[0] for a switching draw)
        b.reserve(neighbours=_max_degree(adj, n_graphs))
        if switching.any():
            sw = b.switching_stacks(int(n_graphs.max()), int(out_i[switching, 1].max()))
            sw_idx, sw_w = sw["idx"], sw["w"]
        else:
            sw_idx = np.zeros((b.E, 1, b.n, 1), dtype=np.int64)
            sw_w = np.zeros((b.E, 1, b.n, 1))
        _pad_graphs(adj, es, n_graphs, b.nbr_idx, b.nbr_w, sw_idx, sw_w, sched0)
        bl = links[np.arange(M), sched0]
        b.b[es] = bl
        b.tau[es] = self.tau
        # config: the shared row, then the family's axes
        cfg = np.repeat(self.cfg[None], M, axis=0)
        gain = np.repeat(self.base_gain[None], M, axis=0)
        on = np.zeros(M, dtype=bool)
        for f_id, fam in enumerate(D.members):
            sel = mem == f_id
            if not sel.any():
                continue
            noise_on, delay_on = self.base_on["noise_std"], self.base_on["delay"]
            loss_on, gain_on = self.base_on["packet_loss"], self.base_on["input_gain"]
            if fam.noise_range is not None:
                cfg[np.ix_(sel, self.noise_slots)] = out_f[sel, 0][:, None]
                noise_on = out_f[sel, 0] > 0
            if fam.noise_snr is not None:  # snr_noise: CHANNEL_SCALE[c] / SNR
                std = self.scales[None, :] / out_f[sel, 2][:, None]
                cfg[np.ix_(sel, self.noise_slots)] = std
                noise_on = (std > 0).any(axis=1)
            if fam.delay_steps is not None:
                cfg[sel, AXIS_CFG["delay"]] = out_i[sel, 2]
                delay_on = out_i[sel, 2] > 0
            if fam.loss_range is not None:
                cfg[sel, AXIS_CFG["loss"]] = out_f[sel, 1]
                loss_on = out_f[sel, 1] > 0
            if fam.gain_range is not None:
                gain[sel] = D.gain[es[sel]]
                gain_on = (D.gain[es[sel]] != 1.0).any(axis=1)
            attack_on = False  # the base's attack and nonlinear axes are off (_params)
            out_a = D.out_a[es[sel]]
            # families._start, then the attack_start axis: whole control steps
            start = np.rint(np.rint(out_a[:, A_START] / self.dt) * self.dt / self.dt)
            if fam.attack is not None:
                cfg[sel, AXIS_CFG["atk_frac"]] = out_a[:, A_FRAC]
                cfg[sel, AXIS_CFG["atk_mode"]] = ATTACK_MODES.index(fam.attack[0]) + 1
                cfg[sel, AXIS_CFG["atk_mag"]] = out_a[:, A_MAG]
                cfg[sel, AXIS_CFG["atk_start"]] = start
                attack_on = out_a[:, A_FRAC] > 0
            if fam.byzantine is not None:
                cfg[sel, AXIS_CFG["byz"]] = out_a[:, A_BYZ] + 1
                cfg[sel, AXIS_CFG["byz_mode"]] = ATTACK_MODES.index(fam.byzantine[0]) + 1
                cfg[sel, AXIS_CFG["byz_mag"]] = out_a[:, A_BYZ_MAG]
                cfg[sel, AXIS_CFG["atk_start"]] = start
                attack_on = attack_on | (out_a[:, A_BYZ] >= 0)
            if fam.nonlinear is not None:
                nonlin = (D.gdyn[es[sel], :, 0] != 0.0).any(axis=1)
                cfg[sel, AXIS_CFG["nonlin"]] = nonlin.astype(float)
                attack_on = attack_on | nonlin
            on[sel] = (noise_on | np.asarray(delay_on) | loss_on | gain_on | attack_on
                       | any(self.base_on[f] for f in _BASE_ONLY))
        cfg[:, kn.CFG_AXES] = on.astype(float)
        b.cfg[es] = cfg
        b.gain[es] = gain
        b.atk[es] = D.atk[es]  # zeros unless the family attacks (system.attack_mask)
        b.gdyn[es] = D.gdyn[es]  # zeros: linear, unless the family draws terms
        b.noise_seed[es] = D.seed[es]
        b.set_axes(es, on)
        el = es.tolist()
        # signals: u0, f0, f_1..f_N, each 3 sines on every axis (signals.pack's layout)
        b.reserve(ring=int(cfg[:, AXIS_CFG["delay"]].max()) + 1, sine_terms=_N_TERMS)
        d = b.dim
        sig = np.zeros((M, n_ch := D.n + 2, d, b.sig.shape[2]))
        slope = (0.0 + D.slope[es]) + 0.0  # ramp + smooth_random, merged as _merge does
        sig[:, 2:, :, 1] = slope
        sig[:, :, :, 2:2 + 3 * _N_TERMS:3] = D.amp[es].transpose(0, 1, 3, 2)
        sig[:, :, :, 3:3 + 3 * _N_TERMS:3] = D.sw[es][:, :, None, :]
        sig[:, :, :, 4:4 + 3 * _N_TERMS:3] = D.ph[es].transpose(0, 1, 3, 2)
        b.sig[es] = sig.reshape(M, n_ch * d, -1)
        b.forget_callables(es)
        # switching schedules
        if switching.any():
            es_sw = es[switching]
            sw["b"][es_sw] = 0.0
            sw["b"][es_sw, : links.shape[1]] = links[switching]
            P = int(out_i[switching, 1].max())
            sw["sched"][es_sw, :P] = D.sched[es_sw, :P]  # past plen: never read
            sw["plen"][es_sw] = out_i[switching, 1]
            sw["dwell"][es_sw] = out_i[switching, 0]
            sw["cur"][es_sw] = sched0[switching]
            sw["n_g"][es_sw] = n_graphs[switching]
            sw["adv"][es_sw] = adv[switching]
        b.set_switching(es, switching)
        # initial state (Batch.reset_state, every estimate zero)
        sl = b.slices
        y = np.zeros((M, b.S))
        x, v = D.x[es], D.v[es]
        x0 = x[:, 0]
        y[:, sl["x0"]] = x0
        y[:, sl["x"]] = x[:, 1:].reshape(M, -1)
        if b.order == 2:
            zb = (-bl[:, :, None] * x0[:, None, :]).reshape(M, -1)
        else:  # Batch.reset_state: -(f0_rate * b) x0
            zb = (-(self.f0_rate * bl)[:, :, None] * x0[:, None, :]).reshape(M, -1)
        zl = (-self.l * x[:, 1:]).reshape(M, -1)
        if b.order == 2:
            y[:, sl["v0"]] = v[:, 0]
            y[:, sl["v"]] = v[:, 1:].reshape(M, -1)
            y[:, sl["zv0"]] = zb
            y[:, sl["zv"]] = zl
        else:
            y[:, sl["zf0"]] = zb
            y[:, sl["zf"]] = zl
        b.y[es] = y
        b.step_idx[es] = 0
        b.sv_at[es] = -1  # new signals: stale until observed (below)
        b.offset[es] = 0.0
        b.nz[es] = 0.0
        b.msg[es] = 0.0
        b.inj[es] = 0.0
        b.rx[es] = 0.0
        b.start_slots()
        if on.any():
            _observe_axes(b.sys, es[on])
        if not on.all():
            _observe_paper(b.sys, es[~on])
        # the Scenario and Instance of each, built when read
        for e in el:
            ep = _Episode(D, e)
            list.__setitem__(b.instances, e, _Lazy(ep, "instance"))
            list.__setitem__(benv.scenarios, e, _Lazy(ep, "scenario"))
        benv.feats.set_durations(es, self.duration)
        benv.n_steps[es] = self.n_steps
