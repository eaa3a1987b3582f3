"""Small lfdo-train runs behave: PPO's minibatches fit the rollout (adapted in one line, or
refused naming --batch-size), the total is rounded up to what SB3 trains (the progress bar's
total), a run that finishes no episode says so before training and writes no curve files,
and none of it warns."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
pytestmark = pytest.mark.integration

import lfdo_env as L  # noqa: E402
from lfdo_env.baselines import train_residual as tr  # noqa: E402
from lfdo_env.errors import ConfigError  # noqa: E402

MODELS = Path(__file__).resolve().parents[1] / "baselines" / "models"

SMALL = ["--num-envs", "2", "--n-steps", "8", "--n-epochs", "1", "--duration", "2.0",
         "--no-progress-bar", "--warmup-steps", "0", "--checkpoint-freq", "0"]
"""2 environments x 5 followers (10 slots), 2-s episodes (40 control steps: 400
follower-steps), rollouts of 8 x 10 = 80 follower-steps; the default --batch-size 4096."""


def _run(argv, capsys, callbacks=()):
    """``lfdo-train argv`` in this process: (its stdout, its stderr)."""
    tr.train([str(a) for a in argv], callbacks=callbacks)
    out = capsys.readouterr()
    return out.out, out.err


def _total_seen():
    """An SB3 callback recording the total its ``learn`` runs to (what SB3's progress bar
    counts down from: ``total_timesteps - num_timesteps`` at the start) and the steps run."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Seen(BaseCallback):
        def _on_training_start(self) -> None:
            self.bar = self.locals["total_timesteps"] - self.model.num_timesteps
            self.start = self.model.num_timesteps

        def _on_training_end(self) -> None:
            self.ran = self.model.num_timesteps - self.start

        def _on_step(self) -> bool:
            return True

    return Seen()


# ------------------------------------------------------------------ the batch rule
def test_ppo_minibatches_split_the_rollout_evenly():
    assert tr.fit_batch_size(4096, 256, 80) == 4096  # the default: 16 envs x 5 followers
    assert tr.fit_batch_size(4096, 256, 20) == 2560  # --num-envs 4: 5120 in 2 minibatches
    assert tr.fit_batch_size(100, 40, 10) == 100
    assert tr.fit_batch_size(4096, 8, 10) == 80  # larger than the rollout: the rollout
    assert tr.fit_batch_size(3000, 256, 20) == 2560
    with pytest.raises(ConfigError, match=r"^batch_size: 4096 does not divide PPO's rollout "
                       r"of 20495 follower-steps \(n_steps 4099 x 5 slots\).*e\.g\. 4099"):
        tr.fit_batch_size(4096, 4099, 5)  # 5 x a prime: 5 or 4099 fit, nothing in 2048..4096


def test_the_default_run_and_the_shipped_recipes_keep_their_batch_size():
    """The default arguments and every shipped model's recorded arguments fit as they are:
    their runs reproduce with the same minibatches."""
    default = tr.parse_args([])
    assert tr.fit_batch_size(default.batch_size, default.n_steps,
                             default.num_envs * tr.followers(default)) == default.batch_size
    fields = {f.name for f in dataclasses.fields(tr.Args)}
    configs = sorted(MODELS.glob("residual-*.json"))
    assert configs
    for path in configs:
        a = json.loads(path.read_text())["args"]
        args = tr.Args(**{k: v for k, v in a.items() if k in fields})
        slots = args.num_envs * tr.followers(args)
        assert tr.fit_batch_size(args.batch_size, args.n_steps, slots) == args.batch_size, path


def test_a_batch_that_cannot_fit_is_refused_in_one_line_before_anything_is_written(
        tmp_path, capsys):
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exc:
        tr.main(["--num-envs", "1", "--n-steps", "4099", "--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lfdo-train: error: batch_size: 4096 does not "
                                               "divide"), err
    assert "--batch-size" in err[0] and not out.exists()
    # SAC and TD3 sample their batch from the replay buffer: no rollout to fit
    args = tr.parse_args(["--algo", "sac", "--num-envs", "1", "--n-steps", "4099",
                          "--out", str(out)])
    tr.check_args(args)


# ------------------------------------------------------------------ tiny runs end to end
@pytest.mark.filterwarnings("error")
def test_a_run_that_finishes_no_episode_says_so_and_writes_no_curve(tmp_path, capsys):
    out = tmp_path / "tiny"
    seen = _total_seen()
    stdout, stderr = _run(SMALL + ["--total-timesteps", "100", "--out", out], capsys, [seen])
    assert "--batch-size 4096 does not divide PPO's rollout of 80 follower-steps (n_steps 8 " \
           "x 10 slots); training with minibatches of 80 (1 per epoch)" in stdout
    assert "training 160 follower-steps: --total-timesteps 100 rounded up to whole rollouts " \
           "of 80" in stdout
    warning = [line for line in stderr.splitlines() if "warning" in line]
    assert warning == ["lfdo-train: warning: no episode will finish, so no training curve: "
                       "one episode is 400 follower-steps at --num-envs 2 (40 control steps x "
                       "10 slots), this run trains 160; --total-timesteps 400 finishes one per "
                       "environment, 4000 ten"]
    assert "no episode finished: no training_curve.csv or training_curve.png written" in stdout
    assert seen.bar == seen.ran == 160  # the progress bar's total is what ran
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "model.zip"]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["follower_steps"] == 160 and cfg["args"]["batch_size"] == 80
    assert L.load_policy(out).model.batch_size == 80
    assert tr.read_curve(out).shape == (0, 3)


@pytest.mark.filterwarnings("error")
def test_a_run_that_finishes_episodes_writes_its_curve_without_notes(tmp_path, capsys):
    out = tmp_path / "tiny"
    seen = _total_seen()
    stdout, stderr = _run(SMALL + ["--total-timesteps", "800", "--batch-size", "40",
                                   "--out", out], capsys, [seen])
    assert "lfdo-train:" not in stdout.replace(f"saved {out}", "") and "warning" not in stderr
    assert seen.bar == seen.ran == 800
    rows = tr.read_curve(out)
    assert rows[:, 0].tolist() == [400, 800] and rows[:, 2].tolist() == [10, 10]
    assert (out / "training_curve.png").stat().st_size > 0
    assert json.loads((out / "config.json").read_text())["args"]["batch_size"] == 40


@pytest.mark.filterwarnings("error")
def test_off_policy_totals_round_to_whole_steps_of_the_batch(tmp_path, capsys):
    seen = _total_seen()
    stdout, stderr = _run(["--algo", "sac", "--num-envs", "1", "--batch-size", "16",
                           "--duration", "1.0", "--total-timesteps", "12", "--no-progress-bar",
                           "--checkpoint-freq", "0", "--out", tmp_path / "sac"],
                          capsys, [seen])
    assert "training 15 follower-steps: --total-timesteps 12 rounded up to whole steps of " \
           "the batch (5 slots)" in stdout
    assert "one episode is 100 follower-steps at --num-envs 1 (20 control steps x 5 slots)" \
           in stderr
    assert seen.bar == seen.ran == 15


@pytest.mark.filterwarnings("error")
def test_a_resumed_run_counts_from_its_checkpoint_and_starts_its_curve_when_one_ends(
        tmp_path, capsys):
    """A checkpoint from before the first finished episode has no curve; its resumed run
    rounds what is left to whole rollouts, says where the total lands, and creates the
    curve at its first finished episode (the env restarts its episodes on resume)."""
    run = tmp_path / "run"
    _run(SMALL + ["--batch-size", "40", "--total-timesteps", "160", "--checkpoint-freq", "80",
                  "--out", run], capsys)
    assert not (run / "training_curve.csv").exists()
    seen = _total_seen()
    stdout, stderr = _run(SMALL + ["--batch-size", "40", "--total-timesteps", "500",
                                   "--resume", run / "checkpoints" / "ckpt_80_steps.zip",
                                   "--out", run], capsys, [seen])
    assert "training 480 follower-steps (to 560 in all): --total-timesteps 500 rounded up" \
           in stdout and "warning" not in stderr
    assert seen.bar == seen.ran == 480
    assert tr.read_curve(run)[:, 0].tolist() == [480]
    assert (run / "training_curve.png").is_file()


def test_the_rounded_total_trains_exactly_as_the_requested_one(tmp_path, capsys, monkeypatch):
    """Passing SB3 the rounded total changes only the bar: SB3 would train those whole
    rollouts anyway, with constant learning rate and clip range; the weights are the same
    bits."""
    import torch

    a = tr.train(SMALL + ["--batch-size", "40", "--total-timesteps", "100",
                          "--out", str(tmp_path / "a")])
    monkeypatch.setattr(tr, "planned_steps", lambda args, model, venv, remaining, start=0:
                        remaining)
    b = tr.train(SMALL + ["--batch-size", "40", "--total-timesteps", "100",
                          "--out", str(tmp_path / "b")])
    wa, wb = (L.load_policy(p).model.policy.state_dict() for p in (a, b))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert json.loads((tmp_path / "b" / "config.json").read_text())["follower_steps"] == 160


def test_trim_curve_removes_a_curve_left_without_rows(tmp_path):
    f = tmp_path / "training_curve.csv"
    f.write_text(f"{tr.CURVE_HEADER}\n500,-1,10\n")
    assert tr.trim_curve(f, 400) == 0 and not f.exists()
    assert tr.read_curve(tmp_path).shape == (0, 3)
