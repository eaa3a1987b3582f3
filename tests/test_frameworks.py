"""The framework recipes in examples/frameworks/ (SuperSuit + SB3, Tianshou, skrl): each file
runs as a subprocess, exits 0, reports the env steps it did and finite returns, and repeats
itself exactly under the same seed. Each test skips where its framework is not installed
(the ``frameworks`` extra), and the upstream failures the recipes work around are pinned
here: if one is fixed upstream its test skips and says the workaround can go."""

import math
import os
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

# every test runs a framework (the frameworks extra), most of them its recipe as a subprocess
pytestmark = pytest.mark.integration

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "frameworks"


def run_example(name, *args, cwd, prelude=None, timeout=300):
    """Run ``examples/frameworks/<name>`` in ``cwd`` (optionally after ``prelude`` code, in
    the same interpreter); its last stdout line parsed as ``key=value`` pairs."""
    path = str(EXAMPLES / name)
    if prelude is None:
        cmd = [sys.executable, path, *map(str, args)]
    else:
        code = (f"import runpy, sys\nsys.argv = [{path!r}] + {list(map(str, args))!r}\n{prelude}\n"
                f"runpy.run_path({path!r}, run_name='__main__')\n")
        cmd = [sys.executable, "-c", code]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}  # tiny nets: threads only contend
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, res.stderr[-3000:]
    assert list(Path(cwd).iterdir()) == [], "the example must not write files"
    lines = res.stdout.strip().splitlines()
    fields = dict(f.split("=", 1) for f in lines[-1].split()[1:])
    return lines, fields


# Counts the ParallelEnv's steps and resets in the example's process, printed last.
COUNT_STEPS = """
import atexit
import lfdo_env.envs.parallel as P
n = {"steps": 0, "resets": 0}
_step, _reset = P.LeaderFollowerParallelEnv.step, P.LeaderFollowerParallelEnv.reset
def step(self, a):
    n["steps"] += 1
    return _step(self, a)
def reset(self, *a, **k):
    n["resets"] += 1
    return _reset(self, *a, **k)
P.LeaderFollowerParallelEnv.step, P.LeaderFollowerParallelEnv.reset = step, reset
atexit.register(lambda: print("counts steps=%(steps)d resets=%(resets)d" % n))
"""


# -- SuperSuit + stable-baselines3 ----------------------------------------------------------
@pytest.mark.slow
def test_supersuit_sb3_example_is_seeded_and_repeatable(tmp_path):
    pytest.importorskip("supersuit", reason="needs SuperSuit (the frameworks extra)")
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    for d in "ab":
        (tmp_path / d).mkdir()
    lines, a = run_example("supersuit_sb3.py", cwd=tmp_path / "a", prelude=COUNT_STEPS)
    counts = dict(f.split("=") for f in lines[-1].split()[1:])
    _, b = run_example("supersuit_sb3.py", "0", cwd=tmp_path / "b")
    assert lines[-2].startswith("supersuit_sb3 seed=0 ")
    first = dict(f.split("=", 1) for f in lines[-2].split()[1:])
    assert first == b  # same seed: same rollouts, rewards and trained parameters
    assert b["slots"] == "10" and b["timesteps"] == "800" and b["finite"] == "True"
    ret = float(b["episode_return_mean"])
    assert math.isfinite(ret) and ret < 0
    # 800 slot steps = 80 steps of each of the 2 envs; 1 + 4 resets each (20-step episodes)
    assert counts == {"steps": "160", "resets": "10"}


def test_supersuit_seeded_wrapper_seeds_resets_and_marks_time_limits():
    ss = pytest.importorskip("supersuit", reason="needs SuperSuit (the frameworks extra)")
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    mod = runpy.run_path(str(EXAMPLES / "supersuit_sb3.py"), run_name="not_main")
    from lfdo_env import make_env

    def venv():
        par = make_env("paper", family="train", duration=1.0, residual_scale=20.0)
        inner = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(par), 2)
        return mod["SeededSB3VecEnv"](inner)

    v1, v2, v3 = venv(), venv(), venv()
    assert v1.seed(7) == list(range(7, 17))
    v2.seed(7), v3.seed(8)
    o1, o2, o3 = v1.reset(), v2.reset(), v3.reset()
    assert o1.shape == (10, 17) and np.array_equal(o1, o2) and not np.array_equal(o1, o3)
    assert np.array_equal(o1[:5], v1.reset(seed=7)[:5])  # reset(seed=) works too
    for t in range(20):
        v1.step_async(np.zeros((10, 1), np.float32))
        obs, rew, dones, infos = v1.step_wait()
        assert np.isfinite(rew).all() and dones.all() == (t == 19)
    assert all(i["TimeLimit.truncated"] and "terminal_observation" in i for i in infos)
    assert not np.array_equal(obs, infos[0]["terminal_observation"])  # obs is the new episode's


def test_supersuit_sb3_base_class_still_lacks_seed():
    """The failure the recipe works around (SB3VecEnvWrapper.seed -> ConcatVecEnv.seed)."""
    ss = pytest.importorskip("supersuit", reason="needs SuperSuit (the frameworks extra)")
    PPO = pytest.importorskip("stable_baselines3",
                              reason="needs stable-baselines3 (the sb3 extra)").PPO
    from lfdo_env import make_env

    par = make_env("paper", duration=1.0, residual_scale=20.0)
    venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(par), 2,
                                 base_class="stable_baselines3")
    try:
        PPO("MlpPolicy", venv, n_steps=20, batch_size=50, seed=0, device="cpu")
    except AttributeError as exc:
        assert "'ConcatVecEnv' object has no attribute 'seed'" in str(exc)
    else:
        pytest.skip(f"fixed in SuperSuit {ss.__version__}: SeededSB3VecEnv.seed can go")


def test_supersuit_terminal_step_infos_are_the_reset_infos():
    """The caveat the recipe records: MarkovVectorEnv.step merges the new episode's reset
    infos into the terminal step's, so a divergence shows in `done` but not in the info."""
    ss = pytest.importorskip("supersuit", reason="needs SuperSuit (the frameworks extra)")
    from lfdo_env import make_env

    def until_terminated(env):  # pushes every follower the same way until it diverges
        env.reset(seed=0)
        for _ in range(100):
            if hasattr(env, "num_envs"):
                _, _, term, _, infos = env.step(np.ones((5, 1), np.float32))
                if term.any():
                    return infos[0]
            else:
                _, _, term, _, infos = env.step({a: np.ones(1, np.float32) for a in env.agents})
                if term["follower_1"]:
                    return infos["follower_1"]
        raise AssertionError("did not diverge")

    kw = dict(duration=5.0, residual_scale=20.0, divergence_bound=5.0)
    info = until_terminated(make_env("paper", **kw))
    assert info["diverged"] is True and info["t"] > 0
    info = until_terminated(ss.pettingzoo_env_to_vec_env_v1(make_env("paper", **kw)))
    assert "terminal_observation" in info
    if info["diverged"] is True:
        pytest.skip(f"fixed in SuperSuit {ss.__version__}: terminal infos are kept")
    assert info["diverged"] is False and info["t"] == 0.0


# -- Tianshou -------------------------------------------------------------------------------
@pytest.mark.slow
def test_tianshou_ma_example_shares_one_policy_and_is_repeatable(tmp_path):
    pytest.importorskip("tianshou", reason="needs Tianshou (the frameworks extra)")
    for d in "ab":
        (tmp_path / d).mkdir()
    lines, _ = run_example("tianshou_ma.py", cwd=tmp_path / "a", prelude=COUNT_STEPS)
    counts = dict(f.split("=") for f in lines[-1].split()[1:])
    a = dict(f.split("=", 1) for f in lines[-2].split()[1:])
    _, b = run_example("tianshou_ma.py", "0", cwd=tmp_path / "b")
    assert a == b
    # 2 epochs x 800 slot steps over 10 follower slots = 80 follower episodes of 20 steps
    assert a["train_steps"] == "1600" and a["train_episodes"] == "80" and a["finite"] == "True"
    ret = float(a["test_return_mean"])
    assert math.isfinite(ret) and ret < 0
    # ParallelEnv steps: 1600 / 5 training, 3 test episodes (before training and after each
    # epoch) and the final one, 20 steps each
    assert counts["steps"] == str(1600 // 5 + 4 * 20)


def test_tianshou_follower_vector_env_matches_the_parallel_env():
    pytest.importorskip("tianshou", reason="needs Tianshou (the frameworks extra)")
    mod = runpy.run_path(str(EXAMPLES / "tianshou_ma.py"), run_name="not_main")
    from lfdo_env import make_env

    kw = dict(family="train", duration=1.0, residual_scale=20.0)
    venv = mod["FollowerVectorEnv"]([make_env("paper", **kw) for _ in range(2)], 3)
    refs = [make_env("paper", **kw) for _ in range(2)]
    ref_obs = [r.reset(seed=3 + e)[0] for e, r in enumerate(refs)]
    agents = refs[0].possible_agents
    assert len(venv) == 10 and venv.action_space[0] == refs[0].action_space("follower_1")
    obs, infos = venv.reset()
    assert np.array_equal(obs, np.stack([o[a] for o in ref_obs for a in agents]))
    ids = np.array([7, 5, 9, 6, 8])  # env 1 alone, in any order
    act = np.linspace(-1, 1, 5, dtype=np.float32).reshape(5, 1)
    obs, rew, term, trunc, infos = venv.step(act, ids)
    o, r, *_ = refs[1].step({agents[i - 5]: act[k] for k, i in enumerate(ids)})
    assert np.array_equal(obs, np.stack([o[agents[i - 5]] for i in ids]))
    assert np.array_equal(rew, [r[agents[i - 5]] for i in ids])
    assert not term.any() and not trunc.any() and infos[0]["t"] > 0
    with pytest.raises(ValueError,
                       match="^id: FollowerVectorEnv steps and resets whole environments"):
        venv.step(act[:2], [0, 1])  # followers of an env cannot step apart


@pytest.mark.slow
def test_tianshou_central_example_trains_and_is_repeatable(tmp_path):
    pytest.importorskip("tianshou", reason="needs Tianshou (the frameworks extra)")
    for d in "ab":
        (tmp_path / d).mkdir()
    lines, _ = run_example("tianshou_central.py", cwd=tmp_path / "a", prelude=COUNT_STEPS)
    counts = dict(f.split("=") for f in lines[-1].split()[1:])
    a = dict(f.split("=", 1) for f in lines[-2].split()[1:])
    _, b = run_example("tianshou_central.py", "0", cwd=tmp_path / "b")
    assert a == b
    # 2 epochs x 400 env steps of the centralised env, 20-step episodes
    assert a["train_steps"] == "800" and a["train_episodes"] == "40" and a["finite"] == "True"
    ret = float(a["test_return_mean"])
    assert math.isfinite(ret) and ret < 0
    assert counts["steps"] == str(800 + 3 * 20 + 2 * 20)  # + 3 test episodes + 2 final ones


def _tianshou_marl():
    from pettingzoo.utils import parallel_to_aec
    from tianshou.algorithm import PPO
    from tianshou.algorithm.modelfree.reinforce import ProbabilisticActorPolicy
    from tianshou.algorithm.multiagent.marl import MultiAgentOnPolicyAlgorithm
    from tianshou.algorithm.optim import AdamOptimizerFactory
    from tianshou.data import Collector, VectorReplayBuffer
    from tianshou.env import DummyVectorEnv, PettingZooEnv
    from tianshou.utils.net.common import Net
    from tianshou.utils.net.continuous import ContinuousActorProbabilistic, ContinuousCritic
    from torch.distributions import Independent, Normal

    from lfdo_env import make_env

    def env_fn():
        return PettingZooEnv(parallel_to_aec(make_env("paper", duration=1.0, residual_scale=20.0)))

    env = env_fn()
    od, ad = env.observation_space.shape, env.action_space.shape

    def ppo():
        actor = ContinuousActorProbabilistic(preprocess_net=Net(state_shape=od, hidden_sizes=[16]),
                                             action_shape=ad, unbounded=True)
        pol = ProbabilisticActorPolicy(actor=actor, dist_fn=lambda ls: Independent(Normal(*ls), 1),
                                       action_space=env.action_space, action_scaling=False)
        return PPO(policy=pol, critic=ContinuousCritic(preprocess_net=Net(state_shape=od)),
                   optim=AdamOptimizerFactory())

    algo = MultiAgentOnPolicyAlgorithm(algorithms=[ppo() for _ in env.agents], env=env)
    return env, Collector(algo, DummyVectorEnv([env_fn]), VectorReplayBuffer(200, 1))


def test_tianshou_multiagent_route_fails_as_documented(monkeypatch):
    """What examples/frameworks/tianshou_ma.py records about Tianshou 2.0's own MARL route:
    the collector crashes on obs_next, and once that is patched, followers 1..N-1 get zero
    reward in every transition (only the last follower of the AEC cycle sees its reward) and
    each transition's obs_next is the next follower's observation."""
    tianshou = pytest.importorskip("tianshou", reason="needs Tianshou (the frameworks extra)")
    from tianshou.algorithm.multiagent.marl import MultiAgentPolicy
    from tianshou.data import Batch

    env, col = _tianshou_marl()
    col.reset()
    try:
        col.collect(n_step=10)
    except AttributeError as exc:
        assert "has no attribute 'obs_next'" in str(exc)
    else:
        pytest.skip(f"obs_next crash fixed in Tianshou {tianshou.__version__}: revisit MARL route")
    forward = MultiAgentPolicy.forward

    def patched(self, batch, state=None, **kwargs):  # the minimal workaround
        if "obs_next" not in batch.get_keys():
            batch.obs_next = Batch()
        return forward(self, batch, state, **kwargs)

    monkeypatch.setattr(MultiAgentPolicy, "forward", patched)
    env, col = _tianshou_marl()
    col.reset()
    stats = col.collect(n_step=200)  # 2 episodes x 20 parallel steps x 5 AEC turns
    assert stats.n_collected_steps == 200 and stats.n_collected_episodes == 2
    assert np.isfinite(stats.returns).all() and (stats.returns < 0).all()
    data = col.buffer[:200]
    own = {a: data.rew[data.obs.agent_id == a, env.agent_idx[a]] for a in env.agents}
    assert all(len(r) == 40 for r in own.values())
    assert all((own[a] == 0).all() for a in env.agents[:-1])  # followers 1..4: no reward signal
    assert (own[env.agents[-1]] < 0).all()
    nxt = {a: b for a, b in zip(env.agents, env.agents[1:] + env.agents[:1], strict=False)}
    assert all(nxt[a] == b for a, b in zip(data.obs.agent_id, data.obs_next.agent_id, strict=False))


# -- skrl -----------------------------------------------------------------------------------
@pytest.mark.slow
def test_skrl_mappo_example_trains_and_is_repeatable(tmp_path):
    pytest.importorskip("skrl", reason="needs skrl (the frameworks extra)")
    for d in "ab":
        (tmp_path / d).mkdir()
    lines, a = run_example("skrl_mappo.py", cwd=tmp_path / "a", prelude=COUNT_STEPS)
    counts = dict(f.split("=") for f in lines[-1].split()[1:])
    first = dict(f.split("=", 1) for f in lines[-2].split()[1:])
    _, b = run_example("skrl_mappo.py", "0", cwd=tmp_path / "b")
    assert first == b
    assert b["train_timesteps"] == "200" and b["eval_steps"] == "20" and b["finite"] == "True"
    assert math.isfinite(float(b["eval_return_mean"])) and float(b["eval_return_mean"]) < 0
    # 200 training steps + a 20-step evaluation episode; 1 + 10 resets in training, 1 for it
    assert counts == {"steps": "220", "resets": "12"}


def test_skrl_mappo_still_rejects_its_default_cfg():
    skrl = pytest.importorskip("skrl", reason="needs skrl (the frameworks extra)")
    from skrl.envs.wrappers.torch import wrap_env
    from skrl.multi_agents.torch.mappo import MAPPO
    from skrl.utils.model_instantiators.torch import deterministic_model, gaussian_model

    from lfdo_env import make_env

    env = wrap_env(make_env("paper", duration=1.0, residual_scale=20.0), wrapper="pettingzoo")
    a = env.possible_agents[0]
    sp = dict(observation_space=env.observation_space(a), state_space=env.state_space(a),
              action_space=env.action_space(a), device=env.device)
    net = [{"name": "net", "input": "OBSERVATIONS", "layers": [8], "activations": "tanh"}]
    models = {"policy": gaussian_model(**sp, network=net, output="ACTIONS"),
              "value": deterministic_model(**sp, network=net, output="ONE")}
    try:
        MAPPO(possible_agents=env.possible_agents, models={u: models for u in env.possible_agents},
              observation_spaces=env.observation_spaces, state_spaces=env.state_spaces,
              action_spaces=env.action_spaces, device=env.device)
    except ValueError as exc:
        assert "Specified keys (set()) do not match possible agents" in str(exc)
    else:
        pytest.skip(f"fixed in skrl {skrl.__version__}: the per-agent empty dicts can go")
