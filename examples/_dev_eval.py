"""How the calibration and diagnosis examples run ``lfdo-eval`` on development seeds."""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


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


def episode_rms(rows: list, policy: str, family: str) -> dict:
    """Episode index -> ``policy``'s RMS error on ``family`` (the mean over its training
    seeds), from the rows of lfdo-eval's ``results.csv``."""
    per: dict = {}
    for r in rows:
        if r["policy"] == policy and r["scenario"] == family:
            per.setdefault(int(r["seed"]), []).append(float(r["rms_error"]))
    return {k: float(np.mean(v)) for k, v in per.items()}


def measure_or_render(doc: str, measures: dict, render, seeds: int, argv=None) -> int:
    """The command line of a dev-data example: ``WHAT [--seeds N] [--check]``. ``WHAT`` is
    a key of ``measures`` (``measures[WHAT](N)`` writes its data on the first N dev
    episodes, then ``render(False)`` writes the page) or ``render`` (``render(check)``:
    with ``--check`` exit 1 if the page is stale). ``doc``'s first line describes it."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("what", choices=(*measures, "render"))
    p.add_argument("--seeds", type=int, default=seeds)
    p.add_argument("--check", action="store_true", help="render: exit 1 if the page is stale")
    a = p.parse_args(argv)
    if a.seeds < 1:
        p.error(f"--seeds: expected a positive number of dev episodes, got {a.seeds}")
    if a.what in measures:
        measures[a.what](a.seeds)
        return render(False)
    return render(a.check)
