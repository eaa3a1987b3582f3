"""Scenarios: frozen, validated configurations of the leader-follower system.

``get_scenario(name, **overrides)`` copies a registered scenario with overrides;
``"paper"`` is the numerical study of the paper (section "NUMERICAL STUDY") exactly.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import signals as sg
from .axes import (  # noqa: F401  (re-exported)
    ATTACK_MODES,
    AXES,
    FOLLOWER_TERMS,
    MAX_DELAY_STEPS,
    NOISE_CHANNELS,
    cross_check,
)
from .errors import (
    ConfigError,
    GraphError,
    check_array,
    check_choice,
    check_int,
    check_positive,
    unknown_name,
    unknown_option,
)
from .graph import MAX_FOLLOWERS, Graph, make_graph

SWITCHING_MODES = ("cycle", "random", "adversarial")
"""How a switching scenario walks its graphs: in order, drawn uniformly per dwell, or the
worst graph for the current state at every dwell boundary (:func:`worst_graph`)."""
MAX_SWITCH_PERIODS = 10**5
"""Most dwell periods per episode with ``switching_mode="random"`` (the schedule is drawn
whole at every reset and a batch stores it per environment)."""

INTEGRATORS = ("semi-implicit", "rk4", "euler")
"""``"semi-implicit"`` (default): set-valued backward Euler for the u0 observer's sign,
RK4 for the rest. ``"rk4"`` and ``"euler"`` treat the sign explicitly (they chatter and
their adaptive gains drift; kept for comparison)."""

_PAPER_W = 0.1 * np.pi

GAIN_FIELDS = ("k", "l", "tau", "kv", "f0_rate", "f_rate")
"""The scenario fields of the controller's gain vector (docs/model.md, "The gain vector"):
``k``, ``l``, ``tau`` as printed, and ``kv``, ``f0_rate``, ``f_rate``, which the paper
fixes at 1."""

MAX_DIM = 1_000
MAX_SUBSTEPS = 1_000
MAX_STEPS = 10**9
"""Upper limits of the integer options (a larger value is a ConfigError naming it, not a
memory error deep in NumPy): dim, each of ``substeps`` and ``observer_substeps``, and
control steps per episode ``duration / dt``; followers: ``graph.MAX_FOLLOWERS``."""
MAX_SOLVE_WORK = 10**8
"""Most multiply-adds one linear solve of the semi-implicit integrator's implicit u0 step
may take (:attr:`~lfdo_env.core.graph.Graph.elimination_work`), of which a control step
takes several (per observer sub-step and axis, and per active-set guess). It bounds the
followers by what the coupling costs: a ring or a line of ``graph.MAX_FOLLOWERS`` takes
O(N) per solve, a complete graph or a star centred on follower 0 about N^3 / 3, so about
670 followers; beyond it a ConfigError names ``n_followers`` (``graph`` for an
adjacency). Sampled communication (delay, packet loss, attacks) solves no system, and
the explicit integrators none either."""


@dataclass(frozen=True, eq=False)
class Scenario:
    """A leader-follower system with its reference controller's gains.

    Attributes
    ----------
    order : {1, 2}
        First order ``x' = u + f`` or second order ``x' = v, v' = u + f``.
    graph : str, array (N, N), networkx.Graph or Graph
        Follower graph (see :func:`lfdo_env.core.graph.make_graph`); ``n_followers``
        sizes a preset, ``graph_seed`` seeds the ``"random"`` preset.
    leader_links : array (N,), optional
        ``b_i``; default: only follower 1 hears the leader.
    dim : int
        Spatial dimension; every axis follows the same law.
    dt, substeps, observer_substeps, integrator :
        Control step (s); RK4 sub-steps per control step; backward-Euler steps of the u0
        observer per RK4 sub-step are ``2 * observer_substeps``; integration scheme.
    duration : float
        Episode length (s), a whole number of control steps.
    k, l, tau :
        Control gain ``k``, observer gain ``l``, adaptive-gain rates ``tau_i`` (scalar or
        (N,)). All must be positive.
    kv, f0_rate, f_rate :
        The rest of the gain vector, each a positive float, 1.0 the paper's value (bitwise
        the paper's system at 1.0; docs/model.md, "The gain vector"). ``kv``: the
        velocity-error gain of (controller-second), ``u_i = -k e_i - kv (hat v_i -
        hat v_0,i) + ...`` (second order only: ``kv != 1`` in first order is a
        ConfigError). ``f0_rate``: the rate of the f0 observer, second order
        ``hat f0_i = z + r0 hat v0_i``, ``z' = -r0 (z + r0 hat v0_i + hat u0_i)``
        (f0-estimation-2nd-order), first order its gain ``r0 b_i`` with the consensus
        term times ``r0`` (f0-estimation-first); either way the error poles times ``r0``.
        ``f_rate``: the rate of the f_i observer in second order, ``hat f_i = z + r hat
        v_i``, ``z' = -r (z + r hat v_i + u_i)`` (fi-estimation-2nd-order; error poles
        ``s^2 + l s + l r``); in first order the f_i observer's gain is ``l`` and
        ``f_rate != 1`` is a ConfigError.
    leader_input, leader_disturbance : Signal
        ``u0(t)`` and ``f0(t)``.
    follower_disturbances : Signal or sequence of N Signals
        ``f_i(t)``; a single signal applies to every follower.
    x_init, v_init : array (N + 1,) or (N + 1, dim)
        Initial positions / velocities, leader first. ``v_init`` defaults to zeros and is
        ignored in first order.
    directed : bool
        Default False (the paper's undirected graph). True reads the adjacency as a
        digraph, row i = what follower i hears (``a_ij > 0``: i hears j); presets mean
        their directed versions (:func:`lfdo_env.core.graph.directed_preset`); the leader
        must reach every follower through a directed spanning tree. Outside the paper's
        theory (its bound functions refuse it).
    switching : sequence of graphs, optional
        Switching topology (default None: the graph is fixed). The graphs are ``graph``
        (index 0) followed by these (index 1, 2, ...); each element is anything ``graph``
        accepts, and a :class:`~lfdo_env.core.graph.Graph` keeps its own leader links, a
        ``{"graph": ..., "leader_links": ...}`` dict gives its own, anything else shares
        ``leader_links``. A ``"random"`` preset at set index k (``switching[k - 1]``) is
        seeded ``graph_seed + k``. Errors name the element as ``switching[k - 1]``.
        Every graph must have N followers and must, on its own, let the leader reach
        every follower: reachability is judged per graph, not jointly (the union over a
        dwell window is the classical weaker condition, but the paper's proofs cover
        neither, and a per-graph check keeps every step's implicit u0 solve a
        nonsingular M-matrix and every dwell a well-posed tracking problem). ``directed``
        applies to all of them.
    switching_dwell : float
        Seconds each graph stays active; required with ``switching``, a whole number of
        control steps ``dt`` (a ConfigError otherwise: no silent rounding). Switches happen
        at control-step boundaries; each control step uses the graph active at its start.
    switching_mode : {"cycle", "random", "adversarial"}
        ``"cycle"``: graphs 0, 1, ..., G-1, 0, ... per dwell. ``"random"``: at each dwell
        (the first included) a graph drawn uniformly from the set (repeats allowed) by the
        episode's RNG (``simulate(seed=)``, the env's reset seed), after every other draw,
        so switching off consumes no randomness. ``"adversarial"``: at each dwell boundary
        (the first included) the environment switches to the graph of the set that is
        worst for the current state, :func:`~lfdo_env.core.system.worst_graph`: the one
        that minimises ``sum_i e_i . (H_g e)_i`` over the true tracking errors
        ``e_i = x_i - x_0``, i.e. whose coupling term ``-k (H_g e)_i`` in the
        controller pulls the current errors back the least (first order: the graph that
        maximises the instantaneous growth of ``sum_i |x_i - x_0|^2`` through that
        term); ties go to the lowest index. Deterministic, draws nothing.

    Robustness axes (every one off by default, and with all off the system is
    the paper's, bitwise; docs/model.md, "Robustness axes"):

    noise_std : float or mapping
        Standard deviation of Gaussian measurement noise, sample-and-hold at the control
        rate (drawn once per control step, follower, channel, neighbour and axis, from
        the run's seed). A scalar applies to every channel; a mapping sets some of
        ``"position"`` (own x_i, and x_0 where b_i > 0), ``"relative"`` (each measured
        x_i - x_j and x_i - x_0), ``"leader_input"`` (the u_0 a linked follower hears);
        missing keys are 0. It enters controller, observers and observation alike.
    delay : float
        Communication delay (s) of the estimates neighbours share (hat u_{0,j} and
        hat f_{0,j} / hat v_{0,j}); a whole number of control steps ``dt`` (at most
        ``MAX_DELAY_STEPS``). Relative positions are measured, never delayed.
    packet_loss : float in [0, 1)
        Probability that one message (one neighbour's estimates, one control step, one
        directed edge) is lost; the receiver holds the last value received. With
        ``delay == packet_loss == 0`` communication is continuous (the paper's);
        otherwise messages are sent at control-step boundaries and held.
    input_gain : float or array (N,)
        Actuator gains g_i > 0: the plant receives g_i u_i; controller and observers do
        not know g_i (they use the commanded u_i).
    gain_dead_zone, gain_leak : float >= 0
        The remedy against an adaptive gain that integrates noise:
        ``d_i' = tau_i (max(|r_i| - gain_dead_zone, 0) - gain_leak d_i)``.

    Cyber attacks (docs/robustness.md, "Cyber attacks"; off by default). Either one
    switches communication to sampled messages (as ``delay`` or ``packet_loss`` do):
    messages are sent at control-step boundaries and held.

    attack_fraction : float in [0, 1]
        False-data injection on this fraction of the directed links j -> i (at least one
        link when > 0: ``max(1, round(fraction * L))`` of the L links of the graph, or of
        every graph of ``switching``), drawn per episode by the episode's RNG after
        every other draw (so 0 consumes no randomness).
    attack_mode : {"bias", "ramp", "replay", "random", "external"}
        What an attacked link delivers from ``attack_start`` on, for every message entry
        (hat u_{0,j}, hat f_{0,j}, hat v_{0,j} in second order): the sent value plus
        ``attack_magnitude`` (bias), plus ``attack_magnitude * (t - attack_start)``
        (ramp), plus Gaussian noise of std ``attack_magnitude`` (random), the value it
        delivered just before ``attack_start`` (replay of a recorded message), or plus an
        injection the caller writes each step (external: the attacker agent of
        ``make_env(attacker=True)``, from t = 0).
    attack_magnitude : float
        Bias, ramp rate (per s) or noise std (>= 0) of the attack; unused by replay.
    attack_start : float >= 0
        Seconds before the attack starts (link attacks and the Byzantine follower), a
        whole number of control steps ``dt``.
    byzantine : int or None
        A Byzantine follower (0-based index: 0 is ``follower_1``), or None: it sends its
        neighbours adversarial estimates (every link out of it is attacked) while its
        own plant, observers and controller follow the law with its true estimates.
    byzantine_mode, byzantine_magnitude :
        As ``attack_mode`` (without ``"external"``) and ``attack_magnitude``; a
        ``"random"`` Byzantine follower broadcasts one draw to all its neighbours.

    Nonlinear followers (off by default; docs/model.md, "Nonlinear followers"):

    follower_dynamics : None, str, dict or sequence of N of them
        A term g_i of the library ``axes.FOLLOWER_TERMS`` in the plant of follower i:
        ``x_i' = g_i(x_i) + u_i + f_i`` (first order), ``v_i' = g_i(x_i, v_i) + u_i +
        f_i`` (second), per axis: ``"linear"`` (g = 0), ``"pendulum"`` (``-a sin x``,
        a = 1), ``"duffing"`` (``-a x - b x^3``, a = 1, b = 0.1), ``"drag"`` (``-c v |v|``,
        c = 0.1; second order only), by name or as ``{"name": "duffing", "b": 0.5}``
        (parameters >= 0). One entry applies to every follower; None: linear. The
        controller and observers do not know g_i: it is part of the disturbance they
        estimate.

    Actuator limits (off by default; docs/model.md, "Actuator limits"):

    input_limit : None or float > 0
        The actuator's authority u_sat: every follower's plant receives the applied input
        ``clip(u_i, -u_sat, u_sat)``, per axis (a box: each axis its own actuator), times
        ``input_gain``. The recorded input (``Trajectory.u``, the efforts) is the applied
        one. None: no limit (the paper's).
    anti_windup : bool
        The f_i (and, in second order, v_i) observers read the applied input instead of the
        commanded one, so that the input the actuator clips off does not enter the
        disturbance estimate (without it a saturated follower's hat f_i absorbs the clipped
        part, the controller cancels it and the command winds up). The u_0 observer and the
        adaptive gain read no follower's input. No effect without ``input_limit``.

    Validation: every field is checked at construction and a bad value raises
    :class:`~lfdo_env.errors.ConfigError` whose message starts with the field's name.
    Numbers must be finite reals (no bools, strings, complex, arrays where a scalar is
    meant, or integers beyond float64); counts must be integers (``order`` and
    ``n_followers`` also accept whole floats such as ``2.0``), with ``dim <= MAX_DIM``,
    ``substeps, observer_substeps <= MAX_SUBSTEPS``, ``n_followers <=
    graph.MAX_FOLLOWERS`` and at most ``MAX_STEPS`` control steps per episode; the
    semi-implicit integrator's linear solves at most ``MAX_SOLVE_WORK`` each (a
    ConfigError naming ``n_followers``, or ``graph`` for an adjacency).
    """

    name: str = "custom"
    order: int = 2
    graph: Any = "paper"
    n_followers: int | None = None
    graph_seed: int = 0
    leader_links: Any = None
    dim: int = 1
    dt: float = 0.05
    substeps: int = 1
    observer_substeps: int = 2
    integrator: str = "semi-implicit"
    duration: float = 100.0
    k: float = 0.5
    l: float = 1.0
    tau: Any = 1.0
    kv: float = 1.0
    f0_rate: float = 1.0
    f_rate: float = 1.0
    leader_input: Any = field(default_factory=lambda: sg.cosine(-2.0, _PAPER_W))
    leader_disturbance: Any = field(default_factory=lambda: sg.cosine(-1.0, _PAPER_W))
    follower_disturbances: Any = field(
        default_factory=lambda: tuple(sg.ramp(c) for c in (0.1, 0.2, 0.3, 0.4, 0.5)))
    x_init: Any = (0.0, 3.0, 0.0, -2.0, 1.0, -1.0)
    v_init: Any = (0.0, 1.0, -2.0, 3.0, 0.0, -1.0)
    directed: bool = False
    switching: Any = None
    switching_dwell: Any = None
    switching_mode: str = "cycle"
    noise_std: Any = 0.0
    delay: float = 0.0
    packet_loss: float = 0.0
    input_gain: Any = 1.0
    gain_dead_zone: float = 0.0
    gain_leak: float = 0.0
    attack_fraction: float = 0.0
    attack_mode: str = "bias"
    attack_magnitude: float = 1.0
    attack_start: float = 0.0
    byzantine: Any = None
    byzantine_mode: str = "bias"
    byzantine_magnitude: float = 1.0
    follower_dynamics: Any = None
    input_limit: Any = None
    anti_windup: bool = False

    def __post_init__(self):
        s = object.__setattr__
        if not isinstance(self.name, str):
            raise ConfigError(f"name: expected a string, got {self.name!r}")
        order = check_int("order", self.order, 1, 2, allow_float=True)
        s(self, "order", order)
        s(self, "dim", check_int("dim", self.dim, 1, MAX_DIM))
        for name in ("substeps", "observer_substeps"):
            s(self, name, check_int(name, getattr(self, name), 1, MAX_SUBSTEPS))
        if self.n_followers is not None:
            s(self, "n_followers", check_int("n_followers", self.n_followers, 1, MAX_FOLLOWERS,
                                             allow_float=True))
        s(self, "graph_seed", check_int("graph_seed", self.graph_seed, 0))
        check_choice("integrator", self.integrator, INTEGRATORS)
        dt = check_positive("dt", self.dt)
        duration = check_positive("duration", self.duration)
        n_steps = duration / dt
        if not n_steps <= MAX_STEPS:
            raise ConfigError(f"duration: {duration} / dt={dt} is more than {MAX_STEPS:.0e} "
                              "control steps")
        if abs(n_steps - round(n_steps)) > 1e-9 * max(1.0, n_steps):
            raise ConfigError(f"duration: {duration} is not a whole number of control steps "
                              f"dt={dt}")
        if round(n_steps) < 1:
            raise ConfigError(f"duration: {duration} is shorter than one control step dt={dt}")
        s(self, "dt", dt)
        s(self, "duration", duration)
        s(self, "k", check_positive("k", self.k))
        s(self, "l", check_positive("l", self.l))
        for name in GAIN_FIELDS[3:]:
            s(self, name, check_positive(name, getattr(self, name)))
        if order == 1:
            for name, why in (("kv", "the velocity-error gain of (controller-second)"),
                              ("f_rate", "the rate of the f_i observer of "
                               "(fi-estimation-2nd-order); in first order the f_i "
                               "observer's gain is l")):
                if getattr(self, name) != 1.0:
                    raise ConfigError(f"{name}: {getattr(self, name)!r} is {why}: second "
                                      "order only (first order has no such gain; leave it "
                                      "at 1.0)")
        if not isinstance(self.directed, (bool, np.bool_)):
            raise ConfigError(f"directed: expected True or False, got {self.directed!r}")
        s(self, "directed", bool(self.directed))
        g = make_graph(self.graph, self.n_followers, self.leader_links, seed=self.graph_seed,
                       directed=self.directed)
        s(self, "_graph", g)
        s(self, "directed", g.directed)  # a directed Graph object makes the scenario directed
        n = g.n
        self._init_switching(g)
        if isinstance(self.tau, (list, tuple, np.ndarray)) and np.ndim(self.tau) != 0:
            tau = check_array("tau", self.tau, (n,))
        else:
            tau = np.full(n, check_positive("tau", self.tau))
        if np.any(tau <= 0):
            raise ConfigError(f"tau: adaptive-gain rates must be positive, got {tau.tolist()}")
        s(self, "_tau", tau)
        s(self, "leader_input", sg.as_signal("leader_input", self.leader_input))
        s(self, "leader_disturbance", sg.as_signal("leader_disturbance", self.leader_disturbance))
        fd = self.follower_disturbances
        if isinstance(fd, (list, tuple)):
            if len(fd) != n:
                raise ConfigError(f"follower_disturbances: expected one signal per follower "
                                  f"({n}), got {len(fd)}; pass a single Signal to share one")
            fd = tuple(sg.as_signal(f"follower_disturbances[{i}]", f) for i, f in enumerate(fd))
        else:
            fd = (sg.as_signal("follower_disturbances", fd),) * n
        s(self, "follower_disturbances", fd)
        for label, sig in [("leader_input", self.leader_input),
                           ("leader_disturbance", self.leader_disturbance)] + \
                [(f"follower_disturbances[{i}]", f) for i, f in enumerate(fd)]:
            if isinstance(sig, sg.Parametric) and sig.axes() not in (1, self.dim):
                raise ConfigError(f"{label}: has {sig.axes()} axes but dim={self.dim}")
        s(self, "_x_init", self._initial("x_init", self.x_init, n))
        s(self, "_v_init", self._initial("v_init", self.v_init, n))
        self._axes(n)
        self._check_solve_work()

    def _check_solve_work(self) -> None:
        """ConfigError where a linear solve of the implicit u0 step would cost more than
        :data:`MAX_SOLVE_WORK` on one of the scenario's graphs."""
        sampled = self.delay_steps > 0 or self.packet_loss > 0 or self.attacked
        if self.integrator != "semi-implicit" or sampled:
            return
        for k, g in enumerate(self._graphs):
            work = g.elimination_work
            if work > MAX_SOLVE_WORK:
                name = "n_followers" if self.n_followers is not None else "graph"
                which = "the" if k == 0 else f"switching[{k - 1}]'s"
                raise ConfigError(
                    f"{name}: {g.n} followers on {which} {g.name!r} graph cost the "
                    f"semi-implicit integrator's implicit u0 step about {work:.2g} "
                    f"multiply-adds per linear solve (its elimination's fill in follower "
                    f"order; several solves per control step), more than MAX_SOLVE_WORK = "
                    f"{MAX_SOLVE_WORK:.0e} (lfdo_env.core.scenario): use fewer followers, a "
                    "sparser graph or order (a ring, a line, a star with its hub last: "
                    "O(N)), or integrator='rk4'")

    def _axes(self, n):
        """Validate every robustness axis (:data:`lfdo_env.core.axes.AXES`)."""
        resolved = {}
        for ax in AXES:
            public, resolved[ax.field] = ax.resolve(getattr(self, ax.field), n, self.dt)
            object.__setattr__(self, ax.field, public)
        cross_check(resolved, self.order)
        object.__setattr__(self, "_axis", resolved)

    def axis_value(self, field: str):
        """The resolved value of the robustness axis ``field`` (what the kernel reads):
        ``noise_std`` (3,) per channel, ``delay`` in control steps, ``input_gain`` (N,)."""
        return self._axis[field]

    def _init_switching(self, g: Graph) -> None:
        s = object.__setattr__
        if self.switching is None:
            if self.switching_dwell is not None:
                raise ConfigError("switching_dwell: given without switching (pass switching="
                                  "[graphs...] or leave switching_dwell=None)")
            check_choice("switching_mode", self.switching_mode, SWITCHING_MODES)
            s(self, "_graphs", (g,))
            s(self, "_dwell_steps", None)
            return
        spec = self.switching
        if isinstance(spec, (str, bytes, dict, Graph, np.ndarray)) or not isinstance(
                spec, (list, tuple)):
            raise ConfigError("switching: expected a list or tuple of graphs (each anything "
                              f"`graph` accepts), got {type(spec).__name__}")
        if len(spec) == 0:
            raise ConfigError("switching: empty; give at least one graph to switch to "
                              "(or switching=None)")
        graphs = [g]
        for k, el in enumerate(spec):  # switching[k] is graph k + 1 of the set
            links = self.leader_links
            if isinstance(el, dict):
                bad = sorted(set(el) - {"graph", "leader_links"})
                if bad or "graph" not in el:
                    raise ConfigError(f"switching[{k}]: a dict needs the key 'graph' (and "
                                      f"optionally 'leader_links'), got keys {sorted(el)}")
                links, el = el.get("leader_links"), el["graph"]
            try:
                gk = make_graph(el, g.n if isinstance(el, str) else None, links,
                                seed=self.graph_seed + k + 1, directed=self.directed)
            except ConfigError as exc:  # GraphError or a bad entry: same class, named
                raise type(exc)(f"switching[{k}]: {exc}") from None
            if gk.n != g.n:
                raise GraphError(f"switching[{k}]: has {gk.n} followers but graph has {g.n} "
                                 "(every graph of a switching scenario shares N)")
            if gk.directed != g.directed:
                raise GraphError(f"switching[{k}]: a directed Graph in an undirected scenario "
                                 "(pass directed=True)")
            graphs.append(gk)
        dwell = check_positive("switching_dwell", self.switching_dwell)
        steps = dwell / self.dt
        if abs(steps - round(steps)) > 1e-9 * max(1.0, steps) or round(steps) < 1:
            raise ConfigError(f"switching_dwell: {dwell} s is not a whole (positive) number of "
                              f"control steps dt={self.dt}")
        check_choice("switching_mode", self.switching_mode, SWITCHING_MODES)
        periods = -(-self.n_steps // int(round(steps)))
        if self.switching_mode != "cycle" and periods > MAX_SWITCH_PERIODS:
            raise ConfigError(f"switching_dwell: {dwell} s gives {periods} dwell periods in "
                              f"duration={self.duration}; random and adversarial switching "
                              f"allow at most {MAX_SWITCH_PERIODS}")
        s(self, "switching", tuple(spec))
        s(self, "switching_dwell", dwell)
        s(self, "_graphs", tuple(graphs))
        s(self, "_dwell_steps", int(round(steps)))

    def _initial(self, name, value, n):
        if value is None:
            return np.zeros((n + 1, self.dim))
        arr = check_array(name, value)
        if arr.ndim == 1:
            arr = np.repeat(arr[:, None], self.dim, axis=1)
        if arr.shape != (n + 1, self.dim):
            raise ConfigError(f"{name}: expected shape ({n + 1},) or ({n + 1}, {self.dim}) "
                              f"(leader first, then {n} followers) but found {np.shape(value)}")
        arr.setflags(write=False)
        return arr

    # -- resolved views -----------------------------------------------------------
    @property
    def graph_obj(self) -> Graph:
        """The validated :class:`~lfdo_env.core.graph.Graph`."""
        return self._graph

    @property
    def graphs(self) -> tuple:
        """Every graph the scenario may use: ``(graph_obj,)``, or with ``switching``
        ``(graph_obj, switching[0], ...)`` as validated Graphs (index = schedule entry)."""
        return self._graphs

    @property
    def dwell_steps(self) -> int | None:
        """Control steps per dwell (``switching_dwell / dt``), None without switching."""
        return self._dwell_steps

    @property
    def n(self) -> int:
        return self._graph.n

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def tau_vec(self) -> np.ndarray:
        return self._tau

    @property
    def noise_vec(self) -> np.ndarray:
        """(3,) noise standard deviations: position, relative, leader_input."""
        return self._axis["noise_std"]

    @property
    def delay_steps(self) -> int:
        """``delay / dt`` (a whole number)."""
        return self._axis["delay"]

    @property
    def input_gain_vec(self) -> np.ndarray:
        """(N,) actuator gains g_i."""
        return self._axis["input_gain"]

    @property
    def attacked(self) -> bool:
        """True when a link attack or a Byzantine follower is on."""
        return self.attack_fraction > 0 or self.byzantine is not None

    @property
    def random_axes(self) -> bool:
        """True when an axis draws random numbers (noise, packet loss): the run then takes
        a seed for them from its RNG (:func:`lfdo_env.core.system.instantiate`)."""
        return any(ax.draws and ax.on(self._axis[ax.field]) for ax in AXES)

    @property
    def axes_on(self) -> bool:
        """True when any robustness axis is on (noise, delay, loss, a non-unit input gain,
        the adaptive-gain remedy); False: the paper's system exactly."""
        return any(ax.on(self._axis[ax.field]) for ax in AXES)

    @property
    def x_init_arr(self) -> np.ndarray:
        """(N + 1, dim), leader first."""
        return self._x_init

    @property
    def v_init_arr(self) -> np.ndarray:
        return self._v_init

    def replace(self, **overrides) -> Scenario:
        """A copy with ``overrides`` (names checked)."""
        check_overrides(overrides)
        return dataclasses.replace(self, **overrides)

    def __repr__(self) -> str:
        return (f"Scenario(name={self.name!r}, order={self.order}, n={self.n}, dim={self.dim}, "
                f"dt={self.dt}, duration={self.duration}, k={self.k}, l={self.l}, "
                + "".join(f"{g}={getattr(self, g)}, " for g in GAIN_FIELDS[3:]
                          if getattr(self, g) != 1.0)
                + f"integrator={self.integrator!r})")


OVERRIDES = tuple(f.name for f in dataclasses.fields(Scenario))


def check_overrides(overrides: dict) -> None:
    bad = sorted(set(overrides) - set(OVERRIDES))
    if bad:
        raise unknown_option(bad[0], "valid scenario overrides are the names of "
                             "lfdo_env.core.scenario.OVERRIDES", OVERRIDES)


SCENARIOS: dict[str, Scenario] = {}


def register_scenario(scenario: Scenario) -> Scenario:
    SCENARIOS[scenario.name] = scenario
    return scenario


register_scenario(Scenario(name="paper"))
register_scenario(Scenario(name="paper-first-order", order=1, v_init=None))


def list_scenarios() -> list[str]:
    return sorted(SCENARIOS)


def get_scenario(name: str | Scenario = "paper", /, **overrides) -> Scenario:
    """A registered scenario (or a given one) copied with ``overrides``.

    ``name`` is a registered name (:func:`list_scenarios`: ``"paper"``,
    ``"paper-first-order"``, and what :func:`register_scenario` added) or a
    :class:`Scenario`. It is positional-only so that ``name=...`` is the scenario-name
    override. Without overrides the scenario itself is returned.

    >>> get_scenario("paper", k=1.0, duration=20.0).k
    1.0
    >>> get_scenario("paper", leader_links=[1, 0, 0, 0, 1]).graph_obj.leader_links.tolist()
    [1.0, 0.0, 0.0, 0.0, 1.0]
    >>> sc = get_scenario("paper", graph="ring", n_followers=3, x_init=[0, 1, -1, 2],
    ...                   v_init=None, follower_disturbances=0.3)
    >>> sc.n, sc.x_init_arr.shape
    (3, (4, 1))

    Overrides are the fields of :class:`Scenario` (its docstring says what each means);
    every one is checked when the copy is built, and a bad value raises
    :class:`~lfdo_env.errors.ConfigError` (:class:`~lfdo_env.errors.GraphError` for the
    graph) whose message starts with the field's name; an unknown name is refused, listing
    the valid ones. Numbers are finite reals (no bools, strings or complex); counts are
    integers. ``N`` below is the number of followers.

    Identity and dynamics:

    - ``name``: str, the copy's name (default: the base's).
    - ``order``: 1 (``x' = u + f``) or 2 (``x' = v, v' = u + f``); a whole float such as
      ``2.0`` is accepted.
    - ``dim``: int in ``[1, MAX_DIM]``, the spatial dimension.

    Graph:

    - ``graph``: a preset name (``"paper"``, ``"line"``, ``"ring"``, ``"star"``,
      ``"complete"``, ``"random"``), an adjacency array (N, N) (non-negative, zero
      diagonal, symmetric unless ``directed``), a ``networkx`` graph (nodes in sorted
      order, edge attribute ``"weight"``, default 1) or a
      :class:`~lfdo_env.core.graph.Graph` (which keeps its own leader links unless
      ``leader_links`` is given). The leader must reach every follower.
    - ``n_followers``: None or an int in ``[1, graph.MAX_FOLLOWERS]`` (a whole float is
      accepted): the size of a preset (default 5; ``"paper"`` has exactly 5); with an
      adjacency it must equal its N. With the default integrator, the graph's cost per
      linear solve of the implicit u0 step is at most ``MAX_SOLVE_WORK`` (a ring or a
      line of 10,000 followers, a complete graph of about 670).
    - ``graph_seed``: int >= 0, seeds the ``"random"`` preset (and, offset by k, the
      ``"random"`` presets of ``switching``).
    - ``leader_links``: None or an array (N,) of finite non-negative weights ``b_i``
      (follower i hears the leader iff ``b_i > 0``; at least one must be > 0), e.g.
      ``[1, 0, 0, 0, 1]``. None: ``b = (1, 0, ..., 0)``, only follower 1 hears the
      leader (for ``"star"``, the hub). Shared by the graphs of ``switching`` unless an
      element gives its own.
    - ``directed``: True or False (default False); True reads the adjacency as a
      digraph, row i = what follower i hears.
    - ``switching``: None (default, a fixed graph) or a non-empty list or tuple of graphs,
      each anything ``graph`` takes or a dict ``{"graph": ..., "leader_links": ...}``;
      every one with N followers and the leader reaching every follower.
    - ``switching_dwell``: None without ``switching``; with it, required: a positive
      number of seconds, a whole number of control steps ``dt``.
    - ``switching_mode``: ``"cycle"`` (default), ``"random"`` or ``"adversarial"``.

    Time and integration:

    - ``dt``: positive float, the control step (s).
    - ``duration``: positive float (s), a whole number of control steps ``dt``, at most
      ``MAX_STEPS`` of them.
    - ``substeps``, ``observer_substeps``: ints in ``[1, MAX_SUBSTEPS]``.
    - ``integrator``: ``"semi-implicit"`` (default), ``"rk4"`` or ``"euler"``.

    Gains:

    - ``k``, ``l``: positive floats (control gain, observer gain).
    - ``tau``: a positive float, or an array (N,) of positive floats (one per follower).
    - ``kv``, ``f0_rate``, ``f_rate``: positive floats, default 1.0 (the paper's): the
      velocity-error gain of (controller-second) and the rates of the f0 and f_i
      observers (:class:`Scenario` says how each enters). ``kv`` and ``f_rate`` are
      second order only (a value other than 1.0 with ``order=1`` is a ConfigError).

    Signals (``lfdo_env.signals``):

    - ``leader_input``, ``leader_disturbance``: a Signal (``constant``, ``ramp``,
      ``sinusoid``, ``cosine``, ``step``, ``smooth_random``, or a sum of them), a number
      or a 1-D array (a constant, one value per axis), or a callable ``t -> float or
      array (dim,)``; a parametric signal has 1 axis (applied to every axis) or ``dim``.
    - ``follower_disturbances``: one such signal (shared by every follower) or a list or
      tuple of exactly N of them.

    Initial state (leader first, then the N followers):

    - ``x_init``: an array (N + 1,) (the same on every axis) or (N + 1, dim) of finite
      numbers, or None (zeros).
    - ``v_init``: the same; ignored in first order, but its shape is still checked (pass
      None when changing N with ``order=1`` on ``"paper"``).

    The registered scenarios' ``x_init``, ``v_init`` and ``follower_disturbances`` are
    for their 5 followers: an override that changes N (``n_followers``, ``graph``) needs
    those three too (as in the example above), or it is refused naming the first.

    Robustness axes (all off by default):

    - ``noise_std``: a float >= 0 (every channel) or a mapping with some of the keys
      ``"position"``, ``"relative"``, ``"leader_input"`` (missing keys: 0) to floats >= 0.
    - ``delay``: float >= 0 (s), a whole number of control steps ``dt``, at most
      ``MAX_DELAY_STEPS`` of them.
    - ``packet_loss``: float in ``[0, 1)``.
    - ``input_gain``: a positive float, or an array (N,) of positive floats.
    - ``gain_dead_zone``, ``gain_leak``: floats >= 0.

    Cyber attacks (off by default; the class docstring says what each mode does):

    - ``attack_fraction``: a float in ``[0, 1]``, the fraction of directed links attacked
      (drawn per episode; 0: none).
    - ``attack_mode``: ``"bias"`` (default), ``"ramp"``, ``"replay"``, ``"random"`` or
      ``"external"``.
    - ``attack_magnitude``: a finite float (default 1; >= 0 for ``"random"``).
    - ``attack_start``: a float >= 0 (s), a whole number of control steps ``dt``; before
      ``duration`` when an attack that waits for it is on (a link attack other than
      ``"external"``, or a Byzantine follower), else it would never act
      (:func:`check_attack_start`).
    - ``byzantine``: None (default) or an int in ``[0, N - 1]``, the Byzantine follower.
    - ``byzantine_mode``: as ``attack_mode`` but not ``"external"``.
    - ``byzantine_magnitude``: as ``attack_magnitude``.

    Nonlinear followers:

    - ``follower_dynamics``: None (default, linear), a term name (``"linear"``,
      ``"pendulum"``, ``"duffing"``, ``"drag"``: second order only), a dict ``{"name":
      ..., parameter: value}`` (parameters >= 0: ``a`` for pendulum, ``a``, ``b`` for
      duffing, ``c`` for drag), or a list or tuple of N of them (one per follower).

    Actuator limits:

    - ``input_limit``: None (default, no limit) or a float > 0, the per-axis limit of every
      follower's applied input.
    - ``anti_windup``: a bool (default False): the observers read the applied input.
    """
    if isinstance(name, Scenario):
        base = name
    else:
        if not isinstance(name, str) or name not in SCENARIOS:
            raise ConfigError(unknown_name("scenario", name, list_scenarios(), "scenario",
                                           "lfdo_env.list_scenarios()"))
        base = SCENARIOS[name]
    if not overrides:
        return base
    check_overrides(overrides)
    if "name" not in overrides:
        overrides["name"] = base.name
    sc = dataclasses.replace(base, **overrides)
    if not _ATTACK_TIMING.isdisjoint(overrides):
        check_attack_start(sc)
    return sc


_ATTACK_TIMING = frozenset(("attack_start", "attack_fraction", "attack_mode", "byzantine",
                            "duration", "dt"))
"""The overrides after which :func:`get_scenario` checks the attack's start."""


def check_attack_start(sc: Scenario) -> None:
    """ConfigError naming ``attack_start`` where an attack that waits for it (a link
    attack other than ``"external"``, which acts from t = 0, or a Byzantine follower)
    starts at or after the episode's end: it would never act. :func:`get_scenario` checks
    the scenarios its caller times (an override of this start, the attack's switches,
    ``duration`` or ``dt``); a family's draw (an attack from 5-20 s) in a shorter smoke
    episode is not refused."""
    waits = (sc.attack_fraction > 0 and sc.attack_mode != "external") or \
        sc.byzantine is not None
    if waits and sc.axis_value("attack_start") >= sc.n_steps:
        raise ConfigError(f"attack_start: {sc.attack_start!r} s is not before the episode's "
                          f"end (duration={sc.duration!r} s): the attack would never act; "
                          "start it earlier or run longer")
