"""The TorchRL env (make_torchrl_env) against TorchRL's contract and the PettingZoo env."""

import numpy as np
import pytest

torchrl = pytest.importorskip("torchrl", reason="needs TorchRL (the torchrl extra)")
pytestmark = pytest.mark.integration

import torch  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import lfdo_env as L  # noqa: E402
from lfdo_env import ConfigError, make_env  # noqa: E402
from lfdo_env.envs.torchrl_env import LeaderFollowerTorchRLEnv  # noqa: E402

N = 5  # followers of the paper scenario and of the families used here


def _single(seed, **kw):
    env = make_env("paper", **kw)
    obs, _ = env.reset(seed=seed)
    return env, np.stack([obs[a] for a in env.possible_agents])


@pytest.mark.parametrize("kw", [dict(), dict(family="train"), dict(control="direct", order=1),
                                dict(dim=2, family="heldout"),
                                dict(family="hard", obs_specs=True)])
def test_check_env_specs(kw):
    env = L.make_torchrl_env("paper", num_envs=3, duration=0.2, seed=0, **kw)
    check_env_specs(env)


def test_shapes_dtypes_and_group_map():
    E = 4
    env = L.make_torchrl_env("paper", num_envs=E, duration=1.0, dim=2, seed=0)
    proto = make_env("paper", dim=2)
    od, D = proto.observation_space("follower_1").shape[0], 2
    assert env.batch_size == torch.Size([E])
    assert env.group_map == {"followers": [f"follower_{i + 1}" for i in range(N)]}
    td = env.reset()
    assert td["followers"].batch_size == torch.Size([E, N])
    assert td["followers", "observation"].shape == (E, N, od)
    assert td["followers", "observation"].dtype == torch.float32
    assert td["state"].shape == (E, proto.state_space.shape[0])
    td = env.rand_step(td)
    nxt = td["next"]
    assert td["followers", "action"].shape == (E, N, D)
    assert nxt["followers", "reward"].shape == (E, N, 1)
    for k in ("done", "terminated", "truncated"):
        assert nxt[k].shape == (E, 1) and nxt[k].dtype == torch.bool
        assert nxt["followers", k].shape == (E, N, 1)
    for k in ("reward_pos", "reward_vel", "reward_u"):
        assert nxt["followers", "info", k].shape == (E, N, 1)
    # the three terms add up to the reward
    terms = sum(nxt["followers", "info", k] for k in ("reward_pos", "reward_vel", "reward_u"))
    torch.testing.assert_close(terms, nxt["followers", "reward"])
    spec = env.full_action_spec["followers", "action"]
    assert (spec.space.high == 1.0).all() and (spec.space.low == -1.0).all()


def test_matches_pettingzoo_env_for_same_seed_and_actions():
    E, seed, kw = 3, 11, dict(family="train", duration=1.0)
    env = L.make_torchrl_env("paper", num_envs=E, seed=seed, **kw)
    td = env.reset()
    singles = [_single(seed + e * N, **kw) for e in range(E)]
    for e, (single, o) in enumerate(singles):
        np.testing.assert_array_equal(td["followers", "observation"][e].numpy(), o)
        np.testing.assert_array_equal(td["state"][e].numpy(), single.state())
    rng = np.random.default_rng(0)
    for _ in range(6):
        act = rng.uniform(-1.5, 1.5, size=(E, N, 1)).astype(np.float32)  # some clipped
        td["followers", "action"] = torch.from_numpy(act)
        td = env.step(td)
        nxt = td["next"]
        for e, (single, _) in enumerate(singles):
            o, r, term, trunc, info = single.step(dict(zip(single.possible_agents, act[e],
                                                           strict=False)))
            np.testing.assert_array_equal(nxt["followers", "observation"][e].numpy(),
                                          np.stack(list(o.values())))
            np.testing.assert_array_equal(nxt["followers", "reward"][e, :, 0].numpy(),
                                          np.float32(list(r.values())))
            np.testing.assert_array_equal(
                nxt["followers", "info", "reward_pos"][e, :, 0].numpy(),
                np.float32([info[a]["reward_pos"] for a in single.possible_agents]))
            np.testing.assert_array_equal(nxt["state"][e].numpy(), single.state())
            assert bool(nxt["terminated"][e]) == any(term.values())
            assert bool(nxt["truncated"][e]) == any(trunc.values())
        td = nxt.clone()


def test_rollout_auto_resets_across_the_episode_boundary():
    # duration 0.2 s = 4 control steps: episodes end at steps 3 and 7 of a 10-step rollout
    seed, kw = 3, dict(family="train", duration=0.2)
    env = L.make_torchrl_env("paper", num_envs=2, seed=seed, **kw)
    torch.manual_seed(0)
    td = env.rollout(10, break_when_any_done=False)
    done = td["next", "done"][..., 0]
    expect = torch.zeros(10, dtype=torch.bool)
    expect[[3, 7]] = True
    assert (done == expect).all()
    assert td["next", "truncated"][..., 0].equal(done) and not td["next", "terminated"].any()
    assert td["next", "followers", "done"][..., 0].equal(done[..., None].expand(2, 10, N))
    # step 4 starts the second episode: the PettingZoo env's second reset (same RNG stream)
    for e in range(2):
        single, first = _single(seed + e * N, **kw)
        np.testing.assert_array_equal(td["followers", "observation"][e, 0].numpy(), first)
        for k in range(4):
            single.step(dict(zip(single.possible_agents, td["followers", "action"][e, k].numpy(),
                                 strict=False)))
        obs, _ = single.reset()
        np.testing.assert_array_equal(td["followers", "observation"][e, 4].numpy(),
                                      np.stack(list(obs.values())))
        # the terminal observation is the one before the reset, time fraction 1
        assert torch.allclose(td["next", "followers", "observation"][e, 3, :, -1],
                              torch.ones(N))
        assert (td["followers", "observation"][e, 4, :, -1] == 0).all()


def test_partial_reset_only_touches_the_masked_envs():
    env = L.make_torchrl_env("paper", num_envs=3, family="train", duration=1.0, seed=0)
    td = env.reset()
    for _ in range(3):
        td = env.rand_step(td)["next"].clone()
    before = env.core.batch.step_idx.copy()
    mask = torch.tensor([[False], [True], [False]])
    current = td["followers", "observation"].clone()
    out = env.reset(td.set("_reset", mask))
    assert env.core.batch.step_idx.tolist() == [before[0], 0, before[2]]
    assert (out["followers", "observation"][1, :, -1] == 0).all()  # time fraction 0
    assert out["followers", "observation"][[0, 2]].equal(current[[0, 2]])


def test_divergence_terminates():
    env = L.make_torchrl_env("paper", num_envs=2, duration=5.0, divergence_bound=5.0, seed=0)

    def push(td):  # the largest residual on every follower: the loop leaves the bound
        return td.set(("followers", "action"), torch.ones(2, N, 1))

    td = env.rollout(100, policy=push, break_when_any_done=True)
    last = td["next"][:, -1]
    assert last["terminated"].any() and not last["truncated"].any()
    assert last["done"].equal(last["terminated"])
    assert torch.isfinite(td["next", "followers", "observation"]).all()
    assert torch.isfinite(td["next", "followers", "reward"]).all()
    assert torch.isfinite(td["next", "state"]).all()


def test_seeding_reproduces_episodes():
    def roll(seed):
        env = L.make_torchrl_env("paper", num_envs=2, family="train", duration=0.3)
        env.set_seed(seed)
        torch.manual_seed(1)  # the random actions
        return env.rollout(12, break_when_any_done=False)

    a, b, c = roll(4), roll(4), roll(5)
    assert (a == b).all()
    assert not a["followers", "observation"].equal(c["followers", "observation"])
    # the constructor's seed is set_seed's
    env = L.make_torchrl_env("paper", num_envs=2, family="train", duration=0.3, seed=4)
    torch.manual_seed(1)
    assert (env.rollout(12, break_when_any_done=False) == a).all()


def test_family_draws_a_scenario_per_env_and_reset():
    env = L.make_torchrl_env("paper", num_envs=4, family="train", duration=0.2, seed=0)
    env.reset()
    first = [sc for sc in env.scenarios]
    assert all(sc.name == "paper/train" for sc in first)
    x0 = [tuple(np.ravel(sc.x_init)) for sc in first]
    assert len(set(x0)) == 4  # every env draws its own
    env.rollout(5, break_when_any_done=False)  # one auto-reset at step 4
    assert all(a is not b for a, b in zip(first, env.scenarios, strict=False))
    fixed = L.make_torchrl_env("paper", num_envs=2, duration=0.2, seed=0)
    fixed.reset()
    assert all(sc.name == "paper" for sc in fixed.scenarios)


def test_bad_arguments_are_named():
    with pytest.raises(ConfigError, match="num_envs"):
        L.make_torchrl_env("paper", num_envs=0)
    with pytest.raises(ConfigError, match="num_envs"):
        L.make_torchrl_env("paper", num_envs=2.5)
    with pytest.raises(ConfigError, match="nope"):
        L.make_torchrl_env("paper", num_envs=2, nope=1)
    with pytest.raises(ConfigError, match="family"):
        L.make_torchrl_env("paper", num_envs=2, family="nope")
    with pytest.raises(ConfigError, match="control"):
        L.make_torchrl_env("paper", num_envs=2, control="nope")
    with pytest.raises(ConfigError, match="device"):
        L.make_torchrl_env("paper", num_envs=2, device="nope")
    env = L.make_torchrl_env("paper", num_envs=2, duration=1.0, seed=0)
    td = env.reset()
    td["followers", "action"] = torch.zeros(2, N, 2)
    with pytest.raises(ConfigError, match="action"):
        env.step(td)
    td["followers", "action"] = torch.full((2, N, 1), float("nan"))
    with pytest.raises(ConfigError, match="action"):
        env.step(td)


def test_lazy_export_and_reference_action():
    assert L.make_torchrl_env is L.envs.torchrl_env.make_torchrl_env
    assert L.LeaderFollowerTorchRLEnv is LeaderFollowerTorchRLEnv
    env = L.make_torchrl_env("paper", num_envs=2, control="direct", duration=1.0, seed=0)
    td = env.reset()
    td["followers", "action"] = env.reference_action()
    assert env.step(td)["next", "followers", "reward"].shape == (2, N, 1)


def test_torchrl_pettingzoo_wrapper_passes_check_env_specs():
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    env = PettingZooWrapper(env=make_env("paper", duration=0.2), use_mask=False)
    check_env_specs(env)


def test_torchrl_gym_env_passes_check_env_specs():
    from torchrl.envs.libs.gym import GymEnv

    env = GymEnv("lfdo_env/LeaderFollower-v0", duration=0.2)
    check_env_specs(env)


def test_same_episodes_as_the_sb3_vec_env():
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    E, seed, kw = 2, 7, dict(family="train", duration=0.2)
    venv = L.make_vec_env("paper", num_envs=E, seed=seed, **kw)
    env = L.make_torchrl_env("paper", num_envs=E, seed=seed, **kw)
    obs, td = venv.reset(), env.reset()
    rng = np.random.default_rng(2)
    for _k in range(6):  # across the auto-reset after step 4
        np.testing.assert_array_equal(obs, td["followers", "observation"].reshape(E * N, -1))
        act = rng.uniform(-1, 1, size=(E, N, 1)).astype(np.float32)
        obs, rew, done, _ = venv.step(act.reshape(E * N, 1))
        td["followers", "action"] = torch.from_numpy(act)
        td, nxt = env.step_and_maybe_reset(td)
        np.testing.assert_array_equal(rew, td["next", "followers", "reward"].reshape(-1))
        np.testing.assert_array_equal(done, td["next", "followers", "done"].reshape(-1))
        td = nxt


def test_missing_torchrl_gives_an_import_error_naming_the_extra(monkeypatch):
    import sys

    for name in [m for m in sys.modules if m == "torchrl" or m.startswith("torchrl.")]:
        monkeypatch.setitem(sys.modules, name, None)  # as if not installed
    monkeypatch.delitem(sys.modules, "lfdo_env.envs.torchrl_env", raising=False)
    monkeypatch.delattr(L.envs, "torchrl_env", raising=False)
    with pytest.raises(ImportError, match=r"lfdo_env\[torchrl\]"):
        _ = L.make_torchrl_env


def test_successive_outputs_do_not_alias():
    # every step packs into fresh memory: rollout keeps each step's tensors until it stacks
    # them, so a reused buffer would turn every entry into the last step's
    env = L.make_torchrl_env("paper", num_envs=2, duration=1.0, seed=0)
    td = env.reset()
    keys = [("followers", "observation"), ("followers", "reward"), "state", "done",
            ("followers", "done"), ("followers", "info", "reward_pos")]
    outs = []
    for _ in range(3):
        td = env.rand_step(td)
        outs.append(td["next"])
        td = td["next"].clone()
    first = {k: outs[0][k].clone() for k in keys}
    ptrs = [{k: o[k].untyped_storage().data_ptr() for k in keys} for o in outs]
    for k in keys:
        assert len({p[k] for p in ptrs}) == 3, k
        outs[1][k].zero_()  # a caller mutating one step's output leaves the others alone
        assert outs[0][k].equal(first[k]), k
    obs = env.rollout(5, break_when_any_done=False)["next", "followers", "observation"]
    assert all(not obs[:, i].equal(obs[:, i + 1]) for i in range(4))  # time moves on


@pytest.mark.parametrize("kw", [
    dict(obs_scale=1e20, divergence_bound=1e4, x_init=np.full(6, 1e12)),  # diverged at reset
    dict(control="direct", u_max=1e38, divergence_bound=1e15, obs_scale=1e15),
])
def test_huge_values_give_the_clipped_finite_state_of_make_env(kw):
    env = L.make_torchrl_env("paper", num_envs=2, duration=0.5, seed=0, **kw)
    single, _ = _single(0, duration=0.5, **kw)
    td = env.reset()
    for _ in range(4):
        np.testing.assert_array_equal(td["state"][0].numpy(), single.state())
        assert torch.isfinite(td["state"]).all()
        if not single.agents:
            break
        act = np.full((2, N, 1), 1e38 if kw.get("u_max") else 0.0, np.float32)
        td["followers", "action"] = torch.from_numpy(act)
        td = env.step(td)["next"]
        single.step(dict(zip(single.possible_agents, act[0], strict=False)))


# -- rendering ----------------------------------------------------------------------------
@pytest.mark.parametrize("kw", [dict(dim=2, family="train"), dict()])
def test_render_draws_env_0_as_the_parallel_env_draws_it(kw):
    pytest.importorskip("matplotlib", reason="the frames' text uses matplotlib's font")
    E = 3
    env = L.make_torchrl_env("paper", num_envs=E, duration=1.0, seed=7, **kw)
    single = make_env("paper", render_mode="rgb_array", duration=1.0, **kw)
    single.reset(seed=7)  # environment 0 of the batch: seed 7 + 0 * N
    td = env.reset()
    rng = np.random.default_rng(0)
    for _ in range(6):
        act = rng.uniform(-1, 1, (E, N, env.dim)).astype(np.float32)
        td["followers", "action"] = torch.from_numpy(act)
        td = env.step(td)["next"]
        single.step(dict(zip(single.possible_agents, act[0], strict=False)))
    img = env.render()
    assert img.shape == (320, 480, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(img, single.render())
    assert env.render(mode="rgb_array").shape == img.shape  # BenchMARL's call


def test_render_env_index_and_bad_arguments():
    env = L.make_torchrl_env("paper", num_envs=3, duration=1.0, dim=2, family="train", seed=0)
    env.rollout(5, break_when_any_done=False)
    a = env.render()
    b = env.render(env_index=2)  # another env: its own scenario, its trail starts here
    assert env.render_env == 2 and not np.array_equal(a, b)
    env.render_env = 1
    assert env.render().shape == a.shape
    for bad in (dict(env_index=3), dict(env_index=-1), dict(env_index=True)):
        with pytest.raises(ConfigError, match="^env_index"):
            env.render(**bad)
    with pytest.raises(ConfigError, match="^render_env"):
        env.render_env = 3
    with pytest.raises(ConfigError, match="^mode"):
        env.render(mode="human")


def test_video_through_torchrls_recorder(tmp_path):
    """PixelRenderTransform calls render() at every reset and step; VideoRecorder writes the
    frames through a CSVLogger as a .pt tensor (no ffmpeg needed)."""
    from torchrl.envs import Compose, TransformedEnv
    from torchrl.record import PixelRenderTransform, VideoRecorder
    from torchrl.record.loggers.csv import CSVLogger

    logger = CSVLogger("video", log_dir=str(tmp_path), video_format="pt")
    base = L.make_torchrl_env("paper", num_envs=2, dim=2, family="train", duration=1.0, seed=0)
    # skip=1: every frame (TorchRL 0.11 keeps every other one by default)
    rec = VideoRecorder(logger, tag="lfdo", skip=1)
    env = TransformedEnv(base, Compose(PixelRenderTransform(), rec))
    steps = 8
    env.rollout(steps, break_when_any_done=False)
    env.transform[-1].dump()
    files = list(tmp_path.rglob("lfdo_*.pt"))
    assert len(files) == 1
    video = torch.load(files[0])
    assert video.dtype == torch.uint8
    assert video.shape == (1, steps + 1, 3, 320, 480)  # the reset's frame and one a step
    frames = video[0]
    assert all(not frames[i].equal(frames[i + 1]) for i in range(steps))  # agents move


# -- devices and buffers ------------------------------------------------------------------
@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the CPU-only build's message")
def test_cuda_without_cuda_is_a_config_error_naming_device():
    with pytest.raises(ConfigError, match="^device: 'cuda' needs CUDA.*runs on the CPU"):
        L.make_torchrl_env("paper", num_envs=2, device="cuda")
    with pytest.raises(ConfigError, match="^device"):
        L.make_torchrl_env("paper", num_envs=2, device="cuda:1")


def _devices():
    devs = ["cpu"]
    if torch.cuda.is_available():
        devs.append("cuda")
    return devs


@pytest.mark.parametrize("device", _devices())
def test_collector_keeps_every_frame_as_stepped(device):
    """A collector stores each step's outputs; none may alias a later step's buffer (fresh
    CPU buffers; on CUDA pinned staging buffers reused in turn, copied to new tensors)."""
    import torchrl.collectors as tc

    # SyncDataCollector until TorchRL 0.14, Collector from 0.15
    SyncDataCollector = getattr(tc, "SyncDataCollector", None) or tc.Collector

    E, T = 2, 12
    make = dict(num_envs=E, duration=0.3, family="train", seed=3)  # 6-step episodes
    env = L.make_torchrl_env("paper", device=device, **make)
    zero = lambda td: td.set(("followers", "action"), torch.zeros(E, N, 1, device=device))  # noqa: E731
    col = SyncDataCollector(env, zero, frames_per_batch=E * T, total_frames=E * T,
                            device=device)
    batch = next(iter(col))
    col.shutdown()
    # the same episodes stepped by hand, each output cloned at once
    ref = L.make_torchrl_env("paper", **make)
    td = ref.reset()
    obs, rew = [], []
    for _ in range(T):
        td["followers", "action"] = torch.zeros(E, N, 1)
        out = ref.step(td)
        obs.append(out["next", "followers", "observation"].clone())
        rew.append(out["next", "followers", "reward"].clone())
        td = out["next"].clone()
        if td["done"].any():
            td = ref.reset(td.set("_reset", td["done"].clone()))
    got = batch["next", "followers", "observation"].cpu()
    torch.testing.assert_close(got, torch.stack(obs, 1), rtol=0, atol=0)
    torch.testing.assert_close(batch["next", "followers", "reward"].cpu(), torch.stack(rew, 1),
                               rtol=0, atol=0)


# -- a shared policy on another team size (examples/torchrl_team_size.py) -----------------
def test_a_5_follower_shared_policy_acts_on_10_followers_with_the_same_parameters():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "torchrl_team_size.py"
    spec = importlib.util.spec_from_file_location("torchrl_team_size", path)
    ex = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ex)
    torch.manual_seed(0)
    small = L.make_torchrl_env("paper", num_envs=2, family="train", duration=0.5, seed=0)
    large = L.make_torchrl_env("paper", num_envs=2, family="ood-large", duration=0.5, seed=0)
    od = small.observation_spec[ex.OBS].shape[-1]
    assert large.n_agents == 2 * small.n_agents == 10
    assert large.observation_spec[ex.OBS].shape[-1] == od
    net5 = ex.shared_mlp(od, 1, 5)
    with pytest.raises(ValueError):  # MultiAgentMLP checks the agent dimension
        net5(torch.zeros(10, od))
    net10 = ex.for_team(net5, 10)
    for a, b in zip(net5.parameters(), net10.parameters(), strict=True):
        assert a.data_ptr() != b.data_ptr() and torch.equal(a, b)  # copied, equal
    with torch.no_grad():
        r5 = small.rollout(5, ex.policy(net5), break_when_any_done=False)
        r10 = large.rollout(5, ex.policy(net10), break_when_any_done=False)
        assert r5[ex.ACT].shape == (2, 5, 5, 1) and r10[ex.ACT].shape == (2, 5, 10, 1)
        # per follower, the same function of its own observation on both teams
        obs = r10[ex.OBS]
        torch.testing.assert_close(r10[ex.ACT][..., :5, :], net5(obs[..., :5, :]))
        torch.testing.assert_close(r10[ex.ACT], net10(obs))
    assert set(ex.main()) == {"mlp5", "mlp10", "plain5", "plain10"}
