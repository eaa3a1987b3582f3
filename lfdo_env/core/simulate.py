"""``simulate()``: roll one scenario under a core controller and record a Trajectory."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from . import kernel as kn
from .errors import ConfigError, check_positive
from .plant import nonlinear_terms
from .scenario import Scenario, get_scenario
from .system import ESTIMATE_ROWS, Batch, instantiate


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Recorded at every control step ``t = 0, dt, ..., duration``.

    Attributes (T = n_steps + 1, N followers, D = dim)
    ----------
    t : (T,)
    x0 : (T, D)            leader position
    x : (T, N, D)          follower positions
    v0, v : (T, D), (T, N, D) or None (first order)
    u : (T, N, D)          applied follower inputs
    f0 : (T, D), f : (T, N, D)   true disturbances
    u0 : (T, D)            true leader input
    estimates : dict of (T, N, D): "u0", "f0", "f", "gain" (d_i), and "v0", "v" in
        second order (follower i's row is its own estimate).
    scenario : Scenario, controller : str
    diverged : bool
        True when the run diverged (see :func:`simulate`); the trajectory then ends at
        the step where it was detected (that step included if its values are finite), so
        ``T`` may be less than ``n_steps + 1``.
    t_diverged : float or None
        Time at which divergence was detected (None if it did not diverge).
    """

    t: np.ndarray
    x0: np.ndarray
    x: np.ndarray
    v0: np.ndarray | None
    v: np.ndarray | None
    u: np.ndarray
    u0: np.ndarray
    f0: np.ndarray
    f: np.ndarray
    estimates: dict
    scenario: Scenario
    controller: str
    graph: object = field(default=None)
    diverged: bool = False
    t_diverged: float | None = None

    @cached_property
    def g(self) -> np.ndarray | None:
        """(T, N, D) the followers' nonlinear terms ``g_i(x_i, v_i)`` along the run, from the
        scenario's ``follower_dynamics`` and the recorded states (None when the axis is off);
        see :attr:`f_total`."""
        return scenario_terms(self.scenario, self.x, self.v)

    @property
    def f_total(self) -> np.ndarray:
        """(T, N, D) the total disturbance of follower i's plant, ``f_i + g_i(x_i, v_i)``:
        what its f_i observer estimates (the controller does not know g_i and meets it as
        part of f_i) and what its relative drive contains. ``f`` itself without the
        ``follower_dynamics`` axis."""
        return self.f if self.g is None else self.f + self.g

    @property
    def tracking_error(self) -> np.ndarray:
        """``x_i - x_0`` (T, N, D)."""
        return self.x - self.x0[:, None, :]


def scenario_terms(scenario: Scenario, x, v=None):
    """``scenario``'s nonlinear follower terms along positions ``x`` (and velocities ``v``)
    (T, N, D) (:func:`~lfdo_env.core.plant.nonlinear_terms`), or None when its
    ``follower_dynamics`` axis is off (every term linear)."""
    gdyn = scenario.axis_value("follower_dynamics")
    return nonlinear_terms(gdyn, x, v) if np.any(gdyn[:, 0] != 0.0) else None


DIVERGENCE_BOUND = 1e4
"""Default ``divergence_bound`` of :func:`simulate` and of the environments."""

MAX_RECORD_BYTES = 8 * 2**30
"""The most memory one :func:`record` call may allocate for its recording (8 GiB:
:func:`record_bytes`); a longer episode is a ConfigError naming ``duration`` with the
estimate, not a MemoryError deep in NumPy. The divergence check and each Trajectory's
true signals take up to about as much again, one slot at a time."""


def record_bytes(batch: Batch, n_steps: int) -> int:
    """The bytes :func:`record` allocates to record ``n_steps`` steps of ``batch``: every
    slot's t, x0, x (and v0, v in second order) and outputs at ``n_steps + 1`` times."""
    per_time = 1 + batch.dim + batch.n * batch.dim + int(np.prod(batch.out.shape[1:]))
    if batch.order == 2:
        per_time += batch.dim + batch.n * batch.dim
    return 8 * (int(n_steps) + 1) * batch.E * per_time


def check_record_size(batch: Batch, n_steps: int) -> None:
    """ConfigError naming ``duration`` where recording ``n_steps`` steps of ``batch``
    would take more than :data:`MAX_RECORD_BYTES`."""
    need = record_bytes(batch, n_steps)
    if need > MAX_RECORD_BYTES:
        most = MAX_RECORD_BYTES // (need // (int(n_steps) + 1)) - 1
        raise ConfigError(f"duration: recording {int(n_steps)} control steps of {batch.E} "
                          f"run(s) of {batch.n} followers in dim {batch.dim} would take "
                          f"{need / 2**30:.3g} GiB, more than MAX_RECORD_BYTES "
                          f"({MAX_RECORD_BYTES / 2**30:.3g} GiB, lfdo_env.core.simulate); "
                          f"at most {most} steps fit: shorten the episode (or step a Batch "
                          "without recording it)")


def simulate(scenario: str | Scenario = "paper", controller: str = "reference",
             duration: float | None = None, seed: int | None = None,
             divergence_bound: float = DIVERGENCE_BOUND, **overrides) -> Trajectory:
    """Simulate ``scenario`` (a name or a Scenario, with ``overrides``) under ``controller``.

    ``seed`` seeds the random parts of the scenario (smooth random signals, and the draws
    of the robustness axes: measurement noise, packet loss; docs/model.md).
    See :data:`lfdo_env.core.system.CONTROLLERS` for controller names; the top-level
    :func:`lfdo_env.simulate` also takes the classical designs of the policy registry
    (``"adrc"``, ``"lqr"``: the ``observer-pd`` controller at their gains, which
    ``overrides`` replace).

    Divergence: the run is *diverged* at the first control step where a value is
    non-finite, or a tracking error (``x_i - x_0``, and ``v_i - v_0`` in second order) or
    an estimation error (estimate minus the true quantity, for the estimates the
    controller uses: ``u0``, ``f0``, ``f_i``, and ``v0``, ``v_i`` in second order; with
    nonlinear followers ``f_i`` is :attr:`Trajectory.f_total`, the total disturbance the
    observer estimates) exceeds ``divergence_bound`` in magnitude (the same criterion as
    the environments'). Large but correctly tracked values (a ramp disturbance over a
    long horizon, a large nonlinear term the observer follows) do not count.
    The returned trajectory then has ``diverged=True``, ``t_diverged`` set, and ends at
    that step (never containing inf/NaN). Raise the bound for scenarios whose transients
    are legitimately larger than 1e4.

    Memory: the trajectory records every step, so ``duration`` is bounded by
    :data:`MAX_RECORD_BYTES` (of recording, :func:`record_bytes`): beyond it a
    ConfigError names ``duration`` with the estimate.

    >>> simulate("paper", integrator="rk4", dt=1.0, duration=200.0).diverged
    True
    """
    bound = check_positive("divergence_bound", divergence_bound)
    if duration is not None:
        overrides["duration"] = duration
    sc = get_scenario(scenario, **overrides)
    inst = instantiate(sc, np.random.default_rng(seed))
    batch = Batch([inst], controller=controller)
    return record(batch, sc.n_steps, divergence_bound=bound)[0]


def first_divergence(x0, x, v0, v, signals, estimates, flags, bound, g=None) -> int:
    """Index of the first recorded step that is diverged (see :func:`simulate`), or -1.

    ``x0`` (T, D), ``x`` (T, N, D), ``v0``/``v`` likewise or None, ``signals`` (T, N + 2,
    D) true u0, f0, f_i, ``estimates`` a dict as in :class:`Trajectory`, ``flags`` the
    controller flags of :data:`~lfdo_env.core.system.CONTROLLERS`, ``g`` the followers'
    nonlinear terms (T, N, D) or None: the f_i estimate is judged against the total
    disturbance ``f_i + g_i`` it estimates (:attr:`Trajectory.f_total`).
    """
    def beyond(err):  # (T, ...) -> (T,) True where any entry is beyond the bound or NaN
        return ~(np.abs(err) <= bound).reshape(err.shape[0], -1).all(axis=1)

    ctrl, g_u, g_f0, g_f = flags
    observers = ctrl != kn.CTRL_CONSENSUS
    bad = beyond(x - x0[:, None])
    if v is not None:
        bad |= beyond(v - v0[:, None])
    if observers and g_u:
        bad |= beyond(estimates["u0"] - signals[:, None, 0])
    if observers and g_f0:
        bad |= beyond(estimates["f0"] - signals[:, None, 1])
    if observers and g_f:
        bad |= beyond(estimates["f"] - (signals[:, 2:] if g is None else signals[:, 2:] + g))
    if observers and v is not None:
        bad |= beyond(estimates["v0"] - v0[:, None])
        bad |= beyond(estimates["v"] - v)
    for arr in estimates.values():  # the gain d_i and everything else: finite
        bad |= beyond(np.where(np.isfinite(arr), 0.0, np.nan))
    hits = np.flatnonzero(bad)
    return int(hits[0]) if hits.size else -1


def record(batch: Batch, n_steps: int, offsets=None,
           divergence_bound: float = DIVERGENCE_BOUND) -> list:
    """Step ``batch`` ``n_steps`` times from its current state; one Trajectory per slot.

    ``offsets``: optional callable ``k -> (E, N, D)`` input offset for step k. A slot
    that diverges (see :func:`simulate`) gets a trajectory cut at the step where it was
    detected, with ``diverged=True``; the other slots run on. A recording beyond
    :data:`MAX_RECORD_BYTES` is refused before anything is allocated or stepped.
    """
    check_record_size(batch, n_steps)
    E, n, d = batch.E, batch.n, batch.dim
    T = n_steps + 1
    x0 = np.empty((T, E, d))
    x = np.empty((T, E, n, d))
    second = batch.order == 2
    v0 = np.empty((T, E, d)) if second else None
    v = np.empty((T, E, n, d)) if second else None
    outs = np.empty((T,) + batch.out.shape)
    t = np.empty((T, E))

    def snap(k):
        x0[k] = batch.block("x0")
        x[k] = batch.block("x")
        if second:
            v0[k] = batch.block("v0")
            v[k] = batch.block("v")
        outs[k] = batch.out
        t[k] = batch.t

    # valid[e]: rows [0, valid[e]) of slot e are finite (a non-finite step ends the slot)
    valid = np.full(E, T)
    snap(0)
    for k in range(n_steps):
        out = batch.step(None if offsets is None else offsets(k))
        snap(k + 1)
        if not np.all(np.isfinite(out)):
            fresh = ~np.isfinite(out.reshape(E, -1)).all(axis=1) & (valid == T)
            valid[fresh] = k + 1
            if np.all(valid < T):
                break

    bound = check_positive("divergence_bound", divergence_bound)
    trajs = []
    keys = ["u0", "f0", "f", "gain"] + (["v0", "v"] if second else [])
    for e in range(E):
        inst = batch.instances[e]
        m = int(valid[e])
        cut = slice(0, m)
        sv = batch.signal_values(e, t[cut, e])
        est = {k: outs[cut, e, ESTIMATE_ROWS[k]] for k in keys}
        g = scenario_terms(inst.scenario, x[cut, e], v[cut, e] if second else None)
        hit = first_divergence(x0[cut, e], x[cut, e], v0[cut, e] if second else None,
                               v[cut, e] if second else None, sv, est, batch._flags, bound, g)
        diverged, t_div = False, None
        if hit >= 0 or m < T:
            diverged = True
            at = hit if hit >= 0 else m
            t_div = float(t[at, e])
            row = [x0[at, e], x[at, e], outs[at, e]] + ([v0[at, e], v[at, e]] if second else [])
            finite = at < m and all(np.all(np.isfinite(r)) for r in row)
            stop = at + 1 if finite else at
            cut = slice(0, stop)
            sv = sv[cut]
            est = {k: a[cut] for k, a in est.items()}
        trajs.append(Trajectory(
            t=t[cut, e].copy(), x0=x0[cut, e], x=x[cut, e],
            v0=v0[cut, e] if second else None, v=v[cut, e] if second else None,
            u=outs[cut, e, kn.OUT_U], u0=sv[:, 0], f0=sv[:, 1], f=sv[:, 2:],
            estimates=est, scenario=inst.scenario, controller=batch.controller,
            graph=inst.graph, diverged=diverged, t_diverged=t_div))
    return trajs

