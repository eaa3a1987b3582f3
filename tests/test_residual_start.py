"""lfdo-train's residual starts at its base and stays there until the critic is warm:
the zeroed last layer (PPO, SAC, TD3), the critic warm-up, and the residual scale rule."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")

import lfdo_env  # noqa: E402
from lfdo_env.baselines import train_residual as tr  # noqa: E402
from lfdo_env.errors import ConfigError  # noqa: E402

TINY = ["--num-envs", "2", "--n-steps", "40", "--batch-size", "100", "--n-epochs", "1",
        "--duration", "2.0", "--no-progress-bar", "--controller", "lqr-tuned"]


def _fresh(algo: str, tmp_path, *extra):
    """``(args, vec, model)``: a freshly initialised lfdo-train model on its training env."""
    args = tr.parse_args(TINY + ["--algo", algo, "--out", str(tmp_path / algo), *extra])
    tr.check_args(args)
    tr._seed(args)
    vec, env = tr._training_env(args, None, tr.env_kwargs(args))
    return args, vec, env, tr._model(args, env, None, tmp_path, vec.num_envs)


def _episode_return(vec, act) -> np.ndarray:
    """Every slot's return over one episode of ``vec`` (reset with its seed), acting
    ``act(obs)``."""
    vec.seed(11)  # the same draws for every call
    obs = vec.reset()
    total = np.zeros(vec.num_envs)
    for _ in range(int(vec.core.n_steps.max())):
        obs, rew, _, _ = vec.step(act(obs))
        total += rew
    return total


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_a_fresh_policy_acts_exactly_as_its_base(algo, tmp_path):
    """The untrained policy's deterministic action is exactly 0 on any observation, so its
    first episode's return is the base's (zero residual) to the bit; without --zero-init
    it is not."""
    args, vec, env, model = _fresh(algo, tmp_path)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(64, vec.observation_space.shape[0])).astype(np.float32) * 5
    act, _ = model.predict(obs, deterministic=True)
    assert np.array_equal(act, np.zeros_like(act))
    zero = np.zeros((vec.num_envs, vec.dim), dtype=np.float32)
    base = _episode_return(vec, lambda o: zero)
    policy = _episode_return(vec, lambda o: model.predict(env.normalize_obs(o),
                                                          deterministic=True)[0])
    assert np.array_equal(policy, base)
    _, _, _, plain = _fresh(algo, tmp_path, "--no-zero-init", "--overwrite")
    act, _ = plain.predict(obs, deterministic=True)
    assert np.abs(act).max() > 1e-3


def test_the_initial_spread_is_log_std_init(tmp_path):
    """PPO's exploration std starts at exp(log-std-init); SAC's state-dependent log std
    is log-std-init on every observation."""
    import torch

    _, vec, _, ppo = _fresh("ppo", tmp_path, "--log-std-init", "-2.0")
    assert torch.allclose(ppo.policy.log_std, torch.full_like(ppo.policy.log_std, -2.0))
    _, _, _, sac = _fresh("sac", tmp_path, "--log-std-init", "-2.0", "--overwrite")
    obs = torch.randn(16, vec.observation_space.shape[0])
    _, log_std, _ = sac.actor.get_action_dist_params(obs)
    assert torch.allclose(log_std, torch.full_like(log_std, -2.0))


def test_the_critic_warms_up_before_the_actor_moves(tmp_path):
    """With --warmup-steps beyond the run, PPO's actor (policy net, action layer, log
    std) ends bitwise where it started while the value network has learned; after the
    warm-up both move."""
    import torch

    def weights(model):
        return {k: v.clone() for k, v in model.policy.state_dict().items()}

    def run(out, warmup):
        path = tr.train(TINY + ["--total-timesteps", "400", "--warmup-steps", str(warmup),
                                "--out", str(out), "--checkpoint-freq", "0"])
        cfg = tr.read_config(tr.config_path(path), use="training")
        return tr.load_sb3(path, cfg)

    args, _, _, fresh = _fresh("ppo", tmp_path)
    start = weights(fresh)
    frozen = weights(run(tmp_path / "frozen", 10**6))
    moved = weights(run(tmp_path / "moved", 0))
    actor = [k for k in start if k.startswith(("action_net", "mlp_extractor.policy_net"))
             or k == "log_std"]
    critic = [k for k in start if k.startswith(("value_net", "mlp_extractor.value_net"))]
    assert actor and critic
    assert all(torch.equal(frozen[k], start[k]) for k in actor)
    assert any(not torch.equal(frozen[k], start[k]) for k in critic)
    assert any(not torch.equal(moved[k], start[k]) for k in actor)


def test_auto_residual_scale_is_half_the_base_median_input(tmp_path):
    """``--residual-scale auto`` on the fixed paper scenario: half the median |u_i| of the
    base controller's own simulation (lfdo_env.simulate, every step but the initial one),
    recorded in the config with the rule; a number is taken as given."""
    args = tr.parse_args(["--family", "none", "--duration", "3.0", "--num-envs", "1",
                          "--out", str(tmp_path / "a")])
    tr.check_args(args)
    traj = lfdo_env.simulate("paper", duration=3.0)
    want = 0.5 * float(np.median(np.abs(traj.u[1:])))
    assert args.residual_scale == pytest.approx(float(f"{want:.3g}"), rel=1e-12)
    assert tr.env_kwargs(args)["residual_scale"] == args.residual_scale
    given = tr.parse_args(["--residual-scale", "7.5", "--out", str(tmp_path / "b")])
    tr.check_args(given)
    assert given.residual_scale == "7.5" and tr.env_kwargs(given)["residual_scale"] == 7.5
    for bad in ("-1", "zero", "nan"):
        with pytest.raises(ConfigError, match="residual_scale"):
            tr.check_args(dataclasses.replace(given, residual_scale=bad))


def test_runs_of_leader_follower_v0_resume_with_their_reward():
    """A config written before the reward option (no ``reward`` key) was trained on
    leader_follower_v0's reward, ``input``; a run without it records today's."""
    assert tr._legacy_kwargs({"order": 2})["reward"] == "input"
    assert tr._legacy_kwargs({"reward": "tracking"})["reward"] == "tracking"
    assert tr.env_kwargs(tr.parse_args(["--residual-scale", "5"]))["reward"] == "log-tracking"


def test_a_continued_run_keeps_the_scale_its_network_was_trained_in(tmp_path, tiny_model):
    """--residual-scale auto with --init-from (or --resume) takes the source run's scale:
    the network's actions are in those units, whatever this run's own rule would give."""
    src = tr.read_config(tiny_model / "config.json", use="training")["env_kwargs"]
    args = tr.parse_args(["--init-from", str(tiny_model), "--out", str(tmp_path / "c"),
                          "--duration", "7.0"])
    tr.check_args(args)
    assert args.residual_scale == src["residual_scale"]
    mine = tr.parse_args(["--out", str(tmp_path / "d"), "--duration", "7.0", "--num-envs", "1",
                          "--family", "none"])
    tr.check_args(mine)
    assert mine.residual_scale != src["residual_scale"]  # the rule alone gives another
