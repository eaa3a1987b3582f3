"""lfdo_env: the leader-follower system of Yan & Fang with distributed disturbance
observers, as a simulation core, a PettingZoo/Gymnasium benchmark and baselines."""

from . import theory
from .core import (CONTROLLERS, INTEGRATORS, Batch, Graph, Scenario, Trajectory, get_scenario,
                   list_scenarios, make_graph, register_scenario, signals, simulate)
from .errors import ConfigError, GraphError
from .envs import make_env

__version__ = "0.1.0"

__all__ = ["theory", "CONTROLLERS", "INTEGRATORS", "Batch", "Graph", "Scenario", "Trajectory",
           "get_scenario", "list_scenarios", "make_graph", "register_scenario", "signals",
           "simulate", "ConfigError", "GraphError", "make_env", "__version__"]
