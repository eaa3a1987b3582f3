"""``E`` leader-follower environments in one compiled batch, framework-neutral.

:class:`BatchedEnv` does the per-environment bookkeeping that every vectorised front end
needs and that must not differ between them: each environment ``e`` has its own RNG,
draws its scenario from the family at each of its resets, puts it in slot ``e`` of the
:class:`~lfdo_env.core.system.Batch` (``set_instance``), refreshes the features and
counts its control steps. A step is one call of the core and one of
:class:`~lfdo_env.envs.features.Features`, whatever ``E`` and ``N``.

Used by the SB3 ``VecEnv`` (:mod:`lfdo_env.envs.vec_env`, which resets finished
environments inside its step) and by the TorchRL env (:mod:`lfdo_env.envs.torchrl_env`,
where TorchRL asks for partial resets). Environment ``e`` behaves exactly as
``make_env(...)`` reset with its seed: same scenario draws, same observations, same
rewards.

    benv = BatchedEnv("paper", num_envs=4, family="train")
    obs = benv.reset(seeds=7)          # env e seeded with 7 + e * N
    obs, rew, terminated, truncated = benv.step(np.zeros((4, benv.n, benv.dim)))
    benv.reset_envs(np.flatnonzero(terminated | truncated))
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from ..core import kernel as kn
from ..core.system import Batch, instantiate
from ..errors import FLOAT32_SAFE, ConfigError, check_int, check_positive
from . import features as ft
from .fastdraw import FastReset, LazyList
from .options import DEFAULTS
from .parallel import LeaderFollowerParallelEnv, check_kwargs, refuse_attacker

FAST_RESETS = True
"""Family resets through :mod:`lfdo_env.envs.fastdraw` (bitwise the draws of the reference
path, ``Family.sample`` + ``instantiate`` per environment, which False restores: the
tests compare the two)."""

MAX_NUM_ENVS = 1 << 20
"""Most environments one batch may hold."""


def check_num_envs(num_envs) -> int:
    return check_int("num_envs", num_envs, 1, MAX_NUM_ENVS)


class BatchedEnv:
    """``num_envs`` environments of :func:`lfdo_env.make_env` advanced together.

    Parameters are those of :func:`lfdo_env.make_env` (validated by it) plus
    ``num_envs`` (E) and ``seed`` (environment ``e`` seeded with ``seed + e * N``; None:
    fresh entropy). Arrays are NumPy; observations ``(E, N, obs_dim)``, rewards
    ``(E, N)``, flags ``(E,)``.

    Attributes
    ----------
    prototype : LeaderFollowerParallelEnv
        The single env that validated the options and defines the spaces.
    batch, feats : Batch, Features
        The core and its features (``feats.obs`` etc. are reused buffers).
    scenarios : list of Scenario
        The scenario of each environment's current episode.
    n_steps : ndarray (E,)
        Control steps of each current episode.
    fixed_scenarios : list of Scenario or None
        Per environment, the scenario its resets play instead of a family/base draw
        (:meth:`set_scenario`); None: draw.
    residual_scales : ndarray (E,)
        Each environment's ``residual_scale`` (:meth:`set_residual_scale`).
    """

    def __init__(self, scenario=DEFAULTS.scenario, num_envs: int = 8, seed: int | None = None,
                 **kwargs):
        check_kwargs(kwargs, ("num_envs", "seed"))
        E = check_num_envs(num_envs)
        refuse_attacker(kwargs, "the batched views (SB3 VecEnv, TorchRL)")
        # The ParallelEnv validates every option and defines the spaces; we reuse it.
        proto = LeaderFollowerParallelEnv(scenario, **kwargs)
        self.prototype = proto
        self.n, self.dim, self.E, self.order = proto.n, proto.dim, E, proto.order
        self.control, self.family = proto.control, proto.family
        self.base_scenario = proto.base_scenario
        self.agents = list(proto.possible_agents)
        # Unseeded environments draw from fresh entropy; seeds take effect through seed()
        # or reset(seeds), each reseeding the environments' RNGs before their next draw.
        self._rngs = [np.random.default_rng() for _ in range(E)]
        self.fixed_scenarios = [None] * E
        self._gains = [None] * E  # per env: None or {"k": ..., "l": ...} set by set_gain
        # with fast family resets, environment 0 draws through the reference path (which
        # validates the family on this base and fixes the batch's shapes) and the others
        # through the fast one; these first draws come from fresh entropy either way
        fast = FAST_RESETS and self.family is not None and E > 1
        first = [self._draw(e) for e in range(1 if fast else E)]
        insts = [instantiate(s, self._rngs[e]) for e, s in enumerate(first)]
        self.scenarios = LazyList(first * E if fast else first)
        self.batch = Batch(insts * E if fast else insts, controller=proto.controller,
                           alpha=proto.alpha)
        self.batch.instances = LazyList(self.batch.instances)
        self.options = proto.options  # the validated env options (EnvOptions)
        self.feats = ft.Features.from_options(self.batch, proto.options)
        self.obs_dim = self.feats.obs_dim
        self.obs_layout = self.feats.obs_layout
        self.obs_names = self.feats.obs_names  # one follower's entries (the last axis of obs)
        self.state_names = self.feats.state_names
        self.state_dim = self.feats.state_dim()
        self.act_hi = proto._act_hi
        # a scalar until set_residual_scale makes it per environment, (E, 1, 1): the same
        # products either way, so a batch where nothing was set steps bitwise as before
        self.act_scale = proto._act_scale
        self.residual_scales = np.full(E, proto.residual_scale)
        self.n_steps = np.array([s.n_steps for s in first] * (E if fast else 1))
        self._offset = np.zeros((E, self.n, self.dim))
        self._fast = FastReset(self) if fast else None
        if self._fast is not None and not self._fast.ok:
            self._fast = None
        if fast:
            rest = np.arange(1, E, dtype=np.int64)
            if self._fast is not None:
                self._fast.reset(rest)
            else:
                for e in rest.tolist():
                    self.reset_env(e)
            self.feats.compute()
        if seed is not None:
            self.seed(seed)

    # -- seeds --------------------------------------------------------------------------
    def env_seeds(self, seeds) -> list:
        """Per-environment seeds from ``seeds``: None (none), an int ``s`` (env ``e`` gets
        ``s + e * N``, as the SB3 VecEnv's slots) or a sequence of E ints or Nones."""
        if seeds is None:
            return [None] * self.E
        if isinstance(seeds, (int, np.integer)) and not isinstance(seeds, (bool, np.bool_)):
            s = check_int("seed", seeds, 0)
            return [s + e * self.n for e in range(self.E)]
        if isinstance(seeds, (Sequence, np.ndarray)) and len(seeds) == self.E:
            return [None if s is None else check_int("seed", s, 0) for s in seeds]
        raise ConfigError(f"seed: expected None, an integer or {self.E} integers/None, "
                          f"got {seeds!r}"[:200])

    def seed(self, seeds) -> None:
        """Reseed the environments' RNGs (see :meth:`env_seeds`); their next resets draw
        from them, so ``seed(s); reset()`` gives env ``e`` the episode of
        ``make_env(...).reset(seed=s + e * N)``."""
        for e, s in enumerate(self.env_seeds(seeds)):
            if s is not None:
                self._rngs[e] = np.random.default_rng(s)

    # -- episodes -----------------------------------------------------------------------
    def _draw(self, e: int):
        fixed = self.fixed_scenarios[e]
        if fixed is not None:
            return fixed
        if self.family is None:
            return self.base_scenario
        return self.family.sample(self._rngs[e], self.base_scenario)

    def reset_env(self, e: int, override=None) -> None:
        """Start a new episode in environment ``e``: a new scenario drawn from its family
        and RNG, or the compatible scenario ``override`` (``reset(options={"scenario":
        ...})`` of the parallel env); call :meth:`compute` (or use :meth:`reset_envs`)
        before reading."""
        sc = self._draw(e) if override is None else override
        if self._gains[e]:
            sc = sc.replace(**self._gains[e])
        self.scenarios[e] = sc
        self.batch.set_instance(e, instantiate(sc, self._rngs[e]))
        self.feats.refresh(e)
        self.n_steps[e] = sc.n_steps

    def reset_envs(self, envs, overrides=None) -> np.ndarray:
        """Reset the environments ``envs`` (indices; ``overrides`` None or one scenario or
        None per index) and return the observations of all."""
        envs = [int(e) for e in envs]
        overrides = [None] * len(envs) if overrides is None else list(overrides)
        fast = []
        can = self._fast is not None and len(set(envs)) == len(envs)
        for e, sc in zip(envs, overrides, strict=False):
            if can and sc is None and self.fixed_scenarios[e] is None and not self._gains[e]:
                fast.append(e)  # a family draw: all of them at once, below
            else:
                self.reset_env(e, sc)
        if fast:
            self._fast.reset(np.array(fast, dtype=np.int64))
        self.feats.compute()
        return self.feats.obs

    def reset(self, seeds=None, overrides=None) -> np.ndarray:
        """Reset every environment (reseeded first with ``seeds``, see :meth:`env_seeds`;
        ``overrides``: None or E scenarios/Nones, see :meth:`reset_env`); the observations
        ``(E, N, obs_dim)`` (float64, the reused ``feats.obs`` buffer)."""
        self.seed(seeds)
        return self.reset_envs(range(self.E), overrides)

    def compute(self) -> None:
        self.feats.compute()

    # -- per-environment settings ---------------------------------------------------------
    def _env(self, e) -> int:
        return check_int("env", e, 0, self.E - 1)

    def set_gain(self, e: int, name: str, value) -> None:
        """Set environment ``e``'s control gain ``k`` or observer gain ``l`` (``name``) to
        ``value`` (positive finite), from its next step on and for its later episodes
        (applied over every scenario it draws or is given); ``None`` returns to the
        scenario's own gain from the next reset.

        Before the episode's first step the episode restarts from its initial state with
        the new gain: exactly ``make_env(..., k=value)`` reset with the same seed. Later,
        the gain changes in the running system; a new ``l`` keeps the observer's current
        estimate (``hat f_i`` in first order, ``hat v_i`` in second order, ``z + l x_i``)
        continuous by shifting its internal state ``z``.
        """
        if name not in ("k", "l"):
            raise ConfigError(f"{name}: not a gain; set_gain sets 'k' or 'l'")
        e = self._env(e)
        if value is None:
            if self._gains[e]:
                self._gains[e] = {g: v for g, v in self._gains[e].items() if g != name} or None
            return
        v = check_positive(name, value)
        self._gains[e] = {**(self._gains[e] or {}), name: v}
        b = self.batch
        old = b.instances[e].scenario
        sc = self.scenarios[e].replace(**{name: v})
        self.scenarios[e] = sc
        inst = dataclasses.replace(b.instances[e], scenario=sc)
        if b.step_idx[e] == 0:
            b.set_instance(e, inst)  # same drawn signals and initial state, new gain
        else:
            if name == "l":
                z = b.slices["zf" if b.order == 1 else "zv"]
                b.y[e, z] += (old.l - v) * b.y[e, b.slices["x"]]
            b.cfg[e, kn.CFG_K if name == "k" else kn.CFG_L] = v
            b.instances[e] = inst
            b._observe_slot(e)  # u_ref at the current time with the new gain
        self.feats.refresh(e)
        self.feats.compute()

    def set_residual_scale(self, e: int, value) -> None:
        """Set environment ``e``'s ``residual_scale`` (positive finite) from its next step
        on; in direct mode it is recorded but, as in ``make_env``, scales nothing."""
        e = self._env(e)
        v = check_positive("residual_scale", value)
        self.residual_scales[e] = v
        if self.control == "residual":
            if np.ndim(self.act_scale) == 0:
                self.act_scale = np.full((self.E, 1, 1), float(self.act_scale))
            self.act_scale[e] = v

    def set_scenario(self, e: int, scenario) -> None:
        """Make environment ``e``'s resets play ``scenario`` (a Scenario or a registered
        name, compatible as for ``reset(options={"scenario": ...})``) from its next reset
        on, instead of drawing from the family; ``None`` returns to the draws."""
        e = self._env(e)
        if scenario is None:
            self.fixed_scenarios[e] = None
            return
        try:
            sc = self.prototype._option_scenario({"scenario": scenario})
        except ConfigError as exc:
            msg = str(exc).removeprefix('options["scenario"]: ').removeprefix("scenario: ")
            raise ConfigError(f"scenario: {msg}") from None
        self.fixed_scenarios[e] = sc

    def check_actions(self, actions, name: str = "actions") -> np.ndarray:
        """``actions`` as float64 ``(E, N, dim)``; a :class:`ConfigError` naming ``name``
        for a wrong shape or a non-finite entry."""
        a = np.asarray(actions, dtype=np.float64)
        want = (self.E, self.n, self.dim)
        if a.shape != want:
            raise ConfigError(f"{name}: expected shape {want} but found {a.shape}")
        if not np.isfinite(a).all():
            e, i = np.argwhere(~np.isfinite(a).all(axis=2))[0]
            raise ConfigError(f"{name}[{e}, {i}] (env {e}, {self.agents[i]}): every entry must "
                              f"be finite, got {a[e, i].tolist()}")
        return a

    def step(self, actions, name: str = "actions"):
        """Advance every environment one control step with ``actions`` (E, N, dim),
        clipped to the action box (and scaled by ``residual_scale`` in residual mode);
        bad actions raise a :class:`ConfigError` naming ``name``.

        Returns ``obs`` (E, N, obs_dim) float64 (the reused ``feats.obs`` buffer), ``rew``
        (E, N) float64 (reused ``feats.rew``), ``terminated`` (E,) (diverged) and
        ``truncated`` (E,) (time limit reached without divergence), both fresh arrays.
        Finished environments are not reset: call :meth:`reset_envs`.
        """
        a = np.clip(self.check_actions(actions, name), -self.act_hi, self.act_hi)
        self._offset[...] = a * self.act_scale
        self.batch.step(self._offset)
        f = self.feats
        f.compute()
        terminated = f.div.copy()
        truncated = (self.batch.step_idx >= self.n_steps) & ~terminated
        return f.obs, f.rew, terminated, truncated

    def state(self) -> np.ndarray:
        """(E, state_dim) float64 global states, see ``Features.state``; always finite as
        ``make_env(...).state()``: after a divergence entries are clipped to +-1e30 and
        NaN reads 0."""
        st = self.feats.state()
        if not (np.abs(st) <= FLOAT32_SAFE).all():  # also catches NaN
            np.nan_to_num(st, copy=False, nan=0.0, posinf=FLOAT32_SAFE, neginf=-FLOAT32_SAFE)
            np.clip(st, -FLOAT32_SAFE, FLOAT32_SAFE, out=st)
        return st

    def close(self) -> None:
        self.prototype.close()


__all__ = ["BatchedEnv", "check_num_envs"]
