"""Every policy lfdo_env knows by name, in one table: the classical controllers, their
ablations, the tuned controller, the shipped learned policies and the ones a user adds.

:func:`lfdo_env.load_policy`, ``lfdo-eval`` (its default policies and the names it
accepts) and the environments' ``controller=`` option all read this table::

    >>> import lfdo_env
    >>> [p.name for p in lfdo_env.list_policies(kinds=("classical",))]
    ['consensus', 'reference', 'observer-pd', 'adrc', 'lqr']
    >>> lfdo_env.get_policy("no-f0-observer").controller
    'no-f0-observer'

A user-added policy is a loader ``load(order, train_seed) -> policy`` returning an object
with the interface of :class:`lfdo_env.checkpoints.LearnedPolicy` (``policy(obs) -> actions``,
``env_options``, ``make_env(scenario, **options)``; CONTRIBUTING.md, "Adding a
policy")::

    >>> entry = lfdo_env.register_policy("mine", lambda order, train_seed: ...,
    ...                                  summary="my controller")   # doctest: +SKIP
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

from . import classical
from .core.system import CONTROLLERS
from .errors import ConfigError, _short, did_you_mean, unknown_name
from .shipped import REFERENCE_TUNED, TUNED_SETTINGS, read_tuned, reference_tuned_path

KINDS = ("classical", "ablation", "tuned", "learned", "user")
"""``classical``: a controller of the compiled core at the scenario's gains, or a classical
design (``options``: the core controller and gains it sets); ``ablation``:
the paper's controller with one observer removed; ``tuned``: a classical controller at
shipped tuned gains (``reference-tuned``, and the entries of
``baselines/models/classical-tuned.json``: the paper's controller's front, per-family
gains, tuned ADRC and LQR, each with ``options``); ``learned``: a network shipped with
the package; ``user``: added by :func:`register_policy`."""


FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
"""First characters that make a spreadsheet read a cell as a formula (OWASP's CSV
injection): a policy name, a cell of every ``results.csv`` row, never starts with one
(:func:`register_policy` and ``lfdo-eval --model`` refuse it), so the names are written
as they are and numbers keep their leading ``-``."""


@dataclass(frozen=True)
class PolicyEntry:
    """One named policy.

    name : the name every tool takes
    kind : one of :data:`KINDS`
    summary : one line for listings and docs
    controller : the core controller the environment runs for it
        (:data:`lfdo_env.CONTROLLERS`); learned policies act as residuals on top of it
    load : for ``user`` policies, ``load(order, train_seed) -> policy``
    evaluate : among ``lfdo-eval``'s default policies
    options : for a classical design (``adrc``, ``lqr``), ``options(order) -> dict``: the
        ``make_env`` options it stands for (``controller``, the core controller, and
        scenario gains; :mod:`lfdo_env.classical`), which ``make_env(...,
        controller=name)`` applies under the caller's own overrides; None for a core
        controller at the scenario's gains
    """

    name: str
    kind: str
    summary: str
    controller: str = "reference"
    load: Callable[[int, Any], Any] | None = None
    evaluate: bool = True
    options: Callable[[int], dict] | None = None


def _design_entry(d: classical.Design) -> PolicyEntry:
    """The built-in entry of a classical design (:data:`lfdo_env.classical.TABLE`): its
    controller at its untuned defaults."""
    return PolicyEntry(d.name, "classical", d.summary, d.controller, evaluate=False,
                       options=partial(classical.design_options, d.name))


_BUILTIN = (
    PolicyEntry("consensus", "classical", "classical leader-following consensus, no "
                "observers (second order reads relative velocities: privileged)", "consensus"),
    PolicyEntry("no-u0-observer", "ablation", "the paper's controller without the u0 "
                "observer", "no-u0-observer"),
    PolicyEntry("no-f0-observer", "ablation", "the paper's controller without the f0 "
                "observer", "no-f0-observer"),
    PolicyEntry("no-fi-observer", "ablation", "the paper's controller without the f_i "
                "observer", "no-fi-observer"),
    PolicyEntry("reference", "classical", "the paper's observer-based controller at the "
                "scenario's gains"),
    PolicyEntry("observer-pd", "classical", "degree-normalised PD on the paper's estimates "
                "at the scenario's gains (the law of adrc and lqr)", "observer-pd"),
    *(_design_entry(d) for d in classical.TABLE),
    PolicyEntry(REFERENCE_TUNED, "tuned", "the paper's controller at the gains of "
                "baselines/models/reference-tuned.json (lfdo-sweep --classical)"),
    PolicyEntry("residual-ppo", "learned", "PPO residual on the paper's controller, trained "
                "on the train family"),
    PolicyEntry("residual-ppo-lqr", "learned", "PPO residual on lqr-tuned (the strongest "
                "classical controller on dev), trained on the train family"),
    PolicyEntry("residual-ppo-robust", "learned", "PPO residual trained on train + every "
                "robustness family (attacks and nonlinear followers included), with the "
                "datasheet entries (obs_specs)"),
    PolicyEntry("residual-ppo-robust-lqr", "learned", "residual-ppo-robust's recipe on "
                "lqr-tuned"),
    PolicyEntry("residual-ppo-ug", "learned", "residual-ppo-lqr's recipe on "
                "reference-tuned-uncertain-gain (the strongest classical controller of most "
                "robustness families on dev), order 2 only", evaluate=False),
    PolicyEntry("residual-ppo-directed", "learned", "residual-ppo-lqr's recipe on "
                "reference-tuned-directed (the strongest classical controller of directed "
                "and compound on dev), trained on train+directed, order 2 only",
                evaluate=False),
)


_BUILTIN_NAMES = {p.name: p for p in _BUILTIN}
REFERENCE_LABEL = "the paper's controller (whole gain vector)"
"""What a tuned entry of the paper's controller (design ``reference``) is, in its summary;
a classical design's is its :attr:`lfdo_env.classical.Design.label`."""


def _tuned_entries() -> list:
    """The tuned policies of ``baselines/models/classical-tuned.json`` (``lfdo-sweep
    --classical``) as entries of kind ``tuned``, each running its stored controller, gains
    and substeps (``options``); ``reference-tuned`` itself stays the built-in entry above
    (the same gains, through ``reference-tuned.json``). An entry with another built-in
    name (``reference``, ``lqr``, ...) is a ConfigError naming the file: a tuned entry
    never stands in for a built-in policy."""
    out = []
    for name, e in classical.tuned_policies(check=False).items():
        if name == REFERENCE_TUNED:
            continue
        if name in _BUILTIN_NAMES:
            raise ConfigError(f"tuned: {str(classical.tuned_path())!r}: policies.{name}: "
                              f"{name!r} is a built-in policy; a tuned entry cannot replace it")
        b = e["budget"]
        what = ("no effort budget" if b["metric"] is None else
                f"{b['metric']} <= {b['ratio']:g}x the paper gains'")
        if e["design"] == "reference":
            label, controller = REFERENCE_LABEL, "reference"
        else:
            d = classical.get_design(e["design"])
            label, controller = d.label, d.controller
        out.append(PolicyEntry(name, "tuned", f"{label} tuned on {e['family']} dev seeds, "
                               f"{what} (classical-tuned.json)", controller,
                               evaluate=bool(e["evaluate"]),
                               options=partial(classical.tuned_policy_options, name)))
    return out


ANTI_WINDUP = ("reference", REFERENCE_TUNED, "adrc-tuned", "lqr-tuned")
"""The designs with an anti-windup sibling ``NAME-aw`` (:func:`_anti_windup_entries`)."""


def _aw_options(entry: PolicyEntry, order: int) -> dict:
    if entry.name == REFERENCE_TUNED:
        core, opts = "reference", _reference_tuned_options(order)
    elif entry.options is None:
        core, opts = entry.controller, {}
    else:
        opts = dict(entry.options(order))
        core = opts.pop("controller", entry.controller)
    return {"controller": core, **opts, "anti_windup": True}


def _anti_windup_entries(entries: list) -> list:
    """``NAME-aw`` for each design of :data:`ANTI_WINDUP` in ``entries``: the same
    controller and gains with ``anti_windup=True`` (its f_i / v_i observers read the
    applied input: the standard anti-windup of a disturbance observer, which matters only
    under an ``input_limit``, e.g. on ``saturated``; docs/model.md, "Actuator limits").
    Not among lfdo-eval's defaults."""
    have = {p.name: p for p in entries}
    return [PolicyEntry(f"{n}-aw", have[n].kind, f"{n} with anti-windup (observers on the "
                        "applied input, for input limits)", have[n].controller,
                        evaluate=False, options=partial(_aw_options, have[n]))
            for n in ANTI_WINDUP if n in have]


def _with_tuned(builtin: tuple) -> list:
    at = [p.name for p in builtin].index(REFERENCE_TUNED) + 1
    entries = list(builtin[:at]) + _tuned_entries()
    return entries + _anti_windup_entries(entries) + list(builtin[at:])


_POLICIES: dict | None = None
"""The table, built on first use (:func:`_table`): importing lfdo_env reads no file."""
_BUILDING = threading.Lock()  # one build, even when threads ask first at the same time


def _table() -> dict:
    """The table: the built-in entries with the tuned ones of ``classical-tuned.json``
    (read here, once, on first use) and the user entries registered since."""
    global _POLICIES
    if _POLICIES is None:
        with _BUILDING:
            if _POLICIES is None:
                _POLICIES = {p.name: p for p in _with_tuned(_BUILTIN)}
    return _POLICIES


def find_policy(name) -> PolicyEntry | None:
    """The entry of ``name`` or None; a built-in name is answered without building the
    table (an env's ``controller="reference"``, ``load_policy("reference")`` or
    ``load_policy("residual-ppo")`` read no ``classical-tuned.json``, so a damaged one
    fails only the names that need it)."""
    if not isinstance(name, str):
        return None
    return _BUILTIN_NAMES.get(name) or _table().get(name)


def get_policy(name: str) -> PolicyEntry:
    """The entry of ``name``; a ConfigError listing the names if there is none."""
    entry = find_policy(name)
    if entry is None:
        raise ConfigError(unknown_name("policy", name, list(_table()), "name",
                                       "lfdo_env.policy_names()",
                                       " (or a model path where a tool takes one)"))
    return entry


def list_policies(kinds=None) -> list:
    """Every entry (of ``kinds``, a tuple of :data:`KINDS`), in registration order. Kinds
    without ``tuned`` and ``user`` (e.g. ``("learned",)``) are answered from the built-in
    entries, without reading ``classical-tuned.json``."""
    if kinds is not None:
        bad = sorted(set(kinds) - set(KINDS))
        if bad:
            raise ConfigError(f"kinds: unknown kind {bad[0]!r}{did_you_mean(bad[0], KINDS)}; "
                              f"expected among {list(KINDS)}")
        if not {"tuned", "user"} & set(kinds):
            return [p for p in _BUILTIN if p.kind in kinds]
    return [p for p in _table().values() if kinds is None or p.kind in kinds]


def policy_names(kinds=None) -> list:
    """The names of :func:`list_policies`."""
    return [p.name for p in list_policies(kinds)]


def register_policy(name: str, load: Callable[[int, Any], Any], summary: str = "",
                    controller: str = "reference", evaluate: bool = False,
                    replace: bool = False) -> PolicyEntry:
    """Add a ``user`` policy: ``load(order, train_seed)`` returns the policy object
    (:class:`lfdo_env.checkpoints.LearnedPolicy`'s interface) for a scenario of ``order``. Then
    :func:`lfdo_env.load_policy` and ``lfdo-eval`` (``--policies NAME``, in this process
    or with ``--import MODULE`` naming the module that registers it) know it. A built-in
    name cannot be replaced; a user name only with ``replace=True``. A name that starts
    with a character of :data:`FORMULA_START` (``=``, ``+``, ``-``, ``@``) is refused: a
    spreadsheet would run it as a formula from ``results.csv``."""
    if not isinstance(name, str) or not name or name.strip() != name or "/" in name:
        raise ConfigError(f"name: expected a non-empty name without spaces at the ends or "
                          f"'/', got {name!r}")
    if name.startswith(FORMULA_START):
        raise ConfigError(f"name: {name!r} starts with {name[0]!r}, which a spreadsheet reads "
                          "as a formula in results.csv; expected a name that starts otherwise")
    if not callable(load):
        raise ConfigError(f"load: expected a callable load(order, train_seed), got "
                          f"{type(load).__name__}")
    if controller not in CONTROLLERS:
        raise ConfigError(f"controller: unknown {_short(controller)}"
                          f"{did_you_mean(controller, CONTROLLERS)}; expected one of "
                          f"{list(CONTROLLERS)}")
    table = _table()
    old = table.get(name)
    if old is not None and (old.kind != "user" or not replace):
        why = "a built-in policy" if old.kind != "user" else "registered (pass replace=True)"
        raise ConfigError(f"name: {name!r} is already {why}")
    entry = PolicyEntry(name, "user", str(summary), controller, load, bool(evaluate))
    table[name] = entry
    return entry


def unregister_policy(name: str) -> None:
    """Remove a ``user`` policy (built-in ones stay)."""
    if get_policy(name).kind != "user":
        raise ConfigError(f"name: {name!r} is a built-in policy")
    del _table()[name]


BASE_KINDS = ("classical", "ablation", "tuned")
"""The kinds of policy a learned residual may correct (``lfdo-train --controller``, a
model config's ``controller``): everything the environment runs as its controller."""


def base_controllers() -> list:
    """The names a residual may sit on: :func:`policy_names` of :data:`BASE_KINDS`. Each
    is also an environment's ``controller=`` name (:func:`controller_options`), so the env
    a residual trains and runs in is built from the name its config records;
    ``reference-tuned`` included (the paper's controller at the gains of the shipped
    ``reference-tuned.json``), as its ``@budget`` siblings are."""
    return policy_names(BASE_KINDS)


def _reference_tuned_options(order: int) -> dict:
    """``reference-tuned``'s gains and substeps for ``order``, from the shipped
    ``reference-tuned.json`` (its own file, read when asked; ``lfdo-eval --tuned`` and
    ``load_policy(..., tuned=)`` take another)."""
    gains = read_tuned(reference_tuned_path())
    if order not in gains:
        raise ConfigError(f"order: no {REFERENCE_TUNED!r} gains for order {order} (it has "
                          f"orders {sorted(gains)}; lfdo-sweep --classical --order {order} "
                          "tunes them)")
    return {k: v for k, v in gains[order].items() if k in TUNED_SETTINGS}


def controller_options(controller, order: int) -> tuple:
    """``(core controller, gain overrides)`` that an environment's ``controller=`` name
    stands for at ``order``: a core controller as it is with no overrides; a classical
    design or tuned entry (an entry with ``options``, e.g. ``"adrc"``, ``"lqr-tuned"``) as
    its core controller and gains; ``reference-tuned`` as ``reference`` at the gains of
    the shipped ``reference-tuned.json``. Anything else is left to
    :func:`check_controller`."""
    if controller == REFERENCE_TUNED:
        return "reference", _reference_tuned_options(order)
    entry = find_policy(controller)  # a built-in name reads no classical-tuned.json
    if entry is None or entry.options is None:
        return controller, {}
    opts = dict(entry.options(order))
    return opts.pop("controller", entry.controller), opts


def check_controller(controller: str) -> str:
    """``controller`` if the core runs it (an env's ``controller=`` option), else a
    ConfigError that says what the name is and how to run it."""
    if isinstance(controller, str) and controller in CONTROLLERS:
        return controller
    entry = find_policy(controller)
    if entry is not None:
        raise ConfigError(f"controller: {controller!r} is a {entry.kind} policy, not a "
                          f"controller of the core ({list(CONTROLLERS)}); run it with "
                          f"lfdo_env.load_policy({controller!r}).make_env(scenario, ...)")
    try:  # the names an env's controller= takes: the core's, the designs and tuned entries
        named = [p.name for p in _table().values() if p.options is not None]
    except ConfigError:  # a damaged classical-tuned.json: the built-in names still help
        named = [p.name for p in _BUILTIN if p.options is not None]
    raise ConfigError(f"controller: unknown controller {_short(controller)}"
                      f"{did_you_mean(controller, [*CONTROLLERS, REFERENCE_TUNED, *named])}; "
                      f"expected a core controller {list(CONTROLLERS)} or a classical design "
                      "or tuned policy of lfdo_env.policy_names()")


__all__ = ["KINDS", "FORMULA_START", "PolicyEntry", "get_policy", "find_policy",
           "list_policies", "policy_names",
           "register_policy", "unregister_policy", "check_controller", "controller_options",
           "BASE_KINDS", "base_controllers"]
