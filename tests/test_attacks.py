"""Cyber attacks on the followers' communication (false-data injection on links, a
Byzantine follower, the attacker agent of the PettingZoo env): off by default, bitwise,
and each mode doing what docs/robustness.md says, on tiny systems checked by hand."""

from __future__ import annotations

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env.core import kernel as kn
from lfdo_env.core.system import Batch, instantiate
from lfdo_env.envs.families import get_family
from lfdo_env.errors import ConfigError

FIRST = "paper-first-order"
ATTACK_FIELDS = dict(attack_fraction=0.0, attack_mode="bias", attack_magnitude=1.0,
                     attack_start=0.0, byzantine=None, byzantine_mode="bias",
                     byzantine_magnitude=1.0)


def _train(order=2, seed=0, duration=3.0, **kw):
    base = L.get_scenario("paper" if order == 2 else FIRST, duration=duration)
    rng = np.random.default_rng(seed)
    sc = get_family("train").sample(rng, base)
    return (sc.replace(**kw) if kw else sc), rng


def _chain(order, **kw):
    """Leader -> follower 1 -> follower 2 (directed: follower 2 hears only follower 1, one
    link), constant signals with u0 + f0 = 0 (the leader's velocity is constant)."""
    return L.get_scenario("paper" if order == 2 else FIRST, graph=np.array([[0, 0], [1, 0]]),
                          directed=True, leader_links=[1, 0], x_init=[0.0, 1.0, -1.0],
                          v_init=[0.5, 0.0, 0.0], leader_input=0.5, leader_disturbance=-0.5,
                          follower_disturbances=0.2, **kw)


def _run(sc, steps, seed=0):
    b = Batch([instantiate(sc, np.random.default_rng(seed))])
    for _ in range(steps):
        b.step()
    return b


# ----------------------------------------------------------------------- off by default
def test_every_attack_field_at_its_off_value_is_the_default_system_bitwise():
    sc, _ = _train(2, 1)
    ref = L.simulate(sc, seed=1)
    assert not sc.axes_on and not sc.attacked
    explicit = sc.replace(**ATTACK_FIELDS)
    assert not explicit.axes_on
    assert np.array_equal(L.simulate(explicit, seed=1).x, ref.x)
    # the parameters alone switch nothing on: the attack needs links or a Byzantine node
    params = sc.replace(attack_mode="random", attack_magnitude=3.0, attack_start=1.0,
                        byzantine_mode="ramp", byzantine_magnitude=-2.0)
    assert not params.axes_on and not params.random_axes
    tr = L.simulate(params, seed=1)
    assert np.array_equal(tr.x, ref.x) and np.array_equal(tr.u, ref.u)


def test_attacks_off_draw_no_random_numbers_and_on_draw_after_everything():
    sc = L.get_scenario("paper")
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    inst = instantiate(sc.replace(attack_mode="ramp", byzantine_mode="random"), r1)
    instantiate(sc, r2)
    assert inst.attack is None and inst.noise_seed == 0
    assert r1.integers(2**62) == r2.integers(2**62)
    # on: the seed, then the links, after every other draw (the signals are unchanged)
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    on = instantiate(sc.replace(attack_fraction=0.2), r1)
    off = instantiate(sc, r2)
    assert on.noise_seed == int(r2.integers(1, 2**63))
    links = np.argwhere(sc.graph_obj.adjacency > 0)
    pick = r2.choice(len(links), size=round(0.2 * len(links)), replace=False)
    want = np.zeros((5, 5))
    want[links[pick, 0], links[pick, 1]] = kn.ATK_LINK
    assert np.array_equal(on.attack, want)
    assert [s(np.array([1.3])).tolist() for s in on.signals] == \
        [s(np.array([1.3])).tolist() for s in off.signals]


def test_attack_mask_counts_links_and_the_byzantine_out_links():
    sc = L.get_scenario("paper")
    adj = sc.graph_obj.adjacency > 0
    n_links = int(adj.sum())
    for frac, m in ((1e-6, 1), (0.5, round(0.5 * n_links)), (1.0, n_links)):
        mask = instantiate(sc.replace(attack_fraction=frac), np.random.default_rng(0)).attack
        assert int((mask == kn.ATK_LINK).sum()) == m
        assert np.all(adj[mask != 0])
    mask = instantiate(sc.replace(byzantine=2), np.random.default_rng(0)).attack
    assert np.array_equal(mask != 0, adj & (np.arange(5) == 2)[None, :])
    assert np.all(mask[mask != 0] == kn.ATK_BYZ)


# ----------------------------------------------------------------------- the modes
@pytest.mark.parametrize("order", [1, 2])
def test_a_bias_on_the_only_link_shifts_the_receivers_estimates_by_the_bias(order):
    """Follower 2 hears only follower 1. With a bias beta on that link its u0 observer
    slides on the received value, hat u0_2 = hat u0_1 + beta, and its shared estimate's
    consensus term vanishes at hat q_2 = hat q_1 + beta (q = f0 in first order, v0 in
    second). In second order hat f0_i = z + hat v0_i with z' = -z - hat v0_i - hat u0_i
    settles at hat f0_2 = -hat u0_2 (hat v0 constant), so hat f0_2 - hat f0_1 = -beta.
    Unattacked (beta = 0, the same sampled links) every difference is 0."""
    beta = 0.7
    for bias, sign_f0 in ((beta, 1.0 if order == 1 else -1.0), (0.0, 0.0)):
        sc = _chain(order, duration=40.0, attack_fraction=1.0, attack_magnitude=bias)
        b = _run(sc, sc.n_steps)
        assert b.atk[0, 1, 0] == kn.ATK_LINK and b.atk[0].sum() == kn.ATK_LINK
        out = b.out[0, :, :, 0]
        assert out[kn.OUT_U0, 1] - out[kn.OUT_U0, 0] == pytest.approx(bias, abs=1e-6)
        assert out[kn.OUT_F0, 1] - out[kn.OUT_F0, 0] == pytest.approx(sign_f0 * bias, abs=1e-5)
        if order == 2:
            assert out[kn.OUT_V0, 1] - out[kn.OUT_V0, 0] == pytest.approx(bias, abs=1e-5)
        # the attacked link delivers the sent message plus the bias, entry by entry
        msg = b.msg[0, b.step_idx[0] % b.msg.shape[1], 0]
        n_msg = 2 if order == 1 else 3
        assert np.array_equal(b.rx[0, 1, 0, :n_msg], msg[:n_msg] + bias)


def test_ramp_grows_with_time_from_the_start_and_nothing_before_it():
    """Ramp of rate m from t_s = 5 s: what arrives at t_k is the message + m (t_k - t_s);
    before t_s the run is bitwise the unattacked one (same sampled links)."""
    rate, start = 0.3, 5.0
    sc = _chain(1, duration=12.0, attack_fraction=1.0, attack_mode="ramp",
                attack_magnitude=rate, attack_start=start)
    quiet = sc.replace(attack_magnitude=0.0)
    a = Batch([instantiate(sc, np.random.default_rng(0))])
    b = Batch([instantiate(quiet, np.random.default_rng(0))])
    for _ in range(sc.n_steps):
        a.step()
        b.step()
        k = int(a.step_idx[0])
        t = k * sc.dt
        if t < start:
            assert np.array_equal(a.y, b.y) and np.array_equal(a.rx, b.rx)
        else:
            sent = a.msg[0, k % a.msg.shape[1], 0, :2, 0]
            np.testing.assert_allclose(a.rx[0, 1, 0, :2, 0], sent + rate * (t - start),
                                       rtol=0, atol=1e-12)
    # the receiver's u0 estimate follows the ramp (its adaptive gain outgrows the rate)
    du = a.out[0, kn.OUT_U0, 1, 0] - a.out[0, kn.OUT_U0, 0, 0]
    assert du == pytest.approx(rate * (sc.duration - sc.dt - start), rel=1e-3)


def test_replay_keeps_delivering_what_arrived_just_before_the_start():
    sc, _ = _train(2, 2, duration=6.0, attack_fraction=0.5, attack_mode="replay",
                   attack_start=2.0)
    b = Batch([instantiate(sc, np.random.default_rng(2))])
    hit = [(i, q) for i in range(5) for q in range(b.nbr_idx.shape[2])
           if b.nbr_w[0, i, q] and b.atk[0, i, b.nbr_idx[0, i, q]] == kn.ATK_LINK]
    free = [(i, q) for i in range(5) for q in range(b.nbr_idx.shape[2])
            if b.nbr_w[0, i, q] and b.atk[0, i, b.nbr_idx[0, i, q]] == 0.0]
    assert hit and free
    frozen = None
    for _ in range(sc.n_steps):
        before = b.rx[0].copy()
        b.step()
        k = int(b.step_idx[0])
        sent = b.msg[0, k % b.msg.shape[1]]
        for i, q in free:  # trusted links deliver the fresh message
            assert np.array_equal(b.rx[0, i, q], sent[b.nbr_idx[0, i, q]])
        if k == 40:  # t = 2 s: from here the attacked links hold the last genuine value
            frozen = before
        if k >= 40:
            for i, q in hit:
                assert np.array_equal(b.rx[0, i, q], frozen[i, q])
                assert not np.array_equal(frozen[i, q], sent[b.nbr_idx[0, i, q]])


def test_random_attack_adds_seeded_gaussian_draws_per_link():
    std = 0.8
    sc, _ = _train(1, 3, duration=10.0, attack_fraction=1.0, attack_mode="random",
                   attack_magnitude=std)
    b = Batch([instantiate(sc, np.random.default_rng(3))])
    seed = b.noise_seed[0]
    assert seed != 0
    z = []
    for _ in range(sc.n_steps):
        b.step()
        k = int(b.step_idx[0])
        sent = b.msg[0, k % b.msg.shape[1]]
        i, q = 0, 0
        j = b.nbr_idx[0, i, q]
        for c in range(2):
            want = sent[j, c, 0] + std * kn.rand_normal(seed, k, i, kn.CH_ATTACK + c, j, 0)
            assert b.rx[0, i, q, c, 0] == want
            z.append((b.rx[0, i, q, c, 0] - sent[j, c, 0]) / std)
        assert b.rx[0, i, q, 2, 0] == sent[j, 2, 0]  # first order: the v0 entry is unused
    z = np.array(z)
    assert abs(z.mean()) < 0.15 and abs(z.std() - 1.0) < 0.1
    again = L.simulate(sc, seed=3)
    assert np.array_equal(again.x, L.simulate(sc, seed=3).x)
    assert not np.array_equal(again.x, L.simulate(sc, seed=4).x)


@pytest.mark.parametrize("mode", ["bias", "ramp", "replay", "random"])
def test_every_mode_degrades_tracking(mode):
    sc, _ = _train(2, 5, duration=20.0)
    clean = L.simulate(sc, seed=5)
    atk = L.simulate(sc.replace(attack_fraction=0.5, attack_mode=mode, attack_magnitude=2.0,
                                attack_start=2.0), seed=5)
    half = len(clean.t) // 2
    err = lambda tr: float(np.sqrt(np.mean(tr.tracking_error[half:] ** 2)))  # noqa: E731
    assert err(atk) > 1.2 * err(clean)


# ----------------------------------------------------------------------- Byzantine
def test_byzantine_follower_follows_its_own_law_while_its_neighbours_hear_lies():
    """On the chain leader -> 1 -> 2 with follower 1 Byzantine: follower 1's own plant,
    observers and controller are bitwise those of the unattacked run (same sampled links),
    follower 2's are not; what follower 2 receives is follower 1's true message + bias."""
    sc = _chain(2, duration=10.0, byzantine=0, byzantine_magnitude=1.5)
    quiet = sc.replace(byzantine_magnitude=0.0)
    a, b = _run(sc, sc.n_steps), _run(quiet, sc.n_steps)
    for block in ("x", "v", "uh", "d", "zv0", "zf0", "zv", "zf"):
        assert np.array_equal(a.block(block)[0, 0], b.block(block)[0, 0]), block
        assert not np.array_equal(a.block(block)[0, 1], b.block(block)[0, 1]), block
    sent = a.msg[0, a.step_idx[0] % a.msg.shape[1], 0]
    assert np.array_equal(a.rx[0, 1, 0], sent + 1.5)
    # the message it sends is its true estimates (its own outputs)
    out = a.out[0, :, 0, 0]
    assert sent[:, 0].tolist() == [out[kn.OUT_U0], out[kn.OUT_F0], out[kn.OUT_V0]]


def test_a_random_byzantine_follower_broadcasts_one_draw_to_all_its_neighbours():
    sc = L.get_scenario("paper", duration=2.0, byzantine=2, byzantine_mode="random",
                        byzantine_magnitude=0.5)
    b = _run(sc, 7, seed=1)
    k, seed = int(b.step_idx[0]), b.noise_seed[0]
    sent = b.msg[0, k % b.msg.shape[1], 2]
    want = sent + 0.5 * np.array([[kn.rand_normal(seed, k, 2, kn.CH_BYZ + c, 0, 0)]
                                  for c in range(3)])
    heard = [(i, q) for i in range(5) for q in range(b.nbr_idx.shape[2])
             if b.nbr_w[0, i, q] and b.nbr_idx[0, i, q] == 2]
    assert len(heard) >= 2
    for i, q in heard:
        assert np.array_equal(b.rx[0, i, q], want)


# ----------------------------------------------------------------------- theory, input
@pytest.mark.parametrize("field, value", [("attack_fraction", 0.2), ("byzantine", 1)])
def test_theory_refuses_attacked_scenarios_naming_the_field(field, value):
    sc = L.get_scenario("paper", **{field: value})
    with pytest.raises(ConfigError, match=f"^{field}: .*outside the paper's assumptions"):
        L.theory.second_order_bounds(sc)
    with pytest.raises(ConfigError, match=f"^{field}"):
        L.theory.check_assumptions(sc)


@pytest.mark.parametrize("field, value", [
    ("attack_fraction", 1.5), ("attack_fraction", -0.1), ("attack_fraction", "a"),
    ("attack_fraction", float("nan")), ("attack_mode", "spoof"), ("attack_mode", None),
    ("attack_magnitude", float("inf")), ("attack_magnitude", "1"), ("attack_start", -1.0),
    ("attack_start", 0.07), ("byzantine", 5), ("byzantine", -1), ("byzantine", 1.5),
    ("byzantine", True), ("byzantine_mode", "external"), ("byzantine_magnitude", None),
])
def test_bad_attack_values_raise_a_config_error_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=f"^{field}"):
        L.get_scenario("paper", **{field: value})


@pytest.mark.parametrize("over", [dict(attack_fraction=0.3, attack_start=100.0),
                                  dict(byzantine=1, attack_start=1e6),
                                  dict(attack_fraction=0.3, attack_start=2.0, duration=2.0),
                                  dict(byzantine=0, attack_mode="external", attack_start=5.0,
                                       duration=4.0)])
def test_an_attack_that_would_start_after_the_episode_is_refused_naming_attack_start(over):
    """Accepted before, and the attack never acted."""
    with pytest.raises(ConfigError, match="^attack_start: .* not before the episode's end"):
        L.get_scenario("paper", **over)
    with pytest.raises(ConfigError, match="^attack_start: "):
        L.simulate("paper", **over)
    with pytest.raises(ConfigError, match="^attack_start: "):
        L.make_env("paper", **over)


def test_an_attack_from_the_last_step_acts_and_what_never_waits_is_accepted():
    last = dict(attack_fraction=0.5, attack_start=1.95, duration=2.0)
    tr = L.simulate("paper", **last, seed=0)
    quiet = L.simulate("paper", **last, attack_magnitude=0.0, seed=0)  # the same sampled links
    assert np.array_equal(tr.x[:-1], quiet.x[:-1]) and not np.array_equal(tr.x[-1], quiet.x[-1])
    # "external" acts from t = 0 (the attacker agent); no attack on: nothing waits
    L.get_scenario("paper", attack_fraction=0.3, attack_mode="external", attack_start=1e6)
    L.get_scenario("paper", attack_start=1e6)
    # a family's draw (attacks from 5-20 s) in a shorter smoke episode is not refused
    env = L.make_env("paper", family="attack-links", duration=2.0)
    env.reset(seed=0)
    assert env.scenario.attack_start >= 2.0


def test_a_random_attack_needs_a_non_negative_std():
    with pytest.raises(ConfigError, match="^attack_magnitude: the standard deviation"):
        L.get_scenario("paper", attack_mode="random", attack_magnitude=-1.0)
    with pytest.raises(ConfigError, match="^byzantine_magnitude"):
        L.get_scenario("paper", byzantine_mode="random", byzantine_magnitude=-0.5)
    assert L.get_scenario("paper", attack_magnitude=-1.0).attack_magnitude == -1.0  # a bias


# ----------------------------------------------------------------------- attacker agent
def _attacker_env(order=2, **kw):
    kw.setdefault("attack_fraction", 0.3)
    return L.make_env("paper" if order == 2 else FIRST, attacker=True, duration=2.0, **kw)


@pytest.mark.parametrize("order", [1, 2])
def test_attacker_env_passes_the_pettingzoo_parallel_api_test(order):
    from pettingzoo.test import parallel_api_test

    env = _attacker_env(order)
    assert env.possible_agents[-1] == "attacker_0" and len(env.possible_agents) == 6
    n_msg = 2 if order == 1 else 3
    assert env.action_space("attacker_0").shape == (n_msg,)
    assert env.observation_space("attacker_0").shape == (5 * n_msg + 5 + 2,)
    parallel_api_test(env, num_cycles=60)


def test_attacker_injection_lands_on_its_links_only_and_its_reward_is_the_tracking_cost():
    env = _attacker_env(2, attack_scale=2.0)
    obs, infos = env.reset(seed=4)
    b = env.batch
    assert env.scenario.attack_mode == "external"
    a = np.array([0.5, -1.0, 0.25], np.float32)
    acts = {ag: np.zeros(1, np.float32) for ag in env.followers}
    acts["attacker_0"] = a
    obs, rew, term, trunc, infos = env.step(acts)
    k = int(b.step_idx[0])
    sent = b.msg[0, k % b.msg.shape[1]]
    n_hit = 0
    for i in range(5):
        for q in range(b.nbr_idx.shape[2]):
            if not b.nbr_w[0, i, q]:
                continue
            j = b.nbr_idx[0, i, q]
            extra = 2.0 * a.astype(float)[:, None] if b.atk[0, i, j] == kn.ATK_LINK else 0.0
            n_hit += b.atk[0, i, j] == kn.ATK_LINK
            assert np.array_equal(b.rx[0, i, q], sent[j] + extra)
    assert n_hit == max(1, round(0.3 * int((env.scenario.graph_obj.adjacency > 0).sum())))
    assert infos["attacker_0"]["energy"] == pytest.approx(4.0 * 1.3125 * 0.05)
    want = -np.mean([infos[f]["reward_pos"] + infos[f]["reward_vel"] for f in env.followers])
    assert rew["attacker_0"] == pytest.approx(want) and rew["attacker_0"] > 0
    # its observation: the intercepted messages of the senders it sits on, time, budget
    o = obs["attacker_0"]
    frm = (b.atk[0] == kn.ATK_LINK).any(axis=0)
    np.testing.assert_allclose(o[:15].reshape(5, 3), sent[:, :, 0] * frm[:, None] * 0.1,
                               rtol=1e-6, atol=1e-7)
    assert o[15:20].tolist() == frm.astype(float).tolist()
    assert o[20] == pytest.approx(1 / 40) and o[21] == pytest.approx(1 - 0.2625 / 100)


def test_a_silent_attacker_is_the_unattacked_system():
    """Zero injections: the followers' run is that of the same links with no attack on
    the sampled path (bias 0), bitwise."""
    env = _attacker_env(2, attack_fraction=0.5)
    ref = L.make_env("paper", duration=2.0, attack_fraction=0.5, attack_magnitude=0.0)
    o1, _ = env.reset(seed=1)
    o2, _ = ref.reset(seed=1)
    while env.agents:
        acts = {ag: np.full(env.action_space(ag).shape, 0.1, np.float32) for ag in env.followers}
        o2, r2, *_ = ref.step(acts)
        acts["attacker_0"] = np.zeros(3, np.float32)
        o1, r1, *_ = env.step(acts)
        for f in env.followers:
            assert np.array_equal(o1[f], o2[f]) and r1[f] == r2[f]


def test_attacker_energy_budget_is_never_exceeded():
    budget = 3.0
    env = _attacker_env(1, attack_budget=budget, attack_scale=7.0)
    rng = np.random.default_rng(0)
    for seed in range(3):
        env.reset(seed=seed)
        spent, left = 0.0, budget
        while env.agents:
            acts = {ag: env.action_space(ag).sample() for ag in env.followers}
            acts["attacker_0"] = rng.uniform(-3, 3, size=2)  # clipped to [-1, 1] first
            inj_before = env.batch.inj[0].copy()
            *_, infos = env.step(acts)
            info = infos["attacker_0"]
            inj = env.batch.inj[0, :2, 0]
            assert info["energy"] == pytest.approx(float(np.sum(inj ** 2)) * env.batch.dt,
                                                   abs=1e-15)
            spent += info["energy"]
            assert spent <= budget and info["budget_left"] >= 0.0
            assert info["budget_left"] == pytest.approx(budget - spent)
            assert np.all(np.abs(inj) <= 7.0 + 1e-12)
            if left == 0.0:
                assert info["energy"] == 0.0 and not inj.any()
            left = info["budget_left"]
            del inj_before
        assert spent == pytest.approx(budget, rel=1e-9)  # the random actions spend it all


@pytest.mark.parametrize("budget, scale", [(1e-320, 5.0), (5e-324, 5.0), (100.0, 1e160),
                                           (1e308, 1e160), (1e-300, 1e300)])
def test_one_full_attack_spends_what_is_left_of_any_finite_budget_at_any_scale(budget, scale):
    """A subnormal budget used to loop forever in the first step (round-off that a shrink
    by 1 - 1e-12 never removes) and a huge scale (squares beyond float64) to silence the
    attacker: the step ends, and the injection spends what is left, never more."""
    env = _attacker_env(2, attack_budget=budget, attack_scale=scale)
    env.reset(seed=0)
    acts = {ag: np.zeros(1, np.float32) for ag in env.followers}
    acts["attacker_0"] = np.ones(3, np.float32)
    *_, infos = env.step(acts)
    info, inj = infos["attacker_0"], env.batch.inj[0, :3, 0]
    assert np.all(np.isfinite(inj)) and np.all(inj > 0.0) and np.all(inj == inj[0])
    assert info["energy"] <= budget and info["budget_left"] >= 0.0
    assert info["energy"] == pytest.approx(budget, rel=1e-3)  # subnormals: ~1e-3 steps


def test_within_budget_never_spends_more_than_is_left_and_ends():
    from lfdo_env.envs.parallel import injection_energy, within_budget

    rng = np.random.default_rng(0)
    big = np.finfo(float).max
    for left in (0.0, 5e-324, 1e-320, np.finfo(float).tiny, 1e-300, 3.0, 1e300, big):
        for scale in (1e-200, 1e-160, 1.0, 1e154, 1e300, big):
            for dt in (1e-3, 0.05, 10.0):
                inj = rng.uniform(-1, 1, (3, 2)) * scale
                out, e = within_budget(inj, dt, left)
                assert e == injection_energy(out, dt) <= left
                if injection_energy(inj, dt) <= left:
                    assert out is inj
                elif left >= np.finfo(float).tiny:  # a normal budget left: spent to 2e-12
                    assert e >= left * (1 - 1e-11)
                    m, m_in = np.abs(out).max(), np.abs(inj).max()
                    np.testing.assert_allclose(out / m, inj / m_in, rtol=1e-12)
                elif left == 0.0:
                    assert not out.any()
    # squares beyond float64, an energy within it
    assert injection_energy(np.full(3, 1e154), 0.05) == pytest.approx(1.5e307, rel=1e-15)


def test_attacker_bad_input():
    with pytest.raises(ConfigError, match="^attacker: the attacker needs attacked links"):
        L.make_env("paper", attacker=True)
    with pytest.raises(ConfigError, match="^attacker: expected True or False"):
        L.make_env("paper", attacker="yes", attack_fraction=0.2)
    with pytest.raises(ConfigError, match="^attack_budget"):
        _attacker_env(attack_budget=0.0)
    with pytest.raises(ConfigError, match="^attack_scale"):
        _attacker_env(attack_scale=-1.0)
    env = _attacker_env(2)
    env.reset(seed=0)
    acts = {ag: np.zeros(1, np.float32) for ag in env.followers}
    with pytest.raises(ValueError, match="missing action for agent 'attacker_0'"):
        env.step(acts)
    with pytest.raises(ValueError, match=r"^actions\['attacker_0'\]: expected shape"):
        env.step({**acts, "attacker_0": np.zeros(2)})
    with pytest.raises(ConfigError, match=r"^actions\['attacker_0'\]"):
        env.step({**acts, "attacker_0": np.array([np.nan, 0, 0])})
    with pytest.raises(ConfigError, match=r'^options\["scenario"\]: the attacker needs'):
        env.reset(options={"scenario": "paper"})
    with pytest.raises(ConfigError, match="^attacker: PettingZoo-only"):
        from lfdo_env.envs.gym_env import LeaderFollowerGymEnv

        LeaderFollowerGymEnv("paper", attacker=True, attack_fraction=0.2)
    with pytest.raises(ConfigError, match="^attacker: PettingZoo-only"):
        from lfdo_env.envs.batched import BatchedEnv

        BatchedEnv("paper", 2, attacker=True, attack_fraction=0.2)


# ----------------------------------------------------------------------- families
NEW_FAMILIES = ("attack-links", "attack-ramp", "byzantine", "nonlinear")


def test_the_new_families_are_listed_at_the_top_level():
    assert set(NEW_FAMILIES) <= set(L.list_families())
    assert L.list_families() == sorted(L.list_families())


@pytest.mark.parametrize("order", [1, 2])
def test_attack_and_nonlinear_families_are_train_plus_their_fields(order):
    base = L.get_scenario("paper" if order == 2 else FIRST)
    for seed in range(12):
        tr = get_family("train").sample(np.random.default_rng(seed), base)
        assert not tr.attacked and not tr.axes_on
        for name in NEW_FAMILIES:
            fam = get_family(name)
            sc = fam.sample(np.random.default_rng(seed), base)
            assert np.array_equal(sc.graph_obj.adjacency, tr.graph_obj.adjacency)
            assert np.array_equal(sc.x_init_arr, tr.x_init_arr)
            if name.startswith("attack"):
                mode, frac, mag, start = fam.attack
                assert sc.attack_mode == mode and frac[0] <= sc.attack_fraction <= frac[1]
                assert mag[0] <= sc.attack_magnitude <= mag[1]
                assert start[0] - base.dt <= sc.attack_start <= start[1] + base.dt
                assert sc.byzantine is None
            elif name == "byzantine":
                assert 0 <= sc.byzantine < sc.n and sc.attack_fraction == 0
                lo, hi = fam.byzantine[1]
                assert lo <= sc.byzantine_magnitude <= hi
            else:
                g = sc.axis_value("follower_dynamics")
                assert np.all(g[:, 0] > 0) and not sc.attacked
                allowed = {"pendulum", "duffing"} | ({"drag"} if order == 2 else set())
                names = {d["name"] for d in sc.follower_dynamics}
                assert names <= allowed
                for d in sc.follower_dynamics:
                    entry = [t for t in fam.nonlinear if t[0] == d["name"] and order in t[2]]
                    for key, (lo, hi) in entry[0][1]:
                        assert lo <= d[key] <= hi


@pytest.mark.parametrize("family", NEW_FAMILIES)
def test_the_new_families_run_in_the_env_and_degrade_tracking(family):
    env = L.make_env("paper", family=family, duration=2.0)
    obs, _ = env.reset(seed=0)
    while env.agents:
        obs, rew, *_ = env.step({a: np.zeros(1, np.float32) for a in env.agents})
        assert all(np.all(np.isfinite(o)) for o in obs.values())
    base = L.get_scenario("paper")  # 100 s: the families' attacks start at 5-20 s
    errs = {}
    for name in ("train", family):  # paired: one seed, train's draw plus the family's
        rms = []
        for seed in range(3):
            tr = L.simulate(get_family(name).sample(np.random.default_rng(seed), base), seed=seed)
            rms.append(np.sqrt(np.mean(tr.tracking_error[len(tr.t) // 2:] ** 2)))
        errs[name] = float(np.mean(rms))
    assert errs[family] > 1.2 * errs["train"], errs


def test_the_attacker_plays_the_attack_families_links():
    env = L.make_env("paper", family="attack-links", attacker=True, duration=1.0)
    env.reset(seed=3)
    assert env.scenario.attack_mode == "external" and env.scenario.attack_fraction >= 0.2
    with pytest.raises(ConfigError, match="^attacker: the attacker needs attacked links"):
        L.make_env("paper", family="byzantine", attacker=True)
