"""The classical tuner without Ray (lfdo_env.baselines.tuning) and its shipped result,
baselines/models/classical-tuned.json: every entry a registry policy that runs, its dev
metrics reproduced by re-scoring its gains, every budget's pick feasible, test seeds
refused."""

import json
import math

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env import ConfigError
from lfdo_env.baselines import sweep, tuning
from lfdo_env.classical import tuned_policies, tuned_policy_options
from lfdo_env.envs.families import VALIDATION_SEEDS, get_family

DOC = json.loads(sweep.SHIPPED_JSON.read_text())
POLICIES = DOC["policies"]
ENTRIES = [(name, int(o)) for name, e in POLICIES.items() for o in sorted(e["orders"])]
SEEDS = list(VALIDATION_SEEDS[:DOC["dev_seeds"]["count"]])


def needs_control(name: str) -> None:
    """LQR's gains come from python-control (the ``classical`` extra, in ``all``): its
    entries skip in an environment without it (the ``.[test]``-only suite)."""
    if name.startswith("lqr"):
        pytest.importorskip("control", reason="LQR needs python-control (the classical extra)")


# -- the tuner's pieces ----------------------------------------------------------------------
def test_budget_names_and_policy_names():
    assert tuning.policy_name("reference", "total", 1.2) == "reference-tuned"
    assert tuning.policy_name("reference", "track", 1.2) == "reference-tuned@track1.2"
    assert tuning.policy_name("reference", None, None) == "reference-tuned@free"
    assert tuning.policy_name("reference", "total", 1.2, "noisy") == "reference-tuned-noisy"
    assert tuning.policy_name("adrc", "total", 2.0) == "adrc-tuned@total2"


def test_objective_penalises_only_the_budget_excess():
    paper = {"total_effort": 100.0, "tracking_effort": 1.0, "peak_u_transient": 5.0}
    inside = {"rms": 0.5, "total_effort": 120.0, "diverged": 0}
    outside = {"rms": 0.5, "total_effort": 240.0, "diverged": 0}
    assert tuning.objective(inside, paper, "total", 1.2) == pytest.approx(math.log(0.5))
    assert tuning.objective(outside, paper, "total", 1.2) == pytest.approx(
        math.log(0.5) + 10 * math.log(2.0))
    assert tuning.objective({**outside, "diverged": 1}, paper, None, None) == math.log(1e4)
    rows = [{"rms": 0.4, "total_effort": 130.0, "diverged": 0}, inside,
            {"rms": 0.1, "total_effort": 100.0, "diverged": 2}]
    assert tuning.ranked(rows, paper, "total", 1.2) == [inside]
    assert tuning.ranked(rows, paper, None, None) == [rows[0], inside]


def test_trust_region_stays_in_the_box():
    box = tuning.SPACES[("reference", 2)]
    r = tuning.trust_region("reference", 2, {**tuning.paper_params("reference", 2), "k": 1000.0})
    for g, (lo, hi) in r.items():
        assert box[g][0] <= lo < hi <= box[g][1]
    assert r["k"] == (125.0, 1024.0)


def test_options_of_each_design_match_lfdo_env_classical():
    needs_control("lqr")
    from lfdo_env.classical import adrc_gains, leso_gains, lqr_gains

    assert tuning.options("reference", 1, {"k": 2.0}) == {"controller": "reference", "k": 2.0}
    a = tuning.options("adrc", 2, {"omega_c": 2.0, "omega_o": 3.0, "tau": 0.5, "f0_rate": 2.0})
    assert a == {**adrc_gains(2, 2.0, 3.0), "tau": 0.5, "f0_rate": 2.0}
    q = tuning.options("lqr", 2, {"q1": 4.0, "q2": 1.0, "omega_o": 2.0, "tau": 1.0,
                                  "f0_rate": 1.0})
    assert q == {**lqr_gains(2, (4.0, 1.0), 1.0, **leso_gains(2, 2.0)), "tau": 1.0,
                 "f0_rate": 1.0}
    with pytest.raises(ConfigError, match="^kv: not a gain of the order-1 reference"):
        tuning.options("reference", 1, {"kv": 2.0})


def test_the_score_is_lfdo_evals_episode():
    """score's per-episode RMS and total effort equal lfdo-eval's reference rows on train."""
    from lfdo_env.baselines.evaluate import Job, run_episode

    sc = tuning.score("reference", 2, tuning.paper_params("reference", 2), VALIDATION_SEEDS[:2])
    for j in range(2):
        r = run_episode(Job("reference", "train", j))
        assert sc["per_episode"][j]["rms"] == pytest.approx(r["rms_error"], rel=1e-12)
        assert sc["per_episode"][j]["total_effort"] == pytest.approx(r["effort"], rel=1e-12)
        assert sc["per_episode"][j]["peak_u"] == pytest.approx(r["peak_u"], rel=1e-9)
    assert sc["substeps"] == 1 and sc["diverged"] == 0


def test_tracking_effort_is_the_part_that_moves_the_error():
    """On one episode: u + f - u0 - f0 by hand, and its integral far below the total."""
    tr = L.simulate("paper")
    got = tuning.episode_scores(tr)
    w = tr.u + tr.f - tr.u0[:, None] - tr.f0[:, None]
    w2 = (w ** 2).sum(-1)
    assert got["tracking_effort"] == pytest.approx(
        float(((w2[:-1] + w2[1:]) * tr.scenario.dt / 2).sum(0).mean()), rel=1e-12)
    assert got["tracking_effort"] < 0.05 * got["total_effort"]
    head = tr.t <= 0.1 * tr.scenario.duration + 1e-9
    assert got["peak_u_transient"] == pytest.approx(np.sqrt((tr.u[head] ** 2).sum(-1).max()))


def test_high_gains_get_substeps_when_rk4_diverges():
    """First order k = 32 diverges at one sub-step (issue 18); the search's rule retries."""
    p = {**tuning.paper_params("reference", 1), "k": 32.0}
    one = tuning.score("reference", 1, p, VALIDATION_SEEDS[:2], substeps=1)
    auto = tuning.score("reference", 1, p, VALIDATION_SEEDS[:2])
    assert one["diverged"] > 0 and math.isinf(one["rms"])
    assert auto["diverged"] == 0 and auto["substeps"] in (4, 16) and auto["rms"] < 0.5


def test_test_seeds_are_refused():
    from lfdo_env.envs.families import TEST_SEEDS as test

    with pytest.raises(ConfigError, match="^seeds: seed 7000000 lies in the sealed test split"):
        tuning.score("reference", 2, tuning.paper_params("reference", 2), [test[0]])
    with pytest.raises(ConfigError, match="sealed test split"):
        tuning.refuse_test_seeds([VALIDATION_SEEDS[0], test[5]])
    tuning.refuse_test_seeds(VALIDATION_SEEDS[:16])  # dev seeds pass


# -- the shipped JSON ------------------------------------------------------------------------
def test_the_json_names_every_budget_and_family():
    names = set(POLICIES)
    for m, rs in tuning.BUDGETS.items():
        for r in rs:
            assert tuning.policy_name("reference", m, r) in names
    assert "reference-tuned@free" in names
    for d in ("adrc", "lqr"):
        assert {tuning.policy_name(d, m, r) for m, rs in tuning.DESIGN_BUDGETS.items()
                for r in rs} | {f"{d}-tuned@free"} <= names
    skipped = DOC["search"].get("skipped", {})
    for fam in tuning.ROBUSTNESS:
        if fam in skipped:  # the paper gains diverge there: no budget unit (said why)
            assert DOC["paper"][fam]["2"]["diverged"] and f"reference-tuned-{fam}" not in names
            continue
        assert set(POLICIES[f"reference-tuned-{fam}"]["orders"]) == {"2"}
    assert set(skipped) <= {"compound"}  # the one family no classical controller solves
    assert DOC["dev_seeds"] == {"name": "VALIDATION_SEEDS", "first": VALIDATION_SEEDS[0],
                                "count": len(SEEDS)}
    assert {n for n, e in POLICIES.items() if e["evaluate"]} == set(sweep.DEFAULT_EVALUATED)


@pytest.mark.parametrize("name, order", ENTRIES)
def test_each_pick_is_feasible_and_its_options_are_its_params(name, order):
    needs_control(name)
    e = POLICIES[name]
    o = e["orders"][str(order)]
    paper = DOC["paper"][e["family"]][str(order)]
    b = e["budget"]
    assert tuning.feasible(o["dev"], paper, b["metric"], b["ratio"])
    assert o["dev"]["substeps"] == o["substeps"] and o["options"]["substeps"] == o["substeps"]
    # the gains recomputed from the params: equal up to the last digits, which for LQR
    # come from LAPACK's Riccati solve, whose BLAS kernels follow the CPU (measured:
    # k = 209.5733027615247 in the JSON, ...436 on an AMD EPYC without AVX-512). The
    # policy itself reads the JSON's gains (next line), whatever this machine computes.
    again = {**tuning.options(e["design"], order, o["params"]), "substeps": o["substeps"]}
    assert again.keys() == o["options"].keys()
    for key, v in o["options"].items():
        if isinstance(v, float):
            assert again[key] == pytest.approx(v, rel=1e-12, abs=0.0), key
        else:
            assert again[key] == v, key
    assert tuned_policy_options(name, order) == o["options"]
    for g, v in o["params"].items():  # inside the search box
        lo, hi = tuning.SPACES[(e["design"], order)][g]
        assert lo <= v <= hi


def test_the_picks_beat_the_paper_gains_on_dev():
    for name, order in ENTRIES:
        e = POLICIES[name]
        paper = DOC["paper"][e["family"]][str(order)]
        assert e["orders"][str(order)]["dev"]["rms"] <= paper["rms"], name


@pytest.mark.parametrize("name, order", ENTRIES)
def test_each_entry_loads_as_a_registry_policy_and_runs(name, order):
    entry = L.get_policy(name)
    assert entry.kind == "tuned"
    o = POLICIES[name]["orders"][str(order)]["options"]
    kw = {"order": order} if order == 1 else {}
    if name == "reference-tuned":  # the built-in entry: its file is replaceable (--tuned)
        env = L.load_policy(name).make_env("paper", duration=1.0, **kw)
    else:
        env = L.make_env("paper", controller=name, duration=1.0, **kw)
        via = L.load_policy(name).make_env("paper", duration=1.0, **kw)
        assert via.base_scenario.k == env.base_scenario.k
        via.close()
    assert env.controller == o["controller"]
    sc = env.base_scenario
    for g, v in o.items():
        if g != "controller":
            assert np.all(getattr(sc, g) == v), g
    env.reset(seed=0)
    for _ in range(3):
        env.step({a: np.zeros(env.batch.dim, np.float32) for a in env.agents})
    env.close()


def test_a_family_entry_has_no_first_order_gains():
    with pytest.raises(ConfigError, match="^order: 'reference-tuned-noisy' has no tuned gains"):
        L.make_env("paper", controller="reference-tuned-noisy", order=1)


def dev_check(name, order):
    e = POLICIES[name]
    o = e["orders"][str(order)]
    again = tuning.public(tuning.score(e["design"], order, o["params"], SEEDS, e["family"],
                                       substeps=o["substeps"]))
    want = dict(o["dev"])
    if getattr(get_family(e["family"]), "gain_range", None) is not None:
        # recorded before the tracking effort had g_i (issue 28): tests/test_metrics.py
        # checks that number against the old definition
        del again["tracking_effort"], want["tracking_effort"]
    assert again == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize("name", ["reference-tuned", "reference-tuned@track1.2", "adrc-tuned",
                                  "lqr-tuned"])
def test_recorded_dev_metrics_are_reproduced(name):
    needs_control(name)
    for order in sorted(POLICIES[name]["orders"]):
        dev_check(name, int(order))


@pytest.mark.slow
@pytest.mark.parametrize("name, order", ENTRIES)
def test_every_recorded_dev_metric_is_reproduced(name, order):
    needs_control(name)
    dev_check(name, order)


def test_the_paper_row_is_the_paper_gains_score():
    for fam, orders in DOC["paper"].items():
        for o, rec in orders.items():
            if fam == "train":
                again = tuning.score("reference", int(o), tuning.paper_params("reference", int(o)),
                                     SEEDS, fam, substeps=1)
                assert tuning.public(again) == pytest.approx(rec, rel=1e-9)


def test_registry_defaults_and_the_eval_job():
    from lfdo_env.baselines.evaluation.jobs import CORE_POLICIES, default_policies

    d = default_policies()
    for name in sweep.DEFAULT_EVALUATED:
        assert name in d
    assert "reference-tuned@track1" not in d and "reference-tuned-hard" not in d
    assert "adrc" not in d and "lqr" not in d  # the untuned designs: opt-in
    assert all(n in CORE_POLICIES for n in POLICIES if n != "reference-tuned")


def test_lfdo_eval_runs_a_tuned_entry_as_its_options(tmp_path):
    """lfdo-eval's row of reference-tuned@free = simulate with its stored options; a
    family entry's first-order rows are skipped, not errors."""
    from lfdo_env.baselines.evaluate import Job, run_episode

    row = run_episode(Job("reference-tuned@free", "paper-first-order", 0))
    o = dict(tuned_policy_options("reference-tuned@free", 1))
    tr = L.simulate("paper-first-order", controller=o.pop("controller"), **o)
    err = np.linalg.norm(tr.x - tr.x0[:, None], axis=-1)
    assert row["status"] == "ok"
    assert row["rms_error"] == pytest.approx(float(np.sqrt(np.mean(err ** 2))), rel=1e-9)
    skip = run_episode(Job("reference-tuned-noisy", "paper-first-order", 0))
    assert skip["status"] == "no tuned gains for order 1"


def test_the_pareto_rows_hold_every_classical_policy():
    from lfdo_env.baselines.evaluation.pareto import pareto_sweep

    rows = pareto_sweep(["paper-first-order"], 1, ks=(0.5, 4.0))
    fronts = {r["policy"]: r for r in rows if r["front"] != "k-sweep"}
    want = {n for n, e in POLICIES.items() if e["family"] == "train" and "1" in e["orders"]}
    assert set(fronts) == want
    for name, r in fronts.items():
        for m in ("rms_error", "effort", "tracking_effort", "peak_u", "peak_u_transient"):
            assert math.isfinite(r[m]), (name, m)
        assert r["budget"] == POLICIES[name]["budget"]["name"]
    k05 = next(r for r in rows if r["front"] == "k-sweep" and r["k"] == 0.5)
    ref = L.simulate("paper-first-order")
    assert k05["rms_error"] == pytest.approx(
        float(np.sqrt(np.mean(np.linalg.norm(ref.x - ref.x0[:, None], axis=-1) ** 2))))


def test_reading_a_broken_file_names_the_field(tmp_path):
    bad = tmp_path / "t.json"
    doc = {"policies": {"x": {**POLICIES["reference-tuned"]}}}
    doc["policies"]["x"]["orders"] = {"2": {**POLICIES["reference-tuned"]["orders"]["2"],
                                            "options": {"controller": "reference", "k": -1.0}}}
    bad.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=r"policies\.x\.orders\.2\.options\.k"):
        tuned_policies(bad)


def test_the_docs_block_is_rendered_from_the_json():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "docs" / "render_classical.py"
    spec = importlib.util.spec_from_file_location("render_classical", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--check"]) == 0, "docs/baselines.md is stale: python docs/render_classical.py"


def test_the_sweep_checks_its_json_before_replacing_the_files(tmp_path):
    """lfdo-sweep --classical's writer: a document its readers would refuse is a ConfigError
    naming the field, with the files already there left as they were; a good one replaces
    both files whole (classical-tuned.json, and reference-tuned.json beside it)."""
    path, legacy = tmp_path / "classical-tuned.json", tmp_path / "reference-tuned.json"
    path.write_text("old"), legacy.write_text("old legacy")
    bad = json.loads(json.dumps(DOC))
    bad["policies"]["adrc-tuned"]["orders"]["2"]["options"]["k"] = -1.0
    with pytest.raises(ConfigError, match=r"policies\.adrc-tuned\.orders\.2\.options\.k"):
        sweep.write_json(path, bad)
    bad = json.loads(json.dumps(DOC))
    bad["policies"]["reference-tuned"]["orders"]["2"]["params"]["k"] = "fast"
    with pytest.raises(ConfigError, match=r"reference-tuned\.json.*orders\.2\.k"):
        sweep.write_json(path, bad)
    assert path.read_text() == "old" and legacy.read_text() == "old legacy"
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name, legacy.name]
    sweep.write_json(path, DOC)
    assert json.loads(path.read_text()) == DOC
    assert json.loads(legacy.read_text()) == sweep.legacy_document(DOC)
    assert tuned_policies(path) == DOC["policies"]
