"""lfdo-eval and lfdo-sweep on a real two-node Ray cluster started here (``ray start --head``
and a second ``ray start --address``, one CPU each, their own temporary directories), torn
down by the process sessions this module started (never ``ray stop``: other Ray clusters
on the machine are left alone). Skipped where Ray is not installed or ``ray start`` cannot
run; .ci/run runs it in the sweep venv."""

import csv
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

pytest.importorskip("ray", reason="needs Ray (the sweep extra; CI: its own venv)")
pytest.importorskip("rliable", reason="needs rliable (the eval extra)")

from lfdo_env.baselines import evaluate as ev  # noqa: E402
from lfdo_env.baselines import raycluster as rc  # noqa: E402

slow = [pytest.mark.integration, pytest.mark.slow]


def marked(fn):
    """A test that starts the cluster or trains: integration and slow."""
    for m in slow:
        fn = m(fn)
    return fn


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _session_pids(sid: int) -> list:
    """The processes of session ``sid`` (each ``ray start --block`` leads its own)."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                fields = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == sid:
                out.append(int(d))
    return out


def _stop(procs: list) -> None:
    """SIGTERM to each ``ray start --block`` (it stops its node's processes), then SIGKILL
    to whatever of their sessions is left after 10 s."""
    for p in reversed(procs):
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_session_pids(p.pid) for p in procs):
        time.sleep(0.2)
    for p in procs:
        for pid in _session_pids(p.pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass


def _alive_nodes(address: str) -> int:
    import ray

    ray.init(address=address, log_to_driver=False)
    try:
        return sum(1 for n in ray.nodes() if n["Alive"])
    finally:
        ray.shutdown()


@pytest.fixture(scope="module")
def cluster():
    """``(address, [head, worker] Popen)`` of a two-node local cluster, one CPU per node."""
    ray_cli = Path(sys.executable).with_name("ray")
    if not ray_cli.is_file():
        ray_cli = shutil.which("ray")
        if ray_cli is None:
            pytest.skip("no `ray` command beside this Python (Ray's CLI)")
    port = _free_port()
    address = f"127.0.0.1:{port}"
    dirs = [tempfile.mkdtemp(prefix="lfdo-ray-", dir="/tmp") for _ in range(2)]  # short: sockets
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    common = ["--num-cpus=1", "--node-ip-address=127.0.0.1", "--disable-usage-stats",
              "--object-store-memory=100000000", "--block"]
    cmds = [[str(ray_cli), "start", "--head", f"--port={port}", "--include-dashboard=false",
             f"--temp-dir={dirs[0]}"] + common,
            [str(ray_cli), "start", f"--address={address}", f"--temp-dir={dirs[1]}"] + common]
    procs = []
    try:
        for k, cmd in enumerate(cmds):
            log = open(Path(dirs[k]) / "start.log", "w")
            procs.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                          start_new_session=True))
            deadline = time.monotonic() + 60
            text = ""
            while "block forever" not in text:
                text = (Path(dirs[k]) / "start.log").read_text(errors="replace")
                if procs[-1].poll() is not None or time.monotonic() > deadline:
                    pytest.skip(f"`ray start` cannot run here: {text[-800:]}")
                time.sleep(0.3)
        deadline = time.monotonic() + 60
        while _alive_nodes(address) < 2:
            if time.monotonic() > deadline:
                pytest.skip("the second Ray node did not join the head in 60 s")
            time.sleep(1)
        yield address, procs
    finally:
        _stop(procs)
        for d in dirs:
            shutil.rmtree(d, ignore_errors=True)


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@marked
def test_lfdo_eval_on_two_nodes_equals_the_local_run(cluster, tmp_path, monkeypatch, capsys):
    """Both nodes run episodes, each worker holds one CPU with one thread, a --workers
    larger than the cluster is cut to it, the --model file is shipped as bytes (it is gone
    from every disk before the workers start), and results.csv and pareto.csv equal the
    local run's."""
    from lfdo_env.checkpoints import config_path, resolve_model

    address, _ = cluster
    shipped = resolve_model("residual-ppo", 2, 0)
    model_dir = tmp_path / "mine"
    model_dir.mkdir()
    shutil.copy(shipped, model_dir / "model.zip")
    shutil.copy(config_path(shipped), model_dir / "config.json")
    model = str(model_dir / "model.zip")
    common = ["--policies", "reference", "--model", model, "--scenarios", "paper", "heldout",
              "--n-seeds", "2", "--no-progress", "--no-figure"]
    ev.evaluate(common + ["--workers", "1", "--out", str(tmp_path / "local")])
    capsys.readouterr()

    real = rc.model_payloads

    def read_then_hide(jobs):  # the driver reads the bytes; then no node can see the path
        got = real(jobs)
        shutil.move(str(model_dir), str(tmp_path / "hidden"))
        return got

    monkeypatch.setattr(rc, "model_payloads", read_then_hide)
    ev.evaluate(common + ["--workers", "8", "--ray", address, "--out", str(tmp_path / "ray")])
    err = capsys.readouterr().err
    assert not model_dir.exists()
    local, on_ray = _rows(tmp_path / "local" / "results.csv"), _rows(tmp_path / "ray" /
                                                                      "results.csv")
    assert on_ray == local and len(local) == 6
    assert {r["status"] for r in local} == {"ok"}
    assert {r["policy"] for r in local} == {"reference", "mine"}  # the run folder labels it
    assert _rows(tmp_path / "ray" / "pareto.csv") == _rows(tmp_path / "local" / "pareto.csv")
    assert "6 workers requested (--workers, at most one per episode) but the Ray cluster " \
        "has 2 worker slots" in err  # no ValueError from a pool larger than the cluster
    assert sorted(rc.last_run) == sorted(ev.row_key(r) for r in local)  # every episode's node
    assert len(set(rc.last_run.values())) == 2  # both nodes did work
    assert len(rc.last_workers) == 2 and len({w["node"] for w in rc.last_workers}) == 2
    for w in rc.last_workers:
        assert w["threads"]["numba"] == 1 and w["threads"]["torch"] == 1
        assert all(w["threads"][v] == "1" for v in rc.THREAD_VARS)
    assert "episodes on 2 nodes" in err


@marked
def test_a_node_with_another_lfdo_env_is_one_line_before_any_episode(cluster, monkeypatch):
    """The workers report their lfdo_env version; one that differs from the driver's ends
    the run with a ConfigError naming the node, before any episode runs."""
    import lfdo_env
    from lfdo_env.errors import ConfigError

    address, _ = cluster
    monkeypatch.setattr(lfdo_env, "__version__", "0.0.0-driver")
    taken = []
    with pytest.raises(ConfigError, match=r"^ray: node \S+ runs lfdo_env .*, the driver "
                                          r"0\.0\.0-driver; install the same version"):
        rc.run_on_ray(address, 0, [(ev.Job("reference", "paper", 0),)], taken.append)
    assert taken == []


@marked
def test_a_sweep_run_folder_comes_back_from_a_node_without_the_out(cluster, tmp_path):
    """A node that cannot see --out (its marker holds another token: what a node without
    the file sees) is reported in the warning, trains in a folder of its own and sends the
    run folder back to --out/trials/<name>/ on the driver's side."""
    import ray

    address, _ = cluster
    out = tmp_path / "sweep"
    (out / "trials").mkdir(parents=True)
    ray.init(address=address, log_to_driver=False)
    try:
        assert rc.check_sweep_storage(ray, out) == 0  # one machine: both nodes see --out
        token = rc.sweep_token(out)
        unseen, alive = rc.unseen_nodes(ray, out, token + "-elsewhere")
        assert len(unseen) == alive == 2
        warning = rc.storage_warning(len(unseen), alive, out, None)
        assert "2 of 2 Ray nodes cannot see --out" in warning and "--storage URI" in warning

        @ray.remote(num_cpus=1)
        def fake_trial(p):
            p = dict(p, token=p["token"] + "-elsewhere")  # this node "lacks" the marker...
            folder = rc.trial_folder(p)
            (folder / "checkpoints").mkdir(parents=True, exist_ok=True)
            (folder / "model.zip").write_bytes(b"weights")
            (folder / "checkpoints" / "ckpt_8_steps.zip").write_bytes(b"ckpt")
            p["token"] = token  # ...and sends it to the driver's collector
            return str(folder), rc.bring_back(p, folder)

        run_dir = out.resolve() / "trials" / "seed=0"
        folder, stayed = ray.get(fake_trial.remote({"run_dir": str(run_dir), "token": token}))
        assert stayed is None and Path(folder) != run_dir
        assert (run_dir / "model.zip").read_bytes() == b"weights"
        assert (run_dir / "checkpoints" / "ckpt_8_steps.zip").read_bytes() == b"ckpt"
        shutil.rmtree(folder, ignore_errors=True)
        # no collector for this token: the trial says where its folder stayed
        gone = {"run_dir": str(run_dir.parent / "seed=1"), "token": "0" * 16}
        Path(folder).mkdir(parents=True)
        (Path(folder) / "model.zip").write_bytes(b"x")
        where = rc.bring_back(gone, Path(folder))
        assert where.startswith(f"{socket.gethostname()}:{folder} (not brought back")
        shutil.rmtree(folder, ignore_errors=True)
    finally:
        ray.shutdown()


@marked
def test_lfdo_sweep_on_the_cluster_keeps_tune_state_in_storage(cluster, tmp_path):
    """``lfdo-sweep --address --storage PATH``: Tune's experiment state goes to --storage
    (not --out/tune), trials.csv is written, and no warning where every node sees --out."""
    address, _ = cluster
    out, storage = tmp_path / "c", tmp_path / "store"
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    res = subprocess.run([sys.executable, "-m", "lfdo_env.baselines.sweep", "--classical",
                          "--order", "2", "--designs", "adrc", "--families", "--n-seeds", "2",
                          "--trials", "1", "1", "1", "--address", address,
                          "--storage", str(storage), "--out", str(out),
                          "--json", str(tmp_path / "tuned.json")], cwd=tmp_path,
                         capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "cannot see --out" not in res.stderr
    assert (storage / "adrc-o2-train").is_dir() and not (out / "tune").exists()
    rows = _rows(out / "trials.csv")
    assert rows and all(r["design"] == "adrc" and r["order"] == "2" for r in rows)


@marked
def test_a_resumed_sweep_trial_keeps_no_curve_rows_of_the_killed_segment(tiny_model, tmp_path,
                                                                         monkeypatch):
    """A trial killed after its 800-step checkpoint (its curve went on to 1200 and a torn
    line; no model.zip), run again by lfdo-sweep's trainable: it resumes from the
    checkpoint and training_curve.csv never goes backwards."""
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    from conftest import TINY_TRAIN
    from lfdo_env.baselines import sweep

    run = tmp_path / "trials" / "seed=0"
    shutil.copytree(tiny_model, run)
    for f in ("model.zip", "config.json", "checkpoints/ckpt_1200_steps.zip",
              "checkpoints/ckpt_1200_steps.json"):
        (run / f).unlink(missing_ok=True)
    curve = run / "training_curve.csv"
    before = [int(line.split(",")[0]) for line in curve.read_text().splitlines()[1:]]
    assert max(before) > 800
    with open(curve, "a") as fh:
        fh.write(f"{max(before) + 100},-0.5")
    reports = []
    monkeypatch.setattr(sweep, "_report", reports.append)
    sweep.train_trial({"trial": {"name": "seed=0", "run_dir": str(run), "val_episodes": 1,
                                 "argv": TINY_TRAIN + ["--total-timesteps", "1200",
                                                       "--checkpoint-freq", "0"]}})
    after = [int(line.split(",")[0]) for line in curve.read_text().splitlines()[1:]]
    assert after == sorted(after) and after[-1] > 800
    assert [s for s in after if s <= 800] == [s for s in before if s <= 800]
    cfg = __import__("json").loads((run / "config.json").read_text())
    assert cfg["resumed_from_steps"] == 800 and cfg["follower_steps"] >= 1200
    assert reports[-1]["trained"] == 1 and "run_dir" not in reports[-1]


def test_sweep_storage_and_token_defaults_keep_todays_sweep(tmp_path):
    """Without --address and --storage: Tune's state in --out/tune, trials without a token,
    each trial's folder --out/trials/<name> as before. With --address: the trial goes to
    --out/trials/<name> only on a node that sees --out's marker."""
    from lfdo_env.baselines import sweep
    from lfdo_env.checkpoints import atomic_write_text

    out = tmp_path / "o"
    args = sweep.parse_args(["--smoke", "--out", str(out)])
    sweep.validate(args)
    assert args.storage is None and sweep._storage(args) is None
    trials = sweep.training_trials(args)
    assert trials and all("token" not in t for t in trials)
    assert all(rc.trial_folder(t) == Path(t["run_dir"]) for t in trials)
    args = sweep.parse_args(["--smoke", "--out", str(out), "--address", "127.0.0.1:1",
                             "--storage", "rel/store"])
    sweep.validate(args)
    assert sweep._storage(args) == str(Path("rel/store").resolve())
    t = sweep.training_trials(args)[0]
    assert t["token"] == rc.sweep_token(out)
    assert rc.trial_folder(t) != Path(t["run_dir"])  # no marker: not the driver's --out
    out.mkdir(exist_ok=True)
    atomic_write_text(out / rc.MARKER, t["token"])
    assert rc.trial_folder(t) == Path(t["run_dir"])


def test_an_empty_storage_is_one_line(tmp_path):
    res = subprocess.run([sys.executable, "-m", "lfdo_env.baselines.sweep", "--smoke",
                          "--storage", " ", "--out", str(tmp_path / "o")], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "lfdo-sweep: error: storage: --storage is empty; expected a URI (s3://...) or a path"]
