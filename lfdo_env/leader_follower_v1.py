"""The leader-follower environment as a PettingZoo environment module, version 1.

The convention of PettingZoo's own environments (``pettingzoo.mpe.simple_spread_v3`` and
friends), so that tools which take a module work unchanged::

    from lfdo_env import leader_follower_v1

    env = leader_follower_v1.parallel_env(max_cycles=400, family="train")  # ParallelEnv
    aec = leader_follower_v1.env(max_cycles=400)                           # AEC, wrapped
    raw = leader_follower_v1.raw_env()                                     # AEC, unwrapped

Versions differ in their reward (:mod:`lfdo_env.envs.reward`): ``leader_follower_v1``
(what :func:`lfdo_env.make_env` builds) charges log tracking errors and the tracking effort
(``reward="log-tracking"``); ``leader_follower_v0`` is the same module with the reward of
the models trained before it (``reward="input"``: squared errors and the applied input).
Any version takes ``reward=`` explicitly; dynamics, observations and actions are the same.

``max_cycles`` is the number of control steps per episode (``duration = max_cycles *
dt``); every other keyword is an option of :func:`lfdo_env.make_env` (``scenario``,
``control``, ``family``, ``residual_scale``, scenario overrides such as ``order``,
``graph``, ``dt``, ...). The environment is natively parallel: ``parallel_env`` is the
:class:`~lfdo_env.envs.parallel.LeaderFollowerParallelEnv` itself and the AEC views step
it once per cycle, when the last agent has acted.
"""

from __future__ import annotations

from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec

from .core.scenario import get_scenario
from .envs.parallel import LeaderFollowerParallelEnv
from .envs.reward import REWARD_V1
from .errors import ConfigError, check_int

__all__ = ["env", "parallel_env", "raw_env"]

REWARD = REWARD_V1
"""This version's reward (the default of ``reward=``)."""


def parallel_env(max_cycles: int | None = None, **kwargs) -> LeaderFollowerParallelEnv:
    """The PettingZoo ``ParallelEnv``; ``max_cycles`` control steps per episode."""
    return _parallel_env(REWARD, max_cycles, kwargs)


def _parallel_env(reward: str, max_cycles, kwargs) -> LeaderFollowerParallelEnv:
    """:func:`parallel_env` of the version whose reward is ``reward``."""
    kwargs.setdefault("reward", reward)
    if max_cycles is not None:
        if "duration" in kwargs:
            raise ConfigError("max_cycles: give max_cycles or duration, not both")
        cycles = check_int("max_cycles", max_cycles, 1)
        base = kwargs.get("scenario", "paper")
        dt = kwargs.get("dt", get_scenario(base).dt if isinstance(base, str) else base.dt)
        kwargs["duration"] = cycles * float(dt)
    return LeaderFollowerParallelEnv(**kwargs)


def raw_env(max_cycles: int | None = None, **kwargs):
    """The AEC view of :func:`parallel_env`, without PettingZoo's checking wrappers."""
    return parallel_to_aec(parallel_env(max_cycles=max_cycles, **kwargs))


def env(max_cycles: int | None = None, **kwargs):
    """The AEC view with PettingZoo's usual wrappers for continuous actions (out-of-bounds
    actions are clipped with a warning, methods must be called in order)."""
    aec = raw_env(max_cycles=max_cycles, **kwargs)
    aec = wrappers.ClipOutOfBoundsWrapper(aec)
    return wrappers.OrderEnforcingWrapper(aec)
