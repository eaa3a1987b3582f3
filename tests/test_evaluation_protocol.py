"""The evaluation protocol: a sealed test split that every training, tuning, distillation and
sweep entry point refuses; the batched rollout against the one-env-per-episode path; the
tail and chattering metrics against a hand computation; the doubled horizon's windows; the
paired statistics; the headline and the pipeline spread of summary.json."""

import dataclasses
import json

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env import metrics as mt
from lfdo_env import shipped
from lfdo_env.core import signals as sg
from lfdo_env.envs import families as fm
from lfdo_env.errors import ConfigError

pytest.importorskip("rliable", reason="needs rliable (the eval extra)")
from lfdo_env.baselines import evaluate as ev  # noqa: E402
from lfdo_env.baselines.evaluation import stats as st  # noqa: E402

TEST0 = fm.TEST_SEEDS.start


# -- splits -------------------------------------------------------------------------------
def test_the_test_split_is_disjoint_from_every_other_range():
    test = set(fm.TEST_SEEDS)
    assert len(test) >= 10**4
    assert not test & set(fm.DEV_SEEDS) and not test & set(fm.VALIDATION_SEEDS)
    assert min(test) >= fm.VALIDATION_SEEDS.start  # above every training seed's convention
    assert fm.HELDOUT_SEEDS is fm.DEV_SEEDS  # the old name still means the development seeds
    assert fm.SPLITS == {"dev": fm.DEV_SEEDS, "test": fm.TEST_SEEDS}
    assert fm.split_seeds("dev", "train") is fm.VALIDATION_SEEDS
    assert fm.split_seeds("test", "train") is fm.TEST_SEEDS
    assert fm.split_seeds("dev", "heldout") is fm.DEV_SEEDS
    with pytest.raises(ConfigError, match="^split: "):
        fm.split_seeds("holdout")


@pytest.mark.parametrize("seeds", [TEST0, [0, 5, TEST0 + 3], range(TEST0 - 10, TEST0 + 1),
                                   range(TEST0 + 100, TEST0 - 100, -7), np.int64(TEST0 + 9)])
def test_refuse_test_seeds_names_the_argument(seeds):
    with pytest.raises(ConfigError, match=r"^myarg: seed \d+ lies in the sealed test split"):
        fm.refuse_test_seeds("myarg", seeds)


@pytest.mark.parametrize("seeds", [None, 0, [1, None, fm.DEV_SEEDS[5]], range(0, TEST0),
                                   range(fm.TEST_SEEDS.stop, fm.TEST_SEEDS.stop + 50), range(0)])
def test_refuse_test_seeds_passes_other_seeds(seeds):
    fm.refuse_test_seeds("myarg", seeds)


def _exits_naming_seed(main, argv, capsys, what="seed"):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"{what}: seed " in err and "sealed test split" in err, err


@pytest.mark.parametrize("seed", [TEST0, TEST0 - 5])  # the second: its env seeds seed + e * N
def test_lfdo_train_refuses_a_test_seed(seed, tmp_path, capsys):
    from lfdo_env.baselines import train_residual as tr

    _exits_naming_seed(tr.main, ["--seed", str(seed), "--out", str(tmp_path / "r")], capsys)
    assert not (tmp_path / "r" / "model.zip").exists()
    tr.check_args(tr.parse_args(["--seed", str(TEST0 - 10**5), "--out", str(tmp_path / "ok")]))


@pytest.mark.parametrize("seed", [TEST0, TEST0 - 1000])  # the second: a later round's slots
def test_lfdo_distill_refuses_a_test_seed(seed, tmp_path, capsys):
    from lfdo_env.baselines import distill as ds

    _exits_naming_seed(ds.main, ["--seed", str(seed), "--out", str(tmp_path / "d")], capsys)


def test_lfdo_sweep_training_refuses_a_test_seed(tmp_path, capsys):
    from lfdo_env.baselines import sweep as sw

    with pytest.raises(SystemExit) as exc:
        sw.main(["--seeds", "0", str(TEST0), "--out", str(tmp_path / "s")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "seed: seed 7000000 lies in the sealed test split" in err, err


def test_the_tuners_evaluation_refuses_test_seeds():
    from lfdo_env.baselines import sweep as sw

    with pytest.raises(ConfigError, match="^seeds: seed"):
        sw.evaluate_gains(2, 0.5, 1.0, 1.0, seeds=[fm.VALIDATION_SEEDS[0], TEST0])
    with pytest.raises(ConfigError, match="^seeds: seed"):
        sw.validation_batch(2, {}, 1, seeds=fm.TEST_SEEDS[:2])
    # the default seeds are the validation seeds, as before
    a = sw.evaluate_gains(1, 0.5, 1.0, 1.0, n_seeds=2)
    b = sw.evaluate_gains(1, 0.5, 1.0, 1.0, seeds=fm.VALIDATION_SEEDS[:2])
    assert a == b


def test_lfdo_eval_defaults_to_the_test_split_with_100_seeds():
    args = ev.parse_args([])
    assert (args.split, args.n_seeds, args.horizon_factor) == ("test", 100, 1)
    assert ev.parse_args(["--suite", "full"]).n_seeds == 200
    assert ev.parse_args(["--suite", "horizon"]).horizon_factor == 2
    assert ev.parse_args(["--suite", "full", "--n-seeds", "7"]).n_seeds == 7
    jobs = ev.plan(args, ["reference"])
    assert {j.split for j in jobs} == {"test"}
    assert sum(j.scenario == "heldout" for j in jobs) == 100
    assert ev.episode_seed("heldout", 3, "test") == TEST0 + 3
    assert ev.episode_seed("heldout", 3) == fm.DEV_SEEDS[3]  # a Job's default: dev, as before
    assert ev.episode_seed("train", 3, "dev") == fm.VALIDATION_SEEDS[3]
    assert ev.episode_seed("paper", 0, "test") is None


# -- the batched rollout ----------------------------------------------------------------------
def _same(a: dict, b: dict, rel: float) -> None:
    for c in ev.COLUMNS:
        va, vb = a[c], b[c]
        if isinstance(vb, float) and not np.isnan(vb):
            assert va == pytest.approx(vb, rel=rel, abs=1e-12), c
        elif isinstance(vb, float):
            assert np.isnan(va), c
        else:
            assert va == vb, c


@pytest.mark.parametrize("horizon", [1, 2])
def test_batched_rows_equal_one_env_per_episode(horizon):
    """Classical controllers bitwise; a learned policy up to the float32 rounding of a
    batched torch call (its batch differs between the two paths)."""
    jobs = [ev.Job(p, sc, k, ts, split="test", horizon=horizon)
            for p, ts in (("reference", None), ("no-f0-observer", None), ("residual-ppo", 1))
            for sc, ks in (("paper-first-order", [0]), ("heldout", [0, 1]), ("ood-fast", [2]))
            for k in ks]
    fast, slow = ev.run_group(jobs), ev.run_group_envs(jobs)
    assert len(fast) == len(slow) == horizon * len(jobs)
    assert [ev.row_key(r) for r in fast] == [k for j in jobs for k in j.row_keys()]
    for a, b in zip(fast, slow, strict=True):
        assert a["status"] == b["status"] == "ok", (a["status"], b["status"])
        _same(a, b, 0.0 if a["policy"] != "residual-ppo" else 1e-5)


def test_the_first_window_of_a_doubled_horizon_is_the_trained_episode():
    one = ev.run_group([ev.Job("reference", "heldout", 4, split="test"),
                        ev.Job("residual-ppo", "heldout", 4, 0, split="test")])
    two = ev.run_group([ev.Job("reference", "heldout", 4, split="test", horizon=2),
                        ev.Job("residual-ppo", "heldout", 4, 0, split="test", horizon=2)])
    assert [r["window"] for r in two] == ["0-T", "T-2T"] * 2
    for a, b in ((one[0], two[0]), (one[1], two[2])):
        _same({**b, "horizon": 1}, a, 0.0)
    late = two[1]
    assert late["status"] == "ok" and late["horizon"] == 2 and late["rms_error"] > 0


# -- the new per-episode metrics --------------------------------------------------------------
def _toy(order: int):
    """A hand-made three-step episode of two followers (dim 1) and its true signals."""
    from lfdo_env.core.simulate import Trajectory

    sc = L.get_scenario("paper-first-order" if order == 1 else "paper", dt=0.5, duration=1.5,
                        graph="line", n_followers=2, leader_links=[1.0, 0.0],
                        follower_disturbances=sg.constant(0.0), x_init=np.zeros((3, 1)),
                        v_init=np.zeros((3, 1)))
    T = 4
    u = np.array([[1.0, -2.0], [3.0, 0.0], [-1.0, 1.0], [2.0, 2.0]])[:, :, None]
    f = np.array([[0.5, 0.0], [0.0, 1.0], [1.0, 1.0], [0.0, -1.0]])[:, :, None]
    u0 = np.array([0.2, 0.4, -0.2, 0.0])[:, None]
    f0 = np.array([0.1, 0.1, 0.1, 0.1])[:, None]
    z = np.zeros((T, 2, 1))
    x = np.array([[0.0, 1.0], [0.5, 1.0], [0.2, 0.0], [0.0, 0.3]])[:, :, None]
    est = {k: z for k in ("u0", "f0", "f", "gain", "v0", "v")}
    return Trajectory(t=np.arange(T) * 0.5, x0=np.zeros((T, 1)), x=x,
                      v0=np.zeros((T, 1)) if order == 2 else None, v=z if order == 2 else None,
                      u=u, u0=u0, f0=f0, f=f, estimates=est, scenario=sc, controller="reference",
                      graph=None, diverged=False, t_diverged=None), u, f, u0, f0


@pytest.mark.parametrize("order", [1, 2])
def test_tracking_effort_transient_peak_and_total_variation_by_hand(order):
    tr, u, f, u0, f0 = _toy(order)
    dt = 0.5
    # tracking_effort: mean over i of the trapezoid integral of |u_i + f_i - u_0 - f_0|^2
    per = []
    for i in range(2):
        g = [(u[k, i, 0] + f[k, i, 0] - u0[k, 0] - f0[k, 0]) ** 2 for k in range(4)]
        per.append(sum((g[k] + g[k + 1]) * dt / 2 for k in range(3)))
    want_te = (per[0] + per[1]) / 2
    # u_total_variation: mean over i of sum_t |u_i(t+1) - u_i(t)|
    tv = [sum(abs(u[k + 1, i, 0] - u[k, i, 0]) for k in range(3)) for i in range(2)]
    # peak_u_transient: the first 10% of 3 steps is step 0 only
    want_peak = max(abs(u[0, 0, 0]), abs(u[0, 1, 0]))
    row = L.episode_metrics(tr)
    assert row["tracking_effort"] == pytest.approx(want_te, rel=1e-12)
    assert row["u_total_variation"] == pytest.approx((tv[0] + tv[1]) / 2, rel=1e-12)
    assert row["peak_u_transient"] == want_peak == 2.0
    assert row["peak_u"] == 3.0


def test_tracking_effort_is_zero_when_every_follower_moves_as_the_leader():
    tr, u, f, u0, f0 = _toy(2)
    same = dataclasses.replace(tr, u=np.broadcast_to(u0[:, None] + f0[:, None], u.shape) - f)
    assert mt.tracking_effort(same) == pytest.approx(0.0, abs=1e-15)
    assert mt.effort((same.u ** 2).sum(axis=2), 0.5) > 0  # while effort is not


def test_the_late_window_is_the_second_half_by_hand():
    tr = L.simulate("paper-first-order", duration=2 * L.get_scenario("paper-first-order").duration)
    n = L.get_scenario("paper-first-order").n_steps
    late = mt.window(tr, n, n)
    err = np.linalg.norm(tr.x[n:] - tr.x0[n:, None], axis=2)
    row = L.episode_metrics(late)
    assert len(late.t) == n + 1 and late.scenario.n_steps == n
    assert row["rms_error"] == pytest.approx(float(np.sqrt(np.mean(err ** 2))), rel=1e-12)
    assert row["max_error"] == float(err.max())


# -- paired statistics ------------------------------------------------------------------------
def test_paired_ratio_and_probability_of_improvement_by_hand():
    a = np.array([[1.0, 2.0, 3.0, 4.0]])[:, :, None]
    b = np.array([[2.0, 1.0, 5.0, 4.0]])[:, :, None]
    (p,) = st.paired(a, b)
    assert p["ratio"] == pytest.approx(10.0 / 12.0)
    assert p["poi"] == pytest.approx((1 + 0 + 1 + 0.5) / 4)
    assert p["ci_low"] <= p["ratio"] <= p["ci_high"] and p["ci_low"] < p["ci_high"]
    assert p["poi_ci_low"] <= p["poi"] <= p["poi_ci_high"] and p["n"] == 4
    assert st.paired(a, b) == st.paired(a, b)  # fixed seed
    (same,) = st.paired(a, a)
    assert same["ratio"] == 1.0 == same["ci_low"] == same["ci_high"] and same["poi"] == 0.5


def test_paired_keeps_an_episodes_training_seeds_together():
    # two training seeds of A against one B row per episode: per episode over both rows
    a = np.array([[1.0, 5.0, 1.0], [3.0, 0.0, 9.0]])[:, :, None]
    b = np.array([[2.0, 2.0, 2.0]])[:, :, None]
    (p,) = st.paired(a, b)
    assert p["poi"] == pytest.approx((0.5 + 0.5 + 0.5) / 3)
    assert p["ratio"] == pytest.approx(a.mean() / 2.0)
    # paired: a constant factor between A and B on every episode gives a zero-width ratio
    (q,) = st.paired(2.0 * b, b)
    assert q["ratio"] == q["ci_low"] == q["ci_high"] == pytest.approx(2.0)


def test_strongest_classical_reads_development_scores_only():
    pols = ["consensus", "reference", "reference-tuned", "residual-ppo"]
    assert st.strongest_classical(pols, {"reference": 9.0, "reference-tuned": 1.0}) == \
        "reference-tuned"
    assert st.strongest_classical(pols, {"reference": 0.5, "reference-tuned": 1.0}) == "reference"
    assert st.strongest_classical(pols, {"residual-ppo": 0.1}) == "reference-tuned"  # not learned
    assert st.strongest_classical(["consensus", "reference"], {}) == "reference"
    scores = ev.dev_scores()  # shipped: reference-tuned.json's validation RMS (order 2) and
    # the designs' tuned points at the same budget (classical-tuned.json), nothing else
    from lfdo_env.classical import tuned_policies

    same_budget = {n for n, e in tuned_policies(check=False).items() if e["family"] == "train"
                   and e["budget"]["name"] == ev.HEADLINE_BUDGET and "2" in e["orders"]}
    assert {"adrc-tuned", "lqr-tuned"} <= same_budget
    assert set(scores) == {"reference", "reference-tuned"} | same_budget
    for name in same_budget:
        assert scores[name] == tuned_policies()[name]["orders"]["2"]["dev"]["rms"]


def test_pipeline_info_reads_what_the_seeds_share(tmp_path, monkeypatch):
    """The shipped seeds share nothing (independent pipelines); seeds distilled from common
    teachers (lfdo-distill's ``distill`` block in their configs) are reported as sharing
    them, with the network each starts from."""
    import shutil

    import lfdo_env.checkpoints as ck

    info = ev.pipeline_info(["residual-ppo", "residual-ppo-robust", "reference"])
    assert "reference" not in info
    assert info["residual-ppo"]["2"]["shared_teachers"] == []
    assert info["residual-ppo-robust"]["2"]["shared_teachers"] == []
    for p in ck.models_dir().glob("residual-ppo-robust-order2-seed*.*"):
        shutil.copy(p, tmp_path / p.name)
        if p.suffix == ".json":
            cfg = json.loads(p.read_text())
            cfg["distill"] = {"teachers": {"train": ["t-a.zip", f"t-{p.stem}.zip"],
                                           "noisy": ["t-b.zip"]}, "init_from": "residual-ppo"}
            (tmp_path / p.name).write_text(json.dumps(cfg))
    monkeypatch.setattr(shipped, "models_dir", lambda: tmp_path)
    got = ev.pipeline_info(["residual-ppo-robust"])["residual-ppo-robust"]["2"]
    assert sorted(got["shared_teachers"]) == ["t-a.zip", "t-b.zip"]
    assert got["init_from"] == ["residual-ppo"]


@pytest.mark.slow
def test_summary_has_paired_headline_tails_and_pipeline_spread(tmp_path):
    out = tmp_path / "out"
    summary = ev.evaluate(["--policies", "reference", "reference-tuned", "residual-ppo",
                           "--scenarios", "paper", "heldout", "--n-seeds", "4", "--out",
                           str(out), "--workers", "1", "--no-progress", "--no-figure",
                           "--no-pareto", "--horizon-factor", "2"])
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    for c in ("split", "window", "tracking_effort", "peak_u_transient", "u_total_variation"):
        assert c in header
    assert summary["headline"] == {"learned": "residual-ppo", "classical": "reference-tuned"}
    assert summary["meta"]["split"] == ["test"]
    assert set(st.policies_of(summary)) == {"reference", "reference-tuned", "residual-ppo"}
    pair = summary["paired"]["residual-ppo/reference-tuned"]
    assert set(pair) == {"paper", "heldout", "paper@T-2T", "heldout@T-2T"}
    cell = pair["heldout"]["rms_error"]
    assert set(cell) == {"ratio", "ci_low", "ci_high", "poi", "poi_ci_low", "poi_ci_high", "n"}
    assert cell["n"] == 4
    assert "residual-ppo/reference" in summary["paired"]  # reference and tuned: opponents
    assert "reference-tuned/residual-ppo" not in summary["paired"]  # learned: never opponent
    mine = summary["residual-ppo"]["heldout"]
    spread = mine["pipeline"]
    assert spread["runs"] == 3 and len(spread["run_means"]) == 3  # the shipped order-2 seeds
    # summary.json keeps 4 significant digits (stats.DIGITS), the run means too
    assert spread["between_std"] == pytest.approx(np.std(spread["run_means"]), rel=1e-3)
    for k in ("median", "p90", "max"):
        assert k in mine["rms_error"]
    assert "divergence_rate" in mine
