"""The whole gain vector (kv, f0_rate, f_rate beside k, l, tau), the observer-PD law and the
classical designs on it (lfdo_env.classical: ADRC, LQR): bitwise the paper's system at the
defaults, each gain moving the system the way the observers' error dynamics say, bad
input refused, and the designs' gains from their defining equations."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env import signals as sg
from lfdo_env.classical import (
    DEFAULTS,
    adrc_gains,
    design_options,
    leso_gains,
    read_parameters,
    tuned_options,
)
from lfdo_env.core import kernel as kn
from lfdo_env.core.system import Batch, instantiate
from lfdo_env.errors import ConfigError

HERE = pathlib.Path(__file__).parent
FIRST = "paper-first-order"
C = np.array([0.1, 0.2, 0.3, 0.4, 0.5])  # the paper's ramp slopes f_i = c_i t
PAPER_GAINS = {"kv": 1.0, "f0_rate": 1.0, "f_rate": 1.0}


def _late_mean(tr, key, truth, start=0.8):
    """Mean over the last 20% of the episode of estimate minus truth, per follower."""
    k = int(len(tr.t) * start)
    return (tr.estimates[key][k:, :, 0] - truth[k:]).mean(axis=0)


def _digest(arrays) -> str:
    import importlib.util

    spec = importlib.util.spec_from_file_location("axes_fixture", HERE / "axes_fixture.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod._digest(arrays)


# ------------------------------------------------------------------ bitwise at the defaults
@pytest.mark.parametrize("order", [1, 2])
def test_explicit_paper_gains_reproduce_the_digests_of_the_system_before_them(order):
    """The digests of tests/data/axes_off.json were taken before the gain vector existed:
    simulate() for every integrator and three controllers, and PettingZoo env rollouts on
    the train family (residual and direct), all with kv = f0_rate = f_rate = 1.0 given
    explicitly (first order: f0_rate only, the others are second-order gains)."""
    want = json.loads((HERE / "data" / "axes_off.json").read_text())
    name = "paper" if order == 2 else FIRST
    gains = PAPER_GAINS if order == 2 else {"f0_rate": 1.0}
    for integ in ("semi-implicit", "rk4", "euler"):
        for ctrl in ("reference", "consensus", "no-u0-observer"):
            tr = L.simulate(name, controller=ctrl, integrator=integ, duration=10.0, seed=3,
                            **gains)
            arr = [tr.x0, tr.x, tr.u] + [tr.estimates[k] for k in sorted(tr.estimates)]
            if tr.v is not None:
                arr += [tr.v0, tr.v]
            assert _digest(arr) == want[f"simulate/{name}/{integ}/{ctrl}"], (integ, ctrl)
    tr = L.simulate(name, duration=20.0, seed=1, dim=2, substeps=2, graph="ring",
                    n_followers=5, leader_links=(1.0, 0.0, 1.0, 0.0, 0.0), **gains)
    assert _digest([tr.x, tr.u, tr.estimates["gain"]]) == want[f"simulate/{name}/dim2-ring"]
    for control in ("residual", "direct"):
        env = L.make_env(name, control=control, family="train", duration=5.0,
                         reward="input", **gains)  # the digests are leader_follower_v0's
        obs, _ = env.reset(seed=11)
        rng = np.random.default_rng(0)
        rec = [np.stack([obs[a] for a in env.agents])]
        for _ in range(100):
            act = {a: rng.uniform(-1, 1, size=env.action_space(a).shape) for a in env.agents}
            obs, rew, term, trunc, _ = env.step(act)
            if not env.agents:
                break
            rec.append(np.stack([obs[a] for a in env.agents]))
            rec.append(np.array([rew[a] for a in env.agents]))
        assert _digest(rec) == want[f"env/{name}/{control}"], control


@pytest.mark.parametrize("order", [1, 2])
def test_the_axes_kernel_and_a_batch_at_the_paper_gains_are_the_papers(order):
    """The axes variant (forced on, every axis off) and a mixed batch (noise on in some
    slots) with the paper's gain vector explicit equal the same runs without it, bitwise:
    the gains enter both kernel variants, and every slot of a batch."""
    name = "paper" if order == 2 else FIRST
    gains = PAPER_GAINS if order == 2 else {"f0_rate": 1.0}
    rng = np.random.default_rng(4)
    scs = [L.get_scenario(name, k=0.5 + 0.25 * e, noise_std=0.05 * (e % 2), duration=3.0,
                          switching=["ring"] if e == 2 else None,
                          switching_dwell=0.5 if e == 2 else None) for e in range(4)]
    plain = Batch([instantiate(sc, np.random.default_rng(e)) for e, sc in enumerate(scs)])
    explicit = Batch([instantiate(sc.replace(**gains), np.random.default_rng(e))
                      for e, sc in enumerate(scs)])
    forced = Batch([instantiate(scs[0], rng)])
    paper = Batch([instantiate(scs[0], np.random.default_rng(4))])
    forced.cfg[0, kn.CFG_AXES] = 1.0
    forced._axes_slots.add(0)
    forced.reset_state(0)
    for _ in range(60):
        assert np.array_equal(plain.step(), explicit.step())
        assert np.array_equal(paper.step(), forced.step())
    assert np.array_equal(plain.y, explicit.y) and np.array_equal(paper.y, forced.y)


def test_the_rate_scaled_observer_rows_are_the_printed_ones_bit_for_bit_at_rate_one():
    """One evaluation of the right-hand side: the kernel's f0 and f_i observer rows at rate
    1 equal the printed equations evaluated in NumPy in their printed order
    (f0-estimation-2nd-order: ``-z - hat v0 - hat u0``; fi-estimation-2nd-order:
    ``-z - hat v - u``), and at rate r the generalised ones ``-r (z + r hat v + u)``."""
    import kernel_calls  # tests/kernel_calls.py

    n, d = 5, 1
    g = L.get_scenario("paper").graph_obj
    idx, w = g.padded_neighbors
    b = g.leader_links.copy()
    sl = kn.block_slices(n, d)
    rng = np.random.default_rng(2)
    y = rng.normal(size=kn.state_size(n, d))
    sv = rng.normal(size=(2 + n) * d)
    for r0, rf in ((1.0, 1.0), (1.7, 0.3)):
        cfg = np.zeros(kn.N_CFG)
        cfg[[kn.CFG_K, kn.CFG_L, kn.CFG_USE_U0, kn.CFG_USE_F0, kn.CFG_USE_F, kn.CFG_ALPHA,
             kn.CFG_KV, kn.CFG_F0_RATE, kn.CFG_F_RATE]] = [0.5, 1.3, 1, 1, 1, 1, 1.0, r0, rf]
        dy, u, ur = (np.zeros_like(y), np.zeros((n, d)), np.zeros((n, d)))
        kernel_calls.rhs(y, sv, 2, n, d, idx, w, b, np.ones(n), cfg, np.zeros((n, d)), dy, u, ur)
        x0 = y[sl["x0"]][0]
        v0h = y[sl["zv0"]] + b * x0  # (v0-estimation)
        vh = y[sl["zv"]] + 1.3 * y[sl["x"]]  # (vi-estimation)
        uh = y[sl["uh"]]
        if r0 == 1.0:
            want_f0 = -y[sl["zf0"]] - v0h - uh
            want_f = -y[sl["zf"]] - vh - u[:, 0]
        else:
            want_f0 = -r0 * (y[sl["zf0"]] + r0 * v0h + uh)
            want_f = -rf * (y[sl["zf"]] + rf * vh + u[:, 0])
        np.testing.assert_array_equal(dy[sl["zf0"]], want_f0)
        np.testing.assert_array_equal(dy[sl["zf"]], want_f)


# ------------------------------------------------------------------ each gain's effect
@pytest.mark.parametrize("rate", [1.0, 4.0])
def test_f_rate_sets_the_steady_error_of_the_fi_observer_on_a_ramp(rate):
    """(fi-estimation-2nd-order) at rate r: e_v' = -l e_v + e_f, e_f' = -l r e_v - f_i',
    so on the paper's ramps f_i = c_i t the error settles at e_f = -c_i / r (the
    controller does not enter: the observer knows u_i). A faster f_i observer, a smaller
    error, by exactly the rate."""
    tr = L.simulate("paper", f_rate=rate, duration=60.0)
    np.testing.assert_allclose(_late_mean(tr, "f", tr.f[:, :, 0]), -C / rate, rtol=1e-3)


@pytest.mark.parametrize("rate", [1.0, 4.0])
def test_f0_rate_sets_the_steady_error_of_the_f0_observers_on_a_ramp(rate):
    """A ramp leader disturbance f0 = 0.2 t. First order (f0-estimation-first) with gain
    r b_i and the consensus term times r: e_f0' = -r H e_f0 - f0' 1, which settles at
    -(0.2 / r) H^-1 1. Second order (f0-estimation-2nd-order) at rate r with
    (v0-estimation): e_v0' = -H e_v0 + e_f0 + e_u, e_f0' = -r H e_v0 - f0' 1, which
    settles (once e_u = 0) at e_f0 = -0.2 / r for every follower (slowly: the slowest
    mode decays like exp(-lambda_min(H) t / 2), hence 400 s)."""
    f0 = sg.ramp(0.2)
    tr = L.simulate(FIRST, f0_rate=rate, leader_disturbance=f0, duration=60.0)
    h = tr.scenario.graph_obj.h_matrix
    np.testing.assert_allclose(_late_mean(tr, "f0", np.repeat(tr.f0, 5, axis=1)),
                               -(0.2 / rate) * np.linalg.solve(h, np.ones(5)), rtol=1e-3)
    tr = L.simulate("paper", f0_rate=rate, leader_disturbance=f0, duration=400.0)
    np.testing.assert_allclose(_late_mean(tr, "f0", np.repeat(tr.f0, 5, axis=1), 0.9),
                               -0.2 / rate, rtol=1e-3)


def test_a_faster_f0_observer_lowers_the_f0_error_on_the_papers_cosine():
    def err(order, rate):
        tr = L.simulate("paper" if order == 2 else FIRST, f0_rate=rate, duration=100.0)
        return float(np.sqrt(np.mean((tr.estimates["f0"][:, :, 0] - tr.f0) ** 2)))

    for order in (1, 2):
        assert err(order, 4.0) < 0.8 * err(order, 1.0)


def test_a_larger_velocity_gain_damps_the_velocity_error():
    """(controller-second) with kv: the nominal error dynamics e'' = -k H e - kv e' are
    damped harder; the velocity tracking error over the episode shrinks, and kv has no
    effect where the law has no velocity term (first order refuses it)."""
    def vel(kv):
        tr = L.simulate("paper", kv=kv, duration=60.0)
        return float(np.sqrt(np.mean((tr.v - tr.v0[:, None]) ** 2)))

    assert vel(3.0) < 0.95 * vel(1.0)
    assert vel(1.0) < vel(0.5)


def test_the_gains_move_the_trajectory_in_every_controller_that_reads_them():
    base = L.simulate("paper", duration=10.0)
    for gain in ("kv", "f0_rate", "f_rate"):
        moved = L.simulate("paper", duration=10.0, **{gain: 1.5})
        assert not np.array_equal(moved.x, base.x), gain
    cons = L.simulate("paper", controller="consensus", duration=10.0)
    assert not np.array_equal(L.simulate("paper", controller="consensus", kv=2.0,
                                         duration=10.0).x, cons.x)  # -k e - kv sum a (v_i - v_j)


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("field", ["kv", "f0_rate", "f_rate"])
@pytest.mark.parametrize("value", [-1.0, 0.0, float("nan"), float("inf"), True, "1", None,
                                   [1.0, 2.0]])
def test_bad_gains_are_config_errors_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=rf"^{field}: "):
        L.get_scenario("paper", **{field: value})
    with pytest.raises(ConfigError, match=rf"^{field}: "):
        L.make_env("paper", **{field: value})


@pytest.mark.parametrize("field", ["kv", "f_rate"])
def test_second_order_gains_are_refused_in_first_order_with_the_reason(field):
    with pytest.raises(ConfigError, match=rf"^{field}: 2.0 is .*second order only"):
        L.get_scenario(FIRST, **{field: 2.0})
    L.get_scenario(FIRST, **{field: 1.0})  # the paper's value is accepted
    with pytest.raises(ConfigError, match=rf"^{field}: "):
        L.get_scenario("paper", **{field: 2.0}).replace(order=1, v_init=None)


# ------------------------------------------------------------------ observer-PD
def test_observer_pd_is_the_reference_law_with_k_over_s_i():
    """On a graph where every follower has the same s_i = b_i + sum_j a_ij (the complete
    graph on 5 followers, every one linked to the leader: s_i = 5), observer-pd at k is
    the paper's controller at k / 5, bit for bit (2.5 / 5 = 0.5 exactly)."""
    sc = L.get_scenario("paper", graph="complete", leader_links=[1.0] * 5, duration=20.0,
                        kv=1.5, f_rate=2.0)
    pd = L.simulate(sc, controller="observer-pd", k=2.5)
    ref = L.simulate(sc, k=0.5)
    assert np.array_equal(pd.x, ref.x) and np.array_equal(pd.u, ref.u)
    other = L.simulate(sc.replace(leader_links=[1.0, 0, 0, 0, 0]), controller="observer-pd",
                       k=2.5)
    assert not np.array_equal(other.x, ref.x)


def test_the_theorems_refuse_what_they_do_not_cover():
    with pytest.raises(ConfigError, match=r"^controller: 'observer-pd' is not the paper's"):
        L.theory.second_order_bounds("paper", controller="observer-pd")
    with pytest.raises(ConfigError, match=r"^controller: 'adrc' is not the paper's"):
        L.theory.first_order_bound(FIRST, controller="adrc")
    for field in ("kv", "f0_rate", "f_rate"):
        with pytest.raises(ConfigError, match=rf"^{field}: 2.0 is outside the paper's"):
            L.theory.second_order_bounds(L.get_scenario("paper", **{field: 2.0}))
    with pytest.raises(ConfigError, match=r"^f0_rate: 2.0 is outside the paper's"):
        L.theory.first_order_bound(L.get_scenario(FIRST, f0_rate=2.0))
    # the results that do not depend on the controller's gains still apply
    assert L.theory.u0_error_bound(L.get_scenario("paper", kv=2.0)) \
        == L.theory.u0_error_bound("paper")
    assert L.theory.first_order_bound(FIRST) > 0


# ------------------------------------------------------------------ ADRC
@pytest.mark.parametrize("order", [1, 2])
def test_adrc_gains_place_the_observer_and_loop_poles_at_the_bandwidths(order):
    """The paper's own observer pair at the ADRC gains is the reduced-order LESO: its
    error matrix [[-l, 1], [-l f_rate, 0]] (second order) has the double eigenvalue
    -omega_o, and the PD's nominal loop s^2 + kv s + k the double root -omega_c; first
    order e_f' = -l e_f with l = omega_o and the loop s + k with k = omega_c."""
    wc, wo = 1.5, 6.0
    g = adrc_gains(order, omega_c=wc, omega_o=wo)
    assert g["controller"] == "observer-pd"
    if order == 1:
        assert g == {"controller": "observer-pd", "k": wc, "l": wo}
        return
    np.testing.assert_allclose(np.poly([-wo, -wo]), [1.0, g["l"], g["l"] * g["f_rate"]])
    np.testing.assert_allclose(np.poly([-wc, -wc]), [1.0, g["kv"], g["k"]])
    err = np.array([[-g["l"], 1.0], [-g["l"] * g["f_rate"], 0.0]])
    assert np.poly(err) == pytest.approx(np.poly([-wo, -wo]))


@pytest.mark.parametrize("order", [1, 2])
def test_a_faster_leso_lowers_the_own_disturbance_error_as_its_poles_say(order):
    """ADRC on the paper's ramps: the LESO's steady error is -c_i / f_rate = -2 c_i /
    omega_o (second order) and -c_i / l = -c_i / omega_o (first order)."""
    name = "paper" if order == 2 else FIRST
    errs = []
    for wo in (2.0, 8.0):
        tr = L.simulate(name, duration=60.0, **adrc_gains(order, 1.0, wo))
        e = _late_mean(tr, "f", tr.f[:, :, 0])
        np.testing.assert_allclose(e, -(2.0 if order == 2 else 1.0) * C / wo, rtol=1e-3)
        errs.append(np.abs(e).max())
    assert errs[1] < errs[0]


def test_the_designs_run_by_name_in_make_env_and_simulate():
    for name in ("adrc", "lqr"):
        if name == "lqr":
            pytest.importorskip("control", reason="lqr needs python-control (the classical "
                                                  "extra)")
        for order, sc in ((2, "paper"), (1, FIRST)):
            opts = design_options(name, order)
            env = L.make_env(sc, controller=name, duration=5.0)
            assert env.controller == opts["controller"] == "observer-pd"
            for key, v in opts.items():
                if key != "controller":
                    assert getattr(env.scenario, key) == v, (name, key)
            # the caller's own overrides win over the design's
            assert L.make_env(sc, controller=name, k=3.0, duration=5.0).scenario.k == 3.0
            by_name = L.simulate(sc, controller=name, duration=5.0)
            direct = L.simulate(sc, duration=5.0, **opts)
            assert np.array_equal(by_name.x, direct.x)
        pol = L.load_policy(name)
        assert pol.controller == "observer-pd" and pol.env_options["controller"] == name
        assert pol.make_env("paper", family="heldout").scenario.l == \
            design_options(name, 2)["l"]


def test_design_parameters_are_checked_and_a_tuned_file_supplies_them(tmp_path):
    with pytest.raises(ConfigError, match=r"^omega_o: expected a positive"):
        adrc_gains(2, 1.0, -1.0)
    with pytest.raises(ConfigError, match=r"^omega_c: expected a positive"):
        adrc_gains(2, float("nan"), 1.0)
    with pytest.raises(ConfigError, match=r"^order: expected 1 or 2"):
        leso_gains(3, 1.0)
    with pytest.raises(ConfigError, match=r"^omega: not a parameter of 'adrc'"):
        design_options("adrc", 2, {"omega": 1.0, "omega_c": 1.0, "omega_o": 1.0})
    with pytest.raises(ConfigError, match=r"^design: unknown 'pid'"):
        design_options("pid", 2)
    path = tmp_path / "classical-tuned.json"
    path.write_text(json.dumps({"command": "a tuner", "designs": {
        "adrc": {"2": {"omega_c": 2.0, "omega_o": 10.0}}}}))
    assert read_parameters(path) == {"adrc": {2: {"omega_c": 2.0, "omega_o": 10.0}}}
    assert tuned_options("adrc", 2, path) == adrc_gains(2, 2.0, 10.0)
    with pytest.raises(ConfigError, match=r"^order: no tuned 'adrc' parameters for order 1"):
        tuned_options("adrc", 1, path)
    path.write_text(json.dumps({"designs": {"adrc": {"2": {"omega_c": -2.0,
                                                           "omega_o": 10.0}}}}))
    with pytest.raises(ConfigError, match=r"^tuned: .*designs\.adrc\.2\.omega_c: expected"):
        read_parameters(path)
    assert set(DEFAULTS) == {"adrc", "lqr"}


# ------------------------------------------------------------------ LQR
def test_lqr_gains_are_the_closed_form_riccati_solution():
    """Double integrator A = [[0, 1], [0, 0]], B = [0, 1]^T, Q = diag(q1, q2), R = r: the
    Riccati equation A^T P + P A - P B B^T P / r + Q = 0 gives p12 = sqrt(q1 r), p22 =
    sqrt(r (q2 + 2 p12)), so K = B^T P / r = [sqrt(q1 / r), sqrt(q2 / r + 2 sqrt(q1 / r))];
    the integrator (first order): K = sqrt(q / r)."""
    pytest.importorskip("control", reason="lqr needs python-control (the classical extra)")
    from lfdo_env.classical import lqr_gains

    for q1, q2, r in ((1.0, 1.0, 1.0), (4.0, 0.5, 0.25), (100.0, 3.0, 2.0)):
        g = lqr_gains(2, (q1, q2), r, **leso_gains(2, 3.0))
        assert g["k"] == pytest.approx(np.sqrt(q1 / r), rel=1e-9)
        assert g["kv"] == pytest.approx(np.sqrt(q2 / r + 2.0 * np.sqrt(q1 / r)), rel=1e-9)
        assert g["l"] == 6.0 and g["f_rate"] == 1.5 and g["controller"] == "observer-pd"
        g1 = lqr_gains(1, q1, r)
        assert g1 == {"controller": "observer-pd", "k": pytest.approx(np.sqrt(q1 / r))}
    with pytest.raises(ConfigError, match=r"^q: expected 2 weight"):
        lqr_gains(2, 1.0, 1.0)
    with pytest.raises(ConfigError, match=r"^q\[1\]: expected a positive"):
        lqr_gains(2, (1.0, -1.0), 1.0)
    with pytest.raises(ConfigError, match=r"^r: expected a positive"):
        lqr_gains(1, 1.0, 0.0)
    with pytest.raises(ConfigError, match=r"^k: not an observer gain"):
        lqr_gains(2, (1.0, 1.0), 1.0, k=2.0)


def test_reference_tuned_takes_the_whole_gain_vector():
    from lfdo_env.envs.policies import ClassicalPolicy

    pol = ClassicalPolicy("reference-tuned", {2: {"k": 2.0, "l": 3.0, "tau": 1.0, "kv": 2.5,
                                                  "f_rate": 0.5}})
    env = pol.make_env("paper", duration=2.0)
    sc = env.scenario
    assert (sc.k, sc.l, sc.kv, sc.f0_rate, sc.f_rate) == (2.0, 3.0, 2.5, 1.0, 0.5)
    with pytest.raises(ConfigError, match=r"^gains\[2\]\.kd: not a gain"):
        ClassicalPolicy("reference-tuned", {2: {"k": 2.0, "l": 3.0, "tau": 1.0, "kd": 1.0}})
    with pytest.raises(ConfigError, match=r"^gains\[2\]\.kv: expected a positive"):
        ClassicalPolicy("reference-tuned", {2: {"k": 2.0, "l": 3.0, "tau": 1.0, "kv": -1.0}})
