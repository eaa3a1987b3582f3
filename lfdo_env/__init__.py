"""lfdo_env: the leader-follower system of Yan & Fang with distributed disturbance
observers, as a simulation core, a PettingZoo/Gymnasium benchmark and baselines."""

from . import leader_follower_v0, leader_follower_v1, theory  # the PettingZoo module convention
from .attacker import AttackerEnv
from .checkpoints import LearnedPolicy, check_policy, load_policy
from .core import (
    CONTROLLERS,
    INTEGRATORS,
    Batch,
    Graph,
    Scenario,
    Trajectory,
    get_scenario,
    list_scenarios,
    make_graph,
    register_scenario,
    signals,
)
from .core.kernel import set_threads
from .envs import make_env
from .envs.families import list_families
from .envs.policies import ClassicalPolicy, ReferencePolicy
from .errors import ConfigError, GraphError
from .metrics import EpisodeRecorder, episode_metrics  # lfdo-eval's per-episode row
from .registry import get_policy, list_policies, policy_names, register_policy
from .simulation import simulate

__version__ = "0.1.0"

__all__ = ["theory", "CONTROLLERS", "INTEGRATORS", "Batch", "Graph", "Scenario", "Trajectory",
           "get_scenario", "list_scenarios", "list_families", "make_graph", "register_scenario",
           "signals", "simulate", "ConfigError", "GraphError", "make_env", "make_vec_env",
           "make_torchrl_env", "AttackerEnv",
           "load_policy", "LearnedPolicy", "check_policy", "ClassicalPolicy", "ReferencePolicy",
           "get_policy", "list_policies", "policy_names", "register_policy",
           "episode_metrics", "EpisodeRecorder", "leader_follower_v0", "leader_follower_v1",
           "set_threads",
           "__version__"]


_LAZY = {
    # name: (module in lfdo_env.envs, what it needs, extra): imported on first use
    "make_vec_env": ("vec_env", "stable-baselines3", "sb3"),
    "LeaderFollowerVecEnv": ("vec_env", "stable-baselines3", "sb3"),
    "make_torchrl_env": ("torchrl_env", "torchrl and tensordict", "torchrl"),
    "LeaderFollowerTorchRLEnv": ("torchrl_env", "torchrl and tensordict", "torchrl"),
}


def __getattr__(name):
    if name not in _LAZY:
        raise AttributeError(f"module 'lfdo_env' has no attribute {name!r}")
    module, needs, extra = _LAZY[name]
    import importlib

    try:
        mod = importlib.import_module(f".envs.{module}", __name__)
    except ImportError as exc:
        raise ImportError(f"lfdo_env.{name} needs {needs}: pip install 'lfdo_env[{extra}]' "
                          f"({exc})") from None
    return getattr(mod, name)
