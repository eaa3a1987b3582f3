"""Nonlinear followers (``follower_dynamics``): off by default bitwise, each term the
trajectory of a hand-integrated follower, the observers seeing it as disturbance."""

from __future__ import annotations

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env.core import kernel as kn
from lfdo_env.core.system import Batch, instantiate
from lfdo_env.envs.families import get_family
from lfdo_env.errors import ConfigError

FIRST = "paper-first-order"


def _open_loop(order, terms, x0, v0, steps, dt=0.05):
    """Followers on a line with no input (direct control, zero action) and no
    disturbance: each one obeys its own term alone. Returns x (T+1, N), v (T+1, N)."""
    n = len(x0)
    sc = L.get_scenario("paper" if order == 2 else FIRST, graph="line", n_followers=n,
                        x_init=[0.0, *x0], v_init=[0.0, *v0], leader_input=0.0,
                        leader_disturbance=0.0, follower_disturbances=0.0, dt=dt,
                        duration=steps * dt, follower_dynamics=terms)
    b = Batch([instantiate(sc, np.random.default_rng(0))], alpha=0.0)
    xs, vs = [b.block("x")[0, :, 0].copy()], [b.block("v")[0, :, 0].copy()]
    for _ in range(steps):
        b.step()
        xs.append(b.block("x")[0, :, 0].copy())
        vs.append(b.block("v")[0, :, 0].copy())
    return np.array(xs), np.array(vs), np.arange(steps + 1) * dt


def test_first_order_pendulum_term_is_the_closed_form_solution():
    """x' = -a sin x has tan(x / 2) = tan(x0 / 2) exp(-a t)."""
    a = 2.0
    x, _, t = _open_loop(1, [{"name": "pendulum", "a": a}, "pendulum"], [2.5, -1.0], [0, 0], 60)
    exact = lambda x0, a: 2 * np.arctan(np.tan(x0 / 2) * np.exp(-a * t))  # noqa: E731
    np.testing.assert_allclose(x[:, 0], exact(2.5, a), atol=2e-6)
    np.testing.assert_allclose(x[:, 1], exact(-1.0, 1.0), atol=2e-6)  # default a = 1


def test_second_order_drag_term_is_the_closed_form_solution():
    """v' = -c v |v|: v = v0 / (1 + c |v0| t), x = x0 + sgn(v0) ln(1 + c |v0| t) / c
    (both signs of v0: the drag opposes the motion); heterogeneous: follower 3 is linear
    (constant velocity)."""
    terms = [{"name": "drag", "c": 0.5}, {"name": "drag", "c": 0.2}, "linear"]
    x, v, t = _open_loop(2, terms, [1.0, 0.5, 0.0], [2.0, -1.5, -0.7], 80)
    for i, (c, x0, v0) in enumerate([(0.5, 1.0, 2.0), (0.2, 0.5, -1.5)]):
        np.testing.assert_allclose(v[:, i], v0 / (1 + c * abs(v0) * t), atol=1e-6)
        np.testing.assert_allclose(x[:, i], x0 + np.sign(v0) * np.log1p(c * abs(v0) * t) / c,
                                   atol=1e-6)
    np.testing.assert_allclose(v[:, 2], -0.7, atol=1e-13)
    np.testing.assert_allclose(x[:, 2], -0.7 * t, atol=1e-12)


def test_second_order_duffing_term_matches_a_fine_integration_and_keeps_its_energy():
    from scipy.integrate import solve_ivp

    a, b = 1.0, 0.5
    x, v, t = _open_loop(2, {"name": "duffing", "a": a, "b": b}, [1.5, -0.5], [0.0, 1.0], 100)
    for i, (x0, v0) in enumerate([(1.5, 0.0), (-0.5, 1.0)]):
        ref = solve_ivp(lambda _, s: [s[1], -a * s[0] - b * s[0] ** 3], (0, t[-1]), [x0, v0],
                        t_eval=t, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(x[:, i], ref.y[0], atol=1e-5)
        np.testing.assert_allclose(v[:, i], ref.y[1], atol=1e-5)
        energy = v[:, i] ** 2 / 2 + a * x[:, i] ** 2 / 2 + b * x[:, i] ** 4 / 4
        assert np.ptp(energy) < 1e-5


def test_linear_terms_are_the_paper_system_bitwise():
    for name in (FIRST, "paper"):
        ref = L.simulate(name, duration=5.0)
        for spec in (None, "linear", ["linear"] * 5, {"name": "linear"}):
            sc = L.get_scenario(name, duration=5.0, follower_dynamics=spec)
            assert not sc.axes_on
            assert np.array_equal(L.simulate(sc).x, ref.x)


def test_the_observers_see_the_term_as_part_of_the_disturbance():
    """First order x_i' = g_i(x_i) + u_i + f_i: the observer (fi-estimation-first), fed
    u_i, obeys hat f_i' = -l hat f_i + l (f_i + g_i(x_i)) (trapezoid rule, O(dt^2)); the
    law with f_i alone misses by l g_i."""
    a = 1.5
    tr = L.simulate(FIRST, duration=30.0, follower_dynamics={"name": "pendulum", "a": a})
    clean = L.simulate(FIRST, duration=30.0)
    assert not np.array_equal(tr.x, clean.x) and not tr.diverged
    gain, dt = tr.scenario.l, tr.scenario.dt
    fh = tr.estimates["f"][:, :, 0]
    total = tr.f[:, :, 0] - a * np.sin(tr.x[:, :, 0])
    mid = lambda z: 0.5 * (z[1:] + z[:-1])  # noqa: E731
    lhs = np.diff(fh, axis=0) / dt
    lumped = np.abs(lhs - (-gain * mid(fh) + gain * mid(total)))[20:]
    alone = np.abs(lhs - (-gain * mid(fh) + gain * mid(tr.f[:, :, 0])))[20:]
    assert lumped.max() < 0.02
    assert alone.max() > 10 * lumped.max()


def test_nonlinear_followers_under_the_reference_controller():
    base = L.get_scenario("paper", duration=20.0)
    sc = get_family("train").sample(np.random.default_rng(0), base)
    terms = ["pendulum", {"name": "duffing", "b": 0.2}, {"name": "drag", "c": 0.3}, "linear",
             {"name": "pendulum", "a": 3.0}]
    tr = L.simulate(sc.replace(follower_dynamics=terms))
    assert not tr.diverged and not np.array_equal(tr.x, L.simulate(sc).x)
    got = sc.replace(follower_dynamics=terms).axis_value("follower_dynamics")
    assert got.tolist() == [[1, 1, 0], [2, 1, 0.2], [3, 0.3, 0], [0, 0, 0], [1, 3, 0]]
    b = Batch([instantiate(sc.replace(follower_dynamics=terms), np.random.default_rng(0))])
    assert np.array_equal(b.gdyn[0], got) and b.cfg[0, kn.CFG_NONLIN] == 1.0


def test_theory_refuses_nonlinear_followers():
    sc = L.get_scenario(FIRST, follower_dynamics="pendulum")
    with pytest.raises(ConfigError, match="^follower_dynamics: .*linear followers"):
        L.theory.first_order_bound(sc)


@pytest.mark.parametrize("value, match", [
    ("spring", r"^follower_dynamics: unknown term 'spring'"),
    (3, "^follower_dynamics: expected a term name"),
    ({"a": 1.0}, "^follower_dynamics: expected a term name"),
    ({"name": "duffing", "c": 1.0}, "^follower_dynamics: 'duffing' has no parameter 'c'"),
    ({"name": "pendulum", "a": -1.0}, r"^follower_dynamics\['a'\]"),
    ({"name": "pendulum", "a": float("nan")}, r"^follower_dynamics\['a'\]"),
    (["linear"] * 4, "^follower_dynamics: expected one term per follower"),
    (["linear", "linear", "bad", "linear", "linear"], r"^follower_dynamics\[2\]: unknown"),
])
def test_bad_follower_dynamics_raise_a_config_error_naming_the_field(value, match):
    with pytest.raises(ConfigError, match=match):
        L.get_scenario("paper", follower_dynamics=value)


def test_drag_needs_second_order():
    with pytest.raises(ConfigError, match=r"^follower_dynamics\[1\]: 'drag'.*second order"):
        L.get_scenario(FIRST, follower_dynamics=["linear", "drag", "linear", "linear",
                                                 "linear"])
    assert L.get_scenario("paper", follower_dynamics="drag").axes_on


def _spring_runaway(**kw):
    """Spring followers (Duffing with b = 0: g_i = -10 x_i) behind a leader that coasts
    away at v = 5 with no input or disturbance: g_i is a ramp the f_i observer follows,
    passing 200 within 20 s."""
    kw = {"duration": 20.0, **kw}
    return L.get_scenario("paper", leader_input=0.0, leader_disturbance=0.0,
                          follower_disturbances=0.0, x_init=[0.0] * 6, v_init=[5.0] * 6,
                          follower_dynamics={"name": "duffing", "a": 10.0, "b": 0.0}, **kw)


def test_the_total_disturbance_is_f_plus_the_term_and_f_alone_without_one():
    tr = L.simulate(_spring_runaway(), divergence_bound=1e4)
    np.testing.assert_array_equal(tr.g, -10.0 * tr.x)
    np.testing.assert_array_equal(tr.f_total, tr.f + tr.g)
    clean = L.simulate("paper", duration=2.0)
    assert clean.g is None and clean.f_total is clean.f
    # the array form is the kernel's scalar term (every id, both signs, first order's v = 0)
    from lfdo_env.core.plant import follower_term, nonlinear_terms
    gdyn = np.array([[0, 0, 0], [1, 2.5, 0], [2, 0.3, 0.02], [3, 0.4, 0]], float)
    rng = np.random.default_rng(1)
    x, v = rng.normal(0, 3, (7, 4, 2)), rng.normal(0, 3, (7, 4, 2))
    want = np.array([[[follower_term(gdyn[i], x[t, i, a], v[t, i, a]) for a in range(2)]
                      for i in range(4)] for t in range(7)])
    np.testing.assert_allclose(nonlinear_terms(gdyn, x, v), want, rtol=1e-15, atol=0)
    assert not nonlinear_terms(gdyn[3:], x[:, 3:]).any()  # drag without a velocity: 0


def test_a_large_term_its_observer_follows_does_not_end_the_episode():
    """The f_i observer estimates the total disturbance f_i + g_i (the test above), so
    the divergence criterion judges its estimate against that total. Judged against f_i
    alone, every estimate that follows a large g_i looked like an estimation error of
    |g_i|: the run below ended at |g_i| = 120, and 26% of lqr-tuned's dev episodes of
    the nonlinear family ended so while tracking to within 3."""
    bound = 120.0
    tr = L.simulate(_spring_runaway(), divergence_bound=bound)
    assert not tr.diverged and len(tr.t) == 401
    assert np.abs(tr.estimates["f"] - tr.f).max() > 1.5 * bound  # what the old check read
    assert np.abs(tr.estimates["f"] - tr.f_total).max() < 0.2 * bound
    # the env's criterion is the same: it runs to the duration too, and both still end
    # the run where it does fail (its tracking error passes 60 near t = 12 s)
    for b, ends in ((bound, False), (60.0, True)):
        env = L.make_env(_spring_runaway(), divergence_bound=b)
        env.reset(seed=0)
        steps, term = 0, {}
        while env.agents:
            _, _, term, _, _ = env.step({a: np.zeros(1) for a in env.agents})
            steps += 1
        assert any(term.values()) is ends and (steps < 400) is ends
        assert L.simulate(_spring_runaway(), divergence_bound=b).diverged is ends


def test_the_tracking_effort_of_a_nonlinear_follower_is_its_relative_acceleration():
    """``tracking_effort`` is int |v_i' - v_0'|^2 dt: with a term, v_i' = u_i + f_i + g_i,
    so the metric (and the v1 reward's effort term, one formula) reads the total
    disturbance; with f_i alone it charged the cancellation of g_i (here 3.9x as much)."""
    from lfdo_env.metrics import effort, tracking_effort

    tr = L.simulate(_spring_runaway(duration=8.0), divergence_bound=1e4)
    dt = tr.scenario.dt
    acc = np.diff(tr.v - tr.v0[:, None], axis=0) / dt  # finite differences of the state
    fd = float((acc ** 2).sum(axis=2).mean(axis=1).sum() * dt)
    assert tracking_effort(tr) == pytest.approx(fd, rel=0.1)
    alone = effort(((tr.u + tr.f - (tr.u0 + tr.f0)[:, None]) ** 2).sum(axis=2), dt)
    assert alone > 3 * fd


@pytest.mark.parametrize("reward", ["tracking", "log-tracking"])
def test_the_env_rewards_effort_term_reads_the_total_disturbance(reward):
    """The compiled env (kernel) and a recorded trajectory (NumPy) give the same effort
    term with a term in the plant: both add g_i to f_i."""
    from lfdo_env.core.simulate import record
    from lfdo_env.envs.reward import trajectory_reward_terms, trajectory_terms

    sc = _spring_runaway(duration=4.0)
    w = {"w_pos": 1.0, "w_vel": 0.5, "w_u": 0.01}
    env = L.make_env(sc, reward=reward, **w)
    env.reset(seed=0)
    steps = []
    while env.agents:
        _, _, _, _, infos = env.step({a: np.zeros(1) for a in env.agents})
        steps.append([infos[a]["reward_u"] for a in env.followers])
    (tr,) = record(Batch([env.batch.instances[0]], controller=env.controller,
                         alpha=env.alpha), sc.n_steps)
    terms = trajectory_reward_terms(tr, dt=sc.dt, reward=reward, **w)
    np.testing.assert_allclose(terms[1:, 2], np.array(steps), rtol=1e-9)
    alone = trajectory_terms(tr.x0, tr.x, tr.u, tr.v0, tr.v, u0=tr.u0, f0=tr.f0, f=tr.f,
                             dt=sc.dt, reward=reward, **w)  # f_i without the term
    assert np.abs(alone[1:, 2] - terms[1:, 2]).max() > 0.5 * np.abs(terms[1:, 2]).max()
