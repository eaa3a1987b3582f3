"""The core against the paper: lemmas, theorems, remark, locality, numerics, bad input.

Labels refer to the .tex source of Yan & Fang (lemma ``u0-analysis`` etc.).
"""

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env.core import kernel as kn
from lfdo_env.core import signals as sg
from lfdo_env.core.system import Batch, instantiate
from lfdo_env.theory import first_order_bound, lyapunov, q_matrices, rate_bounds, second_order_bounds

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
    for c, f in zip(C, sc.follower_disturbances):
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
    # initial conditions: every estimate starts at zero (DESIGN.md convention)
    for k, v in paper.estimates.items():
        assert np.all(v[0] == 0), k
    np.testing.assert_allclose(paper.f[:, :, 0], paper.t[:, None] * C)


# ------------------------------------------------------------------ lemmas and theorems
@pytest.mark.parametrize("which", ["paper", "paper1"])
def test_lemma_u0_analysis_estimates_converge(which, request):
    """Lemma u0-analysis: every follower's estimate of u0 converges to u0."""
    tr = request.getfixturevalue(which)
    err = np.abs(tr.estimates["u0"][:, :, 0] - tr.u0[:, None, 0])
    assert err[0].max() == pytest.approx(2.0)  # u0(0) = -2, estimates start at 0
    # The convergence is asymptotic: d_i creeps up to w = sup|u0'| (from below), and the
    # short excursions near the peaks of |u0'| shrink window after window.
    windows = [err[(tr.t >= a) & (tr.t < a + 20)].max() for a in (20, 40, 60, 80)]
    assert all(b < a for a, b in zip(windows, windows[1:])), windows
    assert windows[-1] < 3e-3 * err[0].max()
    assert np.median(err[tr.t >= 50]) < 1e-12  # sliding: exactly u0 most of the time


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


def test_theorem2_part_a_leader_observers_stay_bounded(paper):
    """Part a): e_0vf' = Q1 e_0vf + l1, bounded; limit bound from P1."""
    e0v = paper.estimates["v0"][:, :, 0] - paper.v0[:, None, 0]
    e0f = paper.estimates["f0"][:, :, 0] - paper.f0[:, None, 0]
    e = np.concatenate([e0v, e0f], axis=1)
    p1 = lyapunov(q_matrices("paper")[0])
    lo, hi = np.linalg.eigvalsh(p1)[[0, -1]]
    limit = np.sqrt(2) * hi * hi / lo * rate_bounds("paper")["q0"]
    assert np.linalg.norm(e[-400:], axis=1).max() <= limit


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
    assert all(b < a for a, b in zip(windows, windows[1:])) and windows[-1] < 2e-3 * e[0]
    ramps = L.simulate("paper-first-order", k=2.0)
    assert np.linalg.norm(ramps.tracking_error[-1]) > 0.1


def test_second_order_bounds_hold_and_match_lyapunov(paper):
    q1, q2, q3 = q_matrices("paper")
    for q in (q1, q2, q3):
        p = lyapunov(q)
        np.testing.assert_allclose(p @ q + q.T @ p, -np.eye(10), atol=1e-9)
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
    delta, eps = second_order_bounds("paper")
    e = np.concatenate([paper.tracking_error[:, :, 0], paper.v[:, :, 0] - paper.v0], axis=1)
    norm = np.linalg.norm(e, axis=1)
    assert 0 < eps < delta and norm.max() <= delta and norm[-400:].max() <= eps


def test_rate_bounds_of_the_paper():
    r = rate_bounds("paper")
    assert r["w"] == pytest.approx(0.2 * np.pi)
    assert r["q0"] == pytest.approx(np.sqrt(5) * 0.1 * np.pi)
    assert r["q1"] == pytest.approx(np.linalg.norm(C))
    with pytest.raises(ValueError, match="leader_disturbance"):
        first_order_bound(L.get_scenario("paper-first-order", leader_disturbance=sg.step(1.0, 1.0)))


# ------------------------------------------------------------------ locality
def _rhs(y, sv, n=5, d=1, order=2, graph=None, seed=0):
    g = graph if graph is not None else L.make_graph("paper")
    idx, w = g.padded_neighbors
    cfg = np.zeros(kn.N_CFG)
    cfg[[kn.CFG_K, kn.CFG_L, kn.CFG_USE_U0, kn.CFG_USE_F0, kn.CFG_USE_F, kn.CFG_ALPHA]] = [0.5, 1, 1, 1, 1, 1]
    dy = np.zeros_like(y)
    u = np.zeros((n, d))
    ur = np.zeros((n, d))
    kn.rhs(y, sv, order, n, d, idx, w, g.leader_links.copy(), np.ones(n), cfg, np.zeros((n, d)), dy, u, ur)
    return dy, u


@pytest.mark.parametrize("order", [1, 2])
def test_locality_follower_uses_only_neighbours_and_leader_if_linked(order):
    """Follower 3 (index 2) of the paper ring hears followers 2 and 4 only, not the
    leader; changing followers 1 and 5 or the leader leaves its control and observer
    derivatives untouched, changing a neighbour does not."""
    n, d = 5, 1
    rng = np.random.default_rng(1)
    sl = kn.block_slices(n, d)
    y = rng.normal(size=kn.state_size(n, d))
    sv = rng.normal(size=(2 + n) * d)
    i, far, near = 2, (0, 4), 1
    own = [sl[b].start + i for b in ("x", "v", "uh", "d", "zv0", "zf0", "zv", "zf")]
    dy, u = _rhs(y, sv, order=order)

    def own_rows(dy_, u_):
        return np.concatenate([dy_[own], u_[i]])

    for j in far:
        y2 = y.copy()
        for b in ("x", "v", "uh", "d", "zv0", "zf0", "zv", "zf"):
            y2[sl[b].start + j] += 10.0
        sv2 = sv.copy()
        sv2[2 + j] += 10.0  # the non-neighbour's true disturbance
        np.testing.assert_array_equal(own_rows(*_rhs(y2, sv2, order=order)), own_rows(dy, u))
    # the leader: x0, v0, u0, f0 are invisible to follower 3 (b_3 = 0) except through
    # the plant rows of the leader itself
    y3 = y.copy()
    y3[sl["x0"]] += 5.0
    y3[sl["v0"]] += 5.0
    sv3 = sv.copy()
    sv3[:2] += 5.0
    np.testing.assert_array_equal(own_rows(*_rhs(y3, sv3, order=order)), own_rows(dy, u))
    # ...but follower 1 (linked to the leader) reacts to x0 and u0
    lead_rows = [sl[b].start for b in ("uh", "zf0" if order == 1 else "zv0")]
    assert not np.allclose(_rhs(y3, sv3, order=order)[0][lead_rows], dy[lead_rows])
    # a neighbour's shared estimate and position do matter
    for b in ("x", "uh", "zf0" if order == 1 else "zv0"):
        y4 = y.copy()
        y4[sl[b].start + near] += 1.0
        assert not np.allclose(own_rows(*_rhs(y4, sv, order=order)), own_rows(dy, u)), b


# ------------------------------------------------------------------ numerics
def test_accuracy_against_a_fifty_times_finer_step(paper):
    """Default settings stay within 0.05 of the same system on a 50x finer step."""
    fine = L.simulate("paper", substeps=50)
    assert np.abs(paper.x - fine.x).max() < 0.05
    assert np.abs(paper.x0 - fine.x0).max() < 1e-6


def test_adaptive_gains_stay_bounded_over_long_horizons():
    """DESIGN.md: every d_i within 50% of its value at 100 s, over 2000 s, all finite."""
    tr = L.simulate("paper", duration=2000.0)
    d = tr.estimates["gain"][:, :, 0]
    d100 = d[np.searchsorted(tr.t, 100.0)]
    assert np.all(np.isfinite(tr.x)) and np.all(np.isfinite(d))
    assert np.all(d[-1] <= 1.5 * d100) and np.all(d[-1] >= 0.5 * d100)
    # continuous time: d settles near 0.62 (DESIGN.md)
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


def test_threaded_batch_equals_serial_loop():
    """Batches of at least PARALLEL_MIN_ENVS run on numba's threads; same numbers."""
    E = kn.PARALLEL_MIN_ENVS + 3
    insts = [instantiate(_random_scenario(graph="random", graph_seed=e % 4), np.random.default_rng(e))
             for e in range(E)]
    batch = Batch(insts)
    singles = [Batch([inst]) for inst in insts]
    for _ in range(20):
        batch.step()
        for s in singles:
            s.step()
    np.testing.assert_array_equal(batch.y, np.concatenate([s.y for s in singles]))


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


def test_graph_presets_and_networkx():
    nx = pytest.importorskip("networkx")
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
        ok = kn._active_set_solve(uh, dd, u0n, n, idx, w, b, h, x, r, np.zeros((n, n)), np.zeros(n),
                                  np.zeros(n), np.zeros(n))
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
