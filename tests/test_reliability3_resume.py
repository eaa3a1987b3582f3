"""lfdo-eval --resume keeps only the rows of the plan it resumes, and only values an episode
can have; one --out holds one split; a --model path never becomes a spreadsheet formula in
results.csv."""

import csv
import io
import json
import shutil

import pytest

pytest.importorskip("rliable", reason="needs rliable (the eval extra)")
pytestmark = pytest.mark.integration
from lfdo_env.baselines import evaluate as ev  # noqa: E402

QUICK = ["--workers", "1", "--no-progress", "--no-figure", "--no-pareto"]
PLAN = ["--policies", "reference", "--scenarios", "paper-first-order", "heldout", "--n-seeds",
        "1", "--split", "dev"] + QUICK


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """An uninterrupted run of PLAN: two reference episodes (paper-first-order, heldout)."""
    out = tmp_path_factory.mktemp("finished") / "res"
    ev.evaluate(PLAN + ["--out", str(out)])
    return out


def _copy(finished, tmp_path):
    out = tmp_path / "res"
    shutil.copytree(finished, out)
    return out


def _read(path) -> list:
    return list(csv.DictReader(open(path, newline="")))


def _write(path, rows: list) -> None:
    buf = io.StringIO()
    wr = csv.DictWriter(buf, fieldnames=ev.COLUMNS)
    wr.writeheader()
    wr.writerows(rows)
    path.write_text(buf.getvalue(), newline="")


def _eval_exit(argv, capsys) -> tuple:
    with pytest.raises(SystemExit) as exc:
        ev.main(argv)
    return exc.value.code, capsys.readouterr().err.strip().splitlines()


def test_resuming_another_splits_out_is_refused(finished, tmp_path, capsys):
    out = _copy(finished, tmp_path)
    before = (out / "results.csv").read_bytes()
    argv = [a if a != "dev" else "test" for a in PLAN] + ["--resume", "--out", str(out)]
    code, err = _eval_exit(argv, capsys)
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith("lfdo-eval: error: resume:"), err
    assert "'dev'" in err[0] and "--split test" in err[0], err
    assert (out / "results.csv").read_bytes() == before


def test_resume_drops_rows_outside_its_plan(finished, tmp_path, capsys):
    out = _copy(finished, tmp_path)
    whole = (out / "results.csv").read_text()
    rows = _read(out / "results.csv")
    fixed, fam = rows
    ghosts = [{**fixed, "policy": "ghost"},  # a policy not requested (and learned: paired)
              {**fam, "seed": "5"},  # a seed beyond --n-seeds
              {**fam, "train_seed": "3"},  # a training seed the controller has not
              {**fam, "horizon": "2"}]  # another horizon
    _write(out / "results.csv", rows + ghosts)
    summary = ev.evaluate(PLAN + ["--resume", "--out", str(out)])
    printed = capsys.readouterr().out
    assert "dropped 4 rows" in printed and "resuming: 2 of 2 episodes" in printed
    assert (out / "results.csv").read_text() == whole
    saved = json.loads((out / "summary.json").read_text())
    for s in (summary, saved):
        assert "ghost" not in s and not any("ghost" in k for k in s["paired"])
        assert s["reference"]["heldout"]["episodes"] == 1
        assert s["meta"]["split"] == ["dev"]


@pytest.mark.parametrize("damage", ["huge", "negative", "nan", "rms_above_max", "forged_skip",
                                    "diverged_flag", "late_window"])
def test_resume_reruns_a_row_no_episode_could_have(finished, tmp_path, capsys, damage):
    out = _copy(finished, tmp_path)
    whole = (out / "results.csv").read_text()
    rows = _read(out / "results.csv")
    r = rows[1]  # heldout, seed 0
    r.update({"huge": {"rms_error": "1e300", "max_error": "1e300"},
              "negative": {"rms_error": "-5"},
              "nan": {"u0_est_error": "inf"},
              "rms_above_max": {"rms_error": str(2 * float(r["max_error"]))},
              "forged_skip": {"status": "no tuned gains for order 2"},
              "diverged_flag": {"diverged": "True"},
              "late_window": {"window": "T-2T"}}[damage])
    _write(out / "results.csv", rows)
    ev.evaluate(PLAN + ["--resume", "--out", str(out)])
    assert "resuming: 1 of 2 episodes" in capsys.readouterr().out
    assert (out / "results.csv").read_text() == whole  # that episode ran again


def test_a_model_path_a_spreadsheet_reads_as_a_formula_is_refused(tmp_path, capsys):
    code, err = _eval_exit(["--model", "=2+5+cmd|'calc'!A0", "--out", str(tmp_path / "res")]
                           + QUICK, capsys)
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith("lfdo-eval: error: model:") and "formula" in err[0], err
    assert not (tmp_path / "res").exists()
