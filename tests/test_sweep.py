"""lfdo-sweep: the classical selection, the committed reference-tuned gains, and sweeps on
local Ray (skipped where Ray is not installed; .ci/run runs them in the sweep venv)."""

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


# -- selection logic (no Ray) ------------------------------------------------------------------
def row(rms, eff, div=0, **kw):
    return {"rms": rms, "effort": eff, "diverged": div, **kw}


def test_select_takes_the_least_rms_within_the_budget():
    rows = [row(5.0, 100.0, name="paper"), row(1.0, 130.0, name="over"),
            row(2.0, 120.0, name="edge"), row(3.0, 110.0, name="inside"),
            row(0.5, 90.0, div=1, name="diverged"), row(math.inf, math.inf, name="inf")]
    best, free = sweep.select(rows, paper_effort=100.0, budget=1.2)
    assert best["name"] == "edge"  # effort exactly at the budget is allowed
    assert best["effort"] <= 1.2 * 100.0
    assert free["name"] == "over"  # the unconstrained optimum ignores the budget, not divergence
    best, _ = sweep.select(rows, paper_effort=100.0, budget=1.15)
    assert best["name"] == "inside"
    best, free = sweep.select([row(1.0, 200.0)], paper_effort=100.0)
    assert best is None and free["rms"] == 1.0


def test_select_breaks_ties_by_effort_then_order():
    rows = [row(1.0, 110.0, name="a"), row(1.0, 105.0, name="b"), row(1.0, 105.0, name="c")]
    assert sweep.select(rows, 100.0)[0]["name"] == "b"


def test_the_fine_grid_is_centred_on_the_lattice_and_stays_in_range():
    g = sweep.fine_grid({"e_k": 16, "e_l": 0, "e_tau": 0})
    assert g == {"k": [14, 15, 16, 17, 18], "l": [-2, -1, 0, 1, 2], "tau": [-2, -1, 0, 1, 2]}
    assert [sweep.gain("k", e) for e in g["k"]] == pytest.approx(
        [16 * 2 ** (j / 4) for j in range(-2, 3)], rel=1e-12)
    assert sweep.gain("k", 16) == 16.0 and sweep.gain("tau", -8) == 0.1  # exact on the lattice
    edge = sweep.fine_grid({"e_k": 24, "e_l": 12, "e_tau": -8})  # the search box's corner
    assert edge == {"k": [22, 23, 24], "l": [10, 11, 12], "tau": [-8, -7, -6]}


def test_the_coarse_grid_spans_the_agreed_ranges_and_holds_the_paper_gains():
    vals = {g: [sweep.gain(g, e) for e in es] for g, es in sweep.COARSE.items()}
    assert (min(vals["k"]), max(vals["k"])) == (0.25, 64.0)
    assert (min(vals["l"]), max(vals["l"])) == (0.25, 8.0)
    assert (min(vals["tau"]), max(vals["tau"])) == pytest.approx((0.1, 10.0), rel=1e-12)
    assert 0.5 in vals["k"] and 1.0 in vals["l"] and 1.0 in vals["tau"]
    for g, (lo, hi) in sweep.RANGES.items():
        assert (min(sweep.COARSE[g]), max(sweep.COARSE[g])) == (lo, hi)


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
    doc = json.loads(JSON.read_text())
    assert set(doc) == {"policy", "command", "family", "selection", "effort_budget", "orders"}
    assert doc["policy"] == "reference-tuned" and doc["family"] == "train"
    assert doc["command"].startswith("lfdo-sweep --classical")
    assert doc["selection"] == ("validation seeds 500000..500031, mean RMS subject to mean "
                                "effort <= 1.2x paper gains")
    assert doc["effort_budget"] == 1.2
    assert set(doc["orders"]) == {"1", "2"}
    for o in doc["orders"].values():
        assert set(o) == {"k", "l", "tau", "rms", "effort", "paper_rms", "paper_effort"}
        assert o["effort"] <= doc["effort_budget"] * o["paper_effort"]
        assert o["rms"] < o["paper_rms"]


@pytest.mark.parametrize("order", ["1", "2"])
def test_the_committed_gains_score_what_the_json_says(order):
    doc = json.loads(JSON.read_text())
    o = doc["orders"][order]
    lo, hi = (int(s) for s in doc["selection"].split()[2].rstrip(",").split(".."))
    n = hi - lo + 1
    assert lo == VALIDATION_SEEDS[0]
    gains = {g: o[g] for g in ("k", "l", "tau")}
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
    (["--set", "algo=dqn"], "algo: expected 'ppo' or 'sac'"),
    ([], "grid: nothing to sweep"),
    (["--classical", "--seeds", "0"], "classical: --smoke, --asha, --seeds"),
    (["--classical", "--n-seeds", "0"], "n_seeds"),
    (["--classical", "--effort-budget", "-1"], "effort_budget"),
    (["--classical", "--grid-k", "25"], "grid_k"),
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



def test_classical_without_json_writes_into_out_only(tmp_path, monkeypatch):
    """--classical's gains go to OUT/reference-tuned.json unless --json says otherwise:
    the installed package's file is never the default (trials run in-process here, so
    Ray is not needed)."""
    assert sweep.json_path(sweep.parse_args(["--classical", "--out", "x/y"])) == \
        Path("x/y/reference-tuned.json")
    assert sweep.json_path(sweep.parse_args(["--classical", "--json", "a.json"])) == Path("a.json")
    assert sweep.SHIPPED_JSON == JSON

    def in_process(name, trainable, trials, args, metric, mode, columns, stage=""):
        return [(p, sweep.evaluate_gains(p["order"], p["k"], p["l"], p["tau"], p["n_seeds"]),
                 "completed") for p in trials]

    monkeypatch.setattr(sweep, "run_tune", in_process)
    shipped = (JSON.read_bytes(), JSON.stat().st_mtime_ns)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "c").mkdir()  # main() makes --out before sweeping
    argv = ["--classical", "--order", "2", "--grid-k", "-4", "0", "--grid-l", "0",
            "--grid-tau", "0", "--n-seeds", "1", "--fine-rounds", "0", "--out", "c"]
    orders = sweep.sweep_classical(sweep.parse_args(argv), "lfdo-sweep " + " ".join(argv))
    assert (JSON.read_bytes(), JSON.stat().st_mtime_ns) == shipped
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c"]
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == [
        "classical-order2.json", "reference-tuned.json", "trials.csv"]
    doc = json.loads((tmp_path / "c" / "reference-tuned.json").read_text())
    assert doc["orders"] == {"2": orders["2"]} and doc["command"].endswith("--out c")
    sweep.sweep_classical(sweep.parse_args(argv + ["--json", "elsewhere/t.json"]), "cmd")
    assert json.loads((tmp_path / "elsewhere" / "t.json").read_text())["orders"] == doc["orders"]
    assert (JSON.read_bytes(), JSON.stat().st_mtime_ns) == shipped

# -- on local Ray --------------------------------------------------------------------------------
@pytest.mark.integration
@pytest.mark.slow
def test_a_reduced_classical_sweep_selects_the_best_feasible_point(tmp_path):
    needs_ray()
    out, js = tmp_path / "c", tmp_path / "tuned.json"
    res = run_sweep(["--classical", "--order", "2", "--grid-k", "-4", "8", "24", "--grid-l", "0",
                     "--grid-tau", "0", "--n-seeds", "2", "--fine-rounds", "0",
                     "--out", out, "--json", js], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = read_csv(out / "trials.csv")
    assert len(rows) == 3 and {r["status"] for r in rows} == {"completed"}
    doc = json.loads(js.read_text())
    o = doc["orders"]["2"]
    assert doc["selection"].startswith("validation seeds 500000..500001,")
    paper = next(r for r in rows if float(r["k"]) == 0.5)
    assert float(paper["effort_ratio"]) == pytest.approx(1.0, rel=1e-5)
    feasible = [r for r in rows if r["feasible"] == "True"]
    assert all(float(r["effort"]) <= 1.2 * o["paper_effort"] * (1 + 1e-5) for r in feasible)
    assert all(float(r["effort"]) > 1.2 * o["paper_effort"] for r in rows if r not in feasible)
    best = min(feasible, key=lambda r: float(r["rms"]))
    assert (o["k"], o["l"], o["tau"]) == (float(best["k"]), 1.0, 1.0)
    assert o["rms"] == pytest.approx(float(best["rms"]), rel=1e-5)
    direct = sweep.evaluate_gains(2, o["k"], o["l"], o["tau"], n_seeds=2)
    assert o["rms"] == direct["rms"] and o["effort"] == direct["effort"]
    assert o["paper_rms"] == pytest.approx(float(paper["rms"]), rel=1e-5)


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
