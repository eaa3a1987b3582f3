"""Run safety: one writer per output directory, consistent resumes, damaged or full disks
and unvalidated inputs end in one line, never in a traceback or a mixed-up run."""

import csv
import json
import os
import shutil
import socket
import subprocess
import sys
import textwrap
import time
import zipfile

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from conftest import TINY_TRAIN, as_unprivileged, run_module, wait_for  # noqa: E402
from lfdo_env.baselines import distill as di  # noqa: E402
from lfdo_env.baselines import evaluate as ev  # noqa: E402
from lfdo_env.baselines import rundir  # noqa: E402
from lfdo_env.baselines import train_residual as tr  # noqa: E402
from lfdo_env.errors import ConfigError  # noqa: E402

TRAIN = "lfdo_env.baselines.train_residual"
EVAL = "lfdo_env.baselines.evaluate"
DISTILL = "lfdo_env.baselines.distill"
SWEEP = "lfdo_env.baselines.sweep"
QUICK_EVAL = ["--policies", "reference", "--scenarios", "paper-first-order", "heldout",
              "--n-seeds", "2", "--workers", "1", "--no-progress", "--no-figure", "--no-pareto"]
TINY_DISTILL = ["--teachers", "train=residual-ppo", "--rounds", "1", "--num-envs", "1",
                "--duration", "1", "--epochs", "1", "--final-epochs", "0",
                "--no-progress-bar"]
PROG = {EVAL: "lfdo-eval", TRAIN: "lfdo-train", DISTILL: "lfdo-distill", SWEEP: "lfdo-sweep"}


def _one_line_error(res, prefix, code=2):
    lines = res.stderr.strip().splitlines()
    assert res.returncode == code, res.stderr[-2000:]
    assert "Traceback" not in res.stderr, res.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith(prefix), res.stderr[-2000:]
    return lines[0]




def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


# ------------------------------------------------------------------ 1. one writer
def _hold(out):
    """A process that holds ``out``'s lock until killed."""
    code = (f"from lfdo_env.baselines import rundir; rundir.claim({str(out)!r}, 'holder'); "
            "print('held', flush=True); import time; time.sleep(600)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


@pytest.mark.parametrize("cli, argv", [
    (EVAL, QUICK_EVAL + ["--resume"]),
    (TRAIN, ["--total-timesteps", "400", "--overwrite"] + TINY_TRAIN),
    (DISTILL, TINY_DISTILL + ["--overwrite"]),
    (SWEEP, ["--smoke", "--resume"]),
])
def test_a_second_run_on_a_held_out_exits_at_once_naming_the_holder(tmp_path, cli, argv):
    """Options that allow a non-empty --out (--resume, --overwrite) still do not let two
    runs write one directory: the second exits at once, naming the directory and holder."""
    if cli == SWEEP:
        pytest.importorskip("ray")
    out = tmp_path / "out"
    holder = _hold(out)
    try:
        t0 = time.monotonic()
        res = run_module([cli] + argv + ["--out", out], tmp_path, timeout=300)
        line = _one_line_error(res, f"{PROG[cli]}: error: out:")
        assert "is in use by holder (PID" in line and str(out) in line
        assert str(holder.pid) in line and socket.gethostname() in line
        assert time.monotonic() - t0 < 60
        assert sorted(p.name for p in out.iterdir()) == [rundir.LOCK_NAME]  # nothing written
    finally:
        holder.kill()
        holder.wait()


def test_two_evaluations_into_one_out_do_not_mix(tmp_path):
    """The first run holds --out; the second (even with --resume) is refused while the
    first goes on, and the first run's files are its own."""
    out = tmp_path / "res"
    cmd = [EVAL, "--policies", "reference", "consensus", "--scenarios", "paper-first-order",
           "heldout", "--n-seeds", "40", "--workers", "1", "--no-progress", "--no-figure",
           "--no-pareto", "--out", out]
    first = subprocess.Popen([sys.executable, "-m"] + [str(c) for c in cmd], cwd=tmp_path,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    results = out / "results.csv"
    assert wait_for(lambda: results.is_file() and len(results.read_text().splitlines()) >= 2)
    second = run_module([EVAL, "--policies", "no-u0-observer", "--scenarios", "paper-first-order",
                         "--workers", "1", "--no-progress", "--no-figure", "--no-pareto",
                         "--resume", "--out", out], tmp_path)
    _one_line_error(second, "lfdo-eval: error: out:")
    assert first.wait(timeout=300) == 0, first.stderr.read()[-2000:]
    rows = list(csv.DictReader(open(results)))
    assert {r["policy"] for r in rows} == {"reference", "consensus"}
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) - {"paired", "headline", "pipelines", "meta"} == {"reference", "consensus"}
    assert not (out / rundir.LOCK_NAME).exists()  # released at the end


def test_a_stale_lock_is_taken_over_with_one_warning(tmp_path):
    out = tmp_path / "res"
    out.mkdir()
    pid = _dead_pid()
    (out / rundir.LOCK_NAME).write_text(json.dumps(
        {"prog": "lfdo-eval", "pid": pid, "host": socket.gethostname()}))
    res = run_module([EVAL] + QUICK_EVAL + ["--out", out], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    warn = [ln for ln in res.stderr.splitlines() if "stale lock" in ln]
    assert len(warn) == 1 and f"PID {pid}" in warn[0] and "warning" in warn[0]
    assert (out / "results.csv").is_file() and not (out / rundir.LOCK_NAME).exists()


def test_the_lock_in_process(tmp_path):
    out = tmp_path / "o"
    assert rundir.claim(out, "me") == out
    rundir.claim(out, "me")  # the holder may claim again
    holder = json.loads((out / rundir.LOCK_NAME).read_text())
    assert holder["pid"] == os.getpid() and holder["host"] == socket.gethostname()
    assert rundir.entries(out) == []
    res = subprocess.run([sys.executable, "-c", "from lfdo_env.baselines import rundir; "
                          f"rundir.claim({str(out)!r}, 'other')"], capture_output=True, text=True)
    assert res.returncode != 0 and f"PID {os.getpid()}" in res.stderr
    rundir.release(out)
    assert not (out / rundir.LOCK_NAME).exists()
    rundir.claim(out, "other")  # free again
    rundir.release(out)


# ------------------------------------------------------------------ 1b. consistent resumes
@pytest.mark.parametrize("damage", ["torn_no_line_end", "torn_status_o", "bad_bool", "extra_field"])
def test_resume_reruns_a_torn_or_malformed_row(tmp_path, damage):
    out = tmp_path / "res"
    res = run_module([EVAL] + QUICK_EVAL + ["--out", out], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    results = out / "results.csv"
    whole = results.read_text()
    lines = whole.splitlines(keepends=True)
    head, last = lines[:-1], lines[-1].rstrip("\r\n")
    cut = last[:last.rindex(",") + 2]  # ...,o: the status cut after one letter
    text = {"torn_no_line_end": "".join(head) + cut,
            "torn_status_o": "".join(head) + cut + "\r\n",
            "bad_bool": "".join(head) + last.replace(",False,", ",Fals,", 1) + "\r\n",
            "extra_field": "".join(head) + last + ",x\r\n"}[damage]
    results.write_text(text)
    kept = ev.read_rows(results)
    assert len(kept) == len(lines) - 2 and all(r["status"] == "ok" for r in kept)
    res = run_module([EVAL] + QUICK_EVAL + ["--resume", "--out", out], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert f"resuming: {len(lines) - 2} of {len(lines) - 1} episodes" in res.stdout
    assert results.read_text() == whole  # the episode ran again: as an uninterrupted run


def _first_checkpoint(run):
    ckpts = sorted((run / "checkpoints").glob("ckpt_*_steps.zip"),
                   key=lambda p: int(p.stem.split("_")[1]))
    return ckpts[0], int(ckpts[0].stem.split("_")[1])


def _curve_steps(path):
    return [int(line.split(",")[0]) for line in path.read_text().splitlines()[1:]]


def test_resume_drops_the_curve_rows_of_the_lost_segment(tiny_model, tmp_path):
    """As after kill -9: the run went on to 1200 steps past its 400-step checkpoint, the
    curve holds those rows; resuming from the checkpoint keeps only rows up to 400, so the
    steps never go backwards."""
    run = tmp_path / "run"
    shutil.copytree(tiny_model, run)
    ckpt, at = _first_checkpoint(run)
    steps = _curve_steps(run / "training_curve.csv")
    assert max(steps) > at
    with open(run / "training_curve.csv", "a") as fh:
        fh.write(f"{max(steps) + 100},-0.5")  # and a torn last line
    res = run_module([TRAIN, "--resume", ckpt, "--total-timesteps", at + 400,
                      "--checkpoint-freq", "0", "--out", run] + TINY_TRAIN, tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    after = _curve_steps(run / "training_curve.csv")
    assert after == sorted(after) and after[-1] > at
    assert [s for s in after if s <= at] == [s for s in steps if s <= at]


def test_trim_curve(tmp_path):
    f = tmp_path / "training_curve.csv"
    f.write_text("follower_steps,mean_episode_return,episodes\n100,-1,2\n200,-0.5,2\n"
                 "bad,row\n300,nan,2\n500,-0.1,2\n150,-1,1\n600,-0.2")
    assert tr.trim_curve(f, 500) == 3
    assert f.read_text() == ("follower_steps,mean_episode_return,episodes\n100,-1,2\n"
                             "200,-0.5,2\n500,-0.1,2\n")


@pytest.mark.parametrize("fail", [KeyboardInterrupt, OSError(28, "No space left on device")])
def test_distill_rounds_are_saved_whole_or_not_at_all(tmp_path, monkeypatch, fail):
    """Ctrl-C or a full disk while a round is saved leaves the previous round's model,
    config and curve, all three of the same round."""
    out = tmp_path / "run"
    di.distill(TINY_DISTILL + ["--rounds", "2", "--out", str(out)])
    before = {n: (out / n).read_bytes() for n in ("model.zip", "config.json", "distill_curve.csv")}
    state = {"calls": 0}
    real = di.save_sb3  # lfdo-distill's own name for lfdo_env.checkpoints.save_sb3

    def failing(model, path):
        state["calls"] += 1
        if state["calls"] == 2:  # the second round's model
            raise fail
        return real(model, path)

    monkeypatch.setattr(di, "save_sb3", failing)
    with pytest.raises(type(fail) if isinstance(fail, OSError) else fail):
        di.distill(TINY_DISTILL + ["--rounds", "2", "--overwrite", "--out", str(out)])
    cfg = json.loads((out / "config.json").read_text())
    rounds = {int(r["round"]) for r in csv.DictReader(open(out / "distill_curve.csv"))}
    assert rounds == {0} and cfg["distill"]["rounds"] == 1
    assert sorted(p.name for p in out.iterdir()) == sorted(before)  # no temporaries left


# ------------------------------------------------------------------ 2. damaged and full disks
def _env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH")}
    env.update({k: str(v) for k, v in extra.items()})
    return env


_SIMULATE = textwrap.dedent("""
    import warnings, lfdo_env as L
    warnings.simplefilter("always")
    tr = L.simulate("paper-first-order", duration=1.0)
    print("OK", tr.x.shape)
""")


def _simulate(cache, prelude=""):
    return subprocess.run([sys.executable, "-c", prelude + _SIMULATE], capture_output=True,
                          text=True, timeout=600, env=_env(NUMBA_CACHE_DIR=cache))


@pytest.fixture(scope="module")
def pristine_cache(tmp_path_factory):
    cache = tmp_path_factory.mktemp("nbcache")
    res = _simulate(cache)
    assert res.returncode == 0 and "CacheWarning" not in res.stderr, res.stderr[-2000:]
    assert list(cache.rglob("*.nbi")) and list(cache.rglob("*.nbc"))
    return cache


@pytest.mark.parametrize("which, how", [("nbi", "truncated"), ("nbc", "random"),
                                        ("nbi", "empty"), ("nbc", "truncated")])
def test_a_damaged_numba_cache_is_rebuilt_with_one_warning(pristine_cache, tmp_path, which, how):
    cache = tmp_path / "cache"
    shutil.copytree(pristine_cache, cache)
    rng = np.random.default_rng(0)
    for f in cache.rglob(f"*.{which}"):
        data = f.read_bytes()
        f.write_bytes({"truncated": data[:len(data) // 2], "empty": b"",
                       "random": rng.bytes(len(data))}[how])
    res = _simulate(cache)
    assert res.returncode == 0 and "OK" in res.stdout, res.stderr[-2000:]
    assert "Traceback" not in res.stderr
    assert res.stderr.count("CacheWarning") == 1 and "damaged" in res.stderr, res.stderr
    again = _simulate(cache)  # rebuilt: the next process loads it, silently
    assert again.returncode == 0 and "CacheWarning" not in again.stderr, again.stderr[-2000:]


def test_a_full_numba_cache_falls_back_to_no_caching(tmp_path):
    """Every write into the cache fails with ENOSPC (a full filesystem): the kernels run
    uncached, with one warning."""
    full = textwrap.dedent("""
        import errno
        from numba.core import caching
        def _full(self, *a, **k):
            raise OSError(errno.ENOSPC, "No space left on device", "/full/cache/x.nbc")
        caching.IndexDataCacheFile._save_data = _full
        caching.IndexDataCacheFile._save_index = _full
    """)
    res = _simulate(tmp_path / "cache", prelude=full)
    assert res.returncode == 0 and "OK" in res.stdout, res.stderr[-2000:]
    assert "Traceback" not in res.stderr
    assert res.stderr.count("CacheWarning") == 1 and "cannot write" in res.stderr, res.stderr




@pytest.mark.parametrize("cli, argv", [
    (EVAL, QUICK_EVAL),
    (TRAIN, ["--total-timesteps", "400"] + TINY_TRAIN),
    (DISTILL, TINY_DISTILL),
])
@pytest.mark.parametrize("where", ["the_out", "under_the_out"])
def test_a_read_only_out_is_one_line(tmp_path, cli, argv, where):
    ro = tmp_path / "ro"
    ro.mkdir()
    out = ro if where == "the_out" else ro / "run"
    os.chmod(ro, 0o555)
    try:
        cmd = [sys.executable, "-m", cli] + argv + ["--out", str(out)]
        res = subprocess.run(as_unprivileged(cmd), cwd=tmp_path, capture_output=True,
                             text=True, timeout=600)
    finally:
        os.chmod(ro, 0o755)
    line = _one_line_error(res, f"{PROG[cli]}: error: out:")
    assert str(out) in line
    assert list(ro.iterdir()) == []


def test_check_writable_refuses_a_full_out(tmp_path, monkeypatch):
    monkeypatch.setattr(rundir.shutil, "disk_usage", lambda p: shutil._ntuple_diskusage(1, 1, 1024))
    with pytest.raises(ConfigError, match=r"^out: only 1 KiB free on"):
        rundir.check_writable(tmp_path)


def test_an_os_error_during_a_run_is_one_line(tmp_path, monkeypatch, capsys):
    """A disk that fills after the checks: one line naming the file, exit status 1."""
    from lfdo_env.baselines.evaluation import output

    def full(*a, **k):
        raise OSError(28, "No space left on device", str(tmp_path / "res" / "summary.json"))

    monkeypatch.setattr(output, "write_outputs", full)
    from lfdo_env.baselines.evaluation import cli

    monkeypatch.setattr(cli, "write_outputs", full)
    with pytest.raises(SystemExit) as exc:
        ev.main(QUICK_EVAL + ["--out", str(tmp_path / "res")])
    assert exc.value.code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lfdo-eval: error: cannot write")
    assert "summary.json" in err[0] and "no space left" in err[0]
    assert len(ev.read_rows(tmp_path / "res" / "results.csv")) == 3  # the rows are kept


# ------------------------------------------------------------------ 3. unvalidated inputs
def _edited_checkpoint(tiny_model, tmp_path, value):
    run = tmp_path / "edited"
    run.mkdir(exist_ok=True)
    src, _ = _first_checkpoint(tiny_model)
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(run / src.name, "w") as zout:
        for item in zin.infolist():
            payload = zin.read(item.filename)
            if item.filename == "data":
                data = json.loads(payload)
                data["num_timesteps"] = value
                payload = json.dumps(data).encode()
            zout.writestr(item, payload)
    shutil.copy(src.with_suffix(".json"), run / src.with_suffix(".json").name)
    return run / src.name


TRAIN_CASES = [
    (["--learning-rate", "nan"], "learning_rate:"),
    (["--learning-rate", "inf"], "learning_rate:"),
    (["--learning-rate", "-1"], "learning_rate:"),
    (["--gamma", "nan"], "gamma:"),
    (["--gamma", "1.5"], "gamma:"),
    (["--gae-lambda", "2"], "gae_lambda:"),
    (["--clip-range", "-0.2"], "clip_range:"),
    (["--ent-coef", "nan"], "ent_coef:"),
    (["--log-std-init", "1000"], "log_std_init:"),
    (["--net-arch", "abc"], "net_arch:"),
    (["--threads", "-1"], "threads:"),
    (["--device", "bogus"], "device:"),
    (["--seed", "-1"], "seed:"),
    (["--seed", str(2**32)], "seed:"),
    (["--seed", str(10**300)], "seed:"),
    (["--total-timesteps", str(10**30)], "total_timesteps:"),
]
DISTILL_CASES = [
    (["--threads", "-1"], "threads:"),
    (["--seed", "4294967296"], "seed:"),
    (["--teachers", "train=residual-ppo@\u00b2"], "teachers:"),
]


@pytest.mark.parametrize("case", [("train",) + c for c in TRAIN_CASES]
                         + [("distill",) + c for c in DISTILL_CASES]
                         + [("resume", v, "resume:") for v in ("abc", None, -10**30, 1.5)]
                         + [("signal", v, "leader_disturbance:") for v in ("abc", (3, 4))]
                         + [("vec_seed", v, "seed:") for v in ("0", -1, 10**300)],
                         ids=lambda c: "-".join(str(x)[:20] for x in c[:2]))
def test_an_invalid_input_is_one_line_naming_it(tiny_model, tmp_path, capsys, case):
    kind, value, prefix = case
    if kind in ("train", "resume"):
        argv = value if kind == "train" else [
            "--resume", str(_edited_checkpoint(tiny_model, tmp_path, value)),
            "--total-timesteps", "800"]
        with pytest.raises(SystemExit) as exc:
            tr.main(argv + ["--checkpoint-freq", "0", "--out", str(tmp_path / "run")]
                    + TINY_TRAIN)
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("lfdo-train: error: " + prefix), err
        assert not (tmp_path / "run").exists()  # nothing created for a refused run
    elif kind == "distill":
        with pytest.raises(SystemExit) as exc:
            di.main(TINY_DISTILL + value + ["--out", str(tmp_path / "run")])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("lfdo-distill: error: " + prefix), err
    elif kind == "signal":
        import lfdo_env as L

        fn = (lambda t: value) if isinstance(value, str) else (lambda t: np.ones(value))
        with pytest.raises(ConfigError, match="^" + prefix) as exc:
            L.simulate("paper", leader_disturbance=fn, duration=0.5)
        assert "\n" not in str(exc.value)
    else:
        from lfdo_env import make_vec_env

        with pytest.raises(ConfigError, match="^" + prefix):
            make_vec_env(num_envs=1, seed=value)


def test_file_names_from_user_values_are_bounded(tiny_model, tmp_path):
    """A model path of 400 characters makes the curve name (its slug) too long for the
    filesystem: the name is cut and hashed, the evaluation writes its curve."""
    deep = tmp_path / ("a" * 200) / ("b" * 200)
    deep.mkdir(parents=True)
    for name in ("model.zip", "config.json"):
        shutil.copy(tiny_model / name, deep / name)
    res = run_module([EVAL, "--model", deep / "model.zip", "--policies", "reference",
                      "--scenarios", "paper", "--workers", "1", "--no-progress", "--no-figure",
                      "--no-pareto", "--out", tmp_path / "res"], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    names = [f.name for f in (tmp_path / "res" / "curves").iterdir()]
    assert len(names) == 2 and all(len(n) <= rundir.MAX_NAME + 4 for n in names)
    a, b = rundir.bounded_name("x" * 300 + "1"), rundir.bounded_name("x" * 300 + "2")
    assert a != b and len(a) == len(b) == rundir.MAX_NAME
    assert rundir.bounded_name("short") == "short"
