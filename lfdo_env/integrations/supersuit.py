"""SuperSuit's vector env for stable-baselines3, seeded and with time limits marked.

SuperSuit 3.11's ``concat_vec_envs_v1(..., base_class="stable_baselines3")`` breaks
``PPO(..., seed=s)``: SB3's ``VecEnvWrapper.seed`` forwards to SuperSuit's
``ConcatVecEnv``, which has no ``seed`` (``AttributeError: 'ConcatVecEnv' object has no
attribute 'seed'``), and its ``step_wait`` folds truncation into ``done`` without
``info["TimeLimit.truncated"]``, so PPO does not bootstrap at the time limit.
:class:`SeededSB3VecEnv` wraps SuperSuit's plain (``base_class="gymnasium"``) vector env
instead: ``seed(s)`` keeps the seed for the next reset (SB3's contract; env k gets
``s + k``) and ``step_wait`` marks time-limit ends.

Caveat (SuperSuit's, not ours): on an episode's last step SuperSuit merges the next
episode's reset infos into that step's infos, so ``info["diverged"]`` and the reward terms
there are the new episode's; ``done`` is right. :func:`lfdo_env.make_vec_env` keeps them,
and is faster (one array computation per step, no per-agent Python).
"""

from __future__ import annotations

import numpy as np
from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

__all__ = ["SeededSB3VecEnv", "supersuit_vec_env"]


class SeededSB3VecEnv(SB3VecEnvWrapper):
    """SB3 view of SuperSuit's ``ConcatVecEnv`` (``base_class="gymnasium"``), seedable."""

    _next_seed = None

    def seed(self, seed=None):
        self._next_seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def reset(self, seed=None, options=None):
        seed, self._next_seed = (self._next_seed if seed is None else seed), None
        obs, self.reset_infos = self.venv.reset(seed=seed, options=options)
        return obs

    def step_wait(self):
        obs, rew, term, trunc, infos = self.venv.step_wait()
        for info, te, tr in zip(infos, term, trunc, strict=False):
            info["TimeLimit.truncated"] = bool(tr and not te)
        return obs, rew, np.logical_or(term, trunc), infos


def supersuit_vec_env(par_env, num_envs: int) -> SeededSB3VecEnv:
    """``num_envs`` copies of the ParallelEnv ``par_env`` as one SB3 VecEnv with
    ``num_envs * N`` follower slots (SuperSuit's route; see the module docstring)."""
    import supersuit as ss

    return SeededSB3VecEnv(ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(par_env),
                                                 num_envs, num_cpus=0))
