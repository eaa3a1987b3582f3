"""Evaluating your own policy next to the baselines (issue 32, item 1): the policy checker
(names what is missing before any episode), ``evaluate_policy`` from Python, ``lfdo-eval
--import`` of a file or a module in the current directory, and ``lfdo-eval --model
NAME=PATH`` for a model saved by plain SB3, with a sidecar config or ``--model-option``,
labelled NAME in the tables."""

from __future__ import annotations

import csv
import doctest
import json
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env.checkpoints import PolicyLayoutError, check_policy
from lfdo_env.errors import ConfigError
from lfdo_env.registry import unregister_policy

QUICK = ["--no-progress", "--no-figure", "--no-pareto", "--workers", "1"]
README = Path(__file__).resolve().parents[1] / "README.md"


class Policy:
    """A configurable test policy: actions ``fill`` of shape ``(n, width)``."""

    def __init__(self, env_options=None, obs_dim=None, width=1, fill=0.0, dtype=np.float32):
        if env_options is not None:
            self.env_options = env_options
        self.obs_dim, self.width, self.fill, self.dtype = obs_dim, width, fill, dtype

    def __call__(self, obs):
        return np.full((len(obs), self.width), self.fill, self.dtype)


# -- the checker -----------------------------------------------------------------------------
def test_a_policy_with_the_interface_passes_and_the_docstring_runs():
    check_policy(Policy({}), "zero")
    check_policy(Policy({"control": "residual"}, obs_dim=17), "zero")
    check_policy(Policy({}, obs_dim=14), "zero", order=1)  # first order: 12 dim + 2
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    for test in doctest.DocTestFinder().find(check_policy, "check_policy"):
        runner.run(test)
    assert runner.summarize(verbose=False).failed == 0


@pytest.mark.parametrize("policy, message", [
    (Policy(), r"^policy 'p': has no env_options \(the make_env options it acts in"),
    (Policy(["control"]), r"^policy 'p': env_options is a list, not a dict"),
    (Policy({"k": 2.0}), r"^policy 'p': env_options sets 'k'; a policy may set only \["),
    (Policy({"control": "sideways"}), r"^policy 'p': env_options \{'control': 'sideways'\} do "
                                      r"not build an env: control"),
    (Policy({}, width=2), r"^policy 'p': returned actions of shape \(5, 2\) on observations of "
                          r"shape \(5, 17\); expected \(5, 1\)"),
    (Policy({}, dtype=object), r"^policy 'p': returned actions of dtype object"),
    (Policy({}, fill=np.nan), r"^policy 'p': returned NaN or inf actions for 5 of 5 followers"),
    (Policy({}, obs_dim=16), r"^policy 'p': obs_dim is 16, but 'paper' \(order 2, dim 1\) .* "
                             r"observes 17 numbers per follower"),
    ("not a policy", r"^policy 'p': is a str, not callable"),
])
def test_the_checker_names_the_policy_and_what_is_wrong(policy, message):
    with pytest.raises(ConfigError, match=message) as exc:
        check_policy(policy, "p")
    assert "\n" not in str(exc.value)


def test_a_policy_that_raises_or_assumes_one_episode_is_named():
    def crash(obs):
        raise KeyError("follower_1")

    with pytest.raises(ConfigError, match=r"^policy 'crash': raised KeyError \('follower_1'\) "
                                          r"when called on observations of shape \(5, 17\)"):
        check_policy(type("C", (), {"env_options": {}, "__call__": lambda s, o: crash(o)})(),
                     "crash")

    class FiveOnly(Policy):  # lfdo-eval stacks several episodes' followers in one call
        def __call__(self, obs):
            return np.zeros((5, 1), np.float32)

    with pytest.raises(ConfigError, match=r"shape \(5, 1\) on observations of shape \(10, 17\)"):
        check_policy(FiveOnly({}), "five")
    with pytest.raises(PolicyLayoutError):
        check_policy(Policy({}, obs_dim=17), "p", order=1)


def test_a_dict_policy_missing_an_agent_is_named():
    from lfdo_env.baselines import UserPolicy

    def some(obs):
        return {a: np.zeros(1) for a in list(obs)[:-2]}

    with pytest.raises(ConfigError, match=r"^policy 'some': on observations of shape \(5, 17\) "
                                          r"float32: returned no action for agents "
                                          r"\['follower_4', 'follower_5'\]"):
        check_policy(UserPolicy(some), "some")
    check_policy(UserPolicy(lambda obs: {a: np.zeros(1) for a in obs}), "all")
    check_policy(UserPolicy(lambda obs: np.zeros((len(obs), 1)), obs="array"), "array")


@pytest.mark.integration
def test_lfdo_eval_refuses_a_policy_without_env_options_before_any_episode(tmp_path,
                                                                         capsys):
    pytest.importorskip("rliable", reason="lfdo-eval needs rliable (the eval extra)")
    from lfdo_env.baselines import evaluate as ev

    L.register_policy("no-options", lambda order, train_seed: Policy())
    try:
        with pytest.raises(SystemExit) as exit_:
            ev.evaluate(["--policies", "no-options", "reference", "--scenarios", "heldout",
                         "--n-seeds", "1", "--out", str(tmp_path / "res")] + QUICK)
    finally:
        unregister_policy("no-options")
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [err[0]] and err[0].startswith(
        "lfdo-eval: error: policy 'no-options': has no env_options"), err
    assert not (tmp_path / "res").exists()


# -- --import: a file, or a module in the current directory ----------------------------------
MODULE = textwrap.dedent("""
    import numpy as np
    import lfdo_env as L

    class Zero:
        env_options = {"control": "residual"}
        obs_dim = None
        def __call__(self, obs):
            return np.zeros((len(obs), 1), np.float32)

    RUNS = globals().get("RUNS", 0) + 1
    L.register_policy("{name}", lambda order, train_seed: Zero())
""")


def _module(folder: Path, stem: str, policy: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{stem}.py"
    path.write_text(MODULE.replace("{name}", policy))
    return path


def test_import_takes_a_file_path_or_a_module_in_the_current_directory(tmp_path, monkeypatch):
    from lfdo_env.baselines.evaluation.worker import import_user_module

    path = _module(tmp_path / "a", "w32a_by_path", "w32a-by-path")
    cwd = tmp_path / "here"
    _module(cwd, "w32a_in_cwd", "w32a-in-cwd")
    monkeypatch.chdir(cwd)
    try:
        assert import_user_module(str(path)) == str(path.resolve())
        assert import_user_module(str(path)) == str(path.resolve())  # imported once
        assert sys.modules["w32a_by_path"].RUNS == 1
        assert import_user_module("w32a_in_cwd") == str((cwd / "w32a_in_cwd.py").resolve())
        assert {"w32a-by-path", "w32a-in-cwd"} <= set(L.policy_names())
        with pytest.raises(ModuleNotFoundError, match=r"no module named 'w32a_nowhere' on the "
                                                      r"path and no w32a_nowhere.py in"):
            import_user_module("w32a_nowhere")
        with pytest.raises(ModuleNotFoundError, match=r"no file '.*w32a_nowhere.py'"):
            import_user_module("./w32a_nowhere.py")
    finally:
        for name in ("w32a-by-path", "w32a-in-cwd"):
            if name in L.policy_names():
                unregister_policy(name)
        for mod in ("w32a_by_path", "w32a_in_cwd"):
            sys.modules.pop(mod, None)


@pytest.mark.integration
def test_lfdo_eval_imports_a_cwd_module_and_a_file_in_every_worker(tmp_path):
    """``lfdo-eval --import mypol`` (in the current directory, not on the path) and
    ``--import ./other.py``, with two spawned workers: both policies run, as the paper's
    controller (a zero residual), and a name that is neither is one line naming --import."""
    pytest.importorskip("rliable", reason="lfdo-eval needs rliable (the eval extra)")
    _module(tmp_path, "mypol", "zero-a")
    _module(tmp_path / "sub", "other", "zero-b")
    eval_ = [sys.executable, "-m", "lfdo_env.baselines.evaluate"]
    res = subprocess.run(eval_ + ["--import", "mypol", "--import", "./sub/other.py",
                                  "--policies", "zero-a", "zero-b", "reference", "--scenarios",
                                  "heldout", "--n-seeds", "1", "--workers", "2", "--out", "res",
                                  "--no-progress", "--no-figure", "--no-pareto"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    rows = {r["policy"]: r for r in csv.DictReader(open(tmp_path / "res" / "results.csv"))}
    assert rows["zero-a"]["rms_error"] == rows["zero-b"]["rms_error"] == \
        rows["reference"]["rms_error"]
    res = subprocess.run(eval_ + ["--import", "nopol", "--out", "res2"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 2 and res.stderr.count("\n") == 1, res.stderr
    assert res.stderr.startswith("lfdo-eval: error: import: cannot import 'nopol' with --import")
    assert "no nopol.py in" in res.stderr


# -- --model NAME=PATH: labels and configs -------------------------------------------------------
def test_model_labels_are_names_not_paths(tmp_path):
    from lfdo_env.baselines.evaluation.policies import model_label, parse_models

    run = tmp_path / "runs" / "my-run"
    run.mkdir(parents=True)
    for p in (run / "model.zip", run / "config.json", tmp_path / "b.zip", tmp_path / "b.json"):
        p.write_text("x")
    assert model_label(str(run / "model.zip")) == model_label(str(run)) == "my-run"
    assert model_label(str(tmp_path / "b.zip")) == "b"
    table = parse_models([str(run), f"mine={tmp_path / 'b.zip'}"])
    assert list(table) == ["my-run", "mine"]
    assert table["mine"] == {"path": str((tmp_path / "b.zip").resolve()), "config": None}
    for args, message in [
        ([str(run), str(run / "model.zip")], r"^model: two models are labelled 'my-run'"),
        ([f"reference={tmp_path / 'b.zip'}"], r"^model: the label 'reference' .* is a built-in"),
        ([f"+x={tmp_path / 'b.zip'}"], r"^model: the label '\+x' .*formula"),
        (["=2+5+cmd|'calc'!A0"], r"^model: the label .=2\+5.*formula"),
    ]:
        with pytest.raises(ConfigError, match=message):
            parse_models(args)
    with pytest.raises(ConfigError, match=r"^model_option: expected KEY=VALUE"):
        parse_models([str(run)], ["control"])
    with pytest.raises(ConfigError, match=r"^model_option: every --model has its config"):
        parse_models([str(run)], ["control=direct"])
    (tmp_path / "b.json").unlink()
    with pytest.raises(ConfigError, match=r"^model: no config beside .*b.zip.* for a model saved "
                                          r"by plain SB3 write b.json as \{\"algo\": \"ppo\""):
        parse_models([f"mine={tmp_path / 'b.zip'}"])


@pytest.fixture(scope="module")
def plain_sb3(tmp_path_factory):
    """A PPO trained by plain SB3 on make_vec_env for a few hundred steps, saved with
    ``model.save()`` (pickles and all)."""
    sb3 = pytest.importorskip("stable_baselines3", reason="needs the sb3 extra")
    folder = tmp_path_factory.mktemp("plain")
    model = sb3.PPO("MlpPolicy", L.make_vec_env("paper", num_envs=1, seed=0), n_steps=40,
                    batch_size=100, n_epochs=1, seed=0)
    model.learn(400)
    model.save(folder / "plain.zip")
    return folder / "plain.zip", model


def _rows(path: Path) -> list:
    return list(csv.DictReader(open(path, newline="")))


@pytest.mark.integration
def test_a_plain_sb3_model_runs_in_lfdo_eval_with_a_sidecar_or_options(plain_sb3, tmp_path,
                                                                       capsys):
    pytest.importorskip("rliable", reason="lfdo-eval needs rliable (the eval extra)")
    from lfdo_env.baselines import evaluate as ev
    from lfdo_env.checkpoints import has_pickles

    zip_path, _ = plain_sb3
    assert has_pickles(zip_path)  # as SB3 writes it: loaded without unpickling them
    common = ["--policies", "reference", "--scenarios", "heldout", "--n-seeds", "1"] + QUICK
    with pytest.raises(SystemExit) as exit_:  # neither: one line saying how to make one
        ev.evaluate(["--model", f"mine={zip_path}", "--out", str(tmp_path / "none")] + common)
    assert exit_.value.code == 2
    assert "write plain.json as {\"algo\": \"ppo\", \"env_kwargs\": {}}" in capsys.readouterr().err

    ev.evaluate(["--model", str(zip_path), "--model-option", "control=residual",
                 "--out", str(tmp_path / "options")] + common)
    by_options = _rows(tmp_path / "options" / "results.csv")
    out = capsys.readouterr().out
    assert {r["policy"] for r in by_options} == {"plain", "reference"}  # the zip's stem
    assert str(zip_path) not in out and re.search(r"^\s+plain\b", out, re.M)

    sidecar = zip_path.with_suffix(".json")
    sidecar.write_text(json.dumps({"algo": "ppo", "env_kwargs": {"control": "residual"}}))
    try:
        ev.evaluate(["--model", f"mine={zip_path}", "--out", str(tmp_path / "sidecar")] + common)
    finally:
        sidecar.unlink()
    by_sidecar = _rows(tmp_path / "sidecar" / "results.csv")
    assert {r["policy"] for r in by_sidecar} == {"mine", "reference"}
    assert all(r["status"] == "ok" for r in by_sidecar + by_options)
    mine = [r for r in by_sidecar if r["policy"] == "mine"][0]
    plain = [r for r in by_options if r["policy"] == "plain"][0]
    ref = [r for r in by_sidecar if r["policy"] == "reference"][0]
    assert mine["rms_error"] == plain["rms_error"] != ref["rms_error"]  # the model acts
    summary = json.loads((tmp_path / "sidecar" / "summary.json").read_text())
    assert "mine/reference" in summary["paired"]


@pytest.mark.integration
def test_evaluate_policy_takes_an_sb3_model_and_pairs_it_with_the_baselines(plain_sb3):
    pytest.importorskip("rliable", reason="lfdo-eval needs rliable (the eval extra)")
    from lfdo_env.baselines import default_baselines, evaluate_policy

    assert default_baselines() == ("lqr-tuned", "reference")
    _, model = plain_sb3
    summary = evaluate_policy(model, "sb3-direct", scenarios=["heldout"], n_seeds=2)
    assert set(summary["paired"]) >= {"sb3-direct/lqr-tuned", "sb3-direct/reference"}
    pair = summary["paired"]["sb3-direct/lqr-tuned"]["heldout"]["rms_error"]
    assert pair["n"] == 2 and pair["ci_low"] <= pair["ratio"] <= pair["ci_high"]
    assert "sb3-direct" not in L.policy_names()  # registered for the run only
    with pytest.raises(ConfigError, match=r"^policy 'bad': returned actions of shape \(5, 2\)"):
        evaluate_policy(Policy({}, width=2), "bad")  # with env_options: called on arrays
    assert "bad" not in L.policy_names()
    with pytest.raises(ConfigError, match=r"^name: 'reference' is already a policy name"):
        evaluate_policy(model, "reference")
    with pytest.raises(ConfigError, match=r"^n_seeds: expected an integer"):
        evaluate_policy(model, "sb3-direct", scenarios=["heldout"], n_seeds=0)


@pytest.mark.integration
def test_the_readmes_python_call_prints_a_paired_ratio_against_lqr_tuned(tmp_path):
    pytest.importorskip("rliable", reason="lfdo-eval needs rliable (the eval extra)")
    text = README.read_text()
    code = re.search(r"<!-- snippet: evaluate-policy; needs: [^>]*-->\s*```python\n(.*?)```",
                     text, re.S).group(1)
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert re.search(r"my-policy / lqr-tuned\b.*: \d+\.\d\d \[\d+\.\d\d, \d+\.\d\d\]",
                     res.stdout), res.stdout
