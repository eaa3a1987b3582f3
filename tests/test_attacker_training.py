"""The attacker against a frozen defender (lfdo_env.attacker.AttackerEnv), the
scripted fixed attack modes at the same budget, and ``lfdo-attack`` (train, eval): a
Gymnasium env, never over budget, deterministic, and refusing bad input by name."""

from __future__ import annotations

import json

import gymnasium
import numpy as np
import pytest

import lfdo_env as L
from lfdo_env.attacker import (
    ATTACKER_ENV_ID,
    ATTACKERS,
    FIXED_MODES,
    RESIDUAL_BASES,
    AttackerEnv,
    ResidualAttackerEnv,
    scripted_attacker,
)
from lfdo_env.envs.families import DEV_SEEDS, TEST_SEEDS
from lfdo_env.errors import ConfigError

SHORT = dict(attack_budget=2.0, attack_scale=1.0, duration=4.0)
"""Short episodes (80 steps) at a budget the scripted modes spend in full."""
DEV = DEV_SEEDS[0]


def _episode(env, attacker, seed):
    """``(per-step infos, rewards, final obs)`` of one episode of ``attacker``."""
    obs, info = env.reset(seed=seed)
    attacker = attacker if not isinstance(attacker, str) else scripted_attacker(attacker, env,
                                                                                seed=seed)
    if hasattr(attacker, "reset") and not isinstance(attacker, str):
        attacker.reset(env, seed)
    infos, rewards, done = [info], [], False
    while not done:
        obs, r, term, trunc, info = env.step(attacker(obs))
        infos.append(info)
        rewards.append(r)
        done = term or trunc
    return infos, rewards, obs


@pytest.mark.filterwarnings("ignore:.*Box observation space m:UserWarning")
def test_check_env_passes_and_the_view_is_reachable_by_name_and_gymnasium_id():
    from gymnasium.utils.env_checker import check_env

    env = AttackerEnv("lqr-tuned", **SHORT)
    check_env(env, skip_render_check=True)
    assert L.AttackerEnv is AttackerEnv and AttackerEnv.__module__ == "lfdo_env.attacker"
    g = gymnasium.make(ATTACKER_ENV_ID, defender="reference", **SHORT)
    obs, _ = g.reset(seed=DEV)
    assert obs.shape == g.observation_space.shape == (len(g.unwrapped.obs_names),)
    assert g.action_space.shape == (3,)  # second order: hat u0, hat f0, hat v0


def test_the_module_example_runs():
    import doctest

    import lfdo_env.attacker as A

    res = doctest.testmod(A, optionflags=doctest.ELLIPSIS)
    assert res.attempted > 0 and res.failed == 0


@pytest.mark.parametrize("mode", list(ATTACKERS))
def test_scripted_attackers_spend_the_budget_and_never_more(mode):
    env = AttackerEnv("lqr-tuned", **SHORT)
    infos, _, _ = _episode(env, mode, DEV)
    energy = np.array([i["energy"] for i in infos[1:]])
    spent = infos[-1]["spent"]
    assert np.isclose(spent, energy.sum()) and spent <= SHORT["attack_budget"]
    assert all(i["budget_left"] >= 0 for i in infos)
    if mode == "none":
        assert spent == 0
    elif mode == "replay":  # silent for its first 10%, then at most an even share
        assert 0 < spent <= SHORT["attack_budget"]
        assert np.all(energy[:int(0.1 * len(energy))] == 0)
    else:  # the rule spends the whole budget over the episode
        assert spent == pytest.approx(SHORT["attack_budget"], rel=1e-6)


def test_a_greedy_attacker_is_cut_at_the_budget_and_then_silent():
    env = AttackerEnv("lqr-tuned", **SHORT)
    infos, _, _ = _episode(env, lambda obs: np.ones(3, np.float32), DEV)
    spent = np.cumsum([i["energy"] for i in infos[1:]])
    assert spent[-1] <= SHORT["attack_budget"] and infos[-1]["budget_left"] >= 0
    k = int(np.argmax(spent >= SHORT["attack_budget"] * (1 - 1e-9)))
    assert k < len(spent) - 1 and all(i["energy"] == 0 for i in infos[k + 2:])


def test_an_attack_does_damage_and_the_reward_is_the_mean_squared_tracking_error():
    env = AttackerEnv("lqr-tuned", **SHORT, record=True)
    _, r_none, _ = _episode(env, "none", DEV)
    rms_none = env.episode_row()["rms_error"]
    _, r_bias, _ = _episode(env, "bias", DEV)
    rms_bias = env.episode_row()["rms_error"]
    assert rms_bias > rms_none
    # the episode's reward sums mean_i ||x_i - x_0||^2 dt over steps; rms_error's mean runs
    # over the recorded points t = 0 ... T, one more than the steps
    T = SHORT["duration"]
    assert np.sum(r_none) / T == pytest.approx(rms_none ** 2, rel=0.1)
    assert np.sum(r_bias) / T == pytest.approx(rms_bias ** 2, rel=0.1)


def test_same_seed_same_episode_for_scripted_attackers():
    env = AttackerEnv("lqr-tuned", **SHORT)
    for mode in ("random", "replay"):
        a = _episode(env, mode, DEV + 3)
        b = _episode(env, mode, DEV + 3)
        assert a[1] == b[1] and np.array_equal(a[2], b[2])
    assert _episode(env, "random", DEV + 3)[1] != _episode(env, "random", DEV + 4)[1]


def test_a_learned_defender_plays_its_network():
    pytest.importorskip("stable_baselines3")
    env = AttackerEnv("residual-ppo-lqr", **SHORT)
    infos, rewards, _ = _episode(env, "bias", DEV)
    assert env.defender.__class__.__name__ == "LearnedPolicy" and np.isfinite(rewards).all()


@pytest.mark.parametrize("kwargs, name", [
    (dict(defender="lqr-tunned"), "defender"),
    (dict(attack_budget=0.0), "attack_budget"),
    (dict(attack_budget=-1.0), "attack_budget"),
    (dict(attack_scale=0.0), "attack_scale"),
    (dict(family="atack-links"), "family"),
    (dict(family="train"), "family"),
    (dict(attacker=False), "attacker"),
    (dict(n_agents=3), "n_agents"),
])
def test_bad_arguments_are_refused_naming_the_argument(kwargs, name):
    with pytest.raises(ConfigError) as exc:
        AttackerEnv(**{**dict(duration=1.0), **kwargs})
    assert str(exc.value).startswith(f"{name}:")
    if name == "defender":
        assert "lqr-tuned" in str(exc.value)  # the suggestion


def test_unknown_mode_is_refused_naming_it():
    env = AttackerEnv("lqr-tuned", **SHORT)
    env.reset(seed=DEV)
    with pytest.raises(ConfigError, match="^mode: unknown attack mode 'bais'.*'bias'"):
        scripted_attacker("bais", env)
    assert set(FIXED_MODES) == {"bias", "ramp", "random", "replay"}


# -- lfdo-attack --------------------------------------------------------------------------------
TINY = ["--attack-budget", "2", "--attack-scale", "1", "--duration", "4", "--n-steps", "256",
        "--batch-size", "64", "--n-epochs", "2", "--no-progress-bar"]


@pytest.fixture(scope="module")
def tiny_attacker(tmp_path_factory):
    pytest.importorskip("stable_baselines3")
    import time

    from lfdo_env.baselines.train_attacker import main

    out = tmp_path_factory.mktemp("attack") / "run"
    t0 = time.time()
    main(["train", "--total-timesteps", "2048", "--seed", "3", "--out", str(out), *TINY])
    return out, time.time() - t0


def test_tiny_training_finishes_fast_and_records_every_setting(tiny_attacker):
    out, wall = tiny_attacker
    assert wall < 60
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["steps"] >= 2048 and cfg["env_kwargs"]["defender"] == "lqr-tuned"
    assert cfg["args"]["seed"] == 3 and cfg["args"]["attack_budget"] == 2.0
    assert cfg["training_seeds"] == [3, 4] and cfg["wall_seconds"] > 0
    for f in ("model.zip", "policy.pt", "config.json", "training_curve.csv"):
        assert (out / f).is_file()


def test_the_saved_attacker_loads_plays_within_budget_and_deterministically(tiny_attacker):
    from lfdo_env.baselines.train_attacker import LearnedAttacker, play

    att = LearnedAttacker(tiny_attacker[0])
    env = AttackerEnv(**att.config["env_kwargs"], record=True)
    a, b = play(env, att, DEV), play(env, att, DEV)
    assert a == b and 0 <= a["energy"] <= 2.0 and np.isfinite(a["rms_error"])
    infos, _, _ = _episode(env, att, DEV + 1)
    assert infos[-1]["spent"] <= 2.0 and all(i["budget_left"] >= 0 for i in infos)


def test_eval_plays_every_attacker_on_the_same_episodes_and_pairs_them(tiny_attacker, tmp_path):
    from lfdo_env.baselines.train_attacker import main

    out = tmp_path / "eval.json"
    main(["eval", "--model", str(tiny_attacker[0]), "--episodes", "3", "--select-episodes", "2",
          "--json", str(out), "--trace"])
    data = json.loads(out.read_text())
    res = data["dev"]
    assert data["commands"]["eval_dev"].startswith("lfdo-attack eval --model")
    assert data["training"]["steps"] >= 2048
    tr = data["trace"]["learned"]
    assert len(tr["t"]) == len(tr["injection"]) == len(tr["errors"]) > 2
    assert set(res["mean_rms_error"]) == {"none", *FIXED_MODES, "learned"}
    assert res["strongest_fixed"] == max(res["dev_fixed_means"], key=res["dev_fixed_means"].get)
    p = res["learned_over_strongest"]
    assert p["n"] == 3 and p["ci_low"] <= p["ratio"] <= p["ci_high"]
    per = res["per_episode_rms"]
    assert p["ratio"] == pytest.approx(np.mean(per["learned"]) / np.mean(  # 5 digits stored
        per[res["strongest_fixed"]]), rel=1e-4)
    assert all(e <= 2.0 for e in res["max_energy"].values())


@pytest.mark.parametrize("argv, name", [
    (["--seed", str(TEST_SEEDS[0])], "seed"),
    (["--seed", str(TEST_SEEDS[0] - 1), "--n-envs", "2"], "seed"),
    (["--seed", str(10**6)], "seed"),
    (["--attack-budget", "0"], "attack_budget"),
    (["--defender", "nope"], "defender"),
    (["--batch-size", "7"], "batch_size"),
    (["--base-mode", "random"], "base_mode"),
])
def test_training_refuses_test_seeds_and_bad_settings_by_name(argv, name, tmp_path, capsys):
    from lfdo_env.baselines.train_attacker import main

    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exc:
        main(["train", "--total-timesteps", "64", "--out", str(out), *TINY, *argv])
    assert exc.value.code == 2
    assert capsys.readouterr().err.startswith(f"lfdo-attack: error: {name}:")
    assert not out.exists()


@pytest.mark.parametrize("mode", RESIDUAL_BASES)
def test_the_zero_residual_on_a_fixed_mode_is_that_mode_bit_for_bit(mode):
    """ResidualAttackerEnv with zero actions plays the scripted mode's episode exactly (every
    reward, every energy); a residual that would overspend is cut at the budget."""
    env = AttackerEnv("lqr-tuned", **SHORT)
    want_infos, want_rewards, _ = _episode(env, mode, DEV)
    res = ResidualAttackerEnv(AttackerEnv("lqr-tuned", **SHORT), mode)
    infos, rewards, _ = _episode(res, lambda obs: np.zeros(3, np.float32), DEV)
    assert rewards == want_rewards
    assert [i["energy"] for i in infos[1:]] == [i["energy"] for i in want_infos[1:]]
    infos, _, _ = _episode(res, lambda obs: np.ones(3, np.float32), DEV + 1)
    assert max(i["spent"] for i in infos) <= SHORT["attack_budget"] * (1 + 1e-12)
    assert infos[-1]["budget_left"] == 0.0


def test_a_residual_attacker_starts_at_its_mode_and_plays_it_after_loading(tmp_path,
                                                                            monkeypatch):
    """lfdo-attack train --base-mode replay: the saved config records the mode, the
    policy's mean action starts at exactly zero (so a run of no update plays replay), and
    LearnedAttacker adds the network's action to the mode's."""
    pytest.importorskip("stable_baselines3")
    import torch

    from lfdo_env.baselines.train_attacker import LearnedAttacker, main, play

    out = tmp_path / "run"
    main(["train", "--total-timesteps", "256", "--seed", "5", "--out", str(out),
          "--base-mode", "replay", "--log-std-init", "-3", *TINY])
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["args"]["base_mode"] == "replay"
    att = LearnedAttacker(out)
    env = AttackerEnv(**att.config["env_kwargs"], record=True)
    trained = play(env, att, DEV)
    assert 0 <= trained["energy"] <= 2.0 + 1e-12
    assert trained != play(env, FIXED_MODES["replay"](), DEV)  # it learned something
    # the network as train() builds it, before any update: PPO.learn a no-op
    from stable_baselines3 import PPO

    monkeypatch.setattr(PPO, "learn", lambda self, *a, **k: self)
    main(["train", "--total-timesteps", "256", "--seed", "5", "--out", str(tmp_path / "init"),
          "--base-mode", "replay", "--log-std-init", "-3", *TINY])
    init = LearnedAttacker(tmp_path / "init")
    assert not torch.count_nonzero(init.policy.action_net.weight)
    assert play(env, init, DEV) == play(env, FIXED_MODES["replay"](), DEV)


# -- docs/attacks.md ----------------------------------------------------------------------------
def _renderer():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "docs" / "render_attacks.py"
    spec = importlib.util.spec_from_file_location("render_attacks", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_attacks_page_is_what_its_data_renders():
    """docs/attacks.md's results are rendered from docs/data/attacks/attacker.json: a page
    edited by hand, or data changed without rerunning the script, fails here."""
    mod = _renderer()
    assert mod.main(["--check"]) == 0, "stale: python docs/render_attacks.py"
    data = json.loads(mod.DATA.read_text())
    assert "test" in data and data["test"]["split"] == "test"
    assert data["dev"]["strongest_chosen_on"].startswith("dev")
    assert mod.FIGURE.is_file() and mod.FIGURE.stat().st_size < 200_000
    assert "attacks.md" in (mod.ROOT / "mkdocs.yml").read_text()


def test_the_shipped_residual_attacker_replays_its_recorded_dev_episodes():
    """docs/data/attacks/model-residual plays the first two DEV episodes with the RMS errors
    its evaluation file recorded (5 significant digits), and the one of replay alone, so the
    model, its fixed mode and the evaluation code still agree with the page."""
    pytest.importorskip("stable_baselines3")
    from pathlib import Path

    from lfdo_env.baselines.train_attacker import LearnedAttacker, play

    docs = Path(__file__).resolve().parents[1] / "docs" / "data" / "attacks"
    res = json.loads((docs / "attacker_residual.json").read_text())["dev"]
    att = LearnedAttacker(docs / "model-residual")
    assert att.base_mode == "replay"
    env = AttackerEnv(**res["env_kwargs"], record=True)
    for k in range(2):
        seed = res["first_seed"] + k
        got = play(env, att, seed)["rms_error"]
        assert got == pytest.approx(res["per_episode_rms"]["learned"][k], rel=1e-4)
        base = play(env, FIXED_MODES["replay"](), seed)["rms_error"]
        assert base == pytest.approx(res["per_episode_rms"]["replay"][k], rel=1e-4)
