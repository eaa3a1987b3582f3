"""Input validation: every bad input is a ConfigError (a ValueError)
whose message starts with the offending argument's name; nothing overflows, nothing
crashes inside NumPy, observations/rewards/state never hold inf/NaN, and divergence is
judged by instability (tracking and estimation errors), not by size.

Named regression tests first (one per class of bad input), then property-based fuzzing
of get_scenario, make_env, reset and step with hypothesis (bounded, derandomized).
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import lfdo_env as L
from lfdo_env import ConfigError, make_env
from lfdo_env import signals as sg
from lfdo_env.core import kernel as kn
from lfdo_env.core.scenario import OVERRIDES
from lfdo_env.envs import LeaderFollowerGymEnv
from lfdo_env.envs.parallel import ENV_OPTIONS

SHORT = 0.5  # 10 control steps


def zeros(env):
    return {a: np.zeros(env.dim) for a in env.agents}


def raises_named(name, fn, exc=ConfigError):
    """``fn()`` raises ``exc`` whose message starts with ``name``."""
    with pytest.raises(exc, match="^" + re.escape(name)):
        fn()


# ------------------------------------------------------------------ 1. overflow
@pytest.mark.parametrize("name, value", [
    ("k", 10**400), ("l", -10**400), ("tau", 10**400), ("dt", 10**400),
    ("duration", 10**400), ("duration", float("inf")), ("dt", float("-inf")),
    ("n_followers", float("inf")), ("n_followers", 10**400), ("substeps", float("inf")),
    ("substeps", 10**400), ("observer_substeps", 10**12), ("dim", 10**400),
    ("order", 10**400), ("graph_seed", float("inf")), ("leader_links", [10**400, 0, 0, 0, 0]),
    ("x_init", [10**400] * 6), ("duration", 1e300),
])
def test_overflow_is_a_config_error(name, value):
    kw = {name: value}
    if name == "n_followers":
        kw["graph"] = "ring"
    raises_named(name, lambda: L.get_scenario("paper", **kw))


@pytest.mark.parametrize("name, value", [
    ("residual_scale", 10**400), ("u_max", 10**400), ("obs_scale", 10**400),
    ("divergence_bound", 10**400), ("w_pos", 10**400), ("w_u", float("inf")),
])
def test_overflowing_env_options(name, value):
    raises_named(name, lambda: make_env("paper", duration=SHORT, **{name: value}))


def test_too_many_steps_is_named():
    raises_named("duration", lambda: L.get_scenario("paper", dt=1e-320))
    raises_named("duration", lambda: L.get_scenario("paper", duration=1e-9))


# ------------------------------------------------------------------ 2. type confusion
@pytest.mark.parametrize("name, value", [
    ("k", "a"), ("k", "0.5"), ("l", True), ("k", [1, 2]), ("dt", np.ones(3)), ("k", 1j),
    ("dt", np.complex128(1)), ("duration", None), ("order", True), ("order", 1.5),
    ("dim", True), ("dim", 2.0), ("substeps", True), ("observer_substeps", np.bool_(True)),
    ("n_followers", True), ("n_followers", "5"), ("graph_seed", "a"), ("graph_seed", -1),
    ("tau", "a"), ("tau", [True] * 5), ("leader_links", [True, False, False, False, False]),
    ("leader_links", ["1", "0", "0", "0", "0"]), ("x_init", "abc"), ("graph", True),
    ("graph", 1j), ("graph", None), ("integrator", 3), ("name", 5), ("leader_input", True),
    ("leader_input", 10**400), ("follower_disturbances", "ramp"),
])
def test_type_confusion_names_the_argument(name, value):
    kw = {name: value}
    if name == "n_followers":
        kw["graph"] = "ring"
    raises_named(name, lambda: L.get_scenario("paper", **kw))


def test_integral_values_still_accepted():
    assert L.get_scenario("paper", order=2.0).order == 2  # order was accepted as a float
    assert L.get_scenario("paper", graph="ring", n_followers=5.0).n == 5
    assert L.get_scenario("paper", k=np.float32(0.5), dt=np.int64(1), duration=10).dt == 1.0
    assert L.get_scenario("paper", tau=np.ones(5)).tau_vec.tolist() == [1.0] * 5


@pytest.mark.parametrize("kwargs, name", [
    (dict(shared_reward="no"), "shared_reward"), (dict(shared_reward=1), "shared_reward"),
    (dict(residual_scale="a"), "residual_scale"), (dict(u_max=True), "u_max"),
    (dict(w_vel=[1.0]), "w_vel"), (dict(obs_scale=1j), "obs_scale"),
    (dict(divergence_bound="1e4"), "divergence_bound"), (dict(controller=True), "controller"),
    (dict(control=None), "control"), (dict(render_mode=1), "render_mode"),
    (dict(family=["train"]), "family"), (dict(scenario=["paper"]), "scenario"),
])
def test_bad_env_options_are_named(kwargs, name):
    raises_named(name, lambda: make_env(duration=SHORT, **kwargs))


def test_shared_reward_accepts_numpy_bool():
    env = make_env("paper", duration=SHORT, shared_reward=np.bool_(True))
    assert env.feats.shared_reward is True


def test_gym_options():
    raises_named("state_in_info", lambda: LeaderFollowerGymEnv("paper", state_in_info="yes",
                                                               duration=SHORT))


@pytest.mark.integration
def test_vec_options():
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    raises_named("num_envs", lambda: L.make_vec_env("paper", num_envs=True, duration=SHORT))
    raises_named("num_envs", lambda: L.make_vec_env("paper", num_envs=10**400, duration=SHORT))


# ------------------------------------------------------------------ 3. actions
BAD_ACTIONS = ["0.5", np.array(["1"]), True, np.array([True]), [True], 1j, np.array([1j]),
               [1 + 0j], 10**400, [10**400], {}, object()]


@pytest.mark.parametrize("bad", BAD_ACTIONS, ids=[type(b).__name__ + str(i)
                                                  for i, b in enumerate(BAD_ACTIONS)])
def test_parallel_bad_action_entries(bad):
    env = make_env("paper", duration=SHORT)
    env.reset(seed=0)
    raises_named("actions['follower_2']", lambda: env.step({**zeros(env), "follower_2": bad}),
                 ValueError)
    env.step(zeros(env))  # still usable


def test_parallel_good_action_types_still_accepted():
    env = make_env("paper", duration=SHORT)
    env.reset(seed=0)
    for act in (np.zeros(1, np.float32), np.zeros(1), np.zeros(1, np.int64), [0.0], [0],
                (np.float64(0.0),), np.array(0.0)[None]):
        env.step({a: act for a in env.agents})


@pytest.mark.parametrize("bad", ["abc", np.ones(5, bool), np.ones(5) * 1j, [10**400] * 5,
                                 [True] * 5, np.array(["1"] * 5)])
def test_gym_bad_action(bad):
    env = LeaderFollowerGymEnv("paper", duration=SHORT)
    env.reset(seed=0)
    raises_named("action", lambda: env.step(bad), ValueError)
    env.step(np.zeros(5, np.float32))


@pytest.mark.parametrize("bad", ["abc", np.ones((10, 1), bool), np.ones((10, 1)) * 1j,
                                 [[10**400]] * 10, [[True]] * 10])
@pytest.mark.integration
def test_vec_bad_actions(bad):
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    venv = L.make_vec_env("paper", num_envs=2, duration=SHORT, seed=0)
    venv.reset()
    raises_named("actions", lambda: venv.step_async(bad), ValueError)
    venv.step(np.zeros((10, 1), np.float32))


# ------------------------------------------------------------------ 4. float32 overflow
@pytest.mark.parametrize("kwargs, name", [
    (dict(obs_scale=1e300), "obs_scale"), (dict(divergence_bound=1e300), "divergence_bound"),
    (dict(obs_scale=1e20, divergence_bound=1e11), "obs_scale"),
])
def test_float32_unsafe_options_are_refused(kwargs, name):
    raises_named(name, lambda: make_env("paper", duration=SHORT, **kwargs))


def test_large_values_flag_divergence_instead_of_reaching_float32_inf():
    # obs_scale * 1e12 positions > 1e30: an accepted configuration whose observations
    # would not fit float32 -> diverged at reset, finite clipped observations and state
    x = np.full(6, 1e12)
    env = make_env("paper", duration=SHORT, obs_scale=1e20, divergence_bound=1e4, x_init=x)
    obs, infos = env.reset(seed=0)
    assert infos["follower_1"]["diverged"]
    assert all(np.all(np.isfinite(o)) for o in obs.values())
    assert np.all(np.isfinite(env.state()))
    _, rew, term, _, infos = env.step(zeros(env))
    assert all(term.values()) and infos["follower_1"]["diverged"]
    assert all(np.isfinite(r) for r in rew.values())


def test_blow_up_with_the_largest_bound_terminates_finite():
    env = make_env("paper", control="direct", u_max=1e38, divergence_bound=1e15,
                   obs_scale=1e15, duration=SHORT)
    env.reset(seed=0)
    for _ in range(10):
        obs, rew, term, _, infos = env.step({a: np.full(1, 1e38) for a in env.agents})
        assert all(np.all(np.isfinite(o.astype(np.float32))) for o in obs.values())
        assert all(np.isfinite(np.float32(r)) for r in rew.values())
        assert np.all(np.isfinite(env.state()))
        if any(term.values()):
            break
    assert all(term.values()) and infos["follower_1"]["diverged"]


def test_state_never_inf_even_when_the_batch_is():
    env = make_env("paper", duration=SHORT)
    env.reset(seed=0)
    env.batch.y[0, :] = np.inf
    env.batch.out[0, :] = -np.inf
    env.feats.compute()
    assert env.feats.div[0] and np.all(np.isfinite(env.state()))


# ------------------------------------------------------------------ 5. simulate()
def test_simulate_flags_divergence_on_the_trajectory():
    tr = L.simulate("paper", integrator="rk4", dt=1.0, substeps=1)
    assert tr.diverged and tr.t_diverged is not None and tr.t_diverged < 100.0
    assert tr.t[-1] == tr.t_diverged and len(tr.t) < tr.scenario.n_steps + 1
    for arr in (tr.x, tr.x0, tr.v, tr.u, *tr.estimates.values()):
        assert np.all(np.isfinite(arr)) and arr.shape[0] == len(tr.t)
    assert np.abs(tr.x).max() < 1e10  # not 1e128
    ok = L.simulate("paper", duration=20.0)
    assert not ok.diverged and ok.t_diverged is None and len(ok.t) == 401
    raises_named("divergence_bound", lambda: L.simulate("paper", divergence_bound=-1.0))


def test_record_cuts_only_the_diverged_slot():
    from lfdo_env.core.simulate import record
    from lfdo_env.core.system import Batch, instantiate

    sc = L.get_scenario("paper", duration=20.0)
    batch = Batch([instantiate(sc)] * 2)
    boost = np.zeros((2, 5, 1))
    boost[1] = 1e3  # slot 1 pushed away by a huge input offset

    trajs = record(batch, sc.n_steps, offsets=lambda k: boost)
    assert not trajs[0].diverged and len(trajs[0].t) == sc.n_steps + 1
    assert trajs[1].diverged and len(trajs[1].t) < sc.n_steps + 1
    np.testing.assert_array_equal(trajs[0].x, L.simulate("paper", duration=20.0).x)


# ------------------------------------------------------------------ 6. extreme graphs
def test_extreme_leader_link_is_reachable():
    sc = L.get_scenario("paper", leader_links=[1e10, 0, 0, 0, 0])
    assert sc.graph_obj.eigenvalues.shape == (5,)  # kept for reporting
    g = L.make_graph("line", 3, leader_links=[0, 0, 1e-12])
    assert g.n == 3
    raises_named("graph: the leader is not globally reachable", lambda: L.make_graph(
        np.array([[0, 1e10, 0], [1e10, 0, 0], [0, 0, 0]]), leader_links=[1, 0, 0]), L.GraphError)
    raises_named("graph", lambda: L.make_graph(np.array([[0, 1e308], [1e308, 0]]),
                                               leader_links=[1e308, 0]), L.GraphError)


# ------------------------------------------------------------------ 7. divergence = instability
def test_long_run_tracking_fine_is_not_diverged():
    # The paper's ramp estimates pass a bound of 50 at t ~ 100 s while tracking and
    # estimation errors stay below 35: the old criterion (any entry beyond the bound)
    # ended this episode; the instability criterion does not.
    env = make_env("paper", duration=150.0, divergence_bound=50.0)
    env.reset(seed=0)
    act = zeros(env)
    while env.agents:
        _, _, term, trunc, _ = env.step(act)
    assert not any(term.values()) and all(trunc.values())
    assert np.abs(env.batch.out[0, kn.OUT_F]).max() > 50.0
    tr = L.simulate("paper", duration=150.0, divergence_bound=50.0)
    assert not tr.diverged and len(tr.t) == 3001


@pytest.mark.parametrize("order", [1, 2])
def test_criterion_on_large_but_correct_estimates(order):
    # Short-cut of make_env("paper", duration=25000): at t = 25000 s the ramp f_5 = 12500
    # is beyond the default bound; with correct estimates the state is not diverged.
    env = make_env("paper-first-order" if order == 1 else "paper", duration=25000.0)
    env.reset(seed=0)
    b, f = env.batch, env.feats
    b.step_idx[0] = int(round(24999.0 / b.dt))
    env.step(zeros(env))
    t = float(b.t[0])
    sv = b.signal_values(0, t)[0]  # (N + 2, D): u0, f0, f_i
    x0 = b.block("x0")[0].copy()
    b.block("x0")[0] = x0 + 1e6  # a leader far away, tracked exactly
    b.block("x")[0] = x0 + 1e6 + 0.5
    out = b.out[0]
    out[kn.OUT_U0] = sv[0] + 0.1
    out[kn.OUT_F0] = sv[1] - 0.1
    out[kn.OUT_F] = sv[2:] + 0.2
    if order == 2:
        out[kn.OUT_V0] = b.block("v0")[0]
        out[kn.OUT_V] = b.block("v")[0]
    assert np.abs(sv[2:]).max() > 1e4 and np.abs(out).max() > 1e4
    f.compute()
    assert not f.div[0]
    assert np.all(np.isfinite(f.obs)) and np.all(np.isfinite(f.rew))
    out[kn.OUT_F, 4] = 0.0  # follower 5's estimate is off by 12500: unstable
    f.compute()
    assert f.div[0]
    out[kn.OUT_F] = sv[2:]
    f.compute()
    assert not f.div[0]
    b.block("x")[0, 2] += 2e4  # follower 3 lost the leader
    f.compute()
    assert f.div[0]


def test_genuinely_unstable_run_terminates():
    env = make_env("paper", integrator="rk4", dt=1.0, duration=200.0)
    env.reset(seed=0)
    for _ in range(200):
        obs, rew, term, trunc, infos = env.step(zeros(env))
        assert all(np.all(np.isfinite(o)) for o in obs.values())
        if any(term.values()):
            break
    assert all(term.values()) and infos["follower_1"]["diverged"] and infos["follower_1"]["t"] < 200


# ------------------------------------------------------------------ 8. reset options
def test_reset_scenario_option_plays_that_scenario_once():
    env = make_env("paper", duration=SHORT)
    other = L.get_scenario("paper", k=2.0, duration=1.0, x_init=np.arange(6.0))
    obs, _ = env.reset(seed=0, options={"scenario": other})
    assert env.scenario is other and env._n_steps == 20
    assert obs["follower_1"][0] == pytest.approx(0.1 * 1.0)  # obs_scale * x_1
    env.reset(seed=0, options={})
    assert env.scenario is env.base_scenario
    env.reset(options={"scenario": "paper"})
    assert env.scenario.name == "paper" and env.scenario.duration == 100.0
    # the same episode as an env built on that scenario
    ref = make_env(other)
    a, _ = ref.reset(seed=3)
    b, _ = env.reset(seed=3, options={"scenario": other})
    for _ in range(5):
        a, *_ = ref.step(zeros(ref))
        b, *_ = env.step(zeros(env))
    np.testing.assert_array_equal(a["follower_3"], b["follower_3"])


def test_reset_scenario_option_with_a_family_and_in_the_gym_view():
    env = make_env("paper", family="train", duration=SHORT)
    env.reset(seed=0, options={"scenario": "paper"})
    assert env.scenario.name == "paper"
    env.reset(seed=0)
    assert env.scenario.name == "paper/train"
    g = LeaderFollowerGymEnv("paper", duration=SHORT)
    g.reset(seed=0, options={"scenario": L.get_scenario("paper", k=3.0)})
    assert g.par_env.scenario.k == 3.0
    raises_named("options", lambda: g.reset(options="scenario"))
    raises_named('options["scenario"]', lambda: g.reset(options={"scenario": "paper-first-order"}))


@pytest.mark.parametrize("options, name", [
    ("paper", "options"), (["scenario"], "options"), ({"scenaro": "paper"}, "options"),
    ({"seed": 1}, "options"), ({"scenario": 5}, 'options["scenario"]'),
    ({"scenario": None}, 'options["scenario"]'), ({"scenario": "nope"}, 'options["scenario"]'),
    ({"scenario": "paper-first-order"}, 'options["scenario"]'),
    ({"scenario": L.get_scenario("paper", dim=2)}, 'options["scenario"]'),
    ({"scenario": L.get_scenario("paper", dt=0.1)}, 'options["scenario"]'),
    ({"scenario": L.get_scenario("paper", substeps=2)}, 'options["scenario"]'),
    ({"scenario": L.get_scenario("paper", observer_substeps=1)}, 'options["scenario"]'),
    ({"scenario": L.get_scenario("paper", integrator="rk4")}, 'options["scenario"]'),
    ({"scenario": L.get_scenario("paper", graph="ring", n_followers=4, x_init=None,
                                 v_init=None, follower_disturbances=sg.ramp(0.1))},
     'options["scenario"]'),
])
def test_reset_bad_options(options, name):
    env = make_env("paper", duration=SHORT)
    raises_named(name, lambda: env.reset(seed=0, options=options))
    env.reset(seed=0, options=None)


@pytest.mark.integration
def test_vec_env_reset_options():
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    venv = L.make_vec_env("paper", num_envs=2, duration=SHORT, seed=0)
    venv.set_options({"scenario": L.get_scenario("paper", k=2.0)})
    venv.reset()
    assert [s.k for s in venv.scenarios] == [2.0, 2.0]
    venv.reset()  # options apply to one reset only (SB3 semantics)
    assert [s.k for s in venv.scenarios] == [0.5, 0.5]
    venv.set_options({"bogus": 1})
    raises_named("options", venv.reset)
    venv.set_options([{"scenario": "paper-first-order"}] + [{}] * 9)
    raises_named('options["scenario"]', venv.reset)


@pytest.mark.parametrize("seed", ["a", -1, 1.5, True, [1, 2]])
def test_reset_bad_seed(seed):
    raises_named("seed", lambda: make_env("paper", duration=SHORT).reset(seed=seed))
    raises_named("seed", lambda: LeaderFollowerGymEnv("paper", duration=SHORT).reset(seed=seed))


# ------------------------------------------------------------------ 9. bools and signals
@pytest.mark.parametrize("make, name", [
    (lambda: sg.step(float("nan"), 1.0), "step time"),
    (lambda: sg.step(float("inf"), 1.0), "step time"),
    (lambda: sg.step(1.0, float("nan")), "step height"),
    (lambda: sg.sinusoid(1.0, float("nan")), "sinusoid frequency"),
    (lambda: sg.sinusoid(1.0, "fast"), "sinusoid frequency"),
    (lambda: sg.sinusoid(1.0, 1.0, float("inf")), "sinusoid phase"),
    (lambda: sg.cosine(float("nan"), 1.0), "sinusoid amplitude"),
    (lambda: sg.ramp(float("nan")), "ramp slope"),
    (lambda: sg.ramp(1.0, offset=10**400), "ramp offset"),
    (lambda: sg.constant("x"), "constant"),
    (lambda: sg.constant(True), "constant"),
    (lambda: sg.smooth_random(float("nan")), "smooth_random rate"),
    (lambda: sg.smooth_random(True), "smooth_random rate"),
    (lambda: sg.smooth_random(1.0, n_terms=0), "smooth_random n_terms"),
    (lambda: sg.smooth_random(1.0, freq_range=5), "smooth_random freq_range"),
    (lambda: sg.smooth_random(1.0, freq_range=(0.1, float("nan"))), "smooth_random freq_range"),
    (lambda: sg.smooth_random(1.0, offset=float("inf")), "smooth_random offset"),
    (lambda: sg.Parametric(steps=((float("nan"), np.ones(1)),)), "signal steps[0] time"),
])
def test_signal_parameters_must_be_finite(make, name):
    raises_named(name, make)


# ------------------------------------------------------------------ property-based fuzzing
ADVERSARIAL = [
    10**400, -10**400, 2**63, 2**64, -1, 0, 1, 2, 3, 7, 1e-320, 1e-9, 0.5, 2.0, 1e10, 1e300,
    -1e300, float("inf"), float("-inf"), float("nan"), "a", "1", "", "paper", True, False,
    np.bool_(True), [1, 2], [], [[1.0]], [0.0] * 5, [1.0] * 6, np.ones(3), np.ones((2, 2)),
    np.full(5, np.nan), None, 1j, np.complex128(1.0), np.float32(0.5), np.int64(2), {},
    np.array(["x"]), np.array([True] * 5), [10**400] * 5,
]
values = st.sampled_from(ADVERSARIAL)
FUZZ = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                suppress_health_check=list(HealthCheck))
SCENARIO_NAMES = [n for n in OVERRIDES]
ENV_NAMES = [n for n in ENV_OPTIONS if n != "scenario"] + ["order", "dim", "k", "dt",
                                                           "substeps", "graph", "x_init"]
# fields whose expected size follows the follower count: an error may name them when the
# drawn arguments change that count
PER_FOLLOWER = ("x_init", "v_init", "leader_links", "tau", "follower_disturbances")


def _check_named(exc, drawn):
    msg = str(exc)
    names = list(drawn)
    if {"graph", "n_followers"} & set(drawn):
        names += list(PER_FOLLOWER)
    if "dt" in drawn or "duration" in drawn:  # "duration: ... not a whole number of dt"
        names += ["duration"]
    if "dim" in drawn:
        names += ["x_init", "v_init", "leader_input", "leader_disturbance",
                  "follower_disturbances"]
    assert any(msg.startswith(n) for n in names), (drawn, msg)


def _finite_outputs(env, obs, rew=None):
    assert all(np.all(np.isfinite(o)) for o in obs.values())
    if rew is not None:
        assert all(np.isfinite(r) and np.isfinite(np.float32(r)) for r in rew.values())
    assert np.all(np.isfinite(env.state()))


@FUZZ
@given(st.dictionaries(st.sampled_from(SCENARIO_NAMES), values, min_size=1, max_size=3))
def test_fuzz_get_scenario(overrides):
    kw = {"duration": SHORT, **overrides}
    try:
        sc = L.get_scenario("paper", **kw)
    except (ValueError, TypeError, KeyError) as exc:
        _check_named(exc, kw)
        return
    assert sc.n >= 1 and sc.n_steps >= 1


@FUZZ
@given(st.dictionaries(st.sampled_from(ENV_NAMES), values, min_size=1, max_size=3),
       st.sampled_from([None, 0, 1, 2**40, -1, "s", True, 1.5]),
       st.sampled_from([None, {}, {"scenario": "paper"}, {"scenario": "paper-first-order"},
                        {"x": 1}, "paper", [], {"scenario": 1j}]))
def test_fuzz_make_env_and_reset(kwargs, seed, options):
    kw = {"duration": SHORT, **kwargs}
    try:
        env = make_env("paper", **kw)
    except (ValueError, TypeError, KeyError) as exc:
        _check_named(exc, kw)
        return
    try:
        obs, infos = env.reset(seed=seed, options=options)
    except (ValueError, TypeError, KeyError) as exc:
        assert str(exc).startswith(("seed", "options")), str(exc)
        return
    _finite_outputs(env, obs)
    # a scenario option must be compatible: only "paper" can be, and only if the env kept
    # the paper's order/dim/dt/substeps/integrator
    if isinstance(options, dict) and options.get("scenario") == "paper":
        assert env.scenario.name == "paper"


def _blown_up(env) -> bool:
    """Ground truth: a tracking error beyond the bound or a non-finite value."""
    b = env.batch
    err = b.block("x")[0] - b.block("x0")[0]
    return not (np.all(np.isfinite(b.y)) and np.all(np.isfinite(b.out))
                and np.all(np.abs(err) <= env.divergence_bound))


GOOD_ACTIONS = [np.zeros(1), np.ones(1, np.float32), -np.ones(1), np.full(1, 1e38),
                np.full(1, -1e300), [0.5], [1e6], (2,), np.array([3], np.int64)]
BAD_ACTION_VALUES = GOOD_ACTIONS + [np.full(1, np.nan), np.full(1, np.inf), "a", True, [True],
                                    1j, [10**400], None, [], np.zeros(2), np.zeros((1, 1)),
                                    0.0, np.array(["1"]), {}, np.array([1j])]
AGENTS = [f"follower_{i}" for i in range(1, 6)]
# one step: every agent a real action, then maybe one agent's replaced by an adversarial one
step_actions = st.tuples(st.lists(st.sampled_from(GOOD_ACTIONS), min_size=5, max_size=5),
                         st.none() | st.tuples(st.sampled_from(AGENTS + ["leader"]),
                                               st.sampled_from(BAD_ACTION_VALUES)))


@FUZZ
@given(st.sampled_from([dict(), dict(control="direct", u_max=1e38, divergence_bound=1e15,
                                     obs_scale=1e15),
                        dict(control="direct", u_max=1e6, divergence_bound=50.0),
                        dict(order=1, control="direct", u_max=1e38),
                        dict(residual_scale=1e30, divergence_bound=1e15)]),
       st.lists(step_actions, min_size=1, max_size=8))
def test_fuzz_step(kwargs, plan):
    env = make_env("paper", duration=SHORT, **kwargs)
    obs, _ = env.reset(seed=0)
    _finite_outputs(env, obs)
    for good, bad in plan:
        if not env.agents:
            break
        actions = dict(zip(AGENTS, good, strict=False))
        if bad is not None:
            actions[bad[0]] = bad[1]
        try:
            obs, rew, term, trunc, infos = env.step(actions)
        except (ValueError, TypeError, KeyError) as exc:
            assert str(exc).startswith("actions"), str(exc)
            continue
        _finite_outputs(env, obs, rew)
        if _blown_up(env):
            assert all(term.values()) and infos["follower_1"]["diverged"] is True
        if any(term.values()):
            assert infos["follower_1"]["diverged"] is True and env.agents == []
