"""Actuator limits (``input_limit``, ``anti_windup``) and the ``saturated`` family: off is
the paper's system bitwise, the applied input never exceeds the limit, the disturbance
observer with anti-windup keeps its printed error dynamics while the actuator saturates,
and the family draws ``train``'s episode plus a feasible limit."""

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env.core import signals as sg
from lfdo_env.core.layout import OUT_U
from lfdo_env.core.system import instantiate
from lfdo_env.envs.families import DEV_SEEDS, get_family, tracking_need
from lfdo_env.errors import ConfigError
from lfdo_env.registry import controller_options

SHORT = dict(duration=10.0)


def _same(a, b) -> bool:
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("x", "v", "u", "f"))


@pytest.mark.parametrize("order", [1, 2])
def test_a_limit_that_never_binds_is_bitwise_no_limit(order):
    """The axes kernel with a limit far above every input, and with anti-windup on but no
    limit, runs the same numbers as without the axis (another axis on, so both runs take
    the axes variant; the paper's variant is held to its digests by test_axes)."""
    name = "paper" if order == 2 else "paper-first-order"
    ref = L.simulate(L.get_scenario(name, input_gain=0.9, **SHORT), seed=0)
    for over in (dict(input_limit=1e9), dict(anti_windup=True),
                 dict(input_limit=1e9, anti_windup=True)):
        run = L.simulate(L.get_scenario(name, input_gain=0.9, **SHORT, **over), seed=0)
        assert _same(ref, run), over


def test_off_is_the_paper_variant():
    sc = L.get_scenario("paper", input_limit=None, anti_windup=False)
    assert not sc.axes_on and L.get_scenario("paper", input_limit=5.0).axes_on


@pytest.mark.parametrize("controller", ["reference", "observer-pd", "adrc"])
@pytest.mark.parametrize("aw", [False, True])
def test_the_applied_input_never_exceeds_the_limit(controller, aw):
    sc = L.get_scenario("paper", input_limit=3.0, anti_windup=aw, **SHORT)
    tr = L.simulate(sc, controller=controller, seed=0)
    assert np.abs(tr.u).max() <= 3.0
    assert np.abs(tr.u).max() == 3.0  # binding: every design asks for more at the start


def test_the_env_clips_the_residual_too():
    """Full-scale residual actions on ``saturated``: the recorded applied input of every
    follower, every step, stays within the episode's limit."""
    env = L.make_env(family="saturated", controller="lqr-tuned", duration=20.0)
    for seed in (DEV_SEEDS[0], DEV_SEEDS[1]):
        obs, _ = env.reset(seed=seed)
        limit, sc = env.scenario.input_limit, env.scenario
        # the limit was drawn on the very signals this episode runs (a copy of its RNG)
        need = tracking_need(env.batch.instances[0].signals, sc.dim, sc.dt, sc.n_steps)
        assert 1.2 <= limit / need <= 3.0
        peak = 0.0
        while env.agents:
            act = {a: np.ones(env.action_space(a).shape, np.float32) for a in env.agents}
            env.step(act)
            peak = max(peak, float(np.abs(env.batch.out[0, OUT_U]).max()))
        assert 0.0 < peak <= limit
        assert peak == limit  # the full residual saturates


def test_anti_windup_keeps_the_observers_error_dynamics():
    """(fi-estimation-first) with a constant f_i: the estimation error obeys e_f' = -l e_f
    whatever the input, because x_i' and the observer both see the applied input; Euler
    steps make it the geometric sequence of the unlimited run. Without anti-windup the
    observer reads the commanded input, the clipped part enters hat f_i and the sequence
    breaks while the actuator saturates."""
    base = dict(follower_disturbances=sg.constant(2.0), integrator="euler", **SHORT)

    def ratios(**over):
        tr = L.simulate(L.get_scenario("paper-first-order", **base, **over), controller="adrc",
                        seed=0)
        e = (tr.estimates["f"] - tr.f).ravel()
        keep = np.abs(e[:-5]) > 1e-6  # before round-off dominates
        return (e[5:] / e[:-5])[keep], tr

    free, tr0 = ratios()
    assert np.abs(tr0.u).max() > 2.5  # the limit below binds
    assert np.ptp(free) < 1e-6  # geometric, rate fixed by l and dt
    aw, tr1 = ratios(input_limit=2.5, anti_windup=True)
    assert (np.abs(tr1.u) == 2.5).mean() > 0.2  # saturated a fifth of the time
    np.testing.assert_allclose(aw, free[0], rtol=1e-6)
    naive, _ = ratios(input_limit=2.5)
    assert np.abs(naive - free[0]).max() > 0.1


def test_windup_without_anti_windup_and_its_remedy():
    """The high-gain ``lqr-tuned`` design at 1.2x the tracking need: without anti-windup
    the clipped input accumulates in hat f_i and the loop runs away; with it the loop
    tracks about as well as without a limit."""
    core, gains = controller_options("lqr-tuned", 2)
    sc = get_family("saturated").sample(np.random.default_rng(DEV_SEEDS[0]),
                                        L.get_scenario("paper", **gains))
    sc = sc.replace(input_limit=1.2 * _need(sc))
    naive = L.simulate(sc, controller=core, seed=0)
    fixed = L.simulate(sc.replace(anti_windup=True), controller=core, seed=0)
    free = L.simulate(sc.replace(input_limit=None), controller=core, seed=0)

    def rms(tr):
        return float(np.sqrt(np.mean(np.sum((tr.x - tr.x0[:, None]) ** 2, axis=2))))

    assert not fixed.diverged and rms(fixed) < 2.0 * rms(free)
    assert naive.diverged or rms(naive) > 10.0 * rms(fixed)


def _need(sc) -> float:
    inst = instantiate(sc, np.random.default_rng(0))
    return tracking_need(inst.signals, sc.dim, sc.dt, sc.n_steps)


@pytest.mark.parametrize("order,dim", [(2, 1), (1, 2)])
def test_saturated_draws_train_plus_a_feasible_limit(order, dim):
    """For a seed, ``saturated`` is ``heldout``'s episode (scenario and realised signals)
    plus a limit U(1.2, 3) times that episode's tracking need."""
    base = L.get_scenario("paper" if order == 2 else "paper-first-order", dim=dim, **SHORT)
    sat, held = get_family("saturated"), get_family("heldout")
    factors = []
    for seed in range(DEV_SEEDS[0], DEV_SEEDS[0] + 20):
        r1, r2 = np.random.default_rng(seed), np.random.default_rng(seed)
        a, b = sat.sample(r1, base), held.sample(r2, base)
        assert a.input_limit is not None and b.input_limit is None
        assert repr(a.replace(input_limit=None, name=b.name)) == repr(b)
        ia, ib = instantiate(a, r1), instantiate(b, r2)
        t = np.arange(a.n_steps + 1) * a.dt
        for sa, sb in zip(ia.signals, ib.signals, strict=True):
            assert np.array_equal(sa(t, dim), sb(t, dim))
        assert r1.random() == r2.random()  # the limit drew from a copy: same stream after
        factors.append(a.input_limit / tracking_need(ia.signals, dim, a.dt, a.n_steps))
    assert 1.2 <= min(factors) and max(factors) <= 3.0 and np.ptp(factors) > 0.5


def test_the_paper_bounds_refuse_a_limit():
    with pytest.raises(ConfigError, match="input_limit"):
        L.theory.check_assumptions(L.get_scenario("paper", input_limit=5.0))
    L.theory.check_assumptions(L.get_scenario("paper", anti_windup=True))  # an option only


@pytest.mark.parametrize("field,value", [("input_limit", 0.0), ("input_limit", -1.0),
                                         ("input_limit", float("nan")),
                                         ("input_limit", float("inf")), ("input_limit", "5"),
                                         ("input_limit", True), ("anti_windup", "yes"),
                                         ("anti_windup", 1)])
def test_bad_values_name_the_field(field, value):
    with pytest.raises(ConfigError, match=f"^{field}"):
        L.get_scenario("paper", **{field: value})
    with pytest.raises(ConfigError, match=field):
        L.make_env("paper", **{field: value})


def test_anti_windup_siblings_run_their_design_with_the_option():
    from lfdo_env.registry import ANTI_WINDUP, get_policy

    for name in ANTI_WINDUP:
        base, aw = controller_options(name, 2), controller_options(f"{name}-aw", 2)
        assert aw == (base[0], {**base[1], "anti_windup": True})
        assert not get_policy(f"{name}-aw").evaluate  # not among lfdo-eval's defaults
    env = L.make_env(family="saturated", controller="lqr-tuned-aw")
    env.reset(seed=DEV_SEEDS[0])
    assert env.scenario.anti_windup and env.scenario.input_limit > 0


def _calibration():
    from conftest import load_script

    return load_script("examples/saturation_calibration.py")


def test_the_calibration_table_is_rendered_from_its_data():
    """docs/robustness.md's saturation table (and the rate paragraph) are
    examples/saturation_calibration.py's rendering of docs/data/saturation*.json, the
    table measured at this draw version on dev seeds."""
    import json

    from lfdo_env.envs.fastdraw import DRAW_VERSION

    cal = _calibration()
    res = json.loads(cal.DATA.read_text())
    assert res["draw_version"] == DRAW_VERSION and res["seeds"].startswith("DEV_SEEDS[:")
    assert list(res["policies"]) == list(cal.POLICIES)
    assert cal.render(check=True) == 0


def test_the_input_rate_measurement_is_what_the_code_measures_now():
    """docs/data/saturation_rate.json is what ``rate_quantiles`` gives today on its dev
    seeds (100 episodes of the paper's controller, seconds), and it says what the page
    says: the paper's controller moves its input faster than the need, on every episode."""
    import json

    cal = _calibration()
    res = json.loads(cal.RATE_DATA.read_text())
    seeds = int(res["seeds"].removeprefix("DEV_SEEDS[:").removesuffix("]"))
    now = cal.rate_quantiles(seeds)
    assert now["command"] == res["command"] and now["quantiles"] == res["quantiles"]
    np.testing.assert_allclose(now["whole"], res["whole"], rtol=1e-9)
    np.testing.assert_allclose(now["after_1s"], res["after_1s"], rtol=1e-9)
    assert res["whole"][0] > 1.2 and res["after_1s"][0] > 1.0


def test_the_rate_limit_emulation_holds_its_limit_and_is_exact_when_it_cannot_bind():
    """examples/saturation_calibration.py's emulated rate limit: a limit no step reaches
    leaves the episodes bitwise those without one; a binding limit (1.5x the need's peak
    rate, which the unlimited input exceeds at once) keeps every step of the applied input
    within r dt, on dev episodes, from rest and from the command."""
    cal = _calibration()
    base, scens, need_rate = cal._heldout_batch(2)
    lim, div, worst = cal.rate_limited_rms(base, scens, 1e9 * need_rate, "command", 1e4,
                                           n_steps=40)
    free, free_div, _ = cal.rate_limited_rms(base, scens, 1e9 * need_rate, "command", 1e4,
                                             n_steps=40, limited=False)
    np.testing.assert_array_equal(lim, free)
    assert not div.any() and not free_div.any() and (worst < 1e-3).all()
    for start in ("rest", "command"):
        lim, div, worst = cal.rate_limited_rms(base, scens, 1.5 * need_rate, start, 1e4,
                                               n_steps=40)
        free, _, free_worst = cal.rate_limited_rms(base, scens, 1.5 * need_rate, start, 1e4,
                                                   n_steps=40, limited=False)
        assert (free_worst > 1.5).all()  # the unlimited input steps faster than the limit
        assert (worst <= 1.0 + 1e-6).all(), worst
        assert np.isfinite(lim).all() and not np.array_equal(lim, free)


def test_the_rate_limit_probe_table_is_rendered_from_its_data():
    """docs/robustness.md's probe table is the rendering of its data, measured on dev seeds,
    every start at every factor."""
    import json

    cal = _calibration()
    res = json.loads(cal.PROBE_DATA.read_text())
    assert res["seeds"].startswith("DEV_SEEDS[:")
    assert {(r["start"], r["factor"]) for r in res["rows"]} == {
        (s, f) for s in cal.PROBE_STARTS for f in cal.PROBE_FACTORS}
    assert cal.render(check=True) == 0


@pytest.mark.parametrize("what", ["measure", "rate", "rate-probe"])
def test_the_calibration_script_names_a_bad_seed_count(what, capsys):
    """``--seeds 0`` ends in one line naming ``--seeds``, before anything is measured or
    written (it used to crash inside NumPy or the batch)."""
    cal = _calibration()
    before = cal.PROBE_DATA.read_bytes(), cal.RATE_DATA.read_bytes(), cal.DATA.read_bytes()
    with pytest.raises(SystemExit) as exc:
        cal.main([what, "--seeds", "0"])
    assert exc.value.code == 2 and "--seeds: expected a positive" in capsys.readouterr().err
    assert (cal.PROBE_DATA.read_bytes(), cal.RATE_DATA.read_bytes(),
            cal.DATA.read_bytes()) == before
