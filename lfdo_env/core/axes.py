"""The robustness axes, one table: each axis's scenario field, how it is validated, the
kernel config slots it fills, the datasheet values an observation may carry
(``obs_specs``) and the assumption of the paper's theory it breaks.

Everything else is derived from :data:`AXES`: the scenario's validation and its
``axes_on`` / ``random_axes`` (:mod:`lfdo_env.core.scenario`), the kernel's config slots
(:mod:`lfdo_env.core.layout`), what a batch writes into them
(:class:`lfdo_env.core.system.Batch`), the observation's spec entries
(:mod:`lfdo_env.envs.observation`) and the theory's refusals
(:mod:`lfdo_env.core.theory`). Adding an axis: CONTRIBUTING.md.

This module imports nothing of lfdo_env but the error helpers, so that the layout can
number its slots from it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import (
    ConfigError,
    check_array,
    check_choice,
    check_int,
    check_nonneg,
    check_positive,
    check_real,
    did_you_mean,
    unknown_name,
)

NOISE_CHANNELS = ("position", "relative", "leader_input")
"""Keys of a ``noise_std`` mapping (see :class:`lfdo_env.core.scenario.Scenario`)."""
MAX_DELAY_STEPS = 10_000
"""Largest ``delay / dt`` (the delay ring buffer holds that many messages per follower)."""
ATTACK_MODES = ("bias", "ramp", "replay", "random", "external")
"""Values of ``attack_mode`` (:class:`lfdo_env.core.scenario.Scenario`); ``byzantine_mode``
takes all but ``"external"``. Kernel ids: index + 1 (0: no attack)."""
FOLLOWER_TERMS = {
    # name: (kernel id, parameter names with their defaults, needs velocities)
    "linear": (0, {}, False),
    "pendulum": (1, {"a": 1.0}, False),
    "duffing": (2, {"a": 1.0, "b": 0.1}, False),
    "drag": (3, {"c": 0.1}, True),
}
"""The library of ``follower_dynamics`` terms g_i (docs/model.md, "Nonlinear followers"):
``linear`` g = 0, ``pendulum`` g = -a sin x, ``duffing`` g = -a x - b x^3, ``drag``
g = -c v |v| (second order only); parameters >= 0."""


@dataclass(frozen=True)
class Spec:
    """One ``obs_specs`` observation entry: its name, the config slot it shows and its
    unit: ``"scale"`` (times ``obs_scale``, like a measured quantity), ``"dt"`` (slot in
    control steps, shown in seconds) or ``"1"`` (as is)."""

    name: str
    slot: str
    unit: str


@dataclass(frozen=True)
class Axis:
    """A robustness axis.

    field : the :class:`~lfdo_env.core.scenario.Scenario` field (its docstring documents it)
    resolve : ``(value, n, dt) -> (public, resolved)``: validate the field's value (a
        ConfigError naming the field), return the value the scenario keeps and the
        resolved form the kernel reads (a float or an array)
    on : ``resolved -> bool``: the axis differs from the paper's system
    slots : names of the per-environment config slots it fills (``layout.CFG_*``), in
        order of ``values``; ``()`` for an axis with its own bundle field (``input_gain``)
    values : ``resolved -> sequence`` of floats for ``slots``
    draws : when on, the axis draws random numbers (the run takes a noise seed)
    specs : the datasheet values an observation may carry about it (``obs_specs``)
    assumption : the assumption of the paper's theorems it breaks, or None (an option
        of the controller, e.g. the adaptive gain's remedy)
    """

    field: str
    resolve: Callable[[Any, int, float], tuple]
    on: Callable[[Any], bool]
    slots: tuple = ()
    values: Callable[[Any], Any] = lambda r: ()
    draws: bool = False
    specs: tuple = ()
    assumption: str | None = None


def _noise(value, n, dt):
    if isinstance(value, dict) or hasattr(value, "keys"):
        bad = sorted(set(map(str, value)) - set(NOISE_CHANNELS))
        if bad or not all(isinstance(k, str) for k in value):
            raise ConfigError(f"noise_std: unknown channel {bad[0] if bad else list(value)!r}"
                              f"{did_you_mean(bad[0], NOISE_CHANNELS) if bad else ''}; "
                              f"expected keys among {list(NOISE_CHANNELS)}")
        noise = np.array([check_nonneg(f"noise_std[{k!r}]", value.get(k, 0.0))
                          for k in NOISE_CHANNELS])
    else:
        noise = np.full(3, check_nonneg("noise_std", value))
    noise.setflags(write=False)
    return value, noise


def _delay(value, n, dt):
    delay = check_nonneg("delay", value)
    steps = delay / dt
    if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
        raise ConfigError(f"delay: {delay} is not a whole number of control steps dt={dt}")
    if round(steps) > MAX_DELAY_STEPS:
        raise ConfigError(f"delay: {delay} is more than {MAX_DELAY_STEPS} control steps")
    return delay, int(round(steps))


def _loss(value, n, dt):
    loss = check_nonneg("packet_loss", value)
    if not loss < 1.0:
        raise ConfigError(f"packet_loss: a probability in [0, 1) expected, got {loss}")
    return loss, loss


def _input_gain(value, n, dt):
    if isinstance(value, (list, tuple, np.ndarray)) and np.ndim(value) != 0:
        g = check_array("input_gain", value, (n,))
        if np.any(g <= 0):
            raise ConfigError(f"input_gain: actuator gains must be positive, got {g.tolist()}")
    else:
        g = np.full(n, check_positive("input_gain", value))
    g.setflags(write=False)
    return value, g


def _fraction(value, n, dt):
    v = check_nonneg("attack_fraction", value)
    if v > 1.0:
        raise ConfigError(f"attack_fraction: a fraction of the links in [0, 1] expected, got {v}")
    return v, v


def _mode(name, modes):
    def resolve(value, n, dt):
        return check_choice(name, value, modes), float(modes.index(value) + 1)
    return resolve


def _real_field(name):
    def resolve(value, n, dt):
        v = check_real(name, value)
        return v, v
    return resolve


def _start(value, n, dt):
    start = check_nonneg("attack_start", value)
    steps = start / dt
    if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
        raise ConfigError(f"attack_start: {start} is not a whole number of control steps dt={dt}")
    return start, float(round(steps))


def _byzantine(value, n, dt):
    if value is None:
        return None, -1
    i = check_int("byzantine", value, 0, n - 1)
    return i, i


def _term(label, spec):
    """One follower's term: (id, p1, p2) from a name, a dict or None."""
    if spec is None:
        spec = "linear"
    if isinstance(spec, str):
        spec = {"name": spec}
    if not isinstance(spec, dict) or not isinstance(spec.get("name"), str):
        raise ConfigError(f"{label}: expected a term name among {sorted(FOLLOWER_TERMS)} or a "
                          f"dict {{'name': ..., parameters}}, got {spec!r}"[:300])
    name = spec["name"]
    if name not in FOLLOWER_TERMS:
        raise ConfigError(unknown_name(label, name, sorted(FOLLOWER_TERMS), "term"))
    tid, defaults, _ = FOLLOWER_TERMS[name]
    bad = sorted(set(spec) - {"name"} - set(defaults))
    if bad:
        raise ConfigError(f"{label}: {name!r} has no parameter {bad[0]!r}; its parameters are "
                          f"{sorted(defaults)}")
    p = [check_nonneg(f"{label}[{k!r}]", spec.get(k, d)) for k, d in defaults.items()]
    return (float(tid), *(p + [0.0, 0.0])[:2])


def _dynamics(value, n, dt):
    if value is not None and isinstance(value, (list, tuple)):
        if len(value) != n:
            raise ConfigError(f"follower_dynamics: expected one term per follower ({n}), got "
                              f"{len(value)}; pass a single name or dict to share one")
        g = np.array([_term(f"follower_dynamics[{i}]", v) for i, v in enumerate(value)])
    else:
        g = np.array([_term("follower_dynamics", value)] * n)
    g.setflags(write=False)
    return value, g


def _limit(value, n, dt):
    """``input_limit``: None (no limit; resolved 0.0, the slot's off value) or u_sat > 0."""
    if value is None:
        return None, 0.0
    u_sat = check_positive("input_limit", value)
    return u_sat, u_sat


def _flag(name):
    def resolve(value, n, dt):
        if not isinstance(value, (bool, np.bool_)):
            raise ConfigError(f"{name}: expected True or False, got {value!r}")
        return bool(value), 1.0 if value else 0.0
    return resolve


def needs_velocities(resolved) -> list:
    """Followers whose ``follower_dynamics`` term reads v (second order only)."""
    ids = {tid for tid, _, v in FOLLOWER_TERMS.values() if v}
    return [i for i, row in enumerate(resolved) if row[0] in ids]


def cross_check(resolved: dict, order: int) -> None:
    """The checks between axis fields (the scenario calls it after resolving them)."""
    slow = needs_velocities(resolved["follower_dynamics"])
    if order == 1 and slow:
        raise ConfigError(f"follower_dynamics[{slow[0]}]: 'drag' (g = -c v |v|) needs "
                          "velocities: second order only")
    for mode, mag in (("attack_mode", "attack_magnitude"),
                      ("byzantine_mode", "byzantine_magnitude")):
        if resolved[mode] == ATTACK_MODES.index("random") + 1 and resolved[mag] < 0:
            raise ConfigError(f"{mag}: the standard deviation of the 'random' {mode} must be "
                              f">= 0, got {resolved[mag]}")


def _nonneg(name):
    def resolve(value, n, dt):
        v = check_nonneg(name, value)
        return v, v
    return resolve


AXES = (
    Axis("noise_std", _noise, lambda r: bool(np.any(r > 0)),
         slots=("noise_x", "noise_rel", "noise_u0"), values=lambda r: r, draws=True,
         specs=(Spec("noise_std_position", "noise_x", "scale"),
                Spec("noise_std_relative", "noise_rel", "scale"),
                Spec("noise_std_leader_input", "noise_u0", "scale")),
         assumption="exact measurements"),
    Axis("delay", _delay, lambda r: r > 0, slots=("delay",), values=lambda r: (r,),
         specs=(Spec("delay_s", "delay", "dt"),),
         assumption="instant communication of the neighbours' estimates"),
    Axis("packet_loss", _loss, lambda r: r > 0, slots=("loss",), values=lambda r: (r,),
         draws=True, specs=(Spec("packet_loss", "loss", "1"),),
         assumption="lossless communication"),
    Axis("input_gain", _input_gain, lambda r: bool(np.any(r != 1.0)),
         assumption="inputs that enter the plant with gain 1"),
    Axis("gain_dead_zone", _nonneg("gain_dead_zone"), lambda r: r > 0, slots=("dead",),
         values=lambda r: (r,)),
    Axis("gain_leak", _nonneg("gain_leak"), lambda r: r > 0, slots=("leak",),
         values=lambda r: (r,)),
    # cyber attacks (lfdo_env.core.comm.exchange): the links are drawn per episode
    # (system.instantiate) into the batch's attack mask; the parameters' own entries are
    # never "on" (they only shape an attack that attack_fraction / byzantine switches on)
    Axis("attack_fraction", _fraction, lambda r: r > 0, slots=("atk_frac",),
         values=lambda r: (r,), draws=True,
         assumption="trusted communication: every estimate a follower receives is the one "
                    "its neighbour computed"),
    Axis("attack_mode", _mode("attack_mode", ATTACK_MODES), lambda r: False,
         slots=("atk_mode",), values=lambda r: (r,)),
    Axis("attack_magnitude", _real_field("attack_magnitude"), lambda r: False,
         slots=("atk_mag",), values=lambda r: (r,)),
    Axis("attack_start", _start, lambda r: False, slots=("atk_start",), values=lambda r: (r,)),
    Axis("byzantine", _byzantine, lambda r: r >= 0, slots=("byz",), values=lambda r: (r + 1,),
         draws=True,
         assumption="cooperative followers: every follower shares the estimates its "
                    "observers compute"),
    Axis("byzantine_mode", _mode("byzantine_mode", ATTACK_MODES[:4]), lambda r: False,
         slots=("byz_mode",), values=lambda r: (r,)),
    Axis("byzantine_magnitude", _real_field("byzantine_magnitude"), lambda r: False,
         slots=("byz_mag",), values=lambda r: (r,)),
    # nonlinear followers (lfdo_env.core.plant.follower_term): their own bundle field
    Axis("follower_dynamics", _dynamics, lambda r: bool(np.any(r[:, 0] != 0.0)),
         slots=("nonlin",), values=lambda r: (float(np.any(r[:, 0] != 0.0)),),
         assumption="linear followers x' = u + f (v' = u + f): a term g_i(x_i, v_i) enters "
                    "the observers as part of f_i, whose rate is then bounded only while the "
                    "state is"),
    # actuator limits (lfdo_env.core.rhs): the plant receives the clipped input
    Axis("input_limit", _limit, lambda r: r > 0, slots=("usat",), values=lambda r: (r,),
         assumption="actuators of unlimited authority: the plant receives the commanded "
                    "input whatever its size"),
    Axis("anti_windup", _flag("anti_windup"), lambda r: r > 0, slots=("aw",),
         values=lambda r: (r,)),
)
"""The robustness axes, in the order their config slots are numbered."""

SLOTS = tuple(s for ax in AXES for s in ax.slots)
"""Every axis config slot name, in order (``layout.CFG_FIRST_AXIS + index``)."""
SPECS = tuple(sp for ax in AXES for sp in ax.specs)
"""Every ``obs_specs`` entry, in observation order."""
SPEC_NAMES = tuple(sp.name for sp in SPECS)


def get_axis(field: str) -> Axis:
    for ax in AXES:
        if ax.field == field:
            return ax
    raise KeyError(field)
