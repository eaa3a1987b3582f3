"""Crash safety and trust: model files run no code, training and evaluation lose no work,
and bad output locations or model configs are refused before any work starts."""

import base64
import csv
import json
import os
import pickle
import signal
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
pytestmark = pytest.mark.integration

from conftest import TINY_TRAIN, run_module, wait_for  # noqa: E402
from lfdo_env import checkpoints as models  # noqa: E402
from lfdo_env import load_policy  # noqa: E402
from lfdo_env.baselines import evaluate as ev  # noqa: E402
from lfdo_env.baselines import train_residual as tr  # noqa: E402

TRAIN = "lfdo_env.baselines.train_residual"
EVAL = "lfdo_env.baselines.evaluate"


class _Payload:
    """Unpickling this runs ``touch <marker>``: the attack a model file could carry."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _with_payload(src, dst, marker, key="policy_class"):
    """Copy the zip ``src`` to ``dst`` with a pickled payload under ``data[key]``."""
    blob = base64.b64encode(pickle.dumps(_Payload(marker))).decode()
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            payload = zin.read(item.filename)
            if item.filename == "data":
                data = json.loads(payload)
                data[key] = {":type:": "<class 'abc.ABCMeta'>", ":serialized:": blob}
                payload = json.dumps(data).encode()
            zout.writestr(item, payload)


def _one_line_error(res, prefix):
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, res.stderr[-2000:]
    assert "Traceback" not in res.stderr, res.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith(prefix), res.stderr


# ------------------------------------------------------------------ 1. model files
def test_the_payload_is_live_for_a_plain_sb3_load(tiny_model, tmp_path):
    """The attack is real: SB3's own loader runs it (so the tests below can fail)."""
    from stable_baselines3 import PPO

    marker = tmp_path / "pwned"
    bad = tmp_path / "model.zip"
    _with_payload(tiny_model / "model.zip", bad, marker)
    try:
        PPO.load(bad, device="cpu")
    except Exception:
        pass
    assert marker.exists()


@pytest.mark.slow
def test_a_payload_in_a_known_key_is_never_unpickled(tiny_model, tmp_path):
    marker = tmp_path / "pwned"
    bad = tmp_path / "run" / "model.zip"
    bad.parent.mkdir()
    _with_payload(tiny_model / "model.zip", bad, marker)
    (bad.parent / "config.json").write_text((tiny_model / "config.json").read_text())
    policy = load_policy(bad)  # rebuilt from trusted code: loads and acts
    assert policy(np.zeros((5, policy.obs_dim))).shape == (5, 1)
    res = run_module([EVAL, "--policies", "reference", "--model", bad, "--scenarios", "paper",
                      "--workers", "1", "--no-progress", "--no-figure", "--out", tmp_path / "res"],
                     tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    res = run_module([TRAIN, "--resume", bad, "--total-timesteps", "1600", "--checkpoint-freq",
                      "0", "--out", tmp_path / "resumed"] + TINY_TRAIN, tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert not marker.exists()


def test_a_payload_in_an_unknown_key_is_refused(tiny_model, tmp_path):
    marker = tmp_path / "pwned"
    bad = tmp_path / "run" / "model.zip"
    bad.parent.mkdir()
    _with_payload(tiny_model / "model.zip", bad, marker, key="evil")
    (bad.parent / "config.json").write_text((tiny_model / "config.json").read_text())
    with pytest.raises(ValueError, match=r"^model: .*carries pickled objects \['evil'\]"):
        load_policy(bad)
    res = run_module([EVAL, "--model", bad, "--scenarios", "paper", "--out", tmp_path / "r"],
                     tmp_path)
    _one_line_error(res, "lfdo-eval: error: model:")
    assert not marker.exists()


def test_a_payload_in_the_weights_is_refused(tiny_model, tmp_path):
    """``*.pth`` entries load with torch's weights_only: a pickled object is rejected."""
    import torch

    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pth"
    torch.save({"w": _Payload(marker)}, evil)
    bad = tmp_path / "run" / "model.zip"
    bad.parent.mkdir()
    with zipfile.ZipFile(tiny_model / "model.zip") as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = evil.read_bytes() if item.filename == "policy.pth" else zin.read(item.filename)
            zout.writestr(item, data)
    (bad.parent / "config.json").write_text((tiny_model / "config.json").read_text())
    with pytest.raises(ValueError, match="^model: could not load"):
        load_policy(bad)
    assert not marker.exists()


def test_shipped_and_written_models_hold_no_pickle(tiny_model):
    for order in (1, 2):
        zip_path = models.resolve_model("residual-ppo", order)
        assert not models.has_pickles(zip_path), zip_path
        assert load_policy("residual-ppo", order).order == order
    written = [tiny_model / "model.zip"] + sorted((tiny_model / "checkpoints").glob("*.zip"))
    assert len(written) >= 3
    for z in written:
        assert not models.has_pickles(z), z
        assert "policy_class" in models.pickled_keys(z)  # stripped, labelled, rebuilt on load


# ------------------------------------------------------------------ 2. training


def _start_training(out, *extra):
    return subprocess.Popen([sys.executable, "-m", TRAIN, "--total-timesteps", "100000000",
                             "--out", str(out)] + TINY_TRAIN + [str(e) for e in extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _checkpoints(out):
    return sorted((out / "checkpoints").glob("ckpt_*_steps.zip"),
                  key=lambda p: int(p.stem.split("_")[1]))


@pytest.mark.slow
def test_kill_9_leaves_only_whole_checkpoints_with_their_statistics(tmp_path):
    out = tmp_path / "run"
    rng = np.random.default_rng(0)
    for attempt in range(3):
        before = len(_checkpoints(out)) if out.exists() else 0
        extra = ["--checkpoint-freq", "200"]
        if attempt:
            extra += ["--resume", _checkpoints(out)[-1]]
        proc = _start_training(out, *extra)
        assert wait_for(lambda before=before, proc=proc:
                         len(_checkpoints(out)) > before or proc.poll() is not None)
        time.sleep(float(rng.uniform(0.0, 1.5)))  # somewhere inside the next writes
        proc.kill()
        proc.wait()
        assert proc.returncode == -signal.SIGKILL, proc.stderr.read()[-2000:]
    ckpts = _checkpoints(out)
    assert len(ckpts) >= 3
    for z in ckpts:  # every checkpoint that exists is complete: its json and its zip
        cfg = models.read_config(z.with_suffix(".json"))
        assert (cfg["obs_norm"] and cfg["ret_norm"]
                and cfg["follower_steps"] == int(z.stem.split("_")[1]))
        model = models.load_sb3(z, cfg)
        assert model.num_timesteps == cfg["follower_steps"]


def test_resume_restores_both_normalisation_statistics(tiny_model, tmp_path):
    ckpt = _checkpoints(tiny_model)[-1]
    steps = int(ckpt.stem.split("_")[1])
    res = run_module([TRAIN, "--resume", ckpt, "--total-timesteps", steps, "--checkpoint-freq",
                      "0", "--out", tmp_path / "same"] + TINY_TRAIN, tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    old = json.loads(ckpt.with_suffix(".json").read_text())
    new = json.loads((tmp_path / "same" / "config.json").read_text())
    assert new["follower_steps"] == steps
    for key in ("obs_norm", "ret_norm"):
        assert new[key] == old[key] and new[key]["count"] > 1


@pytest.mark.slow
def test_resume_reports_this_runs_rate_and_refuses_incomplete_checkpoints(tiny_model, tmp_path):
    ckpt = _checkpoints(tiny_model)[0]
    steps = int(ckpt.stem.split("_")[1])
    res = run_module([TRAIN, "--resume", ckpt, "--total-timesteps", steps + 800,
                      "--checkpoint-freq", "0", "--out", tmp_path / "r"] + TINY_TRAIN, tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    cfg = json.loads((tmp_path / "r" / "config.json").read_text())
    assert cfg["resumed_from_steps"] == steps and cfg["follower_steps"] >= steps + 800
    assert cfg["steps_per_second"] * cfg["wall_seconds"] == pytest.approx(
        cfg["follower_steps"] - steps, rel=1e-6)
    lone = tmp_path / "lone" / "ckpt_400_steps.zip"
    lone.parent.mkdir()
    lone.write_bytes(ckpt.read_bytes())
    res = run_module([TRAIN, "--resume", lone, "--out", tmp_path / "x"] + TINY_TRAIN, tmp_path)
    _one_line_error(res, "lfdo-train: error: resume:")
    assert "incomplete checkpoint" in res.stderr
    old = json.loads(ckpt.with_suffix(".json").read_text())
    del old["ret_norm"]
    lone.with_suffix(".json").write_text(json.dumps(old))
    res = run_module([TRAIN, "--resume", lone, "--out", tmp_path / "x"] + TINY_TRAIN, tmp_path)
    _one_line_error(res, "lfdo-train: error: resume:")
    assert "normalisation statistics" in res.stderr
    res = run_module([TRAIN, "--resume", ckpt, "--order", "1", "--out", tmp_path / "y"]
                     + TINY_TRAIN, tmp_path)
    _one_line_error(res, "lfdo-train: error: resume: the checkpoint was trained with order=2")


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
@pytest.mark.slow
def test_a_signal_saves_model_config_and_curve_and_resume_continues(tmp_path, sig, code):
    out = tmp_path / "run"
    proc = _start_training(out, "--checkpoint-freq", "0")
    curve = out / "training_curve.csv"
    # two finished episodes (each 400 steps of 10 slots) are in the curve
    assert wait_for(lambda: curve.is_file() and len(curve.read_text().splitlines()) >= 3)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err[-2000:]
    assert "received; saving" in err
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["interrupted"] == sig.name and cfg["obs_norm"] and cfg["ret_norm"]
    lines = curve.read_text().splitlines()
    assert lines[0] == "follower_steps,mean_episode_return,episodes" and len(lines) >= 3
    assert (out / "model.zip").is_file() and (out / "training_curve.png").is_file()
    steps = cfg["follower_steps"]
    res = run_module([TRAIN, "--resume", out / "model.zip", "--total-timesteps", steps + 8000,
                      "--checkpoint-freq", "0", "--out", out] + TINY_TRAIN, tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    again = json.loads((out / "config.json").read_text())
    assert again["interrupted"] is None and again["resumed_from_steps"] == steps
    assert again["follower_steps"] >= steps + 8000
    more = curve.read_text().splitlines()
    assert more[:len(lines)] == lines and len(more) > len(lines)  # appended, nothing lost
    assert int(more[-1].split(",")[0]) > steps


def test_a_non_empty_out_is_refused_unless_overwrite(tiny_model, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    res = run_module([TRAIN, "--total-timesteps", "400", "--out", out] + TINY_TRAIN, tmp_path)
    _one_line_error(res, "lfdo-train: error: out:")
    assert "--overwrite" in res.stderr
    stale = out / "checkpoints" / "ckpt_999999_steps.zip"
    stale.parent.mkdir()
    stale.write_bytes(b"old run")
    res = run_module([TRAIN, "--total-timesteps", "400", "--checkpoint-freq", "0", "--overwrite",
                      "--out", out] + TINY_TRAIN, tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert not stale.exists() and (out / "notes.txt").read_text() == "mine"
    assert (out / "model.zip").is_file()
    res = run_module([TRAIN, "--out", tiny_model / "model.zip"] + TINY_TRAIN, tmp_path)
    _one_line_error(res, "lfdo-train: error: out:")


# ------------------------------------------------------------------ 3. evaluation
@pytest.mark.parametrize("where", ["under_a_file", "a_file", "unwritable"])
def test_a_bad_out_is_refused_before_any_episode(tmp_path, where):
    f = tmp_path / "file.txt"
    f.write_text("x")
    out = {"under_a_file": f / "res", "a_file": f, "unwritable": "/proc/lfdo-results"}[where]
    res = run_module([EVAL, "--out", out], tmp_path, timeout=120)
    _one_line_error(res, "lfdo-eval: error: out:")


def _config_with(tiny_model, tmp_path, edit):
    run = tmp_path / "run"
    run.mkdir()
    (run / "model.zip").write_bytes((tiny_model / "model.zip").read_bytes())
    cfg = json.loads((tiny_model / "config.json").read_text())
    edit(cfg)
    (run / "config.json").write_text(json.dumps(cfg))
    return run / "model.zip"


@pytest.mark.parametrize("edit, field", [
    (lambda c: c.update(env_kwargs=["not", "a", "mapping"]), "env_kwargs"),
    (lambda c: c["env_kwargs"].update(order=7), "env_kwargs: order"),
    (lambda c: c["obs_norm"].update(mean=c["obs_norm"]["mean"][:3]), "obs_norm.mean"),
    (lambda c: c["obs_norm"].pop("eps"), "obs_norm: missing field 'eps'"),
    (lambda c: c["obs_norm"]["var"].__setitem__(0, -1.0), "obs_norm.var"),
    (lambda c: c.update(algo="dqn"), "algo"),
])
def test_a_bad_model_config_is_refused_in_one_line(tiny_model, tmp_path, edit, field):
    model = _config_with(tiny_model, tmp_path, edit)
    res = run_module([EVAL, "--model", model, "--scenarios", "paper", "--out", tmp_path / "res"],
                     tmp_path, timeout=120)
    _one_line_error(res, "lfdo-eval: error: model: config")
    assert field in res.stderr
    assert not (tmp_path / "res" / "results.csv").exists()


def test_n_seeds_is_bounded_by_the_seed_ranges(tmp_path):
    from lfdo_env.envs.families import HELDOUT_SEEDS, VALIDATION_SEEDS

    assert ev.MAX_SEEDS == min(len(HELDOUT_SEEDS), len(VALIDATION_SEEDS))
    for n in (0, ev.MAX_SEEDS + 1):
        res = run_module([EVAL, "--n-seeds", n, "--out", tmp_path / "r"], tmp_path, timeout=120)
        _one_line_error(res, "lfdo-eval: error: n_seeds:")


def test_a_failing_episode_becomes_a_row_and_the_others_are_kept(tmp_path):
    jobs = [ev.Job("reference", "paper-first-order", 0),
            ev.Job(str(tmp_path / "gone.zip"), "paper", 0)]
    seen = []
    rows = ev.run_jobs(jobs, workers=1, progress=False, on_row=seen.append)
    assert rows[0]["status"] == "ok" and rows[0]["rms_error"] > 0
    assert rows[1]["status"].startswith("error: ConfigError: model: no model file")
    assert len(seen) == 2


@pytest.mark.slow
def test_an_interrupted_evaluation_keeps_its_rows_and_resume_finishes(tmp_path):
    out = tmp_path / "res"
    # enough episodes that the run is still going when SIGINT arrives (an episode takes
    # tens of ms: with 10 seeds the whole run once finished before the signal)
    n_seeds = 40
    total = 2 * (1 + n_seeds)
    cmd = [EVAL, "--policies", "reference", "consensus", "--scenarios", "paper-first-order",
           "heldout", "--n-seeds", str(n_seeds), "--workers", "1", "--no-progress",
           "--no-figure", "--no-pareto", "--out", out]
    # Ctrl-C's default action in the child even where this test runs as a background job
    # (a non-interactive shell starts those with SIGINT ignored, and children inherit it)
    proc = subprocess.Popen([sys.executable, "-m"] + [str(c) for c in cmd], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    results = out / "results.csv"
    assert wait_for(lambda: results.is_file() and len(results.read_text().splitlines()) >= 3)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    kept = list(csv.DictReader(open(results)))
    assert 2 <= len(kept) < total and all(r["status"] == "ok" for r in kept)
    res = run_module(cmd + ["--resume"], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert f"resuming: {len(kept)} of {total} episodes" in res.stdout
    assert f"{total - len(kept)} episodes in" in res.stdout
    final = list(csv.DictReader(open(results)))
    assert len(final) == total
    key = lambda r: (r["policy"], r["scenario"], r["seed"])  # noqa: E731
    by_key = {key(r): r for r in final}
    assert all(by_key[key(r)] == r for r in kept)  # the kept rows, unchanged
    assert sorted(by_key) == sorted(key(r) for r in final)
    fresh = run_module(cmd[:-1] + [tmp_path / "fresh"], tmp_path)
    assert fresh.returncode == 0
    again = list(csv.DictReader(open(tmp_path / "fresh" / "results.csv")))
    assert again == final  # resumed == uninterrupted, row for row and in order


def test_read_rows_round_trips_and_skips_a_torn_last_line(tmp_path):
    rows = ev.run_jobs([ev.Job("reference", "paper-first-order", 0)], workers=1, progress=False)
    w = ev.RowWriter(tmp_path, [])
    w.write(rows[0])
    w.fh.write("reference,heldout,3,2,5,1.5")  # a line cut by a crash
    w.fh.close()
    back = ev.read_rows(tmp_path / "results.csv")
    assert len(back) == 1
    r = back[0]
    assert r["bound_held"] is True and r["diverged"] is False and r["seed"] == 0
    assert r["rms_error"] == pytest.approx(rows[0]["rms_error"], rel=1e-5)


def test_check_config_names_the_field():
    cfg = json.loads(models.config_path(models.resolve_model("residual-ppo", 2)).read_text())
    assert models.check_config(cfg)["algo"] == "ppo"
    with pytest.raises(ValueError, match=r"^here: obs_norm.count"):
        models.check_config({**cfg, "obs_norm": {**cfg["obs_norm"], "count": float("nan")}}, "here")
    with pytest.raises(ValueError, match=r"^config: expected a JSON object"):
        models.check_config([1, 2])
    assert tr.RUN_FILES and "checkpoints" in tr.RUN_DIRS
