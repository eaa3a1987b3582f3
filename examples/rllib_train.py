"""Train one shared PPO policy for every follower with Ray RLlib (new API stack).

The env is lfdo_env's PettingZoo ``ParallelEnv`` behind RLlib's ``ParallelPettingZooEnv``;
all followers map to the policy ``"shared"`` (parameter sharing, as in lfdo-train). The
residual mode is the default: the policy learns a correction on top of the paper's
controller, with the same ``residual_scale`` as the shipped models.

    pip install -c constraints.txt -e ".[rllib]"
    python examples/rllib_train.py --smoke          # 2 tiny iterations, about a minute
    python examples/rllib_train.py --iterations 50 --family train --out runs/rllib

Ray starts in-process (local mode, no cluster needed); ``--address`` attaches to one.

Reproducible: runs with the same ``--seed`` give the same returns. RLlib seeds the env's
first reset, numpy, random and torch from ``.debugging(seed=...)``, but the order in which
it batches the followers follows Python's string hashes, which are randomised per process
(PYTHONHASHSEED): with the same torch noise, followers got other draws in every run. So
the script re-executes itself with ``PYTHONHASHSEED=0`` when that is not set, and passes
it to Ray's workers (``runtime_env``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="paper", help="base scenario (default paper)")
    p.add_argument("--family", default="train", help="scenario family drawn at each reset, "
                   "or 'none' (default train)")
    p.add_argument("--iterations", type=int, default=20, help="training iterations")
    p.add_argument("--duration", type=float, default=100.0, help="episode length in seconds")
    p.add_argument("--env-runners", type=int, default=0,
                   help="RLlib env runners (0: sample in the driver process)")
    p.add_argument("--batch", type=int, default=4000, help="train batch size (agent steps)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--address", default=None, help="attach to a running Ray cluster")
    p.add_argument("--out", default=None, help="write a checkpoint and metrics.json here")
    p.add_argument("--smoke", action="store_true",
                   help="2 iterations on 2-s episodes with small batches (a quick check)")
    args = p.parse_args(argv)
    if args.iterations < 1 or args.batch < 1 or args.env_runners < 0:
        p.error("iterations and batch must be positive, env-runners non-negative")
    if args.smoke:
        args.iterations, args.duration, args.batch = 2, 2.0, 400
    return args


def build_config(args):
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.tune.registry import register_env

    from lfdo_env import make_env
    from lfdo_env.envs.parallel import DEFAULT_RESIDUAL_SCALE

    def creator(cfg):
        kw = dict(cfg)
        if kw.get("family") in (None, "none"):
            kw.pop("family", None)
        return ParallelPettingZooEnv(make_env(**kw))

    register_env("lfdo_leader_follower", creator)
    env_config = dict(scenario=args.scenario, family=args.family, duration=args.duration,
                      residual_scale=DEFAULT_RESIDUAL_SCALE)
    return (
        PPOConfig()
        .environment("lfdo_leader_follower", env_config=env_config)
        .env_runners(num_env_runners=args.env_runners, num_envs_per_env_runner=1,
                     rollout_fragment_length="auto")
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, *a, **k: "shared")
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={"shared": RLModuleSpec(
            model_config=DefaultModelConfig(fcnet_hiddens=[64, 64]))}))
        .training(train_batch_size_per_learner=args.batch, minibatch_size=min(args.batch, 1000),
                  num_epochs=2 if args.smoke else 5, gamma=0.98, lr=3e-4)
        .debugging(seed=args.seed)
    )


def main(argv=None) -> dict:
    args = parse_args(argv)
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    import ray

    ray.init(address=args.address, include_dashboard=False, log_to_driver=False,
             ignore_reinit_error=True,
             runtime_env={"env_vars": {"PYTHONHASHSEED": os.environ.get("PYTHONHASHSEED", "0")}},
             **({} if args.address else {"num_cpus": os.cpu_count()}))
    try:
        algo = build_config(args).build_algo()
        history = []
        t0 = time.perf_counter()
        for it in range(args.iterations):
            res = algo.train()
            runners = res.get("env_runners", {})
            ret = runners.get("episode_return_mean", float("nan"))
            steps = res.get("num_env_steps_sampled_lifetime",
                            runners.get("num_env_steps_sampled_lifetime", 0))
            history.append({"iteration": it + 1, "episode_return_mean": ret,
                            "env_steps": steps, "wall_s": time.perf_counter() - t0})
            print(f"iteration {it + 1}/{args.iterations}: mean episode return {ret:.4g} "
                  f"(team, all followers), {steps} env steps, "
                  f"{time.perf_counter() - t0:.0f} s", flush=True)
        if args.out:
            out = Path(args.out)
            out.mkdir(parents=True, exist_ok=True)
            algo.save_to_path(str((out / "checkpoint").resolve()))
            (out / "metrics.json").write_text(json.dumps(history, indent=2))
            print(f"wrote {out / 'checkpoint'} and {out / 'metrics.json'}")
        algo.stop()
    finally:
        ray.shutdown()
    return {"history": history}


def fix_hash_seed() -> None:
    """Re-execute this script with ``PYTHONHASHSEED=0`` unless the hash seed is fixed."""
    if os.environ.get("PYTHONHASHSEED", "random") == "random":
        os.environ["PYTHONHASHSEED"] = "0"
        os.execv(sys.executable, [sys.executable, *sys.argv])


if __name__ == "__main__":
    fix_hash_seed()
    main(sys.argv[1:])
