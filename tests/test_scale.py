"""The residual scale rule (lfdo_env.envs.scale), what lfdo-train's --residual-scale auto
and the BenchMARL tasks use: half the base's median |u_i| under the zero residual."""

from __future__ import annotations

import numpy as np
import pytest

import lfdo_env
from lfdo_env.envs.scale import auto_residual_scale


def test_the_rule_is_half_the_median_input_of_the_base_alone():
    """On the fixed paper scenario the rule's number is half the median |u_i| of
    lfdo_env.simulate's trajectory (every step but the initial one), to 3 digits, for
    both bases; the env's own residual_scale and a family mixture's later members change
    nothing."""
    for base in ("reference", "lqr-tuned"):
        traj = lfdo_env.simulate("paper", duration=3.0, controller=base)
        want = float(f"{0.5 * float(np.median(np.abs(traj.u[1:]))):.3g}")
        kw = {"scenario": "paper", "duration": 3.0, "controller": base}
        assert auto_residual_scale(kw, 1, 0) == pytest.approx(want, rel=1e-12)
        assert auto_residual_scale({**kw, "residual_scale": 99.0}, 1, 0) == \
            auto_residual_scale(kw, 1, 0)
    mix = {"family": "train+noisy", "duration": 2.0}
    assert auto_residual_scale(mix, 2, 7) == auto_residual_scale({**mix, "family": "train"}, 2, 7)
