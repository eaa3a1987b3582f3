"""The recalibrated families of DRAW_VERSION 2 (issue 22): each draw has what its name
says (general digraphs, adversarial fast switching, noise as an SNR, compound = the
hardest settings), the deprecated ``hard`` alias, and the per-episode descriptors."""

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env.core.graph import Graph, _reachable, random_digraph
from lfdo_env.core.system import Batch, instantiate, worst_graph
from lfdo_env.envs.families import (
    ALIASES,
    CHANNEL_SCALE,
    DESCRIPTOR_COLUMNS,
    FAMILIES,
    episode_descriptors,
    get_family,
    snr_noise,
)
from lfdo_env.errors import ConfigError

BASE = L.get_scenario("paper")
CHANNELS = ("position", "relative", "leader_input")


def _has_cycle(a) -> bool:
    """A digraph has a directed cycle iff its adjacency is not nilpotent."""
    n = a.shape[0]
    return bool(np.linalg.matrix_power((a > 0).astype(float), n).any())


def test_directed_draws_general_digraphs_with_cycles_and_complex_spectra():
    fam = get_family("directed")
    complex_, real_ = 0, 0
    for seed in range(100):
        sc = fam.sample(np.random.default_rng(seed), BASE)
        g = sc.graph_obj
        assert sc.directed and g.directed
        a = g.adjacency
        assert _has_cycle(a)  # not a cascade
        assert not np.allclose(a, a.T)
        assert _reachable(a, g.leader_links) == set(range(g.n))  # a spanning tree from the leader
        w = np.concatenate([a[a > 0], g.leader_links[g.leader_links > 0]])
        assert np.all((0.2 <= w) & (w <= 1.0))  # digraph_weights
        ev = g.eigenvalues
        assert np.all(ev.real > 0)  # a nonsingular M-matrix
        d = episode_descriptors(sc)
        assert d["lambda_min_re"] == pytest.approx(ev.real.min())
        if np.abs(ev.imag).max() > 1e-9:
            complex_ += 1
            assert d["lambda_max_angle"] > 0
        else:
            real_ += 1
    assert complex_ >= 30 and real_ >= 1  # complex spectra are common, not the only case


def test_random_digraph_draws_in_the_documented_order():
    rng = np.random.default_rng(3)
    a, b = random_digraph(6, rng, 0.0)
    ref = np.random.default_rng(3)
    perm = ref.permutation(6)
    assert b[perm[0]] == 1.0 and b.sum() == 1.0
    for k in range(1, 6):
        assert a[perm[k], perm[ref.integers(0, k)]] == 1.0
    assert a[perm[0], perm[5]] == 1.0  # the arc that closes a cycle
    assert a.sum() == 6  # arc_prob 0: the tree and the closing arc only
    ref.random((6, 6))
    assert rng.random() == ref.random()  # the same calls, nothing more
    Graph(a, b, directed=True)  # valid


def test_switching_family_is_fast_and_adversarial():
    fam = get_family("switching")
    for seed in range(20):
        sc = fam.sample(np.random.default_rng(seed), BASE)
        assert sc.switching_mode == "adversarial" and len(sc.graphs) == 4
        assert 0.1 - 1e-12 <= sc.switching_dwell <= 0.5 + 1e-12
        for g in sc.graphs:
            assert g.leader_links.sum() == 1.0  # one leader link per graph


def _two_graph_scenario(**kw):
    # graph 0: a line led from follower 1; graph 1: the same line led from follower 5
    return L.get_scenario(
        "paper", graph="line", leader_links=[1, 0, 0, 0, 0],
        switching=[{"graph": "line", "leader_links": [0, 0, 0, 0, 1]}], switching_dwell=0.1,
        switching_mode="adversarial", duration=1.0, **kw)


def test_worst_graph_is_the_argmin_of_the_coupling_on_the_errors():
    sc = _two_graph_scenario()
    g0, g1 = sc.graphs
    e = np.array([[2.0], [0.0], [0.0], [0.0], [0.0]])  # only follower 1 off: graph 0 pulls
    assert worst_graph(sc.graphs, e) == 1
    e = np.array([[0.0], [0.0], [0.0], [0.0], [2.0]])
    assert worst_graph(sc.graphs, e) == 0
    assert worst_graph(sc.graphs, np.zeros((5, 1))) == 0  # ties: the lowest index
    rng = np.random.default_rng(0)
    for _ in range(20):
        e = rng.normal(size=(5, 2))
        score = [float(np.sum(e * (g.h_matrix @ e))) for g in (g0, g1)]
        assert worst_graph(sc.graphs, e) == int(np.argmin(score))


def test_adversarial_switching_picks_the_worst_graph_at_each_boundary():
    """At every dwell boundary the batch switches to worst_graph of the state there; in
    between the graph holds. Period 0's graph is the initial state's (instantiate)."""
    sc = _two_graph_scenario(x_init=[0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
                             v_init=[0.0, 0.0, 0.0, 0.0, 0.0, -10.0])
    inst = instantiate(sc, np.random.default_rng(0))
    assert inst.schedule[0] == 1  # follower 1 is off at t = 0: the graph that ignores it
    b = Batch([inst])
    seen = set()
    for _k in range(sc.n_steps):
        step = int(b.step_idx[0])
        if step % sc.dwell_steps == 0:
            e = b.block("x")[0] - b.block("x0")[0][None]
            want = worst_graph(sc.graphs, e) if step else inst.schedule[0]
            assert b._sw["cur"][0] == want, step
            np.testing.assert_array_equal(b.b[0], sc.graphs[want].leader_links)
            seen.add(int(want))
        b.step()
    assert seen == {0, 1}  # it does switch


def test_adversarial_switching_draws_nothing():
    sc = _two_graph_scenario()
    r1, r2 = np.random.default_rng(5), np.random.default_rng(5)
    instantiate(sc, r1)
    instantiate(sc.replace(switching_mode="cycle"), r2)
    assert r1.random() == r2.random()


def test_bad_switching_mode_names_the_field():
    with pytest.raises(ConfigError, match="^switching_mode:.*adversarial"):
        L.get_scenario("paper", switching=["line"], switching_dwell=1.0, switching_mode="worst")


def test_noise_is_drawn_as_an_snr_and_recorded_absolute():
    fam = get_family("noisy")
    for seed in range(20):
        sc = fam.sample(np.random.default_rng(seed), BASE)
        # the SNR is the family's last draw: replay train's draws, then draw it
        rng = np.random.default_rng(seed)
        get_family("train").sample(rng, BASE)
        snr = float(rng.uniform(*fam.noise_snr))
        assert fam.noise_snr[0] <= snr <= fam.noise_snr[1]
        assert sc.noise_vec.tolist() == [CHANNEL_SCALE[c] / snr for c in CHANNELS]
        d = episode_descriptors(sc)
        for c in CHANNELS:
            assert d[f"snr_{c}"] == pytest.approx(snr, rel=1e-12)
    assert snr_noise(10.0) == {c: CHANNEL_SCALE[c] / 10.0 for c in CHANNELS}


def test_descriptors_of_a_clean_undirected_scenario():
    d = episode_descriptors(BASE)
    assert tuple(d) == DESCRIPTOR_COLUMNS
    assert d["lambda_min_re"] == pytest.approx(BASE.graph_obj.lambda_min)
    assert d["lambda_max_angle"] == 0.0
    assert all(d[f"snr_{c}"] == np.inf for c in CHANNELS) and d["snr_min"] == np.inf


def _hard_end(name, field, hard_low):
    """compound's range of ``field`` lies in the hardest half of family ``name``'s."""
    lo, hi = getattr(FAMILIES[name], field)
    clo, chi = getattr(FAMILIES["compound"], field)
    mid = (lo + hi) / 2
    assert lo <= clo <= chi <= hi, field
    assert (chi <= mid) if hard_low else (clo >= mid), field


def test_compound_is_the_intersection_of_the_hardest_settings():
    c = FAMILIES["compound"]
    d, s = FAMILIES["directed"], FAMILIES["switching"]
    assert (c.digraph, c.digraph_weights) == (d.digraph, d.digraph_weights)
    assert c.switching == s.switching and c.switching_mode == "adversarial"
    _hard_end("switching", "dwell_range", hard_low=True)
    _hard_end("noisy", "noise_snr", hard_low=True)
    _hard_end("delayed", "delay_steps", hard_low=False)
    _hard_end("delayed", "loss_range", hard_low=False)
    _hard_end("uncertain-gain", "gain_range", hard_low=True)
    sc = c.sample(np.random.default_rng(0), BASE)
    assert sc.directed and sc.switching_mode == "adversarial" and sc.delay_steps >= 5
    assert all(g.directed for g in sc.graphs)


def test_hard_is_a_deprecated_alias_of_compound():
    assert ALIASES == {"hard": "compound"}
    assert get_family("hard") is FAMILIES["compound"]
    assert "hard" not in L.list_families() and "compound" in L.list_families()
    mix = get_family("train+hard")  # the shipped robust models' metadata
    assert mix.name == "train+compound"
    with pytest.raises(ConfigError, match="^family:.*twice"):
        get_family("compound+hard")
    env = L.make_env(family="train+hard", duration=0.5)
    env.reset(seed=0)
    assert env.scenario.name in ("paper/train", "paper/compound")


def test_list_families_is_exported_and_names_every_family():
    assert L.list_families() == sorted(FAMILIES)
    assert {"noisy", "delayed", "switching", "directed", "uncertain-gain", "compound",
            "attack-links", "attack-ramp", "byzantine", "nonlinear"} <= set(L.list_families())


def test_the_calibration_table_is_rendered_from_its_data():
    """docs/robustness.md's calibration table is examples/family_calibration.py's rendering
    of docs/data/families.json, which was measured at this draw version on dev seeds."""
    import importlib.util
    import json
    from pathlib import Path

    from lfdo_env.envs.fastdraw import DRAW_VERSION

    path = Path(__file__).resolve().parent.parent / "examples" / "family_calibration.py"
    spec = importlib.util.spec_from_file_location("family_calibration", path)
    cal = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cal)
    res = json.loads(cal.DATA.read_text())
    assert res["draw_version"] == DRAW_VERSION and res["seeds"].startswith("HELDOUT_SEEDS[:")
    assert cal.render(check=True) == 0
    assert set(res["families"]) == {"heldout"} | set(cal.ROBUST)
