"""Accuracy and long-horizon behaviour of the integrators on the paper's scenario.

    python benchmarks/accuracy.py

Prints, for several integrator settings, the largest position deviation over 100 s from
the default scheme on a 50x finer step, the wall time, and the adaptive gains d_i at
100, 500, 1000 and 2000 s (the signum numerics of docs/model.md).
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


def main() -> None:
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


if __name__ == "__main__":
    main()
