"""The env options of :func:`lfdo_env.make_env`, each declared once.

:data:`OPTIONS` holds one frozen :class:`Option` per keyword of
:class:`~lfdo_env.envs.parallel.LeaderFollowerParallelEnv` other than the scenario
overrides: its name, type, default, validator, role and help. Everything that used to
repeat them is derived from this table:

- the constructors' defaults and validation (:class:`EnvOptions`, the frozen options
  object every env holds as ``env.options``; the Gymnasium, SB3, TorchRL and batched views
  pass their options through to the parallel env);
- :data:`ENV_OPTIONS` (the names, in the constructor's positional order);
- the SB3 VecEnv's shared read-only and per-environment writable attributes
  (``batched``);
- :data:`lfdo_env.checkpoints.POLICY_KEYS` (``role="policy"``: the options that are a
  learned policy's interface) and the options among ``TRAINING_KEYS``
  (``role="training"``: recorded with a model, never applied to an evaluation env);
- lfdo-train's ``Args`` fields for env options (their defaults and help strings).

Roles: ``"policy"`` (how a policy's action is applied and what it observes), ``"training"``
(training-only metadata: the scenario, family and reward), ``"env"`` (only the env's own
business: rendering, the divergence bound, the attacker agent).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from ..errors import (
    FLOAT32_SAFE,
    ConfigError,
    check_bool,
    check_choice,
    check_nonneg,
    check_positive,
)
from .reward import REWARD_V1, REWARDS

POLICY, TRAINING, ENV = "policy", "training", "env"
ROLES = (POLICY, TRAINING, ENV)

SHARED, PER_ENV, REFUSED = "shared", "per_env", "refused"
"""How a batched view (SB3 VecEnv, TorchRL, BatchedEnv) holds an option: the same for every
environment (``get_attr`` reads it), per environment (``set_attr`` changes it, see
:meth:`~lfdo_env.envs.batched.BatchedEnv.set_scenario` / ``set_residual_scale``), or
refused (the attacker agent, PettingZoo only)."""

CONTROL_MODES = ("residual", "direct")
RENDER_MODES = ("human", "rgb_array")
MAX_DIVERGENCE_BOUND = 1e15
"""Largest ``divergence_bound``: squared errors at the bound (1e30) still fit float32."""
MAX_U_MAX = 1e38
"""Largest ``u_max``: the direct mode's action box must fit float32."""


def _u_max(name: str, value) -> float:
    v = check_positive(name, value)
    if v > MAX_U_MAX:
        raise ConfigError(f"{name}: must fit the float32 action space (<= 1e38), got {value!r}")
    return v


def _render_mode(name: str, value):
    return None if value is None else check_choice(name, value, RENDER_MODES)


def _divergence_bound(name: str, value) -> float:
    return check_positive(name, value, MAX_DIVERGENCE_BOUND)


def _control(name: str, value) -> str:
    return check_choice(name, value, CONTROL_MODES)


def _reward(name: str, value) -> str:
    return check_choice(name, value, REWARDS)


@dataclasses.dataclass(frozen=True)
class Option:
    """One env option."""

    name: str
    type: str
    """Its annotation, as text (``"float"``, ``"bool"``, ...)."""
    default: Any
    check: Callable[[str, Any], Any] | None
    """``check(name, value)`` returns the value as the env keeps it (a ConfigError naming
    ``name`` otherwise); None: checked where it is resolved (``get_scenario``,
    ``get_family``, the core's controller registry)."""
    role: str
    batched: str
    help: str

    def __post_init__(self):
        if self.role not in ROLES or self.batched not in (SHARED, PER_ENV, REFUSED):
            raise ValueError(f"option {self.name}: bad role {self.role!r} or batched "
                             f"{self.batched!r}")

    def validate(self, value):
        """``value`` checked (and converted) as the env takes it."""
        return value if self.check is None else self.check(self.name, value)


_TABLE = (
    Option("scenario", "str | Scenario", "paper", None, TRAINING, PER_ENV,
           "base scenario: a registered name or a Scenario"),
    Option("control", "str", "residual", _control, POLICY, SHARED,
           "``residual`` (learned correction on top of the paper's controller) or ``direct``"),
    Option("family", "str | None", None, None, TRAINING, SHARED,
           "randomised scenario family drawn at every reset (None: the fixed scenario)"),
    Option("residual_scale", "float", 20.0, check_positive, POLICY, PER_ENV,
           "residual mode: action a in [-1, 1] adds residual_scale * a to u_ref"),
    Option("u_max", "float", 100.0, _u_max, POLICY, SHARED,
           "direct mode: actions are inputs in [-u_max, u_max]"),
    Option("w_pos", "float", 1.0, check_nonneg, TRAINING, SHARED,
           "reward weight of ||x_i - x_0||^2"),
    Option("w_vel", "float", 0.1, check_nonneg, TRAINING, SHARED,
           "reward weight of ||v_i - v_0||^2 (second order)"),
    Option("w_u", "float", 0.01, check_nonneg, TRAINING, SHARED,
           "reward weight of the input term (the tracking effort ||g_i u_i + f_i - u_0 - "
           "f_0||^2; ||u_i||^2 for reward='input')"),
    Option("shared_reward", "bool", False, check_bool, TRAINING, SHARED,
           "give every follower the team mean reward"),
    Option("obs_scale", "float", 0.1, check_positive, POLICY, SHARED,
           "multiplies every observation block (not the two scalars) and every state entry"),
    Option("render_mode", "str | None", None, _render_mode, ENV, SHARED,
           "None, ``rgb_array`` or ``human``"),
    Option("divergence_bound", "float", 1e4, _divergence_bound, ENV, SHARED,
           "an episode terminates when a tracking or estimation error exceeds it"),
    Option("controller", "str", "reference", None, POLICY, SHARED,
           "the reference controller: a core controller, a classical design or a tuned entry"),
    Option("obs_specs", "bool", False, check_bool, POLICY, SHARED,
           "append the scenario's noise levels, delay and packet-loss probability to the "
           "observation (their datasheet values), so that one policy can tell a noisy or "
           "lossy episode from a clean one"),
    Option("attacker", "bool", False, check_bool, ENV, REFUSED,
           "add the adversary agent ``attacker_0`` on the attacked links"),
    Option("attack_scale", "float", 5.0, check_positive, ENV, REFUSED,
           "the attacker's action times attack_scale is its injection"),
    Option("attack_budget", "float", 100.0, check_positive, ENV, REFUSED,
           "the attacker's energy budget per episode"),
    # added with leader_follower_v1 (last, so that positional calls keep their meaning)
    Option("reward", "str", REWARD_V1, _reward, TRAINING, SHARED,
           "the reward function: 'log-tracking' (v1: log errors and tracking effort), "
           "'tracking' (squared) or 'input' (v0: squared errors and ||u_i||^2)"),
    Option("obs_integral", "bool", False, check_bool, POLICY, SHARED,
           "append the leaky integral of the measured local tracking error (observation "
           "layout lfdo-obs/2): what a policy needs to remove a steady offset"),
)

OPTIONS: dict[str, Option] = {o.name: o for o in _TABLE}
"""Every env option by name, in the constructor's (positional) order."""

ENV_OPTIONS = tuple(OPTIONS)
"""The env options' names (what :class:`LeaderFollowerParallelEnv` takes besides the
scenario overrides of :func:`lfdo_env.get_scenario`)."""


def option_names(role: str | None = None, batched: str | None = None) -> tuple:
    """The options' names with this ``role`` and/or ``batched`` (None: any), in table order."""
    return tuple(o.name for o in _TABLE if (role is None or o.role == role)
                 and (batched is None or o.batched == batched))


def check_option(name: str, value):
    """``value`` checked as the env option ``name`` (a ConfigError naming it otherwise)."""
    return OPTIONS[name].validate(value)


def check_scale_bound(obs_scale: float, divergence_bound: float) -> None:
    """``obs_scale * divergence_bound`` at most 1e30: observations at the bound fit float32."""
    if obs_scale * divergence_bound > FLOAT32_SAFE:
        raise ConfigError(f"obs_scale: obs_scale * divergence_bound must be at most "
                          f"{FLOAT32_SAFE:g} so that observations fit float32, got "
                          f"{obs_scale:g} * {divergence_bound:g}")


def _post_init(self) -> None:
    """Validate every option (table order), then the pairs; keep the converted values."""
    for o in _TABLE:
        if o.check is not None:
            object.__setattr__(self, o.name, o.check(o.name, getattr(self, o.name)))
    check_scale_bound(self.obs_scale, self.divergence_bound)


def _as_dict(self) -> dict:
    """The options as keyword arguments (``make_env(**options.as_dict())``)."""
    return {name: getattr(self, name) for name in ENV_OPTIONS}


EnvOptions = dataclasses.make_dataclass(
    "EnvOptions",
    [(o.name, o.type, dataclasses.field(default=o.default)) for o in _TABLE],
    frozen=True,
    namespace={"__post_init__": _post_init, "as_dict": _as_dict,
               "replace": lambda self, **kw: dataclasses.replace(self, **kw)},
)
EnvOptions.__module__ = __name__  # pickled envs find it here
EnvOptions.__doc__ = """The validated env options an env holds (``env.options``), frozen;
one field per :data:`OPTIONS` entry with its default. ``EnvOptions(**kw)`` checks every
value (a ConfigError naming the option) and the pair ``obs_scale * divergence_bound``.
``scenario``, ``family`` and ``controller`` are kept as given (the env resolves them)."""

DEFAULTS = EnvOptions()
"""Every option at its default (``DEFAULTS.w_u``, ...)."""


__all__ = ["Option", "OPTIONS", "ENV_OPTIONS", "EnvOptions", "DEFAULTS", "option_names",
           "check_option", "check_scale_bound", "POLICY", "TRAINING", "ENV", "SHARED",
           "PER_ENV", "REFUSED", "CONTROL_MODES", "RENDER_MODES", "MAX_DIVERGENCE_BOUND"]
