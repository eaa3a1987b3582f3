"""Why no residual meets the robustness target on ``compound``: its adversarial switching.

    python examples/compound_sensitivity.py measure [--seeds 30]  # docs/data/pilots/, the page
    python examples/compound_sensitivity.py render [--check]      # its block in docs/pilots.md

Every residual that acts on ``compound`` has an upper end above the robustness target's 1.01
against its base there (docs/pilots.md, D1-D4), while it lowers the error of most episodes.
``measure`` asks whether that is the residuals' doing or the family's. It plays, on
development seeds only (``DEV_SEEDS[:n]``, what ``lfdo-eval --split dev`` plays),
``residual-ppo-directed``'s base (``reference-tuned-directed``) with three residuals on it:
two that do nearly nothing, a constant residual action of 0.001 and of 0.01 (times the
shipped model's residual scale), and the shipped ``residual-ppo-directed`` itself, in
the env options of the shipped model. It plays them on ``compound`` and on four variants
of it, each with one axis changed (adversarial switching made random, switching off, no
delay or loss, no measurement noise). Per family and residual it reports the paired ratio
of mean RMS errors to the base with its 95% bootstrap interval, and the spread of the
per-episode ratios.

The variants are probes, not shipped families: they exist only in the processes that
``measure`` starts (its ``lfdo-eval`` run and that run's workers, which import this file
with ``--import`` and see :data:`PROBE_ENV` set); importing this file anywhere else
registers nothing. Nothing here decides anything or reads a test seed.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "docs" / "data" / "pilots" / "compound_sensitivity.json"
PAGE = ROOT / "docs" / "pilots.md"
BEGIN, END = "<!-- compound-sensitivity:begin -->", "<!-- compound-sensitivity:end -->"
SHIPPED = "residual-ppo-directed"
BASE = "reference-tuned-directed"
MODEL_CONFIG = ROOT / "baselines" / "models" / f"{SHIPPED}-order2-seed0.json"
EPSILONS = (0.001, 0.01)
"""The constant residual actions (before the residual scale) of the two probes."""
VARIANTS = {
    "compound": ({}, "as shipped"),
    "compound-random-switch": ({"switching_mode": "random"},
                               "switching at random times instead of adversarially"),
    "compound-no-switch": ({"switching": 0}, "no switching"),
    "compound-no-comms": ({"delay_steps": None, "loss_range": None},
                          "no communication delay or loss"),
    "compound-no-noise": ({"noise_snr": None}, "no measurement noise"),
}
"""Family name -> (the fields changed from ``compound``, in words)."""
SPREAD = 1.2
"""An episode counts as moved when its ratio to the base is above SPREAD or below 1/SPREAD."""
PROBE_ENV = "LFDO_COMPOUND_PROBE"


def probe_name(eps: float) -> str:
    return f"constant-{eps:g}"


def residual_options(kw: dict | None = None) -> dict:
    """The env options that a policy may set (its interface and base) of the shipped
    model's ``env_kwargs`` ``kw`` (default: read from its config)."""
    from lfdo_env.checkpoints.check import ENV_OPTION_KEYS

    kw = json.loads(MODEL_CONFIG.read_text())["env_kwargs"] if kw is None else kw
    return {k: kw[k] for k in ENV_OPTION_KEYS if k in kw}


class Constant:
    """A residual that outputs ``eps`` on every axis of every follower, always."""

    obs_dim = None

    def __init__(self, eps: float, options: dict, dim: int = 1):
        self.eps, self.env_options, self.dim = float(eps), dict(options), int(dim)

    def __call__(self, obs):
        return np.full((np.asarray(obs).shape[0], self.dim), self.eps, dtype=np.float32)


def variants() -> dict:
    """Name -> Family: ``compound`` and each variant, ``compound`` with its fields changed."""
    from lfdo_env.envs.families import FAMILIES

    base = FAMILIES["compound"]
    return {name: dataclasses.replace(base, name=name, **change) if change else base
            for name, (change, _) in VARIANTS.items()}


def register() -> dict:
    """Add the variants to the family table and the probes to the policy registry, in this
    process (idempotent); returns the probes' env options."""
    import lfdo_env as L
    from lfdo_env.envs import families

    for name, fam in variants().items():
        families.FAMILIES.setdefault(name, fam)
    kw = json.loads(MODEL_CONFIG.read_text())["env_kwargs"]
    opts, dim = residual_options(kw), kw["dim"]
    for eps in EPSILONS:
        L.register_policy(probe_name(eps),
                          lambda order, train_seed, e=eps: Constant(e, opts, dim),
                          summary=f"constant residual {eps:g} (compound_sensitivity probe)",
                          replace=True)
    return opts


if os.environ.get(PROBE_ENV) == "1":  # measure's lfdo-eval and its workers
    register()


def spread(base: dict, other: dict) -> dict:
    """The per-episode ratios ``other / base`` (paired by episode): their range and how
    many lie above :data:`SPREAD` or below its inverse."""
    r = np.array([other[k] / base[k] for k in sorted(base)])
    return {"min": float(r.min()), "max": float(r.max()),
            "above": int((r > SPREAD).sum()), "below": int((r < 1 / SPREAD).sum())}


def measure(seeds: int) -> dict:
    import csv

    os.environ[PROBE_ENV] = "1"
    opts = register()
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # examples/_dev_eval.py
    from _dev_eval import episode_rms

    from lfdo_env.baselines.evaluation.cli import evaluate

    policies = [BASE, *map(probe_name, EPSILONS), SHIPPED]
    args = ["--import", str(Path(__file__).resolve()), "--policies", *policies,
            "--scenarios", *VARIANTS, "--split", "dev", "--n-seeds", str(seeds)]
    with tempfile.TemporaryDirectory() as tmp:
        summary = evaluate([*args, "--out", tmp, "--no-progress"])
        with open(Path(tmp) / "results.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
    out = {"command": f"python examples/compound_sensitivity.py measure --seeds {seeds}",
           "eval": " ".join(["lfdo-eval", *args[2:], "--out", "OUT"]),
           "seeds": f"DEV_SEEDS[:{seeds}]", "base": BASE,
           "residual_scale": opts.get("residual_scale"), "families": {}}
    for fam, (_, what) in VARIANTS.items():
        base = episode_rms(rows, BASE, fam)
        cells = {}
        for p in policies[1:]:
            c = summary["paired"][f"{p}/{BASE}"][fam]["rms_error"]
            cells[p] = {"ratio": c["ratio"], "ci": [c["ci_low"], c["ci_high"]],
                        **spread(base, episode_rms(rows, p, fam))}
        out["families"][fam] = {"what": what, "episodes": len(base),
                                "base_mean_rms": float(np.mean(list(base.values()))),
                                "residuals": cells}
    DATA.parent.mkdir(parents=True, exist_ok=True)
    DATA.write_text(json.dumps(out, indent=1) + "\n")
    return out


def render_block(res: dict) -> str:
    lines = [BEGIN, "<!-- Generated by examples/compound_sensitivity.py from "
             "docs/data/pilots/compound_sensitivity.json; do not edit by hand. -->", "",
             f"`{res['command']}` on `{res['seeds']}` (development seeds): with the probes "
             f"and the variants registered in its processes, `{res['eval']}`. The residuals on "
             f"`{res['base']}`: constant residual actions (times the shipped model's residual "
             f"scale, {res['residual_scale']:g}) and the shipped `{SHIPPED}` (its three "
             "training seeds). Per family: the paired ratio of mean RMS errors to the base "
             "[95% bootstrap interval], the range of the per-episode ratios, and the episodes "
             f"moved by more than {SPREAD:g}x either way (worse / better).", "",
             "| family | what changes from `compound` | residual | ratio to the base | "
             "per-episode ratios | episodes moved (worse / better) |",
             "|---|---|---|---|---|---|"]
    for fam, f in res["families"].items():
        for p, c in f["residuals"].items():
            lo, hi = c["ci"]
            lines.append(f"| `{fam}` | {f['what']} | `{p}` | {c['ratio']:.3f} [{lo:.3f}, "
                         f"{hi:.3f}] | {c['min']:.2f}-{c['max']:.2f} | {c['above']} / "
                         f"{c['below']} of {f['episodes']} |")
    return "\n".join(lines) + "\n" + END


def render(check: bool) -> int:
    sys.path.insert(0, str(ROOT / "docs"))
    from _blocks import write_or_check

    block = render_block(json.loads(DATA.read_text()))
    return write_or_check(PAGE, BEGIN, END, block, check,
                          "../examples/compound_sensitivity.py render")


def main(argv=None) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # examples/_dev_eval.py
    from _dev_eval import measure_or_render

    return measure_or_render(__doc__, {"measure": measure}, render, 30, argv)


if __name__ == "__main__":
    raise SystemExit(main())
