"""Speed benchmarks of lfdo_env. Prints measured figures and their ratio to the targets
(and to reference implementations measured in the same run). Not a test: these machines
are shared and noisy, so read ratios, not absolute numbers.

    python benchmarks/benchmark.py            # everything
    python benchmarks/benchmark.py core       # only the core
"""

from __future__ import annotations

import argparse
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("parts", nargs="*", default=["core", "env", "ppo"])
    args = parser.parse_args()
    if "core" in args.parts:
        bench_core()


if __name__ == "__main__":
    main()
