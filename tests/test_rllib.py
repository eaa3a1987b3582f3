"""RLlib (new API stack): our ParallelEnv behind ParallelPettingZooEnv, and the example's
smoke training. Runs in the ``rllib`` extra's own environment (see .ci/run)."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray.rllib", reason="needs RLlib (the rllib extra; CI: its own venv)")
pytestmark = pytest.mark.integration

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "rllib_train.py"


def test_parallel_pettingzoo_env_wraps_the_env():
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from lfdo_env import make_env

    env = ParallelPettingZooEnv(make_env("paper", family="train", duration=1.0))
    obs, infos = env.reset(seed=3)
    assert sorted(obs) == [f"follower_{i}" for i in range(1, 6)]
    acts = {a: env.action_space[a].sample() for a in obs}
    obs, rew, term, trunc, infos = env.step(acts)
    assert set(rew) == set(acts) and all(np.isfinite(r) for r in rew.values())
    assert term["__all__"] is False and trunc["__all__"] is False


@pytest.mark.slow
def test_rllib_example_smoke_training(tmp_path):
    import subprocess

    res = subprocess.run([sys.executable, str(EXAMPLE), "--smoke", "--out", str(tmp_path / "o")],
                         cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    hist = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert [h["iteration"] for h in hist] == [1, 2]
    assert all(np.isfinite(h["episode_return_mean"]) and h["episode_return_mean"] < 0 for h in hist)
    assert (tmp_path / "o" / "checkpoint").is_dir()
    assert "iteration 2/2" in res.stdout


@pytest.mark.slow
def test_rllib_runs_with_the_same_seed_give_the_same_returns(tmp_path):
    """Python's per-process string hashes ordered the followers in RLlib's batches; the
    example fixes PYTHONHASHSEED (re-executing itself), so two runs now agree."""
    import os
    import subprocess

    env = {k: v for k, v in os.environ.items() if k != "PYTHONHASHSEED"}  # as a user runs it
    hists = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        res = subprocess.run([sys.executable, str(EXAMPLE), "--smoke", "--seed", "3",
                              "--out", str(out)], cwd=tmp_path, capture_output=True, text=True,
                             timeout=600, env=env)
        assert res.returncode == 0, res.stderr[-3000:]
        hists.append([h["episode_return_mean"]
                      for h in json.loads((out / "metrics.json").read_text())])
    assert hists[0] == hists[1]
