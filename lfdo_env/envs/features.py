"""Batched observations, rewards, divergence checks and global states of a :class:`Batch`.

Written once for ``E`` environments so that the PettingZoo ``ParallelEnv`` (``E = 1``)
and a vectorised SB3 ``VecEnv`` (``E`` environments, ``E * N`` agent slots) share them.
The hot path (observation + reward + divergence, one call) is a single compiled loop
(:func:`make_compute`, numba, like the core), so its cost does not grow with Python
overhead per agent; ``state()`` and :func:`laplacian` / :func:`eval_channels` are NumPy.

Usage::

    feats = Features.from_options(batch, env_options, duration=sc.duration)
    # (or Features(batch, sc.duration, obs_scale=..., w_pos=..., ...): the same options)
    feats.refresh()            # after every batch.set_instance(e, ...) (or refresh(e))
    batch.step(offset)
    feats.compute()            # fills the buffers below in one call
    feats.obs                  # (E, N, obs_dim) float64 (reused buffer: copy to keep)
    feats.rew, feats.terms     # (E, N); (E, 3, N) = reward_pos, reward_vel, reward_u
    feats.div                  # (E,) bool: diverged
    st = feats.state()         # (E, state_dim)

The observation layout (:mod:`lfdo_env.envs.observation`) and the rewards and divergence
criterion (:mod:`lfdo_env.envs.reward`) live in files of their own; this module binds them
to a batch and runs them in one compiled pass per step (:func:`make_compute`).
"""

from __future__ import annotations

import numpy as np

from ..core import signals as sg
from ..core._jit import jit
from ..core.layout import CFG_AXES, CFG_CTRL, CFG_USE_F0, CFG_USE_U0, CTRL_CONSENSUS, env_view
from ..core.plant import eval_signals, total_signals
from .observation import (  # noqa: F401  (SPEC_NAMES, obs_names, ...: re-exported)
    EST_ROWS_1,
    EST_ROWS_2,
    INTEGRAL_TAU,
    SPEC_CFG,
    SPEC_NAMES,
    follower_obs_axes,
    follower_obs_paper,
    obs_dim,
    obs_layout,
    obs_names,
    spec_multipliers,
    state_names,
)
from .options import (  # noqa: F401  (MAX_DIVERGENCE_BOUND: was defined here)
    DEFAULTS,
    MAX_DIVERGENCE_BOUND,
    check_option,
    check_scale_bound,
)
from .reward import (
    float32_guard,
    follower_terms,
    reward_code,
    reward_terms,
    state_blocks,
    unstable,
)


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
    types it ``bool`` and reuses the core's one compiled ``eval_signals``."""
    for e in range(sig.shape[0]):
        eval_signals(sig[e], n_sin, n_step, step_idx[e] * dt, sig[e, 0], no_extra, u0[e],
                     u0.shape[1])


def make_compute(axes: bool):
    """:func:`compute` for a batch without (``axes=False``: nothing of the axes compiled)
    or with robustness axes (noisy measurements in entries 0-4, received estimates in
    5-7, per environment)."""

    @jit()
    def compute(s_, u0, duration, params, obs, rew, terms, div, integ, z, z_at):
        """Observations, rewards (and terms) and divergence flags of every environment of
        the bundle ``s_``, in place. ``u0`` (E, C) holds every true signal channel (u0,
        f0, f_i), for the tracking rewards and the divergence criterion (which, with
        nonlinear followers, read f_i + g_i(x_i, v_i): plant.total_signals); ``params =
        (obs_scale, w_pos, w_vel, w_u, shared_reward, divergence_bound, reward code)``.
        ``integ``: the first entry of the error integral in an observation (-1: none),
        ``z`` (E, N, D) the integrals (unscaled), ``z_at`` (E,) the step they were taken
        at (observation.py: ``obs_integral``)."""
        scale, w_pos, w_vel, w_u, shared, bound, code = params
        n, dim, order, dt = s_.n, s_.dim, s_.order, s_.dt
        hold = np.exp(-dt / INTEGRAL_TAU)
        for e in range(s_.y.shape[0]):
            y, out, cfg = s_.y[e], s_.out[e], s_.cfg[e]
            x0, v0, x, v, u = state_blocks(y, out, n, dim)
            ev = env_view(s_, e)
            sig = u0[e]
            if axes and ev.nonlin:  # the f_i channels as the observers meet them: f_i + g_i
                sig = total_signals(u0[e], ev.gdyn, x, v, n, dim, order)
            bad = unstable(y, out, sig, cfg, n, dim, order, scale, bound)
            watch = cfg[CFG_CTRL] != CTRL_CONSENSUS
            ctx = (scale, s_.step_idx[e] * dt / duration[e],
                   cfg[CFG_USE_U0] if watch else 0.0, cfg[CFG_USE_F0] if watch else 0.0,
                   1.0 if watch else 0.0)
            mean = 0.0
            st = s_.step_idx[e]
            gone = st - z_at[e]  # steps since the integral was last taken (< 0: a reset)
            if integ >= 0:
                z_at[e] = st
            for i in range(n):
                if axes and cfg[CFG_AXES] > 0.0:
                    follower_obs_axes(y, out, u0[e], i, ev, ctx, obs[e, i])
                else:
                    follower_obs_paper(y, out, u0[e], i, ev, ctx, obs[e, i])
                if integ >= 0:
                    for a in range(dim):
                        if st == 0 or gone < 0:
                            z[e, i, a] = 0.0
                        elif gone > 0:  # the exact leaky integral of xi held over `gone` steps
                            xi = (obs[e, i, dim + a] + obs[e, i, 2 * dim + a]) / scale
                            h = hold ** gone
                            z[e, i, a] = h * z[e, i, a] + (1.0 - h) * INTEGRAL_TAU * xi
                        obs[e, i, integ + a] = scale * z[e, i, a]
                ep, evel, eu = follower_terms(x0, v0, x, v, u, sig, ev.gain[i], i, dim,
                                              order, code)
                terms[e, 0, i], terms[e, 1, i], terms[e, 2, i] = reward_terms(
                    ep, evel, eu, w_pos, w_vel, w_u, dt, code)
                rew[e, i] = terms[e, 0, i] + terms[e, 1, i] + terms[e, 2, i]
                mean += rew[e, i]
            if shared:
                for i in range(n):
                    rew[e, i] = mean / n
            # float32 safety: what the agents (and state()) see must fit float32 with room
            div[e] = float32_guard(obs[e], rew[e], terms[e], bad)

    return compute


compute_paper = make_compute(False)
compute_axes = make_compute(True)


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
    reward : str
        The reward function, one of :data:`lfdo_env.envs.reward.REWARDS`.
    shared_reward : bool
        Replace each follower's reward by the team mean of its environment.
    obs_integral : bool
        Append the leaky integral of the measured local tracking error (D entries, layout
        ``lfdo-obs/2``; :mod:`lfdo_env.envs.observation`) after the two scalars.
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
        uses; with nonlinear followers ``f_i + g_i``, what the observer estimates) beyond
        ``divergence_bound`` in magnitude, or an observation, reward or state entry beyond
        ``FLOAT32_SAFE`` (1e30, so that everything fits float32). Large but correct values
        (the paper's ramp ``f_i = c_i t`` over a long horizon, a leader far from the origin)
        do not count. Set it above the largest transient you accept (initial errors
        included: an initial state already beyond it is diverged at reset); at most
        ``MAX_DIVERGENCE_BOUND`` (1e15), and ``obs_scale * divergence_bound`` at most 1e30.
    """

    TERMS = ("reward_pos", "reward_vel", "reward_u")

    OPTIONS = ("obs_scale", "w_pos", "w_vel", "w_u", "shared_reward", "divergence_bound",
               "obs_specs", "reward", "obs_integral")
    """The env options Features takes (after ``batch`` and ``duration``, in this order)."""

    def __init__(self, batch, duration=1.0, obs_scale: float = DEFAULTS.obs_scale,
                 w_pos: float = DEFAULTS.w_pos, w_vel: float = DEFAULTS.w_vel,
                 w_u: float = DEFAULTS.w_u, shared_reward: bool = DEFAULTS.shared_reward,
                 divergence_bound: float = DEFAULTS.divergence_bound,
                 obs_specs: bool = DEFAULTS.obs_specs, reward: str = DEFAULTS.reward,
                 obs_integral: bool = DEFAULTS.obs_integral):
        self.batch = batch
        self.obs_integral = check_option("obs_integral", obs_integral)
        self.reward_name = check_option("reward", reward)
        self._reward_code = reward_code(self.reward_name)
        self.obs_specs = check_option("obs_specs", obs_specs)
        self.obs_scale = check_option("obs_scale", obs_scale)
        self.divergence_bound = check_option("divergence_bound", divergence_bound)
        check_scale_bound(self.obs_scale, self.divergence_bound)
        self.w_pos, self.w_vel, self.w_u = (check_option("w_pos", w_pos),
                                            check_option("w_vel", w_vel),
                                            check_option("w_u", w_u))
        self.shared_reward = check_option("shared_reward", shared_reward)
        E, n, D = batch.E, batch.n, batch.dim
        self.order = batch.order
        self.obs_dim = obs_dim(self.order, D, self.obs_specs, self.obs_integral)
        self.obs_layout = obs_layout(self.order, D, self.obs_specs,
                                     obs_integral=self.obs_integral)
        """The name of this observation layout (:func:`~lfdo_env.envs.observation.obs_layout`)."""
        self.obs_names = tuple(obs_names(self.order, D, self.obs_specs, self.obs_integral))
        """The names of one follower's observation entries, in order
        (:func:`~lfdo_env.envs.observation.obs_names`)."""
        self.state_names = tuple(state_names(self.order, n, D))
        """The names of :meth:`state`'s entries, in order
        (:func:`~lfdo_env.envs.observation.state_names`)."""
        self._integ_at = obs_dim(self.order, D) if self.obs_integral else -1
        self._z = np.zeros((E, n, D))  # the error integrals (obs_integral)
        self._z_at = np.zeros(E, dtype=np.int64)
        self._spec_at = obs_dim(self.order, D, obs_integral=self.obs_integral)  # first spec
        self._spec_mult = spec_multipliers(self.obs_scale, batch.dt)
        self.duration = np.broadcast_to(np.asarray(duration, float), (E,)).copy()
        self._rows = np.array(EST_ROWS_1 if self.order == 1 else EST_ROWS_2)
        self.obs = np.zeros((E, n, self.obs_dim))
        self.rew = np.zeros((E, n))
        self.terms = np.zeros((E, 3, n))
        self.div = np.zeros(E, dtype=np.bool_)
        self._u0 = np.zeros((E, batch.C))  # true signals now: u0, f0, f_i channels
        self._u0_at = None  # step_idx at which _u0 was computed (None: stale)
        self.refresh()

    @classmethod
    def from_options(cls, batch, options, duration=1.0) -> Features:
        """The features of ``batch`` under ``options`` (an
        :class:`~lfdo_env.envs.options.EnvOptions`, e.g. an env's ``env.options``): the one
        place that passes the options on."""
        return cls(batch, duration, **{name: getattr(options, name) for name in cls.OPTIONS})

    def refresh(self, e: int | None = None) -> None:
        """Re-read slot ``e``'s duration (all slots if None) after ``set_instance``."""
        b = self.batch
        self._u0_at = None  # a new instance has other signals
        for k in range(b.E) if e is None else (e,):
            inst = b.instances[k]
            if inst is not None:
                self.duration[k] = inst.scenario.duration

    def set_durations(self, es, duration) -> None:
        """Slots ``es`` were rewritten in bulk (a compiled family reset) with episodes of
        ``duration``: what :meth:`refresh` does for them, without reading their instances."""
        self._u0_at = None  # new signals
        self.duration[es] = duration

    def _true_signals(self) -> np.ndarray:
        """(E, C) true signal channels at the batch's current times, into ``_u0``."""
        b = self.batch
        if not b._callable and np.array_equal(b.sv_at, b.step_idx):
            # what the core evaluated at these very times (the same call: Sys.sv_now)
            np.copyto(self._u0, b.sv_now)
        else:
            _eval_u0(b.sig, b.n_sin, b.n_step, b.step_idx, b.dt, b.dim, self._u0, False)
            d = b.dim
            for e in b._callable:  # user callables (slow path): add their Python values
                t = np.atleast_1d(b.step_idx[e] * b.dt)
                for k, s in enumerate(b.instances[e].signals):
                    if not isinstance(s, sg.Parametric):
                        self._u0[e, k * d:(k + 1) * d] += s(t, d)[0]
        self._u0_at = b.step_idx.copy()
        return self._u0

    def compute(self) -> None:
        """Fill ``obs``, ``rew``, ``terms`` and ``div`` at the batch's current state."""
        b = self.batch
        self._true_signals()
        params = (self.obs_scale, self.w_pos, self.w_vel, self.w_u, self.shared_reward,
                  self.divergence_bound, self._reward_code)
        # the axes variant only where some slot has a robustness axis on: otherwise
        # nothing of the axes is compiled or run
        fn = compute_axes if b._axes_slots else compute_paper
        fn(b.sys, self._u0, self.duration, params, self.obs, self.rew, self.terms, self.div,
           self._integ_at, self._z, self._z_at)
        if self.obs_specs:  # constant over an episode; re-read: slots reset at any step
            self.obs[:, :, self._spec_at:] = (b.cfg[:, SPEC_CFG] * self._spec_mult)[:, None, :]

    # -- convenience views (each recomputes) ---------------------------------------------
    def observe(self) -> np.ndarray:
        """(E, N, obs_dim) observations now (the reused buffer ``obs``)."""
        self.compute()
        return self.obs

    def reward(self):
        """Rewards (E, N) at the current state and a dict of their terms (each (E, N)).

        The env option ``reward`` (:mod:`lfdo_env.envs.reward`), e.g. ``"input"``: ``r_i =
        -(w_pos ||x_i - x_0||^2 + w_vel ||v_i - v_0||^2 + w_u ||u_i||^2) dt``, ``u_i`` the
        applied input at the end of the step (in direct mode the held action); the terms
        are the three (non-positive) contributions.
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
