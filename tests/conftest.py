"""Shared fixtures: running the console scripts as subprocesses, one tiny trained run, and
small batches on the threaded kernel."""

import os
import shutil
import subprocess
import sys
import time

import pytest

TINY_TRAIN = ["--num-envs", "2", "--n-steps", "40", "--batch-size", "100", "--n-epochs", "1",
              "--duration", "2.0", "--no-progress-bar", "--warmup-steps", "0"]
"""Options of a tiny lfdo-train run (2 envs x 5 followers, 2-s episodes; no critic
warm-up, so that its policy moves off the zero residual from the first update)."""


def _order(item) -> tuple:
    slow = item.get_closest_marker("slow")
    return (slow is None, -(slow.kwargs.get("minutes", 0) if slow else 0))


def pytest_collection_modifyitems(config, items):
    """Longest first: the tests marked ``slow(minutes=M)`` by decreasing M, then the other
    ``slow`` ones, then the rest, each group in collection order. Under ``-n 2``
    pytest-xdist hands tests out in this order, and a several-minute test (the whole main
    job in tests/test_readme.py) that starts last keeps one worker busy alone at the end.
    The selection and each test are unchanged."""
    items.sort(key=_order)  # stable


@pytest.fixture(autouse=True)
def _scratch_cwd(tmp_path_factory, monkeypatch):
    """Every test runs in a fresh empty working directory of its own: a test that reaches a
    relative path (lfdo-eval's default ``--out results``, a relative ``--json``) neither
    depends on nor writes into the directory pytest was started in (after the README's
    ``lfdo-eval``, ``results/`` is the user's, not empty). Repository files are read
    through paths built from ``__file__``; subprocesses name their ``cwd``."""
    monkeypatch.chdir(tmp_path_factory.mktemp("cwd"))


def load_script(relpath: str):
    """The repository script ``relpath`` (e.g. ``examples/saturation_calibration.py``),
    imported from its file as a module of its stem's name."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / relpath
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run_module(args, cwd, timeout=600):
    """``python -m <args>`` in ``cwd``; the CompletedProcess (text output captured)."""
    return subprocess.run([sys.executable, "-m"] + [str(a) for a in args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory):
    """A finished tiny lfdo-train run directory (model, config, curve, checkpoints)."""
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    out = tmp_path_factory.mktemp("train") / "tiny"
    res = run_module(["lfdo_env.baselines.train_residual", "--total-timesteps", "1200",
                      "--checkpoint-freq", "400", "--out", out] + TINY_TRAIN, out.parent)
    assert res.returncode == 0, res.stderr[-2000:]
    return out


SMALL_THREADED = 36
"""Follower slots from which the ``small_batches_threaded`` fixture runs batches threaded."""


@pytest.fixture
def small_batches_threaded(monkeypatch):
    """Batches of SMALL_THREADED or more follower slots (environments x followers) run on
    numba's threads, instead of from kernel.PARALLEL_MIN_WORK (1280) on: small test
    batches then exercise the threaded kernel (a single env still runs serially)."""
    from lfdo_env.core import kernel as kn

    monkeypatch.setattr(kn, "PARALLEL_MIN_WORK", SMALL_THREADED)
    return SMALL_THREADED


# Dropping these capabilities makes root obey file permissions (root ignores them).
NO_DAC = "-dac_override,-dac_read_search"


def as_unprivileged(cmd):
    """``cmd`` so that file permissions apply to it (they do not to root)."""
    if os.geteuid() != 0:
        return cmd
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        pytest.skip("running as root without setpriv: cannot make a directory read-only")
    wrapped = [setpriv, "--bounding-set", NO_DAC, "--inh-caps", NO_DAC, "--"] + cmd
    probe = subprocess.run(wrapped[:-len(cmd)] + ["true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip(f"setpriv cannot drop capabilities here: {probe.stderr.decode()[:200]}")
    return wrapped


def wait_for(predicate, timeout=120.0):
    """Poll ``predicate`` every 50 ms until it is true (True) or ``timeout`` s pass (False)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False
