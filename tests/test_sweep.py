"""lfdo-sweep: the committed reference-tuned gains, the classical tuner's outputs, and
sweeps on local Ray (skipped where Ray is not installed; .ci/run runs them in the sweep venv)."""

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lfdo_env.baselines import sweep
from lfdo_env.baselines.evaluate import Job, effort, rms_error, run_episode
from lfdo_env.envs.families import VALIDATION_SEEDS

JSON = Path(sweep.__file__).resolve().parent / "models" / "reference-tuned.json"


def needs_ray():
    pytest.importorskip("ray.tune", reason="needs Ray Tune (the sweep extra; CI: its own venv)")
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")


def run_sweep(args, cwd, timeout=600, **kw):
    return subprocess.run([sys.executable, "-m", "lfdo_env.baselines.sweep"]
                          + [str(a) for a in args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, **kw)


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# -- the batched evaluation is lfdo-eval's ---------------------------------------------------
def test_the_batched_evaluation_equals_lfdo_evals_episodes():
    """evaluate_gains at the paper gains = lfdo-eval's ``reference`` on ``train`` seeds."""
    got = sweep.evaluate_gains(2, n_seeds=2, **sweep.PAPER_GAINS)
    for j in range(2):
        r = run_episode(Job("reference", "train", j))
        assert got["rms_per_seed"][j] == pytest.approx(r["rms_error"], rel=1e-12)
        assert got["effort_per_seed"][j] == pytest.approx(r["effort"], rel=1e-12)
    assert got["diverged"] == 0
    assert got["rms"] == pytest.approx(np.mean(got["rms_per_seed"]))


def env_eval(order, gains, n):
    """Mean RMS and effort of the reference with ``gains`` on validation seeds [:n], through
    the environments (BatchedEnv, zero residual): an independent path to the same episodes."""
    from lfdo_env.core import kernel as kn
    from lfdo_env.envs.batched import BatchedEnv

    benv = BatchedEnv("paper", num_envs=n, family="train", order=order, control="residual",
                      **gains)
    benv.reset(seeds=list(VALIDATION_SEEDS[:n]))
    b = benv.batch
    T = benv.scenarios[0].n_steps + 1
    err, u2 = np.empty((T, n, benv.n)), np.empty((T, n, benv.n))
    zero = np.zeros((n, benv.n, benv.dim))
    for k in range(T):
        if k:
            benv.step(zero)
        err[k] = np.linalg.norm(b.block("x") - b.block("x0")[:, None], axis=-1)
        u2[k] = (b.out[:, kn.OUT_U] ** 2).sum(axis=-1)
    dt = benv.scenarios[0].dt
    return (np.mean([rms_error(err[:, e]) for e in range(n)]),
            np.mean([effort(u2[:, e], dt) for e in range(n)]))


def test_the_committed_json_has_the_agreed_schema():
    """reference-tuned.json is the 1.2x total-effort point of classical-tuned.json, in the
    format lfdo-eval --tuned reads (sweep.legacy_document)."""
    doc = json.loads(JSON.read_text())
    full = json.loads(sweep.SHIPPED_JSON.read_text())
    assert doc == sweep.legacy_document(full)
    assert set(doc) == {"policy", "command", "family", "selection", "effort_budget", "orders"}
    assert doc["policy"] == "reference-tuned" and doc["family"] == "train"
    assert doc["command"].startswith("lfdo-sweep --classical")
    assert doc["effort_budget"] == 1.2
    assert set(doc["orders"]) == {"1", "2"}
    for order, o in doc["orders"].items():
        gains = {"k", "l", "tau", "f0_rate"} | ({"kv", "f_rate"} if order == "2" else set())
        assert set(o) == gains | {"substeps", "rms", "effort", "paper_rms", "paper_effort"}
        assert o["effort"] <= doc["effort_budget"] * o["paper_effort"]
        assert o["rms"] < o["paper_rms"]


@pytest.mark.parametrize("order", ["1", "2"])
def test_the_committed_gains_score_what_the_json_says(order):
    """Through the environments (an independent path to the dev episodes), at the shipped
    substeps."""
    doc = json.loads(JSON.read_text())
    o = doc["orders"][order]
    lo, hi = (int(s) for s in doc["selection"].split()[2].rstrip(",").split(".."))
    n = hi - lo + 1
    assert lo == VALIDATION_SEEDS[0]
    gains = {g: o[g] for g in ("k", "l", "tau", "kv", "f0_rate", "f_rate", "substeps")
             if g in o}
    rms, eff = env_eval(int(order), gains, n)
    assert rms == pytest.approx(o["rms"], rel=1e-9)
    assert eff == pytest.approx(o["effort"], rel=1e-9)
    rms, eff = env_eval(int(order), sweep.PAPER_GAINS, n)
    assert rms == pytest.approx(o["paper_rms"], rel=1e-9)
    assert eff == pytest.approx(o["paper_effort"], rel=1e-9)


# -- bad input ---------------------------------------------------------------------------------
@pytest.mark.parametrize("argv, needle", [
    (["--grid", "learning_rat=1e-4,3e-4"], "grid: unknown lfdo-train option 'learning_rat'"),
    (["--grid", "learning_rate"], "grid: expected NAME=V1,V2"),
    (["--grid", "learning_rate=1e-4,,3e-4"], "grid: empty value"),
    (["--grid", "learning_rate=fast"], "learning_rate: expected a float value"),
    (["--grid", "n_steps=1.5,2"], "n_steps: expected a int value"),
    (["--set", "out=x"], "set: out is set by lfdo-sweep itself"),
    (["--seeds", "0", "0"], "seed: repeated value"),
    (["--seeds", "0", "--grid", "seed=1,2"], "seed: given both"),
    (["--family", "nope"], "family: unknown family 'nope'"),
    (["--set", "algo=dqn"], "algo: expected one of ('ppo', 'sac', 'td3')"),
    ([], "grid: nothing to sweep"),
    (["--classical", "--seeds", "0"], "classical: --smoke, --asha, --seeds"),
    (["--classical", "--n-seeds", "0"], "n_seeds"),
    (["--classical", "--trials", "1", "-1", "1"], "trials (adrc)"),
    (["--classical", "--families", "nope"], "family: unknown family 'nope'"),
    (["--classical", "--families", "train"], "families: 'train' is tuned anyway"),
    (["--max-concurrent", "0", "--smoke"], "max_concurrent"),
])
def test_bad_input_is_one_line_before_ray_starts(argv, needle, tmp_path):
    res = run_sweep(argv + ["--out", tmp_path / "o"], tmp_path, timeout=120)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lfdo-sweep: error: "), res.stderr[-2000:]
    assert needle in lines[0]
    assert not (tmp_path / "o" / "tune").exists()


def test_no_ray_says_how_to_install(tmp_path):
    """With ``ray`` unimportable the command says ``pip install .[sweep]`` in one line."""
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "ray").mkdir()
    (shim / "ray" / "__init__.py").write_text("raise ImportError('no ray here')\n")
    env = {**os.environ,
           "PYTHONPATH": os.pathsep.join([str(shim), os.environ.get("PYTHONPATH", "")])}
    res = run_sweep(["--classical", "--out", tmp_path / "o"], tmp_path, timeout=120, env=env)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "lfdo-sweep: error: ray: Ray Tune is not installed; pip install .[sweep] "
        "(or pip install 'lfdo_env[sweep]')"]


def test_an_earlier_sweep_in_out_needs_resume(tmp_path):
    (tmp_path / "o" / "tune" / "train").mkdir(parents=True)
    res = run_sweep(["--smoke", "--out", tmp_path / "o"], tmp_path, timeout=120)
    assert res.returncode == 2 and "pass --resume" in res.stderr



def in_process_search(name, ctx, searcher, args):
    """run_search without Ray: the group's initial points (the paper's gains, the 1-D k
    line), scored in this process."""
    from lfdo_env.baselines import tuning

    pts = [tuning.paper_params(ctx["design"], ctx["order"])] + \
        tuning.k_line(ctx["design"], ctx["order"])
    return [{**p, **tuning.public(tuning.score(ctx["design"], ctx["order"], p, ctx["seeds"],
                                               ctx["family"])), "stage": name} for p in pts]


def test_classical_without_json_writes_into_out_only(tmp_path, monkeypatch):
    """--classical's policies go to OUT/classical-tuned.json (reference-tuned.json beside
    it) unless --json says otherwise: the installed package's files are never the default
    (the trials run in-process here, so Ray is not needed)."""
    from lfdo_env.baselines import tuning

    assert sweep.json_path(sweep.parse_args(["--classical", "--out", "x/y"])) == \
        Path("x/y/classical-tuned.json")
    assert sweep.json_path(sweep.parse_args(["--classical", "--json", "a.json"])) == Path("a.json")
    assert sweep.SHIPPED_JSON.parent / "reference-tuned.json" == JSON
    monkeypatch.setattr(sweep, "run_search", in_process_search)
    monkeypatch.setattr(sweep, "budget_searcher", lambda *a, **k: None)
    monkeypatch.setattr(sweep, "_finalise_all", lambda jobs: [tuning.finalise(**j) for j in jobs])
    shipped = [(f.read_bytes(), f.stat().st_mtime_ns) for f in (JSON, sweep.SHIPPED_JSON)]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "c").mkdir()  # main() makes --out before sweeping
    argv = ["--classical", "--order", "1", "--designs", "reference", "--families",
            "--n-seeds", "1", "--out", "c"]
    doc = sweep.sweep_classical(sweep.parse_args(argv), "lfdo-sweep " + " ".join(argv))
    assert [(f.read_bytes(), f.stat().st_mtime_ns) for f in (JSON, sweep.SHIPPED_JSON)] == \
        shipped
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c"]
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == [
        "classical-tuned.json", "reference-tuned.json", "trials.csv"]
    on_disk = json.loads((tmp_path / "c" / "classical-tuned.json").read_text())
    assert on_disk == json.loads(json.dumps(doc)) and doc["command"].endswith("--out c")
    assert json.loads((tmp_path / "c" / "reference-tuned.json").read_text()) == \
        sweep.legacy_document(doc)
    # every budget of the front has a pick (the paper's gains are feasible for each)
    assert len(doc["policies"]) == sum(map(len, tuning.BUDGETS.values())) + 1
    assert len(read_csv(tmp_path / "c" / "trials.csv")) == 1 + len(tuning.k_line("reference", 1))
    sweep.sweep_classical(sweep.parse_args(argv + ["--json", "elsewhere/t.json"]), "cmd")
    again = json.loads((tmp_path / "elsewhere" / "t.json").read_text())
    assert again["policies"] == on_disk["policies"]
    assert [(f.read_bytes(), f.stat().st_mtime_ns) for f in (JSON, sweep.SHIPPED_JSON)] == \
        shipped


# -- on local Ray --------------------------------------------------------------------------------
@pytest.mark.integration
@pytest.mark.slow
def test_a_small_classical_run_writes_the_json_schema(tmp_path):
    """lfdo-sweep --classical end to end on local Ray (a few TPE trials): the JSON's
    schema, its picks feasible and re-scored, its policies loadable from that file."""
    needs_ray()
    from lfdo_env.baselines import tuning
    from lfdo_env.classical import tuned_policies

    out, js = tmp_path / "c", tmp_path / "tuned.json"
    res = run_sweep(["--classical", "--order", "1", "--designs", "adrc", "--families",
                     "--n-seeds", "2", "--trials", "1", "1", "1", "--out", out, "--json", js],
                    tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    doc = json.loads(js.read_text())
    assert doc["dev_seeds"] == {"name": "VALIDATION_SEEDS", "first": VALIDATION_SEEDS[0],
                                "count": 2}
    names = {tuning.policy_name("adrc", m, r) for m, rs in tuning.DESIGN_BUDGETS.items()
             for r in rs} | {"adrc-tuned@free"}
    assert set(doc["policies"]) == names
    rows = read_csv(out / "trials.csv")
    assert len(rows) == 1 + len(names) and doc["search"]["trials"] == len(rows)
    paper = doc["paper"]["train"]["1"]
    for e in tuned_policies(js).values():
        o = e["orders"]["1"]
        b = e["budget"]
        assert tuning.feasible(o["dev"], paper, b["metric"], b["ratio"])
        again = tuning.score("adrc", 1, o["params"], VALIDATION_SEEDS[:2], substeps=o["substeps"])
        assert tuning.public(again) == o["dev"]


@pytest.mark.integration
@pytest.mark.slow
def test_smoke_runs_two_trials_with_loadable_run_dirs(tmp_path):
    needs_ray()
    from lfdo_env.checkpoints import load_policy

    t0 = time.perf_counter()
    res = run_sweep(["--smoke", "--out", tmp_path / "s"], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = read_csv(tmp_path / "s" / "trials.csv")
    assert [r["trial"] for r in rows] == ["seed=0", "seed=1"]
    assert {r["status"] for r in rows} == {"completed"}
    for r in rows:
        run = Path(r["run_dir"])
        assert run.parent == (tmp_path / "s" / "trials").resolve()
        cfg = json.loads((run / "config.json").read_text())
        assert cfg["args"]["seed"] == json.loads(r["params"])["seed"]
        assert cfg["args"]["threads"] == 1 and cfg["follower_steps"] == int(r["follower_steps"])
        assert np.isfinite(float(r["val_rms"])) and float(r["val_rms"]) > 0
        pol = load_policy(str(run / "model.zip"), order=2)
        assert pol.obs_dim > 0
    print(f"smoke sweep: {time.perf_counter() - t0:.0f} s")


@pytest.mark.integration
@pytest.mark.slow
def test_an_interrupted_sweep_resumes_only_the_missing_trials(tmp_path):
    needs_ray()
    out = tmp_path / "r"
    proc = subprocess.Popen([sys.executable, "-m", "lfdo_env.baselines.sweep", "--smoke",
                             "--max-concurrent", "1", "--out", str(out)], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            # Ctrl-C's default action even when the tests run as a
                            # background job (started with SIGINT ignored)
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    csv_path = out / "trials.csv"
    deadline = time.monotonic() + 300
    while not (csv_path.is_file() and len(read_csv(csv_path)) >= 1):
        assert proc.poll() is None, proc.stdout.read()[-3000:]
        assert time.monotonic() < deadline, "no trial finished in 300 s"
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)  # Tune stops gracefully and saves its state
    log = proc.communicate(timeout=300)[0]
    first = read_csv(csv_path)
    done = [r for r in first if r["status"] == "completed"]
    if len(done) == 2:
        pytest.skip("the second trial finished before the interrupt landed")
    assert proc.returncode != 0, log[-3000:]
    assert len(done) == 1, log[-3000:]
    finished = Path(done[0]["run_dir"]) / "model.zip"
    stamp = finished.stat().st_mtime_ns
    res = run_sweep(["--smoke", "--max-concurrent", "1", "--out", out, "--resume"], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = read_csv(csv_path)
    assert [r["trial"] for r in rows] == ["seed=0", "seed=1"]
    assert {r["status"] for r in rows} == {"completed"}
    assert finished.stat().st_mtime_ns == stamp  # the finished trial did not run again
    for r in rows:
        assert (Path(r["run_dir"]) / "model.zip").is_file()


def fake_score(params):
    """A made-up trial result, a smooth function of the parameters."""
    x = sum(math.log(v) ** 2 for v in params.values())
    return {"rms": 0.1 + x, "total_effort": 1.0 + abs(math.log(params["tau"])),
            "tracking_effort": 1.0, "peak_u": 1.0, "peak_u_transient": 1.0, "diverged": 0,
            "substeps": 1}


def test_a_replayed_searcher_goes_on_as_if_never_stopped(monkeypatch):
    """What --resume does with an interrupted classical stage: the searcher's log, replayed
    on a fresh searcher, hands out the suggestion that was running at Ctrl-C again, then
    the same suggestions and rows follow as in one uninterrupted pass (trials one at a
    time); results that arrive after Ctrl-C are not taken; a log from other options is a
    one-line ConfigError."""
    pytest.importorskip("optuna", reason="needs Optuna (the sweep extra; CI: its own venv)")
    pytest.importorskip("ray.tune", reason="needs Ray Tune (the sweep extra; CI: its own venv)")
    from lfdo_env.baselines import tuning
    from lfdo_env.errors import ConfigError

    space = tuning.SPACES[("adrc", 1)]
    paper = {"total_effort": 1.0, "tracking_effort": 1.0, "peak_u_transient": 1.0}

    def searcher(seed=0):
        return sweep.budget_searcher(space, [("total", 1.2), (None, None)], paper,
                                     [tuning.paper_params("adrc", 1)], 4, seed)

    def run(s, ids):
        got = []
        for i in ids:
            p = s.suggest(i)
            got.append(p)
            s.on_trial_complete(i, fake_score(p))
        return got

    whole = searcher()
    every = run(whole, range(whole.limit))
    assert whole.finished and len(every) == 9 and len(whole.rows) == 9
    cut = searcher()
    run(cut, range(3))
    cut.suggest(3)  # running when Ctrl-C comes
    monkeypatch.setitem(sweep._CTRL_C, "seen", True)
    cut.on_trial_complete(3, fake_score(every[3]))  # stopped by Tune: not a result
    monkeypatch.setitem(sweep._CTRL_C, "seen", False)
    assert not cut.finished and len(cut.rows) == 3
    log = json.loads(json.dumps(cut.log))  # as OUT/stages/<name>.partial.json keeps it
    again = searcher()
    again.replay(log)
    assert not again.finished and again.rows == whole.rows[:3]
    assert run(again, range(100, 106)) == every[3:]
    assert again.finished and again.rows == whole.rows
    assert again.suggest(200) == "FINISHED"
    with pytest.raises(ConfigError, match="^resume: the interrupted stage was run with other "):
        searcher(seed=1).replay(log)


HELD_TRIAL = """
import sys
import time
from pathlib import Path

from lfdo_env.baselines import sweep

real, marks, hold = sweep.classical_trial, Path(sys.argv[1]), int(sys.argv[2])


def marked_trial(config, ctx=None):  # one file per trial started (one at a time)
    n = len(list(marks.iterdir()))
    (marks / str(n)).touch()
    if n == hold:
        time.sleep(600)  # running when Ctrl-C comes
    real(config, ctx)


sweep.classical_trial = marked_trial
sweep.main(sys.argv[3:])
"""


@pytest.mark.integration
@pytest.mark.slow
def test_ctrl_c_on_a_classical_sweep_writes_nothing_and_resume_finishes_it(tmp_path):
    """Ctrl-C while the first of two stages runs its fourth trial: status 130, one line
    saying how to resume, no JSON, the second stage never starts; --resume runs only the
    missing trials (the stopped one again) and writes the picks and trials of an
    uninterrupted run. (3 sweeps of 12 short trials: each stage is the paper's point and one
    trial per budget.)"""
    needs_ray()
    pytest.importorskip("optuna", reason="needs Optuna (the sweep extra; CI: its own venv)")
    args = ["--classical", "--order", "1", "--designs", "adrc", "lqr", "--families",
            "--n-seeds", "2", "--trials", "1", "1", "1", "--max-concurrent", "1"]
    res = run_sweep(args + ["--out", tmp_path / "a", "--json", tmp_path / "a.json"], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    whole = json.loads((tmp_path / "a.json").read_text())
    script = tmp_path / "held.py"
    script.write_text(HELD_TRIAL)
    out, js, marks = tmp_path / "b", tmp_path / "b.json", tmp_path / "marks"
    marks.mkdir()
    proc = subprocess.Popen([sys.executable, str(script), str(marks), "3"] + args
                            + ["--out", str(out), "--json", str(js)], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 300
    while not (marks / "3").exists():
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert time.monotonic() < deadline, "no fourth trial in 300 s"
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    err = proc.communicate(timeout=300)[1]
    assert proc.returncode == 130, err[-3000:]
    last = err.strip().splitlines()[-1]
    assert last.startswith("lfdo-sweep: interrupted (stage adrc-o1-train stopped after 3 of "
                           "6 trials); "), err[-3000:]
    assert f"{js} not written" in last and "--resume" in last
    assert not js.exists() and not (out / "trials.csv").exists()
    assert not (out / "stages" / "adrc-o1-train.json").exists()
    assert not (out / "tune" / "lqr-o1-train").exists()  # the next stage never started
    again = tmp_path / "again"
    again.mkdir()
    res = subprocess.run([sys.executable, str(script), str(again), "-1"] + args
                         + ["--out", str(out), "--json", str(js), "--resume"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    assert len(list(again.iterdir())) == 12 - 3  # the three finished trials did not run again
    doc = json.loads(js.read_text())
    assert doc["policies"] == whole["policies"] and doc["paper"] == whole["paper"]
    assert doc["search"]["trials"] == whole["search"]["trials"] == 12
    assert read_csv(out / "trials.csv") == read_csv(tmp_path / "a" / "trials.csv")


@pytest.mark.integration
@pytest.mark.slow
def test_asha_stops_trials_on_the_reported_training_curve(tmp_path):
    needs_ray()
    res = run_sweep(["--smoke", "--asha", "--out", tmp_path / "a"], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = read_csv(tmp_path / "a" / "trials.csv")
    assert len(rows) == 2 and {r["status"] for r in rows} <= {"completed", "stopped"}
    assert "completed" in {r["status"] for r in rows}  # the best trial always runs to the end
    for r in rows:
        model = Path(r["run_dir"]) / "model.zip"
        assert r["mean_episode_return"] != ""  # reported during training
        if r["status"] == "stopped":
            assert int(r["follower_steps"]) < 1280 and not model.is_file() and r["val_rms"] == ""
        else:
            assert int(r["follower_steps"]) == 1280 and model.is_file()
