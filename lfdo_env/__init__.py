"""lfdo_env: the leader-follower system of Yan & Fang with distributed disturbance
observers, as a simulation core, a PettingZoo/Gymnasium benchmark and baselines."""

from . import theory
from .core import (CONTROLLERS, INTEGRATORS, Batch, Graph, Scenario, Trajectory, get_scenario,
                   list_scenarios, make_graph, register_scenario, signals, simulate)
from .core.kernel import set_threads
from .errors import ConfigError, GraphError
from .envs import make_env
from .models import LearnedPolicy, load_policy
from . import leader_follower_v0  # noqa: E402  (the PettingZoo module convention)

__version__ = "0.1.0"

__all__ = ["theory", "CONTROLLERS", "INTEGRATORS", "Batch", "Graph", "Scenario", "Trajectory",
           "get_scenario", "list_scenarios", "make_graph", "register_scenario", "signals",
           "simulate", "ConfigError", "GraphError", "make_env", "make_vec_env", "make_torchrl_env",
           "load_policy", "LearnedPolicy", "leader_follower_v0", "set_threads", "__version__"]


def __getattr__(name):
    # The SB3 vector env needs stable-baselines3 (the [sb3] extra): import it on first use.
    if name in ("make_vec_env", "LeaderFollowerVecEnv"):
        try:
            from .envs import vec_env
        except ImportError as exc:
            raise ImportError(f"lfdo_env.{name} needs stable-baselines3: pip install "
                              f"'lfdo_env[sb3]' ({exc})") from None
        return getattr(vec_env, name)
    # The TorchRL env needs torchrl and tensordict (the [torchrl] extra): import on first use.
    if name in ("make_torchrl_env", "LeaderFollowerTorchRLEnv"):
        try:
            from .envs import torchrl_env
        except ImportError as exc:
            raise ImportError(f"lfdo_env.{name} needs torchrl and tensordict: pip install "
                              f"'lfdo_env[torchrl]' ({exc})") from None
        return getattr(torchrl_env, name)
    raise AttributeError(f"module 'lfdo_env' has no attribute {name!r}")
