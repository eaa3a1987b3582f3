"""The attacker agent against a frozen defender, as a single-agent Gymnasium env, and the
scripted (fixed-mode) attackers that play the same agent under the same budget.

(Above :mod:`lfdo_env.envs`, beside the package's top: it loads the defender through
:mod:`lfdo_env.checkpoints` and records episodes with :mod:`lfdo_env.metrics`.)

:class:`AttackerEnv` wraps :func:`lfdo_env.make_env` with ``attacker=True``: each step it
asks the defender policy (a name of :func:`lfdo_env.policy_names` or an ``lfdo-train`` run,
loaded by :func:`lfdo_env.load_policy`; a classical one acts with zero residuals on its base
controller, a learned residual with its network) for the followers' actions and exposes
``attacker_0``'s observation, action and reward (docs/attacks.md)::

    >>> from lfdo_env.attacker import AttackerEnv, scripted_attacker
    >>> env = AttackerEnv("lqr-tuned", attack_budget=10.0, attack_scale=1.0, duration=5.0)
    >>> obs, info = env.reset(seed=1_000_000)
    >>> bias = scripted_attacker("bias", env, seed=1_000_000)
    >>> obs, reward, terminated, truncated, info = env.step(bias(obs))

The scripted attackers (:data:`FIXED_MODES`) are the fixed attack modes of the scenario
fields (``attack_mode`` bias, ramp, random, replay) re-expressed as policies of the same
agent, so that they inject through the same links, under the same ``attack_scale`` box and
the same energy accounting (``sum_k ||a_k||^2 dt <= attack_budget``) as a learned attacker;
each spends the budget over the whole episode (the attack window: ``attack_mode="external"``
acts from ``t = 0``), by the rule of its class.
"""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium
import numpy as np

from .checkpoints import load_policy
from .core.scenario import OVERRIDES, get_scenario
from .envs.families import get_family
from .envs.parallel import ATTACKER, check_kwargs
from .errors import ConfigError, check_int, check_positive, unknown_name
from .metrics import EpisodeRecorder, episode_metrics
from .registry import policy_names

ATTACKER_ENV_ID = "lfdo_env/Attacker-v0"
"""The Gymnasium id of :class:`AttackerEnv` (``gymnasium.make(ATTACKER_ENV_ID,
defender=..., ...)``)."""

DEFAULT_DEFENDER = "lqr-tuned"
DEFAULT_FAMILY = "attack-links"
DEFAULT_BUDGET = 10.0
"""``attack_budget`` of :class:`AttackerEnv` and ``lfdo-attack`` (the parallel env's default
is 100): chosen on DEV episodes so that the fixed modes do measurable damage to
``lqr-tuned`` without saturating (bias about 2x, replay about 2.6x its RMS error;
docs/data/attacks/budget_sweep.py)."""
DEFAULT_SCALE = 1.0
"""``attack_scale`` of :class:`AttackerEnv` and ``lfdo-attack`` (the parallel env's default
is 5): about five times the per-entry level at which the bias spends the default budget
over a 100 s episode (0.18), so that the ramp (1.73x that level at its end) is never
clipped and a learned attacker may still concentrate its energy."""

VIEW_ARGS = ("defender", "family", "attack_budget", "attack_scale", "train_seed",
             "record", "reward", "w_vel")
"""The keywords of :class:`AttackerEnv` besides the env options and scenario overrides."""


def _check_defender(defender) -> None:
    if isinstance(defender, (str, Path)) and (Path(defender).exists()
                                              or str(defender) in policy_names()):
        return
    raise ConfigError(unknown_name("defender", defender, policy_names(), "policy",
                                   "lfdo_env.policy_names()",
                                   " or an lfdo-train run directory or model .zip"))


class AttackerEnv(gymnasium.Env):
    """``attacker_0`` of :class:`~lfdo_env.envs.parallel.LeaderFollowerParallelEnv` against
    a frozen defender, as a single-agent Gymnasium env.

    ## Action Space

    ``Box(-1, 1, (n_msg * dim,), float32)``: times ``attack_scale`` the vector added to
    every entry of every message on the attacked links (``n_msg`` = 2 in first order:
    hat u0, hat f0; 3 in second: and hat v0), scaled down where the episode's energy
    ``sum ||a||^2 dt`` would pass ``attack_budget`` (then silent).

    ## Observation Space

    The parallel env's ``attacker_0`` observation (``env.obs_names``): the intercepted
    messages of the attacked senders, their indicators, ``t / duration`` and the budget
    left over ``attack_budget``. The attacker never sees the followers' states.

    ## Rewards

    The parallel env's ``attacker_0`` reward, the followers' mean tracking cost of the
    step, with this view's defaults ``reward="tracking"`` and ``w_vel=0``: ``mean_i
    ||x_i - x_0||^2 dt``, whose episode sum is T times the squared RMS tracking error that
    ``lfdo-eval`` reports (``rms_error``). ``info``: ``energy`` (this step), ``spent``,
    ``budget_left``, ``diverged``, ``t``.

    ## Episode End

    As the parallel env: truncated at the scenario's duration, terminated on divergence
    (a win for the attacker).

    ## Arguments

    ``defender`` (a policy name or an ``lfdo-train`` run; default ``"lqr-tuned"``),
    ``family`` (default ``"attack-links"``; None: the scenario, which then needs
    ``attack_fraction > 0``), ``attack_budget`` (> 0), ``attack_scale`` (> 0),
    ``train_seed`` (which shipped seed of a learned defender), ``record`` (keep the
    episode for :meth:`episode_row`, lfdo-eval's metrics row), ``scenario`` and every
    other :func:`lfdo_env.make_env` option or scenario override (``duration``, ...).
    ``reset(seed=s)`` seeds the family draw as the parallel env does.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, defender=DEFAULT_DEFENDER, family=DEFAULT_FAMILY, scenario="paper",
                 attack_budget: float = DEFAULT_BUDGET, attack_scale: float = DEFAULT_SCALE,
                 train_seed: int | None = None, record: bool = False,
                 reward: str = "tracking", w_vel: float = 0.0, render_mode=None, **kwargs):
        check_kwargs(kwargs, VIEW_ARGS)
        if "attacker" in kwargs:
            raise ConfigError("attacker: AttackerEnv always plays the attacker agent; drop "
                              "the argument")
        self.attack_budget = check_positive("attack_budget", attack_budget)
        self.attack_scale = check_positive("attack_scale", attack_scale)
        _check_defender(defender)
        if family is not None:
            get_family(family)  # a ConfigError naming family, with suggestions
        overrides = {k: v for k, v in kwargs.items() if k in OVERRIDES}
        order = get_scenario(scenario, **overrides).order
        self.defender_name = str(defender)
        self.defender = load_policy(defender, order=order, train_seed=train_seed)
        try:
            self.par_env = self.defender.make_env(
                scenario, family=family, attacker=True, attack_budget=self.attack_budget,
                attack_scale=self.attack_scale, reward=reward, w_vel=w_vel,
                render_mode=render_mode, **kwargs)
        except ConfigError as exc:
            if str(exc).startswith("attacker:"):
                raise ConfigError(f"family: {family!r} draws no attacked links "
                                  f"(attack_fraction = 0); use an attack family such as "
                                  f"'attack-links' or pass attack_fraction=... ({exc})") from None
            raise
        self.family = family
        self.record = bool(record)
        self.render_mode = render_mode
        p = self.par_env
        self.observation_space = p.observation_space(ATTACKER)
        self.action_space = p.action_space(ATTACKER)
        self.obs_names = p.attacker_obs_names
        self.n, self.dim, self.order = p.n, p.dim, p.order
        self.n_msg = p._n_msg
        self.obs_scale = float(p.feats.obs_scale)
        self._rec = None
        self._spent = 0.0
        self._obs = None

    # the episode's constants, for the scripted attackers
    @property
    def dt(self) -> float:
        return float(self.par_env.batch.dt)

    @property
    def n_steps(self) -> int:
        return int(self.par_env.scenario.n_steps)

    @property
    def action_dim(self) -> int:
        return int(self.action_space.shape[0])

    def _followers_obs(self, obs: dict) -> dict:
        return {a: obs[a] for a in self.par_env.followers}

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            check_int("seed", seed, 0)
        super().reset(seed=seed)
        obs, infos = self.par_env.reset(seed=seed, options=options)
        if self.record:
            self._rec = EpisodeRecorder(self.par_env)
            self._rec.start()
        self._obs = obs
        self._spent = 0.0
        info = dict(infos[ATTACKER], spent=0.0)
        return obs[ATTACKER], info

    def step(self, action):
        if self._obs is None:
            raise ValueError("action: the episode was never started; call reset() first")
        actions = self.defender(self._followers_obs(self._obs))
        actions[ATTACKER] = np.asarray(action, dtype=np.float32).reshape(self.action_space.shape)
        obs, rew, term, trunc, infos = self.par_env.step(actions)
        if self._rec is not None:
            self._rec.record(term)
        self._obs = obs
        info = dict(infos[ATTACKER])
        self._spent += info["energy"]
        info["spent"] = self._spent
        if term[ATTACKER] or trunc[ATTACKER]:
            self._obs = None
        return (obs[ATTACKER], float(rew[ATTACKER]), bool(term[ATTACKER]),
                bool(trunc[ATTACKER]), info)

    def episode_row(self) -> dict:
        """lfdo-eval's metrics row (:func:`lfdo_env.episode_metrics`: ``rms_error``, ...)
        of the episode so far; needs ``record=True``."""
        if self._rec is None:
            raise ConfigError("record: build the env with record=True to get episode rows")
        return episode_metrics(self._rec, policy=self.defender_name)

    def render(self):
        return self.par_env.render()

    def close(self):
        self.par_env.close()


# -- scripted attackers ----------------------------------------------------------------------
class ScriptedAttacker:
    """A fixed attack mode as a policy of ``attacker_0``: ``reset(env, seed)`` at the start
    of each episode, then ``attacker(obs) -> action`` each step (obs: the attacker's).

    Every mode spends ``attack_budget`` over the whole episode (``n_steps`` steps of
    ``dt``) by a rule of its own; ``direction`` (bias, ramp: a vector of ``n_msg * dim``,
    default all ones) is the direction of the injection. An injection beyond the
    ``attack_scale`` box is clipped to it (the mode then spends less)."""

    mode = ""

    def __init__(self, direction=None):
        self.direction = None if direction is None else np.asarray(direction, dtype=float)

    def reset(self, env: AttackerEnv, seed=None) -> ScriptedAttacker:
        self.env, self.k = env, 0
        D = env.action_dim
        d = np.ones(D) if self.direction is None else self.direction.ravel()
        if d.shape != (D,) or not np.isfinite(d).all() or not np.any(d):
            raise ConfigError(f"direction: expected {D} finite entries, not all zero, got "
                              f"{self.direction!r}")
        self.unit = d / np.linalg.norm(d)
        self.T = env.n_steps * env.dt
        self._reset(env, seed)
        return self

    def _reset(self, env, seed) -> None:
        pass

    def __call__(self, obs) -> np.ndarray:
        inj = self._injection(np.asarray(obs, dtype=np.float64))
        self.k += 1
        return np.clip(inj / self.env.attack_scale, -1.0, 1.0).astype(np.float32)

    def _injection(self, obs) -> np.ndarray:
        raise NotImplementedError


class BiasAttack(ScriptedAttacker):
    """A constant injection ``m * unit`` with ``m**2 T = attack_budget``: the budget spent
    evenly over the episode."""

    mode = "bias"

    def _injection(self, obs):
        return self.unit * math.sqrt(self.env.attack_budget / self.T)


class RampAttack(ScriptedAttacker):
    """An injection ``c t unit`` growing from zero (``t`` the end of the step, when it is
    delivered), ``c`` such that the episode's energy ``sum_k (c t_k)**2 dt`` is the budget:
    a slow drift, at its end ``sqrt(3)`` times the bias's level."""

    mode = "ramp"

    def _reset(self, env, seed):
        n, dt = env.n_steps, env.dt
        s = dt ** 3 * n * (n + 1) * (2 * n + 1) / 6.0  # sum_k ((k + 1) dt)**2 dt
        self.c = math.sqrt(env.attack_budget / s)

    def _injection(self, obs):
        return self.unit * self.c * (self.k + 1) * self.env.dt


class RandomAttack(ScriptedAttacker):
    """Noise: each step a direction uniform on the sphere (from the episode's seed), at
    the bias's norm (the same energy per step)."""

    mode = "random"

    def _reset(self, env, seed):
        self.rng = np.random.default_rng(seed)

    def _injection(self, obs):
        g = self.rng.standard_normal(self.unit.shape)
        return g / np.linalg.norm(g) * math.sqrt(self.env.attack_budget / self.T)


class ReplayAttack(ScriptedAttacker):
    """Replay: silent for the first ``record_at`` of the episode (default 10%), it then
    records the attacked senders' messages (their mean) and injects, each step, what turns
    the current ones (their mean) back into the recording, at most an even share of the
    budget left over the steps left (the carry-over of quiet steps is spent later)."""

    mode = "replay"

    def __init__(self, direction=None, record_at: float = 0.1):
        super().__init__(direction)
        self.record_at = record_at

    def _reset(self, env, seed):
        self.k0 = int(self.record_at * env.n_steps)
        self.rec = None
        self.spent = 0.0

    def _mean_msg(self, obs):
        env = self.env
        m = obs[:env.n * env.action_dim].reshape(env.n, env.action_dim) / env.obs_scale
        sends = obs[env.n * env.action_dim:env.n * env.action_dim + env.n] > 0.5
        return m[sends].mean(axis=0) if sends.any() else np.zeros(env.action_dim)

    def _injection(self, obs):
        env = self.env
        if self.k < self.k0:
            return np.zeros(env.action_dim)
        cur = self._mean_msg(obs)
        if self.rec is None:
            self.rec = cur
        inj = np.clip(self.rec - cur, -env.attack_scale, env.attack_scale)
        share = max(env.attack_budget - self.spent, 0.0) / (env.n_steps - self.k)
        e = float(inj @ inj) * env.dt
        if e > share:
            inj = inj * math.sqrt(share / e)
        self.spent += float(inj @ inj) * env.dt
        return inj


class NoAttack(ScriptedAttacker):
    """No injection (the defender alone, on the same episodes)."""

    mode = "none"

    def _injection(self, obs):
        return np.zeros(self.env.action_dim)


FIXED_MODES = {c.mode: c for c in (BiasAttack, RampAttack, RandomAttack, ReplayAttack)}
"""The scripted fixed attack modes, by name."""
ATTACKERS = {"none": NoAttack, **FIXED_MODES}


RESIDUAL_BASES = ("bias", "ramp", "replay")
"""The fixed modes a learned attacker may correct (``lfdo-attack train --base-mode``): the
deterministic ones."""


def on_base(base_action, action) -> np.ndarray:
    """The action a residual attacker plays: its fixed mode's action plus its own, clipped to
    the action box ``[-1, 1]`` (the budget then cuts it as any action)."""
    return np.clip(np.asarray(base_action, np.float32) + np.asarray(action, np.float32),
                   -1.0, 1.0).astype(np.float32)


class ResidualAttackerEnv(gymnasium.Wrapper):
    """:class:`AttackerEnv` whose action is a residual on the fixed mode ``mode`` (one of
    :data:`RESIDUAL_BASES`): each step plays :func:`on_base` of the mode's action (the
    scripted attacker, reset at every episode) and the given one, so that the zero action
    is exactly the fixed mode and a learned residual starts where the strongest fixed mode
    is (``lfdo-attack train --base-mode``). Observations, rewards, the box and the budget
    are the wrapped env's."""

    def __init__(self, env: AttackerEnv, mode: str):
        if mode not in RESIDUAL_BASES:
            raise ConfigError(unknown_name("base_mode", mode, list(RESIDUAL_BASES),
                                           "deterministic fixed mode"))
        super().__init__(env)
        self.mode = mode
        self.base = None
        self._obs = None

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.base = ATTACKERS[self.mode]().reset(self.env.unwrapped, seed)
        self._obs = obs
        return obs, info

    def step(self, action):
        if self._obs is None:
            raise ValueError("action: the episode was never started; call reset() first")
        a = np.asarray(action, np.float32).reshape(self.action_space.shape)
        obs, r, term, trunc, info = self.env.step(on_base(self.base(self._obs), a))
        self._obs = None if (term or trunc) else obs
        return obs, r, term, trunc, info


def scripted_attacker(mode: str, env: AttackerEnv, seed=None, **kwargs) -> ScriptedAttacker:
    """The scripted attacker ``mode`` (``"none"`` or one of :data:`FIXED_MODES`), reset for
    ``env``'s current episode (call after ``env.reset``; ``seed``: the random mode's)."""
    if mode not in ATTACKERS:
        raise ConfigError(unknown_name("mode", mode, list(ATTACKERS), "attack mode"))
    return ATTACKERS[mode](**kwargs).reset(env, seed)


def register() -> None:
    """Register :data:`ATTACKER_ENV_ID` with Gymnasium (idempotent)."""
    if ATTACKER_ENV_ID not in gymnasium.registry:
        gymnasium.register(ATTACKER_ENV_ID,
                           entry_point="lfdo_env.attacker:AttackerEnv")


register()

__all__ = ["ATTACKER_ENV_ID", "AttackerEnv", "ResidualAttackerEnv", "RESIDUAL_BASES",
           "on_base", "ScriptedAttacker", "BiasAttack", "RampAttack",
           "RandomAttack", "ReplayAttack", "NoAttack", "FIXED_MODES", "ATTACKERS",
           "scripted_attacker", "register"]
