"""make_vec_env slots act on their own stepped environment: get_attr / set_attr /
env_method / get_images read and change environment ``e`` (slot ``e * N + i``), not a
prototype that never stepped."""

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
pytestmark = pytest.mark.integration

from lfdo_env import make_env, make_vec_env  # noqa: E402
from lfdo_env.core import kernel as kn  # noqa: E402

SEED = 5


def _actions(venv, steps, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = venv.action_space.low, venv.action_space.high
    return [rng.uniform(lo, hi, size=(venv.num_envs, venv.dim)).astype(np.float32)
            for _ in range(steps)]


def _roll_vec(venv, acts):
    out = []
    for a in acts:
        obs, rew, _, _ = venv.step(a)
        out.append((obs.copy(), rew.copy()))
    return out


def _roll_single(env, acts, e, n):
    out = []
    for a in acts:
        o, r, _, _, _ = env.step(dict(zip(env.possible_agents, a[e * n:(e + 1) * n], strict=False)))
        out.append((np.stack(list(o.values())), np.array(list(r.values()), np.float32)))
    return out


def _assert_env_equal(vec_traj, single_traj, e, n):
    for (vo, vr), (so, sr) in zip(vec_traj, single_traj, strict=False):
        np.testing.assert_array_equal(vo[e * n:(e + 1) * n], so)
        np.testing.assert_array_equal(vr[e * n:(e + 1) * n], sr)


def _single(seed, **kw):
    env = make_env("paper", **kw)
    env.reset(seed=seed)
    return env


# -- reading ---------------------------------------------------------------------------
def test_get_attr_reads_each_slots_own_environment():
    venv = make_vec_env("paper", num_envs=2, family="train", duration=1.0, seed=SEED)
    venv.reset()
    n = venv.n
    venv.step(np.zeros((venv.num_envs, 1)))
    venv.step(np.zeros((venv.num_envs, 1)))
    sc = venv.get_attr("scenario")
    assert sc[0] is venv.scenarios[0] and sc[n] is venv.scenarios[1]
    assert venv.scenarios[0] is not venv.scenarios[1]  # family draws differ per env
    dt = venv.scenarios[0].dt
    assert venv.get_attr("t") == [2 * dt] * (2 * n)
    assert venv.get_attr("k", [0, n]) == [venv.scenarios[0].k, venv.scenarios[1].k]
    assert venv.get_attr("l", [1]) == [venv.scenarios[0].l]
    np.testing.assert_array_equal(venv.get_attr("tau", [n])[0], venv.scenarios[1].tau_vec)
    assert venv.get_attr("residual_scale", [3]) == [20.0]
    assert venv.get_attr("render_mode") == [None] * (2 * n)
    assert venv.get_attr("agent", [n + 2]) == ["follower_3"]
    assert venv.get_attr("env_index", [n - 1, n]) == [0, 1]
    # shared read-only options stay readable
    assert venv.get_attr("control", [0]) == ["residual"]
    assert venv.get_attr("u_max", [0]) == [100.0]
    assert venv.get_attr("w_pos", [0]) == [1.0] and venv.get_attr("w_u", [0]) == [0.01]
    assert venv.get_attr("family", [0])[0].name == "train"
    assert venv.get_attr("observation_space", [0]) == [venv.observation_space]
    assert venv.get_attr("action_space", [0]) == [venv.action_space]
    # anything else is an AttributeError naming it (has_attr says False), not the prototype's
    with pytest.raises(AttributeError, match="^batch: .*'batch'"):
        venv.get_attr("batch")
    with pytest.raises(AttributeError, match="nope"):
        venv.get_attr("nope", [0])
    assert venv.has_attr("k") and not venv.has_attr("nope")
    # user tags live on their slot only
    venv.set_attr("tag", "x", [1])
    assert venv.get_attr("tag", [1]) == ["x"]
    with pytest.raises(AttributeError, match="tag"):
        venv.get_attr("tag", [2])
    assert venv.env_method("get_wrapper_attr", "t", indices=[n]) == [2 * dt]


def test_time_restarts_per_environment_after_its_autoreset():
    venv = make_vec_env("paper", num_envs=2, duration=0.2, seed=SEED)  # 4 steps
    venv.reset()
    for _ in range(4):
        venv.step(np.zeros((venv.num_envs, 1)))
    assert venv.get_attr("t") == [0.0] * venv.num_envs


# -- writing gains ---------------------------------------------------------------------
@pytest.mark.parametrize("name,value,order", [("k", 2.0, 2), ("l", 3.0, 2), ("k", 1.5, 1),
                                              ("l", 0.4, 1)])
def test_gain_set_before_the_first_step_is_a_fresh_env_with_that_gain(name, value, order):
    kw = dict(family="train", duration=1.0, order=order)
    venv = make_vec_env("paper", num_envs=3, seed=SEED, **kw)
    venv.reset()
    n = venv.n
    venv.set_attr(name, value, indices=[n + 2])  # any slot of env 1 changes env 1
    assert venv.get_attr(name) == [getattr(venv.scenarios[0], name)] * n + [value] * n + \
        [getattr(venv.scenarios[2], name)] * n
    assert getattr(venv.scenarios[1], name) == value
    acts = _actions(venv, 8)
    traj = _roll_vec(venv, acts)
    for e in range(3):
        new = {name: value} if e == 1 else {}
        env = _single(SEED + e * n, **kw, **new)
        _assert_env_equal(traj, _roll_single(env, acts, e, n), e, n)


@pytest.mark.parametrize("order", [1, 2])
def test_l_set_mid_episode_changes_only_that_env_keeping_its_estimate(order):
    kw = dict(family="train", duration=1.0, order=order)
    a, b = (make_vec_env("paper", num_envs=2, seed=SEED, **kw) for _ in range(2))
    a.reset(), b.reset()
    n = a.n
    acts = _actions(a, 10)
    _roll_vec(a, acts[:4]), _roll_vec(b, acts[:4])
    est = a.batch.out[:, [kn.OUT_F, kn.OUT_V]].copy()
    a.set_attr("l", 4.0, indices=[0])
    assert a.get_attr("l") == [4.0] * n + [b.scenarios[1].l] * n
    # the observer's estimate z + l x is continuous across the change
    np.testing.assert_allclose(a.batch.out[:, [kn.OUT_F, kn.OUT_V]], est, rtol=1e-12, atol=1e-12)
    ta, tb = _roll_vec(a, acts[4:]), _roll_vec(b, acts[4:])
    assert not np.array_equal(ta[-1][0][:n], tb[-1][0][:n])  # env 0 changed
    for (oa, ra), (ob, rb) in zip(ta, tb, strict=False):  # env 1 did not, bit for bit
        np.testing.assert_array_equal(oa[n:], ob[n:])
        np.testing.assert_array_equal(ra[n:], rb[n:])


def test_k_set_mid_episode_changes_the_next_step_and_persists_over_resets():
    kw = dict(duration=0.2)  # 4 steps
    a, b = (make_vec_env("paper", num_envs=2, seed=SEED, **kw) for _ in range(2))
    a.reset(), b.reset()
    n = a.n
    acts = _actions(a, 8)
    _roll_vec(a, acts[:2]), _roll_vec(b, acts[:2])
    a.set_attr("k", 3.0, indices=[n])
    ta, tb = _roll_vec(a, acts[2:3]), _roll_vec(b, acts[2:3])
    assert not np.array_equal(ta[0][0][n:], tb[0][0][n:])  # the very next step uses it
    np.testing.assert_array_equal(ta[0][0][:n], tb[0][0][:n])
    _roll_vec(a, acts[3:4])  # episode ends; env 1 restarts
    assert a.get_attr("t", [n]) == [0.0]
    assert a.get_attr("k", [n]) == [3.0] and a.scenarios[1].k == 3.0
    # the new episode is make_env(k=3) seeded with the env's RNG: compare episode 2
    single = make_env("paper", k=3.0, **kw)
    single.reset(seed=SEED + n)
    _roll_single(single, acts[:4], 1, n)
    obs2, _ = single.reset()
    np.testing.assert_array_equal(a._obs()[n:], np.stack(list(obs2.values())))
    a.set_attr("k", None, indices=[n])  # back to the scenario's gain at the next reset
    assert a.get_attr("k", [n]) == [3.0]
    _roll_vec(a, acts[:4])
    assert a.get_attr("k", [n]) == [0.5]


def test_bad_gains_and_read_only_names_are_refused_by_name():
    venv = make_vec_env("paper", num_envs=2, duration=1.0, seed=SEED)
    venv.reset()
    for name in ("k", "l", "residual_scale"):
        for bad in (0.0, -1.0, float("nan"), float("inf"), "2", True):
            with pytest.raises(ValueError, match=f"^{name}: expected a positive finite"):
                venv.set_attr(name, bad, indices=[0])
    assert venv.get_attr("k", [0]) == [0.5] and venv.get_attr("residual_scale", [0]) == [20.0]
    for name in ("control", "t", "tau", "agent", "env_index", "render_mode", "u_max"):
        with pytest.raises(AttributeError, match=f"^{name}: read-only"):
            venv.set_attr(name, 1, indices=[0])


# -- residual_scale ----------------------------------------------------------------------
def test_residual_scale_is_per_environment():
    kw = dict(family="train", duration=1.0)
    venv = make_vec_env("paper", num_envs=2, seed=SEED, **kw)
    venv.reset()
    n = venv.n
    venv.set_attr("residual_scale", 5.0, indices=[n + 1])
    assert venv.get_attr("residual_scale") == [20.0] * n + [5.0] * n
    acts = _actions(venv, 6)
    traj = _roll_vec(venv, acts)
    _assert_env_equal(traj, _roll_single(_single(SEED, **kw), acts, 0, n), 0, n)
    env1 = _single(SEED + n, residual_scale=5.0, **kw)
    _assert_env_equal(traj, _roll_single(env1, acts, 1, n), 1, n)


# -- scenario ----------------------------------------------------------------------------
def test_scenario_plays_from_the_next_reset_until_set_back_to_none():
    kw = dict(duration=0.2)  # 4 steps
    venv = make_vec_env("paper", num_envs=2, family="train", seed=SEED, **kw)
    venv.reset()
    n = venv.n
    base = venv.get_attr("base_scenario", [0])[0]
    before = venv.scenarios[0]
    venv.set_attr("scenario", base, indices=[3])  # any slot of env 0
    assert venv.scenarios[0] is before  # the running episode is untouched
    venv.seed(SEED)
    obs = venv.reset()
    assert venv.scenarios[0] is base and venv.scenarios[1] is not base
    assert venv.get_attr("scenario", [0, n - 1]) == [base, base]
    single = make_env("paper", **kw)  # the base scenario, no family, same seed
    o, _ = single.reset(seed=SEED)
    np.testing.assert_array_equal(obs[:n], np.stack(list(o.values())))
    for _ in range(4):  # it stays over the auto-reset
        venv.step(np.zeros((venv.num_envs, 1)))
    assert venv.scenarios[0] is base
    venv.set_attr("scenario", None, indices=[0])
    venv.reset()
    assert venv.scenarios[0] is not base and venv.scenarios[0].name == before.name  # drawn
    with pytest.raises(ValueError, match="^scenario: order=1 is incompatible"):
        venv.set_attr("scenario", "paper-first-order", indices=[0])
    with pytest.raises(ValueError, match="^scenario: unknown scenario 'nope'"):
        venv.set_attr("scenario", "nope", indices=[0])
    with pytest.raises(ValueError, match="^scenario: expected a Scenario"):
        venv.set_attr("scenario", 3, indices=[0])


# -- env_method ----------------------------------------------------------------------------
def test_env_method_acts_on_the_slots_stepped_environment():
    kw = dict(family="train", duration=1.0)
    venv = make_vec_env("paper", num_envs=2, seed=SEED, **kw)
    venv.reset()
    n = venv.n
    acts = _actions(venv, 3)
    _roll_vec(venv, acts)
    st = venv.env_method("state", indices=[0, n + 4])
    for e, s in enumerate(st):
        env = _single(SEED + e * n, **kw)
        _roll_single(env, acts, e, n)
        np.testing.assert_array_equal(s, env.state())
        assert s.dtype == np.float32
    assert venv.env_method("get_wrapper_attr", "k", indices=[n]) == [venv.scenarios[1].k]
    venv.set_attr("hello", lambda x: x + 1, indices=[2])
    assert venv.env_method("hello", 1, indices=[2]) == [2]
    with pytest.raises(ValueError, match="^reset: .*venv.reset"):
        venv.env_method("reset", indices=[0])
    with pytest.raises(AttributeError, match="^nope: .*'nope'"):
        venv.env_method("nope")
    with pytest.raises(ValueError, match="render_mode='rgb_array'"):
        venv.env_method("render", indices=[0])


# -- rendering -----------------------------------------------------------------------------
@pytest.mark.parametrize("kw", [dict(family="train", duration=1.0),
                                dict(dim=2, duration=1.0)])
def test_images_are_the_parallel_envs_pictures(kw):
    venv = make_vec_env("paper", num_envs=2, seed=SEED, render_mode="rgb_array", **kw)
    venv.reset()
    n = venv.n
    acts = _actions(venv, 6)
    _roll_vec(venv, acts)
    imgs = venv.get_images()
    assert len(imgs) == venv.num_envs
    assert all(imgs[i] is imgs[0] for i in range(n)) and imgs[n] is not imgs[0]
    for e in range(2):
        env = _single(SEED + e * n, render_mode="rgb_array", **kw)
        _roll_single(env, acts, e, n)
        ref = env.render()
        img = imgs[e * n]
        assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
        assert img.min() < img.max()
        np.testing.assert_array_equal(img, ref)
    assert not np.array_equal(imgs[0], imgs[n])
    np.testing.assert_array_equal(venv.env_method("render", indices=[n + 1])[0], imgs[n])
    big = venv.render()
    assert big.ndim == 3 and big.shape[0] > imgs[0].shape[0]


def test_images_restart_with_each_environments_episode():
    kw = dict(duration=0.2)
    venv = make_vec_env("paper", num_envs=1, seed=SEED, render_mode="rgb_array", **kw)
    venv.reset()
    for _ in range(4):  # ends and auto-resets
        venv.step(np.zeros((venv.num_envs, 1)))
    env = make_env("paper", render_mode="rgb_array", **kw)
    env.reset(seed=SEED)
    for _ in range(4):
        env.step({a: np.zeros(1, np.float32) for a in env.possible_agents})
    env.reset()  # the vec env's RNG went on from the first episode, as this one's
    np.testing.assert_array_equal(venv.get_images()[0], env.render())


def test_rendering_needs_rgb_array_mode():
    venv = make_vec_env("paper", num_envs=2, duration=1.0, seed=SEED)
    venv.reset()
    for call in (venv.get_images, venv.render):
        with pytest.raises(ValueError, match="render_mode='rgb_array'.*make_vec_env"):
            call()
    with pytest.raises(ValueError, match="^render_mode: make_vec_env takes None or 'rgb_array'"):
        make_vec_env("paper", num_envs=1, render_mode="human")


# -- episode infos (as VecMonitor writes them) -------------------------------------------
def _episodes(venv, steps, acts):
    """Each slot's finished episodes as ``(slot, r, l)`` from the "episode" infos."""
    got = []
    venv.reset()
    for a in acts[:steps]:
        _, _, dones, infos = venv.step(a)
        for k in np.flatnonzero(dones):
            ep = infos[k]["episode"]
            assert set(ep) == {"r", "l", "t"}
            got.append((int(k), ep["r"], ep["l"], ep["t"]))
        assert all("episode" not in infos[k] for k in np.flatnonzero(~dones))
    return got


def test_episode_infos_are_vecmonitors():
    from stable_baselines3.common.vec_env import VecMonitor

    # divergence ends some episodes early: lengths differ between environments
    kw = dict(num_envs=3, family="train", duration=0.5, seed=SEED, divergence_bound=4.0)
    acts = [a * 50 for a in _actions(make_vec_env("paper", **kw), 30)]
    ours = _episodes(make_vec_env("paper", **kw), 30, acts)
    mon = _episodes(VecMonitor(make_vec_env("paper", **kw)), 30, acts)
    assert len(ours) == len(mon) > 2 * 3 * 5  # every slot (3 envs x 5) finished episodes
    assert len({length for _, _, length, _ in ours}) > 1
    for (k, r, length, t), (k2, r2, l2, _) in zip(ours, mon, strict=True):
        assert k == k2 and r == r2 and length == l2  # VecMonitor's own sums: same numbers
        assert type(r) is type(r2) is np.float32 and type(length) is type(l2) is np.int32
        assert isinstance(t, float) and t >= 0.0
    # the returns are the slots' reward sums over their episodes
    venv = make_vec_env("paper", **kw)
    venv.reset()
    acc = np.zeros(venv.num_envs, np.float32)
    for a in acts:
        _, rew, dones, infos = venv.step(a)
        acc += rew
        for k in np.flatnonzero(dones):
            assert infos[k]["episode"]["r"] == acc[k]
            acc[k] = 0


def test_sb3_reads_one_episode_per_finished_slot_with_or_without_vecmonitor():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    kw = dict(num_envs=2, duration=0.5, seed=SEED)  # 10-step episodes
    for venv in (make_vec_env("paper", **kw), VecMonitor(make_vec_env("paper", **kw))):
        model = PPO("MlpPolicy", venv, n_steps=20, batch_size=40, n_epochs=1, seed=0)
        model.learn(20)
        # two episodes per slot in 20 steps, no more (VecMonitor's keys replace ours)
        assert len(model.ep_info_buffer) == 2 * venv.num_envs
        assert all(ep["l"] == 10 for ep in model.ep_info_buffer)
