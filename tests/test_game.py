"""Robustness as a game (lfdo_env.game, lfdo-game, lfdo-train --attackers): a tiny round
end to end, the attacker's budget inside the defender's training env, seeding, bad input."""

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from lfdo_env.attacker import AttackerEnv, BiasAttack, RampAttack  # noqa: E402
from lfdo_env.errors import ConfigError  # noqa: E402
from lfdo_env.game import SEED_SPAN, DefenderVecEnv  # noqa: E402

TINY = ["--duration", "3", "--attack-budget", "2", "--attack-scale", "1"]


def test_a_tiny_round_trains_an_attacker_and_a_defender(tmp_path):
    """One round of lfdo-game play: an attacker against the base, then a defender residual
    against it; both load and play, the defender's run records its population, and the
    learned attacker never spends more than its budget against the trained defender."""
    from lfdo_env.baselines.game import main
    from lfdo_env.baselines.train_attacker import LearnedAttacker, play
    from lfdo_env.checkpoints import load_policy

    out = tmp_path / "game"
    main(["play", "--rounds", "1", "--attack-steps", "256", "--defend-steps", "600",
          "--num-envs", "2", *TINY, "--train-option=--n-steps=60",
          "--train-option=--batch-size=120", "--train-option=--warmup-steps=0",
          "--out", str(out)])
    rec = json.loads((out / "game.json").read_text())
    assert [r["round"] for r in rec["rounds"]] == [1]
    d, a = out / "round-1" / "defender", out / "round-1" / "attacker"
    cfg = json.loads((d / "config.json").read_text())
    assert cfg["args"]["attackers"] == str(a) and "attacker" not in cfg["env_kwargs"]
    pol = load_policy(str(d))
    env = pol.make_env("paper", duration=3.0, family="attack-links")
    obs, _ = env.reset(seed=0)
    assert set(pol(obs)) == set(env.agents)
    ae = AttackerEnv(defender=str(d), family="attack-links", attack_budget=2.0,
                     attack_scale=1.0, duration=3.0, record=True)
    row = play(ae, LearnedAttacker(a), seed=3)
    assert 0.0 < row["energy"] <= 2.0 * (1 + 1e-9)


def _venv(**kw):
    return DefenderVecEnv([BiasAttack, RampAttack], num_envs=2, seed=kw.pop("seed", 3),
                          attack_budget=1.5, attack_scale=1.0, controller="lqr-tuned",
                          family="attack-links", duration=2.0, **kw)


def test_the_defenders_env_plays_whole_episodes_within_the_budget():
    v = _venv()
    obs = v.reset()
    assert obs.shape == (v.num_envs, v.observation_space.shape[0]) and v.num_envs == 2 * v.n
    zero = np.zeros((v.num_envs, v.action_space.shape[0]), np.float32)
    dones = 0
    for _ in range(2 * v.episode_steps + 3):
        obs, rew, done, infos = v.step(zero)
        assert np.isfinite(obs).all() and np.isfinite(rew).all()
        dones += int(done.sum()) // v.n  # environments that finished this step
        for i in np.flatnonzero(done):
            assert "terminal_observation" in infos[i]
    assert dones >= 2 * 2  # every environment finished at least two episodes
    assert 0.0 < v.max_spent <= 1.5 * (1 + 1e-9)  # the bias spends its whole budget
    assert set(v.drawn) == {0, 1}  # both members of the population played


def test_the_defenders_env_is_seeded_in_the_training_range():
    a, b = _venv(seed=3), _venv(seed=3)
    assert np.array_equal(a.reset(), b.reset())
    assert all(s < SEED_SPAN for s in a._first)
    zero = np.zeros((a.num_envs, 1), np.float32)
    assert np.array_equal(a.step(zero)[0], b.step(zero)[0]) and a.drawn == b.drawn
    with pytest.raises(ConfigError, match="^actions"):
        a.step(np.full((a.num_envs, 1), np.nan, np.float32))


def test_bad_attackers_name_the_argument(tmp_path):
    from lfdo_env.baselines.train_residual import train

    base = ["--controller", "lqr-tuned", "--family", "attack-links", "--out",
            str(tmp_path / "x"), "--total-timesteps", "100"]
    with pytest.raises(ConfigError, match="^attackers: unknown attack mode 'bais'"):
        train(base + ["--attackers", "bais"])
    with pytest.raises(ConfigError, match="^attack_budget"):
        train(base + ["--attackers", "bias", "--attack-budget", "0"])
    with pytest.raises(ConfigError, match="^attackers: .*reward-norm"):
        train(base + ["--attackers", "bias", "--reward-norm", "reference"])
