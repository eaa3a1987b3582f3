"""The BenchMARL tasks and the example training script (needs the [benchmarl] extra)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("benchmarl", reason="needs BenchMARL (the benchmarl extra; CI: its own venv)")
pytestmark = pytest.mark.integration

import torch  # noqa: E402

from lfdo_env import ConfigError, make_env  # noqa: E402
from lfdo_env.envs.families import HELDOUT_SEEDS  # noqa: E402
from lfdo_env.integrations.benchmarl import TASK_CONFIGS, LfdoTask  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _make(task, num_envs=2, seed=0):
    return task.get_env_fun(num_envs=num_envs, continuous_actions=True, seed=seed, device="cpu")()


@pytest.mark.parametrize("member", list(LfdoTask))
def test_every_task_builds_an_env_with_benchmarl_specs(member):
    task = member.get_from_yaml()
    assert task.config["family"] == TASK_CONFIGS[member.name.lower()].family
    task = member.get_task({"duration": 0.5})
    env = _make(task)
    n = 10 if member is LfdoTask.OOD_LARGE else 5
    assert task.group_map(env) == {"followers": [f"follower_{i + 1}" for i in range(n)]}
    assert task.supports_continuous_actions() and not task.supports_discrete_actions()
    assert task.has_state() and task.max_steps(env) == 10  # 0.5 s at dt = 0.05
    od = make_env("paper").observation_space("follower_1").shape[0]
    obs = task.observation_spec(env)
    assert obs["followers", "observation"].shape == (n, od)
    assert set(obs.keys(True, True)) == {("followers", "observation")}
    family = TASK_CONFIGS[member.name.lower()].family
    assert task.state_spec(env)["state"].shape == (make_env("paper", family=family)
                                                   .state_space.shape[0],)
    assert task.action_spec(env)["followers", "action"].shape == (n, 1)
    info = task.info_spec(env)
    assert set(info["followers", "info"].keys()) == {"reward_pos", "reward_vel", "reward_u"}
    td = env.rollout(12, break_when_any_done=False)  # across one episode end
    assert td["next", "done"][:, 9].all()


def test_seed_and_heldout_offset_match_make_env():
    env = _make(LfdoTask.HELDOUT.get_task({"duration": 0.5}), seed=3)
    td = env.reset()
    for e in range(2):
        single = make_env("paper", family="heldout", duration=0.5)
        obs, _ = single.reset(seed=HELDOUT_SEEDS.start + 3 + e * 5)
        np.testing.assert_array_equal(td["followers", "observation"][e].numpy(),
                                      np.stack(list(obs.values())))


def test_task_options_reach_the_env_and_bad_ones_are_named(tmp_path):
    task = LfdoTask.PAPER.get_task({"control": "direct", "options": {"u_max": 7.0, "order": 1}})
    env = _make(task)
    spec = env.full_action_spec["followers", "action"]
    assert torch.all(spec.space.high == 7.0)
    assert env.core.order == 1
    with pytest.raises(ConfigError, match="nope"):
        LfdoTask.TRAIN.get_task({"nope": 1})
    with pytest.raises(ConfigError, match="continuous_actions"):
        task.get_env_fun(num_envs=2, continuous_actions=False, seed=0, device="cpu")
    with pytest.raises(ConfigError, match="bogus"):
        _make(LfdoTask.PAPER.get_task({"options": {"bogus": 1}}))
    path = tmp_path / "task.yaml"
    path.write_text("family: ood-fast\nduration: 1.0\n")
    loaded = LfdoTask.TRAIN.get_from_yaml(str(path))
    assert loaded.config["family"] == "ood-fast" and loaded.config["duration"] == 1.0


@pytest.mark.parametrize("algorithm", ["mappo", "ippo", "masac"])
@pytest.mark.slow
def test_smoke_training_runs_and_writes_csv_logs(algorithm, tmp_path):
    out = tmp_path / algorithm
    res = subprocess.run([sys.executable, str(ROOT / "examples" / "benchmarl_train.py"),
                          "--smoke", "--algorithm", algorithm, "--out", str(out)],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "3 iterations" in res.stdout
    assert list(out.rglob("eval_reward_episode_reward_mean.csv"))
    assert list(out.rglob("collection_followers_info_reward_pos.csv"))


def test_training_script_names_bad_arguments(tmp_path):
    res = subprocess.run([sys.executable, str(ROOT / "examples" / "benchmarl_train.py"),
                          "--smoke", "--num-envs", "0", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode != 0 and "--num-envs" in res.stderr
