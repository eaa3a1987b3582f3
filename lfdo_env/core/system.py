"""The batched core: many independent leader-follower systems advanced in one call.

A :class:`Batch` holds ``E`` environments that share the order, follower count N, dim,
control step, sub-steps and integrator (graphs, gains, signals and states may differ).
All dynamics live in :mod:`lfdo_env.core.kernel`; this module only packs arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernel as kn
from . import signals as sg
from ._jit import announce_compile
from .axes import AXES
from .errors import ConfigError, check_choice
from .graph import Graph
from .layout import AXIS_CFG
from .scenario import Scenario

CONTROLLERS = {
    # name: (controller id, use u0 estimate, use f0 estimate, use own-disturbance estimate)
    "reference": (kn.CTRL_REFERENCE, 1.0, 1.0, 1.0),
    "consensus": (kn.CTRL_CONSENSUS, 0.0, 0.0, 0.0),
    "no-u0-observer": (kn.CTRL_REFERENCE, 0.0, 1.0, 1.0),
    "no-f0-observer": (kn.CTRL_REFERENCE, 1.0, 0.0, 1.0),
    "no-fi-observer": (kn.CTRL_REFERENCE, 1.0, 1.0, 0.0),
    "observer-pd": (kn.CTRL_OBSERVER_PD, 1.0, 1.0, 1.0),
}
"""Controllers of the core.

- ``reference``: the paper's observer-based controller, (controller-first) or
  (controller-second) with all its observers.
- ``consensus``: the classical law with no observers, ``u_i = -k e_i`` (first order) and
  ``u_i = -k e_i - sum_j a_ij (v_i - v_j) - b_i (v_i - v_0)`` (second order, which needs
  measured relative velocities: privileged information the paper's agents lack), with
  ``e_i = sum_j a_ij (x_i - x_j) + b_i (x_i - x_0)``.
- ``no-u0-observer``, ``no-f0-observer``, ``no-fi-observer``: ablations of the reference,
  the named estimate held at zero wherever it is used (controller and other observers).
- ``observer-pd``: the degree-normalised PD on the paper's estimates (the same observers),
  ``u_i = -(k / s_i) e_i - kv (hat v_i - hat v_0,i) + hat u_0,i + hat f_0,i - hat f_i``
  with ``s_i = b_i + sum_j a_ij`` (first order without the velocity term): the law the
  ADRC and LQR designs of :mod:`lfdo_env.classical` run on.

Every controller reads the scenario's gain vector (``k``, ``l``, ``tau``, ``kv``,
``f0_rate``, ``f_rate``); ``consensus`` reads ``k`` and, in second order, ``kv`` (its
relative-velocity term times ``kv``).
"""

INTEGRATOR_IDS = {"semi-implicit": kn.SEMI_IMPLICIT, "euler": kn.EULER, "rk4": kn.RK4}
ESTIMATE_ROWS = {"u0": kn.OUT_U0, "f0": kn.OUT_F0, "f": kn.OUT_F, "gain": kn.OUT_GAIN,
                 "v0": kn.OUT_V0, "v": kn.OUT_V}


@dataclass(frozen=True, eq=False)
class Instance:
    """One episode's concrete system: a scenario with its random parts drawn.

    ``signals`` lists the concrete u0, f0, f_1..f_N (in that order). With a switching
    scenario, ``schedule`` lists the graph index (into ``scenario.graphs``) of each dwell
    period (period p covers control steps ``[p dwell, (p + 1) dwell)``; past its end it
    repeats) and ``graph`` is the graph of period 0.
    """

    scenario: Scenario
    graph: Graph
    signals: tuple
    x_init: np.ndarray  # (N + 1, dim), leader first
    v_init: np.ndarray  # (N + 1, dim)
    schedule: np.ndarray | None = None  # (P,) int graph index per dwell period
    noise_seed: int = 0  # seed of the noise / packet-loss draws (0 when no axis draws)
    attack: np.ndarray | None = None  # (N, N) attack mask atk[i, j] of the link j -> i

    @property
    def has_callables(self) -> bool:
        return any(isinstance(s, sg.FromCallable) or isinstance(s, sg.Sum) for s in self.signals)


def instantiate(scenario: Scenario, rng: np.random.Generator | None = None) -> Instance:
    """Draw the random parts (smooth random signals) of ``scenario`` from ``rng``.

    When a robustness axis draws random numbers (measurement noise, packet loss), the seed
    of its counter-based generator is drawn last, and only then: with the axes off the
    RNG stream, and hence every later draw, is unchanged."""
    rng = rng if rng is not None else np.random.default_rng(0)
    d = scenario.dim
    raw = ((scenario.leader_input, scenario.leader_disturbance)
           + tuple(scenario.follower_disturbances))
    signals = tuple(s.sample(rng, d) for s in raw)
    schedule = None
    graph = scenario.graph_obj
    if scenario.dwell_steps is not None:
        n_g = len(scenario.graphs)
        if scenario.switching_mode == "cycle":
            schedule = np.arange(n_g, dtype=np.int64)
        elif scenario.switching_mode == "adversarial":  # no draw: period 0's worst graph at
            periods = -(-scenario.n_steps // scenario.dwell_steps)  # the initial state; the
            e0 = scenario.x_init_arr[1:] - scenario.x_init_arr[:1]  # batch writes the rest
            schedule = np.full(periods, worst_graph(scenario.graphs, e0), dtype=np.int64)
        else:  # "random": one uniform draw per dwell period of the episode, after the signals
            periods = -(-scenario.n_steps // scenario.dwell_steps)
            schedule = rng.integers(0, n_g, size=periods).astype(np.int64)
        schedule.setflags(write=False)
        graph = scenario.graphs[schedule[0]]
    seed = int(rng.integers(1, 2**63)) if scenario.random_axes else 0
    attack = attack_mask(scenario, rng) if scenario.attacked else None  # after every draw
    return Instance(scenario, graph, signals, scenario.x_init_arr, scenario.v_init_arr,
                    schedule, seed, attack)


def worst_graph(graphs, err) -> int:
    """The index of the graph of ``graphs`` that is worst for the tracking errors ``err``
    (N, D) (``e_i = x_i - x_0``): ``argmin_g sum_i e_i . (H_g e)_i`` with ``H_g = L_g +
    B_g``, the graph whose coupling term ``-k (H_g e)_i`` of the controllers
    ((controller-first), (controller-second)) pulls the current errors back the least;
    the lowest index on ties. The adversary of ``switching_mode="adversarial"``: the
    environment's, so it sees the true state. :meth:`Batch._sync_graphs` computes the same
    score vectorised from the padded neighbour lists."""
    e = np.asarray(err, float)
    return int(np.argmin([float(np.sum(e * (g.h_matrix @ e))) for g in graphs]))


def attack_mask(scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
    """The episode's attacked links (N, N), ``mask[i, j]`` for the link j -> i (i hears j):
    ``kn.ATK_LINK`` on ``max(1, round(attack_fraction * L))`` of the L directed links of
    the scenario's graphs (their union with ``switching``), drawn uniformly without
    replacement from ``rng`` (links in row-major order of (i, j)); ``kn.ATK_BYZ`` on every
    link out of the Byzantine follower (it wins where both fall on one link)."""
    n = scenario.n
    adj = np.zeros((n, n), dtype=bool)
    for g in scenario.graphs:
        adj |= g.adjacency > 0
    mask = np.zeros((n, n))
    if scenario.attack_fraction > 0:
        links = np.argwhere(adj)
        m = max(1, int(round(scenario.attack_fraction * len(links))))
        pick = rng.choice(len(links), size=m, replace=False)
        mask[links[pick, 0], links[pick, 1]] = kn.ATK_LINK
    if scenario.byzantine is not None:
        mask[adj[:, scenario.byzantine], scenario.byzantine] = kn.ATK_BYZ
    mask.setflags(write=False)
    return mask


def controller_flags(controller: str) -> tuple:
    """The kernel flags of a core controller; any other name is a ConfigError listing them
    (the environments, which know the policy registry, first say what a policy's name is:
    :func:`lfdo_env.registry.check_controller`)."""
    return CONTROLLERS[check_choice("controller", controller, CONTROLLERS)]


class Batch:
    """``E`` independent closed-loop systems, advanced together by :meth:`step`.

    Parameters
    ----------
    instances : list of Instance
        One per environment; they must share order, N, dim, dt, sub-steps, integrator.
    controller : str
        Key of :data:`CONTROLLERS`.
    alpha : float
        Weight of the reference input in the applied input ``u = alpha u_ref + offset``:
        1 for residual control, 0 for direct control.
    """

    _sw_envs = np.zeros(0, dtype=np.int64)  # slots with a switching graph (sorted)
    _sw = None  # their graph stacks and schedules (see _set_switching), None until needed

    def __init__(self, instances: list, controller: str = "reference", alpha: float = 1.0):
        if not instances:
            raise ConfigError("instances: need at least one environment")
        announce_compile([kn.observe, kn.advance_serial])
        if kn.threaded_batch(len(instances), instances[0].graph.n):
            announce_compile([kn.advance_parallel], "the threaded batch kernel")
        s0 = instances[0].scenario
        self.order, self.n, self.dim = s0.order, instances[0].graph.n, s0.dim
        self.dt, self.substeps, self.observer_substeps = s0.dt, s0.substeps, s0.observer_substeps
        self.integrator = INTEGRATOR_IDS[s0.integrator]
        self.controller = controller
        self._flags = controller_flags(controller)
        self.alpha = float(alpha)
        self.E = len(instances)
        self.S = kn.state_size(self.n, self.dim)
        self.C = (2 + self.n) * self.dim
        self.grid = 2 * self.observer_substeps * self.substeps + 1
        self.slices = kn.block_slices(self.n, self.dim)
        self.y = np.zeros((self.E, self.S))
        self.step_idx = np.zeros(self.E, dtype=np.int64)
        self.offset = np.zeros((self.E, self.n, self.dim))
        self.out = np.zeros((self.E, kn.N_OUT, self.n, self.dim))
        self.work = np.zeros((self.E, kn.work_size(self.n, self.dim)))
        self.b = np.zeros((self.E, self.n))
        self.tau = np.zeros((self.E, self.n))
        self.cfg = np.zeros((self.E, kn.N_CFG))
        self.gain = np.ones((self.E, self.n))
        self.noise_seed = np.zeros(self.E, dtype=np.uint64)
        self.nz = np.zeros((self.E, self.n, kn.N_NZ, self.dim))
        # delay ring buffer: R = 1 + the largest delay (in steps) of the batch's instances
        R = 1 + max(inst.scenario.delay_steps for inst in instances)
        self.msg = np.zeros((self.E, R, self.n, kn.N_MSG, self.dim))
        self.atk = np.zeros((self.E, self.n, self.n))  # attacked links (Instance.attack)
        self.inj = np.zeros((self.E, kn.N_MSG, self.dim))  # "external" attack injection
        self.gdyn = np.zeros((self.E, self.n, 3))  # follower_dynamics terms
        self.instances = [None] * self.E
        self._callable: list = []
        self._axes_slots: set = set()  # slots with a robustness axis on (the axes kernel)
        self.sys = None  # the kernel's bundle (kn.Sys), built by _pack
        self._alloc_graph(1)
        self._alloc_signals(0, 0)
        for e, inst in enumerate(instances):
            self.set_instance(e, inst)

    # -- configuration -------------------------------------------------------------
    def _alloc_graph(self, k: int):
        old_i = getattr(self, "nbr_idx", None)
        old_w = getattr(self, "nbr_w", None)
        old_rx = getattr(self, "rx", None)
        self.nbr_idx = np.zeros((self.E, self.n, k), dtype=np.int64)
        self.nbr_w = np.zeros((self.E, self.n, k))
        self.rx = np.zeros((self.E, self.n, k, kn.N_MSG, self.dim))
        if old_i is not None:
            self.nbr_idx[:, :, : old_i.shape[2]] = old_i
            self.nbr_w[:, :, : old_w.shape[2]] = old_w
            self.rx[:, :, : old_rx.shape[2]] = old_rx
        self._pack()

    def _alloc_ring(self, r: int) -> None:
        """Grow the delay ring buffer to ``r`` messages, keeping every slot's last sends
        (message of step m lives at m mod R)."""
        old = self.msg
        r_old = old.shape[1]
        self.msg = np.zeros((self.E, r) + old.shape[2:])
        for e in range(self.E):
            k = int(self.step_idx[e])
            for m in range(max(0, k - r_old + 1), k + 1):
                self.msg[e, m % r] = old[e, m % r_old]
        self._pack()

    def _alloc_signals(self, n_sin: int, n_step: int):
        old = getattr(self, "sig", None)
        self.n_sin, self.n_step = n_sin, n_step
        self.sig = np.zeros((self.E, self.C, 2 + 3 * n_sin + 2 * n_step))
        if old is not None:  # re-pack the environments already set
            for e, inst in enumerate(self.instances):
                if inst is not None:
                    self.sig[e] = sg.pack(list(inst.signals), self.dim, n_sin, n_step)
        self.extra = np.zeros((self.E, self.grid, self.C))
        # the signals at each slot's current time (Sys.sv_now): stale until observed
        self.sv_now = np.zeros((self.E, self.C))
        self.sv_at = np.full(self.E, -1, dtype=np.int64)
        self._pack()

    def _pack(self) -> None:
        """(Re)build the kernel's bundle :class:`kn.Sys` from this batch's arrays. Called
        whenever an array is reallocated or a batch-wide scalar changes; the bundle holds
        the arrays themselves, so in-place writes (states, offsets, slots) need nothing."""
        if getattr(self, "sig", None) is None:  # during __init__, before _alloc_signals
            return
        self._entries: dict = {}  # compiled entry points for this bundle (kn.advance)
        self.sys = kn.Sys(
            y=self.y, step_idx=self.step_idx, nbr_idx=self.nbr_idx, nbr_w=self.nbr_w,
            b=self.b, tau=self.tau, cfg=self.cfg, offset=self.offset, sig=self.sig,
            extra=self.extra, out=self.out, work=self.work, gain=self.gain,
            noise_seed=self.noise_seed, nz=self.nz, msg=self.msg, rx=self.rx, atk=self.atk,
            inj=self.inj, gdyn=self.gdyn, sv_now=self.sv_now, sv_at=self.sv_at,
            dt=float(self.dt),
            n_sub=int(self.substeps), n_obs=int(self.observer_substeps),
            integrator=int(self.integrator), order=int(self.order), n=int(self.n),
            dim=int(self.dim), n_sin=int(self.n_sin), n_step=int(self.n_step),
            has_extra=bool(self._callable))

    def __getstate__(self) -> dict:
        # the compiled entry points do not pickle; the bundle is rebuilt on unpickling
        return {k: v for k, v in self.__dict__.items() if k not in ("_entries", "sys")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if "sv_now" not in state:  # pickled before Sys.sv_now existed: stale, observed later
            self.sv_now = np.zeros((self.E, self.C))
            self.sv_at = np.full(self.E, -1, dtype=np.int64)
        self._pack()

    def set_instance(self, e: int, inst: Instance) -> None:
        """Put ``inst`` in slot ``e`` and reset that slot's state to its initial state."""
        sc = inst.scenario
        key = (sc.order, inst.graph.n, sc.dim, sc.dt, sc.substeps, sc.observer_substeps,
               INTEGRATOR_IDS[sc.integrator])
        mine = (self.order, self.n, self.dim, self.dt, self.substeps, self.observer_substeps,
                self.integrator)
        if key != mine:
            raise ConfigError("instances: every environment of a batch must share order, "
                              f"n_followers, dim, dt, substeps, observer_substeps and integrator; "
                              f"got {key} vs {mine}")
        idx, w = inst.graph.padded_neighbors
        self.reserve(neighbours=idx.shape[1])
        self.nbr_idx[e] = 0
        self.nbr_w[e] = 0.0
        self.nbr_idx[e, :, : idx.shape[1]] = idx
        self.nbr_w[e, :, : w.shape[1]] = w
        self.b[e] = inst.graph.leader_links
        self.tau[e] = sc.tau_vec
        ctrl, g_u, g_f0, g_f = self._flags
        self.cfg[e] = 0.0
        self.cfg[e, kn.CFG_K] = sc.k
        self.cfg[e, kn.CFG_L] = sc.l
        self.cfg[e, kn.CFG_USE_U0] = g_u
        self.cfg[e, kn.CFG_USE_F0] = g_f0
        self.cfg[e, kn.CFG_USE_F] = g_f
        self.cfg[e, kn.CFG_CTRL] = ctrl
        self.cfg[e, kn.CFG_ALPHA] = self.alpha
        self.cfg[e, kn.CFG_KV] = sc.kv
        self.cfg[e, kn.CFG_F0_RATE] = sc.f0_rate
        self.cfg[e, kn.CFG_F_RATE] = sc.f_rate
        # robustness axes (all zero / unit gains when off), from the axes table
        for ax in AXES:
            if ax.slots:
                self.cfg[e, [AXIS_CFG[k] for k in ax.slots]] = ax.values(sc.axis_value(ax.field))
        self.gain[e] = sc.input_gain_vec
        self.atk[e] = 0.0 if inst.attack is None else inst.attack
        self.gdyn[e] = sc.axis_value("follower_dynamics")
        on = sc.axes_on
        self.cfg[e, kn.CFG_AXES] = 1.0 if on else 0.0
        self.set_axes((e,), (on,))
        self.noise_seed[e] = inst.noise_seed
        self.reserve(ring=sc.delay_steps + 1)
        self.instances[e] = inst
        n_sin = max(sg.counts(s)[0] for s in inst.signals)
        n_step = max(sg.counts(s)[1] for s in inst.signals)
        if n_sin > self.n_sin or n_step > self.n_step:
            self._alloc_signals(max(n_sin, self.n_sin), max(n_step, self.n_step))
        self.sig[e] = sg.pack(list(inst.signals), self.dim, self.n_sin, self.n_step)
        self.sv_at[e] = -1  # its signals now: stale until observed (reset_state)
        # slots with user callables (their signals are tabulated in Python), kept sorted and
        # updated for this slot only: resetting every slot stays O(E), not O(E^2)
        if inst.has_callables:
            if e not in self._callable:
                self._callable = sorted(self._callable + [e])
        elif e in self._callable:
            self._callable = [i for i in self._callable if i != e]
        if self.sys.has_extra != bool(self._callable):
            self._pack()
        self._set_switching(e, inst)
        self.reset_state(e)

    def reset_state(self, e: int) -> None:
        """Initial state of slot ``e``: every estimate zero, ``d = 0`` (docs/model.md)."""
        inst = self.instances[e]
        sl, y = self.slices, self.y[e]
        y[:] = 0.0
        x0, x = inst.x_init[0], inst.x_init[1:]
        b = inst.graph.leader_links[:, None]
        l = inst.scenario.l
        y[sl["x0"]] = x0
        y[sl["x"]] = x.ravel()
        if self.order == 2:
            y[sl["v0"]] = inst.v_init[0]
            y[sl["v"]] = inst.v_init[1:].ravel()
            y[sl["zv0"]] = (-b * x0).ravel()  # \hat v_{0,i} = z + b_i x0 = 0
            y[sl["zv"]] = (-l * x).ravel()  # \hat v_i = z + l x_i = 0; zf0 = zf = 0
        else:
            # \hat f_{0,i} = z + f0_rate b_i x0 = 0 (f0_rate * b: exact at the paper's 1.0)
            y[sl["zf0"]] = (-(inst.scenario.f0_rate * b) * x0).ravel()
            y[sl["zf"]] = (-l * x).ravel()  # \hat f_i = z + l x_i = 0
        self.step_idx[e] = 0
        self.offset[e] = 0.0
        self.nz[e] = 0.0
        self.msg[e] = 0.0
        self.inj[e] = 0.0
        self.rx[e] = 0.0  # before anything arrives: the senders' initial estimates (zeros)
        if self._sw_envs.size:
            self._sync_graphs()
        self._observe_slot(e)

    # -- writes of several slots (set_instance, a compiled family reset: envs.fastdraw) -----
    def reserve(self, neighbours: int = 0, ring: int = 0, sine_terms: int = 0) -> None:
        """Grow the arrays, keeping what every slot holds, so that slots can be written
        with up to ``neighbours`` padded neighbours, a delay ring of ``ring`` messages and
        ``sine_terms`` sines per signal (each only where the batch has fewer)."""
        if neighbours > self.nbr_idx.shape[2]:
            self._alloc_graph(neighbours)
        if ring > self.msg.shape[1]:
            self._alloc_ring(ring)
        if sine_terms > self.n_sin:
            self._alloc_signals(sine_terms, self.n_step)

    def switching_stacks(self, graphs: int, periods: int) -> dict:
        """The switching slots' graph stacks and schedules (``idx``, ``w``, ``b``, ``sched``,
        ``plen``, ``dwell``, ``cur``, ``n_g``, ``adv``; one row per slot), grown to hold
        ``graphs`` graphs of the batch's neighbour width and ``periods`` schedule periods.
        A writer marks its slots with :meth:`set_switching`."""
        k = self.nbr_idx.shape[2]
        sw = self._sw
        if (sw is None or graphs > sw["w"].shape[1] or k > sw["w"].shape[3]
                or periods > sw["sched"].shape[1]):
            old = sw
            g_max = max(graphs, 0 if old is None else old["w"].shape[1])
            p_max = max(periods, 0 if old is None else old["sched"].shape[1])
            sw = {"idx": np.zeros((self.E, g_max, self.n, k), dtype=np.int64),
                  "w": np.zeros((self.E, g_max, self.n, k)),
                  "b": np.zeros((self.E, g_max, self.n)),
                  "sched": np.zeros((self.E, p_max), dtype=np.int64),
                  "plen": np.ones(self.E, dtype=np.int64),
                  "dwell": np.ones(self.E, dtype=np.int64),
                  "cur": np.zeros(self.E, dtype=np.int64),
                  "n_g": np.ones(self.E, dtype=np.int64),
                  "adv": np.zeros(self.E, dtype=bool)}
            if old is not None:
                go, ko, po = old["w"].shape[1], old["w"].shape[3], old["sched"].shape[1]
                sw["idx"][:, :go, :, :ko] = old["idx"]
                sw["w"][:, :go, :, :ko] = old["w"]
                sw["b"][:, :go] = old["b"]
                sw["sched"][:, :po] = old["sched"]
                for key in ("plen", "dwell", "cur", "n_g", "adv"):
                    sw[key][:] = old[key]
            self._sw = sw
        return sw

    def set_switching(self, es, on) -> None:
        """Slots ``es`` switch their graph (``on`` True, their rows of
        :meth:`switching_stacks` written) or have a fixed one (False)."""
        es, on = np.asarray(es, dtype=np.int64), np.asarray(on, dtype=bool)
        if on.any():
            self._sw_envs = np.union1d(self._sw_envs, es[on]).astype(np.int64)
        if (~on).any() and self._sw_envs.size:
            self._sw_envs = np.setdiff1d(self._sw_envs, es[~on]).astype(np.int64)

    def set_axes(self, es, on) -> None:
        """Slots ``es`` run the robustness-axes kernel (``on`` True) or the paper's; the
        first slot with an axis announces the axes kernels' compile."""
        on = np.asarray(on, dtype=bool)
        if on.any() and not self._axes_slots:
            announce_compile([kn.observe_axes, kn.advance_serial_axes],
                             "the robustness-axes kernels")
        for e, o in zip(np.asarray(es).tolist(), on.tolist(), strict=True):
            if o:
                self._axes_slots.add(e)
            else:
                self._axes_slots.discard(e)

    def forget_callables(self, es) -> None:
        """Slots ``es`` now hold parametric signals only (written into ``sig``): no user
        callable of theirs is sampled any more."""
        if self._callable:
            gone = set(np.asarray(es).tolist())
            self._callable = [i for i in self._callable if i not in gone]
        if self.sys.has_extra != bool(self._callable):
            self._pack()

    def start_slots(self) -> None:
        """After slots were written in bulk at step 0: the graph each switching slot starts
        on, and the callables' values at the start (what :meth:`set_instance` does per
        slot, before the observation)."""
        if self._sw_envs.size:
            self._sync_graphs()
        if self._callable:
            self._fill_extra(at_start_only=True)

    # -- switching topologies ----------------------------------------------------------
    def _set_switching(self, e: int, inst: Instance) -> None:
        """Store every graph of slot ``e``'s switching set (padded neighbours, weights,
        leader links) and its schedule; a slot without switching leaves the set."""
        if inst.schedule is None:
            if e in self._sw_envs:
                self._sw_envs = self._sw_envs[self._sw_envs != e]
            return
        graphs = inst.scenario.graphs
        self.reserve(neighbours=max(g.padded_neighbors[0].shape[1] for g in graphs))
        n_g, n_p = len(graphs), len(inst.schedule)
        sw = self.switching_stacks(n_g, n_p)
        sw["idx"][e] = 0
        sw["w"][e] = 0.0
        sw["b"][e] = 0.0
        for j, g in enumerate(graphs):
            idx, w = g.padded_neighbors
            sw["idx"][e, j, :, : idx.shape[1]] = idx
            sw["w"][e, j, :, : w.shape[1]] = w
            sw["b"][e, j] = g.leader_links
        sw["sched"][e, :n_p] = inst.schedule
        sw["plen"][e] = n_p
        sw["dwell"][e] = inst.scenario.dwell_steps
        sw["cur"][e] = inst.schedule[0]  # set_instance has written inst.graph = graph 0
        sw["n_g"][e] = n_g
        sw["adv"][e] = inst.scenario.switching_mode == "adversarial"
        if e not in self._sw_envs:
            self._sw_envs = np.union1d(self._sw_envs, [e]).astype(np.int64)

    def _sync_graphs(self) -> None:
        """Write, for every switching slot whose graph changes, the graph active at its
        current step into the bundle's ``nbr_idx``, ``nbr_w`` and ``b`` (vectorised; the
        kernel and the observation features read those arrays).

        A leader link that changes re-bases the observer's internal state: the paper's
        leader observers are ``hat f0_i = z_f0,i + b_i x0`` (f0-estimation-first) and
        ``hat v0_i = z_v0,i + b_i x0`` (v0-estimation), a change of variables that avoids
        differentiating x0 for a fixed ``b_i``. With ``b_i`` switching, z is shifted by
        ``(b_old - b_new) x0`` so that the estimates stay continuous across the switch
        (our choice: the paper has no switching; without it each switch would kick the
        estimate by ``b x0``)."""
        sw, es = self._sw, self._sw_envs
        period = (self.step_idx[es] // sw["dwell"][es]) % sw["plen"][es]
        if sw["adv"][es].any():  # adversarial: the worst graph now, at a dwell boundary
            # (period 0's is the Instance's, from the initial state: instantiate)
            st = self.step_idx[es]
            at = sw["adv"][es] & (st % sw["dwell"][es] == 0) & (st > 0)
            if at.any():
                sw["sched"][es[at], period[at]] = self._worst_graphs(es[at])
        g = sw["sched"][es, period]
        moved = g != sw["cur"][es]
        if not moved.any():
            return
        es, g = es[moved], g[moved]
        k = sw["w"].shape[3]
        old_idx, old_w = self.nbr_idx[es], self.nbr_w[es]
        self.nbr_idx[es, :, :k] = sw["idx"][es, g]
        self.nbr_w[es, :, :k] = sw["w"][es, g]
        self.nbr_idx[es, :, k:] = 0
        self.nbr_w[es, :, k:] = 0.0
        if self.rx[es].any():  # delayed / lossy communication: received values per link
            self._remap_received(es, old_idx, old_w)
        b_old = self.b[es]
        self.b[es] = sw["b"][es, g]
        sw["cur"][es] = g
        z = self.slices["zf0" if self.order == 1 else "zv0"]
        x0 = self.y[es, self.slices["x0"]]  # (M, D)
        db = b_old - self.b[es]
        if self.order == 1:  # first order: hat f0 = z + f0_rate b x0
            db = self.cfg[es, kn.CFG_F0_RATE][:, None] * db
        shift = db[:, :, None] * x0[:, None, :]  # (M, N, D)
        self.y[es, z] += shift.reshape(len(es), -1)

    def _worst_graphs(self, es) -> np.ndarray:
        """:func:`worst_graph` of each slot of ``es`` over its switching set, from the
        stored padded neighbours: ``(H_g e)_i = sum_q w_iq (e_i - e_idx_iq) + b_i e_i``,
        scored ``sum_i e_i . (H_g e)_i``; graphs past a slot's own set are never picked."""
        sw = self._sw
        e = (self.y[es, self.slices["x"]].reshape(len(es), self.n, self.dim)
             - self.y[es, self.slices["x0"]][:, None, :])  # (M, N, D)
        w, idx, b = sw["w"][es], sw["idx"][es], sw["b"][es]  # (M, G, N, K), (M, G, N)
        nb = e[np.arange(len(es))[:, None, None, None], idx]  # (M, G, N, K, D)
        # a diverged slot's errors are not finite: its scores are NaN and its pick does not
        # matter (its episode has ended), so that case warns nothing
        with np.errstate(invalid="ignore", over="ignore"):
            he = ((w[..., None] * (e[:, None, :, None, :] - nb)).sum(axis=3)
                  + b[..., None] * e[:, None])
            score = (e[:, None] * he).sum(axis=(2, 3))  # (M, G)
        score[np.arange(score.shape[1])[None, :] >= sw["n_g"][es][:, None]] = np.inf
        return np.argmin(score, axis=1)

    def _remap_received(self, es, old_idx, old_w) -> None:
        """After a switch, each receiver keeps what it last received from a neighbour it
        still hears (``rx`` is kept per neighbour *slot*, and the slots of the new graph
        list other neighbours); a link the new graph adds starts with nothing received
        (zeros, as at reset) until its first message arrives."""
        new_idx, new_w = self.nbr_idx[es], self.nbr_w[es]
        same = ((old_idx[:, :, :, None] == new_idx[:, :, None, :])
                & (old_w[:, :, :, None] != 0.0) & (new_w[:, :, None, :] != 0.0))  # (M, N, q, q')
        self.rx[es] = np.einsum("miqp,miqcd->mipcd", same.astype(float), self.rx[es])

    # -- stepping --------------------------------------------------------------------
    def _fill_extra(self, at_start_only: bool = False) -> None:
        h_grid = self.dt / (self.grid - 1)
        for e in self._callable:
            inst = self.instances[e]
            times = (self.step_idx[e] * self.dt
                     + h_grid * np.arange(1 if at_start_only else self.grid))
            for k, s in enumerate(inst.signals):
                if isinstance(s, sg.Parametric):
                    continue
                rows = slice(k * self.dim, (k + 1) * self.dim)
                self.extra[e, : len(times), rows] = s(times, self.dim)

    def step(self, offset: np.ndarray | None = None) -> np.ndarray:
        """Advance every environment one control step; returns ``out`` (E, N_OUT, N, D).

        ``offset`` (E, N, D) is added to ``alpha * u_ref`` at every integration point
        (held over the step); ``None`` keeps zeros.
        """
        if offset is not None:
            self.offset[...] = offset
        if self._callable:
            self._fill_extra()
        kn.advance(self.sys, self._entries, bool(self._axes_slots))
        if self._sw_envs.size:  # the graph of the next step (and of the observation now)
            self._sync_graphs()
        return self.out

    def _observe_slot(self, e: int) -> None:
        if self._callable:
            self._fill_extra(at_start_only=True)
        if e in self._axes_slots:
            kn.observe_axes(self.sys, e)
        else:
            kn.observe(self.sys, e)

    # -- views -----------------------------------------------------------------------
    @property
    def t(self) -> np.ndarray:
        """(E,) current time of every environment."""
        return self.step_idx * self.dt

    def block(self, name: str) -> np.ndarray:
        """A view of one packed-state block: ``x0``/``v0`` (E, D), others (E, N, D)."""
        v = self.y[:, self.slices[name]]
        return v if name in ("x0", "v0") else v.reshape(self.E, self.n, self.dim)

    def signal_values(self, e: int, t) -> np.ndarray:
        """True signals of slot ``e`` at times ``t`` (T,): (T, N + 2, D): u0, f0, f_1..f_N."""
        inst = self.instances[e]
        return np.stack([s(np.atleast_1d(t), self.dim) for s in inst.signals], axis=1)

    def estimates(self) -> dict:
        """The controller's estimates at the current time, each (E, N, D)."""
        return {k: self.out[:, row] for k, row in ESTIMATE_ROWS.items()}
