"""``simulate()``: roll one scenario under a core controller and record a Trajectory."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .scenario import Scenario, get_scenario
from .system import Batch, instantiate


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

    @property
    def tracking_error(self) -> np.ndarray:
        """``x_i - x_0`` (T, N, D)."""
        return self.x - self.x0[:, None, :]


def simulate(scenario: str | Scenario = "paper", controller: str = "reference",
             duration: float | None = None, seed: int | None = None, **overrides) -> Trajectory:
    """Simulate ``scenario`` (a name or a Scenario, with ``overrides``) under ``controller``.

    ``seed`` seeds the random parts of the scenario (smooth random signals).
    See :data:`lfdo_env.core.system.CONTROLLERS` for controller names.
    """
    if duration is not None:
        overrides["duration"] = duration
    sc = get_scenario(scenario, **overrides)
    inst = instantiate(sc, np.random.default_rng(seed))
    batch = Batch([inst], controller=controller)
    return record(batch, sc.n_steps)[0]


def record(batch: Batch, n_steps: int, offsets=None) -> list:
    """Step ``batch`` ``n_steps`` times from its current state; one Trajectory per slot.

    ``offsets``: optional callable ``k -> (E, N, D)`` input offset for step k.
    """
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

    snap(0)
    for k in range(n_steps):
        out = batch.step(None if offsets is None else offsets(k))
        if not np.all(np.isfinite(out)):
            raise FloatingPointError(f"simulation diverged at t={batch.t.max():.3f}")
        snap(k + 1)
    from . import kernel as kn
    from .system import ESTIMATE_ROWS

    trajs = []
    for e in range(E):
        inst = batch.instances[e]
        sv = batch.signal_values(e, t[:, e])
        keys = ["u0", "f0", "f", "gain"] + (["v0", "v"] if second else [])
        trajs.append(Trajectory(
            t=t[:, e].copy(), x0=x0[:, e], x=x[:, e],
            v0=v0[:, e] if second else None, v=v[:, e] if second else None,
            u=outs[:, e, kn.OUT_U], u0=sv[:, 0], f0=sv[:, 1], f=sv[:, 2:],
            estimates={k: outs[:, e, ESTIMATE_ROWS[k]] for k in keys},
            scenario=inst.scenario, controller=batch.controller, graph=inst.graph))
    return trajs

