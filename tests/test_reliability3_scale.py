"""Sizes bounded by what the machine and the coupling can do, each refused with an error
naming the argument: lfdo-train's ``--num-envs``, the recorded ``duration``, the followers
(``n_followers``) by what the implicit solve on their graph costs."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env.core.system import Batch, instantiate
from lfdo_env.envs.batched import MAX_NUM_ENVS
from lfdo_env.errors import ConfigError

# the module (lfdo_env.core.simulate is also the name of its function)
sim = importlib.import_module("lfdo_env.core.simulate")


@pytest.mark.parametrize("num_envs", [10**7, 10**8])
def test_lfdo_train_names_num_envs_beyond_the_batch_bound(num_envs, tmp_path):
    """10**7 environments passed lfdo-train's own bound (10**7) and their slot seeds
    ``seed + e * N`` reached the sealed test split first: the error named the seed."""
    from lfdo_env.baselines import train_residual as tr

    args = tr.parse_args(["--num-envs", str(num_envs), "--out", str(tmp_path / "run")])
    with pytest.raises(ConfigError, match=rf"^num_envs: expected an integer in \[1, "
                                          rf"{MAX_NUM_ENVS}\], got {num_envs}$"):
        tr.check_args(args)
    assert not (tmp_path / "run").exists()


def test_simulate_refuses_a_duration_whose_recording_is_beyond_the_memory_bound():
    """``duration=1e7`` (2e8 steps) was a raw MemoryError allocating 7.45 GiB."""
    with pytest.raises(ConfigError, match=r"^duration: recording 200000000 control steps of "
                                          r"1 run\(s\) of 5 followers in dim 1 would take "
                                          r"[0-9.]+ GiB, more than MAX_RECORD_BYTES"):
        L.simulate("paper", duration=1e7)


def test_the_recording_bound_counts_the_bytes_record_allocates(monkeypatch):
    batch = Batch([instantiate(L.get_scenario("paper", duration=1.0), np.random.default_rng(0))])
    need = sim.record_bytes(batch, 20)
    monkeypatch.setattr(sim, "MAX_RECORD_BYTES", need)
    tr = L.simulate("paper", duration=1.0)  # 20 steps: exactly the bound
    held = [tr.x0.base, tr.x.base, tr.v0.base, tr.v.base, tr.u.base]  # (T, E, ...) each
    assert len({id(a) for a in held}) == 5 and sum(a.nbytes for a in held) + tr.t.nbytes == need
    with pytest.raises(ConfigError, match=r"^duration: recording 21 control steps .* at most "
                                          r"20 steps fit"):
        L.simulate("paper", duration=1.05)


_SIGNALS = dict(x_init=None, v_init=None, follower_disturbances=0.1)


def test_followers_are_bounded_by_what_the_implicit_solve_costs():
    """A complete graph of 1000 followers (about 3.3e8 multiply-adds per linear solve of
    the implicit u0 step, several per control step: hours an episode) was accepted."""
    with pytest.raises(ConfigError, match=r"^n_followers: 1000 followers on the 'complete' "
                                          r"graph .* more than MAX_SOLVE_WORK"):
        L.get_scenario("paper", graph="complete", n_followers=1000, **_SIGNALS)
    with pytest.raises(ConfigError, match=r"^graph: 700 followers on the 'custom' graph"):
        L.get_scenario("paper", graph=np.ones((700, 700)) - np.eye(700), **_SIGNALS)
    with pytest.raises(ConfigError, match=r"^n_followers: 700 followers on switching\[0\]'s "
                                          r"'star' graph"):
        L.get_scenario("paper", graph="ring", n_followers=700, switching=["star"],
                       switching_dwell=1.0, **_SIGNALS)
    # the explicit integrators and sampled communication solve no system
    for free in (dict(integrator="rk4"), dict(delay=0.05), dict(packet_loss=0.1)):
        assert L.get_scenario("paper", graph="complete", n_followers=1000, **free,
                              **_SIGNALS).n == 1000
    # the same star with its hub last fills nothing: O(N)
    n = 1000
    a = np.zeros((n, n))
    a[-1, :-1] = a[:-1, -1] = 1.0
    sc = L.get_scenario("paper", graph=a, leader_links=np.eye(n)[-1], **_SIGNALS)
    assert sc.graph_obj.elimination_work <= 4 * n


def test_a_graph_computes_its_spectrum_only_where_it_is_read(monkeypatch):
    """eigvalsh of H (O(N^3): tens of minutes at 10,000 followers) ran in every Graph's
    construction, for every scenario and every family draw."""
    calls = []
    real = np.linalg.eigvalsh
    monkeypatch.setattr(np.linalg, "eigvalsh", lambda h: calls.append(h.shape) or real(h))
    sc = L.get_scenario("paper", graph="ring", n_followers=300, **_SIGNALS)
    g = sc.graph_obj
    assert calls == []
    assert g.lambda_min == real(g.h_matrix)[0] and calls == [(300, 300)]
    assert np.array_equal(g.eigenvalues, real(g.h_matrix)) and len(calls) == 1  # cached


@pytest.mark.slow
def test_a_ring_of_max_followers_is_a_scenario_and_steps():
    """The largest ring allowed (graph.MAX_FOLLOWERS) builds and steps under the default
    integrator (its solves are O(N); they were O(N^2) each, hours an episode)."""
    from lfdo_env.core.graph import MAX_FOLLOWERS

    sc = L.get_scenario("paper", graph="ring", n_followers=MAX_FOLLOWERS, **_SIGNALS)
    assert sc.graph_obj.elimination_work < 10 * MAX_FOLLOWERS
    batch = Batch([instantiate(sc, np.random.default_rng(0))])
    for _ in range(3):
        out = batch.step()
    assert np.all(np.isfinite(out))
