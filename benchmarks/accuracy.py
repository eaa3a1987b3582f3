"""Accuracy and long-horizon behaviour of the integrators on the paper's scenario.

    python benchmarks/accuracy.py              # both parts
    python benchmarks/accuracy.py integrators  # or: substeps

``integrators``: for several integrator settings, the largest position deviation over
100 s from the default scheme on a 50x finer step, the wall time, and the adaptive gains
d_i at 100, 500, 1000 and 2000 s (the signum numerics of docs/model.md).

``substeps``: high-gain designs (the paper's controller with a large ``k``), where RK4's
stability on the control step ``dt``, not the controller, limits the gain: for
``substeps`` 1, 2, 4, 8 (RK4 sub-steps per control step) the largest position deviation
from the same design at ``substeps=64`` and whether (when) the run diverged, beside
``k lambda_max(H) dt / substeps``, the step times the fastest rate of the nominal
first-order error dynamics ``e' = -k H e`` (RK4 is stable on the negative real axis up
to about 2.79; second order's fastest modes are ``sqrt(k lambda_max(H))``, up to about
2.83 on the imaginary axis).
"""

from __future__ import annotations

import time

import numpy as np

import lfdo_env as L

SETTINGS = [
    ("default (semi-implicit, 1 RK4 sub-step, 4 observer steps)", {}),
    ("semi-implicit, observer_substeps=1", {"observer_substeps": 1}),
    ("semi-implicit, substeps=2", {"substeps": 2}),
    ("rk4, explicit sign, substeps=10 (5 ms)", {"integrator": "rk4", "substeps": 10}),
    ("euler, explicit sign, substeps=10 (5 ms)", {"integrator": "euler", "substeps": 10}),
]


HIGH_GAIN = [
    ("first order, k = 32", "paper-first-order", {"k": 32.0}),
    ("second order, k = 64", "paper", {"k": 64.0}),
    ("second order, k = 1024", "paper", {"k": 1024.0}),
]
SUBSTEPS = (1, 2, 4, 8)
FINE_SUBSTEPS = 64


def substeps() -> None:
    """The high-gain table (module docstring)."""
    print(f"\nhigh-gain designs: max |x - x_fine| over 100 s against substeps={FINE_SUBSTEPS}")
    for label, scenario, kw in HIGH_GAIN:
        sc = L.get_scenario(scenario, **kw)
        lam = float(np.linalg.eigvalsh(sc.graph_obj.h_matrix)[-1])
        fine = L.simulate(sc, substeps=FINE_SUBSTEPS)
        if fine.diverged:
            print(f"{label}: the reference itself diverged at t = {fine.t_diverged}")
            continue
        for n in SUBSTEPS:
            t = time.perf_counter()
            tr = L.simulate(sc, substeps=n)
            wall = time.perf_counter() - t
            h = sc.dt / n
            rate = sc.k * lam * h if sc.order == 1 else np.sqrt(sc.k * lam) * h
            what = "k lambda h" if sc.order == 1 else "sqrt(k lambda) h"
            if tr.diverged:
                res = f"diverged at t = {tr.t_diverged:.2f} s"
            else:
                res = f"max|x - x_fine| = {np.abs(tr.x - fine.x).max():.3e}"
            print(f"{label:24s} substeps={n}: {what} = {rate:5.2f}  {res:34s} "
                  f"wall {wall * 1e3:6.1f} ms")


def integrators() -> None:
    fine = L.simulate("paper", substeps=50)
    print("reference: semi-implicit with substeps=50 (1 ms RK4 steps)")
    for label, kw in SETTINGS:
        L.simulate("paper", duration=1.0, **kw)
        t = time.perf_counter()
        tr = L.simulate("paper", **kw)
        wall = time.perf_counter() - t
        err = np.abs(tr.x - fine.x).max()
        try:
            long = L.simulate("paper", duration=2000.0, **kw)
            d = long.estimates["gain"][:, :, 0].max(axis=1)
            at = " / ".join(f"{d[int(round(s / long.scenario.dt))]:.4g}"
                            for s in (100, 500, 1000, 2000))
        except FloatingPointError as exc:
            at = f"non-finite ({exc})"
        print(f"{label:58s} max|x - x_fine| = {err:.4f}  wall {wall * 1e3:6.1f} ms  "
              f"max d at 100/500/1000/2000 s: {at}")


def main(argv=None) -> None:
    import sys

    parts = (sys.argv[1:] if argv is None else argv) or ["integrators", "substeps"]
    for part in parts:
        if part not in ("integrators", "substeps"):
            raise SystemExit(f"accuracy.py: unknown part {part!r}; expected integrators, "
                             "substeps")
        {"integrators": integrators, "substeps": substeps}[part]()


if __name__ == "__main__":
    main()
