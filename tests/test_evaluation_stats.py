"""lfdo-eval's statistics: reference-tuned from its JSON, every training seed, rliable
intervals and probabilities of improvement in summary.json, the k-sweep Pareto front."""

import csv
import json
import shutil

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env import checkpoints as models
from lfdo_env import shipped
from lfdo_env.baselines import evaluate as ev

rliable = pytest.importorskip("rliable", reason="needs rliable (the eval extra)")
pytestmark = pytest.mark.integration

GAINS = {"1": {"k": 4.0, "l": 1.5, "tau": 0.5}, "2": {"k": 8.0, "l": 1.0, "tau": 1.0}}


def tuned_file(tmp_path, orders=None, **top):
    data = {"policy": "reference-tuned", "command": "lfdo-sweep --classical (test)",
            "family": "train", "selection": "validation seeds 0..4", "effort_budget": 1.2,
            "orders": orders if orders is not None else GAINS, **top}
    path = tmp_path / "tuned.json"
    path.write_text(json.dumps(data))
    return path


def errors(traj):
    e = np.linalg.norm(traj.x - traj.x0[:, None], axis=-1)
    return float(np.sqrt(np.mean(e ** 2)))


# -- reference-tuned ----------------------------------------------------------------------
def test_read_tuned_returns_the_gains_per_order(tmp_path):
    g = ev.read_tuned(tuned_file(tmp_path))
    assert g == {1: {"k": 4.0, "l": 1.5, "tau": 0.5}, 2: {"k": 8.0, "l": 1.0, "tau": 1.0}}
    # the gain vector (kv, f0_rate, f_rate at the paper's 1.0) and substeps (1) filled in
    assert ev.tuned_gains(tuned_file(tmp_path)) == ((1, 4.0, 1.5, 0.5, 1.0, 1.0, 1.0, 1),
                                                    (2, 8.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1))


@pytest.mark.parametrize("orders, top, field", [
    ({"2": {"k": -1.0, "l": 1.0, "tau": 1.0}}, {}, "orders.2.k"),
    ({"2": {"k": 1.0, "l": float("inf"), "tau": 1.0}}, {}, "orders.2.l"),
    ({"2": {"k": 1.0, "l": 1.0}}, {}, "orders.2.tau"),
    ({"2": {"k": 1.0, "l": 1.0, "tau": 1.0, "gain": 2}}, {}, "orders.2.gain"),
    ({"3": {"k": 1.0, "l": 1.0, "tau": 1.0}}, {}, "unknown order '3'"),
    ({"2": {"k": True, "l": 1.0, "tau": 1.0}}, {}, "orders.2.k"),
    ({}, {}, "orders"),
    (None, {"extra": 1}, "unknown field 'extra'"),
    (None, {"effort_budget": 0}, "effort_budget"),
    (None, {"policy": "reference"}, "policy"),
])
def test_bad_tuned_file_is_a_clear_error_naming_file_and_field(tmp_path, orders, top, field):
    path = tuned_file(tmp_path, orders, **top)
    with pytest.raises(ValueError) as exc:
        ev.read_tuned(path)
    assert str(exc.value).startswith(f"tuned: {str(path)!r}")
    assert field in str(exc.value)


def test_tuned_file_that_is_not_json_is_a_clear_error(tmp_path):
    path = tmp_path / "tuned.json"
    path.write_text("{not json")
    with pytest.raises(ValueError, match="tuned: .*tuned.json.* not JSON"):
        ev.read_tuned(path)
    with pytest.raises(SystemExit) as exc:  # and lfdo-eval stops before any episode
        ev.evaluate(["--policies", "reference-tuned", "--tuned", str(path), "--out",
                     str(tmp_path / "out"), "--no-progress"])
    assert exc.value.code == 2


@pytest.mark.parametrize("policies", [["reference", "reference-tuned"], ["reference"]])
def test_a_missing_tuned_path_is_an_error_naming_tuned(tmp_path, capsys, policies):
    """--tuned PATH that is not there is a bad argument (exit 2, one line naming --tuned),
    before any episode, whether or not reference-tuned runs: never a skipped policy."""
    out, absent = tmp_path / "out", tmp_path / "absent.json"
    with pytest.raises(SystemExit) as exc:
        ev.evaluate(["--policies", *policies, "--scenarios", "paper-first-order",
                     "--tuned", str(absent), "--out", str(out), "--workers", "1",
                     "--no-progress", "--no-figure", "--no-pareto"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"lfdo-eval: error: tuned: --tuned {str(absent)!r}: no such file (a "
                   "reference-tuned.json, written by lfdo-sweep --classical)"]
    assert not (out / "results.csv").exists()


def test_a_malformed_tuned_path_is_refused_even_without_reference_tuned(tmp_path, capsys):
    path = tuned_file(tmp_path, {"2": {"k": -1.0, "l": 1.0, "tau": 1.0}})
    with pytest.raises(SystemExit) as exc:  # summary.json would read it after the episodes
        ev.evaluate(["--policies", "reference", "--scenarios", "paper-first-order", "--tuned",
                     str(path), "--out", str(tmp_path / "out"), "--workers", "1",
                     "--no-progress", "--no-figure", "--no-pareto"])
    assert exc.value.code == 2 and "orders.2.k" in capsys.readouterr().err
    assert not (tmp_path / "out" / "results.csv").exists()


def test_a_missing_shipped_tuned_file_skips_the_policy_with_one_warning(tmp_path, capsys,
                                                                        monkeypatch):
    models_dir = tmp_path / "models"  # a package without its tuned files
    models_dir.mkdir()
    monkeypatch.setattr(shipped, "models_dir", lambda: models_dir)
    out = tmp_path / "out"
    ev.evaluate(["--policies", "reference", "reference-tuned", "--scenarios", "paper-first-order",
                 "--out", str(out), "--workers", "1",
                 "--no-progress", "--no-figure", "--no-pareto"])
    err = capsys.readouterr().err
    absent = models_dir / "reference-tuned.json"
    assert [ln for ln in err.splitlines() if "warning" in ln] == [
        f"lfdo-eval: warning: no tuned gains at {str(absent)!r} (written by "
        "lfdo-sweep --classical); skipping 'reference-tuned'"]
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert [r["policy"] for r in rows] == ["reference"]


def test_reference_tuned_row_equals_simulate_with_the_json_gains(tmp_path):
    gains = ev.tuned_gains(tuned_file(tmp_path))
    row = ev.run_episode(ev.Job("reference-tuned", "paper-first-order", 0, gains=gains))
    ref = ev.run_episode(ev.Job("reference", "paper-first-order", 0))
    traj = L.simulate("paper-first-order", k=4.0, l=1.5, tau=0.5)
    assert row["status"] == "ok" and row["train_seed"] == ""
    assert row["rms_error"] == pytest.approx(errors(traj), rel=1e-12)
    assert row["rms_error"] != pytest.approx(ref["rms_error"], rel=1e-3)  # the gains matter
    # on a family draw too: the gains replace the scenario's (the draw itself is unchanged)
    fam = ev.run_episode(ev.Job("reference-tuned", "heldout", 1, gains=gains))
    sweep = ev.pareto_sweep(["heldout"], 2, ks=(8.0,), tuned=False)  # order 2: l = tau = 1
    ref1 = ev.run_episode(ev.Job("reference", "heldout", 1))
    ref0 = ev.run_episode(ev.Job("reference", "heldout", 0))
    tuned0 = ev.run_episode(ev.Job("reference-tuned", "heldout", 0, gains=gains))
    assert sweep[0]["rms_error"] == pytest.approx((fam["rms_error"] + tuned0["rms_error"]) / 2,
                                                  rel=1e-9)
    assert fam["rms_error"] < 0.7 * ref1["rms_error"] and tuned0["rms_error"] < ref0["rms_error"]


# -- training seeds -----------------------------------------------------------------------
@pytest.fixture
def seeds_dir(tmp_path, monkeypatch):
    """A models folder with the shipped order-2 seed 0 copied as seeds 0, 3 and 7."""
    d = tmp_path / "models"
    d.mkdir()
    src = models.resolve_model("residual-ppo", 2, 0)
    for s in (3, 7, 0):
        shutil.copy(src, d / f"residual-ppo-order2-seed{s}.zip")
        shutil.copy(src.with_suffix(".json"), d / f"residual-ppo-order2-seed{s}.json")
    monkeypatch.setattr(shipped, "models_dir", lambda: d)
    ev._CACHE.clear()
    yield d
    ev._CACHE.clear()


def test_readers_know_the_seed_naming(seeds_dir):
    assert list(models.shipped_models("residual-ppo", 2)) == [0, 3, 7]
    assert models.shipped_models("residual-ppo", 1) == {}
    assert models.resolve_model("residual-ppo", 2).name == "residual-ppo-order2-seed0.zip"
    assert models.resolve_model("residual-ppo", 2, 7).name == "residual-ppo-order2-seed7.zip"
    with pytest.raises(ValueError, match=r"^train_seed: .*\[0, 3, 7\]"):
        models.resolve_model("residual-ppo", 2, 5)
    with pytest.raises(ValueError, match="^order: no shipped"):
        models.resolve_model("residual-ppo", 1)
    (seeds_dir / "residual-ppo-order2-seed0.zip").unlink()
    assert models.resolve_model("residual-ppo", 2).name == "residual-ppo-order2-seed3.zip"
    assert models.default_seed("residual-ppo", 2) == 3


@pytest.mark.slow
def test_every_shipped_seed_gets_rows_with_its_train_seed(seeds_dir, tmp_path):
    out = tmp_path / "out"
    summary = ev.evaluate(["--policies", "reference", "residual-ppo", "--scenarios", "paper",
                           "--out", str(out), "--workers", "1", "--no-progress", "--no-figure",
                           "--no-pareto"])
    rows = list(csv.DictReader(open(out / "results.csv")))
    got = [(r["policy"], r["train_seed"], r["status"]) for r in rows]
    assert got == [("reference", "", "ok"), ("residual-ppo", "0", "ok"),
                   ("residual-ppo", "3", "ok"), ("residual-ppo", "7", "ok")]
    # copies of one model: the same numbers; three runs of one episode in the summary
    assert len({r["rms_error"] for r in rows[1:]}) == 1
    cell = summary["residual-ppo"]["paper"]
    assert (cell["runs"], cell["episodes"]) == (3, 3)
    # --resume keys rows by train seed too: nothing is run again
    back = ev.read_rows(out / "results.csv")
    assert [r["train_seed"] for r in back] == ["", 0, 3, 7]


# -- summary.json ---------------------------------------------------------------------------
def test_iqm_and_poi_equal_rliables():
    from rliable import metrics

    rng = np.random.default_rng(0)
    for shape in ((1, 1), (1, 7), (5, 1), (5, 6), (3, 9)):
        x = rng.normal(size=shape)
        assert ev.iqm(x)[0] == pytest.approx(metrics.aggregate_iqm(x), rel=1e-12)
        stack = np.stack([x, 2 * x + 1], axis=2)
        assert ev.iqm(stack) == pytest.approx([metrics.aggregate_iqm(x),
                                               metrics.aggregate_iqm(2 * x + 1)], rel=1e-12)
    for sx, sy in (((5, 6), (1, 6)), ((1, 4), (1, 4)), ((4, 3), (5, 3))):
        x = rng.integers(0, 3, size=sx).astype(float)  # ties on purpose
        y = rng.integers(0, 3, size=sy).astype(float)
        assert ev.poi(x, y)[0] == pytest.approx(metrics.probability_of_improvement(x, y))
        assert ev.poi(x, x)[0] == pytest.approx(metrics.probability_of_improvement(x, x))


def test_probability_of_improvement_counts_lower_error_as_better():
    low = np.array([[1.0, 1.0, 1.0]])
    high = np.array([[2.0, 2.0, 2.0]])
    assert ev.improvement(low, high)["value"] == 1.0
    assert ev.improvement(high, low)["value"] == 0.0


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rigor")
    out = tmp / "out"
    summary = ev.evaluate(["--policies", "reference", "consensus", "reference-tuned",
                           "--scenarios", "paper-first-order", "heldout", "--n-seeds", "5",
                           "--tuned", str(tuned_file(tmp)), "--out", str(out), "--workers", "1",
                           "--no-progress", "--no-figure"])
    return out, summary


def test_summary_fields_are_present_and_consistent(small_run):
    out, summary = small_run
    assert json.loads((out / "summary.json").read_text()) == summary
    rows = list(csv.DictReader(open(out / "results.csv")))
    for pol in ("reference", "consensus", "reference-tuned"):
        for scen in ("paper-first-order", "heldout"):
            cell = summary[pol][scen]
            for m in ("rms_error", "effort", "peak_u", "max_error"):
                c = cell[m]
                brief = {"mean", "std", "iqm", "ci_low", "ci_high"}
                assert c["ci_low"] <= c["iqm"] <= c["ci_high"]
                vals = [float(r[m]) for r in rows if r["policy"] == pol and r["scenario"] == scen]
                # summary.json keeps 4 significant digits, results.csv 6
                assert c["mean"] == pytest.approx(np.mean(vals), rel=1e-3)
                assert c["std"] == pytest.approx(np.std(vals), rel=1e-3, abs=1e-9)
                if scen == "paper-first-order":  # one episode: no tails
                    assert set(c) == brief
                    continue
                assert set(c) == brief | {"mean_ci", "median", "median_ci", "p90", "p90_ci",
                                          "max", "max_ci"}
                for stat, want in (("median", np.median(vals)), ("p90", np.quantile(vals, 0.9)),
                                   ("max", np.max(vals))):
                    assert c[stat] == pytest.approx(want, rel=1e-3)
                    assert c[f"{stat}_ci"][0] <= c[stat] <= c[f"{stat}_ci"][1]
                assert c["mean_ci"][0] <= c["mean"] <= c["mean_ci"][1]
            rate = cell["divergence_rate"]
            assert rate["value"] == 0.0 and rate["ci_low"] == rate["ci_high"] == 0.0
            assert cell["runs"] == 1  # deterministic controllers: one run
        assert summary[pol]["heldout"]["episodes"] == 5
    held = summary["reference"]["heldout"]["rms_error"]
    assert held["ci_low"] < held["ci_high"]  # from the episodes' spread
    one = summary["reference"]["paper-first-order"]["rms_error"]
    assert one["ci_low"] == one["iqm"] == one["ci_high"]  # one episode, one run
    tuned = summary["reference-tuned"]["heldout"]
    assert tuned["poi_over_reference"]["value"] == 1.0  # k = 8 beats k = 0.5 on every draw
    # the opponents are reference and the tuned policies; the ablations and consensus are not
    assert summary["paired"]["reference-tuned/reference"]["heldout"]["rms_error"]["poi"] == 1.0
    assert not any(k.endswith("/consensus") for k in summary["paired"])
    assert "poi_over_reference-tuned" not in summary["consensus"]["heldout"]
    assert ("poi_over_reference-tuned" not in tuned
            and "poi_over_reference" not in summary["reference"]["heldout"])


def test_summary_is_deterministic(small_run):
    out, summary = small_run
    rows = ev.read_rows(out / "results.csv")
    again = ev.summarise(rows)
    assert ev.summarise(rows) == again  # a fixed bootstrap seed: the same intervals
    cell, live = (again["reference"]["heldout"]["rms_error"],
                  summary["reference"]["heldout"]["rms_error"])

    def flat(c):
        return {k: v for k, v in c.items() if not isinstance(v, list)} | \
            {f"{k}{i}": x for k, v in c.items() if isinstance(v, list) for i, x in enumerate(v)}

    assert flat(cell) == pytest.approx(flat(live), rel=1e-3)  # 4 digits of 6-digit rows


def test_outputs_include_rliable_and_pareto_figures(small_run):
    out, _ = small_run
    for name in ("iqm_ci.png", "performance_profile.png", "pareto.png", "pareto.csv"):
        assert (out / name).stat().st_size > 1000 or name == "pareto.csv", name


# -- the Pareto front -----------------------------------------------------------------------
def test_pareto_csv_one_row_per_k_and_effort_grows_with_k(small_run):
    out, _ = small_run
    rows = list(csv.DictReader(open(out / "pareto.csv")))
    for scen in ("paper-first-order", "heldout"):
        mine = [r for r in rows if r["scenario"] == scen and r["front"] == "k-sweep"]
        assert [float(r["k"]) for r in mine] == pytest.approx(ev.PARETO_KS, rel=1e-5)
        assert {r["episodes"] for r in mine} == {"1" if scen == "paper-first-order" else "5"}
    # a behaviour check: on the paper scenario a larger k costs effort and buys accuracy
    sweep = ev.pareto_sweep(["paper"], 1, ks=(1.0, 4.0, 16.0, 64.0), tuned=False)
    effort = [r["effort"] for r in sweep]
    rms = [r["rms_error"] for r in sweep]
    assert effort == sorted(effort) and effort[-1] > 1.5 * effort[0]
    assert rms == sorted(rms, reverse=True) and rms[-1] < 0.2 * rms[0]
    peak = [r["peak_u"] for r in sweep]
    assert peak[-1] > 4 * peak[0]


def test_pareto_point_at_the_paper_gain_is_the_reference_row(small_run):
    out, _ = small_run
    rows = list(csv.DictReader(open(out / "results.csv")))
    par = list(csv.DictReader(open(out / "pareto.csv")))
    for scen in ("paper-first-order", "heldout"):
        ref = [float(r["rms_error"]) for r in rows
               if r["policy"] == "reference" and r["scenario"] == scen]
        at = [r for r in par if r["scenario"] == scen and r["front"] == "k-sweep"
              and float(r["k"]) == 0.5][0]
        assert float(at["rms_error"]) == pytest.approx(np.mean(ref), rel=1e-5)


# -- Ray ------------------------------------------------------------------------------------
def test_ray_flag_without_ray_is_a_one_line_error(tmp_path, monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(SystemExit) as exc:
        ev.evaluate(["--ray", "--policies", "reference", "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip() == \
        "lfdo-eval: error: ray: Ray is not installed; pip install .[sweep]"


# -- batched learned episodes -------------------------------------------------------------------
@pytest.mark.slow
def test_learned_episodes_in_lockstep_equal_the_single_ones():
    jobs = [ev.Job("residual-ppo", "heldout", 0, 0), ev.Job("residual-ppo", "ood-large", 1, 0),
            ev.Job("residual-ppo", "paper", 0, 0)]
    together = ev.run_group(jobs)
    alone = [ev.run_episode(j) for j in jobs]
    for a, b in zip(together, alone, strict=False):
        assert a["status"] == b["status"] == "ok"
        for c in ev.COLUMNS:
            if isinstance(b[c], float):
                # one torch call over all episodes' followers: float32 sums may round
                # differently with the batch size, nothing more
                assert a[c] == pytest.approx(b[c], rel=1e-6), c
            else:
                assert a[c] == b[c], c
    assert together[1]["n_followers"] == 10 and together[0]["n_followers"] == 5


def test_group_jobs_puts_the_episodes_of_one_env_together():
    jobs = [ev.Job("reference", "heldout", 0), ev.Job("residual-ppo", "heldout", 0, 0),
            ev.Job("residual-ppo", "paper", 0, 0), ev.Job("residual-ppo", "heldout", 0, 1),
            ev.Job("residual-ppo", "paper-first-order", 0, 0)]
    groups = ev.group_jobs(jobs)
    # the episodes that share a batched env: one scenario, controller and env options (both
    # training seeds of residual-ppo on heldout), learned ones first
    assert [tuple(j.key for j in g) for g in groups] == [
        (jobs[1].key, jobs[3].key), (jobs[2].key,), (jobs[4].key,), (jobs[0].key,)]
    assert sorted(j.key for g in groups for j in g) == sorted(j.key for j in jobs)


def test_a_model_path_counts_as_one_training_seed(tmp_path):
    src = models.resolve_model("residual-ppo", 2, 0)
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(src, run / "model.zip")
    cfg = json.loads(src.with_suffix(".json").read_text())
    cfg["args"]["seed"] = 11
    (run / "config.json").write_text(json.dumps(cfg))
    assert ev.train_seeds(str(run / "model.zip"), 2) == [11]
    assert ev.train_seeds("residual-ppo", 2) == list(models.shipped_models("residual-ppo", 2))


def test_without_rliable_lfdo_eval_stops_before_any_episode(tmp_path, monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "rliable", None)
    with pytest.raises(SystemExit) as exc:
        ev.evaluate(["--policies", "reference", "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip() == (
        "lfdo-eval: error: rliable is not installed "
        "(summary.json's intervals need it); pip install .[eval]")
    assert not (tmp_path / "o" / "results.csv").exists()
