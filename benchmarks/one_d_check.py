"""Does the tuning dominate a one-dimensional sweep? On fresh episodes that no decision
read, for every budget of the paper controller's shipped front, the best ``k`` alone (the
other gains at the paper's values) within that budget against the shipped tuned point.

    python benchmarks/one_d_check.py                 # both orders, 32 episodes
    python benchmarks/one_d_check.py --orders 2 --n-seeds 64

Episodes: the ``heldout`` family (drawn on the paper base of each order) at the first
``--n-seeds`` sealed test seeds, ``TEST_SEEDS`` (``lfdo_env.envs.families`` once the
protocol branch is merged; until then the same range, ``7e6 .. 7e6 + 1e4``, from
``lfdo_env.envs.families.TEST_SEEDS``). This script is the only reader of those seeds
in the tuning code, and nothing reads its output back: if a 1-D point wins somewhere, the
tuner is fixed on dev seeds (more trials, other initial points), never by looking here.

The 1-D sweep: ``k`` every quarter octave over the tuner's box (order 2: 0.25..1024,
order 1: 0.25..128), each at the search's substeps rule (1, then 4 and 16 while an
episode diverges), its budget measured on these same episodes (which favours the sweep:
it is picked on the check's own episodes). A budget's 1-D point is the least mean RMS
among the ks within ``ratio x`` the paper gains' metric on these episodes. The tuned
point runs at its shipped substeps; its own metric ratio on these episodes is printed
beside it. Exit status 1 when a 1-D point has the lower mean RMS.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor

from lfdo_env.baselines import tuning

FAMILY = "heldout"


def test_seeds(n: int) -> list:
    from lfdo_env.envs import families

    return list(families.TEST_SEEDS[:n])


def _score(job):
    order, params, seeds, substeps = job
    sc = tuning.score("reference", order, params, seeds, FAMILY, substeps=substeps,
                      allow_test=True)
    return tuning.public(sc)


def check(order: int, n_seeds: int, path=None, workers: int = 2) -> list:
    from lfdo_env.classical import tuned_policies

    seeds = test_seeds(n_seeds)
    top = tuning.SPACES[("reference", order)]["k"][1]
    ks = [2.0 ** (j / 4) for j in range(-8, 200) if 2.0 ** (j / 4) <= top * (1 + 1e-9)]
    paper = tuning.paper_params("reference", order)
    picks = {name: e for name, e in tuned_policies(path).items()
             if e["design"] == "reference" and e["family"] == "train"
             and str(order) in e["orders"]}
    jobs = [(order, paper, seeds, 1)] + [(order, {**paper, "k": k}, seeds, None) for k in ks]
    jobs += [(order, e["orders"][str(order)]["params"], seeds,
              e["orders"][str(order)]["substeps"]) for e in picks.values()]
    with ProcessPoolExecutor(workers) as pool:
        res = list(pool.map(_score, jobs))
    ref, line, tuned = res[0], res[1:1 + len(ks)], res[1 + len(ks):]
    out = []
    for (name, e), t in zip(picks.items(), tuned, strict=True):
        b = e["budget"]
        ok = [(r["rms"], k) for k, r in zip(ks, line, strict=True) if not r["diverged"]
              and (b["metric"] is None or r[tuning.METRICS[b["metric"]]]
                   <= b["ratio"] * ref[tuning.METRICS[b["metric"]]])]
        best = min(ok) if ok else (math.inf, None)
        ratio = (None if b["metric"] is None else
                 t[tuning.METRICS[b["metric"]]] / ref[tuning.METRICS[b["metric"]]])
        out.append({"order": order, "policy": name, "budget": b["name"],
                    "tuned_rms": t["rms"], "tuned_ratio": ratio, "one_d_rms": best[0],
                    "one_d_k": best[1], "paper_rms": ref["rms"],
                    "tuned_wins": t["rms"] <= best[0], "n_seeds": n_seeds})
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--orders", type=int, nargs="+", default=[2, 1], choices=(1, 2))
    p.add_argument("--n-seeds", type=int, default=32)
    p.add_argument("--json", default=None, help="classical-tuned.json (default: shipped)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default=None, help="also write the rows as JSON here")
    args = p.parse_args(argv)
    rows = []
    for order in args.orders:
        rows += check(order, args.n_seeds, args.json, args.workers)
    print(f"{FAMILY}, first {args.n_seeds} test seeds; mean RMS (budget metric ratio on "
          "these episodes)")
    print(f"{'order':>5} {'policy':28s} {'tuned rms':>10} {'ratio':>7} {'1-D rms':>9} "
          f"{'1-D k':>8}  result")
    for r in rows:
        ratio = "" if r["tuned_ratio"] is None else f"{r['tuned_ratio']:.3f}"
        k = "-" if r["one_d_k"] is None else f"{r['one_d_k']:.4g}"
        print(f"{r['order']:>5} {r['policy']:28s} {r['tuned_rms']:10.4g} {ratio:>7} "
              f"{r['one_d_rms']:9.4g} {k:>8}  "
              f"{'tuned wins' if r['tuned_wins'] else '1-D WINS'}")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(rows, fh, indent=2)
    lost = [r for r in rows if not r["tuned_wins"]]
    print(f"{len(rows) - len(lost)}/{len(rows)} budgets: the tuned point beats every single-k "
          "point within its budget")
    return 1 if lost else 0


if __name__ == "__main__":
    sys.exit(main())
