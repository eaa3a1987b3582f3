"""The codebase is ruff-clean under pyproject.toml's [tool.ruff] settings (ruff is in the
test extra, at the version of the pre-commit hook)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.integration  # runs another tool: ruff
def test_ruff_check_reports_nothing():
    pytest.importorskip("ruff", reason="needs ruff (the test extra)")
    res = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "."], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]
