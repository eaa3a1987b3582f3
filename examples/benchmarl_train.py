"""Train MAPPO, IPPO or MASAC from BenchMARL on a leader-follower task (CPU only).

    pip install -c constraints.txt -e ".[benchmarl]"
    python examples/benchmarl_train.py --smoke                       # ~1 minute check
    python examples/benchmarl_train.py --algorithm ippo --task train --frames 2000000 --out runs

The tasks are :class:`lfdo_env.integrations.benchmarl.LfdoTask` (paper, train, heldout,
ood_large, ood_fast) over the batched TorchRL env. Logs go to CSV files under ``--out``
(a new temporary folder when not given): no logger needs a network. ``--smoke`` runs a
few tiny iterations (short episodes, few envs) to check that everything fits together.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import tempfile
import time

ALGORITHMS = ("mappo", "ippo", "masac")
TASKS = ("paper", "train", "heldout", "ood_large", "ood_fast")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algorithm", choices=ALGORITHMS, default="mappo")
    p.add_argument("--task", choices=TASKS, default="train")
    p.add_argument("--smoke", action="store_true",
                   help="a few tiny iterations (2-s episodes, 8 envs): a quick end-to-end check")
    p.add_argument("--out", default=None, help="output folder (default: a new temporary one)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, default=3_000_000,
                   help="environment frames to collect (ignored with --smoke)")
    p.add_argument("--num-envs", type=int, default=None,
                   help="batched environments for collection "
                        "(default: BenchMARL's, 8 with --smoke)")
    p.add_argument("--duration", type=float, default=None,
                   help="episode length in seconds (default: the scenario's, 2.0 with --smoke)")
    args = p.parse_args(argv)
    if args.frames < 1:
        p.error(f"--frames: expected a positive integer, got {args.frames}")
    if args.num_envs is not None and args.num_envs < 1:
        p.error(f"--num-envs: expected a positive integer, got {args.num_envs}")
    if args.duration is not None and not args.duration > 0:
        p.error(f"--duration: expected a positive number, got {args.duration}")
    return args


def build_experiment(args):
    """The BenchMARL Experiment for ``args`` (nothing run yet)."""
    from benchmarl.algorithms import IppoConfig, MappoConfig, MasacConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    from lfdo_env.integrations.benchmarl import LfdoTask

    duration = args.duration if args.duration is not None else (2.0 if args.smoke else None)
    task = LfdoTask[args.task.upper()].get_task({"duration": duration})
    algorithm = {"mappo": MappoConfig, "ippo": IppoConfig, "masac": MasacConfig}[args.algorithm]
    algorithm_config = algorithm.get_from_yaml()
    model_config = MlpConfig.get_from_yaml()
    critic_config = MlpConfig.get_from_yaml()

    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.loggers = ["csv"]  # wandb etc. would need a network
    cfg.render = False
    cfg.create_json = True
    cfg.checkpoint_interval = 0
    cfg.checkpoint_at_end = True
    cfg.save_folder = os.path.abspath(args.out)
    if args.smoke:
        n_envs = args.num_envs or 8
        steps = 40  # collected per env and iteration (one 2-s episode at dt = 0.05)
        frames = n_envs * steps
        cfg.max_n_iters, cfg.max_n_frames = 3, None
        cfg.on_policy_n_envs_per_worker = cfg.off_policy_n_envs_per_worker = n_envs
        cfg.on_policy_collected_frames_per_batch = frames
        cfg.off_policy_collected_frames_per_batch = frames
        cfg.on_policy_minibatch_size = 64
        cfg.on_policy_n_minibatch_iters = 2
        cfg.off_policy_n_optimizer_steps = 8
        cfg.off_policy_train_batch_size = 64
        cfg.off_policy_memory_size = 10_000
        cfg.evaluation = True
        cfg.evaluation_interval = frames * 2
        cfg.evaluation_episodes = 2
        model_config.num_cells = critic_config.num_cells = [32, 32]
    else:
        cfg.max_n_frames, cfg.max_n_iters = args.frames, None
        if args.num_envs:
            cfg.on_policy_n_envs_per_worker = cfg.off_policy_n_envs_per_worker = args.num_envs
    return Experiment(task=task, algorithm_config=algorithm_config, model_config=model_config,
                      critic_model_config=critic_config, seed=args.seed, config=cfg)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.out is None:
        args.out = tempfile.mkdtemp(prefix="lfdo-benchmarl-")
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    experiment = build_experiment(args)
    experiment.run()
    wall = time.perf_counter() - t0
    print(f"{args.algorithm} on lfdo/{args.task}: {experiment.n_iters_performed} iterations, "
          f"{experiment.total_frames} frames in {wall:.1f} s; outputs in {args.out}")
    rewards = sorted(glob.glob(os.path.join(args.out, "**", "eval_reward_episode_reward_mean.csv"),
                               recursive=True))
    if rewards:
        with open(rewards[-1]) as fh:
            last = fh.read().strip().splitlines()[-1]
        print(f"last evaluation (step, mean episode reward): {last}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
