"""The policy objects: a shipped name, an ``lfdo-train`` run or a model file as a
:class:`LearnedPolicy` (``policy(obs) -> actions``, with its env options and observation
statistics), a classical controller's name as a
:class:`~lfdo_env.envs.policies.ClassicalPolicy`, both through :func:`load_policy`."""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .. import shipped
from ..core.errors import ConfigError, _short, check_int, did_you_mean
from ..envs import make_env
from ..envs.policies import (
    CLASSICAL_KINDS,
    TUNED,
    TUNED_GAINS,
    ClassicalPolicy,
    describe_layout,
    is_classical,
)
from ..registry import find_policy, policy_names
from ..shipped import read_tuned
from ..shipped import reference_tuned_path as tuned_path
from .config import POLICY_KEYS, config_path, policy_layout, read_config
from .zipio import load_sb3

SHIPPED = {name: name for name in policy_names(("learned",))}
"""Learned policies shipped with the package (the ``learned`` entries of the policy
registry, :mod:`lfdo_env.registry`): name -> file stem in ``lfdo_env.baselines``'
``models/``. The model for order k and training seed s is ``<stem>-order<k>-seed<s>.zip``
(its ``.json`` beside it); every shipped training seed is evaluated by ``lfdo-eval``."""





def shipped_models(name: str, order: int) -> dict:
    """``{train_seed: zip path}`` of a shipped policy for ``order``, in increasing seed
    order (files ``<stem>-order<order>-seed<s>.zip``; other names are ignored)."""
    stem = SHIPPED[name]
    pat = re.compile(rf"{re.escape(stem)}-order{int(order)}-seed(\d+)\.zip")
    found = {}
    for z in shipped.models_dir().glob(f"{stem}-order{order}-seed*.zip"):
        m = pat.fullmatch(z.name)
        if m:
            found[int(m.group(1))] = z
    return dict(sorted(found.items()))


def default_seed(name: str, order: int) -> int | None:
    """The training seed :func:`load_policy` picks when none is given: 0 if shipped, else
    the lowest shipped seed (None when the policy has no model for ``order``)."""
    found = shipped_models(name, order)
    if not found:
        return None
    return 0 if 0 in found else min(found)


def resolve_model(name_or_path, order: int = 2, train_seed: int | None = None) -> Path:
    """The model zip of a shipped name (for ``order`` and ``train_seed``; None: seed 0, or
    the lowest shipped seed), an ``lfdo-train`` run directory (its ``model.zip``) or a zip
    path. Raises :class:`ConfigError`."""
    if isinstance(name_or_path, str) and name_or_path in SHIPPED:
        found = shipped_models(name_or_path, order)
        if not found:
            raise ConfigError(f"order: no shipped {name_or_path!r} model for order {order}")
        if train_seed is None:
            return found[default_seed(name_or_path, order)]
        if isinstance(train_seed, bool) or not isinstance(train_seed, int) \
                or train_seed not in found:
            raise ConfigError(f"train_seed: no shipped {name_or_path!r} model for order {order} "
                              f"and train_seed {train_seed!r} (shipped seeds: {list(found)})")
        return found[train_seed]

    path = Path(name_or_path)
    if isinstance(name_or_path, str) and not path.exists() and is_classical(name_or_path):
        raise ConfigError(f"model: {name_or_path!r} is a classical controller, with no model "
                          f"file; load_policy({name_or_path!r}) runs it")
    if path.is_dir():
        path = path / "model.zip"
    if not path.is_file():
        raise ConfigError(f"model: no model file at {str(path)!r}, and {str(name_or_path)!r} is "
                          f"not a policy name{did_you_mean(str(name_or_path), policy_names())}; "
                          "expected a name of lfdo_env.policy_names() or an lfdo-train run "
                          "directory or model .zip")
    return path




class LearnedPolicy:
    """A trained follower policy as a plain callable: ``policy(obs) -> actions``.

    ``obs`` is a dict agent -> observation (as :class:`~lfdo_env.envs.parallel.
    LeaderFollowerParallelEnv` returns it; the result is a dict agent -> action) or an
    array ``(..., obs_dim)`` (the result is an array of actions). The saved observation
    statistics are applied first; actions are deterministic. ``env_options`` are the
    policy's interface among the :func:`lfdo_env.make_env` options it was trained with
    (:data:`POLICY_KEYS`: control mode, action scale, observation options);
    :meth:`make_env` builds an env with them. The training scenario and reward weights
    are in ``training_options``, never applied.

    ``threads``: torch CPU threads while the policy acts (1 is fastest for these small
    networks and keeps a many-core machine from oversubscribing; None leaves torch's
    setting alone). The process-wide setting is restored after each call.
    """

    def __init__(self, model, config: dict, path, threads: int | None = 1):
        self.model, self.config, self.path = model, config, Path(path)
        self.threads = threads
        kw = config["env_kwargs"]
        self.env_options = {k: v for k, v in kw.items() if k in POLICY_KEYS}
        """The policy's interface (:data:`POLICY_KEYS`), applied to every env it runs in."""
        self.training_options = {k: v for k, v in kw.items() if k not in POLICY_KEYS}
        """The rest of its training env's options (:data:`TRAINING_KEYS`): metadata, never
        applied to an env by :meth:`make_env` or ``lfdo-eval``."""
        self.order, self.dim = int(kw.get("order", 2)), int(kw.get("dim", 1))
        self.obs_dim = int(model.observation_space.shape[0])
        self.obs_layout = policy_layout(config)
        """The observation layout the policy was trained on (:func:`policy_layout`)."""
        norm = config.get("obs_norm")
        if norm:
            self._mean = np.asarray(norm["mean"])
            self._std = np.sqrt(np.asarray(norm["var"]) + norm["eps"])
            self._clip = float(norm["clip"])
        else:
            self._mean = None

    def normalize(self, obs):
        """The saved observation normalisation (identity if the model had none)."""
        obs = np.asarray(obs, dtype=np.float64)
        if self._mean is None:
            return obs.astype(np.float32)
        return np.clip((obs - self._mean) / self._std, -self._clip, self._clip).astype(np.float32)

    @property
    def obs_specs(self) -> bool:
        """Whether the policy reads the obs-specs entries (``make_env(obs_specs=True)``)."""
        return bool(self.env_options.get("obs_specs", False))

    def _layout_error(self, shape) -> str:
        got = shape[-1] if len(shape) else None
        integral = bool(self.env_options.get("obs_integral", False))
        mine = f"order {self.order}, dim {self.dim}, obs_specs={self.obs_specs}" + (
            ", obs_integral=True" if integral else "")
        flags = f"obs_specs={self.obs_specs}" + (", obs_integral=True" if integral else "")
        return (f"obs: expected observations of length {self.obs_dim} (the layout this policy "
                f"was trained on: {mine}), got shape {tuple(shape)} ({describe_layout(got)}); "
                f"build the env with policy.make_env(scenario, ...), which applies the "
                f"policy's env options {self.env_options}, or pass {flags} "
                f"to lfdo_env.make_env with a scenario of order {self.order}, dim {self.dim}")

    def check_env(self, env):
        """``env`` if its observations have this policy's layout, else a ConfigError that
        names both layouts and how to get the right env."""
        got = getattr(env, "obs_layout", None)
        if got != self.obs_layout:
            raise ConfigError(f"env: produces observation layout {got!r}, but this policy "
                              f"was trained on {self.obs_layout!r}; build the env with "
                              f"policy.make_env(scenario, ...), which applies the policy's "
                              f"env options {self.env_options} (obs_specs="
                              f"{self.obs_specs}, a scenario of order {self.order}, dim "
                              f"{self.dim})")
        return env

    def act(self, obs):
        as_dict = isinstance(obs, Mapping)
        arr = np.stack([np.asarray(obs[a]) for a in obs]) if as_dict else np.asarray(obs)
        if arr.shape[-1:] != (self.obs_dim,):
            raise ConfigError(self._layout_error(arr.shape))
        if self.threads:
            import torch

            before = torch.get_num_threads()
            torch.set_num_threads(self.threads)
        try:
            act, _ = self.model.predict(self.normalize(arr), deterministic=True)
        finally:
            if self.threads:
                torch.set_num_threads(before)
        return dict(zip(obs, act, strict=False)) if as_dict else act

    __call__ = act

    def make_env(self, scenario="paper", **options):
        """:func:`lfdo_env.make_env` with the policy's env options (``options`` win)."""
        env = make_env(scenario, **{**self.env_options, **options})
        if (env.order, env.dim) != (self.order, self.dim):
            raise ConfigError(f"scenario: has order {env.order}, dim {env.dim}; the policy "
                              f"was trained for order {self.order}, dim {self.dim}")
        return self.check_env(env)

    def __repr__(self) -> str:
        return (f"LearnedPolicy({str(self.path)!r}, algo={self.config['algo']!r}, "
                f"order={self.order}, dim={self.dim}, {self.env_options})")




def load_classical(name: str, tuned=None, order: int | None = None):
    """The :class:`~lfdo_env.envs.policies.ClassicalPolicy` ``name`` (one of
    :func:`~lfdo_env.envs.policies.classical_names`), for scenarios of ``order`` (None: any);
    ``reference-tuned`` reads its gains from ``tuned`` (default :func:`tuned_path`), checked
    as ``lfdo-eval`` checks them."""
    if name != TUNED:
        if tuned is not None:
            raise ConfigError(f"tuned: only {TUNED!r} reads tuned gains, not {name!r}")
        return ClassicalPolicy(name, order=order)
    path = Path(tuned_path() if tuned is None else tuned)
    if not path.is_file():
        raise ConfigError(f"tuned: no tuned gains at {str(path)!r} (lfdo-sweep --classical "
                          "--json PATH writes them)")
    gains = {o: {g: v[g] for g in TUNED_GAINS + ("substeps",) if g in v}
             for o, v in read_tuned(path).items()}
    return ClassicalPolicy(TUNED, gains, path, order=order)


def load_policy(name_or_path="residual-ppo", order: int | None = None,
                train_seed: int | None = None, threads: int | None = 1, tuned=None, env=None):
    """A policy by name, or an ``lfdo-train`` run (its directory, ``model.zip`` or a
    checkpoint ``.zip``), as a plain ``policy(obs) -> actions`` object with
    ``env_options`` and ``make_env(scenario, **options)``.

    Names (:func:`policy_names`):

    - the classical controllers ``"reference"`` (the paper's), ``"reference-tuned"`` (the
      same at the gains of ``tuned``, default the shipped ``reference-tuned.json``: k, l,
      tau per order, applied to whatever scenario the policy runs on, as ``lfdo-eval``
      does), ``"consensus"`` and the observer ablations ``"no-u0-observer"``,
      ``"no-f0-observer"``, ``"no-fi-observer"``: a
      :class:`~lfdo_env.envs.policies.ClassicalPolicy`, for any scenario (``order``
      None), or for scenarios of ``order`` only (its ``make_env`` refuses another);
      ``train_seed`` must be None;
    - the shipped learned policies ``"residual-ppo"``, ``"residual-ppo-lqr"``,
      ``"residual-ppo-robust"``, ``"residual-ppo-robust-lqr"``, ``"residual-ppo-ug"`` and
      ``"residual-ppo-directed"`` (the last two order 2 only) (for ``order``, None: 2,
      and ``train_seed``; None: seed 0, or the lowest shipped), and paths: a
      :class:`LearnedPolicy`, loaded without unpickling anything (:func:`load_sb3`).

    - a policy added with :func:`lfdo_env.register_policy`: what its loader returns for
      ``order`` (None: 2) and ``train_seed``.

    ``order``: None, 1 or 2 (an int: a bool, string or float is a ConfigError naming
    ``order``).

    ``env``: refuse, before anything runs, an env whose observation layout is not the
    one the learned policy was trained on (:meth:`LearnedPolicy.check_env`).

    Every name is an entry of the policy registry (:mod:`lfdo_env.registry`). Anything
    else is a :class:`ConfigError` listing the names.

    A learned policy (stable-baselines3 needed) and a classical one, on scenarios of your
    own (``tests/test_policies.py`` runs this example)::

    >>> policy = load_policy("residual-ppo", order=2)
    >>> env = policy.make_env("paper", graph="star")
    >>> obs, _ = env.reset(seed=0); actions = policy(obs)
    >>> list(actions) == env.possible_agents
    True
    >>> tuned = load_policy("reference-tuned")                 # any order, dim, size
    >>> env = tuned.make_env("paper", graph="ring", dim=2)
    >>> obs, _ = env.reset(seed=0); tuned(obs)["follower_1"].shape
    (2,)
    >>> len(tuned.make_env("paper", family="ood-large").possible_agents)
    10
    """
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise ConfigError(f"name_or_path: expected a policy name or a model path, got "
                          f"{_short(name_or_path)}; expected a name of lfdo_env.policy_names() "
                          "or an lfdo-train run directory or model .zip")
    if order is not None:
        order = check_int("order", order, 1, 2)  # not True, "2" or 2.5
    entry = find_policy(name_or_path)  # a built-in name reads no classical-tuned.json
    if entry is not None and entry.kind == "user":
        if tuned is not None:
            raise ConfigError(f"tuned: only 'reference-tuned' reads tuned gains, not "
                              f"{name_or_path!r}")
        return entry.load(2 if order is None else order, train_seed)
    if entry is not None and entry.kind in CLASSICAL_KINDS:
        if train_seed is not None:
            raise ConfigError(f"train_seed: {name_or_path!r} is a classical controller with no "
                              f"training seeds; got {train_seed!r}")
        return load_classical(name_or_path, tuned, order)
    if tuned is not None:
        raise ConfigError(f"tuned: only 'reference-tuned' reads tuned gains, not "
                          f"{str(name_or_path)!r}")
    order = 2 if order is None else order
    path = resolve_model(name_or_path, order, train_seed)
    cfg = config_path(path)
    if not cfg.is_file():
        raise ConfigError(f"model: no config beside {str(path)!r} (expected {str(cfg)!r}, "
                          "written by lfdo-train); for a model saved by plain SB3 write "
                          f'{cfg.name} as {{"algo": "ppo", "env_kwargs": {{}}}} with the '
                          "algorithm and the make_env options it was trained with (README, "
                          "'Evaluate your own policy')")
    config = read_config(cfg)
    policy = LearnedPolicy(load_sb3(path, config), config, path, threads=threads)
    if env is not None:
        policy.check_env(env)
    return policy
