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
- ``get_attr`` / ``set_attr`` / ``env_method`` act on per-slot views of the slot's
  stepped environment ``e``: reading ``scenario``, ``t``, ``k``, ``l``, ``tau``,
  ``residual_scale``, ``render_mode``, ``agent``, ``env_index``, the shared read-only
  options (``control``, ``family``, ``u_max``, reward weights, spaces, ...) and what the
  user stored on the slot; unknown names raise ``AttributeError``. ``set_attr`` of
  ``k``, ``l``, ``residual_scale`` (from the next step) or ``scenario`` (from the next
  reset, until set back to ``None``) changes the slot's ENVIRONMENT, so all N slots of
  that environment; other names are stored on the slot. ``env_method`` calls
  ``get_wrapper_attr``, ``state`` and ``render`` (``reset`` is refused: SB3 resets all).
- Each finished slot's ``info`` also carries ``"episode"``: ``{"r": return, "l": length,
  "t": seconds since the VecEnv was made}``, as SB3's ``VecMonitor`` writes it (``r`` a
  float32 sum of the slot's float32 rewards, ``l`` an int32, ``t`` rounded to 6 digits),
  so SB3 logs ``ep_rew_mean`` / ``ep_len_mean`` without a wrapper. Wrapping in
  ``VecMonitor`` anyway is harmless: it overwrites ``"episode"`` with the same numbers.
- ``make_vec_env(..., render_mode="rgb_array")`` records each environment's episode, and
  ``get_images()`` / ``render()`` draw it as the parallel env's ``render()`` does (one
  image per environment, shared by its slots); without it they raise.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from ..core import kernel as kn
from ..errors import ConfigError, check_array, check_int
from .batched import MAX_NUM_ENVS, BatchedEnv  # noqa: F401  (MAX_NUM_ENVS: was defined here)
from .options import DEFAULTS, OPTIONS, PER_ENV, SHARED, option_names
from .parallel import draw

_RESOLVED = ("family", "controller")
"""Options a slot reads as the env resolved them (the Family, the core controller), not as
given."""
_SHARED = option_names(batched=SHARED) + (
    "base_scenario", "observation_space", "action_space", "metadata", "possible_agents", "n",
    "dim", "order", "obs_names", "state_names")
"""Read-only options that are the same for every environment (and so every slot)."""
_WRITABLE = ("k", "l") + option_names(batched=PER_ENV)
"""Attributes of the slot's environment that ``set_attr`` changes (for all its slots): the
gains and the per-environment options (``scenario``, ``residual_scale``)."""
_ENV_ATTRS = _WRITABLE + ("t", "tau", "agent", "env_index")
"""What a slot reads from its own environment (or knows of itself)."""
_METHODS = ("get_wrapper_attr", "render", "state")


class _Picture:
    """What :func:`~lfdo_env.envs.parallel.draw` reads of an env, for environment ``e``."""

    def __init__(self, vec: LeaderFollowerVecEnv, e: int):
        self._history = vec._hist[e]
        self.dim = vec.dim
        self.scenario = vec.scenarios[e]
        self.batch = None  # draw reads it only without history, which never happens here


class _Slot:
    """The view of one SB3 slot (one follower of one environment) on its stepped
    environment; what users set on it with ``set_attr`` (other than the environment's
    attributes) lives in ``user``."""

    def __init__(self, vec: LeaderFollowerVecEnv, index: int):
        self._vec = vec
        self.index = index
        self.user: dict = {}

    @property
    def env_index(self) -> int:
        return self.index // self._vec.n

    @property
    def agent(self) -> str:
        return f"follower_{self.index % self._vec.n + 1}"

    @property
    def scenario(self):
        return self._vec.scenarios[self.env_index]

    def read(self, name: str):
        vec, e = self._vec, self.env_index
        core = vec.core
        if name in ("env_index", "agent", "scenario"):
            return getattr(self, name)
        if name == "t":
            return float(core.batch.t[e])
        if name in ("k", "l"):
            return float(core.batch.cfg[e, kn.CFG_K if name == "k" else kn.CFG_L])
        if name == "tau":
            return core.batch.tau[e].copy()
        if name == "residual_scale":
            return float(core.residual_scales[e])
        if name in self.user:
            return self.user[name]
        if name in _SHARED:
            return vec._shared(name)
        raise AttributeError(f"{name}: slot {self.index} (env {e}, {self.agent}) has no "
                             f"attribute {name!r}; slots read {list(_ENV_ATTRS)}, the shared "
                             f"options {list(_SHARED)} and what set_attr stored on them")

    def write(self, name: str, value) -> None:
        core, e = self._vec.core, self.env_index
        if name in ("k", "l"):
            core.set_gain(e, name, value)
        elif name == "residual_scale":
            core.set_residual_scale(e, value)
        elif name == "scenario":
            core.set_scenario(e, value)
        elif name in _ENV_ATTRS or name in _SHARED:
            raise AttributeError(f"{name}: read-only; set_attr changes {list(_WRITABLE)} of a "
                                 "slot's environment, other names are stored on the slot")
        else:
            self.user[name] = value

    # -- methods (env_method) ------------------------------------------------------------
    def get_wrapper_attr(self, name: str):
        return self.read(name)

    def render(self):
        return self._vec._image(self.env_index)

    def state(self) -> np.ndarray:
        """The global state of the slot's environment, as ``make_env(...).state()``."""
        return self._vec._states()[self.env_index].astype(np.float32)

    def reset(self, *args, **kwargs):
        raise ConfigError("reset: an SB3 VecEnv resets all its environments together (and "
                          "each one when its episode ends); call venv.reset(), or "
                          "set_attr('scenario', ...) to choose an environment's next episode")

    def call(self, name: str, args, kwargs):
        if name in _METHODS or name == "reset":
            return getattr(self, name)(*args, **kwargs)
        if name in self.user and callable(self.user[name]):
            return self.user[name](*args, **kwargs)
        raise AttributeError(f"{name}: slot {self.index} has no method {name!r}; env_method "
                             f"calls {list(_METHODS)} (and callables stored with set_attr)")

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        return self.read(name)


class LeaderFollowerVecEnv(VecEnv):
    """``E`` environments x ``N`` followers as ``E * N`` SB3 slots (parameter sharing).

    Parameters are those of :func:`lfdo_env.make_env` plus ``num_envs`` (E) and ``seed``.
    Observations are float32 ``(E * N, obs_dim)`` (entries named by ``obs_names``), actions
    ``(E * N, dim)``, rewards each follower's own (or the team mean with
    ``shared_reward=True``).
    """

    def __init__(self, scenario=DEFAULTS.scenario, num_envs: int = 8, seed: int | None = None,
                 **kwargs):
        if seed is not None:  # SB3 adds slot indices to it: a string is a TypeError there
            seed = check_int("seed", seed, 0, 2**63 - 1)
        # The episodes' bookkeeping (family draws, per-env RNGs, set_instance, features) is
        # BatchedEnv's, shared with the TorchRL env; this class only speaks SB3.
        self.core = BatchedEnv(scenario, num_envs, **kwargs)
        self.obs_layout = self.core.obs_layout  # the observation layout's name
        self.obs_names = self.core.obs_names
        """The names of a slot's observation entries (``obs[k, j]`` is ``obs_names[j]``),
        as the parallel env's ``obs_names``."""
        proto = self.core.prototype
        if proto.render_mode not in (None, "rgb_array"):
            raise ConfigError(f"render_mode: make_vec_env takes None or 'rgb_array', got "
                              f"{proto.render_mode!r} (SB3's render(mode='human') shows the "
                              "rgb_array images)")
        # each environment's episode so far, (t, x0, x) per step, for get_images(); only
        # recorded with a render_mode, so that training pays nothing for it
        self._hist = None if proto.render_mode is None else [[] for _ in range(self.core.E)]
        self._cache = None  # results shared by the slots within one env_method/get_images
        self.prototype = proto
        self.n, self.dim, self.E = self.core.n, self.core.dim, self.core.E
        self.control, self.family = self.core.control, self.core.family
        self.options = self.core.options  # the validated env options (EnvOptions)
        self.base_scenario = self.core.base_scenario
        agent = proto.possible_agents[0]
        self._slots = [_Slot(self, k) for k in range(self.E * self.n)]
        self._actions = None
        super().__init__(self.E * self.n, proto.observation_space(agent), proto.action_space(agent))
        # the "episode" infos, kept as VecMonitor keeps them (float32 returns, int32 lengths)
        self._t_start = time.time()
        self._ep_returns = np.zeros(self.num_envs, dtype=np.float32)
        self._ep_lengths = np.zeros(self.num_envs, dtype=np.int32)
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
        self._ep_returns[:] = 0
        self._ep_lengths[:] = 0
        if self._hist is not None:
            self._hist = [[self._snapshot(e)] for e in range(self.E)]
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
        if self._hist is not None:
            for e in range(self.E):
                self._hist[e].append(self._snapshot(e))
        obs = self._obs()
        rewards = rew.reshape(-1).astype(np.float32)
        self._ep_returns += rewards
        self._ep_lengths += 1
        ended = terminated | truncated
        dones = np.repeat(ended, self.n)
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        if ended.any():
            finished = np.flatnonzero(ended)
            elapsed = round(time.time() - self._t_start, 6)
            for e in finished:
                for i in range(self.n):
                    k = e * self.n + i
                    infos[k]["terminal_observation"] = obs[k].copy()
                    infos[k]["TimeLimit.truncated"] = not bool(terminated[e])
                    infos[k]["diverged"] = bool(terminated[e])
                    infos[k]["episode"] = {"r": self._ep_returns[k], "l": self._ep_lengths[k],
                                           "t": elapsed}
                    self._ep_returns[k] = 0
                    self._ep_lengths[k] = 0
            self.core.reset_envs(finished)
            fresh = self._obs()
            rows = np.repeat(ended, self.n)
            obs[rows] = fresh[rows]
            if self._hist is not None:
                for e in finished:
                    self._hist[e] = [self._snapshot(e)]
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
        """Per slot: its environment's ``scenario``, ``t``, ``k``, ``l``, ``tau``,
        ``residual_scale`` and ``render_mode``, its ``agent`` and ``env_index``, what
        ``set_attr`` stored on it, or a shared read-only option (``control``, ``family``,
        ``u_max``, ``w_pos``, ...); anything else raises an ``AttributeError`` naming it."""
        return [s.read(attr_name) for s in self._targets(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        """``k``, ``l`` (gains, from the next step on and over later episodes; ``None``:
        the scenario's own gain from the next reset), ``residual_scale`` (from the next
        step on) and ``scenario`` (played from the next reset on; ``None``: back to the
        family or base scenario) belong to the slot's ENVIRONMENT: setting them through
        any of its slots changes it for all N slots of that environment (see
        :meth:`BatchedEnv.set_gain`, ``set_residual_scale``, ``set_scenario``). Other
        read-only names are refused; any other name is stored on the slot itself."""
        for s in self._targets(indices):
            s.write(attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None,
                   **method_kwargs) -> list[Any]:
        """Per slot, on its stepped environment: ``get_wrapper_attr(name)`` (as
        ``get_attr``), ``render()`` (its environment's image, needs
        ``render_mode="rgb_array"``), ``state()`` (its environment's global state, as
        ``make_env(...).state()``). ``reset`` is refused (SB3 resets all environments);
        unknown methods raise an ``AttributeError`` naming them."""
        targets = self._targets(indices)
        self._cache = {}
        try:
            return [s.call(method_name, method_args, method_kwargs) for s in targets]
        finally:
            self._cache = None

    # -- per-environment results, shared by its slots -----------------------------------
    def _shared(self, name: str):
        if name in ("observation_space", "action_space"):
            return getattr(self, name)
        if name in OPTIONS and name not in _RESOLVED:
            return getattr(self.prototype.options, name)
        return getattr(self.prototype, name)

    def _cached(self, key, make):
        if self._cache is None:
            return make()
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    def _states(self) -> np.ndarray:
        return self._cached("state", self.core.state)

    def _snapshot(self, e: int) -> tuple:
        b = self.batch
        return (float(b.t[e]), b.block("x0")[e].copy(), b.block("x")[e].copy())

    def _image(self, e: int) -> np.ndarray:
        if self._hist is None:
            raise ConfigError("render: this VecEnv records no images; pass "
                              "render_mode='rgb_array' to make_vec_env")
        return self._cached(("image", e), lambda: draw(_Picture(self, e), None))

    def render(self, mode: str | None = None):
        """SB3's ``render``: the tiled :meth:`get_images` (``rgb_array``; ``mode="human"``
        shows them with OpenCV). Needs ``render_mode="rgb_array"``."""
        if self._hist is None:
            self._image(0)  # raises: no render_mode
        return super().render(mode)

    def get_images(self) -> list[np.ndarray]:
        """One RGB array (H, W, 3) uint8 per slot: its environment's episode so far, drawn
        as ``make_env(..., render_mode="rgb_array").render()`` draws it (the N slots of an
        environment share one array). Needs ``render_mode="rgb_array"``."""
        if self._hist is None:
            self._image(0)  # raises: no render_mode
        self._cache = {}
        try:
            return [self._image(s.env_index) for s in self._slots]
        finally:
            self._cache = None

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._targets(indices)]

    def close(self) -> None:
        self.prototype.close()

    def __repr__(self) -> str:
        return (f"LeaderFollowerVecEnv(num_envs={self.E}, followers={self.n}, "
                f"slots={self.num_envs}, control={self.control!r}, "
                f"family={getattr(self.family, 'name', None)!r})")


def make_vec_env(scenario=DEFAULTS.scenario, num_envs: int = 8, control: str = DEFAULTS.control,
                 seed: int | None = None, **kwargs) -> LeaderFollowerVecEnv:
    """An SB3 ``VecEnv`` with ``num_envs * N`` follower slots sharing one policy.

    >>> venv = make_vec_env("paper", num_envs=4, family="train", seed=0)
    >>> venv.num_envs
    20
    """
    return LeaderFollowerVecEnv(scenario, num_envs=num_envs, control=control, seed=seed, **kwargs)


__all__ = ["LeaderFollowerVecEnv", "make_vec_env"]
