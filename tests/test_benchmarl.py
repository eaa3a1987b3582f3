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
from lfdo_env.envs.torchrl_env import GROUP  # noqa: E402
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


def test_residual_tasks_scale_by_lfdo_trains_rule_unless_told():
    """A residual task without a residual_scale gets lfdo-train's rule measured on its
    training family (the same number lfdo-train's --residual-scale auto gives), in its
    training and its evaluation env; options set it; a direct task has none."""
    from lfdo_env.envs.scale import auto_residual_scale

    task = LfdoTask.ATTACK_LINKS.get_task({"duration": 0.5})
    want = auto_residual_scale({"scenario": "paper", "family": "attack-links",
                                "control": "residual", "shared_reward": False, "duration": 0.5},
                               8, 0)
    assert task.residual_scale() == want and want != 20.0  # not the env's default
    for evaluation in (False, True):
        env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=0, device="cpu",
                               evaluation=evaluation)()
        assert env.core.prototype.residual_scale == want
    # the heldout hydra task evaluates on heldout but scales as it trains, on train
    from lfdo_env.integrations.benchmarl import hydra_task_config

    held = LfdoTask.HELDOUT.get_task({**dataclasses.asdict(hydra_task_config("heldout")),
                                      "duration": 0.5})
    assert held.residual_scale() == LfdoTask.TRAIN.get_task({"duration": 0.5}).residual_scale()
    told = LfdoTask.TRAIN.get_task({"options": {"residual_scale": 3.0}})
    assert told.residual_scale() == 3.0 and _make(told).core.prototype.residual_scale == 3.0
    direct = LfdoTask.TRAIN.get_task({"control": "direct", "duration": 0.5})
    assert direct.residual_scale() is None and "residual_scale" not in direct._env_kwargs()


def test_obs_norm_standardises_both_envs_by_the_bases_statistics(tmp_path):
    """obs_norm: the training and the evaluation env of a BenchMARL experiment observe
    (raw - mean) / std clipped to +-OBS_CLIP, the statistics base_obs_stats on the training
    env's options (its residual scale included), for the followers' observations and the
    state; the table's ActorPolicy, given raw observations, acts as BenchMARL's policy
    does on the normalised ones; off, nothing is transformed."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from lfdo_env.envs.scale import base_obs_stats
    from lfdo_env.integrations.benchmarl import OBS_CLIP

    mod = _table_script()
    exp = mod.build_experiment("mappo", "train", 0, 200, tmp_path, smoke=True, obs_norm=True)
    task = exp.task
    kw = {k: v for k, v in task._env_kwargs().items() if k != "seed_offset"}
    assert kw["residual_scale"] == task.residual_scale()
    stats = task.obs_stats()
    for key in ("observation", "state"):
        np.testing.assert_array_equal(stats[key][0], base_obs_stats(kw, 8, 0)[key][0])
    raw_env = mod.lfdo_env_of(exp)
    exp.test_env.set_seed(5)
    td = exp.test_env.reset()
    raw_env.set_seed(5)
    raw = raw_env.reset()  # the same seeds: the same episodes, untransformed
    for key, s in (((GROUP, "observation"), stats["observation"]), ("state", stats["state"])):
        want = np.clip((raw[key].numpy().astype(np.float32) - s[0].astype(np.float32))
                       / s[1].astype(np.float32), -OBS_CLIP, OBS_CLIP)
        np.testing.assert_allclose(td[key].numpy(), want, rtol=1e-6, atol=1e-6)
        assert np.abs(td[key].numpy()).max() > 0
    actor = mod.policy_of(exp)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        want = exp.policy(TensorDict({"followers": td["followers"].clone()},
                                     batch_size=td.batch_size))
    got = actor(raw["followers", "observation"].numpy().reshape(-1, raw_env.core.obs_dim))
    np.testing.assert_allclose(got, want["followers", "action"].reshape(-1, 1).numpy(),
                               rtol=1e-5, atol=1e-6)
    assert LfdoTask.TRAIN.get_task({}).get_env_transforms(exp.test_env) == []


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


def _experiment(task, tmp_path, seed=0, **config):
    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    cfg = ExperimentConfig.get_from_yaml()
    tmp_path.mkdir(parents=True, exist_ok=True)
    cfg.loggers, cfg.render, cfg.save_folder = [], False, str(tmp_path)
    cfg.max_n_frames, cfg.on_policy_collected_frames_per_batch = 40, 40
    cfg.on_policy_n_envs_per_worker, cfg.evaluation_episodes = 2, 3
    for key, value in config.items():  # other ExperimentConfig fields
        setattr(cfg, key, value)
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
    with pytest.raises(ConfigError, match="^test_family: family: unknown family 'nope'"):
        LfdoTask.TRAIN.get_task({"test_family": "nope"})  # the field, then the env's words
    with pytest.raises(ConfigError, match="^test_family: 'ood-large' has other followers"):
        LfdoTask.TRAIN.get_task({"test_family": "ood-large"})
    with pytest.raises(ConfigError, match="^obs_norm: expected true or false, got 'yes'"):
        LfdoTask.TRAIN.get_task({"obs_norm": "yes"})  # not silently truthy


def test_render_callback_gives_frames_of_the_evaluation_env(tmp_path):
    task = LfdoTask.TRAIN.get_task({"duration": 0.5, "render": True, "options": {"dim": 2}})
    exp = _experiment(task, tmp_path)
    assert task.has_render(exp.test_env) and not LfdoTask.TRAIN.get_task({}).has_render(None)
    frames = []
    exp.test_env.rollout(5, callback=lambda env, td: frames.append(
        type(task).render_callback(exp, env, td)))
    assert len(frames) >= 4 and frames[0].shape == (320, 480, 3)  # TorchRL: 4 (0.11), 5
    assert not np.array_equal(frames[0], frames[-1])


def _mp4_writer_reason() -> str | None:
    """Why BenchMARL cannot write its mp4 here (None: it can). Its CSV logger writes
    through ``torchvision.io.write_video``, which needs PyAV, a torchvision built for the
    installed torch, and a release that still has it (0.24.1 has, 0.29.1 not)."""
    try:
        import av  # noqa: F401
        import torchvision.io as tio
    except Exception as exc:  # noqa: BLE001  (torchvision's load error varies by build)
        return f"no mp4 writer: {type(exc).__name__}: {str(exc)[:80]}"
    if not hasattr(tio, "write_video"):
        return "this torchvision has no io.write_video (0.24.1 has it, 0.29.1 not)"
    return None


@pytest.mark.skipif(_mp4_writer_reason() is not None, reason=str(_mp4_writer_reason()))
def test_benchmarl_logs_an_evaluation_video_of_the_env(tmp_path):
    """With ``render`` on, BenchMARL's evaluation logs env 0's video through the CSV
    logger as an mp4: the frames are the env's own 320 x 480 drawings and they move.
    (Not in CI's benchmarl venv, whose torch has no matching torchvision; run here with
    torch 2.9.1 + torchvision 0.24.1 + av, see docs/integrations.md.)"""
    import av

    task = LfdoTask.HELDOUT.get_task({"duration": 0.5, "render": True})
    exp = _experiment(task, tmp_path, render=True, loggers=["csv"], evaluation_interval=40,
                      evaluation_episodes=2, on_policy_n_minibatch_iters=1,
                      on_policy_minibatch_size=20)
    exp.run()
    videos = list(tmp_path.rglob("*.mp4"))
    assert videos, "no video written"
    with av.open(str(videos[0])) as c:
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    assert len(frames) >= 2 and frames[0].shape == (320, 480, 3)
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


@pytest.mark.parametrize("override, field", [
    ("task.test_seeds=nope", "test_seeds: expected one of"),
    ("+task.foo=1", "foo: unknown option of task 'train'"),
    ("task.test_family=nope", "test_family: family: unknown family 'nope'"),
    ("+task.options.w_u=-1", "w_u: expected a non-negative"),  # refused by the env it makes
])
@pytest.mark.slow  # a BenchMARL process each (about 20 s on a busy 2-core machine)
def test_lfdo_benchmarl_ends_a_refused_task_value_in_one_line_naming_it(override, field,
                                                                        tmp_path):
    res = subprocess.run([sys.executable, "-m", "lfdo_env.integrations.benchmarl_run",
                          "task=lfdo/train", "algorithm=mappo", override, *TINY,
                          f"hydra.run.dir={tmp_path / 'run'}"],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-3000:]
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith(f"lfdo-benchmarl: error: lfdo/train: {field}"), res.stderr[-3000:]
    assert "Traceback" not in res.stderr and "HYDRA_FULL_ERROR" not in res.stderr, res.stderr
    assert "Error executing job" not in res.stderr


# -- the results table (examples/benchmarl_table.py) --------------------------------------
def _table_script():
    import importlib.util

    spec = importlib.util.spec_from_file_location("benchmarl_table",
                                                  ROOT / "examples" / "benchmarl_table.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _classical_rms(family, seed, controller):
    """lfdo-eval's rms_error of one episode of the classical ``controller`` (zero residual),
    through the PettingZoo env and lfdo-eval's recorder: not the table script's code."""
    from lfdo_env.metrics import EpisodeRecorder, episode_metrics

    env = EpisodeRecorder(make_env("paper", family=family, controller=controller))
    env.reset(seed=seed)
    zero = {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.possible_agents}
    while env.agents:
        _, _, term, _, _ = env.step(zero)
        if any(term.values()):
            break
    return episode_metrics(env)["rms_error"]


def test_results_table_smoke_run_is_paired_resumable_and_renders(tmp_path):
    import json

    from lfdo_env.envs.families import DEV_SEEDS, TEST_SEEDS

    out, table = tmp_path / "out", tmp_path / "table.json"
    cmd = [sys.executable, str(ROOT / "examples" / "benchmarl_table.py"), "run", "--smoke",
           "--algorithms", "mappo", "--seeds", "0", "--families", "train", "--frames", "400",
           "--episodes", "2", "--out", str(out), "--json", str(table)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "[1/1] mappo on train seed 0: 400 frames" in res.stdout
    t = json.loads(table.read_text())
    assert t["families"] == {"train": "heldout"} and t["runs"] == 1 and t["smoke"]
    cell = t["cells"]["mappo/train"]
    assert cell["eval_family"] == "heldout" and cell["n_seeds"] == 1
    run = cell["seeds"]["0"]
    assert run["frames"] >= 400 and run["episodes"] == 2 and len(run["episodes_rms"]) == 2
    assert cell["mean_rms"] == pytest.approx(np.mean(run["episodes_rms"]), rel=1e-5)
    assert np.isfinite(run["mean_reward"])
    classical = t["classical"]["heldout"]
    seeds = classical["seeds"]
    assert seeds == [DEV_SEEDS[0], DEV_SEEDS[1]] and not set(seeds) & set(TEST_SEEDS)
    for name in ("reference", "lqr-tuned"):  # the same episodes, computed independently
        want = [_classical_rms("heldout", s, name) for s in seeds]
        np.testing.assert_allclose(classical[name]["episodes_rms"], want, rtol=1e-5)
        assert classical[name]["mean_rms"] == pytest.approx(np.mean(want), rel=1e-5)
    assert table.stat().st_size < 50_000
    # the task's residual scale and reward, recorded; the paired ratio, by hand
    scale = LfdoTask.TRAIN.get_task({}).residual_scale()
    assert run["residual_scale"] == scale and run["reward"] == "log-tracking"
    assert t["task_options"] == {"train": {"residual_scale": scale, "reward": "log-tracking"}}
    pr = cell["paired"]["reference"]
    assert pr["ratio"] == pytest.approx(np.mean(run["episodes_rms"])
                                        / np.mean(classical["reference"]["episodes_rms"]),
                                        rel=1e-5)
    assert pr["ci_low"] <= pr["ratio"] <= pr["ci_high"]
    # resumable: a second call finds the run done and trains nothing
    stamp = (out / "runs" / "mappo-train-s0" / "result.json").stat().st_mtime_ns
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 0 and "1 runs (1 done)" in res.stdout, res.stderr[-3000:]
    assert "[1/1]" not in res.stdout
    assert (out / "runs" / "mappo-train-s0" / "result.json").stat().st_mtime_ns == stamp
    # render: the table between the markers, numbers from the JSON; --check sees staleness
    mod = _table_script()
    page = tmp_path / "page.md"
    page.write_text(f"# x\n\n{mod.BEGIN}\nold\n{mod.END}\n\nafter\n")
    args = ["render", "--json", str(table), "--page", str(page)]
    assert mod.main(args + ["--check"]) == 1
    assert mod.main(args) == 0 and mod.main(args + ["--check"]) == 0
    text = page.read_text()
    assert text.endswith(f"{mod.END}\n\nafter\n") and "old" not in text
    head = next(line for line in text.splitlines() if line.startswith("| trained on"))
    assert "| learned |" in head and "| `reference` |" in head and "| `lqr-tuned` |" in head
    assert "| learned / `reference` |" in head
    row = next(line for line in text.splitlines() if line.startswith("| `train`"))
    assert "MAPPO" in row and f"{classical['reference']['mean_rms']:.3g}" in row
    assert f"| {pr['ratio']:.3g} [{pr['ci_low']:.3g}, {pr['ci_high']:.3g}] |" in row
    assert f"residual scale {scale:g} on `train`" in text
    # a changed residual scale is another run: not skipped
    res = subprocess.run(cmd + ["--residual-scale", "2.5"], capture_output=True, text=True,
                         timeout=300, cwd=tmp_path)
    assert res.returncode == 0 and "1 runs (0 done)" in res.stdout, res.stderr[-3000:]
    assert json.loads(table.read_text())["cells"]["mappo/train"]["seeds"]["0"][
        "residual_scale"] == 2.5


def test_results_table_in_the_docs_is_rendered_from_its_json():
    """docs/integrations.md's BenchMARL tables equal what the committed
    docs/data/benchmarl/table.json (v1) and table_v0.json render (a note while one does
    not exist)."""
    assert _table_script().main(["render", "--check"]) == 0


def test_results_table_scores_a_learned_policy_as_lfdo_eval_does(tmp_path):
    """The table's rollout of a trained BenchMARL actor equals lfdo-eval's rows for the same
    policy on the same dev episodes, and its actions are BenchMARL's deterministic ones."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from baselines.evaluation.jobs import Job
    from baselines.evaluation.policies import add_policy
    from baselines.evaluation.rollout import run_group

    mod = _table_script()
    exp = mod.build_experiment("ippo", "attack-links", 1, 200, tmp_path, smoke=True)
    exp.run()
    env = exp.test_env.base_env
    actor = mod.ActorPolicy(exp.policy, env.n_agents, env.core.obs_dim, env.dim)
    td = env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        want = exp.policy(TensorDict({"followers": td["followers"].clone()},
                                     batch_size=td.batch_size))
    got = actor(td["followers", "observation"].numpy().reshape(-1, env.core.obs_dim))
    np.testing.assert_array_equal(got, want["followers", "action"].reshape(-1, 1).numpy())
    seeds = mod.eval_seeds("attack-links", 2)
    scale = env.core.prototype.residual_scale  # the task's (lfdo-train's rule), not 20
    assert scale == exp.task.residual_scale() != 20.0
    ep = mod.rollout("attack-links", seeds, policy=actor, residual_scale=scale)
    # what lfdo-eval asks of a policy object
    actor.env_options = {"control": "residual", "residual_scale": scale}
    add_policy("benchmarl-table-test", 2, actor, train_seed=1)
    rows = run_group([Job("benchmarl-table-test", "attack-links", k, train_seed=1)
                      for k in range(2)])
    np.testing.assert_allclose(ep["rms"], [r["rms_error"] for r in rows], rtol=1e-9)
    assert ep["diverged"] == [bool(r["diverged"]) for r in rows]


def test_results_table_estimates_every_algorithm_it_accepts():
    """``run`` prints an estimate before its first run for every algorithm ``--algorithms``
    takes: one without a measured rate counts as the slowest measured one."""
    mod = _table_script()
    slowest = max(mod.SECONDS_PER_KFRAME, key=mod.SECONDS_PER_KFRAME.get)
    for a in mod.CONTINUOUS:
        est = mod.estimate([(a, "train", 0)], 6000)
        assert mod.SETUP_SECONDS < est <= mod.estimate([(slowest, "train", 0)], 6000)
    assert mod.estimate([("iddpg", "train", 0)], 6000) == mod.estimate([(slowest, "train", 0)],
                                                                       6000)
