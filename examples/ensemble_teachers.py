"""Mean-action ensembles of shipped residual seeds, scored by lfdo-eval's episode code.

What ``lfdo-distill`` teaches with: the mean of several seeds' clipped actions. This
script measures such an ensemble directly (the README's "Averaging the robust seeds'
actions" figures), as the ratio of its mean RMS tracking error to the paper
controller's on the same held-out episodes, over all seeds and over seeds 5 and up.

    python examples/ensemble_teachers.py residual-ppo-robust 0,1,2,3,4
    python examples/ensemble_teachers.py residual-ppo 0 --scenarios paper heldout --n-seeds 5
"""

from __future__ import annotations

import argparse

import numpy as np

from lfdo_env.baselines import evaluate as ev
from lfdo_env.baselines.distill import Teacher
from lfdo_env.checkpoints import load_policy
from lfdo_env.envs.features import obs_dim


class Ensemble:
    """The mean of the members' clipped actions, as a policy lfdo-eval can roll."""

    def __init__(self, members):
        self.teacher = Teacher(members, "")
        self.env_options, self.obs_dim = members[0].env_options, members[0].obs_dim
        self.base = obs_dim(members[0].order, members[0].dim)

    def __call__(self, obs):
        return self.teacher.act(np.asarray(obs), self.base)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policy", help="a shipped name, e.g. residual-ppo-robust")
    p.add_argument("seeds", help="comma-separated training seeds to average, e.g. 0,1,2")
    p.add_argument("--scenarios", nargs="+", default=["noisy", "hard"])
    p.add_argument("--n-seeds", type=int, default=20, help="held-out seeds per family")
    p.add_argument("--order", type=int, default=2)
    a = p.parse_args()
    members = [load_policy(a.policy, a.order, int(s)) for s in a.seeds.split(",")]
    ev.add_policy("ensemble", a.order, Ensemble(members))
    for sc in a.scenarios:
        k = 1 if sc in ev.FIXED else a.n_seeds
        mine = np.array([r["rms_error"] for r in ev.run_group(
            [ev.Job("ensemble", sc, s, 0) for s in range(k)])])
        ref = np.array([r["rms_error"] for r in ev.run_group(
            [ev.Job("reference", sc, s) for s in range(k)])])
        late = f", seeds 5+ x{mine[5:].mean() / ref[5:].mean():.3f}" if k > 5 else ""
        print(f"{sc}: mean RMS {mine.mean():.3g} against {ref.mean():.3g}, "
              f"x{mine.mean() / ref.mean():.3f}{late}")


if __name__ == "__main__":
    main()
