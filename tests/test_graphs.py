"""Directed graphs, switching topologies, and the theory's refusal of what it does not
cover."""

import itertools
import re

import numpy as np
import pytest

import kernel_calls  # tests/kernel_calls.py
import lfdo_env as L
from lfdo_env.core import kernel as kn
from lfdo_env.core.graph import directed_preset, orient
from lfdo_env.core.simulate import record
from lfdo_env.core.system import Batch, instantiate
from lfdo_env.envs.families import Family, get_family
from lfdo_env.errors import ConfigError, GraphError


# -- directed graphs -------------------------------------------------------------------
def test_asymmetric_adjacency_without_directed_still_raises():
    a = np.zeros((3, 3))
    a[1, 0] = a[2, 1] = 1.0
    with pytest.raises(GraphError, match=r"^graph: adjacency must be symmetric"):
        L.make_graph(a)
    with pytest.raises(GraphError, match=r"^graph: adjacency must be symmetric"):
        L.get_scenario("paper", graph=a, x_init=np.zeros(4), v_init=None,
                       follower_disturbances=L.signals.ramp(0.1))
    g = L.make_graph(a, directed=True)
    assert g.directed and g.adjacency[1, 0] == 1.0 and g.adjacency[0, 1] == 0.0


def test_directed_reachability_follows_the_arrows_and_lists_the_unreached():
    # row i = what i hears. 2 hears 1, 3 hears 2: the chain from the leader-linked 1 reaches all
    a = np.zeros((3, 3))
    a[1, 0] = a[2, 1] = 1.0
    L.make_graph(a, directed=True)
    # reversed arrows (1 hears 2, 2 hears 3): nobody downstream of 1; undirected it would pass
    with pytest.raises(GraphError, match=r"^graph: .*directed spanning tree.*followers \[2, 3\]"):
        L.make_graph(a.T.copy(), directed=True)
    L.make_graph(a + a.T)
    # follower 3 only sends (2 hears 3), so it is unreached
    b = np.zeros((3, 3))
    b[1, 0] = b[1, 2] = 1.0
    with pytest.raises(GraphError, match=r"followers \[3\] \(1-based\)"):
        L.make_graph(b, directed=True)


def test_directed_h_matrix_and_spectrum():
    g = L.make_graph("line", 4, directed=True)
    a = np.zeros((4, 4))
    a[1, 0] = a[2, 1] = a[3, 2] = 1.0
    np.testing.assert_array_equal(g.adjacency, a)
    h = np.diag(a.sum(axis=1)) - a + np.diag([1.0, 0, 0, 0])  # in-degree Laplacian + B
    np.testing.assert_array_equal(g.h_matrix, h)
    np.testing.assert_allclose(g.eigenvalues, [1, 1, 1, 1])  # triangular, unit diagonal
    with pytest.raises(GraphError, match=r"^directed: lambda_min"):
        _ = g.lambda_min
    assert "directed=True" in repr(g) and g.edges() == [(1, 0), (2, 1), (3, 2)]
    # a digraph with a spanning tree: H is a nonsingular M-matrix (Re lambda > 0)
    for seed in range(30):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(2, 9))
        links = (rng.random(n) < 0.3).astype(float)
        links[rng.integers(n)] = 1.0
        g = L.make_graph("random", n, leader_links=links, seed=seed, directed=True)
        assert np.all(g.eigenvalues.real > 0)
        # directed + leader reach: orient() keeps every undirected edge in one direction
        und = L.make_graph("random", n, leader_links=links, seed=seed)
        assert np.count_nonzero(g.adjacency) == np.count_nonzero(und.adjacency) // 2


def test_directed_presets():
    ring = directed_preset("ring", 4, np.eye(4)[0])
    assert [tuple(r) for r in np.argwhere(ring)] == [(0, 3), (1, 0), (2, 1), (3, 2)]
    star = directed_preset("star", 4, np.eye(4)[0])
    assert [tuple(r) for r in np.argwhere(star)] == [(1, 0), (2, 0), (3, 0)]
    # a directed ring is strongly connected: any leader link reaches everyone
    L.make_graph("ring", 5, leader_links=np.eye(5)[3], directed=True)
    # a directed line is led from follower 1: a link at 3 leaves 1 and 2 unreached
    with pytest.raises(GraphError, match=r"followers \[1, 2\] \(1-based\)"):
        L.make_graph("line", 3, leader_links=[0, 0, 1], directed=True)
    # orient without an RNG: nearer the leader -> farther, deterministic
    und = L.make_graph("complete", 3).adjacency
    np.testing.assert_array_equal(orient(und, [1, 0, 0]), [[0, 0, 0], [1, 0, 0], [1, 1, 0]])
    # a symmetric adjacency read as directed is the same system as undirected, bitwise
    g = L.get_scenario("paper", directed=True)
    sym = L.get_scenario("paper", graph=L.make_graph("paper").adjacency, directed=True)
    assert sym.graph_obj.directed
    np.testing.assert_array_equal(L.simulate(sym, duration=5.0).x,
                                  L.simulate("paper", duration=5.0).x)
    assert g.graph_obj.directed


def test_directed_trajectories_follow_row_i_only():
    """In a digraph a follower's trajectory depends only on what it hears (upstream):
    the leader-linked follower 1 of a directed line hears nobody, so it moves the same
    whatever the others do; the symmetrised line differs."""
    line = L.get_scenario("paper", graph="line", directed=True, duration=20.0)
    t_dir = L.simulate(line)
    t_und = L.simulate(line.replace(directed=False))
    assert np.abs(t_dir.x - t_und.x).max() > 0.1
    # change what follower 3 hears (also 1): follower 1's and 2's motion unchanged, bitwise
    a = line.graph_obj.adjacency.copy()
    a[2, 0] = 0.5
    t_mod = L.simulate(line.replace(graph=a))
    np.testing.assert_array_equal(t_mod.x[:, :2], t_dir.x[:, :2])
    assert np.abs(t_mod.x[:, 2] - t_dir.x[:, 2]).max() > 1e-3
    # undirected, the same extra edge reaches back to follower 1
    au = line.replace(directed=False).graph_obj.adjacency.copy()
    au[2, 0] = au[0, 2] = 0.5
    t_umod = L.simulate(line.replace(directed=False, graph=au))
    assert np.abs(t_umod.x[:, 0] - t_und.x[:, 0]).max() > 1e-6


def _dense_implicit_step(h_mat, b, uh, dd, u0n, h):
    """Every solution of the implicit u0 step by enumerating the 3^N sign patterns
    (0: sliding, r_i = 0; +-1: x_i = uh_i - h r_i - h d_i s_i with sign(r_i) = s_i)."""
    n = len(uh)
    sols = []
    for pat in itertools.product((-1, 0, 1), repeat=n):
        m = np.zeros((n, n))
        v = np.zeros(n)
        for i, s in enumerate(pat):
            if s == 0:
                m[i] = h_mat[i]
                v[i] = b[i] * u0n
            else:
                m[i] = h * h_mat[i]
                m[i, i] += 1.0
                v[i] = uh[i] + h * b[i] * u0n - h * dd[i] * s
        x = np.linalg.solve(m, v)
        r = h_mat @ x - b * u0n
        ok = all((abs(uh[i] - x[i]) <= h * dd[i] * (1 + 1e-9) + 1e-12) if s == 0
                 else (r[i] * s > 0) for i, s in enumerate(pat))
        if ok:
            sols.append(x)
    return sols


def _u0_step(g, uh, dd, u0_now, u0_next, h, force):
    return kernel_calls.u0_step(g, uh, dd, u0_now, u0_next, h, force)[0]


def test_implicit_u0_step_on_digraphs_matches_a_dense_reference():
    """H = L + B of a digraph with a spanning tree is a nonsingular M-matrix (row
    diagonally dominant, weakly chained): the active-set solve (no pivoting) and the
    Gauss-Seidel fallback (capped, so it terminates) both reach the dense solution."""
    rng = np.random.default_rng(11)
    for trial in range(60):
        n = int(rng.integers(2, 6))
        links = (rng.random(n) < 0.3).astype(float)
        links[rng.integers(n)] = 1.0
        g = L.make_graph("random", n, leader_links=links, seed=trial, directed=True)
        h = float(rng.choice([0.0125, 0.05, 0.5]))
        u0, u0n = rng.normal(size=2)
        uh = u0n + rng.normal(scale=rng.choice([1e-3, 0.1, 2.0]), size=n)
        dd = rng.uniform(0, 2, size=n)
        ref = _dense_implicit_step(g.h_matrix, g.leader_links, uh, dd, u0n, h)
        assert ref, "the dense enumeration found no solution"
        for sol in ref[1:]:
            np.testing.assert_allclose(sol, ref[0], atol=1e-9)  # unique
        np.testing.assert_allclose(_u0_step(g, uh, dd, u0, u0n, h, False), ref[0], atol=1e-9)
        np.testing.assert_allclose(_u0_step(g, uh, dd, u0, u0n, h, True), ref[0], atol=1e-9)


# -- switching topologies ---------------------------------------------------------------
def _active(batch, e, graphs):
    """Index of the graph in the bundle of slot e (neighbours, weights and leader links)."""
    hits = []
    for j, g in enumerate(graphs):
        idx, w = g.padded_neighbors
        k = idx.shape[1]
        if (np.array_equal(batch.nbr_idx[e, :, :k], idx)
                and np.array_equal(batch.nbr_w[e, :, :k], w)
                and not batch.nbr_w[e, :, k:].any() and np.array_equal(batch.b[e], g.leader_links)):
            hits.append(j)
    assert len(hits) == 1, hits
    return hits[0]


SWITCH = dict(switching=["line", {"graph": "star", "leader_links": [0, 1, 0, 0, 1]}],
              switching_dwell=0.15)


def test_cyclic_switching_honours_the_dwell_exactly():
    sc = L.get_scenario("paper", duration=3.0, **SWITCH)
    assert sc.dwell_steps == 3 and len(sc.graphs) == 3
    assert sc.graphs[2].leader_links.tolist() == [0, 1, 0, 0, 1]
    assert sc.graphs[1].leader_links.tolist() == [1, 0, 0, 0, 0]  # shares the scenario's
    batch = Batch([instantiate(sc)])
    seen = []
    for _k in range(sc.n_steps):
        seen.append(_active(batch, 0, sc.graphs))
        batch.step()
    assert seen == [(k // 3) % 3 for k in range(sc.n_steps)]
    # reset_state goes back to graph 0
    batch.reset_state(0)
    assert _active(batch, 0, sc.graphs) == 0


def test_switching_changes_the_trajectory_only_after_the_first_switch():
    sc = L.get_scenario("paper", duration=10.0, **SWITCH)
    fixed = L.simulate(sc.replace(switching=None, switching_dwell=None))
    sw = L.simulate(sc)
    # step k uses the graph at its start: states up to t = dwell (index 3) are identical
    np.testing.assert_array_equal(sw.x[:4], fixed.x[:4])
    assert not np.array_equal(sw.x[4], fixed.x[4])
    assert np.abs(sw.x - fixed.x).max() > 0.1


@pytest.mark.parametrize("order, dim", [(1, 1), (2, 1), (2, 2)])
def test_leader_link_switch_keeps_the_leader_estimates_continuous(order, dim):
    """hat = z + b_i x0 (hat f0 in first order, hat v0 in second): at a switch of b_i the
    batch re-bases z, so the estimate rebuilt from the new bundle equals the one the kernel
    output at the end of the step (with the old b). The leader starts at x0 = 10, where a
    missing re-base would jump by 10 b."""
    x_init = np.array([[10, 3, 0, -2, 1, -1], [-7, 1, 2, 3, 4, 5]][:dim], float).T
    sc = L.get_scenario("paper", duration=2.0, order=order, dim=dim, x_init=x_init,
                        v_init=None, **SWITCH)
    batch = Batch([instantiate(sc)])
    sl = batch.slices
    for _k in range(6):
        b_old = batch.b[0].copy()
        batch.step()
        x0 = batch.y[0, sl["x0"]]
        if order == 1:
            rebuilt = batch.y[0, sl["zf0"]].reshape(5, dim) + batch.b[0][:, None] * x0
            np.testing.assert_allclose(rebuilt, batch.out[0, kn.OUT_F0], rtol=0, atol=1e-12)
        else:
            rebuilt = batch.y[0, sl["zv0"]].reshape(5, dim) + batch.b[0][:, None] * x0
            np.testing.assert_allclose(rebuilt, batch.out[0, kn.OUT_V0], rtol=0, atol=1e-12)
    assert not np.array_equal(b_old, batch.b[0])  # after step 6: the star's leader links


def test_random_switching_is_seeded_and_draws_nothing_when_off():
    sc = L.get_scenario("paper", duration=10.0, switching_mode="random", **SWITCH)
    a, b = instantiate(sc, np.random.default_rng(1)), instantiate(sc, np.random.default_rng(1))
    np.testing.assert_array_equal(a.schedule, b.schedule)
    assert len(a.schedule) == -(-sc.n_steps // sc.dwell_steps)
    assert set(a.schedule.tolist()) == {0, 1, 2}
    c = instantiate(sc, np.random.default_rng(2))
    assert not np.array_equal(a.schedule, c.schedule)
    np.testing.assert_array_equal(L.simulate(sc, seed=1).x, L.simulate(sc, seed=1).x)
    assert not np.array_equal(L.simulate(sc, seed=1).x, L.simulate(sc, seed=2).x)
    # the bundle follows the drawn schedule
    batch = Batch([a])
    for k in range(sc.n_steps):
        assert _active(batch, 0, sc.graphs) == a.schedule[k // sc.dwell_steps]
        batch.step()
    # switching off (and cyclic switching) consume no randomness
    states = []
    for s in (sc.replace(switching=None, switching_dwell=None, switching_mode="cycle"),
              sc.replace(switching_mode="cycle")):
        rng = np.random.default_rng(5)
        instantiate(s, rng)
        states.append(rng.random())
    assert states[0] == states[1]
    rng = np.random.default_rng(5)
    instantiate(sc, rng)
    assert rng.random() != states[0]


@pytest.mark.parametrize("n_envs", [3, 12])
def test_switching_batched_equals_looped(n_envs, small_batches_threaded):
    """Slots with different schedules (and one without switching) in one batch (threaded
    for 12 envs) step exactly as each alone (serial)."""
    sc = L.get_scenario("paper", duration=4.0, switching_mode="random", **SWITCH)
    scs = [sc if e % 3 else sc.replace(switching=None, switching_dwell=None) for e in range(n_envs)]
    insts = [instantiate(s, np.random.default_rng(e)) for e, s in enumerate(scs)]
    together = record(Batch(insts), sc.n_steps)
    for e, inst in enumerate(insts):
        alone = record(Batch([inst]), sc.n_steps)[0]
        np.testing.assert_array_equal(together[e].x, alone.x)
        np.testing.assert_array_equal(together[e].estimates["u0"], alone.estimates["u0"])


def test_set_instance_switching_then_fixed():
    sc = L.get_scenario("paper", duration=2.0, **SWITCH)
    batch = Batch([instantiate(sc), instantiate(sc)])
    for _ in range(4):
        batch.step()
    assert _active(batch, 0, sc.graphs) == 1
    fixed = sc.replace(switching=None, switching_dwell=None, graph="complete")
    batch.set_instance(0, instantiate(fixed))
    for _ in range(7):
        batch.step()
    assert _active(batch, 0, fixed.graphs) == 0  # a fixed slot is left alone
    assert _active(batch, 1, sc.graphs) == (11 // 3) % 3


def test_per_graph_reachability_names_the_index():
    cut = L.make_graph("line", 5).adjacency.copy()
    cut[2, 3] = cut[3, 2] = 0.0  # followers 4, 5 cut off
    with pytest.raises(GraphError, match=r"^switching\[1\]: graph: the leader is not globally "
                                         r"reachable.*followers \[4, 5\]"):
        L.get_scenario("paper", switching=["star", cut], switching_dwell=1.0)
    with pytest.raises(GraphError, match=r"^switching\[0\]: leader_links"):
        L.get_scenario("paper", switching=[{"graph": "star", "leader_links": np.zeros(5)}],
                       switching_dwell=1.0)
    # directed applies to every graph of the set
    with pytest.raises(GraphError,
                       match=r"^switching\[0\]: .*directed spanning tree.*\[1, 2, 3, 4\]"):
        L.get_scenario("paper", directed=True, switching=[
            {"graph": "line", "leader_links": [0, 0, 0, 0, 1]}], switching_dwell=1.0)


@pytest.mark.parametrize("overrides, field", [
    (dict(switching=["line"], switching_dwell=-1.0), "switching_dwell"),
    (dict(switching=["line"], switching_dwell=float("nan")), "switching_dwell"),
    (dict(switching=["line"]), "switching_dwell"),
    (dict(switching=["line"], switching_dwell=0.07), "switching_dwell"),  # not k * dt
    (dict(switching_dwell=1.0), "switching_dwell"),  # without switching
    (dict(switching=["line"], switching_dwell=0.05, switching_mode="random",
          duration=0.05 * 200_000), "switching_dwell"),  # more than MAX_SWITCH_PERIODS
    (dict(switching=[], switching_dwell=1.0), "switching"),
    (dict(switching="line", switching_dwell=1.0), "switching"),
    (dict(switching=[L.make_graph("ring", 4)], switching_dwell=1.0), r"switching\[0\]"),
    (dict(switching=["line", np.full((5, 5), np.nan)], switching_dwell=1.0), r"switching\[1\]"),
    (dict(switching=[{"adjacency": "line"}], switching_dwell=1.0), r"switching\[0\]"),
    (dict(switching=["line"], switching_dwell=1.0, switching_mode="shuffle"), "switching_mode"),
    (dict(directed="yes"), "directed"),
    (dict(directed=1), "directed"),
])
def test_bad_axes_input_names_the_field(overrides, field):
    with pytest.raises(ConfigError, match=rf"^{field}: "):
        L.get_scenario("paper", **overrides)


# -- theory refuses what it does not cover ---------------------------------------------
THEORY = [lambda s: L.theory.first_order_bound(s.replace(order=1, v_init=None)),
          lambda s: L.theory.first_order_bound(s.replace(order=1, v_init=None), transient=True),
          L.theory.second_order_bounds, L.theory.u0_error_bound, L.theory.rate_bounds,
          L.theory.q_matrices]


@pytest.mark.parametrize("fn", THEORY)
def test_theory_refuses_directed_and_switching(fn):
    fn(L.get_scenario("paper"))  # the paper's own scenario is covered
    with pytest.raises(ConfigError, match=r"^directed: .*outside the paper's assumptions"):
        fn(L.get_scenario("paper", directed=True))
    with pytest.raises(ConfigError, match=r"^switching: .*outside the paper's assumptions"):
        fn(L.get_scenario("paper", switching=["line"], switching_dwell=1.0))


@pytest.mark.parametrize("field, value, ok", [
    ("delay", 0.1, 0.0), ("packet_loss", 0.2, 0.0), ("noise_std", {"relative": 0.01}, 0.0),
    ("input_gain", [1.0, 0.8, 1.0, 1.0, 1.0], 1.0)])
def test_theory_refuses_the_other_axes(field, value, ok):
    """Every axis of the axes table that breaks an assumption of the paper's theorems is
    refused with its field named; at its off value the bounds apply."""
    L.theory.second_order_bounds(L.get_scenario("paper", duration=100.0, **{field: ok}))
    sc = L.get_scenario("paper", duration=100.0, **{field: value})
    with pytest.raises(ConfigError, match=rf"^{field}: .*outside the paper's assumptions"):
        L.theory.second_order_bounds(sc)
    with pytest.raises(ConfigError, match=rf"^{field}: "):
        L.theory.check_assumptions(sc)


def test_every_axis_that_breaks_an_assumption_is_refused():
    """The theory's refusals are derived from the axes table: each axis with an
    assumption, switched on alone, is refused naming its field; the remedy (an option of
    the controller, no assumption) is not; an attack's parameters alone switch nothing
    on (and break nothing)."""
    import re

    from lfdo_env.core.axes import AXES

    on = {"noise_std": 0.1, "delay": 0.05, "packet_loss": 0.1, "input_gain": 0.8,
          "gain_dead_zone": 0.1, "gain_leak": 0.1, "attack_fraction": 0.2, "byzantine": 1,
          "follower_dynamics": "pendulum", "input_limit": 50.0, "anti_windup": True}
    params = {"attack_mode": "ramp", "attack_magnitude": 2.0, "attack_start": 1.0,
              "byzantine_mode": "random", "byzantine_magnitude": 0.5}
    assert set(on) | set(params) == {ax.field for ax in AXES}
    for ax in AXES:
        if ax.field in params:
            sc = L.get_scenario("paper", **{ax.field: params[ax.field]})
            assert not sc.axes_on and ax.assumption is None
            L.theory.check_assumptions(sc)
            continue
        sc = L.get_scenario("paper", **{ax.field: on[ax.field]})
        assert sc.axes_on
        if ax.assumption is None:
            L.theory.check_assumptions(sc)
        else:
            with pytest.raises(ConfigError, match=rf"^{ax.field}: .*{re.escape(ax.assumption)}"):
                L.theory.check_assumptions(sc)


# -- families ---------------------------------------------------------------------------
# (family, seed) -> rng.random() after sample + instantiate, sum of x_init, edges, links:
# computed on the main branch before these axes existed
MAIN = {("train", 0): (0.5540905021732678, 0.3866960787552347,
                       [(0, 2), (1, 2), (1, 3), (2, 3), (2, 4)], [0, 0, 0, 1, 1]),
        ("train", 7): (0.17940602756714652, 5.31816377449974,
                       [(0, 2), (0, 4), (1, 2), (1, 3), (2, 3), (3, 4)], [0, 0, 1, 0, 0]),
        ("ood-large", 7): (0.06421200016610362, 7.0308254773047985, None, None)}


@pytest.mark.parametrize("key", list(MAIN))
def test_train_draws_are_bitwise_todays(key):
    fam, seed = key
    rng = np.random.default_rng(seed)
    sc = get_family(fam).sample(rng, L.get_scenario("paper"))
    instantiate(sc, rng)
    after, x_sum, edges, links = MAIN[key]
    assert rng.random() == after
    assert float(sc.x_init_arr.sum()) == x_sum
    assert not sc.directed and sc.switching is None
    if edges is not None:
        assert sc.graph_obj.edges() == edges and sc.graph_obj.leader_links.tolist() == links


# the draws of DRAW_VERSION 1's directed and switching families, still available as
# Family options (``directed=True``: orient; ``switching`` with the "random" mode); the
# shipped families of version 2 are tested in tests/test_recalibration.py
ORIENTED = Family("oriented", directed=True)
RANDOM_SWITCHING = Family("random-switching", switching=3)


def test_directed_and_switching_families():
    base = L.get_scenario("paper", duration=5.0)
    for seed in range(10):
        train = get_family("train").sample(np.random.default_rng(seed), base)
        d = ORIENTED.sample(np.random.default_rng(seed), base)
        s = RANDOM_SWITCHING.sample(np.random.default_rng(seed), base)
        assert d.directed and d.switching is None
        assert s.switching_mode == "random" and len(s.graphs) == 4
        assert 1.0 <= s.switching_dwell <= 5.0
        assert s.dwell_steps * s.dt == pytest.approx(s.switching_dwell)
        # the axes' draws come after train's: same signals' first graph and initial states
        for sc in (d, s):
            np.testing.assert_array_equal(sc.x_init_arr, train.x_init_arr)
        np.testing.assert_array_equal(s.graph_obj.adjacency, train.graph_obj.adjacency)
        und = d.graph_obj.adjacency + d.graph_obj.adjacency.T
        np.testing.assert_array_equal(und, train.graph_obj.adjacency)  # one direction per edge
        for sc in (d, s):
            assert not L.simulate(sc, seed=seed).diverged


def test_envs_follow_the_switch():
    env = L.make_env("paper", family=RANDOM_SWITCHING)
    env.reset(seed=3)
    batch = env.batch
    inst = batch.instances[0]
    sc = inst.scenario
    seen = []
    for _k in range(3 * sc.dwell_steps):
        seen.append(_active(batch, 0, sc.graphs))
        env.step({a: np.zeros(env.action_space(a).shape) for a in env.agents})
    assert seen == [inst.schedule[k // sc.dwell_steps] for k in range(3 * sc.dwell_steps)]
    env = L.make_env("paper", family="directed")
    env.reset(seed=3)
    assert env.batch.instances[0].graph.directed


def test_a_directed_graph_object_makes_the_scenario_directed():
    g = L.make_graph("line", 5, directed=True)
    sc = L.get_scenario("paper", graph=g)
    assert sc.directed
    with pytest.raises(ConfigError, match=r"^directed: "):
        L.theory.second_order_bounds(sc)
    with pytest.raises(GraphError, match=r"^switching\[0\]: a directed Graph"):
        L.get_scenario("paper", switching=[g], switching_dwell=1.0)


@pytest.mark.parametrize("overrides, field", [
    (dict(directed=True), "directed"), (dict(switching=["line"], switching_dwell=1.0), "switching"),
    (dict(switching_mode="random"), "switching_mode")])
def test_families_own_the_graph_axes(overrides, field):
    with pytest.raises(ConfigError, match=rf"^{field}: is drawn by family 'train'"):
        L.make_env("paper", family="train", **overrides)


def test_directed_reachability_matches_a_matrix_closure():
    """The unreached followers the error lists are exactly those no power of the
    'hears' matrix connects to a leader link (an independent check of the graph search)."""
    rng = np.random.default_rng(3)
    refused = accepted = 0
    for _ in range(200):
        n = int(rng.integers(2, 8))
        a = (rng.random((n, n)) < 0.25).astype(float)
        np.fill_diagonal(a, 0.0)
        links = np.zeros(n)
        links[rng.integers(n)] = 1.0
        # reached_k = followers with a chain of length <= k from a leader link
        reached = links > 0
        for _ in range(n):
            reached = reached | ((a > 0) @ reached)
        unreached = [int(i) + 1 for i in np.flatnonzero(~reached)]
        if unreached:
            refused += 1
            with pytest.raises(GraphError, match=rf"followers {re.escape(str(unreached))} "):
                L.make_graph(a, leader_links=links, directed=True)
        else:
            accepted += 1
            assert np.all(L.make_graph(a, leader_links=links, directed=True).eigenvalues.real > 0)
    assert refused > 20 and accepted > 20


def test_a_switch_keeps_what_each_receiver_last_heard_from_the_neighbours_it_still_hears():
    """Delayed/lossy messages are held per neighbour slot; a switch re-lists the slots, so
    the held values must move with their sender (a new link starts with nothing heard)."""
    import lfdo_env as L
    from lfdo_env.core.system import Batch, instantiate

    sc = L.get_scenario("paper", switching=["star"], switching_dwell=0.05,
                        switching_mode="cycle", packet_loss=0.5, duration=1.0)
    b = Batch([instantiate(sc, np.random.default_rng(0))])
    before_idx, before_w = b.nbr_idx[0].copy(), b.nbr_w[0].copy()
    heard = {}
    for i in range(b.n):
        for q in range(before_idx.shape[1]):
            if before_w[i, q] != 0.0:
                j = int(before_idx[i, q])
                heard[i, j] = 1000.0 * i + j + 1
                b.rx[0, i, q] = heard[i, j]
    b.step_idx[0] += 1  # the next dwell: the other graph
    b._sync_graphs()
    idx, w = b.nbr_idx[0], b.nbr_w[0]
    assert not np.array_equal(idx, before_idx)
    kept = new = 0
    for i in range(b.n):
        for q in range(idx.shape[1]):
            if w[i, q] == 0.0:
                continue
            j = int(idx[i, q])
            if (i, j) in heard:
                kept += 1
                assert np.all(b.rx[0, i, q] == heard[i, j])
            else:
                new += 1
                assert np.all(b.rx[0, i, q] == 0.0)
    assert kept and new
