"""The SB3 vector env against SB3's contract, and the training and evaluation scripts."""

import csv
import json
import zipfile

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
pytestmark = pytest.mark.integration

import lfdo_env as L  # noqa: E402
from conftest import TINY_TRAIN, run_module  # noqa: E402
from lfdo_env import make_env, make_vec_env  # noqa: E402
from lfdo_env.baselines import evaluate as ev  # noqa: E402


def _single(seed, **kw):
    env = make_env("paper", **kw)
    obs, _ = env.reset(seed=seed)
    return env, np.stack([obs[a] for a in env.possible_agents])


@pytest.mark.parametrize("kw", [dict(family="train"), dict(family="ood-fast", order=1),
                                dict(control="direct", family="heldout")])
def test_slots_match_single_envs_and_seed_plus_idx(kw):
    E, seed = 3, 11
    venv = make_vec_env("paper", num_envs=E, duration=1.0, **kw)
    venv.seed(seed)
    obs = venv.reset()
    n = venv.n
    assert obs.shape == (E * n, venv.observation_space.shape[0]) and obs.dtype == np.float32
    rng = np.random.default_rng(0)
    singles = [_single(seed + e * n, duration=1.0, **kw) for e in range(E)]
    for e, (_, o) in enumerate(singles):
        np.testing.assert_array_equal(obs[e * n:(e + 1) * n], o)
    lo, hi = venv.action_space.low, venv.action_space.high
    for _ in range(5):
        act = rng.uniform(lo, hi, size=(E * n, venv.dim)).astype(np.float32)
        obs, rew, done, infos = venv.step(act)
        for e, (env, _) in enumerate(singles):
            o, r, _, _, _ = env.step(dict(zip(env.possible_agents, act[e * n:(e + 1) * n],
                                              strict=False)))
            np.testing.assert_array_equal(obs[e * n:(e + 1) * n], np.stack(list(o.values())))
            np.testing.assert_allclose(rew[e * n:(e + 1) * n], list(r.values()), rtol=1e-6)
        assert rew.dtype == np.float32 and done.dtype == bool and len(infos) == E * n


def test_terminal_observation_and_autoreset():
    venv = make_vec_env("paper", num_envs=2, family="train", duration=0.2, seed=3)  # 4 steps
    venv.reset()
    env, _ = _single(3, family="train", duration=0.2)
    zeros = np.zeros((venv.num_envs, 1), np.float32)
    for k in range(4):
        obs, _, done, infos = venv.step(zeros)
        o, _, _, trunc, _ = env.step({a: np.zeros(1, np.float32) for a in env.possible_agents})
        if k < 3:
            assert not done.any() and all("terminal_observation" not in i for i in infos)
    assert done.all() and all(trunc.values())
    n = venv.n
    for i in range(n):
        assert infos[i]["TimeLimit.truncated"] is True and infos[i]["diverged"] is False
        np.testing.assert_array_equal(infos[i]["terminal_observation"], o[env.possible_agents[i]])
    # the returned observation is the first of the next episode (t = 0 again)
    assert np.all(obs[:, -1] == 0.0)
    assert not np.array_equal(obs[:n], infos[0]["terminal_observation"][None].repeat(n, 0))


def test_divergence_terminates_without_timelimit_flag():
    venv = make_vec_env("paper", num_envs=2, duration=5.0, divergence_bound=5.0, seed=0)
    venv.reset()
    for _ in range(100):
        obs, rew, done, infos = venv.step(np.ones((venv.num_envs, 1), np.float32))
        if done.any():
            break
    assert done.any() and np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
    k = int(np.flatnonzero(done)[0])
    assert infos[k]["TimeLimit.truncated"] is False and infos[k]["diverged"] is True


def test_attrs_methods_and_bad_actions():
    venv = make_vec_env("paper", num_envs=2, family="train", duration=1.0, seed=0)
    venv.reset()
    assert venv.get_attr("agent", [0, 6]) == ["follower_1", "follower_2"]
    assert venv.get_attr("env_index", [4, 5]) == [0, 1]
    assert venv.get_attr("render_mode") == [None] * 10
    assert venv.get_attr("scenario", [7])[0] is venv.scenarios[1]
    venv.set_attr("tag", "x", [1])
    assert venv.get_attr("tag", [1]) == ["x"]
    assert venv.env_method("get_wrapper_attr", "agent", indices=[3]) == ["follower_4"]
    assert venv.env_is_wrapped(object) == [False] * 10
    np.testing.assert_array_equal(venv.reference_actions(), np.zeros((10, 1)))
    with pytest.raises(ValueError, match=r"^actions\[2\]"):
        bad = np.zeros((10, 1))
        bad[2] = np.nan
        venv.step(bad)
    with pytest.raises(ValueError, match=r"^actions: expected shape"):
        venv.step(np.zeros((3, 1)))
    with pytest.raises(ValueError, match="^num_envs"):
        make_vec_env("paper", num_envs=0)
    with pytest.raises(ValueError, match="^family"):
        make_vec_env("paper", num_envs=1, family="nope")


def test_direct_reference_actions_reproduce_the_paper_controller_closely():
    venv = make_vec_env("paper", num_envs=1, control="direct", duration=20.0, seed=0)
    venv.reset()
    xs = []
    for _ in range(399):  # the 400th step ends the episode and resets
        venv.step(venv.reference_actions())
        xs.append(venv.batch.block("x")[0].copy())
    ref = L.simulate("paper", duration=20.0)
    assert np.abs(np.array(xs) - ref.x[1:400]).max() < 0.3


def test_short_ppo_learn_on_the_vec_env():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    venv = VecMonitor(make_vec_env("paper", num_envs=2, family="train", duration=1.0, seed=0))
    model = PPO("MlpPolicy", venv, n_steps=40, batch_size=100, n_epochs=1, seed=0, device="cpu")
    model.learn(800)
    assert model.num_timesteps >= 800
    act, _ = model.predict(venv.reset(), deterministic=True)
    assert act.shape == (10, 1) and np.all(np.isfinite(act))


# ------------------------------------------------------------------ scripts end to end
def _run(args, cwd):
    return run_module(args, cwd)


def test_training_script_writes_model_config_curve_and_checkpoints(tiny_model):
    for f in ("model.zip", "config.json", "training_curve.csv", "training_curve.png"):
        assert (tiny_model / f).stat().st_size > 0, f
    cfg = json.loads((tiny_model / "config.json").read_text())
    assert cfg["env_kwargs"]["family"] == "train" and cfg["algo"] == "ppo"
    assert len(cfg["obs_norm"]["mean"]) == cfg["obs_dim"]
    ckpts = sorted((tiny_model / "checkpoints").glob("ckpt_*_steps.zip"))
    assert ckpts and all(c.with_suffix(".json").is_file() for c in ckpts)


@pytest.mark.slow
def test_training_resumes_from_a_checkpoint(tiny_model, tmp_path):
    ckpt = sorted((tiny_model / "checkpoints").glob("ckpt_*_steps.zip"))[-1]
    res = _run(["lfdo_env.baselines.train_residual", "--resume", str(ckpt), "--total-timesteps",
                "1600", "--num-envs", "2", "--n-steps", "40", "--batch-size", "100", "--duration",
                "2.0", "--checkpoint-freq", "0", "--no-progress-bar", "--out", str(tmp_path / "r")],
               tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    cfg = json.loads((tmp_path / "r" / "config.json").read_text())
    assert cfg["follower_steps"] > int(ckpt.stem.split("_")[1])


@pytest.mark.slow
def test_sac_and_direct_mode_train_and_evaluate(tmp_path):
    out = tmp_path / "sac"
    res = _run(["lfdo_env.baselines.train_residual", "--algo", "sac", "--control", "direct",
                "--total-timesteps", "300", "--num-envs", "1", "--batch-size", "32",
                "--duration", "1.0", "--checkpoint-freq", "0", "--no-progress-bar",
                "--out", str(out)], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["algo"] == "sac" and cfg["env_kwargs"]["control"] == "direct"
    row = ev.run_episode(ev.Job(str(out / "model.zip"), "paper", 0))
    assert row["status"] in ("ok", "diverged") and row["rms_error"] > 0


@pytest.mark.slow
def test_td3_trains_loads_resumes_and_evaluates(tmp_path):
    """A TD3 run's zip goes through the safe loader like PPO's and SAC's: load_policy acts
    (its fresh zeroed residual exactly 0), lfdo-eval plays it, --resume continues it with
    its action noise rebuilt from the config (sigma exp(log_std_init)), never unpickled."""
    out = tmp_path / "td3"
    args = ["--algo", "td3", "--num-envs", "1", "--batch-size", "32", "--duration", "1.0",
            "--no-progress-bar", "--learning-rate", "0", "--warmup-steps", "0"]
    res = _run(["lfdo_env.baselines.train_residual", *args, "--total-timesteps", "300",
                "--checkpoint-freq", "100", "--out", str(out)], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert json.loads((out / "config.json").read_text())["algo"] == "td3"
    policy = L.load_policy(out)
    assert type(policy.model).__name__ == "TD3"
    env = policy.make_env("paper", duration=0.5)
    obs, _ = env.reset(seed=0)
    act = policy(obs)
    assert set(act) == set(env.agents)
    assert all(np.array_equal(a, np.zeros_like(a)) for a in act.values())  # lr 0: still zero
    row = ev.run_episode(ev.Job(str(out / "model.zip"), "paper", 0))
    assert row["status"] == "ok" and row["rms_error"] > 0
    ckpt = sorted((out / "checkpoints").glob("ckpt_*_steps.zip"))[-1]
    res = _run(["lfdo_env.baselines.train_residual", "--resume", str(ckpt), *args,
                "--total-timesteps", "600", "--checkpoint-freq", "0",
                "--out", str(tmp_path / "r")], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    resumed = L.load_policy(tmp_path / "r")
    sigma = np.exp(resumed.config["args"]["log_std_init"])
    dim = resumed.model.action_space.shape[0]
    assert resumed.model.action_noise._sigma == pytest.approx(np.full(dim, sigma))


@pytest.mark.slow
def test_obs_specs_run_trains_loads_and_evaluates_with_its_longer_observation(tmp_path):
    """--obs-specs is an env option of the run: saved in config.json, restored by
    load_policy (its env gets the 5 extra entries) and by the evaluation's episodes."""
    from lfdo_env.envs.features import obs_dim

    out = tmp_path / "specs"
    res = run_module(["lfdo_env.baselines.train_residual", "--total-timesteps", "400",
                      "--checkpoint-freq", "0", "--family", "train+noisy", "--obs-specs",
                      "--out", out] + TINY_TRAIN, tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["env_kwargs"]["obs_specs"] is True and cfg["obs_dim"] == obs_dim(2, 1) + 5
    assert cfg["obs_layout"] == L.make_env("paper", obs_specs=True).obs_layout  # recorded
    policy = L.load_policy(out)
    assert policy.obs_layout == cfg["obs_layout"]
    env = policy.make_env("paper", noise_std=3.0, duration=0.5)
    obs, _ = env.reset(seed=0)
    assert obs["follower_1"].shape == (policy.obs_dim,)
    assert obs["follower_1"][-5:-2] == pytest.approx([0.3] * 3)
    assert set(policy(obs)) == set(env.agents)
    row = ev.run_episode(ev.Job(str(out / "model.zip"), "noisy", 0))
    assert row["status"] in ("ok", "diverged") and row["rms_error"] > 0


@pytest.mark.slow
def test_init_from_starts_exactly_at_the_given_policy_with_specs_added(tiny_model, tmp_path):
    """--init-from copies the weights (the obs-specs inputs at zero weight; not the
    exploration noise) and the frozen observation statistics: with a zero learning rate
    the new run acts exactly as the old one on any episode, whatever the spec entries say.
    Incompatible sources and --resume together are refused, naming init_from."""
    out = tmp_path / "cur"
    res = run_module(["lfdo_env.baselines.train_residual", "--init-from", tiny_model,
                      "--obs-specs", "--learning-rate", "0", "--total-timesteps", "400",
                      "--checkpoint-freq", "0", "--family", "train+hard", "--out", out]
                     + TINY_TRAIN, tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    old, new = L.load_policy(tiny_model), L.load_policy(out)
    assert new.obs_dim == old.obs_dim + 5
    assert float(new.model.policy.log_std) == -1.5  # exploration restarts (log-std-init)
    cfg_old = json.loads((tiny_model / "config.json").read_text())["obs_norm"]
    cfg_new = new.config["obs_norm"]
    assert cfg_new["mean"][:-5] == cfg_old["mean"] and cfg_new["var"][-5:] == [1.0] * 5
    env = new.make_env("paper", family="hard", duration=1.0)
    obs, _ = env.reset(seed=5)
    assert np.any(np.stack(list(obs.values()))[:, -5:] != 0)
    for _ in range(10):
        o = np.stack([obs[a] for a in env.agents])
        np.testing.assert_array_equal(new(o), old(o[:, :-5]))
        obs, *_ = env.step(dict(zip(env.agents, new(o), strict=False)))
    for extra, msg in ((["--resume", str(tiny_model / "model.zip")], "not both"),
                       (["--order", "1"], "order=2, this run has order=1"),
                       (["--net-arch", "32"], "net_arch='64,64', this run has net_arch='32'")):
        res = run_module(["lfdo_env.baselines.train_residual", "--init-from", tiny_model,
                          "--out", tmp_path / "bad"] + extra, tmp_path)
        assert res.returncode == 2 and "init_from:" in res.stderr and msg in res.stderr, res.stderr


def test_bad_training_arguments_are_named(tmp_path):
    res = _run(["lfdo_env.baselines.train_residual", "--algo", "dqn", "--out", str(tmp_path)],
               tmp_path)
    assert res.returncode != 0 and "algo: expected one of ('ppo', 'sac', 'td3')" in res.stderr
    res = _run(["lfdo_env.baselines.train_residual", "--resume", "nope.zip",
                "--out", str(tmp_path)], tmp_path)
    assert res.returncode != 0 and "resume: no checkpoint file" in res.stderr


@pytest.mark.slow
def test_evaluation_script_end_to_end(tiny_model, tmp_path):
    out = tmp_path / "res"
    res = _run(["lfdo_env.baselines.evaluate", "--policies", "reference", "consensus",
                "--model", str(tiny_model / "model.zip"), "--scenarios", "paper", "heldout",
                "--n-seeds", "2", "--workers", "2", "--no-progress", "--out", str(out)], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert {"policy", "scenario", "seed", "rms_error", "max_error", "final_rms_error",
            "effort"} <= set(rows[0])
    assert len(rows) == 3 * (1 + 2)
    ref = [r for r in rows if r["policy"] == "reference" and r["scenario"] == "paper"][0]
    tr = L.simulate("paper")
    assert float(ref["rms_error"]) == pytest.approx(np.sqrt(np.mean(tr.tracking_error ** 2)),
                                                    rel=1e-5)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["consensus"]["paper"]["rms_ratio_to_reference"] > 2
    for png in ("tracking_error_paper.png", "paper_figure_reference.png", "summary.png"):
        assert (out / png).stat().st_size > 0
    assert "RMS position tracking error" in res.stdout


def test_first_order_metrics_report_theorem1_bound():
    row = ev.run_episode(ev.Job("reference", "paper-first-order", 0))
    assert row["status"] == "ok" and row["bound_held"] is True
    assert row["bound"] == pytest.approx(L.theory.first_order_bound("paper-first-order"))


def test_shipped_model_loads_and_acts():
    policy = L.load_policy("residual-ppo", order=2)
    cfg = json.loads(policy.path.with_suffix(".json").read_text())
    assert policy.env_options["residual_scale"] == cfg["env_kwargs"]["residual_scale"]
    assert policy.order == 2 and policy.env_options["obs_integral"] is True
    env = policy.make_env("paper")
    obs, _ = env.reset(seed=0)
    act = policy(obs)
    assert list(act) == env.possible_agents
    assert all(a.shape == (1,) and np.abs(a).max() <= 1 for a in act.values())
    norm = policy.config["obs_norm"]
    stacked = np.stack(list(obs.values()))
    z = np.clip((stacked - np.array(norm["mean"])) / np.sqrt(np.array(norm["var"]) + norm["eps"]),
                -norm["clip"], norm["clip"]).astype(np.float32)
    direct, _ = policy.model.predict(z, deterministic=True)
    np.testing.assert_array_equal(np.stack(list(act.values())), direct)
    np.testing.assert_array_equal(policy(stacked), direct)  # arrays in, arrays out


def test_load_policy_rolls_a_custom_scenario_like_the_evaluation():
    policy = L.load_policy("residual-ppo", order=2)
    env = policy.make_env("paper")
    obs, _ = env.reset()

    def sq_err():
        return ((env.batch.block("x")[0] - env.batch.block("x0")[0]) ** 2).sum(axis=1)

    errs = [sq_err()]
    while env.agents:
        obs, _, _, _, _ = env.step(policy(obs))
        errs.append(sq_err())
    row = ev.run_episode(ev.Job("residual-ppo", "paper", 0))
    assert row["status"] == "ok"
    assert row["rms_error"] == pytest.approx(np.sqrt(np.mean(errs)), rel=1e-12)
    assert row["rms_error"] < 0.2 * ev.run_episode(ev.Job("reference", "paper", 0))["rms_error"]
    with pytest.raises(ValueError, match="^scenario: has order 1"):
        policy.make_env("paper-first-order")
    with pytest.raises(ValueError, match="^obs: expected observations of length"):
        policy(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="^train_seed: no shipped 'residual-ppo' model"):
        L.load_policy("residual-ppo", order=2, train_seed=123)
    with pytest.raises(ValueError, match=r"^order: expected an integer in \[1, 2\]"):
        L.load_policy("residual-ppo", order=3)  # worded as lfdo-train's --order
    assert L.load_policy("residual-ppo", order=2, train_seed=0).path == policy.path


def test_missing_and_corrupt_models_get_clear_errors(tmp_path, tiny_model):
    with pytest.raises(ValueError, match="^model: no model file"):
        L.load_policy(str(tmp_path / "nope.zip"), 2)
    bad = tmp_path / "bad" / "model.zip"
    bad.parent.mkdir()
    bad.write_bytes(b"not a zip at all")
    with pytest.raises(ValueError, match="^model: no config"):
        L.load_policy(str(bad), 2)
    (bad.parent / "config.json").write_text((tiny_model / "config.json").read_text())
    with pytest.raises(ValueError, match="^model: .* is not a readable SB3 zip"):
        L.load_policy(str(bad), 2)
    with zipfile.ZipFile(bad, "w") as z:
        z.writestr("data", "{broken")
    with pytest.raises(ValueError, match="^model: .* is not a readable SB3 zip"):
        L.load_policy(str(bad), 2)
    with zipfile.ZipFile(bad, "w") as z:
        z.writestr("data", "{}")
    with pytest.raises(ValueError, match="^model: could not load"):
        L.load_policy(str(bad), 2)
    (bad.parent / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="^model: config .* not JSON"):
        L.load_policy(str(bad), 2)
    res = _run(["lfdo_env.baselines.evaluate", "--model", str(tmp_path / "missing.zip"),
                "--scenarios", "paper"], tmp_path)
    assert res.returncode == 2 and "model: no model file" in res.stderr


def test_reward_norm_reference_gives_the_reference_minus_one_per_step_on_every_episode():
    """--reward-norm reference divides each episode's rewards by the paper controller's
    mean cost on that episode: with the zero residual (the paper's controller) every
    episode of every family member then averages exactly -1 per step and follower, the
    noisy ones (their own noise draws) as the clean ones, across auto-resets."""
    from lfdo_env.baselines.train_residual import reference_normalized

    n_steps = 40
    vec = make_vec_env("paper", num_envs=3, seed=7, family="train+noisy", duration=n_steps * 0.05)
    env = reference_normalized(vec, vec)
    env.reset()
    zero = np.zeros((vec.num_envs, 1), dtype=np.float32)
    raw_scale = []
    for _episode in range(2):
        total = np.zeros(vec.num_envs)
        raw_scale.append(env.scale.copy())
        for _k in range(n_steps):
            _, rew, dones, _ = env.step(zero)
            total += rew
        assert dones.all()  # every env ended together (same length) and auto-reset
        np.testing.assert_allclose(total.reshape(3, -1).mean(axis=1) / n_steps, -1.0, rtol=1e-5)
    # the scales differ between envs and between episodes (new scenarios were drawn)
    assert len({float(s) for s in raw_scale[0][::vec.n]}) == 3
    assert not np.array_equal(raw_scale[0], raw_scale[1])


def test_obs_norm_train_uses_the_clean_reference_statistics_frozen():
    """--obs-norm train: the statistics are those of one reference episode per env of the
    clean train family (bitwise the observations' moments; spec entries 0 and 1), and
    VecNormalize keeps them while a noisy mixture steps, its reward statistics running."""
    from stable_baselines3.common.vec_env import VecNormalize

    from lfdo_env.baselines.train_residual import clean_obs_stats, freeze_obs_stats, parse_args
    from lfdo_env.envs.features import obs_dim

    args = parse_args(["--num-envs", "2", "--duration", "1.0", "--seed", "3", "--obs-specs",
                       "--obs-norm", "train", "--family", "train+noisy"])
    mean, var, count = clean_obs_stats(args)
    od = obs_dim(2, 1)
    vec = make_vec_env("paper", num_envs=2, seed=3, family="train", duration=1.0, obs_specs=True)
    rows = [vec.reset()] + [vec.step(np.zeros((10, 1), np.float32))[0] for _ in range(19)]
    obs = np.concatenate(rows).astype(np.float64)
    assert count == len(obs) == 2 * 5 * 20
    np.testing.assert_array_equal(mean[:od], obs[:, :od].mean(axis=0))
    np.testing.assert_array_equal(var[:od], obs[:, :od].var(axis=0))
    assert not mean[od:].any() and (var[od:] == 1.0).all()
    noisy = make_vec_env("paper", num_envs=2, seed=3, family="noisy", duration=1.0, obs_specs=True)
    norm = VecNormalize(noisy, gamma=0.98)
    norm.obs_rms.mean, norm.obs_rms.var, norm.obs_rms.count = mean, var, count
    freeze_obs_stats(norm)
    norm.reset()
    for _ in range(5):
        out, *_ = norm.step(np.full((10, 1), 0.5, np.float32))
    np.testing.assert_array_equal(norm.obs_rms.mean, mean)
    np.testing.assert_array_equal(norm.obs_rms.var, var)
    assert norm.ret_rms.count > 1  # the reward statistics ran
    np.testing.assert_allclose(out, np.clip((norm.get_original_obs() - mean)
                                            / np.sqrt(var + norm.epsilon), -10, 10), rtol=1e-5)


@pytest.mark.slow
def test_frozen_statistics_stay_frozen_across_resume(tmp_path):
    """A --obs-norm train run resumed from its checkpoint keeps the very statistics it
    started with (the resumed config says they are frozen), its reward statistics
    running on."""
    out = tmp_path / "frozen"
    base = ["lfdo_env.baselines.train_residual", "--obs-norm", "train", "--family",
            "train+noisy", "--out", out] + TINY_TRAIN
    res = run_module(base + ["--total-timesteps", "800", "--checkpoint-freq", "400"], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    ckpt = sorted((out / "checkpoints").glob("ckpt_*_steps.zip"))[0]
    first = json.loads(ckpt.with_suffix(".json").read_text())
    res = run_module(base + ["--total-timesteps", "1600", "--checkpoint-freq", "0",
                             "--resume", ckpt], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    last = json.loads((out / "config.json").read_text())
    assert last["follower_steps"] >= 1600
    assert last["obs_norm"] == first["obs_norm"]
    assert last["ret_norm"]["count"] > first["ret_norm"]["count"]


def test_reward_norm_is_checked():
    from lfdo_env.baselines.train_residual import check_args, parse_args
    from lfdo_env.errors import ConfigError

    with pytest.raises(ConfigError, match="^reward_norm: expected 'none' or 'reference'"):
        check_args(parse_args(["--reward-norm", "ref"]))
    with pytest.raises(ConfigError, match="^reward_norm: 'reference' needs control='residual'"):
        check_args(parse_args(["--reward-norm", "reference", "--control", "direct"]))
    with pytest.raises(ConfigError, match="^obs_norm: expected 'running' or 'train'"):
        check_args(parse_args(["--obs-norm", "clean"]))
    with pytest.raises(ConfigError, match="^obs_norm: 'train' needs control='residual'"):
        check_args(parse_args(["--obs-norm", "train", "--no-norm-obs"]))


def test_base_controller_is_recorded_and_runs_under_the_residual_everywhere(tmp_path):
    """--controller lqr-tuned trains the residual on the strongest classical controller: the
    config records it as part of the policy's interface, load_policy's envs and the
    evaluation's episodes run its gains and substeps, and with a zero-weight output layer
    the residual's episode is exactly lqr-tuned's (same row numbers)."""
    import torch

    out = tmp_path / "lqr"
    res = run_module(["lfdo_env.baselines.train_residual", "--controller", "lqr-tuned",
                      "--total-timesteps", "400", "--checkpoint-freq", "0", "--out", out]
                     + TINY_TRAIN, tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["env_kwargs"]["controller"] == "lqr-tuned"
    policy = L.load_policy(out)
    assert policy.env_options["controller"] == "lqr-tuned"
    env = policy.make_env("paper", duration=1.0)
    lqr = L.make_env("paper", controller="lqr-tuned", duration=1.0)
    assert repr(env.scenario) == repr(lqr.scenario) and env.scenario.k != L.get_scenario("paper").k
    with torch.no_grad():  # the mean action is 0 whatever it observes: the base alone
        net = policy.model.policy.action_net
        net.weight.zero_()
        net.bias.zero_()
    from lfdo_env.baselines.evaluation import policies as evp

    evp._CACHE[(str(out / "model.zip"), 2, None)] = policy
    job = ev.Job(str(out / "model.zip"), "heldout", 3)
    row = ev.run_group([job])[0]
    base = ev.run_group([ev.Job("lqr-tuned", "heldout", 3)])[0]
    assert row["status"] == base["status"] == "ok"
    assert row["rms_error"] == base["rms_error"] and row["effort"] == base["effort"]


@pytest.mark.parametrize("extra,msg", [
    (["--controller", "nope"], "controller: expected a base controller"),
    (["--controller", "residual-ppo"], "controller: expected a base controller"),
    (["--controller", "lqr-tuned", "--control", "direct"], "has no base controller"),
])
def test_bad_base_controllers_are_named(tmp_path, extra, msg):
    res = _run(["lfdo_env.baselines.train_residual", "--out", str(tmp_path / "x")] + extra,
               tmp_path)
    assert res.returncode != 0 and msg in res.stderr, res.stderr[-1500:]


def test_model_configs_accept_only_base_controllers():
    from lfdo_env.checkpoints import check_env_kwargs
    from lfdo_env.errors import ConfigError

    check_env_kwargs({"control": "residual", "controller": "lqr-tuned"})
    for bad in ("residual-ppo", "nope", 3):
        with pytest.raises(ConfigError, match="env_kwargs: controller"):
            check_env_kwargs({"controller": bad})


def test_reward_norm_reference_survives_a_base_that_diverges_in_its_first_step():
    """A base controller whose first step overflows (here k = 1e300; in training,
    lqr-tuned's high gains on some compound draws) has no cost to divide by: its episode
    gets zero weight (scale 0), never NaN, and the normalised rewards stay finite."""
    from lfdo_env.baselines.train_residual import reference_costs, reference_normalized

    vec = make_vec_env("paper", num_envs=2, seed=0, k=1e300, duration=1.0)
    vec.reset()
    with np.errstate(over="ignore", invalid="ignore"):
        costs = reference_costs(vec, range(2))
        assert not np.isnan(costs).any() and np.all(costs > 0)
        env = reference_normalized(vec, vec)
        env.reset()
        _, rew, _, _ = env.step(np.zeros((vec.num_envs, 1), dtype=np.float32))
    assert np.isfinite(rew).all()
