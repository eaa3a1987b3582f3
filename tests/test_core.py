"""The core against the paper: lemmas, theorems, remark, locality, numerics, bad input.

Labels refer to the .tex source of Yan & Fang (lemma ``u0-analysis`` etc.).
"""

import numpy as np
import pytest

import kernel_calls  # tests/kernel_calls.py
import lfdo_env as L
from lfdo_env.core import kernel as kn
from lfdo_env.core import signals as sg
from lfdo_env.core.graph import orient
from lfdo_env.core.system import Batch, instantiate
from lfdo_env.theory import (
    first_order_bound,
    lyapunov,
    q_matrices,
    rate_bounds,
    second_order_bounds,
    u0_error_bound,
)

C = np.array([0.1, 0.2, 0.3, 0.4, 0.5])  # the paper's f_i = c_i t


@pytest.fixture(scope="module")
def paper():
    return L.simulate("paper")


@pytest.fixture(scope="module")
def paper1():
    return L.simulate("paper-first-order")


# ------------------------------------------------------------------ the paper's scenario
def test_paper_scenario_is_the_numerical_study():
    sc = L.get_scenario("paper")
    g = sc.graph_obj
    expected_l = np.array([[2, -1, 0, 0, -1], [-1, 2, -1, 0, 0], [0, -1, 2, -1, 0],
                           [0, 0, -1, 2, -1], [-1, 0, 0, -1, 2]], float)
    np.testing.assert_array_equal(g.laplacian, expected_l)
    np.testing.assert_array_equal(g.leader_matrix, np.diag([1.0, 0, 0, 0, 0]))
    assert (sc.order, sc.n, sc.k, sc.l, sc.duration) == (2, 5, 0.5, 1.0, 100.0)
    np.testing.assert_array_equal(sc.x_init_arr[:, 0], [0, 3, 0, -2, 1, -1])
    np.testing.assert_array_equal(sc.v_init_arr[:, 0], [0, 1, -2, 3, 0, -1])
    t = np.linspace(0, 100, 7)
    np.testing.assert_allclose(sc.leader_input(t)[:, 0], -2 * np.cos(0.1 * np.pi * t), atol=1e-12)
    np.testing.assert_allclose(sc.leader_disturbance(t)[:, 0], -np.cos(0.1 * np.pi * t), atol=1e-12)
    for c, f in zip(C, sc.follower_disturbances, strict=False):
        np.testing.assert_allclose(f(t)[:, 0], c * t)
    s1 = L.get_scenario("paper-first-order")
    assert s1.order == 1 and s1.graph_obj.lambda_min == pytest.approx(g.lambda_min)


def test_trajectory_shapes(paper, paper1):
    T = 2001
    assert paper.t.shape == (T,) and paper.t[-1] == pytest.approx(100.0)
    assert paper.x.shape == (T, 5, 1) and paper.x0.shape == (T, 1)
    assert paper.v.shape == (T, 5, 1) and paper.v0.shape == (T, 1)
    assert set(paper.estimates) == {"u0", "f0", "f", "gain", "v0", "v"}
    assert all(v.shape == (T, 5, 1) for v in paper.estimates.values())
    assert paper1.v is None and set(paper1.estimates) == {"u0", "f0", "f", "gain"}
    # initial conditions: every estimate starts at zero (docs/model.md, conventions)
    for k, v in paper.estimates.items():
        assert np.all(v[0] == 0), k
    np.testing.assert_allclose(paper.f[:, :, 0], paper.t[:, None] * C)


# ------------------------------------------------------------------ lemmas and theorems
def test_lemma_u0_analysis_estimates_converge():
    """Lemma u0-analysis: every follower's estimate of u0 converges to u0 (the u0
    observer is the same in both orders)."""
    tr = L.simulate("paper", duration=400.0)
    err = np.abs(tr.estimates["u0"][:, :, 0] - tr.u0[:, None, 0])
    assert err[0].max() == pytest.approx(2.0)  # u0(0) = -2, estimates start at 0
    # The convergence is asymptotic: d_i creeps up to w = sup|u0'| (from below), and the
    # short excursions near the peaks of |u0'| shrink window after window (measured: 1.6e-2
    # in 20-40 s, 5.5e-3 in 80-100 s, 9.1e-4 in 380-400 s, roughly like 1/t).
    windows = [err[(tr.t >= a) & (tr.t < a + 20)].max() for a in range(20, 400, 20)]
    assert all(b < a for a, b in zip(windows, windows[1:], strict=False)), windows
    assert windows[-1] < 0.1 * windows[0]  # measured 0.056
    assert np.median(err[tr.t >= 50]) == 0.0  # sliding: exactly u0 most of the time


def test_lemma_f_analysis_first_order_ramp():
    """Lemma f-analysis: e_f' = -l e_f - f', so with f_i = c_i t, e_f -> -c_i / l."""
    for l in (1.0, 2.0):
        tr = L.simulate("paper-first-order", l=l)
        e_f = tr.estimates["f"][:, :, 0] - tr.f[:, :, 0]
        np.testing.assert_allclose(e_f[-1], -C / l, atol=1e-9)
        # the lemma's bound for all t: ||e_f(t)|| <= ||e_f(0)|| + q1 / l
        q1 = rate_bounds("paper-first-order")["q1"]
        assert np.all(np.linalg.norm(e_f, axis=1) <= np.linalg.norm(e_f[0]) + q1 / l + 1e-9)


def test_theorem2_part_b_velocity_and_disturbance_errors_settle():
    """Theorem ui-analysis-second, Part b): e_v' = -l e_v + e_f, e_f' = -l e_v - f'.
    With f' = c the equilibrium is e_v = -c / l, e_f = -c."""
    for l in (1.0, 2.0):
        tr = L.simulate("paper", l=l)
        e_v = tr.estimates["v"][:, :, 0] - tr.v[:, :, 0]
        e_f = tr.estimates["f"][:, :, 0] - tr.f[:, :, 0]
        np.testing.assert_allclose(e_v[-1], -C / l, atol=1e-8)
        np.testing.assert_allclose(e_f[-1], -C, atol=1e-8)


def test_theorem2_parts_a_and_c_equilibria_under_ramps():
    """Parts a) and c) with ramp disturbances and a constant u0 (so e_u -> 0 exactly):
    e_0vf' = Q1 e_0vf + l1 settles where Q1 e_0vf = -l1, i.e. e_0v = -c0 H^-1 1,
    e_0f = -c0 1; then e' = Q3 e + l3 settles at zero velocity error and
    e_x = H^-1 (c / l + c - c0 H^-1 1 - c0 1) / k (l3 from Part c with Part b's limits)."""
    c0 = 0.3
    sc = L.get_scenario("paper", leader_input=sg.constant(-2.0), leader_disturbance=sg.ramp(c0),
                        duration=300.0)
    tr = L.simulate(sc)
    h = sc.graph_obj.h_matrix
    hinv1 = np.linalg.solve(h, np.ones(5))
    np.testing.assert_allclose(tr.estimates["u0"][-1, :, 0], -2.0, atol=1e-12)
    np.testing.assert_allclose(tr.estimates["v0"][-1, :, 0] - tr.v0[-1, 0], -c0 * hinv1, atol=1e-6)
    np.testing.assert_allclose(tr.estimates["f0"][-1, :, 0] - tr.f0[-1, 0], -c0, atol=1e-6)
    l3 = C / sc.l + C - c0 * hinv1 - c0
    np.testing.assert_allclose(tr.tracking_error[-1, :, 0], np.linalg.solve(h, l3) / sc.k,
                               atol=1e-5)
    np.testing.assert_allclose(tr.v[-1, :, 0] - tr.v0[-1, 0], 0.0, atol=1e-6)


def test_theorem1_first_order_tracking_error_under_bound(paper1):
    """Theorem ui-analysis-first: (e_limit) after the transient, (e_boundedness) always."""
    e = np.linalg.norm(paper1.tracking_error[:, :, 0], axis=1)
    limit = first_order_bound("paper-first-order")
    sc = L.get_scenario("paper-first-order")
    r = rate_bounds(sc)
    lam = sc.graph_obj.lambda_min
    assert limit == pytest.approx((r["q0"] / lam + r["q1"] / sc.l) / (sc.k * lam))
    assert e[paper1.t >= 80].max() < limit
    assert e.max() < first_order_bound(sc, transient=True)
    # the error settles to a nonzero level under ramps (bounded, not zero, tracking)
    assert e[-1] > 0.1


def test_remark_perfect_tracking_when_disturbances_settle():
    """Remark Perfect-error-tracking-first-order: f_i' -> 0 gives zero-error tracking."""
    settle = [sg.constant(c) for c in C]
    kw = dict(k=2.0, leader_disturbance=sg.constant(-1.0), follower_disturbances=settle)
    flat = L.simulate("paper-first-order", leader_input=sg.constant(-2.0), duration=200.0, **kw)
    e = np.linalg.norm(flat.tracking_error[:, :, 0], axis=1)
    assert e[0] > 1 and e[-1] < 1e-8
    # with the paper's time-varying u0 the error still goes to zero, as slowly as
    # e_u does (Lemma u0-analysis)
    tr = L.simulate("paper-first-order", duration=300.0, **kw)
    e = np.linalg.norm(tr.tracking_error[:, :, 0], axis=1)
    windows = [e[(tr.t >= a) & (tr.t < a + 50)].max() for a in (50, 100, 150, 200, 250)]
    assert (all(b < a for a, b in zip(windows, windows[1:], strict=False))
            and windows[-1] < 2e-3 * e[0])
    ramps = L.simulate("paper-first-order", k=2.0)
    assert np.linalg.norm(ramps.tracking_error[-1]) > 0.1


def _lyapunov_kron(q):
    """The former solver, kept as an independent reference: vec(P Q + Q^T P) = -vec(I)."""
    m = q.shape[0]
    eye = np.eye(m)
    p = np.linalg.solve(np.kron(eye, q.T) + np.kron(q.T, eye), -eye.reshape(-1)).reshape(m, m)
    return (p + p.T) / 2


def test_lyapunov_solutions_of_the_paper_scenario(paper):
    q1, q2, q3 = q_matrices("paper")
    for q in (q1, q2, q3):
        p = lyapunov(q)
        np.testing.assert_allclose(p @ q + q.T @ p, -np.eye(10), atol=1e-9)
        np.testing.assert_allclose(p, _lyapunov_kron(q), rtol=1e-9, atol=1e-9)
        assert np.linalg.eigvalsh(p)[0] > 0
    # characteristic polynomials printed in the proof: s^2 + lambda s + lambda (Q1),
    # s^2 + s + k lambda (Q3)
    lam = L.get_scenario("paper").graph_obj.eigenvalues
    roots1 = np.concatenate([np.roots([1, x, x]) for x in lam])
    roots3 = np.concatenate([np.roots([1, 1, 0.5 * x]) for x in lam])

    def srt(z):
        return z[np.lexsort((np.round(z.imag, 8), np.round(z.real, 8)))]

    np.testing.assert_allclose(srt(np.linalg.eigvals(q1)), srt(roots1), atol=1e-8)
    np.testing.assert_allclose(srt(np.linalg.eigvals(q3)), srt(roots3), atol=1e-8)
    # the bounds hold on the simulation (loosely: they are very conservative)
    delta, eps = second_order_bounds("paper")
    e = np.concatenate([paper.tracking_error[:, :, 0], paper.v[:, :, 0] - paper.v0], axis=1)
    norm = np.linalg.norm(e, axis=1)
    assert 0 < eps < delta and norm.max() <= delta and norm[-400:].max() <= eps


def _p_hurwitz_a(a):
    """P of Q = [[-a, 1], [-a, 0]] (Q1 with H = a, Q2 with l = a), solved by hand:
    P Q + Q^T P = -I gives q = -1/2, p = 1/2 + 1/(2a), r = 1/2 + 1/(2a) + 1/(2a^2)."""
    return np.array([[0.5 + 0.5 / a, -0.5], [-0.5, 0.5 + 0.5 / a + 0.5 / a ** 2]])


def _p_q3(c):
    """P of Q3 = [[0, 1], [-c, -1]] (c = k H): q = 1/(2c), r = q + 1/2, p = q + c r."""
    q = 0.5 / c
    return np.array([[q + c * (q + 0.5), q], [q, q + 0.5]])


def _eig2(p):
    tr, det = p[0, 0] + p[1, 1], p[0, 0] * p[1, 1] - p[0, 1] ** 2
    root = np.sqrt(tr * tr - 4 * det)
    return (tr - root) / 2, (tr + root) / 2


def _one_follower(order, **kw):
    """One follower linked to the leader with weight b = 2."""
    base = dict(order=order, graph=np.zeros((1, 1)), leader_links=[2.0], k=0.5, l=1.0,
                x_init=[1.0, 4.0], v_init=[0.5, -1.5], leader_input=sg.cosine(3.0, 0.2),
                leader_disturbance=sg.ramp(0.3, 0.7), follower_disturbances=[sg.ramp(0.4, -0.2)],
                duration=10.0)
    base.update(kw)
    return L.get_scenario("paper", **base)


def test_lyapunov_by_hand_on_one_follower():
    sc = _one_follower(2)
    ps = [lyapunov(q) for q in q_matrices(sc)]
    # H = b = 2, l = 1, k b = 1: the three P by hand, as fractions
    np.testing.assert_allclose(ps[0], [[3 / 4, -1 / 2], [-1 / 2, 7 / 8]], atol=1e-14)
    np.testing.assert_allclose(ps[1], [[1, -1 / 2], [-1 / 2, 3 / 2]], atol=1e-14)
    np.testing.assert_allclose(ps[2], [[3 / 2, 1 / 2], [1 / 2, 1]], atol=1e-14)
    np.testing.assert_allclose(ps[0], _p_hurwitz_a(2.0), atol=1e-14)
    np.testing.assert_allclose(ps[2], _p_q3(1.0), atol=1e-14)
    # P2 and P3 share the eigenvalues (5 -+ sqrt 5) / 4
    for p in ps[1:]:
        np.testing.assert_allclose(_eig2(p), [(5 - np.sqrt(5)) / 4, (5 + np.sqrt(5)) / 4],
                                   atol=1e-14)


def test_theorem_bounds_by_hand_on_one_follower():
    """Both theorems' constants on N = 1 (H = b = 2, lambda = 2), every term by hand.
    Signals: u0 = 3 cos(0.2 t) (w = 0.6, e_u(0) = -3), f0 = 0.3 t + 0.7 (q0 = 0.3,
    e_0f(0) = -0.7), f1 = 0.4 t - 0.2 (q1 = 0.4, e_f(0) = 0.2); x0, x1 = 1, 4;
    v0, v1 = 0.5, -1.5; k = 0.5, l = 1."""
    b, k, l, w, q0, q1 = 2.0, 0.5, 1.0, 0.6, 0.3, 0.4
    eu0, e0f0, ef0 = 3.0, 0.7, 0.2
    # Lemma u0-analysis: V1 = b e_u^2 / 2 + (d - w)^2 / 2 is nonincreasing, d(0) = 0
    eu_sup = np.sqrt((b * eu0 ** 2 + w ** 2) / b)
    sc1 = _one_follower(1)
    assert u0_error_bound(sc1) == pytest.approx(eu_sup, rel=1e-12)
    # Theorem 1, (e_limit) and (e_boundedness) with lambda_min(H) = b
    assert first_order_bound(sc1) == pytest.approx((q0 / b + q1 / l) / (k * b), rel=1e-12)
    steady = q0 / b + q1 / l
    assert first_order_bound(sc1, transient=True, printed=True) == pytest.approx(
        3.0 + (e0f0 + eu0 + ef0 + steady) / (k * b), rel=1e-12)
    assert first_order_bound(sc1, transient=True) == pytest.approx(
        3.0 + (e0f0 + eu_sup + ef0 + steady) / (k * b), rel=1e-12)

    # Theorem 2: P1, P2, P3 by hand; g = lambda_max ||P|| / lambda_min, c = sqrt(cond)
    lo_hi = [_eig2(_p_hurwitz_a(b)), _eig2(_p_hurwitz_a(l)), _eig2(_p_q3(k * b))]
    g1, g2, g3 = (hi * hi / lo for lo, hi in lo_hi)
    c1, c2, c3 = (np.sqrt(hi / lo) for lo, hi in lo_hi)
    e0 = np.hypot(4.0 - 1.0, -1.5 - 0.5)  # ||[x1 - x0, v1 - v0]||
    evf0 = np.hypot(1.5, ef0)  # ||[hat v - v, hat f - f]|| at 0: [1.5, 0.2]
    e0vf0 = np.hypot(0.5, e0f0)  # [hat v0 - v0, hat f0 - f0] at 0: [-0.5, -0.7]
    s2 = np.sqrt(2)
    sc2 = _one_follower(2)
    # as printed, (e-boundedness-second-order) and (e-limit-second-order)
    delta_p = c3 * e0 + g3 * (2 * c2 * evf0 + 2 * s2 * g2 * q1 + 2 * c1 * e0vf0
                              + 2 * g1 * np.sqrt(2 * (eu0 ** 2 + q0 ** 2)) + s2 * eu0)
    eps_p = g3 * (2 * s2 * g2 * q1 + 2 * s2 * g1 * q0)
    np.testing.assert_allclose(second_order_bounds(sc2, printed=True), [delta_p, eps_p], rtol=1e-12)
    # corrected: ||e|| <= sqrt(2 V / lambda_min) restores a factor sqrt(2) at each stage
    sup_vf = c2 * evf0 + 2 * g2 * q1
    sup_0vf = c1 * e0vf0 + 2 * g1 * np.sqrt(eu_sup ** 2 + q0 ** 2)
    delta_c = c3 * e0 + 2 * g3 * (s2 * sup_vf + s2 * sup_0vf + eu_sup)
    eps_c = 2 * g3 * (s2 * 2 * g2 * q1 + s2 * 2 * g1 * q0)
    np.testing.assert_allclose(second_order_bounds(sc2), [delta_c, eps_c], rtol=1e-12)
    assert eps_c == pytest.approx(2 * eps_p, rel=1e-12)


def test_printed_e_u_assumption_fails_where_the_proven_bound_holds():
    """The proofs take ||e_u(t)|| <= ||e_u(0)||. With u0 = 2 sin(0.1 pi t), e_u(0) = 0,
    yet e_u leaves 0 while d_i is still below |u0'|; u0_error_bound holds."""
    sc = L.get_scenario("paper", leader_input=sg.sinusoid(2.0, 0.1 * np.pi))
    tr = L.simulate(sc)
    eu = np.linalg.norm(tr.estimates["u0"][:, :, 0] - tr.u0[:, None, 0], axis=1)
    assert eu[0] == 0.0 and eu.max() > 1.0  # measured 2.25 at t = 2.8 s
    assert eu.max() <= u0_error_bound(sc)  # 3.77
    paper = L.simulate("paper")
    eu = np.linalg.norm(paper.estimates["u0"][:, :, 0] - paper.u0[:, None, 0], axis=1)
    assert eu.max() <= u0_error_bound("paper")


def test_transient_bounds_use_the_simulated_seed():
    """With a random leader input, e_u(0) = -u0(0) depends on the seed: the bounds must use
    the same draw as simulate(..., seed=)."""
    sc = L.get_scenario("paper", leader_input=sg.smooth_random(0.5, offset=1.0), duration=1.0)
    h = sc.graph_obj.h_matrix
    w = rate_bounds(sc)["w"]
    seen = set()
    for seed in (1, 2, 3):
        u00 = L.simulate(sc, seed=seed).u0[0, 0]
        eu = -u00 * np.ones(5)
        expect = np.sqrt((eu @ h @ eu + 5 * w ** 2) / sc.graph_obj.lambda_min)
        assert u0_error_bound(sc, seed=seed) == pytest.approx(expect, rel=1e-12)
        seen.add(round(second_order_bounds(sc, seed=seed)[0], 6))
    assert len(seen) == 3


def test_second_order_bounds_for_a_hundred_followers():
    """Bartels-Stewart (scipy) instead of the Kronecker system: 100 followers (200 x 200
    Lyapunov equations) are in reach; the timing is printed by benchmarks/benchmark.py."""
    n = 100
    sc = L.get_scenario("paper", graph="ring", n_followers=n, leader_links=np.eye(n)[0],
                        x_init=np.linspace(-1, 1, n + 1), v_init=np.zeros(n + 1),
                        follower_disturbances=[sg.ramp(0.1)] * n)
    delta, eps = second_order_bounds(sc)
    assert np.isfinite(delta) and np.isfinite(eps) and 0 < eps < delta
    p = lyapunov(q_matrices(sc)[2])
    q3 = q_matrices(sc)[2]
    np.testing.assert_allclose(p @ q3 + q3.T @ p, -np.eye(2 * n), atol=1e-6 * np.abs(p).max())


def test_rate_bounds_of_the_paper():
    r = rate_bounds("paper")
    assert r["w"] == pytest.approx(0.2 * np.pi)
    assert r["q0"] == pytest.approx(np.sqrt(5) * 0.1 * np.pi)
    assert r["q1"] == pytest.approx(np.linalg.norm(C))
    with pytest.raises(ValueError, match="leader_disturbance"):
        first_order_bound(L.get_scenario("paper-first-order", leader_disturbance=sg.step(1.0, 1.0)))


# ------------------------------------------------------------------ locality
BLOCKS = ("x", "v", "uh", "d", "zv0", "zf0", "zv", "zf")
OBSERVER_BLOCKS = ("uh", "d", "zv0", "zf0", "zv", "zf")


def _rhs(y, sv, graph, b, n, d, order, ctrl=kn.CTRL_REFERENCE, gains=(1.0, 1.0, 1.0)):
    idx, w = graph.padded_neighbors
    cfg = np.zeros(kn.N_CFG)
    cfg[[kn.CFG_K, kn.CFG_L, kn.CFG_USE_U0, kn.CFG_USE_F0, kn.CFG_USE_F, kn.CFG_ALPHA]] = \
        [0.5, 1, 1, 1, 1, 1]
    cfg[[kn.CFG_KV, kn.CFG_F0_RATE, kn.CFG_F_RATE]] = gains
    cfg[kn.CFG_CTRL] = ctrl
    dy = np.zeros_like(y)
    u = np.zeros((n, d))
    ur = np.zeros((n, d))
    kernel_calls.rhs(y, sv, order, n, d, idx, w, b, np.ones(n), cfg, np.zeros((n, d)), dy, u, ur)
    return dy, u, ur


@pytest.mark.parametrize("ctrl, gains", [(kn.CTRL_REFERENCE, (1.0, 1.0, 1.0)),
                                         (kn.CTRL_REFERENCE, (1.5, 1.25, 2.0)),
                                         (kn.CTRL_OBSERVER_PD, (1.5, 1.25, 2.0))],
                         ids=["paper", "gain-vector", "observer-pd"])
@pytest.mark.parametrize("order", [1, 2])
def test_locality_every_follower_sees_only_what_the_paper_gives_it(order, ctrl, gains):
    """For every follower i: perturbing everything i must not see (its own true v_i and
    f_i, the leader's v0 and f0, x0 and u0 unless b_i > 0, the non-neighbours, and the
    neighbours' unshared states and true disturbances) leaves its control u_i and the
    derivatives of its observer states exactly unchanged; perturbing what it sees (own
    position, a neighbour's position and shared estimates, x0 and u0 if linked) changes
    them. Shared estimates: hat u0_j and hat v0_j = z_v0,j + b_j x0 (hat f0_j = z_f0,j +
    f0_rate b_j x0 in first order); their x0 part is held fixed when x0 moves. The same for
    the gain vector off the paper's values (kv, f0_rate, f_rate) and for the observer-PD
    law of the classical designs (its s_i = b_i + sum_j a_ij is follower i's own)."""
    g0 = gains[1] if order == 1 else 1.0  # x0's gain in the shared leader estimate
    n, d = 6, 2
    g = L.make_graph("random", n, seed=4, leader_links=[1, 0, 1, 0, 0, 0])
    b = g.leader_links.copy()
    sl = kn.block_slices(n, d)
    shared0 = "zf0" if order == 1 else "zv0"
    rng = np.random.default_rng(1)

    def draw(size):  # multiples of 2^-10: moving x0 and z_j by -+ b_j dx0 stays exact
        return np.round(rng.normal(size=size) * 1024) / 1024

    y = draw(kn.state_size(n, d))
    sv = draw((2 + n) * d)  # u0 (d), f0 (d), f_1 .. f_n (d each)

    def rows(block, j):
        return np.arange(sl[block].start + j * d, sl[block].start + (j + 1) * d)

    def outputs(i, y_, sv_):
        dy, u, ur = _rhs(y_, sv_, g, b, n, d, order, ctrl, gains)
        obs = np.concatenate([dy[rows(blk, i)] for blk in OBSERVER_BLOCKS])
        return np.concatenate([obs, u[i], ur[i]])

    for i in range(n):
        nbrs = set(int(j) for j in g.neighbors[i])
        y2, sv2 = y.copy(), sv.copy()
        hidden = list(rows("v", i))  # own true velocity: not measured
        for j in range(n):
            if j in nbrs:  # a neighbour shares x_j, hat u0_j and its leader estimate only
                hidden += [r for blk in BLOCKS if blk not in ("x", "uh", shared0)
                           for r in rows(blk, j)]
            elif j != i:
                hidden += [r for blk in BLOCKS for r in rows(blk, j)]
        y2[hidden] += draw(len(hidden))
        y2[sl["v0"]] += draw(d)
        sv2[d:2 * d] += draw(d)  # f0
        sv2[(2 + i) * d:(3 + i) * d] += draw(d)  # own true f_i
        for j in range(n):
            if j != i:
                sv2[(2 + j) * d:(3 + j) * d] += draw(d)
        if b[i] == 0:
            dx0 = draw(d)
            y2[sl["x0"]] += dx0
            for j in nbrs:  # keep the neighbours' shared estimates z_j + b_j x0 fixed
                y2[rows(shared0, j)] -= g0 * b[j] * dx0
            sv2[:d] += draw(d)  # u0
        np.testing.assert_array_equal(outputs(i, y2, sv2), outputs(i, y, sv),
                                      err_msg=f"follower {i}")

        # ...and what i does see matters
        seen = [("x", i)] + [(blk, j) for j in sorted(nbrs)[:1] for blk in ("x", "uh", shared0)]
        for blk, j in seen:
            y3 = y.copy()
            y3[rows(blk, j)] += 1.0
            assert not np.allclose(outputs(i, y3, sv), outputs(i, y, sv)), (i, blk, j)
        if b[i] > 0:
            for where in ("x0", "u0"):
                y3, sv3 = y.copy(), sv.copy()
                if where == "x0":
                    y3[sl["x0"]] += 1.0
                else:
                    sv3[:d] += 1.0
                assert not np.allclose(outputs(i, y3, sv3), outputs(i, y, sv)), (i, where)


# ------------------------------------------------------------------ numerics
def test_accuracy_against_a_fifty_times_finer_step(paper):
    """Default settings stay within 0.05 of the same system on a 50x finer step."""
    fine = L.simulate("paper", substeps=50)
    assert np.abs(paper.x - fine.x).max() < 0.05
    assert np.abs(paper.x0 - fine.x0).max() < 1e-6


def test_adaptive_gains_stay_bounded_over_long_horizons():
    """docs/model.md, long horizons: every d_i within 50% of its value at 100 s, over
    2000 s, all finite."""
    tr = L.simulate("paper", duration=2000.0)
    d = tr.estimates["gain"][:, :, 0]
    d100 = d[np.searchsorted(tr.t, 100.0)]
    assert np.all(np.isfinite(tr.x)) and np.all(np.isfinite(d))
    late = d[tr.t >= 100.0]
    assert np.all(late <= 1.5 * d100) and np.all(late >= 0.5 * d100)
    # continuous time: d settles just below w = 0.2 pi = 0.628 (docs/model.md)
    assert 0.55 < d[-1].max() < 0.7


def test_explicit_euler_gain_drifts_where_the_default_does_not():
    euler = L.simulate("paper", integrator="euler", substeps=10, duration=300.0)
    default = L.simulate("paper", duration=300.0)
    assert euler.estimates["gain"][-1].max() > 1.5 * default.estimates["gain"][-1].max()


def test_rk4_integrator_runs_and_agrees_roughly(paper):
    rk = L.simulate("paper", integrator="rk4", substeps=10)
    assert np.abs(rk.x - paper.x).max() < 1.0


# ------------------------------------------------------------------ determinism, batching
def _random_scenario(**kw):
    base = dict(leader_input=sg.smooth_random(0.5), leader_disturbance=sg.smooth_random(0.3),
                follower_disturbances=sg.smooth_random(0.2) + sg.ramp(0.05), duration=10.0)
    base.update(kw)
    return L.get_scenario("paper", **base)


def test_determinism_under_a_seed():
    sc = _random_scenario()
    a, b, c = (L.simulate(sc, seed=s) for s in (7, 7, 8))
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u0, b.u0)
    assert not np.allclose(a.u0, c.u0)


def test_batched_equals_looped():
    scs = [_random_scenario(graph="ring", k=0.7), _random_scenario(graph="star", l=2.0),
           _random_scenario(graph="random", graph_seed=3, tau=0.5)]
    insts = [instantiate(s, np.random.default_rng(i)) for i, s in enumerate(scs)]
    for controller in ("reference", "no-f0-observer"):
        batch = Batch(insts, controller=controller)
        singles = [Batch([inst], controller=controller) for inst in insts]
        rng = np.random.default_rng(0)
        for _ in range(50):
            off = rng.normal(size=(3, 5, 1))
            batch.step(off)
            for e, s in enumerate(singles):
                s.step(off[e:e + 1])
        for e, s in enumerate(singles):
            np.testing.assert_array_equal(batch.y[e], s.y[0])
            np.testing.assert_array_equal(batch.out[e], s.out[0])


def test_threaded_batch_equals_serial_loop(small_batches_threaded):
    """Batches of at least PARALLEL_MIN_WORK follower slots run on numba's threads; same
    numbers as each environment alone (serial)."""
    E = 13
    insts = [instantiate(_random_scenario(graph="random", graph_seed=e % 4),
                         np.random.default_rng(e))
             for e in range(E)]
    batch = Batch(insts)
    assert kn.threaded_batch(E, batch.n) or kn.usable_cpus() == 1
    singles = [Batch([inst]) for inst in insts]
    for _ in range(20):
        batch.step()
        for s in singles:
            s.step()
    np.testing.assert_array_equal(batch.y, np.concatenate([s.y for s in singles]))
    np.testing.assert_array_equal(batch.step_idx, np.full(E, 20))  # the threaded loop counts too


def _signals_now(batch):
    """Every signal channel of every slot at its current time, evaluated afresh (the
    features' own kernel, the same call the core makes)."""
    from lfdo_env.envs.features import _eval_u0

    out = np.zeros((batch.E, batch.C))
    _eval_u0(batch.sig, batch.n_sin, batch.n_step, batch.step_idx, batch.dt, batch.dim, out,
             False)
    return out


def test_signals_now_are_the_signals_at_the_current_time():
    """Sys.sv_now (what a step's start and the features read instead of evaluating the
    signals again) holds, bit for bit, the signals at step_idx * dt after a reset and
    after every step; a stale or missing value is recomputed, with the same trajectory."""
    insts = [instantiate(_random_scenario(graph="random", graph_seed=e), np.random.default_rng(e))
             for e in range(3)]
    batch = Batch(insts)
    fresh = Batch(insts)
    np.testing.assert_array_equal(batch.sv_at, batch.step_idx)  # observed at reset
    np.testing.assert_array_equal(batch.sv_now, _signals_now(batch))
    rng = np.random.default_rng(1)
    for k in range(30):
        off = rng.normal(size=(3, 5, 1))
        if k % 7 == 3:
            fresh.sv_at[:] = -1  # stale: the step evaluates the signals itself
        batch.step(off)
        fresh.step(off)
        np.testing.assert_array_equal(batch.sv_at, batch.step_idx)
        np.testing.assert_array_equal(batch.sv_now, _signals_now(batch))
    np.testing.assert_array_equal(batch.y, fresh.y)
    np.testing.assert_array_equal(batch.out, fresh.out)
    # a slot reset to another instance observes its new signals
    batch.set_instance(1, insts[0])
    np.testing.assert_array_equal(batch.sv_now[1], _signals_now(batch)[1])
    assert batch.sv_at[1] == 0


def test_a_batch_pickled_before_the_signal_cache_still_steps():
    """A Batch state without sv_now / sv_at (pickled by an older lfdo_env) unpickles
    stale and steps as the original."""
    inst = instantiate(_random_scenario(), np.random.default_rng(3))
    batch = Batch([inst])
    batch.step()
    state = batch.__getstate__()
    del state["sv_now"], state["sv_at"]
    old = Batch.__new__(Batch)
    old.__setstate__(state)
    assert (old.sv_at == -1).all()
    for _ in range(3):
        old.step()
        batch.step()
    np.testing.assert_array_equal(old.y, batch.y)


def test_signals_now_unused_with_callable_signals():
    """With a user callable the core adds its tabulated samples: sv_now is not kept (the
    step evaluates, the features add the callable's own values) and stays stale."""
    sc = L.get_scenario("paper", duration=2.0)
    inst = instantiate(sc.replace(leader_input=sg.FromCallable(lambda t: np.sin(t))),
                       np.random.default_rng(0))
    batch = Batch([inst])
    for _ in range(3):
        batch.step()
    assert batch.sys.has_extra and (batch.sv_at == -1).all()
    # a slot observed while another slot has callables keeps no signals: when the
    # callables leave, the next step evaluates its (new) signals instead of stale ones
    plain = [instantiate(_random_scenario(graph_seed=s), np.random.default_rng(s))
             for s in range(2)]
    mixed = Batch([plain[0], plain[0]])
    mixed.set_instance(1, instantiate(sc.replace(leader_input=sg.FromCallable(np.sin)),
                                      np.random.default_rng(0)))
    mixed.set_instance(0, plain[1])
    mixed.set_instance(1, plain[0])  # no callables left
    ref = Batch([plain[1], plain[0]])
    for _ in range(5):
        mixed.step()
        ref.step()
    np.testing.assert_array_equal(mixed.y, ref.y)


def test_dim_two_axes_follow_the_same_law():
    tr1 = L.simulate("paper", duration=20.0)
    x_init = np.stack([L.get_scenario("paper").x_init_arr[:, 0]] * 2, axis=1)
    x_init[:, 1] *= -1
    v_init = np.stack([L.get_scenario("paper").v_init_arr[:, 0]] * 2, axis=1)
    v_init[:, 1] *= -1
    neg = [sg.ramp([c, -c]) for c in C]
    tr2 = L.simulate("paper", duration=20.0, dim=2, x_init=x_init, v_init=v_init,
                     leader_input=sg.cosine([-2.0, 2.0], 0.1 * np.pi),
                     leader_disturbance=sg.cosine([-1.0, 1.0], 0.1 * np.pi),
                     follower_disturbances=neg)
    np.testing.assert_allclose(tr2.x[:, :, 0], tr1.x[:, :, 0], atol=1e-12)
    np.testing.assert_allclose(tr2.x[:, :, 1], -tr1.x[:, :, 0], atol=1e-12)


def test_callable_signal_matches_parametric():
    sc = L.get_scenario("paper", duration=10.0)
    par = L.simulate(sc)
    cal = L.simulate(sc, leader_input=sg.FromCallable(lambda t: -2 * np.cos(0.1 * np.pi * t)),
                     leader_disturbance=lambda t: -np.cos(0.1 * np.pi * t))
    np.testing.assert_allclose(cal.x, par.x, atol=1e-10)


def test_controllers_rank_as_expected(paper):
    """The observers matter: dropping the own-disturbance or leader-input observer, or
    using plain consensus, tracks worse than the paper's controller."""
    ref = np.sqrt(np.mean(paper.tracking_error ** 2))
    for c in ("consensus", "no-u0-observer", "no-fi-observer"):
        tr = L.simulate("paper", controller=c)
        assert np.sqrt(np.mean(tr.tracking_error ** 2)) > 2 * ref, c


# ------------------------------------------------------------------ signals and graphs
def test_signal_rate_bounds():
    assert sg.cosine(-2.0, 0.1 * np.pi).rate_bound() == pytest.approx(0.2 * np.pi)
    assert sg.ramp(0.3).rate_bound() == pytest.approx(0.3)
    assert (sg.ramp(0.3) + sg.sinusoid(2.0, 0.5)).rate_bound() == pytest.approx(1.3)
    assert sg.step(1.0, 2.0).rate_bound() == np.inf
    assert sg.constant(4.0).rate_bound() == 0.0
    rnd = sg.smooth_random(0.7, n_terms=4).sample(np.random.default_rng(3), 2)
    t = np.linspace(0, 200, 200001)
    v = rnd(t, 2)
    rate = np.linalg.norm(np.diff(v, axis=0) / np.diff(t)[:, None], axis=1).max()
    assert rate <= 0.7 + 1e-6 and rnd.rate_bound(2) <= 0.7 + 1e-12


@pytest.mark.integration
def test_graph_presets_and_networkx():
    nx = pytest.importorskip("networkx", reason="needs networkx (the plot extra)")
    ring = L.make_graph("ring", 6)
    assert ring.n == 6 and all(len(nb) == 2 for nb in ring.neighbors)
    np.testing.assert_array_equal(L.make_graph(nx.cycle_graph(5)).laplacian,
                                  L.make_graph("paper").laplacian)
    star = L.make_graph("star", 4)
    assert len(star.neighbors[0]) == 3
    assert L.make_graph("complete", 4).adjacency.sum() == 12
    line = L.make_graph("line", 4)
    assert line.lambda_min > 0 and len(line.edges()) == 3
    r1, r2 = L.make_graph("random", 8, seed=5), L.make_graph("random", 8, seed=5)
    np.testing.assert_array_equal(r1.adjacency, r2.adjacency)
    assert r1.lambda_min > 0


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("kwargs, name", [
    (dict(graph=np.array([[0, 1, 0], [1, 0, 0], [0, 0, 0]]), leader_links=[1, 0, 0]), "graph"),
    (dict(graph=np.array([[0, 1], [0, 0]]), leader_links=[1, 0]), "graph"),
    (dict(graph=np.array([[0, -1], [-1, 0]]), leader_links=[1, 0]), "graph"),
    (dict(graph=np.array([[0, np.nan], [np.nan, 0]]), leader_links=[1, 0]), "graph"),
    (dict(graph=np.ones((2, 3))), "graph"),
    (dict(graph="ring", n_followers=5, leader_links=[0, 0, 0, 0, 0]), "leader_links"),
    (dict(leader_links=[1, 0]), "leader_links"),
    (dict(graph="petersen"), "graph"),
    (dict(x_init=[0, 1, 2]), "x_init"),
    (dict(v_init=np.zeros((6, 3))), "v_init"),
    (dict(k=-0.5), "k"),
    (dict(l=0.0), "l"),
    (dict(tau=-1.0), "tau"),
    (dict(tau=[1, 1]), "tau"),
    (dict(dt=float("nan")), "dt"),
    (dict(duration=0.07), "duration"),
    (dict(order=3), "order"),
    (dict(dim=0), "dim"),
    (dict(integrator="leapfrog"), "integrator"),
    (dict(substeps=0), "substeps"),
    (dict(follower_disturbances=[sg.ramp(1.0)] * 3), "follower_disturbances"),
    (dict(leader_input="fast"), "leader_input"),
    (dict(kp=1.0), "kp"),
])
def test_bad_input_names_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name}"):
        L.get_scenario("paper", **kwargs)


def test_bad_names():
    with pytest.raises(ValueError, match="^scenario"):
        L.simulate("papr")
    with pytest.raises(ValueError, match="^controller"):
        L.simulate("paper", controller="pid", duration=1.0)
    with pytest.raises(ValueError, match="^graph: the leader is not globally reachable"):
        L.make_graph(np.array([[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]]),
                     leader_links=[1, 0, 0, 0])


def test_implicit_observer_step_solves_the_set_valued_inclusion():
    """The active-set solve of the backward-Euler u0-observer step satisfies
    uh^+ = uh + h (-r^+ - d Sgn(r^+)) exactly (to round-off), on random problems."""
    rng = np.random.default_rng(0)
    solved = 0
    for trial in range(300):
        n = int(rng.integers(2, 9))
        g = L.make_graph("random", n, seed=trial, leader_links=(rng.random(n) < 0.4) + np.eye(n)[0])
        idx, w = g.padded_neighbors
        b = g.leader_links.copy()
        h = float(rng.choice([0.0125, 0.05, 0.5]))
        u0n = float(rng.normal())
        uh = u0n + rng.normal(scale=rng.choice([1e-3, 0.1, 2.0]), size=n)
        dd = rng.uniform(0, 2, size=n)
        x = uh.copy()
        r = np.zeros(n)
        ok = kernel_calls.active_set_solve(uh, dd, u0n, n, idx, w, b, h, x, r, np.zeros((n, n)),
                                            np.zeros(n), np.zeros(n), np.zeros(n))
        if not ok:
            continue
        solved += 1
        r_true = g.h_matrix @ x - b * u0n
        np.testing.assert_allclose(r, np.where(r == 0, 0, r_true), atol=1e-9)
        slide = r == 0
        # sliding followers: Filippov sign in [-1, 1]; the others: the smooth equation
        assert np.all(np.abs(uh[slide] - x[slide]) <= h * dd[slide] * (1 + 1e-9) + 1e-12)
        res = x - uh + h * r_true + h * dd * np.sign(r_true)
        np.testing.assert_allclose(res[~slide], 0, atol=1e-9)
        assert np.all(np.abs(r_true[slide]) < 1e-9)
    assert solved >= 290  # the Gauss-Seidel fallback is for the rare rest


def _random_graph(rng, trial):
    """A graph of a random kind and size (presets, directed, weighted, the paper's)."""
    n = int(rng.integers(1, 60))
    kind = rng.choice(["ring", "line", "star", "complete", "random", "paper", "directed",
                       "weighted"])
    links = (rng.random(n) < 0.3) + np.eye(n)[rng.integers(n)]
    if kind == "paper":
        return L.make_graph("paper")
    if kind in ("directed", "weighted"):
        g = L.make_graph("random", n, seed=trial, leader_links=links)
        if kind == "directed":
            return L.make_graph(orient(g.adjacency, g.leader_links, rng),
                                leader_links=g.leader_links, directed=True)
        a = g.adjacency * rng.uniform(0.01, 100, (n, n))
        return L.make_graph((a + a.T) / 2, leader_links=links * rng.uniform(0.1, 10, n))
    return L.make_graph("line" if kind == "ring" and n < 3 else kind, n, seed=trial,
                        leader_links=links)


def test_the_envelope_elimination_gives_the_dense_eliminations_bits():
    """Beyond DENSE_MAX followers the implicit step's solve works inside the envelope of
    its matrix (O(N) per solve on a ring; it eliminated every row and column, O(N^2)): on
    random systems of every graph kind and active set, with signed zeros and non-finite
    estimates, and from a scratch matrix that holds garbage outside the envelope, x and
    the right-hand side are the dense elimination's, bit for bit (signs of zeros and NaNs
    included)."""
    rng = np.random.default_rng(0)
    seen = {"-0": 0, "nonfinite": 0}
    for trial in range(1500):
        g = _random_graph(rng, trial)
        n = g.n
        idx, w = g.padded_neighbors
        b = g.leader_links.copy()
        h = float(rng.choice([0.0125, 0.05, 0.5]))
        u0 = float(rng.choice([0.0, -0.0, -2.0, 1.5]))
        u0v = np.full(n, u0) if rng.random() < 0.7 else rng.normal(size=n)
        uh = u0 + rng.normal(scale=rng.choice([0.0, 1e-3, 1.0]), size=n)
        if rng.random() < 0.2:
            uh[rng.random(n) < 0.5] = -0.0
        if rng.random() < 0.03:
            uh[rng.integers(n)] = rng.choice([np.inf, -np.inf, np.nan])
        dd = rng.uniform(0, 2, size=n)
        active = (rng.random(n) < rng.random()).astype(float)
        sigma = rng.choice([-1.0, 1.0], size=n)
        garbage = rng.normal(size=(n, n)) * 1e3
        x, vec = kernel_calls.solve(n, idx, w, b, h, uh, dd, u0v, active, sigma, garbage,
                                    True)
        x_d, vec_d = kernel_calls.solve(n, idx, w, b, h, uh, dd, u0v, active, sigma,
                                        np.zeros((n, n)), False)
        assert np.array_equal(x.view(np.uint64), x_d.view(np.uint64)), (trial, x, x_d)
        assert np.array_equal(vec.view(np.uint64), vec_d.view(np.uint64)), trial
        seen["-0"] += int(np.sum((x_d == 0) & np.signbit(x_d)))
        seen["nonfinite"] += int(np.sum(~np.isfinite(x_d)))
    assert min(seen.values()) > 20, seen  # the replayed zero terms were exercised


def test_elimination_work_counts_the_kernels_envelope():
    """The bound on the followers (scenario.MAX_SOLVE_WORK) reads Graph.elimination_work:
    ``sum_k (a_k + 1)^2`` over the envelope the kernel eliminates in."""
    rng = np.random.default_rng(1)
    for trial in range(200):
        g = _random_graph(rng, trial)
        idx, w = g.padded_neighbors
        first = kernel_calls.envelope(g.n, idx, w)
        i = np.arange(g.n)
        active = [int(np.sum((first <= k) & (i > k))) for k in range(g.n)]
        assert g.elimination_work == sum((a + 1) ** 2 for a in active), trial
    n = 300
    assert L.make_graph("complete", n).elimination_work == n * (n + 1) * (2 * n + 1) // 6
    assert L.make_graph("ring", n).elimination_work < 10 * n



def _u0_step(g, uh, dd, u0_now, u0_next, h, force):
    return kernel_calls.u0_step(g, uh, dd, u0_now, u0_next, h, force)


def test_forced_gauss_seidel_fallback_matches_the_active_set_step():
    """The implicit u0-observer step with the active-set solve bypassed (force_fallback):
    the Gauss-Seidel sweeps reach the same uh^+ and d^+ (to round-off), on random problems
    of every kind (all sliding, none, mixed), and solve the inclusion where the active-set
    method gives up."""
    rng = np.random.default_rng(5)
    kinds = set()
    for trial in range(300):
        n = int(rng.integers(2, 9))
        g = L.make_graph("random", n, seed=trial, leader_links=(rng.random(n) < 0.4) + np.eye(n)[0])
        h = float(rng.choice([0.0125, 0.05, 0.5]))
        u0, u0n = rng.normal(size=2)
        uh = u0n + rng.normal(scale=rng.choice([1e-3, 0.1, 2.0]), size=n)
        dd = rng.uniform(0, 2, size=n)
        exact = _u0_step(g, uh, dd, u0, u0n, h, False)
        gs = _u0_step(g, uh, dd, u0, u0n, h, True)
        np.testing.assert_allclose(gs[0], exact[0], rtol=0, atol=1e-11)
        np.testing.assert_allclose(gs[1], exact[1], rtol=0, atol=1e-11)
        # the Gauss-Seidel answer satisfies the inclusion itself
        r = g.h_matrix @ gs[0] - g.leader_links * u0n
        slide = np.abs(uh - gs[0]) <= h * dd * (1 + 1e-9) + 1e-12
        assert np.all(np.abs(r[slide]) < 1e-9)
        res = gs[0] - uh + h * r + h * dd * np.sign(r)
        np.testing.assert_allclose(res[~slide], 0, atol=1e-9)
        np.testing.assert_allclose(gs[1], dd + h * np.abs(np.where(slide, 0.0, r)), atol=1e-11)
        kinds.add("all" if slide.all() else "none" if not slide.any() else "mixed")
    assert kinds == {"all", "none", "mixed"}
