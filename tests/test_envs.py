"""Environments: PettingZoo / Gymnasium / SB3 checkers, reproduction of simulate(),
locality of observations, pickling, determinism, errors."""

from __future__ import annotations

import itertools
import warnings

import cloudpickle
import gymnasium
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import lfdo_env
from lfdo_env import make_env, simulate
from lfdo_env.envs import FAMILIES, ReferencePolicy, get_family
from lfdo_env.envs.families import HELDOUT_SEEDS
from lfdo_env.envs.features import obs_dim, obs_names

SHORT = 2.0  # seconds of simulated time in the API tests (40 control steps)

# (name, kwargs) in the style of MPE2's all_parameter_combs_test.py
SETUPS = [
    ("paper-graph", {}),
    ("line", {"graph": "line"}),
    ("star", {"graph": "star", "leader_links": [0.0, 1.0, 0.0, 0.0, 2.0]}),
    ("random", {"graph": "random", "graph_seed": 3}),
    ("family-train", {"family": "train"}),
    ("family-heldout", {"family": "heldout"}),
    ("family-ood-large", {"family": "ood-large"}),
    ("family-ood-fast", {"family": "ood-fast"}),
]
GRID = [dict(order=o, dim=d, control=c, **kw)
        for (o, d, c, (_, kw)) in itertools.product((1, 2), (1, 2), ("residual", "direct"), SETUPS)]
IDS = [f"o{g['order']}-d{g['dim']}-{g['control']}-{name}"
       for (o, d, c, (name, _)), g in zip(
           itertools.product((1, 2), (1, 2), ("residual", "direct"), SETUPS), GRID, strict=False)]


def zeros(env):
    return {a: np.zeros(env.dim, np.float32) for a in env.agents}


# --------------------------------------------------------------------------- checkers
@pytest.mark.parametrize("kw", GRID, ids=IDS)
def test_parallel_api_and_seed(kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # PettingZoo reports API problems as warnings
        env = make_env("paper", duration=SHORT, **kw)
        parallel_api_test(env, num_cycles=100)
        parallel_seed_test(lambda: make_env("paper", duration=SHORT, **kw), num_cycles=100)
    obs, _ = env.reset(seed=1)
    for a in env.possible_agents:
        assert env.observation_space(a).contains(obs[a])
        assert obs[a].shape == (obs_dim(kw["order"], kw["dim"]),)
    assert len(obs_names(kw["order"], kw["dim"])) == env.feats.obs_dim
    st = env.state()
    assert st.shape == env.state_space.shape and np.all(np.isfinite(st))


@pytest.mark.parametrize("kw", [dict(), dict(order=1, dim=2, control="direct", family="train")])
@pytest.mark.integration
def test_gymnasium_and_sb3_checkers(kw):
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gymnasium.make("lfdo_env/LeaderFollower-v0", scenario="paper", duration=SHORT, **kw)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")  # unbounded Box, on purpose
        warnings.filterwarnings("ignore", message=".*symmetric and normalized.*")
        check_env(env.unwrapped)
        sb3_check_env(env.unwrapped, warn=True)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert isinstance(r, float) and not term and not trunc
    assert set(info) >= {"reward_pos", "reward_vel", "reward_u", "diverged"}


def test_gym_view_is_the_parallel_env():
    g = lfdo_env.envs.LeaderFollowerGymEnv("paper", duration=SHORT, reward_reduction="mean")
    p = make_env("paper", duration=SHORT)
    og, _ = g.reset(seed=0)
    op, _ = p.reset(seed=0)
    np.testing.assert_array_equal(og, np.concatenate([op[a] for a in p.possible_agents]))
    a = np.linspace(-1, 1, 5).astype(np.float32)
    og, rg, *_ = g.step(a)
    op, rp, *_ = p.step(dict(zip(p.possible_agents, a[:, None], strict=False)))
    np.testing.assert_array_equal(og, np.concatenate([op[x] for x in p.possible_agents]))
    assert rg == pytest.approx(np.mean(list(rp.values())), rel=1e-12)


# --------------------------------------------------------------------------- reference
@pytest.mark.parametrize("order,dim", [(1, 1), (2, 1), (2, 2)])
def test_zero_residual_reproduces_simulate(order, dim):
    env = make_env("paper", order=order, dim=dim, duration=10.0, v_init=None if order == 1 else
                   (0.0, 1.0, -2.0, 3.0, 0.0, -1.0))
    sc = env.scenario
    tr = simulate(sc)
    env.reset(seed=0)
    pol = ReferencePolicy(env)
    k = 0
    while env.agents:
        env.step(pol())
        k += 1
        assert np.max(np.abs(env.batch.block("x")[0] - tr.x[k])) < 1e-12
        assert np.max(np.abs(env.batch.block("x0")[0] - tr.x0[k])) < 1e-12
    assert k == sc.n_steps


def test_zero_residual_gym_view_reproduces_simulate():
    env = gymnasium.make("lfdo_env/LeaderFollower-v0", scenario="paper", duration=5.0)
    tr = simulate("paper", duration=5.0)
    env.reset(seed=0)
    pol = ReferencePolicy(env)
    batch = env.unwrapped.par_env.batch
    for k in range(1, 101):
        env.step(pol())
        assert np.max(np.abs(batch.block("x")[0] - tr.x[k])) < 1e-12


@pytest.mark.parametrize("scenario", ["paper", "paper-first-order"])
def test_direct_reference_policy_close_to_simulate(scenario):
    env = make_env(scenario, control="direct", duration=20.0)
    tr = simulate(scenario, duration=20.0)
    env.reset(seed=0)
    pol = ReferencePolicy(env)
    dev, k = 0.0, 0
    while env.agents:
        acts = pol()
        np.testing.assert_allclose(np.stack(list(acts.values())),
                                   env.batch.out[0, lfdo_env.core.kernel.OUT_UREF], atol=1e-5)
        env.step(acts)
        k += 1
        dev = max(dev, np.max(np.abs(env.batch.block("x")[0] - tr.x[k])))
    assert dev < 0.3  # measured 0.22 (2nd order) and 0.16 (1st order); documented in the env


# --------------------------------------------------------------------------- locality
def _obs_after(env, perturb):
    b = env.batch
    y0 = b.y.copy()
    sig0 = b.sig.copy()
    perturb(b)
    b._observe_slot(0)
    env.feats.compute()
    obs = env.feats.obs[0].copy()
    b.y[:] = y0
    b.sig[:] = sig0
    b._observe_slot(0)
    env.feats.compute()
    return obs


@pytest.mark.parametrize("kw", [dict(order=2, dim=1), dict(order=1, dim=2),
                                dict(order=2, dim=2, family="ood-large")])
def test_observation_locality(kw):
    env = make_env("paper", duration=5.0, **kw)
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(30):
        env.step({a: rng.uniform(-1, 1, env.dim) for a in env.agents})
    base = _obs_after(env, lambda b: None)
    g = env.scenario.graph_obj
    blocks = ["x", "v", "uh", "d", "zv0", "zf0", "zv", "zf"]
    n = env.n
    for j in range(n):
        def pert(b, j=j):
            for name in blocks:
                b.block(name)[0, j] += rng.normal(size=env.dim) + 1.0
        obs = _obs_after(env, pert)
        for i in range(n):
            if i == j:
                assert not np.allclose(obs[i], base[i])
            elif j in g.neighbors[i]:
                assert not np.allclose(obs[i], base[i]), (i, j)
            else:  # non-neighbour: bit-for-bit unchanged
                np.testing.assert_array_equal(obs[i], base[i], err_msg=f"{i} sees {j}")

    # the leader: linked followers see its position, their neighbours see it only through
    # the linked followers' shared estimates (hat v0_j = z_j + b_j x0); nobody else
    def pert_x0(b):
        b.block("x0")[0] += 1.0
    obs = _obs_after(env, pert_x0)
    linked = set(np.flatnonzero(g.leader_links > 0).tolist())
    for i in range(n):
        if i in linked:
            assert not np.allclose(obs[i], base[i])
        elif not linked & set(g.neighbors[i].tolist()):
            np.testing.assert_array_equal(obs[i], base[i])

    def pert_hidden(b):  # true v0, f0 and every f_i: invisible to every follower
        if env.order == 2:
            b.block("v0")[0] += 1.0
        b.sig[0, env.dim:, 0] += 5.0
    obs = _obs_after(env, pert_hidden)
    np.testing.assert_array_equal(obs, base)


# --------------------------------------------------------------------------- episodes
@pytest.mark.parametrize("reward", ["input", "tracking", "log-tracking"])
@pytest.mark.parametrize("family", [None, "uncertain-gain"])
def test_rewards_and_infos(reward, family):
    """Each reward of lfdo_env.envs.reward.REWARDS from the state, the applied input and
    the true signals, written out in NumPy: ``input`` charges ||u_i||^2, the tracking
    rewards ||g_i u_i + f_i - u_0 - f_0||^2 (g_i from the uncertain-gain family), and
    ``log-tracking`` takes log(1 + e / LOG_FLOOR^2) of each squared error."""
    from lfdo_env.envs.features import eval_channels
    from lfdo_env.envs.reward import LOG_FLOOR

    env = make_env("paper", duration=SHORT, w_pos=2.0, w_vel=0.5, w_u=0.1, reward=reward,
                   family=family)
    env.reset(seed=3)
    for _ in range(3):
        _, rew, _, _, infos = env.step({a: np.full(1, 0.3, np.float32) for a in env.agents})
    b = env.batch
    dt, n = b.dt, b.n
    sig = eval_channels(b, b.t)[0]  # u0, f0, f_1..N at the step's end
    gain = env.scenario.input_gain_vec
    assert family is None or np.ptp(gain) > 0  # the gains differ between followers
    ell = (lambda e: np.log1p(e / LOG_FLOOR ** 2)) if reward == "log-tracking" else (lambda e: e)
    for i, a in enumerate(env.possible_agents):
        pos = -2.0 * dt * ell(np.sum((b.block("x")[0, i] - b.block("x0")[0]) ** 2))
        vel = -0.5 * dt * ell(np.sum((b.block("v")[0, i] - b.block("v0")[0]) ** 2))
        u = b.out[0, 0, i]
        e_u = u ** 2 if reward == "input" else (gain[i] * u + sig[2 + i] - sig[0] - sig[1]) ** 2
        eff = -0.1 * dt * ell(np.sum(e_u))
        assert sig.shape == (2 + n,) and infos[a]["reward_pos"] == pytest.approx(pos, rel=1e-12)
        assert infos[a]["reward_vel"] == pytest.approx(vel, rel=1e-12)
        assert infos[a]["reward_u"] == pytest.approx(eff, rel=1e-12)
        assert rew[a] == pytest.approx(pos + vel + eff, rel=1e-12)
    env2 = make_env("paper", duration=SHORT, w_pos=2.0, w_vel=0.5, w_u=0.1, shared_reward=True,
                    reward=reward, family=family)
    env2.reset(seed=3)
    for _ in range(3):
        _, rew2, *_ = env2.step({a: np.full(1, 0.3, np.float32) for a in env2.agents})
    assert len(set(rew2.values())) == 1
    assert rew2["follower_1"] == pytest.approx(np.mean(list(rew.values())), rel=1e-12)


def test_truncation_at_duration():
    env = make_env("paper", duration=0.5)
    env.reset(seed=0)
    for _k in range(10):
        assert env.agents
        _, _, term, trunc, infos = env.step(zeros(env))
    assert all(trunc.values()) and not any(term.values()) and env.agents == []
    assert infos["follower_1"]["t"] == pytest.approx(0.5)


@pytest.mark.parametrize("u", [1e3, 1e38])
def test_divergence_terminates_never_nan(u):
    env = make_env("paper", control="direct", u_max=u, divergence_bound=50.0, duration=SHORT)
    env.reset(seed=0)
    for _ in range(40):
        obs, rew, term, trunc, infos = env.step({a: np.full(1, u) for a in env.agents})
        assert all(np.all(np.isfinite(o)) for o in obs.values())
        assert all(np.isfinite(r) for r in rew.values())
        if any(term.values()):
            break
    assert all(term.values()) and not any(trunc.values())
    assert infos["follower_1"]["diverged"] and env.agents == []
    assert np.all(np.isfinite(env.state()))


def test_nan_state_is_flagged_and_hidden():
    env = make_env("paper", duration=SHORT)
    env.reset(seed=0)
    env.step(zeros(env))
    env.batch.y[0, :] = np.nan
    env.batch.out[0, :] = np.inf
    env.feats.compute()
    assert env.feats.div[0]
    assert np.all(np.isfinite(env.feats.obs)) and np.all(np.isfinite(env.feats.rew))
    assert np.all(np.isfinite(env.feats.terms))


# --------------------------------------------------------------------------- pickling, seeds
@pytest.mark.integration
def test_cloudpickle_round_trip():
    pytest.importorskip("matplotlib", reason="rgb_array rendering needs matplotlib (plot extra)")
    env = make_env("paper", family="train", dim=2, duration=SHORT, render_mode="rgb_array")
    env.reset(seed=11)
    rng = np.random.default_rng(1)
    for _ in range(5):
        env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    env.render()
    clone = cloudpickle.loads(cloudpickle.dumps(env))
    for _ in range(10):
        acts = {a: rng.uniform(-1, 1, 2) for a in env.agents}
        o1, r1, *_ = env.step(acts)
        o2, r2, *_ = clone.step(acts)
        assert r1 == r2
        for a in o1:
            np.testing.assert_array_equal(o1[a], o2[a])
    o1, _ = env.reset(seed=5)
    o2, _ = clone.reset(seed=5)
    np.testing.assert_array_equal(o1["follower_1"], o2["follower_1"])


def test_determinism_under_seed():
    def roll(seed):
        env = make_env("paper", family="ood-fast", order=1, duration=SHORT)
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        out = [np.stack(list(obs.values()))]
        while env.agents:
            obs, rew, *_ = env.step({a: rng.uniform(-1, 1, 1) for a in env.agents})
            out.append(np.stack(list(obs.values())))
        return np.array(out), env.scenario
    a, sa = roll(3)
    b, sb = roll(3)
    c, sc = roll(4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    np.testing.assert_array_equal(sa.graph_obj.adjacency, sb.graph_obj.adjacency)


def test_families():
    base = lfdo_env.get_scenario("paper", order=1, dim=2, duration=SHORT)
    for _name, fam in FAMILIES.items():
        sc = fam.sample(np.random.default_rng(0), base)
        assert sc.n == fam.n_followers and sc.order == 1 and sc.dim == 2
        assert sc.duration == SHORT
    assert get_family("ood-large").n_followers == 10
    assert get_family("ood-fast").speed == 3.0
    assert min(HELDOUT_SEEDS) >= 10**6
    env = make_env("paper", family="train")
    env.reset(seed=0)
    g1 = env.scenario.graph_obj.adjacency.copy()
    graphs = set()
    for s in range(12):
        env.reset(seed=s)
        graphs.add(env.scenario.graph_obj.adjacency.tobytes())
    assert len(graphs) > 3  # the graph really is drawn
    env.reset(seed=0)
    np.testing.assert_array_equal(env.scenario.graph_obj.adjacency, g1)


# --------------------------------------------------------------------------- errors
@pytest.fixture
def live_env():
    env = make_env("paper", duration=SHORT)
    env.reset(seed=0)
    return env


def test_bad_actions(live_env):
    env = live_env
    good = zeros(env)
    with pytest.raises(ValueError, match=r"^actions: unknown agent 'follower_9'"):
        env.step({**good, "follower_9": np.zeros(1)})
    with pytest.raises(ValueError, match=r"^actions: unknown agent 'leader'"):
        env.step({**{k: v for k, v in good.items() if k != "follower_2"}, "leader": np.zeros(1)})
    with pytest.raises(ValueError, match=r"^actions: missing action for agent 'follower_3'"):
        env.step({k: v for k, v in good.items() if k != "follower_3"})
    with pytest.raises(ValueError, match=r"^actions\['follower_2'\]: expected shape \(1,\)"):
        env.step({**good, "follower_2": np.zeros(2)})
    with pytest.raises(ValueError, match=r"^actions\['follower_4'\]: every entry must be finite"):
        env.step({**good, "follower_4": np.array([np.nan])})
    with pytest.raises(ValueError, match=r"^actions\['follower_1'\]: every entry must be finite"):
        env.step({**good, "follower_1": np.array([np.inf])})
    with pytest.raises(ValueError, match=r"^actions\['follower_1'\]: expected a numeric"):
        env.step({**good, "follower_1": "left"})
    with pytest.raises(ValueError, match=r"^actions: expected a dict"):
        env.step([np.zeros(1)] * 5)
    env.step(good)  # the env still works after rejected actions
    while env.agents:
        env.step(zeros(env))
    with pytest.raises(ValueError, match=r"^actions: the episode has ended"):
        env.step(good)
    fresh = make_env("paper", duration=SHORT)
    with pytest.raises(ValueError, match=r"^actions: the episode has ended .*reset"):
        fresh.step(good)


def test_bad_gym_action():
    env = lfdo_env.envs.LeaderFollowerGymEnv("paper", duration=SHORT)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"^action: expected shape"):
        env.step(np.zeros(3))


@pytest.mark.parametrize("kwargs,name", [
    (dict(scenario="nope"), "scenario"),
    (dict(colour=1), "colour"),
    (dict(control="torque"), "control"),
    (dict(family="ood-huge"), "family"),
    (dict(family="train", graph="ring"), "graph"),
    (dict(residual_scale=0.0), "residual_scale"),
    (dict(u_max=-1.0), "u_max"),
    (dict(u_max=1e300), "u_max"),
    (dict(w_pos=-1.0), "w_pos"),
    (dict(obs_scale=float("nan")), "obs_scale"),
    (dict(render_mode="ascii"), "render_mode"),
    (dict(divergence_bound=0), "divergence_bound"),
    (dict(controller="pid"), "controller"),
    (dict(order=3), "order"),
])
def test_bad_options(kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name}"):
        make_env(**kwargs)
    if "scenario" not in kwargs and "render_mode" not in kwargs:
        with pytest.raises(ValueError, match=rf"^{name}"):
            gymnasium.make("lfdo_env/LeaderFollower-v0", **kwargs)


# --------------------------------------------------------------------------- render, speed
@pytest.mark.parametrize("dim", [1, 2])
@pytest.mark.integration
def test_render_rgb_array(dim):
    pytest.importorskip("matplotlib", reason="rgb_array rendering needs matplotlib (plot extra)")
    env = make_env("paper", dim=dim, duration=SHORT, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(5):
        env.step(zeros(env))
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert img.std() > 0
    env.close()


def test_state_carries_the_true_signals_now_also_after_a_reset_to_another_scenario():
    """state() reuses the signals compute() evaluated; it must never show stale ones."""
    from lfdo_env.envs.features import eval_channels

    env = make_env(family="train")
    env.reset(seed=0)
    b, ft = env.batch, env.feats
    n, d = b.n, b.dim
    lo = (1 + n) * 2 * d  # x0, v0, x, v blocks come first (second order)

    def truth():
        return eval_channels(b, b.t)[0] * ft.obs_scale

    for _ in range(3):
        env.step({a: env.action_space(a).sample() for a in env.agents})
    # state() is float32
    np.testing.assert_allclose(env.state()[lo:lo + b.C], truth(), rtol=1e-6, atol=1e-9)
    env.reset(seed=1)  # other signals, step 0 again
    np.testing.assert_allclose(env.state()[lo:lo + b.C], truth(), rtol=1e-6, atol=1e-9)
    b.step()  # the batch moved without compute(): state() evaluates afresh
    np.testing.assert_allclose(env.state()[lo:lo + b.C], truth(), rtol=1e-6, atol=1e-9)
