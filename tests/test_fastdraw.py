"""The compiled family resets (lfdo_env/envs/fastdraw.py) against the reference path
(``Family.sample`` + ``instantiate`` per environment, ``batched.FAST_RESETS = False``):
bitwise the same draws, batch arrays, observations and Scenario/Instance objects."""

import numpy as np
import pytest

import lfdo_env.envs.batched as bm
from lfdo_env.core import kernel as kn
from lfdo_env.core.scenario import get_scenario
from lfdo_env.core.system import instantiate
from lfdo_env.envs.families import FAMILIES, Family, get_family
from lfdo_env.envs.fastdraw import Draws, LazyList

# not the delay ring ``msg``: its length follows the largest delay ever held, including
# the unseeded draws at construction, and so does where old messages sit; what a follower
# received (``rx``) and everything computed from it is compared
ARRAYS = ("y", "step_idx", "nbr_idx", "nbr_w", "b", "tau", "cfg", "gain", "noise_seed", "sig",
          "out", "rx", "nz", "atk", "gdyn", "inj")


def _snapshot(benv) -> dict:
    b = benv.batch
    out = {k: getattr(b, k).copy() for k in ARRAYS}
    out.update(obs=benv.feats.obs.copy(), rew=benv.feats.rew.copy(),
               n_steps=benv.n_steps.copy(), duration=benv.feats.duration.copy(),
               axes=sorted(b._axes_slots), sw_envs=b._sw_envs.tolist())
    for e in b._sw_envs.tolist():
        p = int(b._sw["plen"][e])
        out[f"sw{e}"] = (b._sw["sched"][e, :p].tolist(), int(b._sw["dwell"][e]),
                         int(b._sw["cur"][e]))
    return out


def _unpad(arr):
    """``arr`` (E, N, K, ...) cut to its last neighbour slot that is not all zeros."""
    used = [q for q in range(arr.shape[2]) if arr[:, :, q].any()]
    return arr[:, :, : (max(used) + 1 if used else 1)]


def _scenario_key(sc) -> tuple:
    return (sc.name, sc.n, sc.dim, sc.k, sc.l, sc.delay, sc.packet_loss, repr(sc.noise_std),
            sc.directed, sc.switching_dwell, sc.switching_mode, sc.n_steps,
            [(g.adjacency.tolist(), g.leader_links.tolist()) for g in sc.graphs],
            sc.x_init_arr.tolist(), sc.v_init_arr.tolist(), sc.input_gain_vec.tolist(),
            [repr(s) for s in (sc.leader_input, sc.leader_disturbance)
             + tuple(sc.follower_disturbances)],
            [float(s.terms[1].rate) for s in sc.follower_disturbances],
            sc.attack_fraction, sc.attack_mode, sc.attack_magnitude, sc.attack_start,
            sc.byzantine, sc.byzantine_mode, sc.byzantine_magnitude,
            repr(sc.follower_dynamics), sc.axis_value("follower_dynamics").tolist())


def _instance_key(inst) -> tuple:
    return ([(s.const.tolist(), s.slope.tolist(), repr(s),
              [(a.tolist(), w, p.tolist()) for a, w, p in s.sines]) for s in inst.signals],
            inst.noise_seed, None if inst.schedule is None else inst.schedule.tolist(),
            inst.graph.adjacency.tolist(), inst.graph.leader_links.tolist(),
            None if inst.attack is None else inst.attack.tolist())


def _run(monkeypatch, fast: bool, family: str, order: int = 2, dim: int = 1, **over):
    """Reset 5 envs with a seed, step with resets of some envs between steps; every
    state snapshot, then every env's Scenario and Instance."""
    monkeypatch.setattr(bm, "FAST_RESETS", fast)
    scenario = "paper" if order == 2 else "paper-first-order"
    benv = bm.BatchedEnv(scenario, num_envs=5, family=family, duration=3.0, dim=dim, **over)
    from lfdo_env.envs.fastdraw import _params

    fam = get_family(family)
    compiled = all(_params(f, benv.base_scenario) is not None  # else the reference path
                   for f in getattr(fam, "members", (fam,)))
    assert (benv._fast is not None) == (fast and compiled)
    benv.reset(seeds=17)
    snaps = [_snapshot(benv)]
    act = np.linspace(-0.5, 0.5, 5 * benv.n * benv.dim).reshape(5, benv.n, benv.dim)
    for t in range(25):
        benv.step(act)
        if t % 6 == 2:
            benv.reset_envs([3, 0])
        snaps.append(_snapshot(benv))
    return (snaps, [_scenario_key(s) for s in benv.scenarios],
            [_instance_key(benv.batch.instances[e]) for e in range(5)])


@pytest.mark.parametrize("family", sorted(FAMILIES) + ["train+delayed+uncertain-gain"])
def test_fast_resets_equal_reference(monkeypatch, family):
    (s1, c1, i1), (s2, c2, i2) = (_run(monkeypatch, f, family) for f in (True, False))
    assert len(s1) == len(s2)
    for a, b in zip(s1, s2, strict=True):
        for k in a:
            if k in ("nbr_idx", "nbr_w", "rx") and a[k].shape != b[k].shape:
                # neighbour lists are padded to the largest degree ever held (the same
                # unseeded draws): equal up to that padding, which is zeros
                a[k], b[k] = _unpad(a[k]), _unpad(b[k])
            if isinstance(a[k], np.ndarray):
                assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k
            else:
                assert a[k] == b[k], k
    assert c1 == c2
    assert i1 == i2


def test_fast_resets_first_order_with_an_f0_rate(monkeypatch):
    """First order: the leader observer starts at hat f0 = z + f0_rate b x0 = 0 with the
    base's f0_rate (weighted leader links of the digraphs included)."""
    (s1, _, _), (s2, _, _) = (_run(monkeypatch, f, "compound", 1, 1, f0_rate=0.5)
                              for f in (True, False))
    assert s1[0]["cfg"][0, kn.CFG_F0_RATE] == 0.5
    for a, b in zip(s1, s2, strict=True):
        assert np.array_equal(a["y"], b["y"]) and np.array_equal(a["obs"], b["obs"])


@pytest.mark.parametrize("family", ["delayed+uncertain-gain", "compound", "nonlinear",
                                    "byzantine+attack-ramp"])
@pytest.mark.parametrize("order,dim", [(1, 1), (2, 2)])
def test_fast_resets_other_order_and_dim(monkeypatch, order, dim, family):
    (s1, c1, i1), (s2, c2, i2) = (_run(monkeypatch, f, family, order, dim)
                                  for f in (True, False))
    for a, b in zip(s1, s2, strict=True):
        for k in ("y", "cfg", "sig", "obs", "rew", "nbr_idx", "b", "atk", "gdyn"):
            x, y = a[k], b[k]
            if k == "nbr_idx" and x.shape != y.shape:  # padding: see above
                x, y = _unpad(x), _unpad(y)
            assert np.array_equal(x, y), k
    assert c1 == c2 and i1 == i2


_REFERENCE_PATH = ("saturated",)
_COMPILED = sorted(f for f in FAMILIES if f not in _REFERENCE_PATH)
"""The families the compiled draw covers (every family but ``saturated``, whose limit reads
the realised signals through a copy of the stream; one in _REFERENCE_PATH is held to the
reference path by test_fast_resets_equal_reference's check of ``benv._fast``): train,
heldout and the OOD families (whose draws the shipped models were trained on) must stay
among them."""


def test_the_families_of_the_shipped_models_stay_compiled():
    assert {"train", "heldout", "ood-large", "ood-fast", "delayed", "uncertain-gain"} <= set(
        _COMPILED)
    # and the families of draw version 2 (issue 21: compound's reset as fast as train's),
    # the attack and nonlinear families: every family but saturated is compiled today
    assert {"directed", "noisy", "switching", "compound"} <= set(_COMPILED)
    assert set(_COMPILED) | set(_REFERENCE_PATH) == set(FAMILIES)


# every attack and nonlinear draw in one family, on digraphs that switch (the Byzantine
# start overrides the link attack's, the attack mask covers every graph of the set)
_EVERYTHING = Family("everything", digraph=0.3, switching=2, dwell_range=(0.2, 0.4),
                     attack=("ramp", (0.3, 0.9), (0.1, 0.2), (1.0, 2.0)),
                     byzantine=("random", (0.2, 0.4), (2.0, 3.0)),
                     nonlinear=FAMILIES["nonlinear"].nonlinear)


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("family", _COMPILED + ["train+ood-fast", "train+compound",
                                                _EVERYTHING])
def test_draws_match_generator_calls(family, order):
    """draw_family's numbers are those of Family.sample + instantiate on the same seed,
    and it leaves the Generator in the same state (later draws agree)."""
    base = get_scenario("paper" if order == 2 else "paper-first-order", duration=5.0, dim=2)
    fam = get_family(family)
    draws = Draws(fam, base, 1)
    assert draws.ok
    for seed in range(40):
        r1, r2 = np.random.default_rng(seed), np.random.default_rng(seed)
        r1.integers(7), r2.integers(7)  # a buffered half word, as after an odd draw
        sc = fam.sample(r1, base)
        inst = instantiate(sc, r1)
        draws.draw(0, r2)
        for g, graph in enumerate(sc.graphs):
            assert np.array_equal(graph.adjacency, draws.adj[0, g])
            assert np.array_equal(graph.leader_links, draws.links[0, g])
        assert np.array_equal(sc.x_init_arr, draws.x[0])
        for k, s in enumerate(inst.signals):
            for m, (a, w, p) in enumerate(s.sines):
                assert np.array_equal(a, draws.amp[0, k, m]) and w == draws.sw[0, k, m]
                assert np.array_equal(p, draws.ph[0, k, m])
        assert inst.noise_seed == int(draws.seed[0])
        assert np.array_equal(sc.axis_value("follower_dynamics"), draws.gdyn[0])
        atk = np.zeros((sc.n, sc.n)) if inst.attack is None else inst.attack
        assert np.array_equal(atk, draws.atk[0])
        member = draws.members[int(draws.member[0])]
        if member.noise_snr is not None:
            assert np.array_equal(sc.noise_vec, snr_noise_vec(draws.out_f[0, 2]))
        if member.switching and member.switching_mode == "random":
            p = int(draws.out_i[0, 1])
            assert inst.schedule.tolist() == draws.sched[0, :p].tolist()
        assert r1.random() == r2.random() and r1.integers(2**40) == r2.integers(2**40)


def snr_noise_vec(snr):
    from lfdo_env.envs.families import snr_noise

    return np.array(list(snr_noise(float(snr)).values()))


@pytest.mark.parametrize("family,dim", [("compound", 1), ("compound", 2), ("switching", 3)])
def test_adversarial_start_scores_are_worst_graphs(family, dim):
    """The adversary's first pick, vectorised over environments and graphs, scores every
    graph bitwise as worst_graph does (so the argmin, ties included, is its argmin)."""
    from lfdo_env.core.system import worst_graph
    from lfdo_env.envs.fastdraw import _start_scores, _worst_at_start

    base = get_scenario("paper", duration=5.0, dim=dim)
    fam = get_family(family)
    scs = [fam.sample(np.random.default_rng(s), base) for s in range(30)]
    adj = np.stack([[g.adjacency for g in sc.graphs] for sc in scs])
    links = np.stack([[g.leader_links for g in sc.graphs] for sc in scs])
    x = np.stack([sc.x_init_arr for sc in scs])
    scores = _start_scores(adj, links, x)
    for m, sc in enumerate(scs):
        e = sc.x_init_arr[1:] - sc.x_init_arr[:1]
        assert scores[m].tolist() == [float(np.sum(e * (g.h_matrix @ e))) for g in sc.graphs]
    ng = np.full(len(scs), adj.shape[1])
    picks = _worst_at_start(adj, links, x, ng).tolist()
    assert picks == [worst_graph(sc.graphs, sc.x_init_arr[1:] - sc.x_init_arr[:1]) for sc in scs]
    # graphs past an environment's own set are never picked
    zero = np.zeros_like(adj[:, :1])
    pad = _worst_at_start(np.concatenate([adj, zero], 1), np.concatenate(
        [links, zero[:, :, 0]], 1), x, ng)
    assert pad.tolist() == picks


def test_lazy_scenarios_and_fallbacks(monkeypatch):
    """Scenarios are built only when read (then cached); fixed scenarios, gains and
    overrides still go through the reference path."""
    benv = bm.BatchedEnv("paper", num_envs=3, family="train", seed=2)
    benv.reset(seeds=2)
    assert isinstance(benv.scenarios, LazyList)
    raw = list.__getitem__(benv.scenarios, 1)
    assert not hasattr(raw, "graph_obj")  # not built yet
    sc = benv.scenarios[1]
    assert sc is benv.scenarios[1] and sc is benv.batch.instances[1].scenario
    assert sc.name == "paper/train"
    benv.set_scenario(2, "paper")
    benv.set_gain(0, "k", 0.7)
    benv.reset_envs([0, 1, 2])
    assert benv.scenarios[2].name == "paper" and benv.scenarios[0].k == 0.7
    assert benv.batch.cfg[0, kn.CFG_K] == 0.7


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_bases_with_attacks_or_nonlinear_terms_take_the_reference_path(family):
    """draw_family fills the attack mask and the nonlinear terms from a family's own draws
    only: a base scenario with an attack or a nonlinear term on resets through
    Family.sample + instantiate (so its episodes are the reference path's)."""
    from lfdo_env.envs.fastdraw import _params

    fam = get_family(family)
    # saturated's limit reads the realised signals: the reference path draws it
    assert (_params(fam, get_scenario("paper")) is None) == (fam.input_limit is not None)
    for over in (dict(follower_dynamics="pendulum"), dict(attack_fraction=0.5),
                 dict(byzantine=1)):
        assert _params(fam, get_scenario("paper", **over)) is None, over


def test_the_reset_benchmark_names_every_family():
    """``benchmark.py resets`` measures every family (and ``families`` compound, not the
    deprecated alias), so a family that falls back to the reference path shows there."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "benchmark.py"
    spec = importlib.util.spec_from_file_location("lfdo_benchmark", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert set(FAMILIES) <= set(bench.RESET_FAMILIES)
    assert bench.FAMILY_BENCH == ("train", "compound")
