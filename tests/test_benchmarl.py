"""The BenchMARL tasks and the example training script (needs the [benchmarl] extra)."""

import dataclasses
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


# -- the hydra task suite -----------------------------------------------------------------
CONF = ROOT / "lfdo_env" / "integrations" / "benchmarl_conf" / "task" / "lfdo"
TINY = ["experiment.loggers=[csv]", "experiment.max_n_frames=40",
        "experiment.on_policy_collected_frames_per_batch=40",
        "experiment.on_policy_n_envs_per_worker=2", "experiment.on_policy_n_minibatch_iters=1",
        "experiment.on_policy_minibatch_size=20", "experiment.evaluation_interval=40",
        "experiment.evaluation_episodes=2", "task.duration=0.5"]


def test_every_family_has_a_task_and_a_yaml_written_by_the_generator():
    from lfdo_env.envs.families import list_families
    from lfdo_env.integrations.benchmarl import task_yaml

    names = {f.replace("-", "_") for f in list_families()} | {"paper"}
    assert {m.name.lower() for m in LfdoTask} == names
    assert {p.stem for p in CONF.glob("*.yaml")} == names
    for name in names:  # regenerate with write_task_configs() after a change
        assert (CONF / f"{name}.yaml").read_text() == task_yaml(name), name


def _experiment(task, tmp_path, seed=0):
    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    cfg = ExperimentConfig.get_from_yaml()
    tmp_path.mkdir(parents=True, exist_ok=True)
    cfg.loggers, cfg.render, cfg.save_folder = [], False, str(tmp_path)
    cfg.max_n_frames, cfg.on_policy_collected_frames_per_batch = 40, 40
    cfg.on_policy_n_envs_per_worker, cfg.evaluation_episodes = 2, 3
    return Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
                      model_config=MlpConfig.get_from_yaml(),
                      critic_model_config=MlpConfig.get_from_yaml(), seed=seed, config=cfg)


def _first_obs(env):
    return env.reset()["followers", "observation"].numpy()


def _make_env_obs(family, seed):
    obs, _ = make_env("paper", family=family, duration=0.5).reset(seed=seed)
    return np.stack(list(obs.values()))


def test_evaluation_env_plays_the_test_family_on_heldout_seeds(tmp_path):
    from lfdo_env.integrations.benchmarl import hydra_task_config

    cfg = dataclasses.asdict(hydra_task_config("heldout"))
    task = LfdoTask.HELDOUT.get_task({**cfg, "duration": 0.5})
    exp = _experiment(task, tmp_path, seed=4)
    test = exp.test_env.base_env
    assert test.family.name == "heldout" and test.seed_offset == HELDOUT_SEEDS.start
    train = exp.env_func()
    while hasattr(train, "base_env"):
        train = train.base_env
    assert train.family.name == "train" and train.seed_offset == 0
    # BenchMARL's evaluation_static reseeds with its seed: the offset stays on
    test.set_seed(4)
    got = _first_obs(test)
    for e in range(3):
        np.testing.assert_array_equal(got[e], _make_env_obs("heldout", HELDOUT_SEEDS.start
                                                            + 4 + e * 5))
    train.set_seed(4)
    np.testing.assert_array_equal(_first_obs(train)[1], _make_env_obs("train", 4 + 5))
    # the default: evaluated as trained, the same seeds (as before)
    exp = _experiment(LfdoTask.TRAIN.get_task({"duration": 0.5}), tmp_path / "b", seed=4)
    assert exp.test_env.base_env.family.name == "train"
    assert exp.test_env.base_env.seed_offset == 0


def test_bad_test_options_are_named():
    with pytest.raises(ConfigError, match="^test_seeds"):
        LfdoTask.TRAIN.get_task({"test_seeds": "dev"})
    with pytest.raises(ConfigError, match="nope"):
        LfdoTask.TRAIN.get_task({"test_family": "nope"})
    with pytest.raises(ConfigError, match="^test_family: 'ood-large' has other followers"):
        LfdoTask.TRAIN.get_task({"test_family": "ood-large"})


def test_render_callback_gives_frames_of_the_evaluation_env(tmp_path):
    task = LfdoTask.TRAIN.get_task({"duration": 0.5, "render": True, "options": {"dim": 2}})
    exp = _experiment(task, tmp_path)
    assert task.has_render(exp.test_env) and not LfdoTask.TRAIN.get_task({}).has_render(None)
    frames = []
    exp.test_env.rollout(5, callback=lambda env, td: frames.append(
        type(task).render_callback(exp, env, td)))
    assert len(frames) >= 4 and frames[0].shape == (320, 480, 3)  # TorchRL: 4 (0.11), 5
    assert not np.array_equal(frames[0], frames[-1])


def _hydra(args, cwd, timeout=600):
    res = subprocess.run([sys.executable, *args], capture_output=True, text=True,
                         timeout=timeout, cwd=cwd)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-3000:]
    return res


def test_benchmarl_run_finds_the_lfdo_tasks(tmp_path):
    """``python -m benchmarl.run task=lfdo/...`` through the search-path plugin (from the
    repository root, where hydra sees hydra_plugins/ even after an editable install)."""
    _hydra(["-m", "benchmarl.run", "task=lfdo/heldout", "algorithm=mappo", *TINY,
            f"hydra.run.dir={tmp_path / 'run'}"], cwd=ROOT)
    assert list((tmp_path / "run").rglob("eval_reward_episode_reward_mean.csv"))


def test_lfdo_benchmarl_multirun_from_anywhere(tmp_path):
    _hydra(["-m", "lfdo_env.integrations.benchmarl_run", "-m", "task=lfdo/train",
            "algorithm=mappo", "seed=0,1", *TINY, f"hydra.sweep.dir={tmp_path / 'sweep'}"],
           cwd=tmp_path)
    runs = sorted(p.name for p in (tmp_path / "sweep").iterdir() if p.is_dir())
    assert runs[:2] == ["0", "1"]
    for r in ("0", "1"):
        assert list((tmp_path / "sweep" / r).rglob("eval_reward_episode_reward_mean.csv"))
