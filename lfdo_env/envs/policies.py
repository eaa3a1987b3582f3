"""Classical controllers as policy objects: :class:`ReferencePolicy` (the paper's
controller driving one env you built) and :class:`ClassicalPolicy` (any core controller,
``reference-tuned`` included, with the interface of a loaded learned policy; built by
:func:`lfdo_env.load_policy`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..core import kernel as kn
from ..core.scenario import OVERRIDES, get_scenario
from ..errors import ConfigError, check_int, did_you_mean
from ..registry import find_policy, get_policy, policy_names
from ..shipped import REFERENCE_TUNED, TUNED_GAINS, TUNED_REQUIRED
from . import features as ft
from .parallel import make_env as _make_env


class ReferencePolicy:
    """The paper's reference controller as a policy for one env: the baseline to compare
    a learned (or your own) policy against, and a ready-made ``policy(obs) -> actions``
    to check an env loop with.

    >>> import lfdo_env as L
    >>> env = L.make_env("paper", duration=1.0)
    >>> policy = L.ReferencePolicy(env)
    >>> obs, infos = env.reset(seed=0)
    >>> while env.agents:
    ...     obs, rewards, terms, truncs, infos = env.step(policy(obs))

    ``env`` is the env the policy drives: a
    :class:`~lfdo_env.envs.parallel.LeaderFollowerParallelEnv` (``make_env``; the actions
    are a dict agent -> action) or a :class:`~lfdo_env.envs.gym_env.LeaderFollowerGymEnv`
    (``gym.make``; the actions are the concatenated vector of every follower's action),
    wrappers included (looked through with ``.unwrapped``). What the actions are depends
    on the env's ``control`` mode:

    - ``control="residual"`` (the default): zeros. The env adds the action to the
      reference input, which the simulation evaluates at every integration point, so a
      zero residual *is* the paper's controller, exactly (it reproduces
      :func:`lfdo_env.simulate` to 1e-12).
    - ``control="direct"``: the reference input ``u_ref_i`` at the current time (the
      start of the next control step), clipped to ``[-u_max, u_max]`` and held over the
      step by the env. This differs from the continuous-time controller by the
      zero-order hold only (the env's docstring says by how much).

    The observation is not used: ``policy(obs)``, ``policy()``, ``policy.act(obs)`` all
    give the same actions, read from the env's current state (``u_ref_i`` is a quantity
    each follower computes locally, so this is still a distributed controller). The
    gains and the controller are the env's (``make_env(..., k=2.0)``,
    ``make_env(..., controller="consensus")``): in residual mode this policy always
    leaves the env's own controller in charge.

    To run a classical controller by name on any scenario, with the same interface as a
    learned policy (``policy.make_env(...)``, arrays in and out), use
    ``lfdo_env.load_policy("reference")`` (or ``"reference-tuned"``, ``"consensus"``,
    ...) instead: see :class:`ClassicalPolicy`.
    """

    def __init__(self, env):
        self.env = env
        base = getattr(env, "unwrapped", env)
        self._gym = hasattr(base, "par_env")
        self._par = base.par_env if self._gym else base

    def _actions(self) -> np.ndarray:
        par = self._par
        if par.control == "residual":
            a = np.zeros((par.n, par.dim), dtype=np.float32)
        else:
            a = np.clip(par.batch.out[0, kn.OUT_UREF], -par.u_max, par.u_max).astype(np.float32)
        return a

    def act(self, obs=None):
        a = self._actions()
        if self._gym:
            return a.reshape(-1)
        return dict(zip(self._par.possible_agents, a, strict=False))

    __call__ = act


# -- observation layouts -----------------------------------------------------------------------
def layouts(length: int, obs_integral: bool = False) -> list:
    """Every ``(order, dim, obs_specs)`` whose follower observation has ``length`` entries
    (:func:`lfdo_env.envs.features.obs_dim`, with or without the error integral as
    ``obs_integral`` says); usually one, none for a foreign length."""
    out = []
    for order in (1, 2):
        for specs in (False, True):
            per = ft.obs_dim(order, 1, specs, obs_integral) - ft.obs_dim(order, 0, specs)
            rest = length - ft.obs_dim(order, 0, specs)
            if rest > 0 and rest % per == 0:
                out.append((order, rest // per, specs))
    return out


def describe_layout(length) -> str:
    """``"length 17: order 2, dim 1, obs_specs=False"`` (the layouts of ``length``; with
    ``obs_integral=True`` where the error integral makes up the length)."""
    if length is None:
        return "no observation axis"
    found = [f"order {o}, dim {d}, obs_specs={s}" for o, d, s in layouts(int(length))]
    found += [f"order {o}, dim {d}, obs_specs={s}, obs_integral=True"
              for o, d, s in layouts(int(length), obs_integral=True)]
    if not found:
        return f"length {length}: no lfdo_env observation layout"
    return f"length {length}: " + " or ".join(found)


# -- classical controllers by name -----------------------------------------------------------
TUNED = REFERENCE_TUNED
CLASSICAL_KINDS = ("classical", "ablation", "tuned")


def classical_names() -> tuple:
    """The classical policies :func:`lfdo_env.load_policy` knows (the entries of the policy
    registry, :mod:`lfdo_env.registry`, of :data:`CLASSICAL_KINDS`): the core's controllers
    (:data:`lfdo_env.CONTROLLERS`: the paper's ``reference``, the observer-free
    ``consensus`` and the ablations ``no-u0-observer``, ``no-f0-observer``,
    ``no-fi-observer``), the classical designs (``adrc``, ``lqr``), ``reference-tuned``
    (``reference`` at the gains of ``baselines/models/reference-tuned.json``) and the tuned
    entries of ``classical-tuned.json``, read on the first call, not at import."""
    return tuple(policy_names(CLASSICAL_KINDS))


def is_classical(name) -> bool:
    """Whether ``name`` is one of :func:`classical_names`; a built-in name is answered
    without reading ``classical-tuned.json`` (:func:`lfdo_env.registry.find_policy`)."""
    entry = find_policy(name)
    return entry is not None and entry.kind in CLASSICAL_KINDS


def __getattr__(name):
    # CLASSICAL: classical_names(), computed when asked for (it reads the registry's tuned
    # entries, which importing lfdo_env must not)
    if name == "CLASSICAL":
        return classical_names()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class ClassicalPolicy:
    """A classical controller as a policy object, with the interface of a loaded learned
    policy (:class:`~lfdo_env.checkpoints.LearnedPolicy`): ``policy(obs) -> actions`` (a dict
    agent -> observation gives a dict agent -> action, an array ``(..., obs_dim)`` an
    array ``(..., dim)``), ``env_options`` and ``make_env(scenario, **options)``.
    Made by :func:`lfdo_env.load_policy` (``load_policy("reference-tuned")``).

    The controller runs inside the simulation (at the integration rate, as in
    :func:`lfdo_env.simulate`); the actions are zero residuals. So the policy needs an env
    in ``control="residual"`` mode that runs its controller: build it with
    :meth:`make_env`, which takes any scenario (a registered name, a
    :class:`~lfdo_env.core.scenario.Scenario`, overrides, a ``family``) and sets
    ``controller`` and, for ``reference-tuned``, the tuned ``k``, ``l``, ``tau`` of the
    scenario's order, on every family draw, as ``lfdo-eval`` does. In an env you built
    yourself the zero actions leave that env's controller and gains in charge (pass
    :meth:`env_options_for` to ``make_env`` to get the policy's).

    ``name``: one of :func:`classical_names` (``CLASSICAL``). ``gains``
    (``reference-tuned`` only): ``{order: {"k", "l", "tau"}}`` and optionally ``"kv"``,
    ``"f0_rate"``, ``"f_rate"`` (:data:`TUNED_GAINS`); ``path``: where they were read.
    ``order``: None (the default), and ``dim`` and ``obs_dim`` are None: a classical
    controller runs on any order, dimension and number of followers; ``order`` 1 or 2
    (``load_policy(name, order=1)``): :meth:`make_env` refuses a scenario of the other
    order, as a learned policy's does.
    """

    order = dim = obs_dim = None

    def __init__(self, name: str = "reference", gains: Mapping | None = None, path=None,
                 order: int | None = None):
        if not is_classical(name):
            raise ConfigError(f"name: unknown classical policy {name!r}"
                              f"{did_you_mean(name, classical_names())}; expected one of "
                              f"{list(classical_names())}")
        self.name = name
        self.order = None if order is None else check_int("order", order, 1, 2)
        self.path = None if path is None else Path(path)
        entry = get_policy(name)
        self.controller = entry.controller  # the core's (a design's: observer-pd)
        # a classical design (adrc, lqr) is set by its name: make_env applies its gains
        self.env_options = {"control": "residual",
                            "controller": name if entry.options is not None else self.controller}
        self.gains = {}
        if name == TUNED:
            if not isinstance(gains, Mapping) or not gains:
                raise ConfigError(f"gains: {TUNED!r} needs its gains {{order: {{'k', 'l', "
                                  "'tau'}}}} (lfdo_env.load_policy reads them)")
            for o, g in gains.items():
                if o not in (1, 2) or isinstance(o, bool):
                    raise ConfigError(f"gains: unknown order {o!r}; expected 1 or 2")
                vals = {}
                if isinstance(g, Mapping):
                    bad = sorted(set(g) - set(TUNED_GAINS) - {"substeps"})
                    if bad:
                        raise ConfigError(f"gains[{o}].{bad[0]}: not a gain; expected among "
                                          f"{list(TUNED_GAINS)}")
                for key in TUNED_GAINS:
                    if key not in TUNED_REQUIRED and isinstance(g, Mapping) and key not in g:
                        continue
                    v = g.get(key) if isinstance(g, Mapping) else None
                    if isinstance(v, bool) or not isinstance(v, (int, float)) \
                            or not math.isfinite(v) or v <= 0:
                        raise ConfigError(f"gains[{o}].{key}: expected a positive finite "
                                          f"number, got {v!r}")
                    vals[key] = float(v)
                if isinstance(g, Mapping) and "substeps" in g:  # physics sub-steps, an int
                    s = g["substeps"]
                    if isinstance(s, bool) or not isinstance(s, int) or s < 1:
                        raise ConfigError(f"gains[{o}].substeps: expected a positive "
                                          f"integer, got {s!r}")
                    vals["substeps"] = s
                self.gains[o] = vals
        elif gains is not None:
            raise ConfigError(f"gains: only {TUNED!r} takes gains; {name!r} runs at the "
                              "scenario's")
        self._dims: dict = {}  # obs_dim -> dim of the envs make_env built

    def env_options_for(self, order: int) -> dict:
        """The :func:`lfdo_env.make_env` options of this policy on a scenario of ``order``:
        ``env_options`` plus, for ``reference-tuned``, that order's ``k``, ``l``, ``tau``."""
        if self.name != TUNED:
            return dict(self.env_options)
        if order not in self.gains:
            where = f" in {str(self.path)!r}" if self.path else ""
            raise ConfigError(f"order: no {TUNED!r} gains for order {order}{where} (it has "
                              f"orders {sorted(self.gains)}; lfdo-sweep --classical --order "
                              f"{order} tunes them)")
        return {**self.env_options, **self.gains[order]}

    def make_env(self, scenario="paper", **options):
        """:func:`lfdo_env.make_env` running this controller on ``scenario`` (anything
        ``make_env`` takes: a name or a Scenario, scenario overrides, ``family``, reward
        options); ``options`` win over the policy's gains."""
        if options.get("control", "residual") != "residual":
            raise ConfigError(f"control: {self.name!r} runs inside the simulation and acts "
                              "with zero residuals, which needs control='residual'; for "
                              "control='direct' use lfdo_env.ReferencePolicy(env)")
        mine = self.env_options["controller"]
        if options.get("controller", mine) != mine:
            raise ConfigError(f"controller: {self.name!r} runs controller {mine!r}, "
                              f"not {options['controller']!r}; load_policy("
                              f"{options['controller']!r}) runs that one")
        overrides = {k: v for k, v in options.items() if k in OVERRIDES}
        order = get_scenario(scenario, **overrides).order
        if self.order is not None and order != self.order:
            raise ConfigError(f"scenario: has order {order}; the policy was loaded for order "
                              f"{self.order} (load_policy({self.name!r}, order="
                              f"{self.order})); pass a scenario of order {self.order} (e.g. "
                              f"order={self.order}), or load it without order to run any")
        env = _make_env(scenario, **{**self.env_options_for(order), **options})
        self._dims[int(env.observation_space(env.possible_agents[0]).shape[0])] = env.dim
        return env

    def _dim(self, length) -> int:
        if length in self._dims:
            return self._dims[length]
        dims = sorted({d for _, d, _ in layouts(length)}) if length is not None else []
        if len(dims) != 1:
            raise ConfigError(f"obs: cannot tell the action size of {self.name!r} from "
                              f"observations of {describe_layout(length)}; build the env with "
                              "policy.make_env(scenario, ...)")
        return dims[0]

    def act(self, obs):
        as_dict = isinstance(obs, Mapping)
        if as_dict and not obs:
            return {}
        arr = np.stack([np.asarray(obs[a]) for a in obs]) if as_dict else np.asarray(obs)
        act = np.zeros(arr.shape[:-1] + (self._dim(arr.shape[-1] if arr.ndim else None),),
                       np.float32)
        return dict(zip(obs, act, strict=False)) if as_dict else act

    __call__ = act

    def __repr__(self) -> str:
        extra = f", gains={self.gains}, path={str(self.path)!r}" if self.name == TUNED else ""
        extra += f", order={self.order}" if self.order is not None else ""
        return f"ClassicalPolicy({self.name!r}{extra})"
