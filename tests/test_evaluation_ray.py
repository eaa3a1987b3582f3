"""``lfdo-eval --ray``: the episodes on a local in-process Ray give the process pool's rows.
Skipped where Ray is not installed (it comes with the ``sweep`` extra)."""

import csv

import pytest

from lfdo_env.baselines import evaluate as ev

pytest.importorskip("ray", reason="needs Ray (the sweep extra; CI: its own venv)")
pytest.importorskip("rliable", reason="needs rliable (the eval extra)")
pytestmark = pytest.mark.integration


def test_ray_rows_equal_the_pool_rows(tmp_path):
    gains = ((1, 4.0, 1.0, 1.0), (2, 8.0, 1.0, 1.0))
    jobs = [ev.Job("reference", "paper-first-order", 0), ev.Job("reference", "heldout", 1),
            ev.Job("reference-tuned", "heldout", 0, gains=gains),
            ev.Job("residual-ppo", "heldout", 0, 0), ev.Job("residual-ppo", "heldout", 1, 0),
            ev.Job(str(tmp_path / "gone.zip"), "paper", 0)]  # an error row, the same on both
    pool = ev.run_jobs(jobs, workers=2, progress=False)
    seen = []
    ray_rows = ev.run_jobs(jobs, workers=2, progress=False, on_row=seen.append,
                           ray_address="local")
    assert [ev._csv_row(r) for r in ray_rows] == [ev._csv_row(r) for r in pool]
    assert sorted(map(ev.row_key, seen)) == sorted(k for j in jobs for k in j.row_keys())
    assert [r["status"] for r in pool][:5] == ["ok"] * 5
    assert pool[5]["status"].startswith("error")


def test_lfdo_eval_ray_writes_the_same_results_csv(tmp_path):
    common = ["--policies", "reference", "no-f0-observer", "--scenarios", "paper-first-order",
              "heldout", "--n-seeds", "2", "--workers", "2", "--no-progress", "--no-figure",
              "--no-pareto"]
    ev.evaluate(common + ["--out", str(tmp_path / "pool")])
    ev.evaluate(common + ["--out", str(tmp_path / "ray"), "--ray"])
    a = list(csv.DictReader(open(tmp_path / "pool" / "results.csv")))
    b = list(csv.DictReader(open(tmp_path / "ray" / "results.csv")))
    assert a == b and len(a) == 6
