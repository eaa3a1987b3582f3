"""Environments: PettingZoo ParallelEnv, Gymnasium view, scenario families, baselines."""

from . import families, features
from .batched import BatchedEnv
from .families import FAMILIES, Family, Mixture, get_family, list_families
from .gym_env import ENV_ID, LeaderFollowerGymEnv, register
from .parallel import LeaderFollowerParallelEnv, make_env
from .policies import ReferencePolicy

register()

__all__ = ["features", "families", "BatchedEnv", "FAMILIES", "Family", "Mixture", "get_family",
           "list_families", "ENV_ID", "LeaderFollowerGymEnv", "register",
           "LeaderFollowerParallelEnv", "make_env", "ReferencePolicy"]
