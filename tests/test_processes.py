"""lfdo_env in other processes: read-only installs (no numba cache) and fork.

Both run in a fresh interpreter, as a user's program would: the numba decisions of
``lfdo_env.core._jit`` are taken once per process, at import.
"""

import json
import os
import shutil
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import lfdo_env
from conftest import as_unprivileged
from lfdo_env.core import _jit

PKG = Path(lfdo_env.__file__).resolve().parent


def _env(**extra):
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME", "NUMBA_THREADING_LAYER",
                        "PYTHONPATH")}
    env.update(extra)
    return env




def _read_only_tree(path: Path) -> None:
    for root, dirs, files in os.walk(path):
        for name in dirs + files + ["."]:
            p = os.path.join(root, name)
            os.chmod(p, os.stat(p).st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))


def _writable_tree(path: Path) -> None:
    for root, dirs, files in os.walk(path):
        for name in dirs + files + ["."]:
            p = os.path.join(root, name)
            os.chmod(p, os.stat(p).st_mode | stat.S_IWUSR)


@pytest.mark.integration  # as root, runs setpriv to drop the capabilities
def test_import_from_a_read_only_install_falls_back_to_no_cache(tmp_path):
    """No writable cache location (read-only package and HOME, NUMBA_CACHE_DIR unset):
    numba's cache=True would raise "cannot cache function ..." at import; instead the
    kernels compile uncached, with exactly one CacheWarning, and they run."""
    site = tmp_path / "site"
    home = tmp_path / "home"
    home.mkdir()
    shutil.copytree(PKG, site / "lfdo_env", ignore=shutil.ignore_patterns("__pycache__"))
    _read_only_tree(site)
    _read_only_tree(home)
    script = textwrap.dedent("""
        import warnings
        warnings.simplefilter("always")
        with warnings.catch_warnings(record=True) as caught:
            import lfdo_env
            from lfdo_env.core import _jit, observers as ob
        ours = [w for w in caught if issubclass(w.category, _jit.CacheWarning)]
        print("FILE", lfdo_env.__file__)
        print("WARNINGS", len(ours), "cannot cache function" in str(ours[0].message))
        print("CACHED", _jit.cache_enabled())
        print("SGN", ob.sgn(-2.0), ob.sgn(0.0), ob.sgn(3.0))
    """)
    try:
        res = subprocess.run(
            as_unprivileged([sys.executable, "-c", script]), capture_output=True, text=True,
            timeout=300, cwd=tmp_path,
            env=_env(HOME=str(home), PYTHONPATH=str(site), PYTHONDONTWRITEBYTECODE="1"))
    finally:
        _writable_tree(tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    lines = dict(line.split(" ", 1) for line in res.stdout.splitlines())
    assert lines["FILE"] == str(site / "lfdo_env" / "__init__.py")  # the read-only copy
    assert lines["WARNINGS"] == "1 True"
    assert lines["CACHED"] == "False"
    assert lines["SGN"] == "-1.0 0.0 1.0"
    assert not (site / "lfdo_env" / "core" / "__pycache__").exists()


STALE_SCRIPT = textwrap.dedent("""
    import sys
    import lfdo_env
    from lfdo_env.core import _jit, kernel as kn
    assert lfdo_env.__file__.startswith(sys.argv[1]), lfdo_env.__file__
    print("NEEDS", _jit.needs_compile(kn.advance_serial))
    if sys.argv[2] == "run":
        lfdo_env.simulate("paper", duration=0.5)
""")


@pytest.mark.slow
@pytest.mark.compiles
def test_editing_any_kernel_source_makes_every_cached_kernel_stale(tmp_path):
    """A cached kernel holds the machine code of the kernels it calls, which live in other
    files: an edit of the observers (not of kernel.py) must recompile the entry point."""
    site = tmp_path / "site"
    shutil.copytree(PKG, site / "lfdo_env", ignore=shutil.ignore_patterns("__pycache__"))
    env = _env(PYTHONPATH=str(site), NUMBA_CACHE_DIR=str(tmp_path / "cache"))

    def needs(mode):
        res = subprocess.run([sys.executable, "-c", STALE_SCRIPT, str(site), mode],
                             capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path)
        assert res.returncode == 0, res.stderr[-3000:]
        return res.stdout.split()[-1]

    assert needs("run") == "True"  # an empty cache: compiles, and caches
    assert needs("check") == "False"  # cached
    with open(site / "lfdo_env" / "core" / "observers.py", "a") as f:
        f.write("\n# an edit\n")
    assert needs("check") == "True"


VARIANTS_SCRIPT = textwrap.dedent("""
    import numpy as np
    import lfdo_env as L
    from lfdo_env.core import kernel as kn
    from lfdo_env.core.system import Batch, instantiate

    b = Batch([instantiate(L.get_scenario("paper"))] * 4)
    kn.advance_serial(b.sys)
    kn.advance_parallel(b.sys)  # same source and closure as advance_serial, parallel=True
    print("HITS", sum(kn.advance_parallel.stats.cache_hits.values()))
    print("ENTRIES", len(kn.advance_parallel._cache._cache_file._load_index()))
    variants = [kn.advance_serial, kn.advance_parallel, kn.advance_serial_axes,
                kn.advance_parallel_axes, kn.observe, kn.observe_axes]
    print("FILES", len({k._cache._cache_file._index_path for k in variants}))
""")


@pytest.mark.slow
@pytest.mark.compiles
def test_variants_of_one_factory_get_cache_files_of_their_own(tmp_path):
    """The batch entry points come from one factory (paper or axes, serial or threaded)
    and differ in their closure or in ``parallel=`` only: each has its own cache file
    (its own name, :func:`lfdo_env.core._jit._name_variant`), and the threaded one loads
    its own machine code from it, not the serial one's (which ran on one thread)."""
    env = _env(NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    for _ in range(2):  # a cold cache, then a warm one
        res = subprocess.run([sys.executable, "-c", VARIANTS_SCRIPT], capture_output=True,
                             text=True, timeout=600, env=env)
        assert res.returncode == 0, res.stderr[-3000:]
        lines = dict(line.split(" ", 1) for line in res.stdout.splitlines())
        assert lines["ENTRIES"] == "1" and lines["FILES"] == "6", lines
    assert lines["HITS"] == "1"  # the warm run loads its own


ONE_FAMILY_SCRIPT = textwrap.dedent("""
    import sys
    import numpy as np
    from lfdo_env.envs.batched import BatchedEnv

    benv = BatchedEnv("paper", num_envs=2, seed=7, family=sys.argv[1], duration=1.0)
    benv.reset()
    benv.step(np.zeros((2, benv.n, 1)))
""")

BOTH_SCRIPT = textwrap.dedent("""
    import numpy as np
    from lfdo_env.envs import fastdraw as fd
    from lfdo_env.envs.batched import BatchedEnv

    benv = BatchedEnv("paper", num_envs=2, seed=7, family="noisy", duration=1.0)
    benv.reset()
    b = benv.batch
    print("RESET", float(np.abs(b.nz).sum()))
    for name in ("_observe_paper", "_observe_axes"):
        b.nz[...] = 0.0
        getattr(fd, name)(b.sys, np.arange(2, dtype=np.int64))
        print(name, float(np.abs(b.nz).sum()))
""")


@pytest.mark.slow
@pytest.mark.compiles
def test_kernels_cached_by_two_processes_link_to_their_own_variants(tmp_path):
    """One process caches the paper's kernels (a clean family), a second the axes' (a
    noisy one), a third loads both. Under numba's names the two variants of each factory
    were one symbol, and the third process ran one variant's code for both: fastdraw's
    reset observed noisy environments without drawing their noise (or clean ones with
    it), which CI's reference-normalised rewards caught (-1 +- 2% per step). Each variant
    now links to its own code: the paper's observation draws no noise, the axes' does."""
    env = _env(NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    for family in ("train", "noisy"):
        res = subprocess.run([sys.executable, "-c", ONE_FAMILY_SCRIPT, family],
                             capture_output=True, text=True, timeout=600, env=env)
        assert res.returncode == 0, res.stderr[-3000:]
    res = subprocess.run([sys.executable, "-c", BOTH_SCRIPT], capture_output=True, text=True,
                         timeout=600, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    out = {k: float(v) for k, v in (line.split() for line in res.stdout.splitlines())}
    assert out["RESET"] > 0 and out["_observe_axes"] == out["RESET"], out
    assert out["_observe_paper"] == 0.0, out


THREADS_SCRIPT = textwrap.dedent("""
    import threading
    import numpy as np
    import lfdo_env as L
    from lfdo_env.core import kernel as kn
    from lfdo_env.core.system import Batch, instantiate

    sc = L.get_scenario("paper")
    make = lambda: Batch([instantiate(sc, np.random.default_rng(e)) for e in range(300)])
    print("THREADED", kn.threaded_batch(300, 5))
    ref = make()
    for _ in range(200):
        ref.step()
    seen, out = [], {}
    original = kn._call

    def spy(fn, s_, entries):  # what each threaded call finds: the lock held
        seen.append(kn.PARALLEL_LOCK.locked())
        original(fn, s_, entries)

    kn._call = spy

    def work(k):
        b = make()
        for _ in range(200):
            b.step()
        out[k] = b.y.copy()

    ts = [threading.Thread(target=work, args=(k,)) for k in range(2)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    print("LOCKED", len(seen) == 400 and all(seen))
    print("EQUAL", all(np.array_equal(out[k], ref.y) for k in range(2)))
""")


def test_two_threads_stepping_threaded_batches_do_not_abort():
    """numba's workqueue layer aborts the process on concurrent parallel kernels from two
    Python threads; every threaded step holds kernel.PARALLEL_LOCK, so both threads finish
    with the results of a lone run."""
    import lfdo_env.core.kernel as kn

    if kn.usable_cpus() < 2:
        pytest.skip("one CPU: batches never run on threads")
    res = subprocess.run([sys.executable, "-c", THREADS_SCRIPT], capture_output=True,
                         text=True, timeout=600, env=_env())
    assert res.returncode == 0, res.stderr[-3000:]
    lines = dict(line.split(" ", 1) for line in res.stdout.splitlines())
    assert lines == {"THREADED": "True", "LOCKED": "True", "EQUAL": "True"}


FORK_SCRIPT = textwrap.dedent("""
    import multiprocessing as mp
    import numba
    import numpy as np
    import lfdo_env as L
    from lfdo_env.core import kernel as kn, signals as sg
    from lfdo_env.core.system import Batch, instantiate

    SC = L.get_scenario("paper", duration=2.0, leader_input=sg.smooth_random(0.5),
                        follower_disturbances=sg.smooth_random(0.2))
    E = 64

    def threaded(seed):
        # runs on numba's threads (PARALLEL_MIN_WORK is set below)
        batch = Batch([instantiate(SC, np.random.default_rng(seed + e)) for e in range(E)])
        for _ in range(10):
            batch.step()
        return batch.y.copy()

    def serial(seed):
        out = []
        for e in range(E):
            one = Batch([instantiate(SC, np.random.default_rng(seed + e))])
            for _ in range(10):
                one.step()
            out.append(one.y[0].copy())
        return np.stack(out)

    if __name__ == "__main__":
        kn.PARALLEL_MIN_WORK = 64  # so that this small batch runs on the threads
        assert kn.threaded_batch(E, SC.n)
        parent = threaded(0)  # the parent has used numba's threads before it forks
        print("LAYER", numba.threading_layer())
        with mp.get_context("fork").Pool(2) as pool:
            kids = pool.map_async(threaded, [100, 200]).get(timeout=120)
        assert np.array_equal(parent, serial(0))
        for seed, y in zip((100, 200), kids):
            assert np.array_equal(y, serial(seed)), seed
        assert not np.array_equal(kids[0], kids[1])
        print("OK")
""")


@pytest.mark.skipif(sys.platform == "win32", reason="no fork on Windows")
@pytest.mark.slow
def test_fork_pool_after_a_threaded_batch(tmp_path):
    """A fork Pool after the parent ran a threaded batch: the children are not killed
    (GNU OpenMP would be), the map does not hang, and their threaded batches equal the
    serial loop bit for bit."""
    (tmp_path / "fork_pool.py").write_text(FORK_SCRIPT)
    try:
        res = subprocess.run([sys.executable, "fork_pool.py"], capture_output=True, text=True,
                             timeout=240, cwd=tmp_path, env=_env())
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"fork pool hung: {exc}")
    assert res.returncode == 0, (res.stdout + res.stderr)[-3000:]
    assert "fork() called" not in res.stderr
    assert res.stdout.split() == ["LAYER", res.stdout.split()[1], "OK"]
    assert res.stdout.split()[1] in ("workqueue", "tbb")


def test_set_threads_leaves_results_unchanged_and_checks_its_argument():
    import lfdo_env as L
    from lfdo_env.core import kernel as kn
    from lfdo_env.core.system import Batch, instantiate

    sc = L.get_scenario("paper", duration=1.0)
    rng = np.random.default_rng(0)
    insts = [instantiate(L.get_scenario("paper", x_init=rng.uniform(-3, 3, 6))) for _ in range(40)]
    before = kn.threads()
    try:
        outs = []
        for n in (1, before):
            kn.set_threads(n)
            b = Batch(insts)
            for _ in range(sc.n_steps):
                b.step()
            outs.append(b.y.copy())
        np.testing.assert_array_equal(outs[0], outs[1])
        assert 1 <= kn.threads() <= kn.usable_cpus() or "NUMBA_NUM_THREADS" in os.environ
        for bad in (0, True, 2.5, 10**6):
            with pytest.raises(ValueError, match="^num_threads"):
                L.set_threads(bad)
    finally:
        kn.set_threads(before)


@pytest.mark.slow
@pytest.mark.compiles
def test_first_use_says_it_compiles_once_and_a_cached_start_is_silent(tmp_path):
    code = ("import lfdo_env as L; env = L.make_env('paper', duration=0.1); env.reset(seed=0); "
            "env.step({a: env.action_space(a).sample() for a in env.agents})")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("NUMBA_DISABLE_JIT", None)
    runs = [subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                           timeout=600) for _ in range(2)]
    assert all(r.returncode == 0 for r in runs), runs[0].stderr[-2000:]
    said = [line for line in runs[0].stderr.splitlines() if "compiling" in line]
    assert said == ["lfdo_env: compiling the simulation kernels with numba (a few seconds, "
                    "once per install)"]
    assert "compiling" not in runs[1].stderr


OPT_PROBE = """
import json
import numba
from numba.core import config, event

seen = []


class Probe(event.Listener):
    def on_start(self, e):
        d = e.data.get("dispatcher")
        seen.append((getattr(d, "__module__", "") or "", int(config.OPT)))

    def on_end(self, e):
        pass


event.register("numba:compile", Probe())
before = int(config.OPT)
import lfdo_env as L
from lfdo_env.core import _jit
env = L.make_env("paper", duration=0.1)
env.reset(seed=0)
env.step({a: env.action_space(a).sample() for a in env.agents})
theirs = numba.njit(lambda x: x + 1)
theirs(1)
print(json.dumps({"before": before, "after": int(config.OPT), "level": _jit.OPT_LEVEL,
                  "seen": seen}))
"""


@pytest.mark.slow
@pytest.mark.compiles
def test_kernels_compile_at_their_opt_level_and_leave_numbas_setting_alone(tmp_path):
    """Our kernels compile at _jit.OPT_LEVEL; numba's process-wide OPT is restored after
    them, and a user's function compiled afterwards sees numba's own level."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("NUMBA_DISABLE_JIT", None)
    env.pop("NUMBA_OPT", None)
    res = subprocess.run([sys.executable, "-c", OPT_PROBE], env=env, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    ours = [lvl for mod, lvl in out["seen"] if mod.startswith("lfdo_env.")]
    theirs = [lvl for mod, lvl in out["seen"] if mod == "__main__"]
    assert len(ours) >= 5 and set(ours) == {out["level"]}, out["seen"]
    assert out["level"] < out["before"] == 3
    assert theirs == [out["before"]] and out["after"] == out["before"]


def test_numba_disable_jit_runs_the_same_model_in_python():
    """NUMBA_DISABLE_JIT=1 (numba's debugging switch: every kernel runs as Python) works
    and gives the compiled kernels' numbers."""
    code = ("import json, numpy as np, lfdo_env as L; "
            "tr = L.simulate('paper', duration=0.5); "
            "env = L.make_env('paper', duration=0.2); env.reset(seed=0); "
            "_, r, *_ = env.step({a: np.full(1, 0.3, np.float32) for a in env.agents}); "
            "print(json.dumps([tr.x[-1].ravel().tolist(), [float(v) for v in r.values()]]))")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    x, rew = json.loads(res.stdout.strip().splitlines()[-1])
    tr = lfdo_env.simulate("paper", duration=0.5)
    ref = lfdo_env.make_env("paper", duration=0.2)
    ref.reset(seed=0)
    _, r, *_ = ref.step({a: np.full(1, 0.3, np.float32) for a in ref.agents})
    np.testing.assert_allclose(x, tr.x[-1].ravel(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rew, list(r.values()), rtol=1e-12, atol=1e-12)


LAYER_SCRIPT = textwrap.dedent("""
    import numba
    import numpy as np
    from numba import njit, prange

    import lfdo_env  # noqa: F401  (chooses the layer, loads pip's TBB)

    @njit(parallel=True)
    def inc(a):
        for i in prange(a.shape[0]):
            a[i] += 1.0

    inc(np.zeros(8))
    print(numba.threading_layer())
""")


@pytest.mark.skipif(_jit.pip_tbb_path() is None,
                    reason="PyPI's tbb is not installed here (the [fast] extra, Linux x86_64)")
def test_pip_tbb_is_the_threading_layer():
    """With the [fast] extra's tbb wheel (its library in <prefix>/lib, off a venv's loader
    path), lfdo_env's threaded batches run on TBB, not on the workqueue fallback; a user's
    choice of layer still wins."""
    res = subprocess.run([sys.executable, "-c", LAYER_SCRIPT], capture_output=True, text=True,
                         timeout=120, env=_env())
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split()[-1] == "tbb"
    res = subprocess.run([sys.executable, "-c", LAYER_SCRIPT], capture_output=True, text=True,
                         timeout=120, env=_env(NUMBA_THREADING_LAYER="workqueue"))
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split()[-1] == "workqueue"


def test_pip_tbb_absent_or_broken_is_no_error(tmp_path, monkeypatch):
    """No TBB library under the prefix, or one that does not load: nothing is loaded and
    nothing raised (numba then falls back to workqueue, as without TBB)."""
    monkeypatch.setattr(sys, "prefix", str(tmp_path))
    assert _jit._load_pip_tbb() is None
    name = _jit.TBB_LIBRARY.get(sys.platform)
    if name is not None:
        (tmp_path / "lib").mkdir()
        (tmp_path / "lib" / name).write_bytes(b"not a shared library")
        assert _jit._load_pip_tbb() is None


def _interleavings(a: int, b: int):
    """Every order of ``a`` events of writer "A" and ``b`` of writer "B"."""
    from itertools import combinations

    for pos in combinations(range(a + b), a):
        yield ["A" if k in pos else "B" for k in range(a + b)]


def _save_in_order(files: dict, saves: dict, order: list) -> None:
    """Run ``files[w].save(*saves[w])`` for both writers in threads, their cache file
    operations (index read, index write, data write) taking turns as ``order`` says."""
    import threading

    turn = threading.Condition()
    pos = [0]

    def scheduled(w, op):
        def run(*args):
            with turn:
                assert turn.wait_for(lambda: pos[0] < len(order) and order[pos[0]] == w, 10)
                out = op(*args)
                pos[0] += 1
                turn.notify_all()
                return out
        return run

    for w, f in files.items():
        for name in ("_load_index", "_save_index", "_save_data"):
            setattr(f, name, scheduled(w, getattr(f, name)))
    threads = [threading.Thread(target=files[w].save, args=saves[w]) for w in files]
    for t in threads:
        t.start()
    for t in threads:
        t.join(20)
    assert pos[0] == len(order)


def test_two_processes_caching_two_signatures_at_once_never_cross_their_code(tmp_path):
    """The signatures of one kernel share numba's index file. Two processes (pytest-
    xdist's workers) saving two of them at once, in any interleaving of their file
    operations, leave an index whose every entry loads its own data (an entry may be
    lost: a compile, never another entry's code). Numba's own numbering fails this (both
    pick ``.1.nbc``)."""
    from numba.core.caching import IndexDataCacheFile

    saves = {"A": (("float64 arrays",), "code for float64"),
             "B": (("float32 arrays",), "code for float32")}
    stamp = ("mtime", "digest")
    sizes = {}
    for w in saves:  # each writer's number of file operations on an empty cache
        os.makedirs(tmp_path / f"count{w}")
        f = IndexDataCacheFile(str(tmp_path / f"count{w}"), "k.advance-1.py", stamp)
        _jit._data_named_by_key(f)
        ops = []
        for name in ("_load_index", "_save_index", "_save_data"):
            op = getattr(f, name)
            setattr(f, name, lambda *a, op=op, ops=ops: ops.append(1) or op(*a))
        f.save(*saves[w])
        sizes[w] = len(ops)
    checked = 0
    for k, order in enumerate(_interleavings(sizes["A"], sizes["B"])):
        path = str(tmp_path / f"cache{k}")
        os.makedirs(path)
        files = {w: IndexDataCacheFile(path, "k.advance-1.py", stamp) for w in saves}
        for f in files.values():
            _jit._data_named_by_key(f)
        _save_in_order(files, saves, order)
        reader = IndexDataCacheFile(path, "k.advance-1.py", stamp)
        index = reader._load_index()
        assert index, order  # the last index written holds at least its writer's entry
        for key, data in saves.values():
            if key in index:
                assert reader.load(key) == data, order
                checked += 1
    assert k + 1 == 20 and checked >= 20


def test_every_kernel_has_a_name_of_its_own():
    """No two of lfdo_env's kernels share a module and qualified name (numba's symbol and
    cache file), factory variants included: a new factory whose variants differ in
    something other than a plain closure value or ``parallel=`` must be named by hand."""
    import importlib
    import pkgutil

    from numba.core.registry import CPUDispatcher

    names: dict = {}
    for info in pkgutil.walk_packages(lfdo_env.__path__, "lfdo_env."):
        try:
            mod = importlib.import_module(info.name)
        except ImportError:  # an integration whose extra is not installed here
            continue
        for obj in vars(mod).values():
            if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == mod.__name__:
                names.setdefault((mod.__name__, obj.py_func.__qualname__), set()).add(id(obj))
    assert len(names) > 40  # the kernels were found
    assert {k: len(v) for k, v in names.items() if len(v) > 1} == {}
    assert ("lfdo_env.core.kernel", "make_observe.<locals>.observe[axes=True]") in names
