"""How the calibration and diagnosis examples run ``lfdo-eval`` on development seeds."""

from __future__ import annotations

import csv
import subprocess
import sys
import tempfile
from pathlib import Path


def dev_eval(args: list) -> tuple:
    """Run ``lfdo-eval ARGS --out TMP --no-progress`` in a subprocess (``ARGS`` must hold
    ``--split dev``: these scripts never read the test split) and return ``(command,
    rows)``: the command as a page shows it (``--out OUT``) and the rows of its
    ``results.csv``."""
    if "--split" not in args or args[args.index("--split") + 1] != "dev":
        raise ValueError("dev_eval: the arguments must hold --split dev")
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-m", "lfdo_env.baselines.evaluate", *args, "--out",
                        tmp, "--no-progress"], check=True, stdout=subprocess.DEVNULL)
        with open(Path(tmp) / "results.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
    return " ".join(["lfdo-eval", *args, "--out", "OUT"]), rows
