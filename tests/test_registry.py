"""The policy registry (lfdo_env.registry) and the versioned observation layout: one table
that load_policy, lfdo-eval and the envs' controller= read; a policy refuses an env whose
observations are laid out differently from those it was trained on."""

from __future__ import annotations

import csv
import importlib.util
import json
import textwrap

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env.core.system import CONTROLLERS
from lfdo_env.envs import observation as ob
from lfdo_env.errors import ConfigError
from lfdo_env.registry import (
    KINDS,
    get_policy,
    list_policies,
    policy_names,
    register_policy,
    unregister_policy,
)
from lfdo_env.shipped import TUNED_SETTINGS

QUICK = ["--no-progress", "--no-figure", "--no-pareto"]


# -- the table and what reads it -----------------------------------------------------------
def test_every_core_controller_is_a_registry_entry_and_the_lists_are_derived():
    from lfdo_env.baselines.evaluation import jobs
    from lfdo_env.checkpoints import SHIPPED
    from lfdo_env.envs.policies import CLASSICAL

    core = {p.name: p for p in list_policies(("classical", "ablation")) if p.options is None}
    designs = {p.name: p for p in list_policies() if p.options is not None}
    assert set(core) == set(CONTROLLERS)
    assert all(p.controller == name for name, p in core.items())
    # classical designs on a core controller, and the tuned entries of classical-tuned.json
    from lfdo_env.classical import tuned_policies
    from lfdo_env.registry import ANTI_WINDUP

    tuned = set(tuned_policies()) - {"reference-tuned"}
    aw = {f"{n}-aw" for n in ANTI_WINDUP}  # the anti-windup siblings (test_saturation.py)
    tuned_aw = {n for n in aw if n[:-3] in tuned | {"reference-tuned"}}
    assert set(designs) == {"adrc", "lqr"} | tuned | aw
    assert all(p.kind == ("tuned" if name in tuned | tuned_aw else "classical")
               and p.controller in CONTROLLERS for name, p in designs.items())
    assert set(CLASSICAL) == set(policy_names(("classical", "ablation", "tuned")))
    assert list(SHIPPED) == policy_names(("learned",))
    assert set(jobs.CORE_POLICIES) == set(CONTROLLERS) | set(designs)
    assert list(jobs.DEFAULT_POLICIES) == [p.name for p in list_policies() if p.evaluate]
    assert {p.kind for p in list_policies()} <= set(KINDS)
    assert policy_names() == L.policy_names() and L.get_policy("reference").kind == "classical"


def test_unknown_names_and_kinds_are_config_errors_listing_the_names():
    with pytest.raises(ConfigError, match=r"^policy: unknown name 'nope'; expected one of "
                                          r"\d+ names \(see lfdo_env\.policy_names\(\)\)"):
        get_policy("nope")
    with pytest.raises(ConfigError, match=r"^kinds: unknown kind 'robot'"):
        list_policies(("robot",))
    with pytest.raises(ConfigError, match=r"'nope' is not a policy name; expected a name of "
                                          r"lfdo_env\.policy_names\(\) or an lfdo-train run"):
        L.load_policy("nope")  # an unknown name that is no path either


def test_the_envs_controller_option_says_what_a_policy_name_is():
    with pytest.raises(ConfigError, match=r"^controller: 'residual-ppo' is a learned policy.*"
                                          r"load_policy\('residual-ppo'\)\.make_env"):
        L.make_env("paper", controller="residual-ppo")
    with pytest.raises(ConfigError, match=r"^controller: unknown controller 'pid'; expected a "
                                          r"core controller \['reference'"):
        L.make_env("paper", controller="pid")


def test_every_base_controller_is_an_envs_controller_at_the_gains_it_stands_for():
    """base_controllers() (lfdo-train --controller, a model config's controller) lists only
    names the env's controller= runs: reference-tuned too, at the gains and substeps
    load_policy('reference-tuned') applies (its shipped reference-tuned.json)."""
    from lfdo_env.registry import base_controllers

    if importlib.util.find_spec("control") is None:
        pytest.skip("lqr needs python-control (the classical extra)")
    for name in base_controllers():
        env = L.make_env("paper", controller=name, duration=0.5)
        assert env.controller in CONTROLLERS, name
    tuned = L.load_policy("reference-tuned")
    for scenario in ("paper", "paper-first-order"):
        mine = L.make_env(scenario, controller="reference-tuned", duration=1.0)
        theirs = tuned.make_env(scenario, duration=1.0)
        assert mine.controller == theirs.controller == "reference"
        gains = {g: getattr(mine.scenario, g) for g in TUNED_SETTINGS}
        assert gains == {g: getattr(theirs.scenario, g) for g in TUNED_SETTINGS}
        assert gains["k"] != L.get_scenario(scenario).k  # not the paper's
    assert L.make_env("paper", controller="reference-tuned", k=3.0).scenario.k == 3.0


# -- user-added policies -------------------------------------------------------------------
class Gain:
    """A user policy: a proportional correction on top of the paper's controller."""

    env_options = {"control": "residual"}
    obs_dim = None

    def __init__(self, order):
        self.order = order

    def make_env(self, scenario="paper", **options):
        return L.make_env(scenario, **{**self.env_options, **options})

    def __call__(self, obs):
        obs = np.asarray(obs)
        return np.clip(-0.5 * obs[..., 1:2], -1, 1).astype(np.float32)  # -k (x_i - x_j) nbrs


@pytest.fixture
def gain_policy():
    register_policy("gain", lambda order, train_seed: Gain(order), summary="a P residual")
    yield "gain"
    unregister_policy("gain")


@pytest.mark.integration
def test_a_registered_policy_loads_by_name_and_runs_in_lfdo_eval(gain_policy, tmp_path):
    pytest.importorskip("rliable", reason="lfdo-eval needs rliable (the eval extra)")
    from lfdo_env.baselines import evaluate as ev

    pol = L.load_policy(gain_policy, order=2)
    assert isinstance(pol, Gain) and get_policy(gain_policy).kind == "user"
    out = tmp_path / "res"
    ev.evaluate(["--policies", gain_policy, "reference", "--scenarios", "paper",
                 "--workers", "1", "--out", str(out)] + QUICK)
    rows = {r["policy"]: r for r in csv.DictReader(open(out / "results.csv", newline=""))}
    assert rows[gain_policy]["status"] == "ok"
    # the residual acts: a different error from the paper controller's on the same episode
    assert float(rows[gain_policy]["rms_error"]) != float(rows["reference"]["rms_error"])


def test_registration_refuses_bad_input(gain_policy):
    with pytest.raises(ConfigError, match=r"^name: 'reference' is already a built-in"):
        register_policy("reference", lambda o, s: None)
    with pytest.raises(ConfigError, match=r"^name: 'gain' is already registered"):
        register_policy("gain", lambda o, s: None)
    register_policy("gain", lambda o, s: Gain(o), replace=True)
    with pytest.raises(ConfigError, match=r"^load: expected a callable"):
        register_policy("other", 3)
    with pytest.raises(ConfigError, match=r"^name: expected a non-empty name"):
        register_policy(" x", lambda o, s: None)
    with pytest.raises(ConfigError, match=r"^controller: unknown 'pid'"):
        register_policy("other", lambda o, s: None, controller="pid")
    with pytest.raises(ConfigError, match=r"^name: 'reference' is a built-in policy"):
        unregister_policy("reference")


@pytest.mark.parametrize("name", ["=2+5+cmd|'calc'!A0", "+1", "-1+2", "@SUM(A1)"])
def test_a_name_a_spreadsheet_reads_as_a_formula_is_refused(name):
    """results.csv writes policy names as they are: one that starts like a formula (OWASP's
    CSV injection) would run in a spreadsheet, so registration refuses it, naming ``name``."""
    with pytest.raises(ConfigError, match=r"^name: .* formula"):
        register_policy(name, lambda o, s: None)
    assert name not in policy_names()


@pytest.mark.integration
def test_lfdo_eval_import_registers_a_users_module_in_every_worker(tmp_path, monkeypatch,
                                                                 capsys):
    """--import MODULE: the module that registers a policy is imported by lfdo-eval and by
    its worker processes (spawned: they see nothing of the parent's registrations)."""
    pytest.importorskip("rliable", reason="lfdo-eval needs rliable (the eval extra)")
    from lfdo_env.baselines import evaluate as ev
    from lfdo_env.baselines.evaluation import schedule

    (tmp_path / "my_policies.py").write_text(textwrap.dedent("""
        import numpy as np
        import lfdo_env as L

        class Zero:
            env_options = {"control": "residual"}
            obs_dim = None
            def __call__(self, obs):
                return np.zeros(np.asarray(obs).shape[:-1] + (1,), np.float32)

        L.register_policy("zero-residual", lambda order, train_seed: Zero(), replace=True)
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    monkeypatch.delenv(schedule.IMPORTS_ENV, raising=False)
    out = tmp_path / "res"
    try:
        ev.evaluate(["--import", "my_policies", "--policies", "zero-residual", "reference",
                     "--scenarios", "heldout", "--n-seeds", "2", "--workers", "2",
                     "--out", str(out)] + QUICK)
    finally:
        if "zero-residual" in policy_names():
            unregister_policy("zero-residual")
    import os

    assert schedule.IMPORTS_ENV not in os.environ  # set for the run's workers only
    rows = list(csv.DictReader(open(out / "results.csv", newline="")))
    mine = {r["seed"]: r for r in rows if r["policy"] == "zero-residual"}
    ref = {r["seed"]: r for r in rows if r["policy"] == "reference"}
    assert len(mine) == 2 and all(r["status"] == "ok" for r in mine.values())
    for seed, r in mine.items():  # a zero residual is the paper's controller, bitwise
        assert r["rms_error"] == ref[seed]["rms_error"]
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        ev.evaluate(["--import", "no_such_module_here", "--out", str(tmp_path / "x")] + QUICK)
    assert exit_.value.code == 2
    assert "import: cannot import 'no_such_module_here'" in capsys.readouterr().err


# -- the observation layout ------------------------------------------------------------------
def test_the_layout_names_order_dim_and_specs_and_todays_specs_are_a_known_version():
    assert ob.SPEC_NAMES == ob.LAYOUT_SPECS[ob.OBS_LAYOUT_VERSION], (
        "the obs_specs entries changed: bump OBS_LAYOUT_VERSION and add the new list to "
        "LAYOUT_SPECS (CONTRIBUTING.md, 'Adding a robustness axis')")
    assert ob.obs_layout(2, 1) == "lfdo-obs/1 order=2 dim=1 specs=none"
    assert ob.obs_layout(1, 3, True).endswith("specs=" + ",".join(ob.SPEC_NAMES))
    for kw in ({}, {"obs_specs": True}, {"scenario": "paper-first-order", "dim": 2}):
        sc = kw.pop("scenario", "paper")
        env = L.make_env(sc, **kw)
        assert env.obs_layout == ob.obs_layout(env.order, env.dim, kw.get("obs_specs", False))
    with pytest.raises(ConfigError, match=r"^obs_layout: unknown layout version 99"):
        ob.obs_layout(2, 1, version=99)


@pytest.mark.integration
def test_a_policy_refuses_an_env_of_another_layout_naming_both():
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    robust = L.load_policy("residual-ppo-robust", order=2)
    plain = L.make_env("paper")
    want = robust.obs_layout
    assert want == ob.obs_layout(2, 1, True, obs_integral=True)  # a v1 run: layout 2
    assert L.load_policy("residual-ppo-robust", order=1).obs_layout == \
        ob.obs_layout(1, 1, True, obs_integral=True)  # order 1 retrained with v1 too
    with pytest.raises(ConfigError) as err:
        L.load_policy("residual-ppo-robust", order=2, env=plain)
    msg = str(err.value)
    assert msg.startswith("env: produces observation layout") and want in msg
    assert plain.obs_layout in msg and "policy.make_env(scenario" in msg
    env = robust.make_env("paper", duration=0.5)
    assert robust.check_env(env) is env and env.obs_layout == want
    L.load_policy("residual-ppo", order=2, env=L.make_env("paper", obs_integral=True))  # its own


def test_a_config_whose_recorded_layout_this_version_does_not_build_is_refused(tmp_path):
    from lfdo_env.checkpoints import check_config, config_path, resolve_model

    cfg = json.loads(config_path(resolve_model("residual-ppo", 2)).read_text())
    check_config({**cfg, "obs_layout": ob.obs_layout(2, 1, obs_integral=True)})
    # a v0 run (layout 1, no error integral, no recorded reward), as the robust residuals'
    # order-1 files were until they were retrained: its recorded layout is still built
    v1 = json.loads(config_path(resolve_model("residual-ppo-robust", 1)).read_text())
    kw = {k: v for k, v in v1["env_kwargs"].items() if k not in ("reward", "obs_integral")}
    n = v1["obs_dim"] - 1  # no integral entry (the statistics' length is what is checked)
    norm = {**v1["obs_norm"], "mean": v1["obs_norm"]["mean"][:n], "var": v1["obs_norm"]["var"][:n]}
    old = {**v1, "env_kwargs": kw, "obs_dim": n, "obs_norm": norm}
    check_config({**old, "obs_layout": ob.obs_layout(1, 1, obs_specs=True)})
    with pytest.raises(ConfigError, match=r"^config: obs_layout"):
        check_config({**v1, "obs_layout": ob.obs_layout(1, 1, obs_specs=True)})
    with pytest.raises(ConfigError, match=r"^config: obs_layout: 'lfdo-obs/0 order=2"):
        check_config({**cfg, "obs_layout": "lfdo-obs/0 order=2 dim=1 specs=none"})


# -- damaged shipped data --------------------------------------------------------------------
@pytest.fixture
def models_copy(tmp_path, monkeypatch):
    """A copy of the shipped tuned files and one learned seed in ``tmp_path/models``, read
    in place of the shipped folder by a fresh registry (nothing cached from before)."""
    from lfdo_env import classical, registry, shipped
    from lfdo_env.checkpoints import config_path, resolve_model

    d = tmp_path / "models"
    d.mkdir()
    for f in (shipped.classical_tuned_path(), shipped.reference_tuned_path(),
              resolve_model("residual-ppo", 2, 0)):
        (d / f.name).write_bytes(f.read_bytes())
    cfg = config_path(resolve_model("residual-ppo", 2, 0))
    (d / cfg.name).write_bytes(cfg.read_bytes())
    monkeypatch.setattr(shipped, "models_dir", lambda: d)
    monkeypatch.setattr(registry, "_POLICIES", None)
    monkeypatch.setattr(classical, "_TUNED_CACHE", {})
    return d


def _damage(path, how):
    """Write a damaged version of the tuned file ``path``: ``how`` names the damage."""
    doc = json.loads(path.read_text())
    pols = doc.get("policies")
    if how == "truncated":
        text = path.read_text()[:300]
    elif how == "empty":
        text = ""
    elif how == "list":
        text = "[]"
    elif how == "deep":
        text = "[" * 10000 + "]" * 10000
    elif how == "types" and pols is not None:
        pols["adrc-tuned"]["orders"] = [1, 2]
        text = json.dumps(doc)
    elif how == "types":
        doc["orders"]["2"] = [doc["orders"]["2"]["k"]]
        text = json.dumps(doc)
    elif how == "budget":
        pols["lqr-tuned"]["budget"] = "total1.2"
        text = json.dumps(doc)
    elif how == "dev":
        pols["lqr-tuned"]["orders"]["2"]["dev"] = 0.3
        text = json.dumps(doc)
    elif how in ("reference", "lqr") and pols is not None:  # lqr-tuned's gains under that name
        pols[how] = pols["lqr-tuned"]
        text = json.dumps(doc)
    else:  # reference-tuned.json with a 'reference' entry
        doc[how] = doc["orders"]
        text = json.dumps(doc)
    path.write_text(text)


def _builtins_still_run():
    """What needs no tuned file: the built-in classical names, designs and learned seeds."""
    from lfdo_env.checkpoints import resolve_model

    assert L.get_policy("reference").kind == "classical"
    assert L.load_policy("reference").controller == "reference"
    assert L.load_policy("adrc").env_options["controller"] == "adrc"
    assert L.load_policy("no-f0-observer").name == "no-f0-observer"
    assert resolve_model("residual-ppo", 2).name == "residual-ppo-order2-seed0.zip"
    L.make_env("paper", controller="adrc", duration=0.5)
    assert policy_names(("learned",))[0] == "residual-ppo"


@pytest.mark.parametrize("how", ["truncated", "empty", "list", "deep", "types", "budget",
                                 "dev", "reference", "lqr"])
def test_a_damaged_classical_tuned_json_fails_only_the_tuned_names(models_copy, how):
    """A damaged classical-tuned.json is one ConfigError naming the file when a policy that
    needs it is used (a tuned name, the whole table); the built-in policies, learned seeds
    and reference-tuned (its own file) run as before; an entry named like a built-in
    policy ('reference': the baseline of every ratio) is refused, never put in its place."""
    path = models_copy / "classical-tuned.json"
    _damage(path, how)
    _builtins_still_run()
    assert L.load_policy("reference-tuned").gains  # reference-tuned.json, intact
    where = f"tuned: {str(path)!r}"
    for use in (lambda: L.load_policy("lqr-tuned"), lambda: list_policies(),
                lambda: L.make_env("paper", controller="lqr-tuned"),
                lambda: L.load_policy("no-such-policy")):
        with pytest.raises(ConfigError) as err:
            use()
        assert str(err.value).startswith(where) and "\n" not in str(err.value)
    if how in ("reference", "lqr"):
        assert f"policies.{how}: {how!r} is a built-in policy" in str(err.value)
    assert get_policy("reference").kind == "classical" and get_policy("lqr").kind == "classical"


@pytest.mark.parametrize("how", ["truncated", "empty", "list", "deep", "types", "reference"])
def test_a_damaged_reference_tuned_json_fails_only_reference_tuned(models_copy, how):
    path = models_copy / "reference-tuned.json"
    _damage(path, how)
    _builtins_still_run()
    assert L.load_policy("lqr-tuned").env_options["controller"] == "lqr-tuned"
    assert "reference-tuned" in policy_names()
    with pytest.raises(ConfigError) as err:
        L.load_policy("reference-tuned")
    assert str(err.value).startswith(f"tuned: {str(path)!r}") and "\n" not in str(err.value)


@pytest.mark.integration
def test_a_shipped_learned_policy_loads_beside_a_damaged_classical_tuned_json(models_copy):
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    _damage(models_copy / "classical-tuned.json", "truncated")
    policy = L.load_policy("residual-ppo", order=2)
    assert policy.path == models_copy / "residual-ppo-order2-seed0.zip"
