"""Reproduce the numerical study of Yan & Fang (Figure "Second-order-MAS-profiles").

    python examples/reproduce_paper.py                   # second order -> reproduce_paper.png
    python examples/reproduce_paper.py --order 1 --out first_order.png

Simulates the paper's scenario (five followers on a ring, the leader talking to follower 1,
u0 = -2 cos(0.1 pi t), f0 = -cos(0.1 pi t), f_i = 0.1 i t) under the paper's
observer-based controller, writes the figure and prints a few numbers.
Needs matplotlib (``pip install lfdo_env[plot]``).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="reproduce_paper.png",
                    help="PNG to write (default: %(default)s)")
    ap.add_argument("--order", type=int, choices=(1, 2), default=2,
                    help="2: the paper's second-order study (default); 1: its first-order system")
    ap.add_argument("--duration", type=float, default=None,
                    help="episode length in seconds (default: the scenario's, 100 s)")
    ap.add_argument("--dpi", type=int, default=150)
    args = ap.parse_args(argv)

    import lfdo_env
    from lfdo_env.plotting import paper_figure

    scenario = "paper" if args.order == 2 else "paper-first-order"
    traj = lfdo_env.simulate(scenario, duration=args.duration)
    paper_figure(traj, path=args.out, dpi=args.dpi)

    u0_err = np.abs(traj.estimates["u0"][-1] - traj.u0[-1][None, :]).max()
    err = traj.tracking_error
    final_err = np.linalg.norm(err[-1])
    half = len(traj.t) // 2
    late_max = np.linalg.norm(err[half:], axis=(1, 2)).max()
    gain = traj.estimates["gain"].max()
    print(f"wrote {args.out}")
    print(f"scenario '{scenario}' (order {args.order}), t = 0..{traj.t[-1]:g} s, "
          f"{traj.x.shape[1]} followers")
    print(f"final max |u0 estimate error|       : {u0_err:.3e}")
    print(f"final tracking error norm ||x - x0|| : {final_err:.3f}")
    print(f"max tracking error norm, 2nd half    : {late_max:.3f}")
    print(f"max adaptive gain d_i                : {gain:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
