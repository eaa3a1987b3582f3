"""A parameter-sharing stable-baselines3 ``VecEnv`` over the batched core.

``make_vec_env(scenario, num_envs=E, ...)`` holds ``E`` leader-follower systems in one
:class:`~lfdo_env.core.system.Batch` and exposes their ``E * N`` followers as SB3 slots:
slot ``e * N + i`` is follower ``i + 1`` of environment ``e``. One shared policy acts for
every follower on its local observation (the same observation, action and reward as
:class:`~lfdo_env.envs.parallel.LeaderFollowerParallelEnv`, computed by the same
:mod:`~lfdo_env.envs.features` functions). No subprocesses: a step is one array
computation.

SB3 contract, as ``DummyVecEnv`` honours it:

- When environment ``e`` ends (truncated at its duration or terminated on divergence),
  all its N slots report ``done``; each slot's ``info`` carries
  ``"terminal_observation"`` (the last observation of the finished episode) and
  ``"TimeLimit.truncated"`` (``True`` when the time limit, not divergence, ended it), and
  the environment is reset at once (a new scenario drawn from its family), its new
  observation returned in ``obs``.
- ``seed(s)`` (inherited) sets slot seeds ``s + idx``; environment ``e`` is seeded with
  the seed of its first slot, ``s + e * N``, at the next ``reset()``.
- ``get_attr`` / ``set_attr`` / ``env_method`` act on per-slot views that know
  ``env_index``, ``agent`` and ``scenario`` and fall back to the shared options
  (``control``, ``residual_scale``, ``render_mode``, ...).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from ..core import kernel as kn
from ..errors import ConfigError, check_array
from .batched import MAX_NUM_ENVS, BatchedEnv  # noqa: F401  (MAX_NUM_ENVS: was defined here)


class _Slot:
    """The view of one SB3 slot (one follower of one environment)."""

    def __init__(self, vec: "LeaderFollowerVecEnv", index: int):
        self._vec = vec
        self.index = index

    @property
    def env_index(self) -> int:
        return self.index // self._vec.n

    @property
    def agent(self) -> str:
        return f"follower_{self.index % self._vec.n + 1}"

    @property
    def scenario(self):
        return self._vec.scenarios[self.env_index]

    def get_wrapper_attr(self, name: str):
        return getattr(self, name)

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._vec.prototype, name)


class LeaderFollowerVecEnv(VecEnv):
    """``E`` environments x ``N`` followers as ``E * N`` SB3 slots (parameter sharing).

    Parameters are those of :func:`lfdo_env.make_env` plus ``num_envs`` (E) and ``seed``.
    Observations are float32 ``(E * N, obs_dim)``, actions ``(E * N, dim)``, rewards each
    follower's own (or the team mean with ``shared_reward=True``).
    """

    def __init__(self, scenario="paper", num_envs: int = 8, seed: int | None = None, **kwargs):
        # The episodes' bookkeeping (family draws, per-env RNGs, set_instance, features) is
        # BatchedEnv's, shared with the TorchRL env; this class only speaks SB3.
        self.core = BatchedEnv(scenario, num_envs, **kwargs)
        proto = self.core.prototype
        self.prototype = proto
        self.n, self.dim, self.E = self.core.n, self.core.dim, self.core.E
        self.control, self.family = self.core.control, self.core.family
        self.base_scenario = self.core.base_scenario
        agent = proto.possible_agents[0]
        self._slots = [_Slot(self, k) for k in range(self.E * self.n)]
        self._actions = None
        super().__init__(self.E * self.n, proto.observation_space(agent), proto.action_space(agent))
        if seed is not None:
            self.seed(seed)

    @property
    def batch(self):
        return self.core.batch

    @property
    def feats(self):
        return self.core.feats

    @property
    def scenarios(self) -> list:
        return self.core.scenarios

    @property
    def _act_hi(self) -> float:
        return self.core.act_hi

    @property
    def _act_scale(self) -> float:
        return self.core.act_scale

    # -- episodes --------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        """Reset every environment. Options set with SB3's ``set_options`` are read from
        each environment's first slot and checked as ``reset(options=...)`` of the
        parallel env: only ``{"scenario": ...}`` (a compatible scenario for that episode)."""
        overrides = [self.prototype._option_scenario(self._options[e * self.n] or None)
                     for e in range(self.E)]
        # SB3's seed(s) gave slot k the seed s + k; environment e takes its first slot's.
        self.core.reset([self._seeds[e * self.n] for e in range(self.E)], overrides)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._obs()

    def _obs(self) -> np.ndarray:
        return self.feats.obs.reshape(self.num_envs, -1).astype(np.float32)

    def step_async(self, actions: np.ndarray) -> None:
        if type(actions) is np.ndarray and actions.dtype.kind in "fiu":  # fast path
            a = np.asarray(actions, dtype=np.float64)
        else:  # no bools, strings, complex or overflowing ints
            a = check_array("actions", actions, finite=False)
        if a.shape == (self.num_envs,) and self.dim == 1:
            a = a[:, None]
        if a.shape != (self.num_envs, self.dim):
            raise ConfigError(f"actions: expected shape ({self.num_envs}, {self.dim}) but found "
                              f"{np.shape(actions)}")
        if not np.isfinite(a).all():
            bad = int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])
            raise ConfigError(f"actions[{bad}]: every entry must be finite, got {a[bad].tolist()}")
        self._actions = a

    def step_wait(self):
        if self._actions is None:
            raise ConfigError("actions: step_wait() called without step_async()")
        a = self._actions.reshape(self.E, self.n, self.dim)
        self._actions = None
        _, rew, terminated, truncated = self.core.step(a)
        obs = self._obs()
        rewards = rew.reshape(-1).astype(np.float32)
        ended = terminated | truncated
        dones = np.repeat(ended, self.n)
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        if ended.any():
            finished = np.flatnonzero(ended)
            for e in finished:
                for i in range(self.n):
                    k = e * self.n + i
                    infos[k]["terminal_observation"] = obs[k].copy()
                    infos[k]["TimeLimit.truncated"] = not bool(terminated[e])
                    infos[k]["diverged"] = bool(terminated[e])
            self.core.reset_envs(finished)
            fresh = self._obs()
            rows = np.repeat(ended, self.n)
            obs[rows] = fresh[rows]
        return obs, rewards, dones, infos

    # -- the paper's controller as a policy ------------------------------------------------
    def reference_actions(self) -> np.ndarray:
        """Actions (E * N, dim) that make every slot follow the paper's controller: zeros in
        residual mode, the reference input ``u_ref`` at the current time in direct mode."""
        if self.control == "residual":
            return np.zeros((self.num_envs, self.dim), dtype=np.float32)
        u = self.batch.out[:, kn.OUT_UREF].reshape(self.num_envs, self.dim)
        return np.clip(u, -self.core.act_hi, self.core.act_hi).astype(np.float32)

    # -- SB3 plumbing ------------------------------------------------------------------------
    def _targets(self, indices) -> list:
        if indices is None:
            return self._slots
        if isinstance(indices, (int, np.integer)):
            indices = [indices]
        return [self._slots[int(i)] for i in indices]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(s, attr_name) for s in self._targets(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for s in self._targets(indices):
            setattr(s, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return [getattr(s, method_name)(*method_args, **method_kwargs) for s in self._targets(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._targets(indices)]

    def close(self) -> None:
        self.prototype.close()

    def __repr__(self) -> str:
        return (f"LeaderFollowerVecEnv(num_envs={self.E}, followers={self.n}, slots={self.num_envs}, "
                f"control={self.control!r}, family={getattr(self.family, 'name', None)!r})")


def make_vec_env(scenario="paper", num_envs: int = 8, control: str = "residual",
                 seed: int | None = None, **kwargs) -> LeaderFollowerVecEnv:
    """An SB3 ``VecEnv`` with ``num_envs * N`` follower slots sharing one policy.

    >>> venv = make_vec_env("paper", num_envs=4, family="train", seed=0)
    >>> venv.num_envs
    20
    """
    return LeaderFollowerVecEnv(scenario, num_envs=num_envs, control=control, seed=seed, **kwargs)


__all__ = ["LeaderFollowerVecEnv", "make_vec_env"]
