"""A dev pilot of BenchMARL on the v1 task: one algorithm at BenchMARL's default
hyper-parameters, the residual on the paper's controller scaled by lfdo-train's rule
(``lfdo_env.envs.scale``) instead of v0's 20, trained on ``train`` and scored on the first
20 development episodes of ``heldout`` against the paper's controller alone, paired.

    pip install -c constraints.txt -e ".[benchmarl]"
    python examples/benchmarl_pilot.py mappo --seed 0 --frames 24000
    python docs/render_pilots.py        # the table in docs/pilots.md

The task's other settings: ``--residual-scale``, ``--obs-norm`` (the task's ``obs_norm``),
``--reward``, ``--w-vel``, ``--w-u``, ``--obs-integral`` (its env options; the rewards
reported are the ones the policy was trained on, for it and for the base alike). Each run
adds (or replaces) its row, keyed by its command, in ``docs/data/pilots/benchmarl.json``.
The episodes are ``split_seeds("dev", "heldout")`` (never a training seed, never the test
split).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchmarl_table as bt  # noqa: E402

from lfdo_env.checkpoints.zipio import atomic_write_text  # noqa: E402

DATA = bt.ROOT / "docs" / "data" / "pilots" / "benchmarl.json"
TRAIN, TARGET, EPISODES = "train", "heldout", 20


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("algorithm", choices=bt.CONTINUOUS)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, default=bt.FRAMES)
    p.add_argument("--residual-scale", type=float, default=None,
                   help="default: the task's, lfdo-train's rule on 8 train envs from seed 0")
    p.add_argument("--obs-norm", action="store_true",
                   help="the task's obs_norm: observations standardised by the base's statistics")
    p.add_argument("--reward", default=None, help="the task's reward (default: v1's)")
    p.add_argument("--w-vel", type=float, default=None, help="the reward's velocity weight")
    p.add_argument("--w-u", type=float, default=None, help="the reward's effort weight")
    p.add_argument("--obs-integral", action="store_true",
                   help="the task's obs_integral: the error-integral entry lfdo-train's recipe "
                        "observes (layout lfdo-obs/2)")
    p.add_argument("--out", default=str(bt.ROOT / "runs" / "benchmarl-pilot"))
    a = p.parse_args(argv)
    options = {k: v for k, v in (("residual_scale", a.residual_scale), ("reward", a.reward),
                                 ("w_vel", a.w_vel), ("w_u", a.w_u)) if v is not None}
    flags = "".join(f" --{k.replace('_', '-')} {v}" for k, v in options.items()) + \
        (" --obs-norm" if a.obs_norm else "") + (" --obs-integral" if a.obs_integral else "")
    if a.obs_integral:
        options["obs_integral"] = True

    import torch

    from lfdo_env.envs.scale import AUTO_SCALE_RULE

    torch.set_num_threads(bt.TORCH_THREADS)
    folder = Path(a.out) / (f"{a.algorithm}-s{a.seed}-f{a.frames}" + flags.replace(" ", "_"))
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    exp = bt.build_experiment(a.algorithm, TRAIN, a.seed, a.frames, folder,
                              options=options or None, obs_norm=a.obs_norm)
    scale = exp.task.residual_scale()  # the task's: lfdo-train's rule unless given
    exp.run()
    actor = bt.policy_of(exp)
    seeds = bt.eval_seeds(TARGET, EPISODES)
    objective = {k: v for k, v in options.items() if k != "residual_scale"}
    learned = bt.rollout(TARGET, seeds, policy=actor, residual_scale=scale, **objective)
    ref = bt.rollout(TARGET, seeds, **objective)  # rewards: what the policy was trained on
    ratio = np.asarray(learned["rms"]) / np.asarray(ref["rms"])
    row = {"algorithm": a.algorithm, "seed": a.seed, "frames": int(exp.total_frames),
           "residual_scale": scale, "rule": None if a.residual_scale else AUTO_SCALE_RULE,
           "reward": exp.task.config["options"].get("reward", "log-tracking"),
           "options": options, "obs_norm": bool(a.obs_norm),
           "trained_on": TRAIN, "evaluated_on": TARGET, "episodes": EPISODES,
           "mean_rms": float(np.mean(learned["rms"])),
           "reference_mean_rms": float(np.mean(ref["rms"])),
           "mean_reward": float(np.mean(learned["reward"])),
           "reference_mean_reward": float(np.mean(ref["reward"])),
           "geomean_ratio": float(np.exp(np.log(ratio).mean())),
           "diverged": int(sum(learned["diverged"])),
           "wall_s": round(time.perf_counter() - t0, 1),
           "command": f"python examples/benchmarl_pilot.py {a.algorithm} --seed {a.seed} "
                      f"--frames {a.frames}{flags}"}
    doc = json.loads(DATA.read_text()) if DATA.exists() else {"runs": []}
    doc["runs"] = [r for r in doc["runs"] if r["command"] != row["command"]] + [row]
    DATA.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(DATA, json.dumps(doc, indent=1) + "\n")
    print(json.dumps({k: row[k] for k in ("algorithm", "frames", "mean_rms",
                                          "reference_mean_rms", "mean_reward",
                                          "reference_mean_reward", "geomean_ratio")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
