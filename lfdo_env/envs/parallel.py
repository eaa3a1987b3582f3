"""PettingZoo ``ParallelEnv`` of the leader-follower system and :func:`make_env`."""

from __future__ import annotations

import inspect
import math
import operator
import sys
import threading
import warnings

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from ..core import layout as lo
from ..core.scenario import OVERRIDES, Scenario, get_scenario
from ..core.system import CONTROLLERS, Batch, instantiate
from ..errors import (
    FLOAT32_SAFE,
    ConfigError,
    _short,
    check_array,
    check_int,
    unknown_option,
)
from ..plotting import FrameRenderer, render_history
from ..registry import check_controller, controller_options
from . import features as ft
from .families import FAMILY_FIELDS, get_family
from .options import (  # noqa: F401  (CONTROL_MODES, ENV_OPTIONS: importable from here)
    CONTROL_MODES,
    DEFAULTS,
    ENV_OPTIONS,
    OPTIONS,
    EnvOptions,
)

DEFAULT_RESIDUAL_SCALE = DEFAULTS.residual_scale
"""``residual_scale`` everywhere (``make_env``, ``gym.make``, ``make_vec_env``, ``lfdo-train``
and the shipped models): a residual action in [-1, 1] adds up to 20 to the paper's input."""
_REAL_DTYPES = frozenset(np.dtype(c) for c in np.typecodes["AllInteger"] + np.typecodes["Float"])
"""Action array dtypes read on the fast path (no bool, complex, string or object)."""
_dtype_of = operator.attrgetter("dtype")
_API_PROBE_KEYS = ("options",)
"""Reset-option keys ignored rather than refused: PettingZoo's ``parallel_api_test`` calls
``reset(seed=0, options={"options": 1})`` to check that reset takes options."""
ATTACKER = "attacker_0"
"""The attacker agent's name (``make_env(..., attacker=True)``)."""


MESSAGES = ("u0hat", "f0hat", "v0hat")
"""What a follower sends its neighbours (first order: the first two), in message order."""


def attacker_obs_names(n: int, order: int, dim: int) -> list[str]:
    """Names of the attacker's observation entries, in order (class docstring, "The
    attacker agent"): ``msg_j.u0hat`` ... (follower j's intercepted message, an axis
    suffix ``[a]`` when ``dim > 1``), the indicators ``sends_j``, ``time_fraction`` and
    ``budget_left``."""
    msgs = MESSAGES[:2 if order == 1 else 3]
    names = [f"msg_{j + 1}.{m}" + (f"[{a}]" if dim > 1 else "") for j in range(n)
             for m in msgs for a in range(dim)]
    return names + [f"sends_{j + 1}" for j in range(n)] + ["time_fraction", "budget_left"]


NAMES_WHERE = ("the valid names are lfdo_env.envs.options.ENV_OPTIONS (env options) and "
               "lfdo_env.core.scenario.OVERRIDES (scenario overrides)")
"""Where an unknown keyword's refusal points for every valid name (60 of them: too many to
print on one line)."""


def check_kwargs(kwargs, view: tuple = ()) -> None:
    """Refuse the first keyword of ``kwargs`` that is neither an env option, a scenario
    override nor one of the view's own arguments ``view`` (``("num_envs", "seed")`` for
    the batched views): an UnknownOptionError naming it, the names it may have meant
    first (``n_agents``: ``n_followers``; ``n_envs``: ``num_envs``), then
    :data:`NAMES_WHERE`. Every view checks its keywords before it builds the parallel env,
    so each refusal knows the names of the call the user made."""
    names = (*view, *ENV_OPTIONS, *OVERRIDES)
    bad = sorted(set(kwargs) - set(names))
    if bad:
        raise unknown_option(bad[0], NAMES_WHERE, names)


def refuse_attacker(options: dict, view: str) -> None:
    """A ConfigError for ``attacker=True`` in a view other than the PettingZoo env."""
    if options.get("attacker", False) is not False:
        raise ConfigError(f"attacker: PettingZoo-only (lfdo_env.make_env); {view} has one "
                          "group of identical followers (one action and observation shape), "
                          "and the attacker's spaces, reward and budget differ from theirs")


def injection_energy(inj: np.ndarray, dt: float) -> float:
    """``sum(inj**2) dt``, the energy of one step's injection; where the squares overflow
    float64 (a huge ``attack_scale``), the same sum over ``inj / max|inj|`` times
    ``max|inj|**2``, which is inf only if the energy itself is."""
    with np.errstate(over="ignore"):
        energy = float(np.sum(inj * inj)) * dt
    if math.isinf(energy):
        m = float(np.max(np.abs(inj)))
        u = inj / m
        energy = m * (m * (float(np.sum(u * u)) * dt))
    return energy


def within_budget(inj: np.ndarray, dt: float, left: float) -> tuple[np.ndarray, float]:
    """``(inj, its energy)`` with ``inj`` scaled down, where its energy is beyond ``left``,
    to spend what is left and never more (the attacker's budget, class docstring).

    The factor is closed-form, ``sqrt(left / energy)``; where that quotient is not a
    normal float (the energy overflowed, or a subnormal budget is left) it is taken on
    ``inj / max|inj|`` with both square roots apart, so that a finite budget and scale
    never silence the attacker. What round-off leaves above ``left`` (a few ulps; more
    where the squares are subnormal) comes off in at most 41 shrinks of growing size,
    the last one to zero: the step always ends."""
    energy = injection_energy(inj, dt)
    if energy <= left:
        return inj, energy
    q = left / energy
    if q >= sys.float_info.min:  # the usual case: a finite energy, a normal budget left
        inj = inj * math.sqrt(q)
    elif left > 0.0:
        u = inj / np.max(np.abs(inj))
        inj = u * (math.sqrt(left) / math.sqrt(float(np.sum(u * u)) * dt))
    else:
        inj = inj * 0.0
    energy = injection_energy(inj, dt)
    k = 0
    while energy > left:
        inj = inj * max(1.0 - 1e-12 * 2.0 ** k, 0.0)
        energy = injection_energy(inj, dt)
        k += 1
    return inj, energy


class LeaderFollowerParallelEnv(ParallelEnv):
    """Leader-follower tracking with distributed disturbance observers (Yan & Fang).

    ## Description

    A leader (vertex 0) moves under an unknown input ``u0(t)`` and disturbance ``f0(t)``;
    ``N`` followers, the agents ``"follower_1"`` ... ``"follower_N"``, must track it through
    an undirected communication graph in which only some followers (``b_i > 0``) hear the
    leader. Followers obey (follower-dynamics-first) ``x_i' = u_i + f_i`` or
    (leader-follower-dynamics-second) ``x_i' = v_i, v_i' = u_i + f_i`` with unknown
    disturbances ``f_i(t)``. Each follower runs the paper's observers (u0, f0, f_i, and in
    second order v0 and v_i estimates) and its reference controller (controller-first /
    controller-second); the simulation is the compiled core (:mod:`lfdo_env.core`), this
    class only adapts it.

    ## Action Space

    ``Box(-1, 1, (dim,), float32)`` per follower in ``control="residual"`` mode: the
    applied input is ``u_i = u_ref_i + residual_scale * a_i``, with the reference input
    evaluated at every integration point (a zero action IS the paper's controller:
    rolling zero actions reproduces ``simulate()`` to 1e-12 at every control step).
    ``Box(-u_max, u_max, (dim,), float32)`` in ``control="direct"`` mode: the action is
    ``u_i``, held over the control step; the observers keep running on the applied
    input. Actions outside the box are clipped. With
    :class:`~lfdo_env.envs.policies.ReferencePolicy` (``u_ref_i`` at the start of each
    step, held), direct mode stays close to ``simulate()`` up to the zero-order hold of the
    input: on the paper scenario (100 s,
    dt = 0.05) the max position deviation from ``simulate()`` over every step and
    follower is 0.26 (0.22 over 20 s; first order 0.19, 0.16 over 20 s), against
    positions of order 60 and tracking errors of order 28; ``tests/test_envs.py`` asserts
    < 0.3 over 20 s in both orders.

    ## Observation Space

    ``Box(-inf, inf, (obs_dim,), float32)`` per follower, local information only (see
    :mod:`lfdo_env.envs.features` for the table), every block of D entries times
    ``obs_scale``: own position ``x_i``; ``sum_j a_ij (x_i - x_j)``; ``b_i (x_i - x_0)``;
    ``1[b_i>0] x_0``; ``1[b_i>0] u_0``; the neighbours' disagreements on the shared
    estimates ``sum_j a_ij (hat q_i - hat q_j)`` for ``q = u0, f0`` (and ``v0`` in second
    order); own reference input ``u_ref_i``; own estimates ``hat u0_i, hat f0_i, hat f_i``,
    adaptive gain ``d_i`` (and ``hat v0_i, hat v_i`` in second order); then, unscaled,
    ``1[b_i>0]`` and ``t / duration``. ``obs_dim = 12 dim + 2`` (first order) or
    ``15 dim + 2`` (second order); ``obs_integral=True`` appends ``dim`` more (the leaky
    integral of the measured local tracking error); ``obs_specs=True`` appends five: the scenario's
    noise standard deviations (position, relative, leader input; times ``obs_scale``),
    delay in seconds and packet-loss probability, the datasheet values. The true ``f_i``,
    ``f_0``, ``v_0``, ``v_i`` (velocities are unmeasured in the paper) and non-neighbours
    never enter. ``env.obs_names`` names the entries in order (``"x"``, ``"rel_nbr_x"``,
    ..., ``"u0hat"``, ..., ``"time_fraction"``; ``"x[0]"``, ``"x[1]"``, ... when ``dim > 1``;
    docs/env-card.md). :meth:`state` gives the privileged global state (all positions,
    velocities, true signals, estimates, time), named by ``env.state_names``.

    ## Rewards

    ``reward="log-tracking"`` (v1, the default): ``r_i = -(w_pos l(||x_i - x_0||^2) +
    w_vel l(||v_i - v_0||^2) + w_u l(||g_i u_i + f_i - u_0 - f_0||^2)) dt`` after each step,
    ``l(e) = log(1 + e / 1e-6)``; ``"tracking"``: the same with squared errors (``l`` the
    identity); ``"input"`` (v0): ``r_i = -(w_pos ||x_i - x_0||^2 + w_vel ||v_i - v_0||^2 +
    w_u ||u_i||^2) dt`` (:mod:`lfdo_env.envs.reward`, docs/reward.md). The velocity term
    in second order only; ``u_i`` the applied input at the end of the step, in direct
    mode the held action; ``g_i``, ``f_i``, ``u_0``, ``f_0`` the true actuator gain and
    signals (the reward may use what the observation may not). ``infos[agent]`` holds
    ``reward_pos``, ``reward_vel``, ``reward_u`` (the three contributions), ``diverged``
    and ``t``. ``shared_reward=True`` gives every follower the team mean.

    ## Episode End

    Truncation at the scenario's ``duration`` (``n_steps`` control steps). Termination only
    on divergence, judged by instability rather than size: a non-finite value, a tracking
    error (``x_i - x_0``, and ``v_i - v_0`` in second order) or an estimation error
    (estimate minus the true quantity: ``u0``, ``f0``, ``f_i``, and ``v0``, ``v_i`` in
    second order; the estimates the controller uses; with nonlinear followers ``f_i`` is the
    total disturbance ``f_i + g_i`` the observer estimates) beyond ``divergence_bound`` in
    magnitude, or an observation, reward or state entry beyond 1e30 (so everything fits
    float32). Large but correctly tracked values do not end an episode: the paper's ramp
    disturbances ``f_i = c_i t`` grow past 1e4 after 2e4 s and are estimated with small
    error. ``infos[agent]["diverged"]`` is then True and observations, rewards and
    :meth:`state` are clipped to finite values (never inf/NaN). Stepping after the end
    raises ``ValueError``: call ``reset()``.

    Setting the bound: ``divergence_bound`` (default 1e4, at most 1e15, and
    ``obs_scale * divergence_bound <= 1e30``) should exceed the largest tracking or
    estimation error you consider a working system, initial errors included (an initial
    state already beyond it is reported as ``infos[agent]["diverged"]`` at reset and the
    first step terminates). Lower it to end hopeless episodes early in training, raise
    it for scenarios with large initial offsets or large disturbances.
    :func:`lfdo_env.simulate` uses the same criterion (``Trajectory.diverged``).

    ## Starting State

    The scenario's initial state (every estimate zero). With ``family``, a new scenario is
    drawn at every reset from the env's RNG (``reset(seed=s)`` reseeds it with
    ``np.random.default_rng(s)``; ``s`` a non-negative integer or None); see
    :mod:`lfdo_env.envs.families`. Training seeds are in ``[0, 10**6)``; ``lfdo-eval`` plays
    ``"heldout"`` (and every family) on the seeds of its split, disjoint from them:
    ``families.TEST_SEEDS`` (``--split test``, the default) or ``families.DEV_SEEDS``
    (``--split dev``; ``HELDOUT_SEEDS`` is the old name of ``DEV_SEEDS``, kept as an alias).

    ``reset(options=...)`` supports exactly one option: ``{"scenario": sc}`` with ``sc`` a
    :class:`Scenario` or a registered scenario name plays ``sc`` for this episode instead
    of the family draw (or the base scenario); its random parts are drawn from the env's
    RNG. It must be compatible with the env: same ``order``, number of followers, ``dim``,
    ``dt``, ``substeps``, ``observer_substeps`` and ``integrator`` (graph, gains, signals,
    initial state and duration may differ); otherwise a ConfigError naming
    ``options["scenario"]``. The next reset without it goes back to the default.
    ``options=None`` or ``{}`` is the default behaviour; any other key, or options that
    are not a dict, raise a ConfigError naming ``options`` (one exception: the key
    ``"options"`` is ignored, because PettingZoo's ``parallel_api_test`` probes the
    signature with ``reset(seed=0, options={"options": 1})``).

    ## Arguments

    ``scenario`` (name or :class:`Scenario`), ``control`` (``"residual"`` | ``"direct"``),
    ``family`` (None or a family name), ``residual_scale`` (> 0), ``u_max`` (> 0, direct
    mode bound), ``w_pos``, ``w_vel``, ``w_u`` (>= 0), ``shared_reward``, ``obs_scale``
    (> 0), ``render_mode`` (None, ``"rgb_array"``, ``"human"``), ``divergence_bound``,
    ``controller`` (core controller used as reference, default ``"reference"``),
    ``obs_specs`` (append the scenario's noise levels, delay and loss probability to every
    observation, as datasheets state them; default False), ``reward`` (``"log-tracking"``,
    ``"tracking"``, ``"input"``), ``obs_integral`` (append the leaky integral of the
    measured local tracking error, layout ``lfdo-obs/2``; default False), and any
    scenario override of :func:`lfdo_env.get_scenario` (``order``, ``dim``, ``graph``,
    ``duration``, ...). ``controller`` takes the core's controllers
    (:data:`lfdo_env.CONTROLLERS`) and the classical designs ``"adrc"``, ``"lqr"``
    (:mod:`lfdo_env.classical`: the ``observer-pd`` controller at the design's gains,
    which the scenario overrides given here replace; ``env.controller`` is then
    ``"observer-pd"``) and the tuned entries (``"reference-tuned"``, ``"lqr-tuned"``, ...:
    their core controller at their shipped gains, which the overrides replace too): every
    name :func:`lfdo_env.registry.base_controllers` lists. Any other name of the policy
    registry (a learned or user policy) is a ConfigError that says how to run it
    (``lfdo_env.load_policy(name).make_env(...)``).

    ## The attacker agent

    ``attacker=True`` adds the agent ``"attacker_0"`` (after the followers in
    ``possible_agents``), an adversary on the links that the scenario's
    ``attack_fraction`` selects per episode (it must be > 0; every scenario the env plays
    gets ``attack_mode="external"``; docs/robustness.md, "The attacker agent").

    - Action: ``Box(-1, 1, (n_msg * dim,), float32)``, ``n_msg = 2`` (first order:
      hat u0, hat f0) or 3 (second order: hat u0, hat f0, hat v0); times
      ``attack_scale`` (default 5) it is the vector ``a`` added to every message entry on
      every attacked link. Delivered at the step's end (where the core exchanges
      messages), it is what the receivers use over the next step.
    - Budget: the energy ``sum_k ||a_k||^2 dt`` of an episode never exceeds
      ``attack_budget`` (default 100): an action beyond the remaining budget is scaled
      down to spend exactly what is left (then nothing), for every finite budget and
      scale (:func:`within_budget`).
    - Observation: ``Box(-inf, inf, (N * n_msg * dim + N + 2,), float32)``: per
      follower j, the message j sends that arrives now (its entries times ``obs_scale``)
      if the attacker sits on a link out of j, else zeros; the N indicators of those
      senders; ``t / duration``; the remaining budget over ``attack_budget``
      (``env.attacker_obs_names``: ``msg_j.u0hat``, ..., ``sends_j``, ``time_fraction``,
      ``budget_left``).
    - Reward: the followers' mean tracking cost ``mean_i (w_pos ||x_i - x_0||^2 + w_vel
      ||v_i - v_0||^2) dt``, i.e. minus the mean of their ``reward_pos + reward_vel``
      (no control-effort term). ``infos["attacker_0"]`` holds ``energy`` (spent this
      step), ``budget_left``, ``diverged`` and ``t``.
    - The Gymnasium, SB3 and TorchRL views refuse ``attacker=True`` (a ConfigError): they
      expose one group of identical followers.

    ## Version History

    - ``leader_follower_v1`` (the current version, ``lfdo_env/LeaderFollower-v1``): the
      reward charges log tracking errors and the tracking effort (``reward="log-tracking"``,
      :mod:`lfdo_env.envs.reward`), what the benchmark scores; the error-integral
      observation block (``obs_integral=True``, layout ``lfdo-obs/2``) is new, off by
      default. Dynamics and observations otherwise unchanged.
    - ``leader_follower_v0`` (``lfdo_env/LeaderFollower-v0``, ``reward="input"``): squared
      errors and the applied input ``||u_i||^2``, the reward every model before v1 was
      trained on; still selectable by name (``reward="input"``) and by its module.

    Dynamics, observations and rewards are held bitwise to the digests of
    ``tests/test_axes.py``; a change to any of them gets a new environment version, and a
    change to the observation entries a new layout version
    (:data:`lfdo_env.envs.observation.OBS_LAYOUT_VERSION`), which learned policies check
    before they act.
    """

    metadata = {"name": "lfdo_leader_follower_v1", "render_modes": ["human", "rgb_array"],
                "render_fps": 20, "is_parallelizable": True}

    def __init__(self, scenario=DEFAULTS.scenario, control=DEFAULTS.control, *args, **kwargs):
        # the signature (set below from lfdo_env.envs.options) is the old one: every option
        # positional in ENV_OPTIONS order or by keyword, then the scenario overrides
        if len(args) > len(ENV_OPTIONS) - 2:
            raise TypeError(f"LeaderFollowerParallelEnv takes at most {len(ENV_OPTIONS)} "
                            f"positional options, got {len(args) + 2}")
        for name, value in zip(ENV_OPTIONS[2:], args, strict=False):
            if name in kwargs:
                raise TypeError(f"LeaderFollowerParallelEnv got multiple values for "
                                f"argument {name!r}")
            kwargs[name] = value
        check_kwargs(kwargs)
        given = {k: kwargs.pop(k) for k in list(kwargs) if k in OPTIONS}
        overrides = kwargs
        opts = EnvOptions(scenario=scenario, control=control, **given)
        self.options = opts
        # the version whose reward this env gives (leader_follower_v0: "input")
        version = 0 if opts.reward == "input" else 1
        self.metadata = {**type(self).metadata, "name": f"lfdo_leader_follower_v{version}"}
        """The validated env options (:class:`~lfdo_env.envs.options.EnvOptions`)."""
        self.control = opts.control
        self.residual_scale = opts.residual_scale
        self.u_max = opts.u_max
        self.divergence_bound = opts.divergence_bound
        self.render_mode = opts.render_mode
        scenario, family, controller = opts.scenario, opts.family, opts.controller
        if isinstance(controller, str) and controller not in CONTROLLERS:
            # a classical design (a registry entry with options, e.g. "adrc"): its core
            # controller and gains, under the caller's own overrides; any other name is
            # refused here, saying what a policy's name is
            order = get_scenario(scenario, **overrides).order
            controller, gains = controller_options(controller, order)
            overrides = {**gains, **overrides}
        controller = check_controller(controller)
        self.base_scenario = get_scenario(scenario, **overrides)
        self.family = None if family is None else get_family(family)
        if self.family is not None:
            clash = sorted(set(overrides) & set(FAMILY_FIELDS))
            if clash:
                raise ConfigError(f"{clash[0]}: is drawn by family {self.family.name!r} and "
                                  "cannot be overridden with it")
        self.attacker = opts.attacker
        self.attack_scale, self.attack_budget = opts.attack_scale, opts.attack_budget
        self._rng = np.random.default_rng()
        sc = self._draw_scenario()
        self.n, self.dim, self.order = sc.n, sc.dim, sc.order
        self.alpha = 1.0 if self.control == "residual" else 0.0
        self.batch = Batch([instantiate(sc, self._rng)], controller=controller, alpha=self.alpha)
        self.controller = controller
        self.scenario = sc
        self.feats = ft.Features.from_options(self.batch, opts, sc.duration)
        self.obs_layout = self.feats.obs_layout
        """The name of the observation layout (order, dim, spec entries, version): what a
        policy compares with the layout it was trained on."""
        self.followers = [f"follower_{i + 1}" for i in range(self.n)]
        self.possible_agents = self.followers + ([ATTACKER] if self.attacker else [])
        self.agents = []
        self._index = {a: i for i, a in enumerate(self.followers)}
        od = self.feats.obs_dim
        hi = 1.0 if self.control == "residual" else self.u_max
        self._act_scale = self.residual_scale if self.control == "residual" else 1.0
        self._act_hi = hi
        self.observation_spaces = {a: spaces.Box(-np.inf, np.inf, (od,), np.float32)
                                   for a in self.followers}
        self.action_spaces = {a: spaces.Box(-hi, hi, (self.dim,), np.float32)
                              for a in self.followers}
        self.state_space = spaces.Box(-np.inf, np.inf, (self.feats.state_dim(),), np.float32)
        self.obs_names = self.feats.obs_names
        """The names of a follower's observation entries, in order (``obs[agent][k]`` is
        ``obs_names[k]``; :data:`lfdo_env.envs.observation.OBS_ENTRIES`)."""
        self.state_names = self.feats.state_names
        """The names of :meth:`state`'s entries, in order."""
        self.attacker_obs_names = (tuple(attacker_obs_names(self.n, self.order, self.dim))
                                   if self.attacker else ())
        """The names of ``attacker_0``'s observation entries (empty without the attacker)."""
        if self.attacker:
            self._n_msg = 2 if self.order == 1 else 3
            nm = self._n_msg * self.dim
            self.observation_spaces[ATTACKER] = spaces.Box(-np.inf, np.inf,
                                                           (self.n * nm + self.n + 2,), np.float32)
            self.action_spaces[ATTACKER] = spaces.Box(-1.0, 1.0, (nm,), np.float32)
            self._spent = 0.0
        self._offset = np.zeros((1, self.n, self.dim))
        self._n_steps = sc.n_steps
        self._done = True
        self._history = []
        self._fig = None

    # -- spaces -------------------------------------------------------------------------
    def observation_space(self, agent):
        return self.observation_spaces[agent]

    def action_space(self, agent):
        return self.action_spaces[agent]

    # -- episode ------------------------------------------------------------------------
    def _draw_scenario(self) -> Scenario:
        sc = self.base_scenario if self.family is None else self.family.sample(
            self._rng, self.base_scenario)
        return self._attacked(sc) if self.attacker else sc

    def _attacked(self, sc: Scenario, name: str = "attacker") -> Scenario:
        """``sc`` with the attacker agent on its attacked links (``attack_mode="external"``)."""
        if not sc.attack_fraction > 0:
            raise ConfigError(f"{name}: the attacker needs attacked links: attack_fraction > 0 "
                              f"(the scenario has {sc.attack_fraction}); pass attack_fraction=...")
        return sc if sc.attack_mode == "external" else sc.replace(attack_mode="external")

    RESET_OPTIONS = ("scenario",)
    _COMPATIBLE = ("order", "n", "dim", "dt", "substeps", "observer_substeps", "integrator")

    def _option_scenario(self, options) -> Scenario | None:
        """The scenario of ``reset(options={"scenario": ...})``, checked (None: default)."""
        if options is None:
            return None
        if not isinstance(options, dict):
            raise ConfigError(f"options: expected None or a dict, got {type(options).__name__} "
                              f"{options!r}"[:200])
        bad = [k for k in options if k not in self.RESET_OPTIONS and k not in _API_PROBE_KEYS]
        if bad:
            raise ConfigError(f"options: unknown reset option {bad[0]!r}; the only option is "
                              "'scenario' (a Scenario or a registered scenario name)")
        if "scenario" not in options:
            return None
        name = 'options["scenario"]'
        value = options["scenario"]
        if not isinstance(value, (Scenario, str)):
            raise ConfigError(f"{name}: expected a Scenario or a registered scenario name, "
                              f"got {value!r}"[:200])
        try:
            sc = get_scenario(value)
        except ConfigError as exc:
            raise ConfigError(f"{name}: {exc}") from None
        b = self.batch
        mine = dict(order=b.order, n=b.n, dim=b.dim, dt=b.dt, substeps=b.substeps,
                    observer_substeps=b.observer_substeps, integrator=self.scenario.integrator)
        for key in self._COMPATIBLE:
            if getattr(sc, key) != mine[key]:
                raise ConfigError(f"{name}: {key}={getattr(sc, key)!r} is incompatible with this "
                                  f"env's {key}={mine[key]!r} (order, followers, dim, dt, "
                                  "substeps, observer_substeps and integrator must match)")
        return sc

    def reset(self, seed=None, options=None):
        override = self._option_scenario(options)
        if seed is not None:
            check_int("seed", seed, 0)
            self._rng = np.random.default_rng(seed)
        if override is not None and self.attacker:
            override = self._attacked(override, 'options["scenario"]')
        sc = self._draw_scenario() if override is None else override
        self.scenario = sc
        self.batch.set_instance(0, instantiate(sc, self._rng))
        self.feats.refresh(0)
        self._n_steps = sc.n_steps
        self.agents = self.possible_agents[:]
        self._done = False
        self._history = []
        if self.render_mode is not None:
            self._record()
        self.feats.compute()
        obs = self._observations()
        div = bool(self.feats.div[0])  # an initial state already beyond the bound
        # the keys of step infos, so that frameworks building info specs from reset see them
        infos = {a: {"reward_pos": 0.0, "reward_vel": 0.0, "reward_u": 0.0, "diverged": div,
                     "t": 0.0} for a in self.followers}
        if self.attacker:
            self._spent = 0.0
            self._att_from = (self.batch.atk[0] == lo.ATK_LINK).any(axis=0).astype(float)
            obs[ATTACKER] = self._attacker_obs()
            infos[ATTACKER] = {"energy": 0.0, "budget_left": self.attack_budget,
                               "diverged": div, "t": 0.0}
        return obs, infos

    def _observations(self) -> dict:
        return dict(zip(self.followers, self.feats.obs[0].astype(np.float32), strict=False))

    # -- the attacker agent ---------------------------------------------------------------
    def _attacker_obs(self) -> np.ndarray:
        """The messages the attacker intercepts now (class docstring), time, budget."""
        b, nm = self.batch, self._n_msg
        m = int(b.step_idx[0]) - self.scenario.delay_steps  # the sending step of what arrives
        msgs = np.zeros((self.n, nm, self.dim))
        if m >= 0:
            msgs = b.msg[0, m % b.msg.shape[1], :, :nm] * self._att_from[:, None, None]
        o = np.concatenate([msgs.ravel() * self.feats.obs_scale, self._att_from,
                            [b.step_idx[0] / self._n_steps,
                             (self.attack_budget - self._spent) / self.attack_budget]])
        np.nan_to_num(o, copy=False, nan=0.0, posinf=FLOAT32_SAFE, neginf=-FLOAT32_SAFE)
        return np.clip(o, -FLOAT32_SAFE, FLOAT32_SAFE).astype(np.float32)

    def _split_attacker(self, actions):
        """``(the followers' actions, the attacker's injection (n_msg, dim) and energy)``."""
        if self._done or not isinstance(actions, dict):
            return actions, None  # _parse_actions names the error
        if ATTACKER not in actions:
            raise ValueError(f"actions: missing action for agent {ATTACKER!r} "
                             "(every live agent must act)")
        actions = dict(actions)
        raw = actions.pop(ATTACKER)
        shape = self.action_spaces[ATTACKER].shape
        try:
            a = check_array(f"actions[{ATTACKER!r}]", raw)
        except ConfigError:
            raise ConfigError(f"actions[{ATTACKER!r}]: expected a finite numeric array of shape "
                              f"{shape}, got {_short(raw)}") from None
        if a.shape != shape:
            raise ValueError(f"actions[{ATTACKER!r}]: expected shape {shape} but found {a.shape}")
        inj = np.clip(a, -1.0, 1.0).reshape(self._n_msg, self.dim) * self.attack_scale
        left = max(self.attack_budget - self._spent, 0.0)
        return actions, within_budget(inj, self.batch.dt, left)

    def _parse_actions(self, actions) -> np.ndarray:
        if self._done:
            raise ValueError("actions: the episode has ended (terminated or truncated) or "
                             "was never started; call reset() first")
        if not isinstance(actions, dict):
            raise ValueError(f"actions: expected a dict agent -> action, "
                             f"got {type(actions).__name__}")
        try:
            # fast path: real-valued arrays, or lists/tuples of Python floats and ints;
            # anything else (bools, strings, complex, objects) goes to the slow path, which
            # names it, as do ints beyond float64 (OverflowError)
            vals = [actions[a] for a in self.followers]
            try:  # arrays: one C-level pass over their dtypes
                real = _REAL_DTYPES.issuperset(map(_dtype_of, vals))
            except AttributeError:  # lists, tuples, scalars
                real = all((type(v) is list or type(v) is tuple)
                           and all(type(x) is float or type(x) is int for x in v) for v in vals)
            if not real:
                raise TypeError
            arr = np.array(vals, dtype=np.float64)
            ok = arr.shape == (self.n, self.dim) and len(actions) == self.n
        except (KeyError, ValueError, TypeError, OverflowError):
            ok = False
        if not ok:
            arr = self._diagnose(actions)
        if not np.isfinite(arr).all():
            bad = self.followers[int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])]
            raise ValueError(f"actions[{bad!r}]: every entry must be finite, got {actions[bad]!r}")
        return arr

    def _diagnose(self, actions) -> np.ndarray:
        """Slow path: name what is wrong with ``actions``, or read them (lists, numpy
        scalars, ...) when nothing is."""
        unknown = [a for a in actions if a not in self._index]
        if unknown:
            raise ValueError(f"actions: unknown agent {unknown[0]!r}; agents are {self.agents}")
        missing = [a for a in self.followers if a not in actions]
        if missing:
            raise ValueError(f"actions: missing action for agent {missing[0]!r} "
                             f"(every live agent must act)")
        vals = []
        for a in self.followers:
            try:
                v = check_array(f"actions[{a!r}]", actions[a], finite=False)
            except ConfigError:
                raise ConfigError(f"actions[{a!r}]: expected a numeric array of shape "
                                  f"({self.dim},) of real float64 numbers (no bools, strings "
                                  f"or complex), got {_short(actions[a])}") from None
            if v.shape != (self.dim,):
                raise ValueError(f"actions[{a!r}]: expected shape ({self.dim},) "
                                 f"but found {v.shape}")
            vals.append(v)
        return np.array(vals, dtype=np.float64)

    def step(self, actions):
        att = None
        if self.attacker:
            actions, att = self._split_attacker(actions)
        arr = self._parse_actions(actions)
        np.clip(arr, -self._act_hi, self._act_hi, out=arr)
        if self._act_scale != 1.0:
            arr *= self._act_scale
        self._offset[0] = arr
        if att is not None:
            self.batch.inj[0, :self._n_msg] = att[0]
            self._spent += att[1]
        self.batch.step(self._offset)
        f = self.feats
        f.compute()
        div = bool(f.div[0])
        obs = self._observations()
        agents = self.followers
        end = int(self.batch.step_idx[0]) >= self._n_steps
        t = float(self.batch.step_idx[0] * self.batch.dt)
        rewards = dict(zip(agents, f.rew[0].tolist(), strict=False))
        terminations = dict.fromkeys(agents, div)
        truncations = dict.fromkeys(agents, end and not div)
        rp, rv, ru = f.terms[0].tolist()
        infos = {a: {"reward_pos": rp[i], "reward_vel": rv[i], "reward_u": ru[i],
                     "diverged": div, "t": t} for i, a in enumerate(agents)}
        if att is not None:
            obs[ATTACKER] = self._attacker_obs()
            rewards[ATTACKER] = -float(np.mean(f.terms[0, 0] + f.terms[0, 1]))
            terminations[ATTACKER] = div
            truncations[ATTACKER] = end and not div
            infos[ATTACKER] = {"energy": att[1], "budget_left": self.attack_budget - self._spent,
                               "diverged": div, "t": t}
        if self.render_mode is not None:
            self._record()
        if div or end:
            self._done = True
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """Global privileged state (float32), see :meth:`Features.state`; always finite
        (after a divergence, entries are clipped to +-1e30 and NaN reads 0)."""
        st = self.feats.state()[0]
        np.nan_to_num(st, copy=False, nan=0.0, posinf=FLOAT32_SAFE, neginf=-FLOAT32_SAFE)
        np.clip(st, -FLOAT32_SAFE, FLOAT32_SAFE, out=st)
        return st.astype(np.float32)

    # -- rendering ----------------------------------------------------------------------
    def _record(self):
        b = self.batch
        self._history.append((float(b.t[0]), b.block("x0")[0].copy(), b.block("x")[0].copy()))

    def render(self):
        if self.render_mode is None:
            warnings.warn("render: called without render_mode; pass render_mode='rgb_array' "
                          "or 'human' to make_env", stacklevel=1)
            return None
        if self.render_mode == "rgb_array":
            return draw(self, None)
        import matplotlib.pyplot as plt

        if self._fig is None or not plt.fignum_exists(self._fig.number):
            self._fig = plt.figure(figsize=(6, 4))
        draw(self, self._fig)
        plt.pause(1e-3)
        return None

    def close(self):
        if self._fig is not None:
            import matplotlib.pyplot as plt

            plt.close(self._fig)
            self._fig = None

    def __getstate__(self):
        d = self.__dict__.copy()
        d["_fig"] = None
        return d


def _signature() -> inspect.Signature:
    """The constructor's signature from :data:`~lfdo_env.envs.options.OPTIONS`: every
    option with its default (positional or keyword), then ``**overrides``."""
    P = inspect.Parameter
    params = [P("self", P.POSITIONAL_OR_KEYWORD)]
    params += [P(o.name, P.POSITIONAL_OR_KEYWORD, default=o.default, annotation=o.type)
               for o in OPTIONS.values()]
    return inspect.Signature(params + [P("overrides", P.VAR_KEYWORD)])


LeaderFollowerParallelEnv.__init__.__signature__ = _signature()


_RENDERERS = threading.local()  # one raster per thread (envs stepped in threads share none)


def frame_renderer():
    """This thread's :class:`~lfdo_env.plotting.FrameRenderer` (480 x 320, made once)."""
    r = getattr(_RENDERERS, "r", None)
    if r is None:
        r = _RENDERERS.r = FrameRenderer()
    return r


def draw(env, fig=None):
    """Draw ``env``'s episode so far: dim 1, positions against time with the leader; dim >= 2,
    the plane (first two axes) with trails, graph edges and leader links. With ``fig`` None
    returns an RGB array (320, 480, 3) uint8 drawn by the NumPy raster of
    :class:`~lfdo_env.plotting.FrameRenderer` (about 1 ms a frame; matplotlib only for the
    labels' font); with a matplotlib ``fig`` (``render_mode="human"``) draws into it."""
    hist = env._history
    if not hist:
        hist = [(float(env.batch.t[0]), env.batch.block("x0")[0].copy(),
                 env.batch.block("x")[0].copy())]
    if fig is None:
        return render_history(hist, env.scenario, env.dim, frame_renderer())
    fig.clear()
    ax = fig.add_subplot(111)
    t = np.array([h[0] for h in hist])
    x0 = np.array([h[1] for h in hist])
    x = np.array([h[2] for h in hist])
    n = x.shape[1]
    colors = [f"C{i % 10}" for i in range(n)]
    if env.dim == 1:
        ax.plot(t, x0[:, 0], "k-", lw=2, label="leader")
        for i in range(n):
            ax.plot(t, x[:, i, 0], color=colors[i], lw=1, label=f"follower {i + 1}")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("position")
        ax.legend(fontsize=6, loc="upper right")
    else:
        g = env.scenario.graph_obj
        cur, cur0 = x[-1], x0[-1]
        for i, j in g.edges():
            ax.plot([cur[i, 0], cur[j, 0]], [cur[i, 1], cur[j, 1]], color="0.6", lw=0.8)
        for i in np.flatnonzero(g.leader_links > 0):
            ax.plot([cur[i, 0], cur0[0]], [cur[i, 1], cur0[1]], "k--", lw=0.8)
        ax.plot(x0[:, 0], x0[:, 1], "k-", lw=1, alpha=0.5)
        for i in range(n):
            ax.plot(x[:, i, 0], x[:, i, 1], color=colors[i], lw=0.6, alpha=0.5)
            ax.scatter(cur[i, 0], cur[i, 1], color=colors[i], s=25, zorder=3)
        ax.scatter(cur0[0], cur0[1], color="k", marker="*", s=120, zorder=4, label="leader")
        ax.set_xlabel("x[0]")
        ax.set_ylabel("x[1]")
        ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{env.scenario.name}  t = {t[-1]:.2f} s", fontsize=9)
    fig.canvas.draw_idle()
    return None


def make_env(scenario=DEFAULTS.scenario, control: str = DEFAULTS.control,
             **kwargs) -> LeaderFollowerParallelEnv:
    """The leader-follower PettingZoo ``ParallelEnv``; see :class:`LeaderFollowerParallelEnv`.

    >>> env = make_env("paper", control="residual", duration=2.0)
    >>> obs, infos = env.reset(seed=0)
    """
    return LeaderFollowerParallelEnv(scenario=scenario, control=control, **kwargs)
