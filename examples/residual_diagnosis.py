"""Where the residuals on the paper's controller lose: weak actuators.

    python examples/residual_diagnosis.py measure [--seeds 100]  # docs/data/pilots/gain_*.json
    python examples/residual_diagnosis.py render [--check]       # its block in docs/pilots.md

On the test split ``residual-ppo`` and ``residual-ppo-robust`` improve the paper's controller
on most robustness families and make it worse on ``uncertain-gain`` and ``compound``
(docs/results.md), the two families whose followers' actuators deliver only ``g_i u_i``
with ``g_i < 1``. ``measure`` asks, on development seeds only (``DEV_SEEDS[:n]``, what
``lfdo-eval --split dev`` plays), whether the loss follows the gain: it runs
``lfdo-eval --policies reference residual-ppo residual-ppo-robust --scenarios
uncertain-gain compound --split dev``, draws each episode's scenario again to read its
actuator gains, and groups the episodes by their mean gain. Per group and policy: the
episodes, the median over episodes of the residual's RMS error (mean over its training
seeds) over the base's, the share of episodes it makes worse, and the ratio of the mean
RMS errors; and, over all episodes of a family, the correlation of the log ratio with the
mean gain. Nothing here reads a test seed or decides anything: it describes the shipped
models.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "docs" / "data" / "pilots" / "gain_diagnosis.json"
PAGE = ROOT / "docs" / "pilots.md"
BEGIN, END = "<!-- gain-diagnosis:begin -->", "<!-- gain-diagnosis:end -->"
FAMILIES = ("uncertain-gain", "compound")
BASE = "reference"
RESIDUALS = ("residual-ppo", "residual-ppo-robust")
EDGES = (0.3, 0.5, 0.6, 0.7, 0.8, 1.0)
"""Bins of an episode's mean actuator gain (``uncertain-gain`` draws U(0.3, 1) per follower,
``compound`` U(0.3, 0.65))."""


def _command(seeds: int, out: str) -> list:
    return ["lfdo-eval", "--policies", BASE, *RESIDUALS, "--scenarios", *FAMILIES,
            "--split", "dev", "--n-seeds", str(seeds), "--out", out, "--no-progress"]


def episode_gains(family: str, seeds: int) -> list:
    """The mean actuator gain of each of the first ``seeds`` dev episodes of ``family``, as
    ``lfdo-eval --split dev`` draws them."""
    from lfdo_env.baselines.evaluation.jobs import episode_seed, make_eval_env

    env = make_eval_env(family)
    out = []
    for k in range(seeds):
        env.reset(seed=episode_seed(family, k, "dev"))
        out.append(float(np.mean(env.scenario.input_gain_vec)))
    return out


def summarise(gain, base, residual, edges=EDGES) -> dict:
    """Per bin of ``gain`` (episodes' mean gains) and over all: the residual's per-episode
    RMS ``residual`` against ``base``, paired by position."""
    gain, base, residual = (np.asarray(a, float) for a in (gain, base, residual))
    ratio = residual / base
    bins = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (gain >= lo) & ((gain < hi) if hi < edges[-1] else (gain <= hi))
        n = int(sel.sum())
        bins.append({"gain": [lo, hi], "episodes": n,
                     "median_ratio": float(np.median(ratio[sel])) if n else None,
                     "worse": float((ratio[sel] > 1).mean()) if n else None,
                     "ratio_of_means": float(residual[sel].mean() / base[sel].mean())
                     if n else None})
    return {"bins": bins, "episodes": int(len(gain)),
            "ratio_of_means": float(residual.mean() / base.mean()),
            "corr_log_ratio_gain": float(np.corrcoef(np.log(ratio), gain)[0, 1])}


def _rms(rows: list, policy: str, family: str, seeds: int) -> list:
    """Per episode ``0 .. seeds - 1``: ``policy``'s RMS error on ``family`` (the mean over
    its training seeds), from lfdo-eval's rows."""
    per: dict = {}
    for r in rows:
        if r["policy"] == policy and r["scenario"] == family:
            per.setdefault(int(r["seed"]), []).append(float(r["rms_error"]))
    return [float(np.mean(per[k])) for k in range(seeds)]


def measure(seeds: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = _command(seeds, tmp)
        subprocess.run([sys.executable, "-m", "lfdo_env.baselines.evaluate", *cmd[1:]],
                       check=True, stdout=subprocess.DEVNULL)
        with open(Path(tmp) / "results.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
    out = {"command": " ".join(cmd[:-3] + ["--out", "OUT"]), "seeds": f"DEV_SEEDS[:{seeds}]",
           "base": BASE, "families": {}}
    for fam in FAMILIES:
        gains = episode_gains(fam, seeds)
        base = _rms(rows, BASE, fam, seeds)
        out["families"][fam] = {p: summarise(gains, base, _rms(rows, p, fam, seeds))
                                for p in RESIDUALS}
    DATA.parent.mkdir(parents=True, exist_ok=True)
    DATA.write_text(json.dumps(out, indent=1) + "\n")
    return out


def _g(x, fmt=".2f") -> str:
    return "" if x is None else format(x, fmt)


def render_block(res: dict) -> str:
    lines = [BEGIN, "<!-- Generated by examples/residual_diagnosis.py from "
             "docs/data/pilots/gain_diagnosis.json; do not edit by hand. -->", "",
             f"`python examples/residual_diagnosis.py measure` on `{res['seeds']}` "
             f"(development seeds): `{res['command']}`. Per episode, the residual's RMS error "
             f"(mean over its training seeds) over `{res['base']}`'s on the same episode, "
             "grouped by the episode's mean actuator gain.", ""]
    for fam, per in res["families"].items():
        lines += [f"`{fam}`:", "",
                  "| policy | mean gain | episodes | median ratio | worse | ratio of means |",
                  "|---|---|---|---|---|---|"]
        for p, s in per.items():
            for b in s["bins"]:
                if b["episodes"]:
                    lo, hi = b["gain"]
                    lines.append(f"| `{p}` | {lo:g}-{hi:g} | {b['episodes']} | "
                                 f"{_g(b['median_ratio'])} | {_g(b['worse'], '.0%')} | "
                                 f"{_g(b['ratio_of_means'])} |")
            lines.append(f"| `{p}` | all | {s['episodes']} | | | {s['ratio_of_means']:.2f} "
                         f"(correlation of the log ratio with the gain "
                         f"{s['corr_log_ratio_gain']:.2f}) |")
        lines.append("")
    return "\n".join(lines) + END


def render(check: bool) -> int:
    sys.path.insert(0, str(ROOT / "docs"))
    from _blocks import write_or_check

    block = render_block(json.loads(DATA.read_text()))
    return write_or_check(PAGE, BEGIN, END, block, check,
                          "../examples/residual_diagnosis.py render")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=("measure", "render"))
    p.add_argument("--seeds", type=int, default=100)
    p.add_argument("--check", action="store_true", help="render: exit 1 if the page is stale")
    a = p.parse_args(argv)
    if a.what == "measure":
        measure(a.seeds)
        return render(False)
    return render(a.check)


if __name__ == "__main__":
    raise SystemExit(main())
