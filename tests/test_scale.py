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


def test_base_obs_stats_are_the_moments_of_the_bases_own_episodes():
    """base_obs_stats (the BenchMARL tasks' obs_norm) is the mean and standard deviation,
    per entry, of every observation (reset included, every follower) and every global state
    of one episode of make_env's zero residual per environment (env e seeded seed + e * N),
    a constant entry's std read as 1; a mixture counts its first family."""
    from lfdo_env import make_env
    from lfdo_env.envs.scale import base_obs_stats

    kw = {"family": "train", "duration": 0.5, "control": "residual", "residual_scale": 2.0}
    got = base_obs_stats(kw, 2, 3)
    obs, states = [], []
    for e in range(2):
        env = make_env(**kw)
        o, _ = env.reset(seed=3 + e * len(env.possible_agents))
        obs.append(np.stack(list(o.values())))
        states.append(env.state()[None])
        zero = {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents}
        while env.agents:
            o, _, term, trunc, _ = env.step(zero)
            obs.append(np.stack(list(o.values())))
            states.append(env.state()[None])
    for key, rows in (("observation", obs), ("state", states)):
        mean, std = got[key]
        x = np.concatenate(rows).astype(np.float64)  # make_env's float32 observations
        np.testing.assert_allclose(mean, x.mean(axis=0), rtol=1e-6, atol=1e-7)
        want = x.std(axis=0)
        np.testing.assert_allclose(std, np.where(want < 1e-6, 1.0, want), rtol=1e-5, atol=1e-7)
    mix = base_obs_stats({**kw, "family": "train+noisy"}, 2, 3)
    np.testing.assert_array_equal(mix["state"][0], got["state"][0])
