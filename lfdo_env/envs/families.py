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
               from training: by convention, training seeds are in ``[0, 10**6)``, the
               development split in ``DEV_SEEDS`` (``10**6 + k``, alias
               ``HELDOUT_SEEDS``) and the sealed test split in ``TEST_SEEDS``
               (``7 * 10**6 + k``).
``ood-large``  as ``train`` with N = 10 followers (1 to 3 leader links).
``ood-fast``   as ``train`` with the smooth disturbances' rates and frequencies 3x larger
               (same amplitudes, three times faster).
``directed``   as ``train``, then every graph made directed (``directed=True``) by
               :func:`~lfdo_env.core.graph.orient`: a breadth-first spanning forest from
               the leader-linked followers is oriented away from them (the leader keeps
               reaching everyone) and every other edge keeps one direction, drawn at
               random. Outside the paper's theory.
``switching``  as ``train``, plus 3 more graphs, each drawn like ``train``'s (preset and
               its own 1 or 2 leader links); ``switching_mode="random"``: every dwell a
               graph drawn uniformly from the 4; dwell U(1, 5) s rounded to whole control
               steps. Every graph lets the leader reach everyone (judged per graph).
``noisy``      as ``train`` plus Gaussian measurement noise on every channel (position,
               relative position, leader input), one std per episode, U(4, 10).
``delayed``    as ``train`` plus a communication delay of U{2, ..., 8} control steps
               and a packet loss probability U(0, 0.5) per message.
``uncertain-gain``  as ``train`` plus actuator gains g_i ~ U(0.5, 1.0), per follower.
``hard``       every axis at once, each milder than in its own family: ``directed`` and
               ``switching`` graphs, noise std U(2, 6), delay U{1, ..., 4} steps with loss
               U(0, 0.3), gains U(0.6, 1.0).
=============  ======================================================================

The robustness families (``noisy``, ``delayed``, ``uncertain-gain``) draw their axis after
everything ``train`` draws, so for one seed they are ``train``'s scenario plus the axis;
an axis that is off draws nothing (``train``, ``heldout`` and the OOD families draw exactly
what they drew before the axes existed). Ranges (chosen so that the paper's controller
stays stable but clearly degrades; margins measured in docs/model.md, "Robustness axes",
by ``python examples/robustness_axes.py margins families``).

``"a+b"`` names the equal-weight :class:`Mixture` of families ``a`` and ``b`` (each draw
picks a member uniformly, then draws from it), e.g. ``make_env(family="train+ood-fast")``.

A family's extra draws (orientation, switching graphs, dwell) come after all of
``train``'s, from the same RNG: with a seed, ``directed`` and ``switching`` share
``train``'s signals, initial states and first graph, and ``train`` consumes exactly what it
did before these axes existed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import signals as sg
from ..core.graph import orient, preset_adjacency
from ..core.scenario import Scenario
from ..errors import ConfigError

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
disjoint from ``HELDOUT_SEEDS``, so choosing hyper-parameters never sees evaluation seeds."""

SPLITS = {"dev": DEV_SEEDS, "test": TEST_SEEDS}
"""The evaluation splits, by name (``lfdo-eval --split``); the ``train`` family's ``dev``
split is :data:`VALIDATION_SEEDS` (:func:`split_seeds`)."""


def split_seeds(split: str, family: str = "heldout") -> range:
    """The evaluation seeds of ``family`` on ``split``: :data:`SPLITS`, except the
    ``train`` family's dev split, :data:`VALIDATION_SEEDS` (model selection)."""
    if split not in SPLITS:
        raise ConfigError(f"split: unknown split {split!r}; expected one of {sorted(SPLITS)}")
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
    delay_steps: tuple | None = None  # delay / dt, integers U{lo, ..., hi}
    loss_range: tuple | None = None  # packet_loss U(lo, hi)
    gain_range: tuple | None = None  # input_gain g_i U(lo, hi), per follower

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
            axes.update(switching_dwell=steps * base.dt, switching_mode="random",
                        switching=[{"graph": a, "leader_links": b} for a, b in extra])
        if self.directed:
            adj = orient(adj, links, rng)
            if self.switching:
                axes["switching"] = [{"graph": orient(g["graph"], g["leader_links"], rng),
                                      "leader_links": g["leader_links"]}
                                     for g in axes["switching"]]
            axes["directed"] = True
        if self.noise_range is not None:
            axes["noise_std"] = float(rng.uniform(*self.noise_range))
        if self.delay_steps is not None:
            lo, hi = self.delay_steps
            axes["delay"] = int(rng.integers(lo, hi + 1)) * base.dt
        if self.loss_range is not None:
            axes["packet_loss"] = float(rng.uniform(*self.loss_range))
        if self.gain_range is not None:
            axes["input_gain"] = rng.uniform(*self.gain_range, size=n)
        return base.replace(
            name=f"{base.name}/{self.name}", graph=adj, n_followers=None, leader_links=links,
            leader_input=leader_input, leader_disturbance=leader_disturbance,
            follower_disturbances=follower, x_init=x_init, v_init=v_init, **axes)


FAMILIES: dict[str, Family] = {
    "train": Family("train", description="training distribution"),
    "heldout": Family("heldout", description="the training distribution on unseen seeds"),
    "ood-large": Family("ood-large", n_followers=10, max_leader_links=3,
                        description="10 followers"),
    "ood-fast": Family("ood-fast", speed=3.0, description="disturbances 3x faster"),
    "directed": Family("directed", directed=True,
                       description="train's graphs, directed (spanning tree from the leader)"),
    "switching": Family("switching", switching=3,
                        description="random switching among 4 train graphs, dwell 1-5 s"),
    "noisy": Family("noisy", noise_range=(4.0, 10.0),
                    description="train + measurement noise (std U(4, 10), every channel)"),
    "delayed": Family("delayed", delay_steps=(2, 8), loss_range=(0.0, 0.5),
                      description="train + communication delay (2-8 steps) and loss (<= 50%)"),
    "uncertain-gain": Family("uncertain-gain", gain_range=(0.5, 1.0),
                             description="train + actuator gains g_i ~ U(0.5, 1.0)"),
    "hard": Family("hard", directed=True, switching=3, noise_range=(2.0, 6.0),
                   delay_steps=(1, 4), loss_range=(0.0, 0.3), gain_range=(0.6, 1.0),
                   description="every axis at once, each milder than its own family"),
}


def list_families() -> list[str]:
    return sorted(FAMILIES)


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
        if len(parts) != len(set(parts)):
            raise ConfigError(f"family: {name!r} names a family twice")
        return Mixture(tuple(get_family(p) for p in parts))
    if not isinstance(name, str) or name not in FAMILIES:
        raise ConfigError(f"family: unknown family {name!r}; expected one of {list_families()} "
                          "or a mixture such as 'train+ood-fast'")
    return FAMILIES[name]
