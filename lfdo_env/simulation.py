"""``lfdo_env.simulate``: :func:`lfdo_env.core.simulate.simulate` with the controller
named as the policy registry names it. The core runs its own controllers only (it imports
nothing above it); a classical design of the registry (``"adrc"``, ``"lqr"``) is resolved
here to the core controller and gains it stands for."""

from __future__ import annotations

from .core.scenario import Scenario, get_scenario
from .core.simulate import DIVERGENCE_BOUND, Trajectory
from .core.simulate import simulate as _simulate_core
from .core.system import CONTROLLERS
from .registry import check_controller, controller_options


def simulate(scenario: str | Scenario = "paper", controller: str = "reference",
             duration: float | None = None, seed: int | None = None,
             divergence_bound: float = DIVERGENCE_BOUND, **overrides) -> Trajectory:
    """Simulate ``scenario`` (a name or a Scenario, with ``overrides``) under ``controller``:
    a core controller (:data:`lfdo_env.CONTROLLERS`) or a classical design of the policy
    registry (``"adrc"``, ``"lqr"``: the ``observer-pd`` controller at their gains, under
    the ``overrides`` given here). Everything else as
    :func:`lfdo_env.core.simulate.simulate` (seeding, divergence, the Trajectory).

    >>> simulate("paper", controller="adrc", duration=1.0).t[-1]
    1.0
    """
    if isinstance(controller, str) and controller not in CONTROLLERS:
        at = overrides if duration is None else {**overrides, "duration": duration}
        controller, gains = controller_options(controller, get_scenario(scenario, **at).order)
        check_controller(controller)  # a tuned or learned policy's name: say what it is
        overrides = {**gains, **overrides}
    return _simulate_core(scenario, controller, duration, seed, divergence_bound, **overrides)


__all__ = ["simulate"]
