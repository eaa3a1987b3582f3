"""Robustness axes (docs/model.md, "Robustness axes"): the adaptive gain under noise, the
remedy's figure, and the paper controller's noise / delay / gain margins.

    python examples/robustness_axes.py gain      # d_i over 2000 s for a few noise levels
    python examples/robustness_axes.py figure    # docs/img/adaptive_gain_noise.png
    python examples/robustness_axes.py margins   # reference controller on train + each axis
    python examples/robustness_axes.py families  # reference on train / noisy / delayed / ...
    python examples/robustness_axes.py tuned     # the same at the tuned gains
    python examples/robustness_axes.py switched-gain  # rising k on switching digraphs
"""

from __future__ import annotations

import sys

import numpy as np

import lfdo_env as L
from lfdo_env.core.simulate import record
from lfdo_env.core.system import Batch, instantiate
from lfdo_env.envs.families import get_family

FIRST = "paper-first-order"
LONG = dict(duration=2000.0, dt=0.1)


def gain_growth() -> None:
    print("max_i d_i(t), paper first-order scenario, dt=0.1, semi-implicit, noise on every "
          "channel")
    print(f"{'noise':>6} {'remedy':>16} "
          + " ".join(f"{f't={t:.0f}':>8}" for t in (250, 500, 1000, 1500, 2000)))
    for std in (0.0, 0.05, 0.2, 1.0):
        for label, kw in (("none", {}), ("leak 0.05", dict(gain_leak=0.05)),
                          ("dead zone 0.3", dict(gain_dead_zone=0.3)),
                          ("dead zone 1.5", dict(gain_dead_zone=1.5))):
            if std == 0.0 and kw:
                continue
            tr = L.simulate(FIRST, noise_std=std, seed=0, **LONG, **kw)
            d = tr.estimates["gain"].max(axis=(1, 2))
            vals = [d[int(round(t / 0.1))] for t in (250, 500, 1000, 1500, 2000)]
            err = np.sqrt(np.mean(tr.tracking_error[len(tr.t) // 2:] ** 2))
            print(f"{std:6.2f} {label:>16} " + " ".join(f"{v:8.3f}" for v in vals)
                  + f"   rms err (2nd half) {err:.4f}")


def figure(path: str = "docs/img/adaptive_gain_noise.png") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    std = 0.2
    runs = [("no noise", dict()), (f"noise {std}", dict(noise_std=std)),
            (f"noise {std}, leak 0.05", dict(noise_std=std, gain_leak=0.05)),
            (f"noise {std}, dead zone 1.5", dict(noise_std=std, gain_dead_zone=1.5))]
    fig, ax = plt.subplots(1, 2, figsize=(8, 2.8), dpi=80)
    for label, kw in runs:
        tr = L.simulate(FIRST, seed=0, **LONG, **kw)
        ax[0].plot(tr.t, tr.estimates["gain"].max(axis=(1, 2)), label=label, lw=1)
        k = 1000  # RMS over consecutive 100 s windows (the leader oscillates: 20 s period)
        sq = (tr.tracking_error[1:] ** 2).mean(axis=(1, 2))
        win = np.sqrt(sq[: len(sq) // k * k].reshape(-1, k).mean(axis=1))
        ax[1].step(100.0 * np.arange(1, len(win) + 1), win, where="pre", lw=1)
    ax[0].set(xlabel="t (s)", ylabel="max_i d_i", title="adaptive gain")
    ax[1].set(xlabel="t (s)", ylabel="RMS |x_i - x_0| per 100 s", title="tracking error")
    ax[0].legend(fontsize=7)
    fig.suptitle("paper first-order scenario, 2000 s, semi-implicit, dt = 0.1", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    print("wrote", path)


def _reference(family, order, over, seeds):
    base = L.get_scenario("paper" if order == 2 else FIRST)
    insts = []
    for sd in seeds:
        rng = np.random.default_rng(sd)
        sc = get_family(family).sample(rng, base)
        if over:
            sc = sc.replace(**over)
        insts.append(instantiate(sc, rng))
    trs = record(Batch(insts), base.n_steps)
    div = sum(t.diverged for t in trs)
    err = [np.sqrt(np.mean(t.tracking_error[len(t.t) // 2:] ** 2)) for t in trs if not t.diverged]
    return div, (float(np.mean(err)) if err else float("nan"))


def margins(seeds=range(20)) -> None:
    print(f"reference controller (k=0.5, l=1), train family, {len(seeds)} seeds, 100 s; "
          "RMS tracking error over the 2nd half (mean over non-diverged), diverged count")
    sweeps = [("noise_std", [0.0, 1.0, 3.0, 6.0, 10.0, 20.0, 50.0]),
              ("delay (steps of dt=0.05)", [1, 2, 4, 8, 16, 40, 160]),
              ("packet_loss", [0.3, 0.6, 0.9, 0.99]),
              ("input_gain (all followers)", [0.3, 0.35, 0.4, 0.45, 0.5, 2.0])]
    for order in (2, 1):
        for name, values in sweeps:
            for v in values:
                key = name.split()[0]
                over = {key: v * 0.05 if key == "delay" else v}
                div, err = _reference("train", order, over, seeds)
                print(f"order {order}  {name:28s} {v:8g}: rms {err:10.3f}  "
                      f"diverged {div}/{len(seeds)}")


ROBUST = ("train", "noisy", "delayed", "switching", "directed", "uncertain-gain", "hard")


def families(seeds=range(1_000_000, 1_000_020), gains=None) -> None:
    """The reference on each family; ``gains`` (e.g. the tuned k, l, tau per order)."""
    print(f"reference controller on each family, {len(seeds)} held-out seeds, 100 s"
          + (f", gains {gains}" if gains else ", paper gains"))
    for order in (2, 1):
        over = (gains or {}).get(order, {})
        for fam in ROBUST:
            div, err = _reference(fam, order, over, seeds)
            print(f"order {order}  {fam:15s} rms {err:8.3f}  diverged {div}/{len(seeds)}")


def switched_gain(seeds=range(1_000_000, 1_000_010)) -> None:
    """The reference at rising k on directed graphs that switch (the hard family's graphs,
    no other axis). At the tuned gains directed graphs alone (family ``directed``) and
    undirected switching (``switching``) never diverged; together they do."""
    from lfdo_env.envs.families import FAMILIES, Family

    FAMILIES["_directed-switching"] = Family("_directed-switching", directed=True, switching=3)
    try:
        print(f"reference on directed + switching graphs, {len(seeds)} held-out seeds, 100 s; "
              "l = 8, tau = 10 (the tuned ones)")
        for k in (0.5, 2.0, 5.0, 10.0, 19.03):
            div, err = _reference("_directed-switching", 2, {"k": k, "l": 8.0, "tau": 10.0}, seeds)
            print(f"k {k:6.2f}: rms {err:8.3f}  diverged {div}/{len(seeds)}")
    finally:
        del FAMILIES["_directed-switching"]


def tuned_families() -> None:
    import json
    from pathlib import Path

    cfg = json.loads(
        (Path(__file__).parents[1] / "baselines/models/reference-tuned.json").read_text())
    scores = ("rms", "effort", "paper_rms", "paper_effort")  # the file's gains and substeps
    families(gains={int(o): {k: x for k, x in v.items() if k not in scores}
                    for o, v in cfg["orders"].items()})


if __name__ == "__main__":
    what = sys.argv[1:] or ["gain"]
    for w in what:
        {"gain": gain_growth, "figure": figure, "margins": margins, "families": families,
         "tuned": tuned_families, "switched-gain": switched_gain}[w]()
