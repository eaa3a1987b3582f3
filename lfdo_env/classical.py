"""Classical designs distributed like the paper's controller: linear ADRC and LQR.

Both run the core's ``observer-pd`` law (:data:`lfdo_env.CONTROLLERS`) on the paper's own
observers, so each follower uses only what the paper's follower may use: the leader
observers (hat u0, hat v0, hat f0, over the graph), its own position and input, and the
relative positions of its neighbours. What differs is how the gains are chosen
(docs/model.md, "Classical designs"):

- :func:`adrc_gains`: linear active disturbance rejection control with the bandwidth
  parameterisation of Gao (2003): a reduced-order linear extended-state observer of the
  follower's own velocity and total disturbance with both poles at ``-omega_o`` (it *is*
  the paper's (vi-estimation), (fi-estimation-2nd-order) pair at ``l = 2 omega_o``,
  ``f_rate = omega_o / 2``), and a PD with both poles at ``-omega_c``
  (``k = omega_c^2``, ``kv = 2 omega_c``). First order: ``l = omega_o``, ``k = omega_c``.
- :func:`lqr_gains`: state feedback on the nominal error dynamics (``delta'' = u~`` in
  second order, ``delta' = u~`` in first), ``K = control.lqr(A, B, Q, R)``
  (python-control, the ``classical`` extra), ``k = K[0]``, ``kv = K[1]``.

Each returns the :func:`lfdo_env.make_env` options (``controller`` and scenario gains)::

    >>> import lfdo_env as L
    >>> from lfdo_env.classical import adrc_gains
    >>> adrc_gains(2, omega_c=1.0, omega_o=2.0)
    {'controller': 'observer-pd', 'k': 1.0, 'kv': 2.0, 'l': 4.0, 'f_rate': 1.0}
    >>> env = L.make_env("paper", **adrc_gains(2, omega_c=1.0, omega_o=2.0))

Each design is declared once, a :class:`Design` in :data:`TABLE` (its parameters and
defaults, its gains, its tuner's search box): the policy registry, the tuner and the docs
read it from there. The policy registry's entries (``make_env(..., controller="adrc")``,
``lfdo-eval --policies adrc lqr``) run them at the untuned defaults :data:`DEFAULTS`;
:func:`tuned_options` reads tuned parameters from a JSON file (``classical-tuned.json``,
the format of :func:`read_parameters`) for entries that a tuner registers.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .core.scenario import GAIN_FIELDS, get_scenario
from .core.system import CONTROLLERS
from .errors import ConfigError, check_positive, did_you_mean
from .shipped import CLASSICAL_TUNED_FILE as TUNED_FILE
from .shipped import classical_tuned_path, read_tuned_json

CONTROLLER = "observer-pd"
OBSERVER_GAINS = ("l", "tau", "f0_rate", "f_rate")
"""The observer gains :func:`lqr_gains` passes through (scenario fields)."""
LEADER_GAINS = ("tau", "f0_rate")
"""The leader observers' gains (the paper's, over the graph): every design's search box
tunes them beside the design's own parameters (:attr:`Design.space`)."""


def _order(order) -> int:
    if isinstance(order, bool) or order not in (1, 2):
        raise ConfigError(f"order: expected 1 or 2, got {order!r}")
    return int(order)


def leso_gains(order: int, omega_o) -> dict:
    """The paper's own-state observer as a reduced-order linear extended-state observer with
    both error poles at ``-omega_o``: second order ``l = 2 omega_o``, ``f_rate = omega_o /
    2`` (its error polynomial ``s^2 + l s + l f_rate = (s + omega_o)^2``); first order
    ``l = omega_o`` (error pole ``-l``)."""
    order = _order(order)
    w = check_positive("omega_o", omega_o)
    if order == 1:
        return {"l": w}
    return {"l": 2.0 * w, "f_rate": w / 2.0}


def adrc_gains(order: int, omega_c, omega_o) -> dict:
    """Linear ADRC (Gao 2003) on the paper's observers: ``make_env`` options.

    The PD on the estimated tracking error has both closed-loop poles of the nominal
    error dynamics at ``-omega_c`` (second order ``s^2 + kv s + k = (s + omega_c)^2``: ``k
    = omega_c^2``, ``kv = 2 omega_c``; first order ``k = omega_c``), the own observer both
    at ``-omega_o`` (:func:`leso_gains`); the leader observers are the paper's."""
    order = _order(order)
    wc = check_positive("omega_c", omega_c)
    pd = {"k": wc} if order == 1 else {"k": wc * wc, "kv": 2.0 * wc}
    return {"controller": CONTROLLER, **pd, **leso_gains(order, omega_o)}


def nominal_error_dynamics(order: int) -> tuple:
    """``(A, B)`` of one follower's nominal tracking error: ``delta' = u~`` (first order,
    state ``delta``) or ``delta'' = u~`` (second order, state ``(delta, delta')``), where
    ``u~`` is the input beyond the feed-forward ``hat u0 + hat f0 - hat f``."""
    if _order(order) == 1:
        return np.zeros((1, 1)), np.ones((1, 1))
    return np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])


def _weights(order: int, q, r) -> tuple:
    if isinstance(q, (str, bytes, Mapping)):
        raise ConfigError(f"q: expected a number or {order} numbers (the diagonal of Q), "
                          f"got {q!r}")
    qs = list(q) if isinstance(q, (Sequence, np.ndarray)) else [q]
    if len(qs) != order:
        raise ConfigError(f"q: expected {order} weight(s) (the diagonal of Q for order "
                          f"{order}), got {len(qs)}")
    qs = [check_positive(f"q[{i}]" if order > 1 else "q", v) for i, v in enumerate(qs)]
    return np.diag(qs), np.array([[check_positive("r", r)]])


def lqr_gains(order: int, q, r, **observer_gains) -> dict:
    """LQR on the nominal error dynamics (:func:`nominal_error_dynamics`): ``make_env``
    options with ``K = control.lqr(A, B, Q, R)``, ``k = K[0]`` (and ``kv = K[1]`` in second
    order), on the ``observer-pd`` law.

    ``q``: the diagonal of ``Q`` (``(q1, q2)`` in second order, a number in first); ``r``:
    ``R`` (a positive number). ``observer_gains``: any of :data:`OBSERVER_GAINS`, passed
    through (e.g. ``**leso_gains(order, omega_o)``). Needs python-control (``pip install
    'lfdo_env[classical]'``). For the double integrator the Riccati solution is closed
    form, ``K = [sqrt(q1/r), sqrt(q2/r + 2 sqrt(q1/r))]`` (docs/model.md; a test compares
    both)."""
    order = _order(order)
    bad = sorted(set(observer_gains) - set(OBSERVER_GAINS))
    if bad:
        raise ConfigError(f"{bad[0]}: not an observer gain; lqr_gains passes through "
                          f"{list(OBSERVER_GAINS)}")
    try:
        import control
    except ImportError:
        raise ConfigError("lqr: needs python-control (pip install 'lfdo_env[classical]')") \
            from None
    A, B = nominal_error_dynamics(order)
    Q, R = _weights(order, q, r)
    K, _, _ = control.lqr(A, B, Q, R)
    K = np.asarray(K, dtype=float).ravel()
    gains = {"k": float(K[0])} if order == 1 else {"k": float(K[0]), "kv": float(K[1])}
    return {"controller": CONTROLLER, **gains, **observer_gains}


def _adrc(order: int, p: dict) -> dict:
    return adrc_gains(order, p["omega_c"], p["omega_o"])


def _lqr(order: int, p: dict) -> dict:
    obs = leso_gains(order, p.pop("omega_o")) if "omega_o" in p else {}
    obs.update({g: p[g] for g in OBSERVER_GAINS if g in p})
    return lqr_gains(order, p["q"], p["r"], **obs)


def _lqr_point(order: int, point: dict) -> dict:
    """A point of LQR's search box (``q1``, ``q2``, ``omega_o``; ``R = 1``: the gains depend
    on ``Q/R`` only) as :func:`design_options` parameters."""
    return {"q": (point["q1"], point["q2"]) if order == 2 else point["q1"],
            "r": point.get("r", 1.0), "omega_o": point["omega_o"]}


def _same(order: int, point: dict) -> dict:
    return dict(point)


# -- the designs: one declaration each ------------------------------------------------------
@dataclass(frozen=True)
class Design:
    """One classical design on the core's ``observer-pd`` law: everything the registry
    (its built-in entry, the descriptions of its tuned entries), the tuner (``lfdo-sweep
    --classical``: :mod:`lfdo_env.baselines.tuning`, :mod:`lfdo_env.baselines.sweep`), the
    policies and the docs read about it. Adding a design is one entry of :data:`TABLE`
    (CONTRIBUTING.md, "Adding a classical design").

    name : its registry name (``make_env(..., controller=name)``, ``lfdo-eval --policies``)
    summary : the one line of its registry entry (at :attr:`defaults`)
    label : what it is in a tuned entry's summary ("linear ADRC tuned on train ...")
    heading : the line above its front's table in docs/baselines.md
        (docs/render_classical.py)
    parameters : the parameters :func:`design_options` takes; ``required`` : those it needs
    defaults : ``{order: parameters}``, the untuned registry entry's
    gains : ``gains(order, parameters) -> make_env options`` (``controller`` and scenario
        gains), called with checked parameters (:func:`design_options`)
    space : ``{order: {name: (lo, hi)}}``, the tuner's log-uniform search box, its own
        parameters (as the tuner names them) and the leader observers' :data:`LEADER_GAINS`
    start : ``{order: point}``, the tuner's first point (its untuned defaults, the leader
        observers at the paper's 1)
    from_point : ``from_point(order, point) -> parameters`` of a search point without its
        leader gains (default: the point as it is)
    trials : the tuner's TPE trials per budget of its front, per order
    controller : the core controller its options run (:data:`lfdo_env.CONTROLLERS`)
    """

    name: str
    summary: str
    label: str
    heading: str
    parameters: tuple
    required: tuple
    defaults: Mapping
    gains: Callable[[int, dict], dict]
    space: Mapping
    start: Mapping
    from_point: Callable[[int, dict], dict] = _same
    trials: int = 20
    controller: str = CONTROLLER


TABLE = (
    Design(
        "adrc",
        summary="linear ADRC (Gao 2003 bandwidths, untuned defaults omega_c = 1, omega_o = "
                "2) on the paper's observers (lfdo_env.classical)",
        label="linear ADRC",
        heading="**Linear ADRC** (parameters `omega_c`, `omega_o`, and the leader "
                "observers' `tau`, `f0_rate`):",
        parameters=("omega_c", "omega_o"), required=("omega_c", "omega_o"),
        defaults={1: {"omega_c": 1.0, "omega_o": 2.0}, 2: {"omega_c": 1.0, "omega_o": 2.0}},
        gains=_adrc,
        space={2: {"omega_c": (0.1, 32.0), "omega_o": (0.1, 64.0), "tau": (0.01, 100.0),
                   "f0_rate": (0.1, 32.0)},
               1: {"omega_c": (0.1, 128.0), "omega_o": (0.1, 128.0), "tau": (0.01, 100.0),
                   "f0_rate": (0.1, 32.0)}},
        start={o: {"omega_c": 1.0, "omega_o": 2.0, "tau": 1.0, "f0_rate": 1.0}
               for o in (1, 2)}),
    Design(
        "lqr",
        summary="LQR on the nominal error dynamics (Q = I, R = 1, untuned) with the ADRC "
                "default observer (lfdo_env.classical)",
        label="LQR",
        heading="**LQR** (`Q = diag(q1, q2)`, `R = 1`, the ADRC observer `omega_o`, `tau`, "
                "`f0_rate`):",
        parameters=("q", "r", "omega_o") + OBSERVER_GAINS, required=("q", "r"),
        defaults={1: {"q": 1.0, "r": 1.0, "omega_o": 2.0},
                  2: {"q": (1.0, 1.0), "r": 1.0, "omega_o": 2.0}},
        gains=_lqr,
        space={2: {"q1": (1e-3, 1e6), "q2": (1e-3, 1e4), "omega_o": (0.1, 64.0),
                   "tau": (0.01, 100.0), "f0_rate": (0.1, 32.0)},
               1: {"q1": (1e-3, 1.6e4), "omega_o": (0.1, 128.0), "tau": (0.01, 100.0),
                   "f0_rate": (0.1, 32.0)}},
        start={2: {"q1": 1.0, "q2": 1.0, "omega_o": 2.0, "tau": 1.0, "f0_rate": 1.0},
               1: {"q1": 1.0, "omega_o": 2.0, "tau": 1.0, "f0_rate": 1.0}},
        from_point=_lqr_point),
)
"""The classical designs, one :class:`Design` each, in the registry's order.

Their untuned defaults are gains of the paper's magnitude (its numerical study has k =
0.5, l = 1 and a velocity gain of 1), chosen by that rule alone, never by looking at
results. ADRC: ``omega_c = 1`` (PD ``k = 1``, ``kv = 2``), ``omega_o = 2`` (the observer
twice as fast as the loop: ``l = 4``, ``f_rate = 1`` in second order, ``l = 2`` in
first). LQR: ``Q = I``, ``R = 1`` (second order ``K = [1, sqrt(3)]``, first order ``K =
1``) with the same observer as the ADRC default (``omega_o = 2``).

The search boxes' tops are where RK4 at 16 substeps per 50 ms control step still
integrates the loop (e.g. first order ``k lambda_max(H) h`` below 2.79): the ``free``
picks sit at that edge, a limit of the sampled plant, not of the controller."""
_BY_NAME = {d.name: d for d in TABLE}
DESIGNS = tuple(_BY_NAME)
"""The names of the classical designs of :data:`TABLE` (each a policy-registry entry of
kind ``classical`` running the core's ``observer-pd`` controller)."""
DEFAULTS = {d.name: d.defaults for d in TABLE}
"""The untuned parameters of each design's registry entry, per order
(:attr:`Design.defaults`)."""


def get_design(name: str) -> Design:
    """The :class:`Design` named ``name``; a ConfigError listing :data:`DESIGNS` otherwise."""
    if not isinstance(name, str) or name not in _BY_NAME:
        raise ConfigError(f"design: unknown {name!r}{did_you_mean(name, DESIGNS)}; expected one "
                          f"of {list(DESIGNS)}")
    return _BY_NAME[name]


def design_options(name: str, order: int, params: Mapping | None = None) -> dict:
    """The ``make_env`` options of design ``name`` (:data:`DESIGNS`) for ``order``, at
    ``params`` (default: :data:`DEFAULTS`), checked against its :attr:`Design.parameters`:
    ``adrc`` takes ``omega_c``, ``omega_o``; ``lqr`` takes ``q``, ``r`` and ``omega_o``
    (its observer, :func:`leso_gains`) or explicit observer gains."""
    order = _order(order)
    d = get_design(name)
    p = dict(d.defaults[order] if params is None else params)
    _known(name, p, d.parameters, d.required)
    return d.gains(order, p)


def point_options(name: str, order: int, point: Mapping) -> dict:
    """The ``make_env`` options of a point of design ``name``'s search box
    (:attr:`Design.space`): its own parameters through :attr:`Design.from_point` and
    :func:`design_options`, then the leader observers' gains (:data:`LEADER_GAINS`)."""
    d = get_design(name)
    p = dict(point)
    leader = {g: float(p.pop(g)) for g in LEADER_GAINS if g in p}
    return {**design_options(name, order, d.from_point(order, p)), **leader}


def _known(name, p, allowed, required):
    bad = sorted(set(p) - set(allowed))
    if bad:
        raise ConfigError(f"{bad[0]}: not a parameter of {name!r}; expected {list(allowed)}")
    for key in required:
        if key not in p:
            raise ConfigError(f"{key}: missing ({name!r} needs {list(required)})")


# -- tuned parameters -----------------------------------------------------------------------
tuned_path = classical_tuned_path
"""Where the tuned parameters are read by default: ``baselines/models/classical-tuned
.json`` beside the other shipped models (:mod:`lfdo_env.shipped`)."""


def read_parameters(path) -> dict:
    """The parameters in a JSON file ``{"designs": {NAME: {"1": {...}, "2": {...}}}}``
    (other top-level keys, e.g. provenance, are kept out of the result), checked by
    building each design's options once. Returns ``{NAME: {order: params}}``; a
    ConfigError naming the file and the field otherwise."""
    where = f"tuned: {str(path)!r}"
    data = read_tuned_json(path)
    designs = data.get("designs") if isinstance(data, dict) else None
    if not isinstance(designs, dict) or not designs:
        raise ConfigError(f"{where}: designs: expected a non-empty mapping name -> orders")
    out: dict = {}
    for name, orders in designs.items():
        if name not in DESIGNS or not isinstance(orders, dict):
            raise ConfigError(f"{where}: designs.{name}: expected one of {list(DESIGNS)} "
                              "with a mapping order -> parameters")
        for o, params in orders.items():
            if o not in ("1", "2") or not isinstance(params, dict):
                raise ConfigError(f"{where}: designs.{name}.{o}: expected order '1' or '2' "
                                  "with a mapping of parameters")
            try:
                design_options(name, int(o), params)
            except ConfigError as exc:
                raise ConfigError(f"{where}: designs.{name}.{o}.{exc}") from None
            out.setdefault(name, {})[int(o)] = dict(params)
    return out


def tuned_options(name: str, order: int, path=None) -> dict:
    """The ``make_env`` options of design ``name`` at the tuned parameters of ``path``
    (default :func:`tuned_path`) for ``order``: the hook a tuned registry entry's options
    call. A ConfigError when the file or the entry is missing."""
    path = tuned_path() if path is None else Path(path)
    params = read_parameters(path).get(name, {})
    if _order(order) not in params:
        raise ConfigError(f"order: no tuned {name!r} parameters for order {order} in "
                          f"{str(path)!r}")
    return design_options(name, order, params[order])



# -- the tuned policies of lfdo-sweep --classical ---------------------------------------------
TUNED_KEYS = ("design", "family", "budget", "evaluate", "orders")
TUNED_ORDER_KEYS = ("params", "substeps", "options", "dev", "trials")
_TUNED_CACHE: dict = {}


def tuned_policies(path=None, check: bool = True) -> dict:
    """The ``policies`` of a ``classical-tuned.json`` (default: the shipped one; ``{}`` when
    it is missing): ``{name: {"design", "family", "budget", "evaluate", "orders": {"1":
    {"params", "substeps", "options", "dev", "trials"}, ...}}}``, checked
    (:func:`check_tuned_document`; ``check=False``: the structure only, as the registry
    reads it on first use). Read once per path and process. A ConfigError naming the file
    and field."""
    path = Path(classical_tuned_path() if path is None else path)
    key = (str(path), check)
    if key in _TUNED_CACHE:
        return _TUNED_CACHE[key]
    if not path.is_file():
        return {}
    pols = check_tuned_document(read_tuned_json(path), f"tuned: {str(path)!r}", check)
    _TUNED_CACHE[key] = pols
    return pols


def _is_number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


def check_tuned_document(data, where: str, check: bool = True) -> dict:
    """The ``policies`` of a parsed ``classical-tuned.json`` document, checked: every entry
    a mapping of the known keys with values of their types (``design`` one of
    :data:`DESIGNS` or ``reference``, ``family`` a name, ``budget`` ``{"metric", "ratio",
    "name"}``, ``evaluate`` a boolean, ``orders`` a non-empty mapping of ``"1"``/``"2"`` to
    the known keys, ``params``, ``options`` and ``dev`` mappings, ``substeps`` and
    ``trials`` positive integers), and with ``check`` every order's ``options`` a valid
    ``make_env`` controller and gains (they run as stored). A ConfigError starting with
    ``where`` (the file) and naming the field otherwise; ``lfdo-sweep --classical`` checks
    its document here before writing it."""
    pols = data.get("policies") if isinstance(data, dict) else None
    if not isinstance(pols, dict):
        raise ConfigError(f"{where}: policies: expected a mapping name -> policy")
    for name, e in pols.items():
        at = f"{where}: policies.{name}"
        if not name or name.strip() != name or "/" in name:
            raise ConfigError(f"{at}: expected a non-empty name without spaces at the ends "
                              "or '/'")
        if not isinstance(e, dict) or sorted(e) != sorted(TUNED_KEYS):
            raise ConfigError(f"{at}: expected the keys {list(TUNED_KEYS)}")
        if not isinstance(e["design"], str) or e["design"] not in ("reference",) + DESIGNS:
            raise ConfigError(f"{at}.design: unknown {e['design']!r}")
        if not isinstance(e["family"], str) or not e["family"]:
            raise ConfigError(f"{at}.family: expected a family name, got {e['family']!r}")
        b = e["budget"]
        if not isinstance(b, dict) or sorted(b) != ["metric", "name", "ratio"] \
                or not isinstance(b["name"], str) \
                or not (b["metric"] is None and b["ratio"] is None or isinstance(
                    b["metric"], str) and _is_number(b["ratio"]) and b["ratio"] > 0):
            raise ConfigError(f"{at}.budget: expected {{'metric', 'ratio', 'name'}} (a metric "
                              f"and a positive ratio, or both null), got {b!r}")
        if not isinstance(e["evaluate"], bool):
            raise ConfigError(f"{at}.evaluate: expected true or false, got {e['evaluate']!r}")
        if not isinstance(e["orders"], dict) or not e["orders"]:
            raise ConfigError(f"{at}.orders: expected a non-empty mapping order -> gains")
        for o, v in e["orders"].items():
            if o not in ("1", "2") or not isinstance(v, dict) or \
                    sorted(v) != sorted(TUNED_ORDER_KEYS):
                raise ConfigError(f"{at}.orders.{o}: expected order '1' or '2' with the keys "
                                  f"{list(TUNED_ORDER_KEYS)}")
            for k in ("params", "options", "dev"):
                if not isinstance(v[k], dict):
                    raise ConfigError(f"{at}.orders.{o}.{k}: expected a mapping, got "
                                      f"{type(v[k]).__name__}")
            for k in ("substeps", "trials"):
                if isinstance(v[k], bool) or not isinstance(v[k], int) or v[k] < 1:
                    raise ConfigError(f"{at}.orders.{o}.{k}: expected a positive integer, "
                                      f"got {v[k]!r}")
            if check:
                _check_options(f"{at}.orders.{o}.options", int(o), v["options"])
    return pols


def _check_options(where: str, order: int, opts) -> None:
    if not isinstance(opts, dict) or opts.get("controller") not in CONTROLLERS:
        raise ConfigError(f"{where}: expected a core controller and gains")
    bad = sorted(set(opts) - set(GAIN_FIELDS) - {"controller", "substeps"})
    if bad:
        raise ConfigError(f"{where}.{bad[0]}: not a gain or substeps")
    try:
        get_scenario("paper", order=order, **{k: v for k, v in opts.items()
                                              if k != "controller"})
    except ConfigError as exc:
        raise ConfigError(f"{where}.{exc}") from None


def tuned_policy_options(name: str, order: int, path=None) -> dict:
    """The ``make_env`` options (``controller``, gains, ``substeps``) of the tuned policy
    ``name`` (:func:`tuned_policies`) for ``order``: what its registry entry's options
    return. A ConfigError starting ``order:`` when it has no gains for ``order`` (the
    per-family ones are second order only)."""
    e = tuned_policies(path).get(name)
    if e is None:
        raise ConfigError(f"name: no tuned policy {name!r} in {TUNED_FILE}")
    if str(_order(order)) not in e["orders"]:
        raise ConfigError(f"order: {name!r} has no tuned gains for order {order} (it has "
                          f"orders {sorted(e['orders'])})")
    return dict(e["orders"][str(order)]["options"])
