"""Robustness as a game: the defenders' side. The followers of attacked environments as one
parameter-sharing stable-baselines3 ``VecEnv``, each episode's attacker drawn from a
population (fictitious play's mixture of the attackers met so far), so that ``lfdo-train
--attackers ...`` trains a defender residual against them.

    >>> from lfdo_env.attacker import BiasAttack
    >>> from lfdo_env.game import DefenderVecEnv
    >>> venv = DefenderVecEnv([BiasAttack], num_envs=2, controller="lqr-tuned",
    ...                       family="attack-links", duration=1.0)
    >>> venv.num_envs, venv.reset().shape
    (10, (10, 17))

Each slot is one follower of one of ``num_envs`` PettingZoo environments
(:class:`~lfdo_env.envs.parallel.LeaderFollowerParallelEnv` with ``attacker=True``); the
attacker agent of each environment acts with a population member drawn uniformly at every
reset, frozen (a learned one deterministically; :class:`~lfdo_env.attacker.LearnedAttacker`,
the scripted fixed modes of :mod:`lfdo_env.attacker`). The followers' observation, action
and reward are the plain environment's (the attacker changes only what crosses the
attacked links), so a defender trained here runs, and is evaluated, in the plain env: its
run records the plain env options. The loop over environments runs in Python (about 4,500
environment steps per second on one core without the policy), so a game is far slower per
follower-step than ``lfdo-train``'s compiled batch.
"""

from __future__ import annotations

import numpy as np

from .attacker import DEFAULT_BUDGET, DEFAULT_SCALE, AttackerEnv
from .envs.families import refuse_test_seeds
from .envs.parallel import ATTACKER
from .errors import ConfigError, check_int

SEED_SPAN = 500_000
"""The first resets' seeds lie in ``[0, SEED_SPAN)``: training seeds, below
``VALIDATION_SEEDS`` (5 * 10**5 ...), so a game never draws a validation, dev or test
episode."""


def _vec_env_base():
    from stable_baselines3.common.vec_env import VecEnv

    return VecEnv


class DefenderVecEnv(_vec_env_base()):
    """``num_envs`` attacked environments' followers as ``num_envs * N`` VecEnv slots
    (module docstring). ``attackers``: factories ``() -> attacker`` (a scripted mode's class:
one per environment, it keeps per-episode state; a learned attacker shared by a lambda;
``lfdo-train --attackers`` builds them); ``seed``: the first
    resets seed environment k with ``(seed * num_envs + k) % SEED_SPAN`` (the later ones
    continue each environment's own RNG), and the population draws come from
    ``np.random.default_rng(seed)``; ``attack_budget``, ``attack_scale``: the attacker
    agent's; ``env_options``: the plain env's options as ``lfdo-train`` records them
    (``controller``: the defender's base, ``family``, ``control``, ``residual_scale``, the
    observation options and scenario overrides)."""

    render_mode = None

    def __init__(self, attackers, num_envs: int = 4, seed: int = 0,
                 attack_budget: float = DEFAULT_BUDGET, attack_scale: float = DEFAULT_SCALE,
                 **env_options):
        self.K = check_int("num_envs", num_envs, 1, 4096)
        self.seed_ = check_int("seed", seed, 0)
        first = [(self.seed_ * self.K + k) % SEED_SPAN for k in range(self.K)]
        refuse_test_seeds("DefenderVecEnv", first)
        opts = dict(env_options)
        base = opts.pop("controller", "reference")
        scenario = opts.pop("scenario", "paper")
        family = opts.pop("family", None)
        self.ctx = [AttackerEnv(defender=base, family=family, scenario=scenario,
                                attack_budget=attack_budget, attack_scale=attack_scale,
                                reward=opts.get("reward", "log-tracking"),
                                w_vel=opts.get("w_vel", 1.0),
                                **{k: v for k, v in opts.items()
                                   if k not in ("reward", "w_vel")})
                    for _ in range(self.K)]
        self.factories = list(attackers)
        self._rng = np.random.default_rng(self.seed_)
        self._first = first
        self._started = [False] * self.K
        p = self.ctx[0].par_env
        self.n, self.dim, self.followers = p.n, p.dim, list(p.followers)
        self.obs_layout = p.obs_layout
        self.obs_names = p.obs_names
        self.episode_steps = int(p.scenario.n_steps)
        self._att = [None] * self.K
        self._aobs = [None] * self.K
        self._actions = None
        self.drawn = []  # population index of every episode started (for the record)
        self.spent = np.zeros(self.K)  # the attacker's energy this episode, per environment
        self.max_spent = 0.0  # the most any finished episode's attacker spent
        super().__init__(self.K * self.n, p.observation_space(self.followers[0]),
                         p.action_space(self.followers[0]))

    # -- episodes -----------------------------------------------------------------------
    def _start(self, k: int) -> np.ndarray:
        ae = self.ctx[k]
        seed = None if self._started[k] else self._first[k]
        self._started[k] = True
        obs, _ = ae.par_env.reset(seed=seed)
        self.spent[k] = 0.0
        j = int(self._rng.integers(len(self.factories)))
        self.drawn.append(j)
        self._att[k] = self.factories[j]().reset(ae, seed=int(self._rng.integers(2**31)))
        self._aobs[k] = obs[ATTACKER]
        return np.stack([obs[f] for f in self.followers])

    def reset(self):
        return np.concatenate([self._start(k) for k in range(self.K)]).astype(np.float32)

    def step_async(self, actions) -> None:
        a = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1)
        if not np.isfinite(a).all():
            raise ConfigError("actions: NaN or inf in the defenders' actions")
        self._actions = a

    def step_wait(self):
        obs_out, rew_out, done_out, infos = [], [], [], []
        for k in range(self.K):
            p = self.ctx[k].par_env
            acts = {f: self._actions[k * self.n + i] for i, f in enumerate(self.followers)}
            acts[ATTACKER] = self._att[k](self._aobs[k])
            obs, rew, term, trunc, info = p.step(acts)
            o = np.stack([obs[f] for f in self.followers])
            r = np.array([rew[f] for f in self.followers], dtype=np.float32)
            over = not p.agents
            self._aobs[k] = obs.get(ATTACKER)
            self.spent[k] += info[ATTACKER]["energy"]
            if over:
                self.max_spent = max(self.max_spent, float(self.spent[k]))
            inf = [dict(info[f]) for f in self.followers]
            if over:
                for i, f in enumerate(self.followers):
                    inf[i]["terminal_observation"] = o[i]
                    inf[i]["TimeLimit.truncated"] = bool(trunc[f]) and not bool(term[f])
                o = self._start(k)
            obs_out.append(o)
            rew_out.append(r)
            done_out.append(np.full(self.n, over))
            infos += inf
        return (np.concatenate(obs_out).astype(np.float32), np.concatenate(rew_out),
                np.concatenate(done_out), infos)

    # -- the VecEnv interface's rest ------------------------------------------------------
    def close(self) -> None:
        for ae in self.ctx:
            ae.close()

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name, value, indices=None) -> None:
        raise ConfigError(f"set_attr: DefenderVecEnv has no per-slot attribute {attr_name!r}")

    def env_method(self, method_name, *args, indices=None, **kwargs):
        raise ConfigError(f"env_method: DefenderVecEnv has no per-slot method {method_name!r}")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._indices(indices)]

    def seed(self, seed=None):
        return [None] * self.num_envs

    def _indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else indices
