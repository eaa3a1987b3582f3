"""Calibrate the scenario families: does each one test its axis?

    python examples/family_calibration.py measure [--seeds 100]   # writes docs/data/families.json
    python examples/family_calibration.py render [--check]        # docs/robustness.md's tables
    python examples/family_calibration.py magnitudes [--seeds 100]  # the noise channels' scales

``measure`` rolls out, for every family of ``lfdo_env.list_families()``, the first
``--seeds`` development seeds (``HELDOUT_SEEDS[:n]``; never a test seed) on the paper's
second-order base under two controllers: the paper's gains (``reference``) and the
``reference-tuned`` gains of ``baselines/models/reference-tuned.json`` (the strongest
classical controller of the classical-baselines issue), and a third, ``reference`` at
``k = 2`` (a stronger position gain, the paper's other gains), for every family in
``ROBUST`` and ``heldout``. It stores per family and
controller the mean RMS tracking error over the finite episodes, the divergence rate,
and per episode the descriptors of :func:`lfdo_env.envs.families.episode_descriptors`
(lambda(H) of every graph, the SNR per channel). ``render`` writes the tables and the
lambda(H) figure (``docs/img/lambda_h.png``) from that JSON; ``--check`` exits 1 if the
page differs from the data. ``magnitudes`` measures the noise channels' typical
magnitudes on ``train`` (the datasheet values of ``families.CHANNEL_SCALE``) on
``VALIDATION_SEEDS``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "docs" / "data" / "families.json"
PAGE = ROOT / "docs" / "robustness.md"
FIG = ROOT / "docs" / "img" / "lambda_h.png"
BEGIN, END = "<!-- BEGIN family-calibration -->", "<!-- END family-calibration -->"
ROBUST = ("noisy", "delayed", "switching", "directed", "uncertain-gain", "compound",
          "attack-links", "attack-ramp", "byzantine", "nonlinear")


def _controllers() -> dict:
    tuned = json.loads((ROOT / "baselines" / "models" / "reference-tuned.json").read_text())
    g = tuned["orders"]["2"]
    vec = ("k", "l", "tau", "kv", "f0_rate", "f_rate", "substeps")  # the whole tuned vector
    return {"reference": {}, "reference-k2": {"k": 2.0},
            "reference-tuned": {n: g[n] for n in vec if n in g}}


def rollouts(family: str, seeds, gains: dict, chunk: int = 50) -> list:
    """(rms_error, diverged, descriptors) of each seed's episode of ``family`` under the
    reference controller with ``gains``: the env's reset draw (``default_rng(seed)``,
    ``Family.sample``, ``instantiate``) stepped by the compiled batch."""
    import lfdo_env as L
    from lfdo_env.core.simulate import record
    from lfdo_env.core.system import Batch, instantiate
    from lfdo_env.envs.families import episode_descriptors, get_family

    fam = get_family(family)
    base = L.get_scenario("paper", **gains)
    out = []
    seeds = list(seeds)
    for c in range(0, len(seeds), chunk):
        insts = []
        for s in seeds[c:c + chunk]:
            rng = np.random.default_rng(s)
            insts.append(instantiate(fam.sample(rng, base), rng))
        for inst, tr in zip(insts, record(Batch(insts), base.n_steps), strict=True):
            err = np.linalg.norm(tr.x - tr.x0[:, None], axis=2)
            desc = episode_descriptors(inst.scenario)
            ev = np.concatenate([np.linalg.eigvals(g.h_matrix) for g in inst.scenario.graphs])
            desc.update(eigenvalues_re=ev.real.round(6).tolist(),
                        eigenvalues_im=ev.imag.round(6).tolist())
            desc = {k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                    for k, v in desc.items()}  # JSON: an infinite SNR (no noise) is null
            out.append((float(np.sqrt(np.mean(err ** 2))), bool(tr.diverged), desc))
    return out


def measure(n: int) -> dict:
    from lfdo_env import list_families
    from lfdo_env.envs.families import HELDOUT_SEEDS
    from lfdo_env.envs.fastdraw import DRAW_VERSION

    seeds = HELDOUT_SEEDS[:n]
    res = {"seeds": f"HELDOUT_SEEDS[:{n}]", "draw_version": DRAW_VERSION,
           "command": f"python examples/family_calibration.py measure --seeds {n}",
           "controllers": _controllers(), "families": {}}
    for fam in ["heldout"] + [f for f in ROBUST if f in list_families()]:
        row = {}
        for name, gains in res["controllers"].items():
            eps = rollouts(fam, seeds, gains)
            rms = [r for r, dv, _ in eps if not dv and np.isfinite(r)]
            row[name] = {"mean_rms": float(np.mean(rms)) if rms else None,
                         "diverged": int(sum(dv for _, dv, _ in eps)), "episodes": len(eps)}
            if name == "reference":
                row["descriptors"] = [d for _, _, d in eps]
            print(fam, name, row[name], flush=True)
        res["families"][fam] = row
    DATA.parent.mkdir(parents=True, exist_ok=True)
    DATA.write_text(json.dumps(compact(res), separators=(",", ":")) + "\n")
    return res


FIG_FAMILIES = ("heldout", "directed", "compound")
"""The families whose eigenvalues the JSON keeps (the figure's); the others keep the summary."""


def compact(res: dict) -> dict:
    """``res`` with the descriptors summarised per family (medians of ``lambda_min_re``,
    ``lambda_max_angle`` and the finite ``snr_min``), and per episode ``lambda_min_re``
    and the eigenvalues (4 digits) of the figure's families only."""
    for fam, row in res["families"].items():
        d = row.pop("descriptors", None)
        if d is None:
            continue
        snr = [x["snr_min"] for x in d if x["snr_min"] is not None]
        row["median"] = {"lambda_min_re": float(np.median([x["lambda_min_re"] for x in d])),
                         "lambda_max_angle": float(np.median([x["lambda_max_angle"] for x in d])),
                         "snr_min": float(np.median(snr)) if snr else None}
        if fam in FIG_FAMILIES:
            row["episodes"] = [{"lambda_min_re": round(x["lambda_min_re"], 4),
                                "eigenvalues_re": [round(v, 4) for v in x["eigenvalues_re"]],
                                "eigenvalues_im": [round(v, 4) for v in x["eigenvalues_im"]]}
                               for x in d]
    return res


def _g(x) -> str:
    return "n/a" if x is None else f"{x:.3g}"


def render_tables(res: dict) -> str:
    fams = res["families"]
    ref = fams["heldout"]["reference"]["mean_rms"]
    lines = [f"Measured by `{res['command']}` on `{res['seeds']}` (development seeds), "
             f"draw version {res['draw_version']}; rendered by `python "
             "examples/family_calibration.py render` from `docs/data/families.json`. "
             "Mean RMS over the episodes that stay finite; the ratio is to `heldout`'s "
             "`reference`; `k=2` is the paper's controller with k = 2; `tuned` the gains "
             "of `baselines/models/reference-tuned.json`.", "",
             "| family | `reference` mean RMS | ratio to `heldout` | diverged | `k=2` | "
             "diverged | `tuned` | diverged | min Re λ(H) (median) | max \\|arg λ(H)\\| "
             "(median, deg) | SNR min (median) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for fam in ["heldout"] + [f for f in ROBUST if f in fams]:
        r = fams[fam]
        a, k3, t = r["reference"], r["reference-k2"], r["reference-tuned"]
        med = r["median"]
        lre, ang, snr = med["lambda_min_re"], med["lambda_max_angle"], med["snr_min"]
        ratio = "n/a" if a["mean_rms"] is None else f"{a['mean_rms'] / ref:.2f}x"
        lines.append(f"| `{fam}` | {_g(a['mean_rms'])} | {ratio} | {a['diverged']}/"
                     f"{a['episodes']} | {_g(k3['mean_rms'])} | {k3['diverged']} | "
                     f"{_g(t['mean_rms'])} | {t['diverged']} | {lre:.3g} | {ang:.3g} | "
                     f"{'∞' if snr is None else f'{snr:.3g}'} |")
    return "\n".join(lines) + "\n"


def render_figure(res: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(8, 3.2))
    for fam, c in (("compound", "tab:gray"), ("directed", "tab:red"), ("heldout", "tab:blue")):
        if fam not in res["families"]:
            continue
        d = res["families"][fam]["episodes"]
        ev = np.concatenate([np.asarray(x["eigenvalues_re"]) + 1j * np.asarray(x["eigenvalues_im"])
                             for x in d])
        ax[0].scatter(ev.real, ev.imag, s=4, alpha=0.4, color=c, label=fam)
        ax[1].hist([x["lambda_min_re"] for x in d], bins=25, range=(0, 0.5), histtype="step",
                   color=c, label=fam)
    ax[0].set_xlabel("Re λ(H)")
    ax[0].set_ylabel("Im λ(H)")
    ax[0].legend(fontsize=7)
    ax[0].set_title("eigenvalues of H = L + B", fontsize=9)
    ax[1].set_xlabel("min Re λ(H) per episode")
    ax[1].set_ylabel("episodes")
    ax[1].set_title(res["seeds"], fontsize=9)
    fig.tight_layout()
    FIG.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIG, dpi=110)


def render(check: bool) -> int:
    res = json.loads(DATA.read_text())
    page = PAGE.read_text()
    head, rest = page.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    new = head + BEGIN + "\n" + render_tables(res) + END + tail
    if check:
        return 0 if new == page else 1
    PAGE.write_text(new)
    render_figure(res)
    return 0


def magnitudes(n: int) -> dict:
    """Typical magnitudes of the three measurement channels on ``train``, reference
    controller, over ``VALIDATION_SEEDS[:n]``: the RMS over time and followers of
    ``|x_i|`` (position), of ``|x_i - x_j|`` over the graph's links (relative) and of
    ``|u0|`` (leader input)."""
    import lfdo_env as L
    from lfdo_env.core.simulate import record
    from lfdo_env.core.system import Batch, instantiate
    from lfdo_env.envs.families import VALIDATION_SEEDS, get_family

    fam, base = get_family("train"), L.get_scenario("paper")
    pos, rel, u0 = [], [], []
    insts = []
    for s in VALIDATION_SEEDS[:n]:
        rng = np.random.default_rng(s)
        insts.append(instantiate(fam.sample(rng, base), rng))
    for inst, tr in zip(insts, record(Batch(insts), base.n_steps), strict=True):
        pos.append(np.mean(tr.x ** 2) * tr.x.shape[2])
        a = inst.graph.adjacency
        i, j = np.nonzero(a)
        rel.append(np.mean(((tr.x[:, i] - tr.x[:, j]) ** 2).sum(axis=2)))
        u0.append(np.mean((tr.u0 ** 2).sum(axis=1)))
    out = {"position": float(np.sqrt(np.mean(pos))), "relative": float(np.sqrt(np.mean(rel))),
           "leader_input": float(np.sqrt(np.mean(u0)))}
    print(json.dumps(out))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=("measure", "render", "magnitudes"))
    p.add_argument("--seeds", type=int, default=100)
    p.add_argument("--check", action="store_true")
    a = p.parse_args(argv)
    if a.what == "measure":
        measure(a.seeds)
        return 0
    if a.what == "magnitudes":
        magnitudes(a.seeds)
        return 0
    return render(a.check)


if __name__ == "__main__":
    sys.exit(main())
