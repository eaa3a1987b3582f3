"""The README's Pareto figure from a finished ``lfdo-eval`` run: the ``paper`` and
``heldout`` panels of its ``pareto.png`` (the full figure has every scenario).

    lfdo-eval && python examples/readme_figures.py results   # -> docs/img/pareto.png
"""

import csv
import json
import sys
from pathlib import Path

from lfdo_env import plotting

SCENARIOS = ("paper", "heldout")


def main(run: str = "results", out: str = "docs/img/pareto.png") -> None:
    run = Path(run)
    with open(run / "pareto.csv", newline="") as fh:
        sweep = [r for r in csv.DictReader(fh) if r["scenario"] in SCENARIOS]
    for r in sweep:  # the csv's numbers as numbers, as lfdo-eval hands them over
        for k, v in r.items():
            try:
                r[k] = float(v)
            except ValueError:
                pass
    summary = json.loads((run / "summary.json").read_text())
    points = {sc: {p: summary[p][sc] for p in summary if sc in summary[p]} for sc in SCENARIOS}
    plotting.pareto_figure(sweep, points, out, dpi=80)
    print("wrote", out)


if __name__ == "__main__":
    main(*sys.argv[1:])
