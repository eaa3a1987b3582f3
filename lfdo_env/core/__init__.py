"""The functional, batched core: graphs, signals, scenarios, the compiled closed loop,
simulation and the paper's bounds. No Gymnasium or PettingZoo import here."""

from . import signals
from .graph import Graph, make_graph
from .scenario import INTEGRATORS, Scenario, get_scenario, list_scenarios, register_scenario
from .simulate import Trajectory, simulate
from .system import CONTROLLERS, Batch, Instance, instantiate

__all__ = ["signals", "Graph", "make_graph", "INTEGRATORS", "Scenario", "get_scenario",
           "list_scenarios", "register_scenario", "Trajectory", "simulate", "CONTROLLERS",
           "Batch", "Instance", "instantiate"]
