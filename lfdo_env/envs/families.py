"""Named, randomised scenario families for training and evaluation.

A family draws, at every ``reset(seed=...)`` and from the environment's RNG, the parts of
a scenario that vary between episodes: the follower graph and leader links, the leader's
input and disturbance, the followers' disturbances and the initial states. Everything
else (order, dim, dt, duration, gains, integrator, ...) comes from the environment's base
scenario, so a family respects the environment's order and dim. A family has a fixed
follower count N (a batch must share N).

=============  ======================================================================
name           distribution
=============  ======================================================================
``train``      N = 5; graph uniformly among ring / line / star / random (spanning tree
               plus edges with probability 0.3); 1 or 2 leader-linked followers (weight
               1); ``u0``, ``f0`` smooth random (rates U(0.1, 0.6), frequencies in
               [0.1, 0.6] rad/s); ``f_i`` = ramp with slope U(-0.5, 0.5) per axis plus a
               smooth random part (rate U(0.05, 0.3)); ``x(0)`` U(-3, 3), ``v(0)`` U(-2, 2)
               (leader included).
``heldout``    the same distribution as ``train``. Evaluation uses it with seeds disjoint
               from training: by convention, training seeds are in ``[0, 10**6)``;
               ``lfdo-eval`` plays the seeds of its split, the development split
               ``DEV_SEEDS`` (``10**6 + k``, ``--split dev``; ``HELDOUT_SEEDS`` is its
               old name) or the sealed test split ``TEST_SEEDS`` (``7 * 10**6 + k``,
               the default).
``ood-large``  as ``train`` with N = 10 followers (1 to 3 leader links).
``ood-fast``   as ``train`` with the smooth disturbances' rates and frequencies 3x larger
               (same amplitudes, three times faster).
``directed``   as ``train``, then (after all of ``train``'s draws) its graph replaced by
               :func:`~lfdo_env.core.graph.random_digraph`: a random arborescence from
               the one leader-linked follower, one arc closing a cycle, extra arcs with
               probability 0.2, every weight U(0.2, 1) (general digraphs with cycles,
               complex spectra of H). Outside the paper's theory.
``switching``  as ``train`` with ``graphs`` ring / line / star and one leader link, plus 3
               more such graphs; ``switching_mode="adversarial"``: at every dwell the
               graph worst for the current state
               (:func:`~lfdo_env.core.system.worst_graph`); dwell U(0.1, 0.5) s rounded
               to whole control steps. Every graph lets the leader reach everyone.
``noisy``      as ``train`` plus Gaussian measurement noise on every channel at a
               signal-to-noise ratio U(5, 20) per episode: std = ``CHANNEL_SCALE[c] /
               SNR`` (the absolute std is what the scenario records).
``delayed``    as ``train`` plus a communication delay of U{2, ..., 8} control steps
               and a packet loss probability U(0, 0.5) per message.
``uncertain-gain``  as ``train`` plus actuator gains g_i ~ U(0.3, 1.0), per follower.
``compound``   every axis at once, each in the hardest half of its own family's range:
               ``directed``'s digraphs for every graph, adversarial switching among 4
               with dwell U(0.1, 0.3) s, SNR U(5, 12.5), delay U{5, ..., 8} steps with
               loss U(0.25, 0.5), gains U(0.3, 0.65). ``hard`` (its name before draw
               version 2) is a deprecated alias (:data:`ALIASES`).
``attack-links``  as ``train`` plus false-data injection: ``attack_fraction`` U(0.2, 0.5),
               ``attack_mode="bias"``, ``attack_magnitude`` U(0.1, 0.5), ``attack_start``
               U(5, 20) s rounded to control steps.
``attack-ramp``  the same with ``attack_mode="ramp"``, rate U(0.002, 0.01) per second.
``byzantine``  as ``train`` plus a Byzantine follower (uniform among the N) biasing what
               it sends by U(0.25, 1.0) from ``attack_start`` U(5, 20) s.
``saturated``  as ``train`` plus an actuator limit ``input_limit`` = U(1.2, 3) times the
               draw's tracking need, the largest ``|u_0 + f_0 - f_i|`` over the control
               times, followers and axes (:func:`tracking_need`, on the episode's
               realised signals): feasible for every follower, binding for a design that
               commands more than tracking needs. Drawn from a copy of the RNG, so a
               seed draws exactly ``train``'s episode plus the limit.
``nonlinear``  as ``train`` plus a term per follower, uniform among: first order,
               pendulum (a U(2, 8)) and Duffing (a U(0.5, 1.5), b U(0.05, 0.2));
               second order, pendulum (a U(2, 8)), Duffing (a U(0.02, 0.1), b U(1e-5,
               1e-4): second-order positions travel farther) and drag (c U(0.1, 0.5)).
=============  ======================================================================

The robustness families (``noisy``, ``delayed``, ``uncertain-gain``, and the attack and
nonlinear families, whose draws come last of all: ``_attack_draws``) draw their axis after
everything ``train`` draws, so for one seed they are ``train``'s scenario plus the axis;
an axis that is off draws nothing (``train``, ``heldout`` and the OOD families draw exactly
what they drew before the axes existed). Ranges of draw version 2
(:data:`~lfdo_env.envs.fastdraw.DRAW_VERSION`) are chosen so that each family degrades
the paper's controller by at least 1.5x against ``heldout`` on development seeds while a
stronger classical controller stays finite (``compound`` excepted), measured by ``python
examples/family_calibration.py measure`` (docs/robustness.md, "Calibration").

``"a+b"`` names the equal-weight :class:`Mixture` of families ``a`` and ``b`` (each draw
picks a member uniformly, then draws from it), e.g. ``make_env(family="train+ood-fast")``.

A family's extra draws (switching graphs, dwell, digraphs or orientation) come after all
of ``train``'s, from the same RNG: with a seed, ``directed`` shares ``train``'s signals and
initial states, and ``train`` consumes exactly what it did before these axes existed
(``switching`` draws its first graph from its own presets).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from ..core import signals as sg
from ..core.axes import FOLLOWER_TERMS
from ..core.graph import orient, preset_adjacency, random_digraph
from ..core.scenario import Scenario
from ..errors import ConfigError, unknown_name

DEV_SEEDS = range(10**6, 10**6 + 10**4)
"""The development split: held-out seeds that decisions (pilots, recipes, teacher rules,
seed counts, the strongest classical controller) may look at; disjoint from the training
range. ``lfdo-eval --split dev``."""

HELDOUT_SEEDS = DEV_SEEDS
"""The name :data:`DEV_SEEDS` had before the test split existed (kept as an alias)."""

TEST_SEEDS = range(7 * 10**6, 7 * 10**6 + 10**4)
"""The sealed test split (``lfdo-eval --split test``, the default): disjoint from the
training range, from :data:`VALIDATION_SEEDS` and from :data:`DEV_SEEDS`. No training,
tuning, distillation or sweep may draw from it (:func:`refuse_test_seeds`); the README's
figures come from it only. The ``train`` family on ``test`` uses these seeds too (the
same draws as ``heldout`` on ``test``: the two families share their distribution)."""

VALIDATION_SEEDS = range(5 * 10**5, 5 * 10**5 + 10**4)
"""Seeds for model selection on the ``train`` family: inside the training range but never
drawn by a training run (those seed each environment's RNG with ``seed + e * N``), and
disjoint from :data:`DEV_SEEDS` and :data:`TEST_SEEDS`, so choosing hyper-parameters never sees
evaluation seeds."""

CHANNEL_SCALE = {"position": 432.0, "relative": 2.51, "leader_input": 0.768}
"""Typical magnitude of each measurement channel on ``train`` (the datasheet's full-scale
RMS): the RMS over time, followers and axes of ``|x_i|`` (position), of ``|x_i - x_j|``
over the graph's links (relative position) and of ``|u0|`` (leader input), under the
paper's controller on ``VALIDATION_SEEDS[:100]``, measured by ``python
examples/family_calibration.py magnitudes`` (432.2, 2.509, 0.7682) and rounded to three
digits. A family's ``noise_snr`` divides them: std = scale / SNR."""


def snr_noise(snr: float) -> dict:
    """``noise_std`` of a signal-to-noise ratio ``snr``, every channel: ``CHANNEL_SCALE[c] /
    snr`` (absolute standard deviations, as a Scenario keeps them)."""
    return {c: CHANNEL_SCALE[c] / snr for c in ("position", "relative", "leader_input")}



SPLITS = {"dev": DEV_SEEDS, "test": TEST_SEEDS}
"""The evaluation splits, by name (``lfdo-eval --split``); the ``train`` family's ``dev``
split is :data:`VALIDATION_SEEDS` (:func:`split_seeds`)."""


def split_seeds(split: str, family: str = "heldout") -> range:
    """The evaluation seeds of ``family`` on ``split``: :data:`SPLITS`, except the
    ``train`` family's dev split, :data:`VALIDATION_SEEDS` (model selection)."""
    if split not in SPLITS:
        raise ConfigError(unknown_name("split", split, sorted(SPLITS), "split"))
    return VALIDATION_SEEDS if (family == "train" and split == "dev") else SPLITS[split]


def refuse_test_seeds(what: str, seeds) -> None:
    """Raise ``ConfigError`` naming ``what`` if any of ``seeds`` (an int, a range or an
    iterable of ints; None entries ignored) lies in the sealed :data:`TEST_SEEDS`. Every
    training, tuning, distillation and sweep entry point calls it with every environment
    seed it derives (e.g. ``range(seed, seed + num_envs * N)`` for a vector env's slots)."""
    if seeds is None:
        return
    if isinstance(seeds, range):
        r = seeds if seeds.step > 0 else seeds[::-1]
        k = max(0, -(-(TEST_SEEDS.start - r.start) // r.step))  # first index >= the start
        hit = r[k] if k < len(r) and r[k] < TEST_SEEDS.stop else None
    else:
        vals = [seeds] if isinstance(seeds, (int, np.integer)) else list(seeds)
        hit = next((s for s in vals if isinstance(s, (int, np.integer))
                    and not isinstance(s, bool) and int(s) in TEST_SEEDS), None)
    if hit is None:
        return
    raise ConfigError(f"{what}: seed {int(hit)} lies in the sealed test split TEST_SEEDS "
                      f"[{TEST_SEEDS.start}, {TEST_SEEDS.stop}) (lfdo_env.envs.families), "
                      "which no training, tuning or selection may draw; use another seed")

FAMILY_FIELDS = ("graph", "n_followers", "graph_seed", "leader_links", "leader_input",
                 "leader_disturbance", "follower_disturbances", "x_init", "v_init",
                 "directed", "switching", "switching_dwell", "switching_mode")
"""Scenario fields a family draws (they cannot be overridden together with a family). The
graph axes (``directed``, ``switching*``) belong to the graph, which every family draws:
a family that does not vary them leaves them off."""


@dataclass(frozen=True)
class Family:
    """A distribution over scenarios with ``n_followers`` followers."""

    name: str
    n_followers: int = 5
    graphs: tuple = ("ring", "line", "star", "random")
    max_leader_links: int = 2
    leader_rate: tuple = (0.1, 0.6)
    disturbance_rate: tuple = (0.05, 0.3)
    freq_range: tuple = (0.1, 0.6)
    speed: float = 1.0
    ramp_slope: float = 0.5
    x_range: float = 3.0
    v_range: float = 2.0
    directed: bool = False
    switching: int = 0
    dwell_range: tuple = (1.0, 5.0)
    description: str = ""
    # robustness axes (None: off, no draw); see the module docstring
    noise_range: tuple | None = None  # noise_std U(lo, hi), every channel
    noise_snr: tuple | None = None  # SNR U(lo, hi); std per channel = CHANNEL_SCALE / SNR
    digraph: float | None = None  # random_digraph's extra-arc probability (None: off)
    digraph_weights: tuple | None = None  # random_digraph's weights U(lo, hi) (None: 1)
    switching_mode: str = "random"  # "random" or "adversarial" (with switching)
    delay_steps: tuple | None = None  # delay / dt, integers U{lo, ..., hi}
    loss_range: tuple | None = None  # packet_loss U(lo, hi)
    gain_range: tuple | None = None  # input_gain g_i U(lo, hi), per follower
    # attacks and nonlinear followers (None: off, no draw); drawn by _attack_draws, last
    attack: tuple | None = None  # (mode, fraction (lo, hi), magnitude (lo, hi), start (lo, hi))
    byzantine: tuple | None = None  # (mode, magnitude (lo, hi), start (lo, hi))
    nonlinear: tuple | None = None  # ((name, ((param, (lo, hi)), ...), orders), ...)
    # actuator limits (None: off, no draw): input_limit = U(lo, hi) times the draw's need
    input_limit: tuple | None = None

    def _graph(self, rng: np.random.Generator, n: int) -> tuple:
        """A graph as ``train`` draws it: (adjacency, leader links)."""
        name = self.graphs[int(rng.integers(len(self.graphs)))]
        adj = preset_adjacency(name, n, rng)
        links = np.zeros(n)
        k = int(rng.integers(1, self.max_leader_links + 1))
        links[rng.choice(n, size=k, replace=False)] = 1.0
        return adj, links

    def sample(self, rng: np.random.Generator, base: Scenario) -> Scenario:
        """A scenario drawn from the family, on top of ``base`` (order, dim, dt, ...)."""
        n, d = self.n_followers, base.dim
        adj, links = self._graph(rng, n)
        fr = (self.freq_range[0] * self.speed, self.freq_range[1] * self.speed)

        def smooth(rate_range):
            rate = float(rng.uniform(*rate_range)) * self.speed
            return sg.smooth_random(rate, n_terms=3, freq_range=fr)

        follower = tuple(sg.ramp(rng.uniform(-self.ramp_slope, self.ramp_slope, size=d))
                         + smooth(self.disturbance_rate) for _ in range(n))
        x_init = rng.uniform(-self.x_range, self.x_range, size=(n + 1, d))
        v_init = rng.uniform(-self.v_range, self.v_range, size=(n + 1, d))
        leader_input, leader_disturbance = smooth(self.leader_rate), smooth(self.leader_rate)
        axes = dict(directed=False, switching=None, switching_dwell=None, switching_mode="cycle")
        # the axes' draws come last, so that train's draws are unchanged and the axes off
        # consume nothing
        if self.switching:
            extra = [self._graph(rng, n) for _ in range(self.switching)]
            steps = max(1, int(round(float(rng.uniform(*self.dwell_range)) / base.dt)))
            axes.update(switching_dwell=steps * base.dt, switching_mode=self.switching_mode,
                        switching=[{"graph": a, "leader_links": b} for a, b in extra])
        if self.digraph is not None:  # general digraphs (DRAW_VERSION 2), in place of orient
            adj, links = random_digraph(n, rng, self.digraph, self.digraph_weights)
            if self.switching:
                axes["switching"] = [dict(zip(("graph", "leader_links"),
                                              random_digraph(n, rng, self.digraph,
                                                             self.digraph_weights),
                                              strict=True))
                                     for _ in axes["switching"]]
            axes["directed"] = True
        elif self.directed:
            adj = orient(adj, links, rng)
            if self.switching:
                axes["switching"] = [{"graph": orient(g["graph"], g["leader_links"], rng),
                                      "leader_links": g["leader_links"]}
                                     for g in axes["switching"]]
            axes["directed"] = True
        if self.noise_range is not None:
            axes["noise_std"] = float(rng.uniform(*self.noise_range))
        if self.noise_snr is not None:
            axes["noise_std"] = snr_noise(float(rng.uniform(*self.noise_snr)))
        if self.delay_steps is not None:
            lo, hi = self.delay_steps
            axes["delay"] = int(rng.integers(lo, hi + 1)) * base.dt
        if self.loss_range is not None:
            axes["packet_loss"] = float(rng.uniform(*self.loss_range))
        if self.gain_range is not None:
            axes["input_gain"] = rng.uniform(*self.gain_range, size=n)
        axes.update(_attack_draws(self, rng, base, n))
        if self.input_limit is not None:  # from a copy of the stream (_limit_draw)
            axes["input_limit"] = _limit_draw(self.input_limit, rng, base,
                                              (leader_input, leader_disturbance, *follower))
        return base.replace(
            name=f"{base.name}/{self.name}", graph=adj, n_followers=None, leader_links=links,
            leader_input=leader_input, leader_disturbance=leader_disturbance,
            follower_disturbances=follower, x_init=x_init, v_init=v_init, **axes)


def _start(rng, lo_hi, dt) -> float:
    """A start time U(lo, hi) rounded to whole control steps."""
    return round(float(rng.uniform(*lo_hi)) / dt) * dt


def _attack_draws(fam: Family, rng: np.random.Generator, base: Scenario, n: int) -> dict:
    """The attack and nonlinear-follower fields of one draw, after every other draw of
    :meth:`Family.sample` (so the families without them draw what they drew before).
    Order: link attack (fraction, magnitude, start), Byzantine follower (index, magnitude,
    start; its start is the shared ``attack_start``), then per follower a term (uniform
    over the entries of ``fam.nonlinear`` listed for the base's order) and its
    parameters (uniform, in the listed order)."""
    out = {}
    if fam.attack is not None:
        mode, frac, mag, start = fam.attack
        out.update(attack_fraction=float(rng.uniform(*frac)), attack_mode=mode,
                   attack_magnitude=float(rng.uniform(*mag)),
                   attack_start=_start(rng, start, base.dt))
    if fam.byzantine is not None:
        mode, mag, start = fam.byzantine
        out.update(byzantine=int(rng.integers(n)), byzantine_mode=mode,
                   byzantine_magnitude=float(rng.uniform(*mag)),
                   attack_start=_start(rng, start, base.dt))
    if fam.nonlinear is not None:
        lib = [t for t in fam.nonlinear if base.order in t[2]
               and (base.order == 2 or not FOLLOWER_TERMS[t[0]][2])]
        terms = []
        for _ in range(n if lib else 0):
            name, params, _ = lib[int(rng.integers(len(lib)))]
            terms.append({"name": name, **{k: float(rng.uniform(*r)) for k, r in params}})
        out["follower_dynamics"] = terms or None
    return out


def tracking_need(signals, dim: int, dt: float, n_steps: int) -> float:
    """The largest ``|u_0 + f_0 - f_i|`` over the control times ``k dt`` (k = 0 .. n_steps),
    followers and axes, from the realised ``(u_0, f_0, f_1, ..., f_N)``: the input each
    follower applies in steady state (``x_i' = u_i + f_i`` tracking ``x_0' = u_0 + f_0``, in
    either order), so an input limit below it makes exact tracking impossible."""
    t = np.arange(n_steps + 1) * dt
    u0, f0, *fs = (np.asarray(s(t, dim)) for s in signals)
    return float(max(np.abs(u0 + f0 - f).max() for f in fs))


def _limit_draw(factor: tuple, rng: np.random.Generator, base: Scenario, signals: tuple):
    """``saturated``'s limit ``U(lo, hi) *`` :func:`tracking_need`, binding for a design that
    commands more than tracking needs, feasible for one that tracks. The need reads the
    episode's realised signals, which :func:`~lfdo_env.core.system.instantiate` draws
    from ``rng`` after this draw: a copy of ``rng`` realises them as instantiate will, then
    draws the factor. ``rng`` itself draws nothing here, so a seed draws ``train``'s
    scenario, signals and everything after them, plus the limit."""
    twin = copy.deepcopy(rng)
    real = tuple(s.sample(twin, base.dim) for s in signals)
    need = tracking_need(real, base.dim, base.dt, base.n_steps)
    return float(twin.uniform(*factor)) * need


SPARSE_GRAPHS = ("ring", "line", "star")
"""The presets of ``switching``'s graphs (``train``'s without the denser ``random``)."""

FAMILIES: dict[str, Family] = {
    "train": Family("train", description="training distribution"),
    "heldout": Family("heldout", description="the training distribution on unseen seeds"),
    "ood-large": Family("ood-large", n_followers=10, max_leader_links=3,
                        description="10 followers"),
    "ood-fast": Family("ood-fast", speed=3.0, description="disturbances 3x faster"),
    "directed": Family("directed", digraph=0.2, digraph_weights=(0.2, 1.0),
                       description="random digraphs with cycles (complex spectra of H), "
                                   "weights U(0.2, 1), spanning tree from the leader"),
    "switching": Family("switching", switching=3, graphs=SPARSE_GRAPHS, max_leader_links=1,
                        dwell_range=(0.1, 0.5), switching_mode="adversarial",
                        description="adversarial switching among 4 sparse graphs, dwell "
                                    "0.1-0.5 s"),
    "noisy": Family("noisy", noise_snr=(5.0, 20.0),
                    description="train + measurement noise, SNR U(5, 20) on every channel"),
    "delayed": Family("delayed", delay_steps=(2, 8), loss_range=(0.0, 0.5),
                      description="train + communication delay (2-8 steps) and loss (<= 50%)"),
    "uncertain-gain": Family("uncertain-gain", gain_range=(0.3, 1.0),
                             description="train + actuator gains g_i ~ U(0.3, 1.0)"),
    "compound": Family("compound", digraph=0.2, digraph_weights=(0.2, 1.0), switching=3,
                       dwell_range=(0.1, 0.3),
                       switching_mode="adversarial", noise_snr=(5.0, 12.5),
                       delay_steps=(5, 8), loss_range=(0.25, 0.5), gain_range=(0.3, 0.65),
                       description="every axis at once, each in the hardest half of its own "
                                   "family's range"),
    "attack-links": Family("attack-links", attack=("bias", (0.2, 0.5), (0.1, 0.5), (5.0, 20.0)),
                           description="train + a bias U(0.1, 0.5) injected on 20-50% of "
                                       "the links from t U(5, 20) s"),
    "attack-ramp": Family("attack-ramp",
                          attack=("ramp", (0.2, 0.5), (0.002, 0.01), (5.0, 20.0)),
                          description="train + a ramp U(0.002, 0.01) per s injected on "
                                      "20-50% of the links from t U(5, 20) s"),
    "byzantine": Family("byzantine", byzantine=("bias", (0.25, 1.0), (5.0, 20.0)),
                        description="train + one Byzantine follower biasing what it sends "
                                    "by U(0.25, 1) from t U(5, 20) s"),
    "nonlinear": Family("nonlinear", nonlinear=(
        ("pendulum", (("a", (2.0, 8.0)),), (1, 2)),
        ("duffing", (("a", (0.5, 1.5)), ("b", (0.05, 0.2))), (1,)),
        ("duffing", (("a", (0.02, 0.1)), ("b", (1e-5, 1e-4))), (2,)),
        ("drag", (("c", (0.1, 0.5)),), (2,))),
        description="train + a nonlinear term per follower (pendulum, Duffing; drag in "
                    "second order)"),
    "saturated": Family("saturated", input_limit=(1.2, 3.0),
                        description="train + an input limit U(1.2, 3) times the draw's "
                                    "tracking need max |u_0 + f_0 - f_i|"),
}


ALIASES = {"hard": "compound"}
"""Deprecated family names and the family each resolves to (``get_family("hard")`` is
``compound``; shipped models' metadata ``family: train+hard`` still loads). Not listed by
:func:`list_families`."""


def list_families() -> list[str]:
    return sorted(FAMILIES)


DESCRIPTOR_COLUMNS = ("lambda_min_re", "lambda_max_angle", "snr_position", "snr_relative",
                      "snr_leader_input", "snr_min")
"""The keys of :func:`episode_descriptors` (results.csv columns)."""


def episode_descriptors(scenario: Scenario) -> dict:
    """What an episode was, as results columns: over every graph the episode may use
    (``scenario.graphs``: the graph and a switching set), ``lambda_min_re`` the smallest
    real part of an eigenvalue of ``H = L + B`` and ``lambda_max_angle`` the largest
    ``|arg lambda(H)|`` in degrees (0 for undirected graphs, whose H is symmetric); and
    per measurement channel the signal-to-noise ratio ``CHANNEL_SCALE[c] / noise_std[c]``
    (``inf`` without noise), ``snr_min`` the smallest of the three."""
    ev = np.concatenate([np.linalg.eigvals(g.h_matrix) for g in scenario.graphs])
    out = {"lambda_min_re": float(ev.real.min()),
           "lambda_max_angle": float(np.degrees(np.abs(np.angle(ev)).max()))}
    std = scenario.noise_vec
    for c, sd in zip(("position", "relative", "leader_input"), std, strict=True):
        out[f"snr_{c}"] = float(CHANNEL_SCALE[c] / sd) if sd > 0 else float("inf")
    out["snr_min"] = min(out[f"snr_{c}"] for c in ("position", "relative", "leader_input"))
    return out


@dataclass(frozen=True)
class Mixture:
    """An equal-weight mixture of families: every draw first picks a member uniformly (from
    the same RNG), then draws from it. Members must share ``n_followers`` (a batch shares
    N). ``get_family("train+noisy")`` builds one; its name is the joined member names."""

    members: tuple

    def __post_init__(self):
        ns = {f.n_followers for f in self.members}
        if len(ns) != 1:
            raise ConfigError("family: the members of a mixture must share n_followers, got "
                              + ", ".join(f"{f.name}: {f.n_followers}" for f in self.members))

    @property
    def name(self) -> str:
        return "+".join(f.name for f in self.members)

    @property
    def n_followers(self) -> int:
        return self.members[0].n_followers

    @property
    def description(self) -> str:
        return "mixture of " + ", ".join(f.name for f in self.members)

    def sample(self, rng: np.random.Generator, base: Scenario) -> Scenario:
        member = self.members[int(rng.integers(len(self.members)))]
        return member.sample(rng, base)


def get_family(name) -> Family | Mixture:
    """A :class:`Family` by name (a Family or Mixture passes through); ``"a+b+c"`` is the
    :class:`Mixture` of the named families."""
    if isinstance(name, (Family, Mixture)):
        return name
    if isinstance(name, str) and "+" in name:
        parts = name.split("+")
        if len(parts) != len({ALIASES.get(q, q) for q in parts}):
            raise ConfigError(f"family: {name!r} names a family twice")
        return Mixture(tuple(get_family(p) for p in parts))
    if isinstance(name, str) and name in ALIASES:
        return FAMILIES[ALIASES[name]]
    if not isinstance(name, str) or name not in FAMILIES:
        raise ConfigError(unknown_name("family", name, list_families(), "family",
                                       "lfdo_env.list_families()",
                                       " (or a mixture such as 'train+ood-fast')"))
    return FAMILIES[name]
