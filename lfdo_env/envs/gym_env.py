"""Gymnasium single-agent, centralised view of the leader-follower env."""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

from ..errors import check_array, check_bool, check_choice, check_int
from .options import DEFAULTS
from .parallel import LeaderFollowerParallelEnv, check_kwargs, refuse_attacker

ENV_ID = "lfdo_env/LeaderFollower-v1"
"""The Gymnasium id of today's version (``reward="log-tracking"``); ``ENV_IDS`` holds every
version's id with its reward (:mod:`lfdo_env.leader_follower_v1`)."""
ENV_IDS = {"lfdo_env/LeaderFollower-v0": "input", ENV_ID: "log-tracking"}


class LeaderFollowerGymEnv(gymnasium.Env):
    """Centralised single-agent view of :class:`LeaderFollowerParallelEnv`.

    ## Description

    One controller acts for all N followers of the leader-follower system (see
    :class:`~lfdo_env.envs.parallel.LeaderFollowerParallelEnv` for the dynamics, the
    control modes and every argument, which are passed through).

    ## Action Space

    ``Box(lo, hi, (N * dim,), float32)``: follower 1's action, then follower 2's, ...
    (``[-1, 1]`` in residual mode, ``[-u_max, u_max]`` in direct mode).

    ## Observation Space

    ``Box(-inf, inf, (N * obs_dim,), float32)``: the followers' local observations
    concatenated in follower order (the view is centralised, the entries are not global:
    use ``info["state"]`` -- only with ``state_in_info=True`` -- for the privileged state).
    ``env.unwrapped.obs_names`` names the entries (``"follower_1.x"``, ...: the parallel
    env's ``obs_names`` per follower), ``env.unwrapped.state_names`` the state's.

    ## Rewards

    ``reward_reduction="sum"`` (default):
    the sum of the followers' rewards (``reward=``: see the parallel env);
    ``"mean"``: the mean. ``info`` holds the terms ``reward_pos``, ``reward_vel``,
    ``reward_u`` reduced the same way, and ``diverged``.

    ## Episode End

    ``truncated`` at the scenario's duration, ``terminated`` on divergence (as the parallel
    env). Stepping after the end raises ``ValueError``.

    ## Arguments

    ``reward_reduction`` (``"sum"`` | ``"mean"``), ``state_in_info`` (bool), and every
    argument of :func:`lfdo_env.make_env`.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(self, scenario=DEFAULTS.scenario, reward_reduction: str = "sum",
                 state_in_info: bool = False, render_mode=DEFAULTS.render_mode, **kwargs):
        check_kwargs(kwargs, ("reward_reduction", "state_in_info"))
        self.reward_reduction = check_choice("reward_reduction", reward_reduction, ("sum", "mean"))
        self.state_in_info = check_bool("state_in_info", state_in_info)
        refuse_attacker(kwargs, "the Gymnasium view")
        self.par_env = LeaderFollowerParallelEnv(scenario=scenario, render_mode=render_mode,
                                                 **kwargs)
        self.render_mode = self.par_env.render_mode
        self.options = self.par_env.options  # the validated env options (EnvOptions)
        p = self.par_env
        a0 = p.action_space(p.possible_agents[0])
        n, od = p.n, p.feats.obs_dim
        self.observation_space = spaces.Box(-np.inf, np.inf, (n * od,), np.float32)
        self.action_space = spaces.Box(float(a0.low[0]), float(a0.high[0]), (n * p.dim,),
                                       np.float32)
        self._agents = p.possible_agents
        self._shape = (n, p.dim)
        self.obs_names = tuple(f"{a}.{name}" for a in self._agents for name in p.obs_names)
        """The names of the flat observation's entries: the parallel env's ``obs_names``
        per follower, qualified by the agent (``"follower_1.x"``, ...,
        ``"follower_N.time_fraction"``)."""
        self.state_names = p.state_names
        """The names of ``info["state"]``'s entries (``state_in_info=True``)."""

    def reset(self, *, seed=None, options=None):
        """As :meth:`LeaderFollowerParallelEnv.reset` (``options`` forwarded: only
        ``{"scenario": ...}`` is supported)."""
        if seed is not None:
            check_int("seed", seed, 0)
        obs, pinfo = self.par_env.reset(seed=seed, options=options)
        super().reset(seed=seed)
        first = pinfo[self._agents[0]]  # the keys of step infos (reward terms are 0 here)
        info = {k: first[k] for k in ("reward_pos", "reward_vel", "reward_u", "diverged", "t")}
        if self.state_in_info:
            info["state"] = self.par_env.state()
        return np.concatenate([obs[a] for a in self._agents]), info

    def step(self, action):
        if type(action) is np.ndarray and action.dtype.kind in "fiu":  # fast path
            a = np.asarray(action, dtype=np.float64)
        else:
            a = check_array("action", action, finite=False)
        if a.shape != (self.action_space.shape[0],):
            raise ValueError(f"action: expected shape {self.action_space.shape} "
                             f"but found {a.shape}")
        a = a.reshape(self._shape)
        obs, rew, term, trunc, infos = self.par_env.step(dict(zip(self._agents, a, strict=False)))
        red = np.sum if self.reward_reduction == "sum" else np.mean
        r = float(red(list(rew.values())))
        first = self._agents[0]
        info = {k: float(red([infos[ag][k] for ag in self._agents]))
                for k in ("reward_pos", "reward_vel", "reward_u")}
        info["diverged"] = infos[first]["diverged"]
        info["t"] = infos[first]["t"]
        if self.state_in_info:
            info["state"] = self.par_env.state()
        return (np.concatenate([obs[ag] for ag in self._agents]), r, bool(term[first]),
                bool(trunc[first]), info)

    def render(self):
        return self.par_env.render()

    def close(self):
        self.par_env.close()


def register() -> None:
    """Register ``lfdo_env/LeaderFollower-v1`` and ``-v0`` with Gymnasium (idempotent);
    they differ in their default ``reward``."""
    for env_id, reward in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point="lfdo_env.envs.gym_env:LeaderFollowerGymEnv",
                               kwargs={"reward": reward})
