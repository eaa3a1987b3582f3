"""Tianshou 2.x: every follower as one env of a Tianshou vector env (parameter sharing).

Tianshou's own multi-agent route, ``PettingZooEnv(parallel_to_aec(make_env(...)))`` with
``MultiAgentOnPolicyAlgorithm`` and a continuous policy, does not train this env (see
``examples/frameworks/tianshou_ma.py``, pinned by ``tests/test_frameworks.py``): its first
collect fails on a missing ``obs_next`` (``tianshou/algorithm/multiagent/marl.py``), and
patched, followers 1..N-1 learn from zero rewards and the next follower's observation
(Tianshou's MARL is built for turn-based games). :class:`FollowerVectorEnv` instead makes
slot ``e * N + i`` follower ``i + 1`` of ParallelEnv ``e``; all followers of an env step
and reset together, so collect whole environments (``n_episode`` a multiple of N).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from tianshou.env import DummyVectorEnv

__all__ = ["FollowerVectorEnv"]


class FollowerVectorEnv(DummyVectorEnv):
    """``len(par_envs) * N`` follower slots over the ParallelEnvs ``par_envs``; env ``e`` is
    seeded ``seed + e`` at its first reset."""

    def __init__(self, par_envs, seed):
        self.par, self.ags = par_envs, par_envs[0].possible_agents
        self.n = len(self.ags)
        slot = gym.Env()  # carries one follower's spaces, for Tianshou's attribute lookups
        slot.observation_space = par_envs[0].observation_space(self.ags[0])
        slot.action_space = par_envs[0].action_space(self.ags[0])
        super().__init__([lambda: slot] * (len(par_envs) * self.n))
        self.seeds = [seed + e for e in range(len(par_envs))]

    def _gather(self, ids, one):  # one(e): per-follower tuples of env e
        envs = sorted({i // self.n for i in ids})
        if sorted(ids) != [e * self.n + i for e in envs for i in range(self.n)]:
            raise ValueError(f"id: FollowerVectorEnv steps and resets whole environments "
                             f"(all {self.n} followers of each), got slots {sorted(ids)}")
        out = {e: one(e) for e in envs}
        return tuple(np.array(c)
                     for c in zip(*(out[i // self.n][i % self.n] for i in ids), strict=False))

    def reset(self, env_id=None, **kwargs):
        def one(e):
            (obs, info), self.seeds[e] = self.par[e].reset(seed=self.seeds[e]), None
            return [(obs[a], info[a]) for a in self.ags]
        return self._gather([int(i) for i in self._wrap_id(env_id)], one)

    def step(self, action, id=None):
        ids = [int(i) for i in self._wrap_id(id)]
        act = dict(zip(ids, action, strict=False))

        def one(e):
            o, r, te, tr, inf = self.par[e].step({a: act[e * self.n + i]
                                                  for i, a in enumerate(self.ags)})
            return [(o[a], r[a], te[a], tr[a], inf[a]) for a in self.ags]
        return self._gather(ids, one)
