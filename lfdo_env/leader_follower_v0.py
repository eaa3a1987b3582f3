"""The leader-follower environment as a PettingZoo environment module, version 0: the
module :mod:`lfdo_env.leader_follower_v1` with the reward of the models trained before
version 1 (``reward="input"``, :mod:`lfdo_env.envs.reward`), so that they and their
numbers reproduce. Same functions, same options::

    from lfdo_env import leader_follower_v0

    env = leader_follower_v0.parallel_env(max_cycles=400, family="train")
"""

from __future__ import annotations

from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec

from .envs.parallel import LeaderFollowerParallelEnv
from .envs.reward import REWARD_V0
from .leader_follower_v1 import _parallel_env

__all__ = ["env", "parallel_env", "raw_env"]

REWARD = REWARD_V0
"""This version's reward (the default of ``reward=``)."""


def parallel_env(max_cycles: int | None = None, **kwargs) -> LeaderFollowerParallelEnv:
    """The PettingZoo ``ParallelEnv``; ``max_cycles`` control steps per episode."""
    return _parallel_env(REWARD, max_cycles, kwargs)


def raw_env(max_cycles: int | None = None, **kwargs):
    """The AEC view of :func:`parallel_env`, without PettingZoo's checking wrappers."""
    return parallel_to_aec(parallel_env(max_cycles=max_cycles, **kwargs))


def env(max_cycles: int | None = None, **kwargs):
    """The AEC view with PettingZoo's usual wrappers (:func:`lfdo_env.leader_follower_v1.env`)."""
    aec = raw_env(max_cycles=max_cycles, **kwargs)
    aec = wrappers.ClipOutOfBoundsWrapper(aec)
    return wrappers.OrderEnforcingWrapper(aec)
