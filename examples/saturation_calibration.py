"""Calibration of the ``saturated`` family: what an actuator limit does to each classical
design, with and without anti-windup, on development seeds.

    python examples/saturation_calibration.py measure  # lfdo-eval on dev, then render
    python examples/saturation_calibration.py rate     # input rates on dev, then render
    python examples/saturation_calibration.py rate-probe  # an emulated rate limit on dev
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

``rate-probe`` measures what such a rate limit does to the paper's controller, without an
axis of the core: an *emulation* on the same episodes. Before each control step the
step is taken and the state put back, to find the offset (the residual's channel,
constant over the step) that keeps the applied input at the end of the step within
``r dt`` of its value at the end of the previous one (a secant solve of a few such trial
steps, :func:`_rate_offset`); then the step is taken with it. The observers read the offset
as part of the command, so they see the applied input, as with ``anti_windup``. ``r`` is a
factor times the episode's peak need rate (as ``rate``), and the actuator starts either at
rest (0 before the first step) or at the command of ``t = 0``. It reports, per start and
factor, the median over episodes of the RMS error over the unlimited episode's, and the
episodes whose error passed the env's divergence bound.
"""

from __future__ import annotations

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
PROBE_DATA = ROOT / "docs" / "data" / "saturation_rate_probe.json"
PROBE_BEGIN, PROBE_END = ("<!-- BEGIN saturation-rate-probe -->",
                          "<!-- END saturation-rate-probe -->")
PROBE_FACTORS = (1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0)
PROBE_STARTS = ("rest", "command")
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


def _heldout_batch(seeds: int):
    """The paper's controller's ``heldout`` episodes of ``DEV_SEEDS[:seeds]`` (as
    ``make_env(family="heldout").reset(seed=s)`` draws them): the instantiated scenarios
    and each one's peak need rate ``max |d/dt (u_0 + f_0 - f_i)|`` (control step to step)."""
    import lfdo_env as L
    from lfdo_env.core.simulate import record
    from lfdo_env.core.system import Batch, instantiate
    from lfdo_env.envs.families import DEV_SEEDS, get_family

    fam, base = get_family("heldout"), L.get_scenario("paper")
    scens = []
    for s in DEV_SEEDS[:seeds]:
        rng = np.random.default_rng(s)  # as make_env's reset(seed=s)
        scens.append(instantiate(fam.sample(rng, base), rng))
    trs = record(Batch(scens), base.n_steps)
    need_rate = np.array([float(np.abs(np.diff(tr.u0[:, None] + tr.f0[:, None] - tr.f,
                                               axis=0)).max()) / base.dt for tr in trs])
    return base, scens, need_rate


def _rate_offset(b, prev, lim, iters: int = 6):
    """The step's input offset that puts the applied input at its end on the nearer edge
    of ``[prev - lim, prev + lim]`` where the unlimited step would leave that band (zero
    elsewhere): a secant solve per follower and axis, each trial step taken and undone."""
    from lfdo_env.core.layout import OUT_U

    arrays = (b.sys.y, b.sys.step_idx, b.sys.sv_at, b.sys.sv_now)
    keep = tuple(a.copy() for a in arrays)

    def trial(off):
        u = b.step(off)[:, OUT_U].copy()
        for a, saved in zip(arrays, keep, strict=True):
            a[...] = saved
        return u

    off0 = np.zeros_like(b.offset)
    u0 = trial(off0)
    target = np.clip(u0, prev - lim, prev + lim)
    bind = target != u0
    if not bind.any():
        return off0
    off1 = np.where(bind, target - u0, 0.0)  # slope 1 as the first guess
    u1 = trial(off1)
    for _ in range(iters):
        d_off, d_u = off1 - off0, u1 - u0
        slope = np.where(np.abs(d_off) > 0, d_u / np.where(d_off == 0, 1.0, d_off), 1.0)
        slope = np.where(np.isfinite(slope) & (np.abs(slope) > 1e-3), slope, 1.0)
        nxt = np.where(bind, off1 + (target - u1) / slope, 0.0)
        off0, u0, off1 = off1, u1, nxt
        u1 = trial(off1)
    return off1


def rate_limited_rms(base, scens, rate, start: str, bound: float,
                     n_steps: int | None = None, limited: bool = True) -> tuple:
    """The emulated rate limit of the module doc on every episode at once (``rate`` (E,)
    per episode; ``limited`` False: the same episodes with no limit): per episode the RMS
    over followers and recorded steps (``t = 0`` included, up to the step that passed
    ``bound``) of ``||x_i - x_0||``, whether it passed ``bound``, and the largest step of
    the applied input over the limit's ``r dt`` while it had not (``n_steps``: fewer steps
    than the episode's)."""
    from lfdo_env.core.layout import OUT_U
    from lfdo_env.core.system import Batch

    def err2(b):
        return ((b.block("x") - b.block("x0")[:, None]) ** 2).sum(axis=2)  # (E, N)

    b = Batch(scens)
    sq, count = err2(b).sum(axis=1), np.ones(len(scens))
    alive = np.ones(len(scens), bool)
    lim = (np.asarray(rate, float) * base.dt)[:, None, None]
    prev = b.out[:, OUT_U].copy() if start == "command" else np.zeros_like(b.offset)
    off = np.zeros_like(b.offset)
    worst = np.zeros(len(scens))
    with np.errstate(all="ignore"):
        for _ in range(n_steps or base.n_steps):
            if limited:
                off[...] = _rate_offset(b, prev, lim)
            u = b.step(off)[:, OUT_U].copy()
            jump = (np.abs(u - prev) / lim).max(axis=(1, 2))
            worst[alive] = np.maximum(worst[alive], jump[alive])
            prev = u
            e2 = err2(b)
            sq[alive] += e2[alive].sum(axis=1)
            count[alive] += 1
            alive &= np.sqrt(e2.max(axis=1)) <= bound  # nan: passed too
            if not alive.any():
                break
    return np.sqrt(sq / (count * b.n)), ~alive, worst


def probe_rate(seeds: int) -> dict:
    from lfdo_env.envs.options import DEFAULTS

    base, scens, need_rate = _heldout_batch(seeds)
    bound = float(DEFAULTS.divergence_bound)
    # no limit: one run serves every start and factor (its errors do not depend on them)
    free, free_div, _ = rate_limited_rms(base, scens, need_rate, "command", bound,
                                         limited=False)
    assert not free_div.any()
    rows = []
    for start in PROBE_STARTS:
        for f in PROBE_FACTORS:
            lim, div, worst = rate_limited_rms(base, scens, f * need_rate, start, bound)
            rows.append({"start": start, "factor": f,
                         "median_ratio": float(np.median(lim / free)),
                         "diverged": int(div.sum()),
                         "worst_step": float(worst[~div].max()) if (~div).any() else None})
    out = {"command": f"python examples/saturation_calibration.py rate-probe --seeds {seeds}",
           "seeds": f"DEV_SEEDS[:{seeds}]", "episodes": len(scens), "bound": bound,
           "rows": rows}
    PROBE_DATA.write_text(json.dumps(out, indent=1) + "\n")
    return out


def render_probe(res: dict) -> str:
    lines = [f"Measured by `{res['command']}` on `{res['seeds']}` (development seeds, "
             f"`heldout`); rendered from `docs/data/saturation_rate_probe.json`. An emulation "
             "(module doc of `examples/saturation_calibration.py`), not an axis of the core: "
             "the applied input at the end of each control step stays within `r dt` of the "
             "previous one, with `r` the factor times the episode's peak need rate; the "
             "observers see the applied input (the largest step of the applied input in the "
             "episodes that did not diverge is "
             f"{max(r['worst_step'] for r in res['rows'] if r['worst_step'] is not None):.4g}"
             " `r dt`). Per start of the actuator, the median over "
             "the episodes of the paper's controller's RMS error over its unlimited one, and "
             f"the episodes whose error passed {res['bound']:g} (of {res['episodes']}).", "",
             "| factor | " + " | ".join(f"from {s}: median ratio | diverged"
                                       for s in PROBE_STARTS) + " |",
             "|---|" + "---|---|" * len(PROBE_STARTS)]
    by = {(r["start"], r["factor"]): r for r in res["rows"]}
    for f in sorted({r["factor"] for r in res["rows"]}):
        cells = [f"{by[s, f]['median_ratio']:.3g} | {by[s, f]['diverged']}"
                 for s in PROBE_STARTS]
        lines.append(f"| {f:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def render(check: bool) -> int:
    sys.path.insert(0, str(ROOT / "docs"))  # docs/_blocks.py: the renderers' shared block
    from _blocks import write_or_check

    here = "../examples/saturation_calibration.py"
    block = BEGIN + "\n" + render_table(json.loads(DATA.read_text())) + END
    rc = write_or_check(PAGE, BEGIN, END, block, check, here)
    block = RATE_BEGIN + "\n" + render_rate(json.loads(RATE_DATA.read_text())) + RATE_END
    rc = write_or_check(PAGE, RATE_BEGIN, RATE_END, block, check, here) or rc
    block = PROBE_BEGIN + "\n" + render_probe(json.loads(PROBE_DATA.read_text())) + PROBE_END
    return write_or_check(PAGE, PROBE_BEGIN, PROBE_END, block, check, here) or rc


def main(argv=None) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # examples/_dev_eval.py
    from _dev_eval import measure_or_render

    return measure_or_render(__doc__, {"measure": measure, "rate": measure_rate,
                                       "rate-probe": probe_rate}, render, 100, argv)


if __name__ == "__main__":
    raise SystemExit(main())
