"""Policies by name: lfdo_env.ReferencePolicy, load_policy of the classical controllers
(run like lfdo-eval runs them, on any scenario), and the error of a policy run on an env
whose observation layout is not the one it was trained on."""

import csv
import doctest
import json

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env.envs.families import HELDOUT_SEEDS
from lfdo_env.envs.policies import CLASSICAL, TUNED, ClassicalPolicy, layouts


def roll(policy, env, seed=None) -> float:
    """RMS tracking error of one episode of ``policy`` on ``env`` (lfdo-eval's metric:
    ``||x_i - x_0||`` over every step, follower and axis)."""
    obs, _ = env.reset(seed=seed)

    def sq():
        return ((env.batch.block("x")[0] - env.batch.block("x0")[0]) ** 2).sum(axis=1)

    errs = [sq()]
    while env.agents:
        obs, _, term, _, _ = env.step(policy(obs))
        errs.append(sq())
        assert not any(term.values())
    return float(np.sqrt(np.mean(errs)))


def test_reference_policy_is_exported_at_the_top_level_and_its_example_runs():
    assert L.ReferencePolicy is L.envs.ReferencePolicy and "ReferencePolicy" in L.__all__
    assert L.ClassicalPolicy is ClassicalPolicy and "ClassicalPolicy" in L.__all__
    tests = doctest.DocTestFinder().find(L.ReferencePolicy, "ReferencePolicy")
    assert tests and tests[0].examples
    runner = doctest.DocTestRunner()
    for t in tests:
        runner.run(t)
    assert runner.summarize(verbose=False).failed == 0
    env = L.make_env("paper", duration=2.0)
    assert roll(L.ReferencePolicy(env), env) == pytest.approx(
        np.sqrt(np.mean(L.simulate("paper", duration=2.0).tracking_error ** 2)), rel=1e-9)


def test_the_load_policy_example_runs():
    pytest.importorskip("stable_baselines3", reason="its learned policy needs stable-baselines3 "
                                                    "(the sb3 extra)")
    tests = doctest.DocTestFinder().find(L.load_policy, "load_policy")
    assert tests and len(tests[0].examples) >= 8
    runner = doctest.DocTestRunner()
    for t in tests:
        runner.run(t)
    result = runner.summarize(verbose=False)
    assert result.failed == 0 and result.attempted == len(tests[0].examples)


def test_the_classical_names_are_lfdo_evals_and_the_cores():
    from lfdo_env.baselines import evaluate as ev

    designs = {p.name for p in L.list_policies() if p.options is not None}  # adrc, lqr
    assert set(CLASSICAL) == set(ev.CORE_POLICIES) | {ev.TUNED} \
        == set(L.CONTROLLERS) | {TUNED} | designs
    assert L.checkpoints.policy_names() == list(CLASSICAL) + list(L.checkpoints.SHIPPED)


@pytest.mark.parametrize("name", CLASSICAL)
def test_every_classical_policy_loads_and_scores_its_lfdo_eval_row_on_paper(name):
    from lfdo_env.baselines import evaluate as ev

    if name == "lqr":
        pytest.importorskip("control", reason="LQR needs python-control (the classical extra)")

    policy = L.load_policy(name)
    assert isinstance(policy, ClassicalPolicy) and policy.name == name
    assert policy.order is None and policy.dim is None  # any scenario
    env = policy.make_env("paper")
    assert env.controller == policy.controller and env.control == "residual"
    gains = ev.tuned_gains(ev.tuned_path()) if name == TUNED else ()
    row = ev.run_episode(ev.Job(name, "paper", 0, None, gains))
    assert row["status"] == "ok"
    assert roll(policy, env) == pytest.approx(row["rms_error"], rel=1e-12)
    obs, _ = env.reset()
    act = policy(obs)
    assert list(act) == env.possible_agents and all(
        a.shape == (1,) and a.dtype == np.float32 and not a.any() for a in act.values())
    stacked = np.stack(list(obs.values()))
    assert policy(stacked).shape == (5, 1)  # arrays in, arrays out


@pytest.mark.integration
def test_reference_tuned_reproduces_lfdo_evals_rows_on_a_one_scenario_suite(tmp_path):
    """The evaluation's own entry point on paper (and two heldout draws, where the gains
    apply to every family draw): load_policy("reference-tuned") rolled through its
    make_env gives the same per-episode tracking errors."""
    pytest.importorskip("rliable", reason="lfdo-eval needs rliable (the eval extra)")
    from lfdo_env.baselines import evaluate as ev

    out = tmp_path / "eval"
    ev.evaluate(["--policies", TUNED, "--scenarios", "paper", "heldout", "--n-seeds", "2",
                 "--split", "dev", "--workers", "1", "--no-progress", "--no-figure",
                 "--no-pareto", "--out", str(out)])  # dev: the HELDOUT_SEEDS rolled below
    rows = {(r["scenario"], int(r["seed"])): r for r in csv.DictReader(open(out / "results.csv"))}
    assert set(rows) == {("paper", 0), ("heldout", 0), ("heldout", 1)}
    policy = L.load_policy(TUNED)
    doc = json.loads(ev.tuned_path().read_text())
    env = policy.make_env("paper")
    assert (env.scenario.k, env.scenario.l) == (doc["orders"]["2"]["k"], doc["orders"]["2"]["l"])
    mine = {("paper", 0): roll(policy, env)}
    env = policy.make_env("paper", family="heldout")
    for k in range(2):
        mine[("heldout", k)] = roll(policy, env, seed=HELDOUT_SEEDS[k])
        assert env.scenario.k == doc["orders"]["2"]["k"]
    for key, r in rows.items():
        assert r["policy"] == TUNED and r["status"] == "ok"
        assert mine[key] == pytest.approx(float(r["rms_error"]), rel=1e-5)  # csv: 6 digits
        exact = ev.run_episode(ev.Job(TUNED, key[0], key[1], None, ev.tuned_gains(ev.tuned_path())))
        assert mine[key] == pytest.approx(exact["rms_error"], rel=1e-12)
    ref = ev.run_episode(ev.Job("reference", "paper", 0))["rms_error"]
    assert mine[("paper", 0)] < 0.5 * ref  # and the gains are not the paper's


def test_reference_tuned_runs_on_custom_scenarios_with_its_orders_gains():
    policy = L.load_policy(TUNED)
    mine = L.Scenario(name="mine", order=1, graph="ring", n_followers=4, dim=2,
                      x_init=[[0, 0], [1, 2], [-1, 0], [2, -1], [0, 3]], v_init=None,
                      follower_disturbances=L.signals.ramp(0.2), duration=10.0)
    for sc, order in ((mine, 1), (L.get_scenario("paper", dim=3, graph="star", duration=10.0), 2)):
        env = policy.make_env(sc)
        g = policy.gains[order]
        assert ((env.scenario.k, env.scenario.l, float(env.scenario.tau))
                == (g["k"], g["l"], g["tau"]))
        obs, _ = env.reset()
        act = policy(obs)
        assert len(act) == sc.n and all(a.shape == (sc.dim,) for a in act.values())
        tr = L.simulate(L.get_scenario(sc, **g))
        err = (tr.tracking_error ** 2).sum(axis=2)  # ||x_i - x_0||^2, (T, N)
        assert roll(policy, env) == pytest.approx(np.sqrt(np.mean(err)), rel=1e-9)
    # overrides go through make_env as they do for a learned policy; options win
    env = policy.make_env("paper", order=1, n_followers=5, duration=1.0)
    assert env.order == 1 and env.scenario.k == policy.gains[1]["k"]
    assert policy.make_env("paper", k=3.0, duration=1.0).scenario.k == 3.0


@pytest.mark.parametrize("order", [3, 0, -1, True, "2", 2.5, 2.0, [2]])
@pytest.mark.parametrize("name", ["lqr-tuned", "reference", "residual-ppo"])
def test_load_policy_takes_only_the_int_orders_1_and_2(name, order):
    with pytest.raises(L.ConfigError, match=r"^order: expected an integer in \[1, 2\]"):
        L.load_policy(name, order=order)


def test_a_classical_policy_loaded_for_an_order_runs_that_order_only():
    for name in ("lqr-tuned", TUNED, "reference"):
        one = L.load_policy(name, order=1)
        assert one.order == 1 and L.load_policy(name, order=np.int64(1)).order == 1
        with pytest.raises(L.ConfigError, match=r"^scenario: has order 2; the policy was "
                                                r"loaded for order 1"):
            one.make_env("paper")  # never an order-2 env behind order=1
        assert one.make_env("paper-first-order", duration=1.0).order == 1
        assert one.make_env("paper", order=1, duration=1.0).order == 1
        anyorder = L.load_policy(name)
        assert anyorder.order is None
        assert {anyorder.make_env(s, duration=1.0).order
                for s in ("paper", "paper-first-order")} == {1, 2}


@pytest.mark.parametrize("bad", [None, 3, 2.5, b"reference", ["reference"]])
def test_load_policy_names_its_argument_for_what_is_neither_a_name_nor_a_path(bad):
    with pytest.raises(L.ConfigError, match=r"^name_or_path: expected a policy name or a "
                                            r"model path, got "):
        L.load_policy(bad)


def test_classical_policies_refuse_what_they_cannot_do(tmp_path):
    with pytest.raises(L.ConfigError) as err:
        L.load_policy("referense")
    # the close match first, then where every name is listed: not all 41 on one line
    assert "(did you mean 'reference'" in str(err.value) and len(str(err.value)) < 250
    assert "lfdo_env.policy_names()" in str(err.value)
    with pytest.raises(L.ConfigError, match="^model: 'consensus' is a classical controller"):
        L.checkpoints.resolve_model("consensus")  # no model file to resolve
    with pytest.raises(L.ConfigError, match="^train_seed: 'consensus' is a classical"):
        L.load_policy("consensus", train_seed=0)
    with pytest.raises(L.ConfigError, match="^tuned: no tuned gains at"):
        L.load_policy(TUNED, tuned=tmp_path / "missing.json")
    with pytest.raises(L.ConfigError, match="^tuned: only 'reference-tuned'"):
        L.load_policy("reference", tuned=tmp_path / "missing.json")
    one = tmp_path / "order1.json"
    doc = json.loads(L.checkpoints.tuned_path().read_text())
    doc["orders"].pop("2")
    one.write_text(json.dumps(doc))
    policy = L.load_policy(TUNED, tuned=one)
    assert policy.path == one and set(policy.gains) == {1}
    assert policy.make_env("paper-first-order", duration=1.0).scenario.k == doc["orders"]["1"]["k"]
    with pytest.raises(L.ConfigError, match="^order: no 'reference-tuned' gains for order 2"):
        policy.make_env("paper")
    doc["orders"]["1"]["k"] = -1.0
    one.write_text(json.dumps(doc))
    with pytest.raises(L.ConfigError, match=r"orders\.1\.k: expected a positive"):
        L.load_policy(TUNED, tuned=one)
    ref = L.load_policy("reference")
    with pytest.raises(L.ConfigError, match="^control: 'reference' runs inside the simulation"):
        ref.make_env("paper", control="direct")
    with pytest.raises(L.ConfigError, match="^controller: 'reference' runs controller"):
        ref.make_env("paper", controller="consensus")
    # observation lengths shared by two layouts (order 1 dim 5 = order 2 dim 4 = 62): the
    # action size comes from the env the policy built
    assert {d for _, d, _ in layouts(62)} == {4, 5}
    with pytest.raises(L.ConfigError,
                       match="order 1, dim 5, .* or order 2, dim 4.*policy.make_env"):
        ref(np.zeros((5, 62)))
    env = ref.make_env("paper", dim=4, duration=1.0)
    assert ref(np.zeros((5, 62))).shape == (5, 4)
    with pytest.raises(L.ConfigError, match="length 3: no lfdo_env observation layout"):
        ref(np.zeros((5, 3)))
    del env


@pytest.mark.parametrize("as_dict", [True, False])
@pytest.mark.integration
def test_a_policy_on_an_env_without_its_obs_specs_says_which_layouts_and_how_to_fix(as_dict):
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    robust = L.load_policy("residual-ppo-robust", order=2)
    assert robust.obs_specs and robust.obs_dim == 23  # 17 + the error integral + 5 specs
    env = L.make_env("paper", duration=1.0)  # no obs_specs: 17 entries per follower
    obs, _ = env.reset(seed=0)
    with pytest.raises(L.ConfigError) as err:
        robust(obs if as_dict else np.stack(list(obs.values())))
    msg = str(err.value)
    assert msg.startswith("obs: expected observations of length 23")
    for needle in ("order 2, dim 1, obs_specs=True, obs_integral=True", "got shape (5, 17)",
                   "length 17: order 2, dim 1, obs_specs=False", "policy.make_env(scenario",
                   "obs_specs=True, obs_integral=True to lfdo_env.make_env"):
        assert needle in msg, msg
    env = robust.make_env("paper", duration=1.0)  # the fix the message names
    obs, _ = env.reset(seed=0)
    assert set(robust(obs)) == set(env.agents)
    clean = L.load_policy("residual-ppo", order=2)  # the other way round
    with pytest.raises(L.ConfigError, match=r"length 18 .*obs_specs=False.*got shape \(5, 23\) "
                                            r"\(length 23: order 2, dim 1, obs_specs=True, "
                                            r"obs_integral=True\)"):
        clean(obs if as_dict else np.stack(list(obs.values())))
