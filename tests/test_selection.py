"""Model selection on validation seeds and the learning curves
(lfdo_env.baselines.selection): every checkpoint is scored against the zero residual on
the very same validation episodes (lfdo-eval's episodes), the pick is the minimum, the
sealed test seeds are never drawn, bad input is named, and the curves are drawn."""

import json
import shutil

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")

from lfdo_env.baselines import selection as S  # noqa: E402
from lfdo_env.checkpoints import config_path, load_sb3, read_config, save_sb3  # noqa: E402
from lfdo_env.envs.batched import BatchedEnv  # noqa: E402
from lfdo_env.envs.families import TEST_SEEDS, VALIDATION_SEEDS  # noqa: E402
from lfdo_env.errors import ConfigError  # noqa: E402

N = 4
"""Validation episodes per family in these tests (2-s episodes of the tiny run)."""


@pytest.fixture
def run(tiny_model, tmp_path):
    """A copy of the session's tiny lfdo-train run (checkpoints at 400, 800, 1200 steps and
    model.zip), which the tests may write into."""
    out = tmp_path / "run"
    shutil.copytree(tiny_model, out, ignore=shutil.ignore_patterns(".lfdo.lock"))
    return out


def zero_weights(path):
    """Rewrite the model at ``path`` with a zero action head: its deterministic action is
    0, so it acts as the zero residual (the base controller alone)."""
    config = read_config(config_path(path), use="training")
    model = load_sb3(path, config)
    for p in model.policy.action_net.parameters():
        p.data.zero_()
    save_sb3(model, path)


def test_every_checkpoint_and_the_final_model_get_a_row_per_family(run):
    cands = S.candidates(run)
    assert [p.name for _, p in cands] == ["ckpt_400_steps.zip", "ckpt_800_steps.zip",
                                          "ckpt_1200_steps.zip", "model.zip"]
    rows = S.score_run(run, families="train+noisy", n_episodes=N)
    assert [(r["checkpoint"], r["family"]) for r in rows] == [
        (p.relative_to(run).as_posix(), f) for _, p in cands for f in ("train", "noisy")]
    assert [r["steps"] for r in rows] == [400, 400, 800, 800, 1200, 1200, 1200, 1200]
    for r in rows:
        assert list(r) == list(S.COLUMNS) and r["episodes"] == N
        assert 0 < r["ci_low"] <= r["ratio"] <= r["ci_high"] < np.inf
        assert r["ratio"] == pytest.approx(r["mean_rms"] / r["base_mean_rms"], rel=1e-12)
    base = {r["family"]: r["base_mean_rms"] for r in rows}
    assert all(r["base_mean_rms"] == base[r["family"]] for r in rows)  # rolled once, reused
    assert base["train"] != base["noisy"]
    # default: the run's training family (train)
    assert {r["family"] for r in S.score_run(run, n_episodes=1)} == {"train"}


def test_a_zero_residual_checkpoint_scores_exactly_one_on_the_same_episodes(run):
    ckpt = run / "checkpoints" / "ckpt_800_steps.zip"
    zero_weights(ckpt)
    rows = S.score_run(run, families="train,ood-large", n_episodes=N)
    for r in rows:
        if r["checkpoint"] == "checkpoints/ckpt_800_steps.zip":
            assert (r["ratio"], r["ci_low"], r["ci_high"]) == (1.0, 1.0, 1.0), r
            assert r["mean_rms"] == r["base_mean_rms"]
        elif r["checkpoint"] == "checkpoints/ckpt_400_steps.zip":
            # saved during the first rollout, before any update: lfdo-train's zeroed last
            # layer, which acts exactly as the base
            assert r["ratio"] == 1.0 and r["mean_rms"] == r["base_mean_rms"], r
        else:
            assert r["ratio"] != 1.0  # a trained checkpoint does change the episodes
    # the same policy on other episodes than the base's would not score 1: the episodes
    # differ from each other, so the test above fails if the pairing breaks
    ep = S.Episodes(S.validation_seeds(N))
    policy = S.load_candidate(ckpt)
    base, _ = ep.base(policy.config, "train")
    assert np.ptp(base) > 0.1 * base.mean()
    shifted = S.Episodes(S.validation_seeds(N + 1)[1:])
    rms, _ = shifted.scores(S.env_options(policy.config, "train"), policy)
    assert S.compare(rms, base)["ratio"] != 1.0


def test_episode_k_is_lfdo_evals_episode_k_of_the_dev_split(run, monkeypatch):
    from lfdo_env.baselines.evaluation import jobs, rollout

    ckpt = run / "checkpoints" / "ckpt_1200_steps.zip"
    policy = S.load_candidate(ckpt)
    dur = (("duration", policy.config["env_kwargs"]["duration"]),)  # the tiny run's 2 s
    theirs = rollout.run_group([jobs.Job(str(ckpt), "train", k, split="dev", overrides=dur)
                                for k in range(N)])
    ref = rollout.run_group([jobs.Job("reference", "train", k, split="dev", overrides=dur)
                             for k in range(N)])
    assert [r["status"] for r in theirs + ref] == ["ok"] * (2 * N)
    ep = S.Episodes(S.validation_seeds(N))
    rms, _ = ep.scores(S.env_options(policy.config, "train"), policy)
    base, _ = ep.base(policy.config, "train")
    # one batch of N, as lfdo-eval's group of N: the very same numbers
    assert rms.tolist() == [r["rms_error"] for r in theirs]
    assert base.tolist() == [r["rms_error"] for r in ref]
    # two batches of two: the same episodes (the network's float32 products may round
    # differently for another batch size)
    monkeypatch.setattr(S, "BATCH", 2)
    ep = S.Episodes(S.validation_seeds(N))
    rms, _ = ep.scores(S.env_options(policy.config, "train"), policy)
    assert rms == pytest.approx([r["rms_error"] for r in theirs], rel=1e-6)
    assert ep.base(policy.config, "train")[0].tolist() == base.tolist()


def test_the_seeds_are_validation_seeds_never_test_seeds(run, monkeypatch):
    seen = []
    reset = BatchedEnv.reset

    def spy(self, seeds=None, overrides=None):
        seen.extend(seeds)
        return reset(self, seeds, overrides)

    monkeypatch.setattr(BatchedEnv, "reset", spy)
    S.score_run(run, families="train,noisy", n_episodes=N)
    assert set(seen) == set(VALIDATION_SEEDS[:N])
    assert not set(VALIDATION_SEEDS) & set(TEST_SEEDS)
    for seeds in (TEST_SEEDS, range(TEST_SEEDS.start - 2, TEST_SEEDS.start + 2)):
        with pytest.raises(ConfigError, match="^seeds: seed 7000000 lies in the sealed test"):
            S.score_run(run, n_episodes=4, seeds=seeds)
        with pytest.raises(ConfigError, match="^seeds: "):
            S.select(run, n_episodes=4, seeds=seeds)
    assert S.describe_seeds(S.validation_seeds(N)) == f"VALIDATION_SEEDS[0:{N}]"
    # a run whose own environments were seeded among the validation seeds is flagged
    cfg = json.loads((run / "config.json").read_text())
    cfg["args"]["seed"] = VALIDATION_SEEDS.start - 5  # 2 envs x 5 followers: up to start + 4
    (run / "config.json").write_text(json.dumps(cfg))
    with pytest.warns(UserWarning, match="^seeds: the run's environments were seeded"):
        S.score_run(run, n_episodes=1)


def test_pick_takes_the_lowest_geomean_among_candidates_that_diverge_no_more():
    def row(steps, fam, ratio, div=0):
        return {"steps": steps, "checkpoint": f"checkpoints/ckpt_{steps}_steps.zip",
                "family": fam, "ratio": ratio, "ci_low": ratio * 0.9, "ci_high": ratio * 1.1,
                "diverged": div, "base_diverged": 0}

    rows = [row(1, "a", 0.9), row(1, "b", 0.9), row(2, "a", 0.5), row(2, "b", 1.2),
            row(3, "a", 0.1, div=1), row(3, "b", 0.1)]
    best = S.pick(rows, ["a", "b"])
    assert best["checkpoint"] == "checkpoints/ckpt_2_steps.zip" and best["steps"] == 2
    assert best["geomean"] == pytest.approx(np.sqrt(0.5 * 1.2))
    assert best["ratio"] == {"a": 0.5, "b": 1.2}
    assert S.pick(rows, ["b"])["checkpoint"] == "checkpoints/ckpt_3_steps.zip"  # diverged on a
    worse = [row(1, "a", 1.1), row(1, "b", 0.95)]
    assert S.pick(worse, ["a", "b"]) == {"checkpoint": None, "steps": 0,
                                         "ratio": {"a": 1.0, "b": 1.0},
                                         "ci": {"a": [1.0, 1.0], "b": [1.0, 1.0]},
                                         "geomean": 1.0}


def test_select_writes_the_minimum_and_reuses_its_scores(run, monkeypatch):
    res = S.select(run, n_episodes=N)
    meta = json.loads((run / "validation.json").read_text())
    assert meta == res
    rows = S.read_csv(run / "validation.csv")
    assert len(rows) == 4 and meta["families"] == ["train"] and meta["n_episodes"] == N
    assert meta["seeds"] == f"VALIDATION_SEEDS[0:{N}]" and meta["rule"] == S.RULE
    low = min(rows, key=lambda r: r["ratio"])
    if low["ratio"] < 1.0:
        assert meta["best"]["checkpoint"] == low["checkpoint"]
        assert meta["best"]["ratio"] == {"train": low["ratio"]}
        assert meta["better_than_base"] is True
        assert meta["significant"] == (low["ci_high"] < 1.0)
    else:
        assert meta["best"]["checkpoint"] is None and meta["better_than_base"] is False

    def fail(*a, **k):
        raise AssertionError("scored again")

    monkeypatch.setattr(S, "score_run", fail)
    assert S.select(run, n_episodes=N) == res  # the cached validation.csv
    with pytest.raises(AssertionError, match="scored again"):
        S.select(run, n_episodes=N + 1)  # other episodes
    zero_weights(run / "checkpoints" / "ckpt_400_steps.zip")
    with pytest.raises(AssertionError, match="scored again"):
        S.select(run, n_episodes=N)  # a checkpoint changed


def test_a_run_no_better_than_its_base_selects_the_zero_residual(run):
    for _, path in S.candidates(run):
        zero_weights(path)
    res = S.select(run, n_episodes=2)
    assert res["best"]["checkpoint"] is None and res["best"]["steps"] == 0
    assert res["best"]["geomean"] == 1.0
    assert res["better_than_base"] is False and res["significant"] is False
    assert json.loads((run / "validation.json").read_text())["best"]["checkpoint"] is None


def test_bad_input_is_a_config_error_naming_the_argument(run, tmp_path, capsys):
    with pytest.raises(ConfigError, match="^run_dir: no run directory"):
        S.score_run(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match="^run_dir: .* has no checkpoints"):
        S.select(tmp_path / "empty")
    with pytest.raises(ConfigError, match="^families: unknown family 'nope'"):
        S.score_run(run, families="train,nope")
    with pytest.raises(ConfigError, match="^n_episodes: "):
        S.score_run(run, n_episodes=0)
    with pytest.raises(ConfigError, match="^run_dirs: .*validation.csv"):
        S.learning_curves([run], tmp_path / "c.png")
    with pytest.raises(SystemExit) as exc:
        S.main([str(run), "--families", "nope", "--no-progress-bar"])
    assert exc.value.code == 2 and "error: families: unknown family" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        S.main([str(run), str(tmp_path / "missing"), "--no-progress-bar"])
    assert exc.value.code == 2 and "error: run_dir: no run directory" in capsys.readouterr().err
    assert not (run / "validation.csv").exists()  # nothing scored before the check


def test_the_command_selects_each_run_and_draws_the_curves(run, tmp_path, capsys):
    pytest.importorskip("matplotlib", reason="needs matplotlib (the plot extra)")
    other = tmp_path / "run2"
    shutil.copytree(run, other)
    zero_weights(other / "checkpoints" / "ckpt_800_steps.zip")
    png = tmp_path / "curves" / "curves.png"
    S.main([str(run), str(other), "--episodes", "2", "--families", "train,noisy", "--curves",
            str(png), "--no-progress-bar"])
    out = capsys.readouterr().out
    assert out.count("geomean") == 2 and f"wrote {png}" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = S.curve_table([run, other])
    assert (png.with_suffix(".csv")).read_text().count("\n") == len(table) + 1
    for fam in ("train", "noisy"):
        pts = [r for r in table if r["family"] == fam]
        assert [r["steps"] for r in pts] == [0, 400, 800, 1200]
        assert (pts[0]["median"], pts[0]["runs"]) == (1.0, 2)
        at800 = S.read_csv(run / "validation.csv")
        mine = next(r["ratio"] for r in at800 if r["steps"] == 800 and r["family"] == fam)
        assert (pts[2]["low"], pts[2]["high"]) == (min(mine, 1.0), max(mine, 1.0))
        assert all(r["low"] <= r["median"] <= r["high"] for r in pts)
    fig = S.learning_curves([run, other], tmp_path / "again.png", title="tiny")
    assert len(fig.axes) == 2 and [a.get_title() for a in fig.axes] == ["train", "noisy"]
    assert all(a.get_xlabel() == "follower-steps" for a in fig.axes)
