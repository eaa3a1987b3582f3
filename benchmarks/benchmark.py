"""Speed benchmarks of lfdo_env. Prints measured figures and their ratio to the targets
(and to reference implementations measured in the same run). Not a test: these machines
are shared and noisy, so read ratios, not absolute numbers.

    python benchmarks/benchmark.py            # everything
    python benchmarks/benchmark.py core       # only the core (also: env, ppo, torchrl)
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def _best(fn, repeat=3):
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench_core(num_envs: int = 1024) -> None:
    import lfdo_env as L
    from lfdo_env.core.system import Batch, instantiate

    L.simulate("paper", duration=1.0)  # compile
    wall = _best(lambda: L.simulate("paper"))
    print(f"[core] one env, paper scenario 100 s (2000 control steps): {wall * 1e3:.1f} ms "
          f"(target <= 100 ms: {0.1 / wall:.1f}x headroom)")
    sc = L.get_scenario("paper")
    batch = Batch([instantiate(sc)] * num_envs)
    batch.step()
    n_steps = sc.n_steps

    def roll():
        for e in range(num_envs):
            batch.reset_state(e)
        for _ in range(n_steps):
            batch.step()

    wall = _best(roll, repeat=2)
    rate = num_envs * sc.n * n_steps / wall
    print(f"[core] batch of {num_envs} envs x 5 followers, whole 100 s episodes: "
          f"{rate / 1e6:.2f} M follower-steps/s (target >= 5 M: ratio {rate / 5e6:.2f})")


def _steps_per_second(env, n: int) -> float:
    """ParallelEnv.step rate with fixed zero actions, resets included."""
    env.reset(seed=0)
    acts = {a: np.zeros(env.action_space(a).shape, env.action_space(a).dtype) for a in env.agents}
    t = time.perf_counter()
    for _ in range(n):
        if not env.agents:
            env.reset()
        env.step(acts)
    return n / (time.perf_counter() - t)


def bench_env() -> None:
    from lfdo_env import make_env

    ours = make_env("paper")
    _steps_per_second(ours, 100)
    rate = max(_steps_per_second(ours, 20000) for _ in range(2))
    line = (f"[env] paper ParallelEnv.step: {rate / 1e3:.1f} k steps/s "
            f"(target >= 20 k: ratio {rate / 2e4:.2f})")
    try:
        from mpe2 import simple_spread_v3
    except ImportError:
        print(line + "; mpe2 not installed, no side-by-side")
        return
    mpe = simple_spread_v3.parallel_env(N=5, max_cycles=25, continuous_actions=True)
    _steps_per_second(mpe, 100)
    ref = max(_steps_per_second(mpe, 3000) for _ in range(2))
    print(line + f"; MPE2 simple_spread (5 agents) {ref / 1e3:.2f} k steps/s; "
          f"ratio lfdo / MPE2 = {rate / ref:.1f}")


def bench_ppo(num_envs: int = 16, timesteps: int = 200_000) -> None:
    """PPO ``learn`` throughput: our VecEnv vs SuperSuit over the ParallelEnv, same PPO."""
    import torch
    from stable_baselines3 import PPO

    from lfdo_env import make_env, make_vec_env

    torch.set_num_threads(1)
    torch.manual_seed(0)
    kw = dict(family="train")
    n = 5
    # no PPO seed: SuperSuit's ConcatVecEnv has no seed() for SB3 to call
    hp = dict(n_steps=256, batch_size=4096, n_epochs=5, device="cpu", verbose=0)

    def rate(venv) -> float:
        model = PPO("MlpPolicy", venv, **hp)
        model.learn(num_envs * n * 256)  # warm-up rollout
        t = time.perf_counter()
        model.learn(timesteps, reset_num_timesteps=False)
        return timesteps / (time.perf_counter() - t)

    ours = rate(make_vec_env("paper", num_envs=num_envs, seed=0, **kw))
    line = f"[ppo] PPO learn on make_vec_env ({num_envs} envs x 5 followers): {ours / 1e3:.1f} k steps/s"
    try:
        import supersuit as ss
    except ImportError:
        print(line + "; supersuit not installed, no side-by-side")
        return
    vec = ss.pettingzoo_env_to_vec_env_v1(make_env("paper", **kw))
    theirs = rate(ss.concat_vec_envs_v1(vec, num_envs, num_cpus=0, base_class="stable_baselines3"))
    print(line + f"; SuperSuit pettingzoo_env_to_vec_env_v1 + concat_vec_envs_v1 over the "
          f"ParallelEnv: {theirs / 1e3:.1f} k steps/s; ratio {ours / theirs:.2f}")


def _rollout_rate(env, steps: int) -> float:
    """Agent-steps/s of ``env.rollout(steps)`` with random actions and TorchRL's own
    partial resets of finished envs (``break_when_any_done=False``), after a short
    warm-up; the initial reset is not timed."""
    env.rollout(3, break_when_any_done=False)
    group = next(iter(env.group_map))
    agents = env.full_action_spec[group, "action"].shape[1]
    td = env.reset()
    t = time.perf_counter()
    env.rollout(steps, break_when_any_done=False, auto_reset=False, tensordict=td)
    return env.batch_size[0] * agents * steps / (time.perf_counter() - t)


def bench_torchrl(num_envs: int = 1024, steps: int = 200, vmas_steps: int = 60) -> None:
    """make_torchrl_env vs VMAS (navigation, 5 agents) through TorchRL, CPU, random actions,
    1024 envs each, both measured with env.rollout in this process, alternately, best of
    two each (target ratio >= 10)."""
    import torch

    from lfdo_env import make_torchrl_env

    torch.manual_seed(0)
    ours = make_torchrl_env("paper", num_envs=num_envs, family="train", seed=0)
    try:
        from torchrl.envs.libs.vmas import VmasEnv
        import vmas  # noqa: F401
    except ImportError:
        ref_env = None
    else:  # episodes of vmas_steps / 2: its resets are in the timed window
        ref_env = VmasEnv("navigation", num_envs=num_envs, n_agents=5, continuous_actions=True,
                          max_steps=vmas_steps // 2, device="cpu", seed=0)
    stepping, ref = 0.0, 0.0
    for _ in range(2):
        stepping = max(stepping, _rollout_rate(ours, steps))
        if ref_env is not None:
            ref = max(ref, _rollout_rate(ref_env, vmas_steps))
    # Episodes of the train family last 2000 steps (100 s); a reset draws a new scenario
    # per env (Python, ~ms each): time one reset of all envs and spread it over an episode.
    t = time.perf_counter()
    ours.reset()
    reset = time.perf_counter() - t
    per_step = num_envs * ours.n_agents / stepping
    episode = int(ours.core.n_steps[0])
    rate = num_envs * ours.n_agents / (per_step + reset / episode)
    line = (f"[torchrl] make_torchrl_env ({num_envs} envs x {ours.n_agents} followers, family "
            f"train): {stepping / 1e6:.2f} M agent-steps/s stepping, {rate / 1e6:.2f} M with the "
            f"resets ({reset:.2f} s for all {num_envs} envs, every {episode} steps)")
    if ref_env is None:
        print(line + "; vmas not installed, no side-by-side")
        return
    print(line + f"; VMAS navigation (VmasEnv, {num_envs} envs x 5 agents, resets every "
          f"{vmas_steps // 2} steps): {ref / 1e6:.3f} M agent-steps/s; ratio lfdo / VMAS = "
          f"{rate / ref:.1f} (with resets; {stepping / ref:.1f} stepping; target >= 10; load "
          f"average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("parts", nargs="*", default=["core", "env", "ppo", "torchrl"])
    args = parser.parse_args()
    if "core" in args.parts:
        bench_core()
    if "env" in args.parts:
        bench_env()
    if "ppo" in args.parts:
        bench_ppo()
    if "torchrl" in args.parts:
        bench_torchrl()


if __name__ == "__main__":
    main()
