"""Calibration of the ``saturated`` family: what an actuator limit does to each classical
design, with and without anti-windup, on development seeds.

    python examples/saturation_calibration.py measure  # lfdo-eval on dev, then render
    python examples/saturation_calibration.py rate     # input rates on dev, then render
    python examples/saturation_calibration.py render   # docs/data/saturation*.json -> the page

``measure`` runs ``lfdo-eval --split dev`` on ``heldout`` and ``saturated`` (the same seeds
draw the same episodes, ``saturated`` adding the limit: the two are paired) for the paper's
controller, ``reference-tuned``, ``adrc-tuned`` and ``lqr-tuned``, each one's
anti-windup sibling ``NAME-aw`` and ``reference-tuned-saturated`` (tuned under the
limit); it keeps the mean RMS error per family, the paired ratio
saturated / heldout with its 95% bootstrap interval, and the diverged episodes. Development
seeds only: nothing here reads the test split.

``rate`` asks whether a *rate* limit would bind where a magnitude limit cannot: on the
paper's controller's ``heldout`` episodes (the draws of ``make_env(family="heldout")``'s
``reset(seed=s)``, dev seeds), the peak rate of change of its applied input, control step
to control step, over the peak rate of the tracking need ``u_0 + f_0 - f_i``, over the
whole episode and after its first second.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "docs" / "data" / "saturation.json"
PAGE = ROOT / "docs" / "robustness.md"
RATE_DATA = ROOT / "docs" / "data" / "saturation_rate.json"
BEGIN, END = "<!-- BEGIN saturation-calibration -->", "<!-- END saturation-calibration -->"
RATE_BEGIN, RATE_END = "<!-- BEGIN saturation-rate -->", "<!-- END saturation-rate -->"
DESIGNS = ("reference", "reference-tuned", "adrc-tuned", "lqr-tuned")
POLICIES = tuple(p for d in DESIGNS for p in (d, f"{d}-aw")) + ("reference-tuned-saturated",)
"""Each design with its anti-windup sibling, then the paper's controller tuned on
``saturated``'s own dev seeds (``lfdo-sweep --classical --families saturated``): the
classical design that knows the limit."""


def measure(seeds: int) -> dict:
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # examples/_dev_eval.py
    from _dev_eval import dev_eval

    from lfdo_env.baselines.evaluation.stats import paired
    from lfdo_env.envs.fastdraw import DRAW_VERSION

    command, rows = dev_eval(["--policies", *POLICIES, "--scenarios", "heldout", "saturated",
                              "--split", "dev", "--n-seeds", str(seeds)])
    out = {"command": command, "draw_version": DRAW_VERSION,
           "seeds": f"DEV_SEEDS[:{seeds}]", "policies": {}}
    for p in POLICIES:
        by = {fam: sorted((int(r["seed"]), float(r["rms_error"]), r["diverged"] == "True")
                          for r in rows if r["policy"] == p and r["scenario"] == fam)
              for fam in ("heldout", "saturated")}
        h, s = (np.array([[e[1] for e in by[f]]]) for f in ("heldout", "saturated"))
        assert [e[0] for e in by["heldout"]] == [e[0] for e in by["saturated"]]
        pr = paired(s[..., None], h[..., None])[0]
        out["policies"][p] = {
            "heldout": float(h.mean()), "saturated": float(s.mean()),
            "ratio": [float(pr["ratio"]), float(pr["ci_low"]), float(pr["ci_high"])],
            "diverged": [sum(e[2] for e in by[f]) for f in ("heldout", "saturated")],
            "episodes": len(by["saturated"])}
    DATA.parent.mkdir(parents=True, exist_ok=True)
    DATA.write_text(json.dumps(out, indent=1) + "\n")
    return out


def render_table(res: dict) -> str:
    lines = [f"Measured by `python examples/saturation_calibration.py measure` on "
             f"`{res['seeds']}` (development seeds), draw version {res['draw_version']}: "
             f"`{res['command']}`; rendered from `docs/data/saturation.json`. Mean RMS "
             "error (diverged episodes counted); the ratio is `saturated` over `heldout` on "
             "the same episodes [95% paired bootstrap interval].", "",
             "| policy | anti-windup | `heldout` | `saturated` | ratio | diverged on "
             "`saturated` |", "|---|---|---|---|---|---|"]
    for p, r in res["policies"].items():
        lo, mid, hi = r["ratio"][1], r["ratio"][0], r["ratio"][2]
        name = p[:-3] if p.endswith("-aw") else p  # reference-tuned-saturated: no sibling
        lines.append(f"| `{name}` | {'yes' if p.endswith('-aw') else 'no'} | "
                     f"{r['heldout']:.3g} | {r['saturated']:.3g} | {mid:.3g} "
                     f"[{lo:.3g}, {hi:.3g}] | {r['diverged'][1]}/{r['episodes']} |")
    return "\n".join(lines) + "\n"


QUANTILES = (0.0, 0.25, 0.5, 0.75, 1.0)


def rate_quantiles(seeds: int) -> dict:
    """The ``rate`` measurement (module doc) on ``DEV_SEEDS[:seeds]``: the data of
    ``docs/data/saturation_rate.json``."""
    import lfdo_env as L
    from lfdo_env.core.simulate import record
    from lfdo_env.core.system import Batch, instantiate
    from lfdo_env.envs.families import DEV_SEEDS, get_family

    fam, base = get_family("heldout"), L.get_scenario("paper")
    k1 = int(round(1.0 / base.dt))  # the first control step after the first second
    whole, late = [], []
    for s in DEV_SEEDS[:seeds]:
        rng = np.random.default_rng(s)  # as make_env's reset(seed=s)
        tr = record(Batch([instantiate(fam.sample(rng, base), rng)]), base.n_steps)[0]
        need = tr.u0[:, None, :] + tr.f0[:, None, :] - tr.f
        rate = np.abs(np.diff(tr.u, axis=0)) / base.dt
        need_rate = float(np.abs(np.diff(need, axis=0)).max()) / base.dt
        whole.append(float(rate.max()) / need_rate)
        late.append(float(rate[k1:].max()) / need_rate)
    return {"command": f"python examples/saturation_calibration.py rate --seeds {seeds}",
            "seeds": f"DEV_SEEDS[:{seeds}]", "quantiles": list(QUANTILES),
            "whole": np.quantile(whole, QUANTILES).tolist(),
            "after_1s": np.quantile(late, QUANTILES).tolist()}


def measure_rate(seeds: int) -> dict:
    out = rate_quantiles(seeds)
    RATE_DATA.write_text(json.dumps(out, indent=1) + "\n")
    return out


def render_rate(res: dict) -> str:
    q = lambda v: ", ".join(f"{x:.3g}" for x in v)  # noqa: E731
    return (f"Measured by `{res['command']}` on `{res['seeds']}` (development seeds); "
            "rendered from `docs/data/saturation_rate.json`. Per `heldout` episode of the "
            "paper's controller, the peak rate of change of its applied input over the peak "
            "rate of the tracking need `u_0 + f_0 - f_i` (quantiles "
            f"{', '.join(f'{x:g}' for x in res['quantiles'])}): whole episode {q(res['whole'])}; "
            f"after the first second {q(res['after_1s'])}.\n")


def render(check: bool) -> int:
    sys.path.insert(0, str(ROOT / "docs"))  # docs/_blocks.py: the renderers' shared block
    from _blocks import write_or_check

    here = "../examples/saturation_calibration.py"
    block = BEGIN + "\n" + render_table(json.loads(DATA.read_text())) + END
    rc = write_or_check(PAGE, BEGIN, END, block, check, here)
    block = RATE_BEGIN + "\n" + render_rate(json.loads(RATE_DATA.read_text())) + RATE_END
    return rc or write_or_check(PAGE, RATE_BEGIN, RATE_END, block, check, here)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=("measure", "rate", "render"))
    p.add_argument("--seeds", type=int, default=100)
    p.add_argument("--check", action="store_true", help="render: exit 1 if the page is stale")
    a = p.parse_args(argv)
    if a.what in ("measure", "rate"):
        (measure if a.what == "measure" else measure_rate)(a.seeds)
        return render(False)
    return render(a.check)


if __name__ == "__main__":
    raise SystemExit(main())
