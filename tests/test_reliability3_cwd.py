"""Tests run in a scratch working directory (tests/conftest.py's autouse ``_scratch_cwd``):
the README's ``lfdo-eval`` writes ``results/`` into the user's working directory, and a
test that validated lfdo-eval's default ``--out results`` there failed after it (``out:
'results' is not empty``). No test depends on that directory or writes into it."""

import subprocess
import sys
from pathlib import Path

import pytest


def test_every_test_starts_in_an_empty_scratch_directory(tmp_path_factory):
    cwd = Path.cwd().resolve()
    assert cwd.is_relative_to(tmp_path_factory.getbasetemp().resolve())
    assert list(cwd.iterdir()) == []


def test_lfdo_evals_default_out_is_checked_where_the_test_runs():
    pytest.importorskip("rliable", reason="lfdo-eval needs rliable (the eval extra)")
    from lfdo_env.baselines import evaluate as ev

    args = ev.parse_args(["--suite", "robustness", "--policies", "reference"])
    assert args.out == "results"  # relative: the working directory's
    ev.validate(args)  # refuses a non-empty results/
    assert Path.cwd() / "results" == Path(args.out).resolve()  # this test's, not the user's


def test_these_tests_pass_beside_a_results_folder_of_the_users(tmp_path):
    user = tmp_path / "user"
    (user / "results").mkdir(parents=True)
    (user / "results" / "results.csv").write_text("policy,scenario\n")
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          "--basetemp", str(tmp_path / "basetemp"), str(Path(__file__)), "-k",
                          "not beside_a_results_folder"],
                         cwd=user, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
    assert [p.relative_to(user).as_posix() for p in sorted(user.rglob("*"))] == [
        "results", "results/results.csv"]
    assert (user / "results" / "results.csv").read_text() == "policy,scenario\n"
