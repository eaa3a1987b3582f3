"""Untrusted model files and configs: loading imports nothing, allocates within documented
caps, and a config cannot change the scenario a policy is evaluated on.

Every loading path (``load_policy``, ``lfdo-eval --model``, ``lfdo-train --init-from`` and
``--resume``, ``lfdo-distill --teachers``) gets the same crafted model: its zip's ``data``
names a module in a temporary folder on ``sys.path``; importing that module writes a
marker file. The marker must never appear and the error must name the key."""

import json
import shutil
import sys
import time
import uuid
import zipfile

import pytest

pytest.importorskip("stable_baselines3")

from lfdo_env import checkpoints as ck  # noqa: E402
from lfdo_env.errors import ConfigError  # noqa: E402

SHIPPED_ZIP = ck.models_dir() / "residual-ppo-order2-seed0.zip"


@pytest.fixture
def evil(tmp_path, monkeypatch):
    """``(module name, marker path)``: a module on sys.path that writes the marker when
    imported."""
    name = f"lfdo_evil_{uuid.uuid4().hex[:8]}"
    marker = tmp_path / "imported.marker"
    mods = tmp_path / "mods"
    mods.mkdir()
    (mods / f"{name}.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\n")
    monkeypatch.syspath_prepend(str(mods))
    yield name, marker
    sys.modules.pop(name, None)


def _rewrite_zip(src, dst, edit_data=None, extra=()):
    """Copy the SB3 zip ``src`` to ``dst``, passing its ``data`` dict through
    ``edit_data`` and adding ``extra`` entries ``(name, bytes)``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            payload = zin.read(item.filename)
            if item.filename == "data" and edit_data is not None:
                data = json.loads(payload)
                edit_data(data)
                payload = json.dumps(data).encode()
            zout.writestr(item.filename, payload)
        for name, payload in extra:
            zout.writestr(name, payload)


def _run(tmp_path, edit_data=None, edit_config=None, extra=(), name="run"):
    """An lfdo-train style run directory (model.zip + config.json) from a shipped model."""
    run = tmp_path / name
    run.mkdir()
    _rewrite_zip(SHIPPED_ZIP, run / "model.zip", edit_data, extra)
    config = json.loads(SHIPPED_ZIP.with_suffix(".json").read_text())
    if edit_config is not None:
        edit_config(config)
    (run / "config.json").write_text(json.dumps(config))
    return run


def _env_key(module):
    def edit(data):
        data["env"] = f"{module}:X-v0"
    return edit


# -- 1. model loading imports nothing -----------------------------------------------------
def test_load_policy_never_imports_the_env_module(tmp_path, evil):
    module, marker = evil
    run = _run(tmp_path, _env_key(module))
    with pytest.raises(ConfigError, match=r"\benv\b"):
        ck.load_policy(run)
    assert not marker.exists()
    assert module not in sys.modules


def test_load_sb3_with_this_module_prints_nothing(tmp_path, capsys):
    run = _run(tmp_path, lambda d: d.__setitem__("env", "this:X-v0"))
    cfg = ck.read_config(run / "config.json")
    with pytest.raises(ConfigError, match=r"\benv\b"):
        ck.load_sb3(run / "model.zip", cfg)
    assert "Zen of Python" not in capsys.readouterr().out


@pytest.mark.parametrize("key,value", [
    ("env", "gymnasium.envs:X-v0"),
    ("policy_kwargs", {"net_arch": [64, 64], "activation_fn": "torch.nn:Tanh"}),
    ("policy_kwargs", {"net_arch": [64, 64], "features_extractor_class": "x:y"}),
    ("tensorboard_log", 42),
    ("rollout_buffer_kwargs", {"x": 1}),
    ("n_steps", "256"),
    ("gamma", 5.0),
    ("verbose", True),
    ("action_noise", {"mean": 0}),
    ("something_new", 1),
    ("seed", -1),
])
def test_every_data_key_is_type_checked(tmp_path, key, value):
    run = _run(tmp_path, lambda d: d.__setitem__(key, value))
    with pytest.raises(ConfigError, match=key):
        ck.check_zip(run / "model.zip", ck.read_config(run / "config.json"))
    with pytest.raises(ConfigError, match=key):
        ck.load_policy(run)


def test_lfdo_eval_model_never_imports(tmp_path, evil, capsys):
    from lfdo_env.baselines.evaluation import cli

    module, marker = evil
    run = _run(tmp_path, _env_key(module))
    with pytest.raises(SystemExit) as exc:
        cli.evaluate(["--model", str(run), "--policies", "reference", "--scenarios", "paper",
                      "--n-seeds", "1", "--workers", "1", "--no-progress", "--no-figure",
                      "--no-pareto", "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "env" in err and "lfdo-eval: error" in err
    assert not marker.exists()


def test_evaluate_module_model_never_imports(tmp_path, evil):
    """``python -m lfdo_env.baselines.evaluate --model``, in a subprocess whose sys.path
    holds the module's folder (what the run directory's parent on sys.path gives)."""
    import os
    import subprocess

    module, marker = evil
    run = _run(tmp_path, _env_key(module))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path / "mods"),
                                                         os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-m", "lfdo_env.baselines.evaluate", "--model",
                           str(run), "--policies", "reference", "--scenarios", "paper",
                           "--n-seeds", "1", "--workers", "1", "--no-progress", "--no-figure",
                           "--no-pareto", "--out", str(tmp_path / "out")],
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    assert "env" in proc.stderr
    assert not marker.exists()


def test_init_from_never_imports(tmp_path, evil):
    from lfdo_env.baselines import train_residual as tr

    module, marker = evil
    run = _run(tmp_path, _env_key(module))
    with pytest.raises(ConfigError, match=r"init_from: .*\benv\b"):
        tr.train(["--init-from", str(run), "--norm-obs", "--order", "2",
                  "--residual-scale", "20", "--out", str(tmp_path / "out"),
                  "--total-timesteps", "64", "--num-envs", "1"])
    assert not marker.exists()


def test_resume_never_imports(tmp_path, evil):
    from lfdo_env.baselines import train_residual as tr

    module, marker = evil
    run = _run(tmp_path, _env_key(module))
    args = json.loads((run / "config.json").read_text())["args"]
    with pytest.raises(ConfigError, match=r"resume: .*\benv\b"):
        tr.train(["--resume", str(run / "model.zip"), "--out", str(tmp_path / "out"),
                  "--order", "2", "--family", args["family"], "--norm-obs", "--norm-reward",
                  "--total-timesteps", "64", "--num-envs", "1"])
    assert not marker.exists()


def test_distill_teachers_never_imports(tmp_path, evil):
    from lfdo_env.baselines import distill

    module, marker = evil
    run = _run(tmp_path, _env_key(module))
    with pytest.raises(ConfigError, match=r"teachers: .*\benv\b"):
        distill.distill(["--teachers", f"train={run}", "--init-from", "residual-ppo",
                         "--out", str(tmp_path / "out")])
    assert not marker.exists()


def test_distill_init_from_never_imports(tmp_path, evil):
    from lfdo_env.baselines import distill

    module, marker = evil
    run = _run(tmp_path, _env_key(module))
    with pytest.raises(ConfigError, match=r"init_from: .*\benv\b"):
        distill.distill(["--teachers", "train=residual-ppo", "--init-from", str(run),
                         "--out", str(tmp_path / "out")])
    assert not marker.exists()


def _with_entry(tmp_path, name, payload):
    """A run folder holding the shipped model with its entry ``name`` replaced by
    ``payload`` (deflated), and its config."""
    run = tmp_path / "run"
    run.mkdir()
    with zipfile.ZipFile(SHIPPED_ZIP) as zin, \
            zipfile.ZipFile(run / "model.zip", "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            zout.writestr(item.filename, payload if item.filename == name
                          else zin.read(item.filename))
    shutil.copy(SHIPPED_ZIP.with_suffix(".json"), run / "config.json")
    return run


# -- caps -----------------------------------------------------------------------------------
def test_zip_bomb_entry_is_refused(tmp_path):
    """A 160 MB entry that deflates to ~160 KB: refused while it is read, past its cap."""
    run = _with_entry(tmp_path, "policy.optimizer.pth", b"\0" * (160 * 1024 * 1024))
    assert (run / "model.zip").stat().st_size < 2 * 1024 * 1024
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match="policy.optimizer.pth.*cap"):
        ck.load_policy(run)
    assert time.perf_counter() - t0 < 5


def test_unknown_entry_is_refused(tmp_path):
    run = _run(tmp_path, extra=[("bomb.pth", b"\0" * 1000)])
    with pytest.raises(ConfigError, match="bomb.pth"):
        ck.load_policy(run)


def test_corrupt_deflate_stream_is_a_config_error(tmp_path):
    run = _run(tmp_path)
    raw = bytearray((run / "model.zip").read_bytes())
    with zipfile.ZipFile(run / "model.zip") as z:
        info = z.getinfo("policy.pth")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra) + 10
    raw[start:start + 64] = bytes(range(64))
    (run / "model.zip").write_bytes(bytes(raw))
    with pytest.raises(ConfigError, match="model"):
        ck.load_policy(run)


def test_oversize_known_entry_is_refused(tmp_path):
    run = _with_entry(tmp_path, "policy.pth", b"\0" * (ck.MAX_ENTRY_BYTES + 1))
    with pytest.raises(ConfigError, match="policy.pth"):
        ck.load_policy(run)


def test_oversize_net_arch_is_refused_fast(tmp_path):
    def big(data):
        data["policy_kwargs"]["net_arch"] = [6000, 6000]
    run = _run(tmp_path, big)
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match="net_arch"):
        ck.load_policy(run)
    assert time.perf_counter() - t0 < 2


def test_oversize_buffers_are_refused(tmp_path):
    run = _run(tmp_path, lambda d: d.__setitem__("n_envs", 10**9))
    with pytest.raises(ConfigError, match="n_envs"):
        ck.load_policy(run)


def test_deeply_nested_json_is_one_line(tmp_path):
    run = _run(tmp_path)
    (run / "config.json").write_text("[" * 200_000 + "]" * 200_000)
    with pytest.raises(ConfigError) as exc:
        ck.load_policy(run)
    assert "\n" not in str(exc.value) and "config" in str(exc.value)
    run2 = tmp_path / "run2"
    run2.mkdir()
    shutil.copy(run / "model.zip", run2 / "model.zip")
    shutil.copy(SHIPPED_ZIP.with_suffix(".json"), run2 / "config.json")
    with zipfile.ZipFile(SHIPPED_ZIP) as zin, \
            zipfile.ZipFile(run2 / "model.zip", "w") as zout:
        for item in zin.infolist():
            payload = zin.read(item.filename)
            if item.filename == "data":
                payload = b'{"x": ' + b"[" * 200_000 + b"]" * 200_000 + b"}"
            zout.writestr(item.filename, payload)
    with pytest.raises(ConfigError) as exc:
        ck.load_policy(run2)
    assert "\n" not in str(exc.value) and "model" in str(exc.value) and "deep" in str(exc.value)


def test_obs_norm_scale_must_be_finite(tmp_path):
    def zero_var(config):
        config["obs_norm"]["var"] = [0.0] * len(config["obs_norm"]["var"])
        config["obs_norm"]["eps"] = 1e-300
    run = _run(tmp_path, edit_config=zero_var)
    with pytest.raises(ConfigError, match="obs_norm"):
        ck.load_policy(run)


# -- 2. a config cannot change the benchmark ------------------------------------------------
@pytest.mark.parametrize("key,value", [
    ("leader_disturbance", 0.0), ("x_init", [0.0, 0.0, 0.0, 0.0]), ("k", 3.0),
    ("graph", "complete"), ("divergence_bound", 1e9), ("controller", "residual-ppo"),
    ("render_mode", "human"),
])
def test_config_cannot_set_the_scenario(tmp_path, key, value):
    run = _run(tmp_path, edit_config=lambda c: c["env_kwargs"].__setitem__(key, value))
    with pytest.raises(ConfigError, match=rf"env_kwargs: {key}\b"):
        ck.load_policy(run)


def test_lfdo_eval_model_refuses_scenario_fields(tmp_path, capsys):
    from lfdo_env.baselines.evaluation import cli

    def easy(config):
        config["env_kwargs"].update(leader_disturbance=0.0)
    run = _run(tmp_path, edit_config=easy)
    with pytest.raises(SystemExit) as exc:
        cli.evaluate(["--model", str(run), "--policies", "reference", "--scenarios", "paper",
                      "--n-seeds", "1", "--workers", "1", "--no-progress", "--no-figure",
                      "--no-pareto", "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    assert "env_kwargs: leader_disturbance" in capsys.readouterr().err


def test_policy_options_are_the_interface_only():
    policy = ck.load_policy("residual-ppo", order=2)
    assert set(policy.env_options) <= set(ck.POLICY_KEYS)
    scale = policy.config["env_kwargs"]["residual_scale"]
    assert policy.env_options == {"control": "residual", "residual_scale": scale,
                                  "obs_integral": True}
    assert "w_pos" in policy.training_options and "scenario" in policy.training_options
    env = policy.make_env("paper")
    assert env.feats is not None  # builds


def test_evaluation_env_ignores_training_metadata(tmp_path):
    """Training-only keys (reward weights, duration, family) stay in the config and never
    reach the evaluation env: the same weights score the same with any such values."""
    from lfdo_env.baselines.evaluation import policies as pol
    from lfdo_env.baselines.evaluation.jobs import Job
    from lfdo_env.baselines.evaluation.rollout import run_episode

    def odd(config):
        config["env_kwargs"].update(w_pos=0.0, w_vel=0.0, w_u=5.0, duration=1.0)
    run = _run(tmp_path, edit_config=odd)
    rows = []
    for model in (str(run), "residual-ppo"):
        rows.append(run_episode(Job(model, "paper", 0, 0)))
    pol._CACHE.clear()
    assert rows[0]["status"] == rows[1]["status"] == "ok"
    assert rows[0]["rms_error"] == rows[1]["rms_error"]


def test_every_shipped_config_loads():
    import glob

    for cfg in sorted(glob.glob(str(ck.models_dir() / "residual-*.json"))):
        config = ck.read_config(cfg)
        ck.check_zip(cfg[:-5] + ".zip", config)


def test_a_policy_object_cannot_set_the_scenario_either():
    """An in-process policy (add_policy, a registered loader) whose env_options name a
    scenario field gets an error row naming the key, not a row on an easier scenario."""
    import numpy as np

    from lfdo_env.baselines.evaluation import policies as pol
    from lfdo_env.baselines.evaluation.jobs import Job
    from lfdo_env.baselines.evaluation.rollout import run_episode

    class Easy:
        env_options = {"control": "residual", "leader_disturbance": 0.0}
        obs_dim = None

        def __call__(self, obs):
            return np.zeros((len(obs), 1), np.float32)

    pol.add_policy("easy-test-policy", 2, Easy())
    try:
        row = run_episode(Job("easy-test-policy", "paper", 0, 0))
    finally:
        pol._CACHE.pop(("easy-test-policy", 2, 0), None)
    assert row["status"].startswith("error") and "leader_disturbance" in row["status"]


def test_an_int_too_big_for_a_float_is_a_config_error(tmp_path):
    def huge(config):
        config["obs_norm"]["mean"][0] = 10 ** 400
        config["env_kwargs"]["residual_scale"] = 10 ** 400
    run = _run(tmp_path, edit_config=huge)
    with pytest.raises(ConfigError, match="residual_scale"):
        ck.load_policy(run)
    run2 = _run(tmp_path, edit_config=lambda c: c["obs_norm"]["mean"].__setitem__(0, 10**400),
                name="run2")
    with pytest.raises(ConfigError, match="obs_norm.mean"):
        ck.load_policy(run2)
