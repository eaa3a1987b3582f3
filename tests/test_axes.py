"""Robustness axes: measurement noise, communication delay and packet
loss, uncertain input gains and the adaptive-gain remedy, all inside the compiled core."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env.core import kernel as kn
from lfdo_env.core.system import Batch, instantiate
from lfdo_env.envs.families import CHANNEL_SCALE, get_family
from lfdo_env.errors import ConfigError

HERE = pathlib.Path(__file__).parent
FIRST = "paper-first-order"


def _rms(tr, start=0.5):
    err = tr.tracking_error[int(len(tr.t) * start):]
    return float(np.sqrt(np.mean(err ** 2)))


def _train(order=2, seed=0, duration=30.0, **axes):
    base = L.get_scenario("paper" if order == 2 else FIRST, duration=duration)
    rng = np.random.default_rng(seed)
    sc = get_family("train").sample(rng, base)
    return sc.replace(**axes) if axes else sc, rng


# ----------------------------------------------------------------------- axes off
@pytest.mark.integration
def test_axes_off_is_bitwise_the_pre_axes_system():
    """simulate() (both orders, every integrator, three controllers), PettingZoo and SB3
    env rollouts on the train family and a threaded 40-env batch: SHA-256 of every float
    equals the digest computed on the commit before the axes (tests/axes_fixture.py)."""
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    import importlib.util

    spec = importlib.util.spec_from_file_location("axes_fixture", HERE / "axes_fixture.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    want = json.loads((HERE / "data" / "axes_off.json").read_text())
    got = mod.cases()
    assert sorted(got) == sorted(want)
    bad = [k for k in want if got[k] != want[k]]
    assert not bad, f"not bitwise the pre-axes system: {bad}"


def test_axes_off_draw_no_random_numbers():
    """With the axes off instantiate() takes no seed from the RNG (its stream, and every
    later family draw, is unchanged); with noise or loss on it takes exactly one, last."""
    sc = L.get_scenario("paper")
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    assert instantiate(sc, r1).noise_seed == 0
    instantiate(sc, r2)
    assert r1.integers(2**62) == r2.integers(2**62)
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    inst = instantiate(sc.replace(noise_std=0.1), r1)
    instantiate(sc, r2)
    assert inst.noise_seed == int(r2.integers(1, 2**63))
    assert instantiate(sc.replace(packet_loss=0.1), np.random.default_rng(3)).noise_seed != 0
    assert instantiate(sc.replace(delay=0.05), np.random.default_rng(3)).noise_seed == 0


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("integrator", ["semi-implicit", "rk4", "euler"])
def test_the_axes_kernel_with_every_axis_at_zero_is_the_papers_kernel(order, integrator):
    """The axes variant of the kernel (forced with CFG_AXES on an axes-off environment)
    reproduces the paper's variant bitwise: each axis is an exact no-op at its off value."""
    sc, rng = _train(order, 9, duration=3.0, integrator=integrator)
    inst = instantiate(sc, rng)
    plain, ax = Batch([inst]), Batch([inst])
    ax.cfg[0, kn.CFG_AXES] = 1.0
    ax._axes_slots.add(0)
    ax.reset_state(0)
    assert np.array_equal(plain.out, ax.out)
    for _ in range(40):
        assert np.array_equal(plain.step(), ax.step())
    assert np.array_equal(plain.y, ax.y)


# ----------------------------------------------------------------------- generator
def test_counter_based_normals_are_standard_and_stateless():
    z = np.array([kn.rand_normal(np.uint64(12345), k, i, 0, 0, 0)
                  for k in range(4000) for i in range(5)])
    assert abs(z.mean()) < 0.05 and abs(z.std() - 1.0) < 0.05
    assert abs(np.mean(np.abs(z) > 1.96) - 0.05) < 0.01
    a = kn.rand_normal(np.uint64(7), 3, 1, 2, 4, 0)
    assert a == kn.rand_normal(np.uint64(7), 3, 1, 2, 4, 0)  # a pure function
    others = {kn.rand_normal(np.uint64(s), k, i, c, j, ax) for s, k, i, c, j, ax in
              [(8, 3, 1, 2, 4, 0), (7, 4, 1, 2, 4, 0), (7, 3, 2, 2, 4, 0), (7, 3, 1, 3, 4, 0),
               (7, 3, 1, 2, 5, 0), (7, 3, 1, 2, 4, 1)]}
    assert a not in others and len(others) == 6
    u = np.array([kn.rand_uniform(np.uint64(1), k, 0, kn.CH_LOSS, 0, 0) for k in range(4000)])
    assert u.min() >= 0.0 and u.max() < 1.0 and abs(u.mean() - 0.5) < 0.02


# ----------------------------------------------------------------------- noise
@pytest.mark.parametrize("order", [1, 2])
def test_noise_is_seeded_and_deterministic(order):
    sc = FIRST if order == 1 else "paper"
    a = L.simulate(sc, seed=4, duration=10.0, noise_std=0.1)
    b = L.simulate(sc, seed=4, duration=10.0, noise_std=0.1)
    c = L.simulate(sc, seed=5, duration=10.0, noise_std=0.1)
    clean = L.simulate(sc, seed=4, duration=10.0)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    assert not np.array_equal(a.x, c.x)
    assert not np.array_equal(a.x, clean.x)
    # the paper scenario's signals are deterministic: only the noise differs with the seed
    assert np.array_equal(clean.x, L.simulate(sc, seed=5, duration=10.0).x)


@pytest.mark.parametrize("order", [1, 2])
def test_noise_error_grows_with_its_level(order):
    errs = []
    for std in (0.0, 3.0, 6.0, 12.0):
        trs = [L.simulate(_train(order, seed, noise_std=std)[0], seed=seed) for seed in range(3)]
        assert not any(t.diverged for t in trs)
        errs.append(np.mean([_rms(t) for t in trs]))
    assert all(b > a for a, b in zip(errs, errs[1:], strict=False)), errs
    assert errs[-1] > 1.3 * errs[0], errs


@pytest.mark.parametrize("channel", ["position", "relative", "leader_input"])
def test_every_noise_channel_is_effective(channel):
    sc, _ = _train(2, 1, noise_std={channel: 0.3})
    clean, _ = _train(2, 1)
    a, b = L.simulate(sc, seed=1), L.simulate(clean, seed=1)
    assert not np.array_equal(a.x, b.x)


@pytest.mark.parametrize("order", [1, 2])
def test_observation_shows_the_noisy_measurements_the_kernel_used(order):
    """Entries 0-4 of the observation minus their true values are exactly the noise
    samples of the current step: kn.rand_normal of (seed, step_idx, follower, channel)."""
    std = 0.25
    env = L.make_env("paper" if order == 2 else FIRST, control="residual", family="train",
                     noise_std=std, duration=5.0, obs_scale=1.0)
    obs, _ = env.reset(seed=2)
    b = env.batch
    for step in range(3):
        if step:
            obs, *_ = env.step({a: np.zeros(env.action_space(a).shape) for a in env.agents})
        k = int(b.step_idx[0])
        seed = b.noise_seed[0]
        x0, x = b.block("x0")[0, 0], b.block("x")[0, :, 0]
        idx, w = b.nbr_idx[0], b.nbr_w[0]
        for i, agent in enumerate(env.agents):
            o = env.feats.obs[0, i]  # float64 (the env hands out float32 copies)
            assert np.allclose(o, obs[agent], rtol=1e-6, atol=1e-6)
            n_x = std * kn.rand_normal(seed, k, i, kn.NZ_X, 0, 0)
            assert o[0] - x[i] == pytest.approx(n_x, abs=1e-12)
            assert b.nz[0, i, kn.NZ_X, 0] == n_x
            rel = sum(w[i, q] * (x[i] - x[idx[i, q]]) for q in range(idx.shape[1]) if w[i, q])
            n_rel = sum(w[i, q] * std * kn.rand_normal(seed, k, i, kn.NZ_RELN, idx[i, q], 0)
                        for q in range(idx.shape[1]) if w[i, q])
            assert o[1] - rel == pytest.approx(n_rel, abs=1e-12)
            bi = b.b[0, i]
            n0 = std * kn.rand_normal(seed, k, i, kn.NZ_REL0, 0, 0)
            assert o[2] == pytest.approx(bi * (x[i] - x0 + n0), abs=1e-12)
            if bi > 0:
                assert o[3] - x0 == pytest.approx(std * kn.rand_normal(seed, k, i, kn.NZ_X0, 0, 0),
                                                  abs=1e-12)
            else:
                assert o[3] == 0.0 and o[4] == 0.0


def test_noise_enters_the_controller_and_the_estimates():
    """The reference input and the f_i estimate in the outputs are the controller's, from
    the noisy x_i: in first order hat f_i = z_f + l (x_i + n_i)."""
    sc = L.get_scenario(FIRST, noise_std={"position": 0.3}, duration=1.0)
    b = Batch([instantiate(sc, np.random.default_rng(0))])
    for _ in range(5):
        b.step()
    zf = b.block("zf")[0, :, 0]
    x = b.block("x")[0, :, 0]
    fh = zf + sc.l * (x + b.nz[0, :, kn.NZ_X, 0])
    assert np.array_equal(b.estimates()["f"][0, :, 0], fh)
    assert not np.allclose(fh, zf + sc.l * x)


# ----------------------------------------------------------------------- obs_specs
@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.integration
def test_obs_specs_append_the_datasheet_values_and_change_nothing_else(order):
    """obs_specs=True appends (noise stds * obs_scale, delay in s, loss) of the episode's
    scenario; the other entries are bitwise those of obs_specs=False, on every family
    member, across auto-resets of the vec env; with the axes off the five are zeros."""
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    from lfdo_env.envs.features import SPEC_NAMES, obs_dim, obs_names

    base = "paper" if order == 2 else FIRST
    od = obs_dim(order, 1)
    assert obs_dim(order, 1, True) == od + 5 == len(obs_names(order, 1, True))
    assert obs_names(order, 1, True)[od:] == list(SPEC_NAMES)
    kw = dict(num_envs=3, seed=4, family="train+hard", duration=0.5)
    plain = L.make_vec_env(base, **kw)
    spec = L.make_vec_env(base, obs_specs=True, **kw)
    assert spec.observation_space.shape == (od + 5,) and spec.get_attr("obs_specs")[0]
    a, b = plain.reset(), spec.reset()
    act = np.full((plain.num_envs, 1), 0.3, np.float32)
    seen_noisy = seen_clean = False
    for _step in range(25):  # 10 steps per episode: two auto-resets
        assert np.array_equal(a, b[:, :od])
        for e, sc in enumerate(spec.core.scenarios):
            want = [0.1 * v for v in sc.noise_vec] + [sc.delay_steps * sc.dt, sc.packet_loss]
            np.testing.assert_allclose(b[e * 5:(e + 1) * 5, od:],
                                       np.tile(np.float32(want), (5, 1)), rtol=1e-6)
            seen_noisy |= sc.noise_vec[0] > 0
            seen_clean |= not sc.axes_on and not b[e * 5:(e + 1) * 5, od:].any()
        a, *_ = plain.step(act)
        b, *_ = spec.step(act)
    assert seen_noisy and seen_clean
    env = L.make_env(base, obs_specs=True, noise_std={"relative": 2.0}, delay=0.1,
                     packet_loss=0.25, obs_scale=0.5)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs["follower_1"][od:], [0.0, 1.0, 0.0, 0.1, 0.25], rtol=1e-6)
    with pytest.raises(ConfigError, match="^obs_specs"):
        L.make_env(base, obs_specs="yes")


# ----------------------------------------------------------------------- batching
def _mixed_instances(order, count):
    axes = [dict(), dict(noise_std=0.2), dict(delay=0.1, packet_loss=0.2),
            dict(input_gain=0.7), dict(noise_std={"relative": 0.1}, delay=0.05, gain_leak=0.1),
            dict(packet_loss=0.5, gain_dead_zone=0.05)]
    out = []
    for e in range(count):
        sc, rng = _train(order, 100 + e, duration=3.0, **axes[e % len(axes)])
        out.append(instantiate(sc, rng))
    return out


@pytest.mark.parametrize("order", [1, 2])
def test_axes_batched_equals_looped_and_serial_equals_threaded(order, small_batches_threaded):
    insts = _mixed_instances(order, 36)
    assert kn.threaded_batch(36, insts[0].graph.n) or kn.usable_cpus() == 1
    n_steps = 30

    def roll(batch):
        return [batch.step().copy() for _ in range(n_steps)], batch.y.copy()

    threads = kn.threads()
    try:
        kn.set_threads(1)
        serial = roll(Batch(insts))
        kn.set_threads(2)
        threaded = roll(Batch(insts))
    finally:
        kn.set_threads(threads)
    assert all(np.array_equal(a, b) for a, b in zip(serial[0], threaded[0], strict=False))
    assert np.array_equal(serial[1], threaded[1])
    for e in (0, 1, 2, 4, 5):
        alone = roll(Batch([insts[e]]))
        assert all(np.array_equal(a[e], b[0]) for a, b in zip(serial[0], alone[0], strict=False))
        assert np.array_equal(serial[1][e], alone[1][0])


# ----------------------------------------------------------------------- delay and loss
@pytest.mark.parametrize("f0_rate", [1.0, 2.5])
@pytest.mark.parametrize("order", [1, 2])
def test_delay_of_one_step_delivers_the_senders_value_of_one_step_before(order, f0_rate):
    """The ring buffer, exactly: after each step (now t_{k+1}) follower i holds, for each
    neighbour slot q, the neighbour's uh, hat f0 (hat v0) of t_k: the estimates as the
    sender computes them, with its f0 observer's rate too."""
    sc, rng = _train(order, 3, duration=2.0, delay=0.05, f0_rate=f0_rate)  # dt = 0.05
    b = Batch([instantiate(sc, rng)])
    assert np.all(b.rx == 0.0)
    idx, w = b.nbr_idx[0], b.nbr_w[0]
    for _ in range(10):
        uh = b.block("uh")[0, :, 0].copy()
        f0 = b.out[0, kn.OUT_F0, :, 0].copy()
        v0 = b.out[0, kn.OUT_V0, :, 0].copy()
        b.step()
        for i in range(b.n):
            for q in range(idx.shape[1]):
                if w[i, q] == 0.0:
                    continue
                j = idx[i, q]
                assert b.rx[0, i, q, 0, 0] == uh[j]
                assert b.rx[0, i, q, 1, 0] == f0[j]
                if order == 2:
                    assert b.rx[0, i, q, 2, 0] == v0[j]


def test_delay_of_several_steps_and_nothing_before_the_first_arrival():
    sc, rng = _train(1, 4, duration=2.0, delay=0.2)  # 4 steps
    b = Batch([instantiate(sc, rng)])
    hist = []
    for k in range(12):
        hist.append(b.block("uh")[0, :, 0].copy())
        b.step()
        j = b.nbr_idx[0, 0, 0]
        if k + 1 < 4:
            assert np.all(b.rx[0] == 0.0)  # the senders' initial estimates
        else:
            assert b.rx[0, 0, 0, 0, 0] == hist[k + 1 - 4][j]


def test_growing_the_ring_buffer_keeps_the_messages_in_flight():
    """A slot reset with a longer delay grows the batch's ring buffer mid-episode of the
    other slots: their messages in flight are re-indexed, their runs unchanged."""
    sc0, rng0 = _train(2, 7, duration=3.0, delay=0.1, packet_loss=0.2)
    inst0 = instantiate(sc0, rng0)
    sc1, rng1 = _train(2, 8, duration=3.0)
    sc2, rng2 = _train(2, 8, duration=3.0, delay=0.35)
    both, alone = Batch([inst0, instantiate(sc1, rng1)]), Batch([inst0])
    for k in range(30):
        if k == 13:
            both.set_instance(1, instantiate(sc2, rng2))
            assert both.msg.shape[1] == 8
        assert np.array_equal(both.step()[0], alone.step()[0])
    assert np.array_equal(both.y[0], alone.y[0])


@pytest.mark.parametrize("order", [1, 2])
def test_delay_is_effective_and_error_grows_with_it(order):
    errs = []
    for steps in (0, 4, 16):
        trs = [L.simulate(_train(order, s, delay=steps * 0.05)[0], seed=s) for s in range(3)]
        errs.append(np.mean([_rms(t, 0.0) for t in trs]))
    assert errs[0] < errs[1] < errs[2], errs


def test_packet_loss_holds_the_last_received_value_exactly():
    """Each step, each slot either keeps its value or receives the sender's current one;
    both happen at 50 % loss; at loss ~1 nothing ever arrives (zeros held)."""
    sc, rng = _train(1, 5, duration=5.0, packet_loss=0.5)
    b = Batch([instantiate(sc, rng)])
    idx, w = b.nbr_idx[0], b.nbr_w[0]
    kept = got = 0
    for _ in range(40):
        before = b.rx[0, :, :, 0, 0].copy()
        b.step()
        uh = b.block("uh")[0, :, 0]
        for i in range(b.n):
            for q in range(idx.shape[1]):
                if w[i, q] == 0.0:
                    continue
                v = b.rx[0, i, q, 0, 0]
                if v == uh[idx[i, q]] and v != before[i, q]:
                    got += 1
                else:
                    assert v == before[i, q]
                    kept += 1
    assert kept > 50 and got > 50
    sc, rng = _train(1, 5, duration=5.0, packet_loss=1.0 - 1e-12)
    b = Batch([instantiate(sc, rng)])
    for _ in range(40):
        b.step()
    assert np.all(b.rx == 0.0)
    assert np.any(b.block("uh") != 0.0)


def test_loss_is_effective_and_continuous_communication_stays_the_paper_one():
    sc, _ = _train(2, 6)
    base = L.simulate(sc, seed=6)
    lossy = L.simulate(sc.replace(packet_loss=0.3), seed=6)
    assert not np.array_equal(base.x, lossy.x)
    # the sampled-communication path with delay 0 and no loss never runs: bitwise equal
    assert np.array_equal(base.x, L.simulate(sc.replace(delay=0.0, packet_loss=0.0), seed=6).x)


# ----------------------------------------------------------------------- input gain
def test_input_gain_is_effective_and_the_observers_do_not_know_it():
    """First order x_i' = g_i u_i + f_i. The observer (fi-estimation-first), fed the
    commanded u_i, obeys hat f_i' = -l hat f_i + l (f_i + (g_i - 1) u_i): it sees the
    gain error as part of the disturbance. Checked on the trajectory by the trapezoid rule
    (O(dt^2)); the law an observer that knew g_i would follow (f_i alone) misses by
    l (g_i - 1) u_i."""
    g = np.array([0.6, 0.8, 1.0, 1.3, 1.6])
    tr = L.simulate(FIRST, input_gain=g, duration=30.0)
    clean = L.simulate(FIRST, duration=30.0)
    assert not np.array_equal(tr.x, clean.x)
    l, dt = tr.scenario.l, tr.scenario.dt
    fh = tr.estimates["f"][:, :, 0]
    lumped = (tr.f + (g[:, None] - 1.0) * tr.u)[:, :, 0]
    mid = lambda a: 0.5 * (a[1:] + a[:-1])  # noqa: E731
    lhs = np.diff(fh, axis=0) / dt
    unaware = np.abs(lhs - (-l * mid(fh) + l * mid(lumped)))[20:]
    aware = np.abs(lhs - (-l * mid(fh) + l * mid(tr.f[:, :, 0])))[20:]
    assert unaware.max() < 0.02
    assert aware[:, [0, 1, 3, 4]].max() > 10 * unaware.max()
    assert np.array_equal(L.simulate(FIRST, input_gain=1.0, duration=10.0).x,
                          L.simulate(FIRST, duration=10.0).x)


# ----------------------------------------------------------------------- remedy
def test_adaptive_gain_grows_under_noise_and_the_remedy_bounds_it():
    """Noise on every channel: the paper's d_i integrates |r_i| and keeps growing (about
    like t^0.4 here); with a leak (sigma-modification) it levels off, and with a dead zone
    wider than the noise in r_i it stops (semi-implicit, 2000 s)."""
    kw = dict(duration=2000.0, noise_std=0.2, dt=0.1, seed=0)
    peak = lambda tr: tr.estimates["gain"].max(axis=(1, 2))  # noqa: E731
    grow = peak(L.simulate(FIRST, **kw))
    leak = peak(L.simulate(FIRST, **kw, gain_leak=0.05))
    dead = peak(L.simulate(FIRST, **kw, gain_dead_zone=1.5))
    q = len(grow) // 4
    assert grow[-1] > 1.15 * grow[2 * q] > 1.15 * 1.15 * grow[q]  # still growing
    for d in (leak, dead):
        # bounded: the last 1000 s reach no higher than t in [500, 1000] did
        assert d[2 * q:].max() < 1.05 * d[q:2 * q].max() and d[-1] < 0.25 * grow[-1]


def test_remedy_in_the_explicit_rhs():
    kw = dict(duration=200.0, noise_std=0.2, integrator="rk4", dt=0.01)
    plain = L.simulate(FIRST, **kw, seed=0).estimates["gain"][-1].max()
    leak = L.simulate(FIRST, **kw, gain_leak=0.5, seed=0).estimates["gain"][-1].max()
    assert leak < 0.5 * plain


def test_remedy_off_keeps_the_long_horizon_gains_bounded():
    """Axes off: the adaptive gains stay bounded over 2000 s (they settle)."""
    d = L.simulate(FIRST, duration=2000.0, dt=0.1).estimates["gain"].max(axis=(1, 2))
    assert np.all(np.isfinite(d)) and d[-1] <= 1.01 * d[len(d) // 2] + 1e-9


# ----------------------------------------------------------------------- validation
@pytest.mark.parametrize("field, value", [
    ("noise_std", -0.1), ("noise_std", float("nan")), ("noise_std", float("inf")),
    ("noise_std", "0.1"), ("noise_std", {"pos": 0.1}), ("noise_std", {"position": -1.0}),
    ("noise_std", [0.1, 0.2]), ("delay", -0.05), ("delay", 0.07), ("delay", float("nan")),
    ("delay", 10**4), ("packet_loss", 1.0), ("packet_loss", -0.1), ("packet_loss", True),
    ("input_gain", 0.0), ("input_gain", -1.0), ("input_gain", (1.0, 1.0)),
    ("input_gain", (1.0, 1.0, 0.0, 1.0, 1.0)), ("input_gain", float("nan")),
    ("gain_dead_zone", -1.0), ("gain_leak", float("inf")), ("gain_leak", "a"),
])
def test_bad_axis_values_raise_a_config_error_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=f"^{field}"):
        L.get_scenario("paper", **{field: value})


def test_axis_values_are_resolved():
    sc = L.get_scenario("paper", noise_std={"relative": 0.2}, delay=0.15, packet_loss=0.1,
                        input_gain=(1, 2, 1, 1, 1))
    assert sc.noise_vec.tolist() == [0.0, 0.2, 0.0]
    assert sc.delay_steps == 3 and sc.random_axes
    assert sc.input_gain_vec.tolist() == [1, 2, 1, 1, 1]
    assert not L.get_scenario("paper").random_axes


# ----------------------------------------------------------------------- families
def test_robustness_families_draw_in_range_and_train_is_unchanged():
    base = L.get_scenario("paper")
    for seed in range(20):
        tr = get_family("train").sample(np.random.default_rng(seed), base)
        for name in ("noisy", "delayed", "uncertain-gain"):
            fam = get_family(name)
            sc = fam.sample(np.random.default_rng(seed), base)
            # everything train draws is the same; the axis comes on top
            assert np.array_equal(sc.graph_obj.adjacency, tr.graph_obj.adjacency)
            assert np.array_equal(sc.x_init_arr, tr.x_init_arr)
            if name == "noisy":  # one SNR per episode, std = the channel's scale / SNR
                lo, hi = fam.noise_snr
                snr = CHANNEL_SCALE["position"] / sc.noise_vec[0]
                assert lo <= snr <= hi
                np.testing.assert_allclose(sc.noise_vec, np.array(
                    [CHANNEL_SCALE[c] for c in ("position", "relative", "leader_input")]) / snr,
                    rtol=1e-12)
            elif name == "delayed":
                lo, hi = fam.delay_steps
                assert lo <= sc.delay_steps <= hi
                assert fam.loss_range[0] <= sc.packet_loss <= fam.loss_range[1]
            else:
                lo, hi = fam.gain_range
                assert np.all((lo <= sc.input_gain_vec) & (sc.input_gain_vec <= hi))
                assert len(set(sc.input_gain_vec.tolist())) == sc.n
        assert tr.noise_vec.tolist() == [0, 0, 0] and tr.delay_steps == 0
        assert tr.packet_loss == 0 and np.all(tr.input_gain_vec == 1.0)


@pytest.mark.parametrize("family", ["noisy", "delayed", "uncertain-gain"])
@pytest.mark.integration
def test_robustness_families_run_in_the_envs(family):
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    venv = L.make_vec_env("paper", num_envs=2, family=family, seed=0, duration=2.0)
    obs = venv.reset()
    for _ in range(5):
        obs, rew, done, _ = venv.step(np.zeros((venv.num_envs,) + venv.action_space.shape))
    assert np.all(np.isfinite(obs))
