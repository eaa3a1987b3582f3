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
