"""lfdo-eval on the robustness families: --suite, the families as scenarios, and
the per-episode overrides the axis sweeps use."""

import numpy as np
import pytest

from lfdo_env.baselines import evaluate as ev
from lfdo_env.envs.families import HELDOUT_SEEDS
from lfdo_env.errors import ConfigError


def test_suites_name_the_scenarios_and_scenarios_add_to_them():
    assert ev.parse_args([]).scenarios == list(ev.DEFAULT_SCENARIOS)
    rob = ev.parse_args(["--suite", "robustness"]).scenarios
    assert rob == ["heldout", "noisy", "delayed", "switching", "directed", "uncertain-gain",
                   "compound", "attack-links", "attack-ramp", "byzantine", "nonlinear"]
    assert (ev.parse_args(["--suite", "robustness", "--scenarios", "paper"]).scenarios
            == rob + ["paper"])
    assert ev.parse_args(["--scenarios", "noisy", "delayed"]).scenarios == ["noisy", "delayed"]
    assert (set(ev.parse_args(["--suite", "all"]).scenarios)
            == set(ev.DEFAULT_SCENARIOS) | set(ev.ROBUSTNESS))
    with pytest.raises(SystemExit):
        ev.parse_args(["--suite", "nope"])


@pytest.mark.integration
def test_every_robustness_family_is_a_known_scenario(tmp_path):
    pytest.importorskip("rliable", reason="lfdo-eval needs rliable (the eval extra)")
    # --out in tmp_path: the default, results/ in the working directory, holds the main
    # job's outputs when the README's commands run in their order, and validate refuses it
    out = ["--out", str(tmp_path / "eval")]
    args = ev.parse_args(["--suite", "robustness", "--policies", "reference"] + out)
    ev.validate(args)  # raises on an unknown scenario
    args = ev.parse_args(["--scenarios", "noisyy", "--policies", "reference"] + out)
    with pytest.raises(ConfigError, match="scenarios: unknown scenario 'noisyy'"):
        ev.validate(args)


@pytest.mark.parametrize("family", ev.ROBUSTNESS)
def test_reference_episode_on_each_family_has_its_axes_and_stays_stable(family):
    row = ev.run_episode(ev.Job("reference", family, 0))
    # uncertain-gain and compound make the paper's controller diverge on a few draws by
    # design (docs/robustness.md, "Calibration"), episode 0 of uncertain-gain among them
    assert row["status"] == "ok" or family in ("uncertain-gain", "compound")
    assert np.isfinite(row["rms_error"])
    env = ev.make_eval_env(family)
    env.reset(seed=HELDOUT_SEEDS[0])
    sc = env.scenario
    on = {"noisy": np.any(sc.noise_vec > 0),
          "delayed": sc.delay > 0, "switching": sc.switching is not None,
          "directed": sc.directed, "uncertain-gain": np.any(sc.input_gain_vec != 1.0),
          "compound": sc.directed and sc.switching is not None and sc.delay > 0,
          "attack-links": sc.attack_fraction > 0 and sc.attack_mode == "bias",
          "attack-ramp": sc.attack_fraction > 0 and sc.attack_mode == "ramp",
          "byzantine": sc.byzantine is not None,
          "nonlinear": sc.follower_dynamics is not None}[family]
    assert on


def test_overrides_turn_an_axis_up_on_a_family_draw():
    base = ev.run_episode(ev.Job("reference", "heldout", 0))
    noisy = ev.run_episode(ev.Job("reference", "heldout", 0, overrides=(("noise_std", 4.0),)))
    late = ev.run_episode(ev.Job("reference", "heldout", 0, overrides=(("delay", 0.2),)))
    assert noisy["rms_error"] > base["rms_error"] and late["rms_error"] > base["rms_error"]
    again = ev.run_episode(ev.Job("reference", "heldout", 0, overrides=(("noise_std", 4.0),)))
    assert again["rms_error"] == noisy["rms_error"]  # the noise is seeded by the episode
    # the same draw as make_env with the override
    env = ev.make_eval_env("heldout", noise_std=4.0)
    env.reset(seed=HELDOUT_SEEDS[0])
    assert env.scenario.noise_std == 4.0


@pytest.mark.parametrize("family", ev.ROBUSTNESS)
@pytest.mark.integration
def test_every_env_view_takes_the_robustness_families(family):
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    import gymnasium as gym

    import lfdo_env as L

    venv = L.make_vec_env(num_envs=3, family=family, seed=0)
    venv.reset()
    obs, rew, done, infos = venv.step(np.zeros((venv.num_envs, 1), np.float32))
    assert np.isfinite(obs).all() and np.isfinite(rew).all()
    genv = gym.make("lfdo_env/LeaderFollower-v0", family=family)
    genv.reset(seed=0)
    genv.step(genv.action_space.sample())
    if family in ("noisy", "compound"):  # the axes reach the observation: seeded noise
        a, b = L.make_env(family=family), L.make_env(family=family)
        oa, _ = a.reset(seed=5)
        ob, _ = b.reset(seed=5)
        np.testing.assert_array_equal(oa["follower_1"], ob["follower_1"])


@pytest.mark.integration
def test_torchrl_env_takes_the_robustness_families():
    pytest.importorskip("torchrl", reason="needs TorchRL (the torchrl extra)")
    import lfdo_env as L

    for family in ev.ROBUSTNESS:
        env = L.make_torchrl_env(num_envs=4, family=family, seed=0)
        td = env.rollout(3, break_when_any_done=False)
        assert td["next", "followers", "reward"].isfinite().all()
