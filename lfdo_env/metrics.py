"""Per-episode metrics: the table of every metric (:data:`METRICS`), the functions that
compute them, and one ``results.csv`` row from a recorded episode.

:data:`METRICS` is the one place a metric is declared: its name (the ``results.csv``
column), how it is computed, its unit and direction, and where it is reported
(``summary.json``, its paired comparisons, the Pareto front, the classical tuner's
score). lfdo-eval's columns, its statistics, the Pareto rows and the tuner's scores are
all read off it (``CONTRIBUTING.md``, "Adding a metric").

:func:`episode_metrics` is the code lfdo-eval computes its rows with (exported as
``lfdo_env.episode_metrics``). Its input is the episode as a
:class:`~lfdo_env.core.simulate.Trajectory`: what :func:`lfdo_env.simulate` returns, or
what an :class:`EpisodeRecorder` records from a PettingZoo env of :func:`lfdo_env.make_env`
while a user's own loop steps it::

    import lfdo_env
    from lfdo_env.metrics import EpisodeRecorder

    env = EpisodeRecorder(lfdo_env.make_env("paper"))  # the env, recording every step
    obs, _ = env.reset(seed=None)
    while env.agents:
        obs, _, term, _, _ = env.step(my_policy(obs))
    row = lfdo_env.episode_metrics(env, policy="mine", scenario="paper", seed=0)

Nothing here imports torch or stable-baselines3, nor ``lfdo_env.baselines``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .core import kernel as kn
from .core.simulate import Trajectory
from .core.theory import first_order_bound
from .envs.families import DESCRIPTOR_COLUMNS, episode_descriptors
from .errors import did_you_mean

TAIL = 0.8
"""``final_rms_error`` is over the last ``1 - TAIL`` (20%) of the horizon."""


TRANSIENT = 0.1
"""``peak_u_transient`` is over the first 10% of the horizon (the initial transient, before
the end-of-horizon ramps set ``peak_u``)."""


def rms_error(err) -> float:
    """RMS tracking error of one episode: ``err`` (T, N) holds ``||x_i - x_0||`` per step
    and follower; the root of its mean square over both (``results.csv``'s ``rms_error``)."""
    return float(np.sqrt(np.mean(np.asarray(err) ** 2)))


def effort(u2, dt: float) -> float:
    """Control effort ``mean_i int |u_i|^2 dt`` of one episode (trapezoid rule): ``u2``
    (T, N) holds ``|u_i|^2`` per step and follower (``results.csv``'s ``effort``)."""
    u2 = np.asarray(u2)
    return float(((u2[:-1] + u2[1:]) * (dt / 2)).sum(axis=0).mean())


def tracking_effort(tr) -> float:
    """The input that tracking takes, ``mean_i int |g_i u_i + f_i - u_0 - f_0|^2 dt``
    (trapezoid rule over the recorded steps): the relative drive of follower i against the
    leader, in second order the relative acceleration of
    (leader-follower-dynamics-second) ``v_i' - v_0'``, in first order the relative
    velocity of (follower-dynamics-first) ``x_i' - x_0'``. Unlike ``effort`` (``mean_i int
    |u_i|^2``, mostly the cancellation of ``f_i``), it is zero when every follower already
    moves as the leader does. ``g_i`` is the actuator gain (1 but for the uncertain-gain
    axis); ``u``, ``u0``, ``f0`` are the true signals of the trajectory and ``f_i`` its
    total disturbance (:attr:`~lfdo_env.core.simulate.Trajectory.f_total`: with nonlinear
    followers their nonlinear term too, whose cancellation is not tracking either)."""
    g = np.asarray(tr.scenario.input_gain_vec, float).reshape(1, -1, 1)
    rel = g * tr.u + tr.f_total - (tr.u0 + tr.f0)[:, None]
    return effort((rel ** 2).sum(axis=2), tr.scenario.dt)


def u_total_variation(u) -> float:
    """Chattering: ``mean_i sum_t |u_i(t+1) - u_i(t)|`` over the recorded steps (``u`` (T, N,
    D); the norm over axes), what an actuator pays for a sign-based observer."""
    u = np.asarray(u)
    return float(np.linalg.norm(np.diff(u, axis=0), axis=2).sum(axis=0).mean()) if len(u) > 1 \
        else 0.0


def window(tr, k0: int, n_steps: int):
    """The part of trajectory ``tr`` from control step ``k0`` for ``n_steps`` steps (fewer
    where it ended, diverged), as a Trajectory whose scenario has that many steps (its
    duration ``n_steps * dt``): :func:`episode_metrics` of it is the metrics of that
    window (``[T, 2T]`` of a doubled horizon)."""
    sl = slice(k0, k0 + n_steps + 1)
    cut = {f: (getattr(tr, f)[sl] if getattr(tr, f) is not None else None)
           for f in ("t", "x0", "x", "v0", "v", "u", "u0", "f0", "f")}
    sc = tr.scenario
    if sc.n_steps != n_steps:
        sc = sc.replace(duration=n_steps * sc.dt)
    return dataclasses.replace(tr, **cut, estimates={k: v[sl] for k, v in tr.estimates.items()},
                               scenario=sc)


class EpisodeRecorder:
    """A PettingZoo env of :func:`lfdo_env.make_env` (one environment, ``env.batch`` of
    one slot) that records its episode for :func:`episode_metrics`.

    Use it in place of the env: ``reset`` and ``step`` are the env's (same arguments,
    same return values) and record the state and the controller outputs after each;
    every other attribute (``agents``, ``possible_agents``, ``scenario``, ...) is the
    env's. An episode is *diverged* when a step terminates any agent (the env's
    divergence check); the recording then ends there. :meth:`trajectory` returns the
    recorded episode. For an env stepped without the recorder, call :meth:`start` right
    after ``env.reset`` and :meth:`record` (with the step's terminations) after each
    ``env.step``.
    """

    def __init__(self, env):
        self.env = env
        self.diverged = False
        self._k = -1  # the last recorded step; -1: nothing recorded yet

    def __getattr__(self, name):
        if name == "env":  # not set yet (e.g. while unpickling)
            raise AttributeError(name)
        return getattr(self.env, name)

    def reset(self, *args, **kwargs):
        out = self.env.reset(*args, **kwargs)
        self.start()
        return out

    def step(self, actions):
        out = self.env.step(actions)
        self.record(out[2])
        return out

    def start(self) -> None:
        """Start a recording at the env's current (just reset) state."""
        b = self.env.batch
        T = self.env.scenario.n_steps + 1
        self._ys = np.zeros((T, b.y.shape[1]))  # the packed state and the outputs of
        self._outs = np.zeros((T,) + b.out.shape[1:])  # every step, slot 0
        self._k = -1
        self.diverged = False
        self._snap()

    def record(self, terminations=None) -> None:
        """Record the state after one ``env.step``; ``terminations``: that step's dict."""
        if self._k < 0:
            raise RuntimeError("EpisodeRecorder: call start() (or reset()) first")
        self._snap()
        if terminations and any(terminations.values()):
            self.diverged = True

    def _snap(self) -> None:
        self._k += 1
        b = self.env.batch
        self._ys[self._k] = b.y[0]
        self._outs[self._k] = b.out[0]

    def trajectory(self):
        """The recorded episode as a :class:`~lfdo_env.core.simulate.Trajectory` (times
        ``k * dt``; ``u0``, ``f0``, ``f`` the true signals at those times; ``estimates``
        follower i's own estimates)."""
        if self._k < 0:
            raise RuntimeError("EpisodeRecorder: nothing recorded (call reset() first)")
        b, sc = self.env.batch, self.env.scenario
        k1 = self._k + 1
        ys, outs = self._ys[:k1], self._outs[:k1]

        def block(name):
            v = ys[:, b.slices[name]]
            return v if name in ("x0", "v0") else v.reshape(k1, b.n, b.dim)

        t = np.arange(k1) * sc.dt
        sv = b.signal_values(0, t)  # (T, N + 2, D): true u0, f0, f_i
        rows = {"u0": kn.OUT_U0, "f0": kn.OUT_F0, "f": kn.OUT_F, "gain": kn.OUT_GAIN}
        second = b.order == 2
        if second:
            rows.update(v0=kn.OUT_V0, v=kn.OUT_V)
        return Trajectory(
            t=t, x0=block("x0"), x=block("x"), v0=block("v0") if second else None,
            v=block("v") if second else None, u=outs[:, kn.OUT_U], u0=sv[:, 0], f0=sv[:, 1],
            f=sv[:, 2:], estimates={k: outs[:, r] for k, r in rows.items()}, scenario=sc,
            controller=b.controller, graph=b.instances[0].graph, diverged=self.diverged,
            t_diverged=float(t[-1]) if self.diverged else None)


def as_trajectory(episode):
    """``episode`` as a Trajectory: a Trajectory itself, or an :class:`EpisodeRecorder`'s."""
    if isinstance(episode, Trajectory):
        return episode
    if isinstance(episode, EpisodeRecorder):
        return episode.trajectory()
    raise TypeError(f"episode: expected a Trajectory (lfdo_env.simulate) or an EpisodeRecorder "
                    f"wrapping the env that ran the episode, got {type(episode).__name__}; "
                    "an env keeps no history: step it through EpisodeRecorder(env)")


def error_curve(tr) -> np.ndarray:
    """RMS over followers of ``||x_i - x_0||``, per recorded time (``curves/*.npy``)."""
    err = np.linalg.norm(tr.x - tr.x0[:, None], axis=2)
    return np.sqrt(np.mean(err ** 2, axis=1))


def _rms_t(a: np.ndarray) -> np.ndarray:
    """(T, N, D) -> (T,): RMS over followers and axes, per time."""
    return np.sqrt(np.mean(a.reshape(len(a), -1) ** 2, axis=1))


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a ** 2)))


class Episode:
    """One trajectory as the metrics of :data:`METRICS` read it: the trajectory ``tr``
    and the arrays several metrics share (``err = ||x_i - x_0||`` and ``u2 = |u_i|^2``,
    (T, N); computed once, on first use), the horizon ``T`` (steps + 1) and the tail of
    the last 20% (``tail``, ``reached``: whether a diverged episode got there)."""

    def __init__(self, tr):
        self.tr = tr
        sc = tr.scenario
        self.dt, self.second = sc.dt, sc.order == 2
        self.T = sc.n_steps + 1
        self.tail = slice(int(TAIL * (self.T - 1)), len(tr.x))  # the last 20% of the horizon
        self.reached = len(tr.x) > int(TAIL * (self.T - 1))  # a diverged one may stop before

    @cached_property
    def err(self) -> np.ndarray:
        return np.linalg.norm(self.tr.x - self.tr.x0[:, None], axis=2)

    @cached_property
    def u2(self) -> np.ndarray:
        return (self.tr.u ** 2).sum(axis=2)

    def estimation_error(self, name: str):
        """RMS over time of the per-time RMS (over followers and axes) of follower i's
        estimate of ``name`` minus the truth ("" for ``v0``, ``v`` in first order; for
        ``f`` the total disturbance ``f_i + g_i`` its observer estimates)."""
        tr = self.tr
        if name in ("v0", "v") and not self.second:
            return ""
        truth = tr.f_total if name == "f" else getattr(tr, name)  # f_i's observer: f_i + g_i
        return _rms(_rms_t(tr.estimates[name] - (truth[:, None] if name in ("u0", "f0", "v0")
                                                  else truth)))


@dataclass(frozen=True)
class Metric:
    """One per-episode metric: a column of ``results.csv`` and where else it is reported.

    ``compute`` takes an :class:`Episode` and returns a float ("" where the metric does
    not apply, e.g. velocities in first order; NaN where it is undefined). ``summary``:
    ``summary.json`` gives its statistics (``lfdo_env.baselines.evaluation.stats.METRICS``);
    ``brief``: there only ``mean``, ``std``, ``iqm`` and the IQM's interval;
    ``paired``: ``summary["paired"]`` compares policies on it; ``pareto``: a column of
    ``pareto.csv``; ``tuner``: the classical tuner's score key for it (its name in
    ``classical-tuned.json`` and the trials' records; None: the tuner does not score it)."""
    name: str
    compute: Callable[[Episode], float | str]
    unit: str
    doc: str
    better: str = "lower"
    summary: bool = True
    brief: bool = False
    paired: bool = False
    pareto: bool = False
    tuner: str | None = None


def _final_rms_error(e: Episode) -> float:
    return _rms(e.err[e.tail]) if e.reached else float("nan")


def _vel_rms_error(e: Episode):
    tr = e.tr
    return _rms(np.linalg.norm(tr.v - tr.v0[:, None], axis=2)) if e.second else ""


def _peak_u_transient(e: Episode) -> float:
    return float(np.sqrt(e.u2[:int(TRANSIENT * (e.T - 1)) + 1].max()))


METRICS = (
    Metric("rms_error", lambda e: rms_error(e.err), "x",
           "RMS over followers and recorded steps of ||x_i - x_0|| (rms_error())",
           paired=True, pareto=True, tuner="rms"),
    Metric("max_error", lambda e: float(e.err.max()), "x", "max of ||x_i - x_0||"),
    Metric("final_rms_error", _final_rms_error, "x",
           "RMS of ||x_i - x_0|| over the last 20% of the horizon (TAIL; NaN when a "
           "diverged episode stopped before it)", paired=True),
    Metric("vel_rms_error", _vel_rms_error, "v",
           "RMS of ||v_i - v_0|| (second order)", brief=True),
    Metric("effort", lambda e: effort(e.u2, e.dt), "u^2 s",
           "mean_i int |u_i|^2 dt (effort())", paired=True, pareto=True,
           tuner="total_effort"),
    Metric("tracking_effort", lambda e: tracking_effort(e.tr), "u^2 s",
           "mean_i int |g_i u_i + f_i - u_0 - f_0|^2 dt (tracking_effort())",
           paired=True, pareto=True, tuner="tracking_effort"),
    Metric("peak_u", lambda e: float(np.sqrt(e.u2.max())), "u", "max_i,t |u_i(t)|",
           paired=True, pareto=True, tuner="peak_u"),
    Metric("peak_u_transient", _peak_u_transient, "u",
           "max |u_i(t)| over the first 10% of the horizon (TRANSIENT)",
           paired=True, pareto=True, tuner="peak_u_transient"),
    Metric("u_total_variation", lambda e: u_total_variation(e.tr.u), "u",
           "mean_i sum_t |u_i(t+1) - u_i(t)| (u_total_variation())", paired=True),
    Metric("u0_est_error", lambda e: e.estimation_error("u0"), "u",
           "RMS error of the followers' estimates of the leader input u_0", brief=True),
    Metric("f0_est_error", lambda e: e.estimation_error("f0"), "u",
           "RMS error of the estimates of the leader disturbance f_0", brief=True),
    Metric("f_est_error", lambda e: e.estimation_error("f"), "u",
           "RMS error of each follower's estimate of its own disturbance f_i (f_i + g_i "
           "with a nonlinear term)", brief=True),
    Metric("v0_est_error", lambda e: e.estimation_error("v0"), "v",
           "RMS error of the estimates of the leader velocity v_0 (second order)",
           summary=False),
    Metric("v_est_error", lambda e: e.estimation_error("v"), "v",
           "RMS error of the velocity estimates v_i (second order)", summary=False),
)
"""Every per-episode metric, in ``results.csv``'s column order (lower is better for all;
units: ``x`` position, ``v`` velocity, ``u`` input of the leader-follower model)."""
METRIC_COLUMNS = tuple(m.name for m in METRICS)
"""The metric columns of ``results.csv``, in order."""
KEY_COLUMNS = ("policy", "scenario", "split", "horizon", "window", "seed", "train_seed", "order",
               "n_followers")
"""What a ``results.csv`` row is of (before its metrics)."""
COLUMNS = (KEY_COLUMNS + METRIC_COLUMNS + ("bound", "bound_held", "diverged", "status")
           + DESCRIPTOR_COLUMNS)  # what the episode was: lambda(H), SNR
"""The columns of ``results.csv``, in order: the key, the metrics, Theorem 1's bound,
divergence and status, the episode's descriptors."""


def get_metric(name: str) -> Metric:
    """The :data:`METRICS` entry of ``name``."""
    for m in METRICS:
        if m.name == name:
            return m
    raise KeyError(f"metric: unknown {name!r}{did_you_mean(name, METRIC_COLUMNS)}; expected one "
                   f"of {list(METRIC_COLUMNS)}")


def metric_values(episode, metrics=METRICS) -> dict:
    """``{name: value}`` of ``metrics`` (entries of :data:`METRICS` or their names) of one
    episode (a Trajectory or an :class:`EpisodeRecorder`), as :func:`episode_metrics`
    computes them; only those are computed."""
    e = Episode(as_trajectory(episode))
    ms = [get_metric(m) if isinstance(m, str) else m for m in metrics]
    return {m.name: m.compute(e) for m in ms}


def _bound(tr, err: np.ndarray, tail: slice) -> dict:
    """Theorem 1's bound on ``||e||`` (first order) and whether the tail stayed below it;
    empty where the scenario has no finite bound."""
    try:
        bound = first_order_bound(tr.scenario)
    except ValueError:  # no finite rate bound (e.g. a step or a callable): no bound
        return {}
    total = np.sqrt((err[tail] ** 2).sum(axis=1))  # ||e(t)|| stacked over followers
    return {"bound": float(bound), "bound_held": bool(total.max() <= bound)}


def episode_metrics(episode, *, policy: str = "", scenario: str = "", seed="",
                    train_seed=None, split: str = "") -> dict:
    """One ``results.csv`` row (every column of :data:`COLUMNS`, in order) of one episode.

    ``episode``: a :class:`~lfdo_env.core.simulate.Trajectory` recorded at every control
    step from ``t = 0`` (``lfdo_env.simulate(...)``, or ``EpisodeRecorder.trajectory()``)
    or an :class:`EpisodeRecorder` that stepped the episode. Of it this reads ``x0``,
    ``x``, ``v0``, ``v``, ``u``, the true ``u0``, ``f0``, ``f``, ``estimates`` and
    ``diverged``, and ``scenario`` (``order``, ``dt``, ``n_steps``: the horizon, for the
    last 20% of ``final_rms_error`` and Theorem 1's bound). ``policy``, ``scenario``,
    ``seed``, ``train_seed`` (None: "") and ``split`` fill the key columns, as lfdo-eval
    writes them (``seed``: the episode's index among the split's seeds of the family, 0 for
    a fixed scenario; ``horizon`` 1 and ``window`` ``0-T``: the episode is the window).

    The metrics are those of :data:`METRICS` (``err = ||x_i - x_0||`` per step and
    follower): ``rms_error`` (:func:`rms_error`), ``max_error``, ``final_rms_error`` (RMS
    over the last 20% of the horizon; NaN when a diverged episode stopped before it),
    ``vel_rms_error`` (the same of ``||v_i - v_0||``, second order), ``effort``
    (:func:`effort`), ``tracking_effort`` (:func:`tracking_effort`), ``peak_u`` (``max
    |u_i(t)|``), ``peak_u_transient`` (the same over the first 10% of the horizon),
    ``u_total_variation`` (:func:`u_total_variation`), the estimation errors; then
    ``bound`` / ``bound_held`` (first order with a finite bound), ``diverged`` and
    ``status`` (``ok`` or ``diverged``). Floats are full precision; results.csv writes
    them with 6 significant digits.
    """
    tr = as_trajectory(episode)
    e = Episode(tr)
    sc = tr.scenario
    row = {c: "" for c in COLUMNS}
    row.update(policy=policy, scenario=scenario, split=split, horizon=1, window="0-T", seed=seed,
               train_seed="" if train_seed is None else train_seed, order=sc.order,
               n_followers=tr.x.shape[1])
    row.update({m.name: m.compute(e) for m in METRICS})
    row.update(diverged=tr.diverged, status="diverged" if tr.diverged else "ok")
    if sc.order == 1 and e.reached:
        row.update(_bound(tr, e.err, e.tail))
    row.update(episode_descriptors(sc))  # lambda(H) and SNR of the episode (issue 22)
    return row
