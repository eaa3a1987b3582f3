"""The conventions frameworks rely on: reset infos, unknown keywords, the PettingZoo
module, one default residual scale."""

import json

import gymnasium as gym
import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test

import lfdo_env as L
from lfdo_env import leader_follower_v0, make_env
from lfdo_env.envs.parallel import DEFAULT_RESIDUAL_SCALE
from lfdo_env.errors import ConfigError


@pytest.mark.parametrize("kw", [dict(), dict(order=1, family="train"), dict(control="direct")])
def test_reset_infos_carry_the_step_info_keys(kw):
    env = make_env("paper", duration=1.0, **kw)
    _, r_infos = env.reset(seed=0)
    _, _, _, _, s_infos = env.step({a: env.action_space(a).sample() for a in env.agents})
    for a in env.possible_agents:
        assert set(r_infos[a]) == set(s_infos[a])
        assert r_infos[a]["reward_pos"] == 0.0 and r_infos[a]["t"] == 0.0
        assert all(type(r_infos[a][k]) is type(s_infos[a][k]) for k in s_infos[a])
    genv = gym.make("lfdo_env/LeaderFollower-v0", duration=1.0, **kw)
    _, r_info = genv.reset(seed=0)
    _, _, _, _, s_info = genv.step(genv.action_space.sample())
    assert set(r_info) == set(s_info) and r_info["reward_u"] == 0.0


@pytest.mark.parametrize("make", [
    lambda: make_env("paper", frameskip=4),
    lambda: gym.make("lfdo_env/LeaderFollower-v0", frameskip=4),
    lambda: L.get_scenario("paper", frameskip=4),
    lambda: leader_follower_v0.parallel_env(max_cycles=3, frameskip=4),
])
def test_an_unknown_keyword_is_a_type_error_python_style(make):
    with pytest.raises(TypeError,
                       match=r"^frameskip: got an unexpected keyword argument 'frameskip'"):
        make()
    with pytest.raises(ValueError):  # still a ConfigError for code that catches ValueError
        make()


@pytest.mark.integration
def test_the_unknown_keyword_in_the_vec_env():
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    with pytest.raises(TypeError, match="unexpected keyword argument 'frameskip'"):
        L.make_vec_env("paper", num_envs=1, frameskip=4)


def test_pettingzoo_module_convention():
    max_cycles_test(leader_follower_v0)
    api_test(leader_follower_v0.env(max_cycles=20), num_cycles=30)
    parallel_api_test(leader_follower_v0.parallel_env(max_cycles=20), num_cycles=30)
    env = leader_follower_v0.parallel_env(max_cycles=7, order=1, dt=0.1)
    assert env.scenario.n_steps == 7 and env.scenario.dt == 0.1
    raw = leader_follower_v0.raw_env(max_cycles=3)
    raw.reset(seed=0)
    steps = 0
    for _agent in raw.agent_iter():
        _, _, term, trunc, _ = raw.last()
        raw.step(None if term or trunc else np.zeros(1, np.float32))
        steps += 1
    assert steps == 5 * (3 + 1)  # each follower acts 3 times, then sees the end once
    with pytest.raises(ValueError, match="^max_cycles: give max_cycles or duration"):
        leader_follower_v0.parallel_env(max_cycles=3, duration=1.0)
    with pytest.raises(ValueError, match="^max_cycles"):
        leader_follower_v0.parallel_env(max_cycles=0)


@pytest.mark.integration
def test_one_default_residual_scale_everywhere():
    assert make_env("paper").residual_scale == DEFAULT_RESIDUAL_SCALE == 20.0
    for version in ("v0", "v1"):
        genv = gym.make(f"lfdo_env/LeaderFollower-{version}").unwrapped.par_env
        assert genv.residual_scale == 20.0
    assert leader_follower_v0.parallel_env().residual_scale == 20.0
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    from lfdo_env.baselines.train_residual import Args

    assert Args().residual_scale == "auto"  # lfdo-train's rule (docs/baselines.md)
    assert L.make_vec_env("paper", num_envs=1)._act_scale == 20.0
    for order in (1, 2):
        policy = L.load_policy("residual-ppo", order=order)
        cfg = json.loads(policy.path.with_suffix(".json").read_text())
        if "reward" not in cfg["env_kwargs"]:  # a leader_follower_v0 run: the env default
            assert policy.env_options["residual_scale"] == DEFAULT_RESIDUAL_SCALE
            assert cfg["args"]["residual_scale"] == DEFAULT_RESIDUAL_SCALE
        else:  # a v1 run: the scale its rule gave, recorded as the run's argument
            assert cfg["residual_scale_rule"].startswith("residual_scale = 0.5 * median")
            assert policy.env_options["residual_scale"] == cfg["args"]["residual_scale"] < 20


def test_env_versions_differ_in_their_reward_only():
    """leader_follower_v1 (make_env, LeaderFollower-v1) gives the log-tracking reward,
    leader_follower_v0 (LeaderFollower-v0) version 0's: the same dynamics and observations
    on the same seed, other rewards; each version's module and Gymnasium id name it, and
    reward= selects any reward in any version."""
    from lfdo_env import leader_follower_v1

    kw = dict(max_cycles=20, family="train")
    envs = {0: leader_follower_v0.parallel_env(**kw), 1: leader_follower_v1.parallel_env(**kw)}
    assert envs[0].options.reward == "input" and envs[1].options.reward == "log-tracking"
    assert make_env("paper").options.reward == "log-tracking"
    assert {v: e.metadata["name"] for v, e in envs.items()} == {
        0: "lfdo_leader_follower_v0", 1: "lfdo_leader_follower_v1"}
    for v in (0, 1):
        assert gym.make(f"lfdo_env/LeaderFollower-v{v}").unwrapped.par_env.options.reward == \
            envs[v].options.reward
    assert leader_follower_v0.parallel_env(reward="tracking").options.reward == "tracking"
    out = {}
    for v, env in envs.items():
        obs, _ = env.reset(seed=4)
        for _ in range(5):
            obs, rew, *_ = env.step({a: np.full(1, 0.2, np.float32) for a in env.agents})
        out[v] = (obs, rew)
    for a in envs[0].possible_agents:
        np.testing.assert_array_equal(out[0][0][a], out[1][0][a])
        assert out[0][1][a] != out[1][1][a]
    with pytest.raises(ConfigError, match="^reward: "):
        make_env("paper", reward="squared")
