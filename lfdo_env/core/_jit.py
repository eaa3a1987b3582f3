"""The one place lfdo_env compiles with numba: :func:`jit` and the threading layer.

Every kernel (``lfdo_env/core/kernel.py``, ``lfdo_env/envs/features.py``) is decorated with
``@jit(...)`` instead of ``@numba.njit(cache=True, ...)``. Two process-wide decisions live
here, taken once, before the first kernel is compiled:

* **Cache or not.** Numba caches compiled kernels next to the source (``__pycache__``) or
  in the user's cache directory. Where neither is writable (a read-only install with a
  read-only ``HOME`` and no ``NUMBA_CACHE_DIR``), ``njit(cache=True)`` raises
  ``RuntimeError: cannot cache function ...`` at decoration time, i.e. ``import lfdo_env``
  would die. :func:`jit` then compiles without a cache (every process pays the compile
  time) and says so in one :class:`CacheWarning`.
* **A damaged or full cache.** A cache file cut short (a full disk, a killed process), or
  overwritten with garbage, makes numba's loader raise (``UnpicklingError``,
  ``EOFError``, ...) in every later process; a cache directory on a full or read-only
  filesystem makes its saver raise ``OSError`` (``ENOSPC``) out of the first
  ``make_env``. :func:`_guarded` wraps each kernel's cache: a file that does not load is
  treated as a miss (the kernel compiles) and its index removed, so that the kernel's
  fresh entry replaces it; a save that fails turns caching off for the rest of the
  process. Either says so in one :class:`CacheWarning` per process.
* **Inner kernels** (``jit(wrapper=False)``), called only from other kernels, allocate
  nothing (their caller owns every array) and are compiled without numba's CPython
  wrapper (``no_cpython_wrapper`` / ``no_cfunc_wrapper``: no code to unbox arguments
  from Python, for the batch bundle a 27-field tuple) and without reference counting
  (``_nrt=False``). The latter is a speed fix: with it, every call of, e.g., the implicit
  u0-observer step increfs and decrefs each array argument, all of them views sharing
  one atomic counter, some 200 atomic operations per environment and control step. A
  serial batch of 1024 paper envs took 3.7 ms per step with them and 1.5 ms without (the
  threaded entry point on one thread: 2.2 and 1.6 ms). Results are bitwise the same
  (tests/test_axes.py's digests).
* **Compile time.** Inner kernels need no wrapper code (above). And
  lfdo_env's kernels are optimised by LLVM at level :data:`OPT_LEVEL` (1) instead of
  numba's default 3: on these kernels level 3 costs about 1.4 s more of a cold start (8.0
  vs 6.6 s measured) and buys nothing measurable (``benchmarks/benchmark.py core env``:
  one env 24.9 vs 25.0 ms for the paper's 100 s, the batch and the ParallelEnv within
  their run-to-run noise). The level is numba's process-wide ``config.OPT``, set only
  while numba compiles one of our kernels, under numba's compiler lock (which every
  compilation holds, so no other function sees it), and restored after.
* **Threading layer.** Large batches run on numba's threads (``parallel=True``). Numba
  prefers GNU OpenMP on Linux, and a process that has used GNU OpenMP cannot ``fork``: the
  child is killed ("fork() called from a process already using GNU OpenMP") and a fork
  ``multiprocessing.Pool`` hangs. Unless the user chose a layer (``NUMBA_THREADING_LAYER``
  or ``numba.config.THREADING_LAYER`` set before importing lfdo_env), we ask numba for
  ``"forksafe"``: TBB if it is installed, else numba's own ``workqueue``. The layer is
  picked when the first parallel kernel runs, so this must happen at import, here.
  ``NUMBA_THREADING_LAYER=omp`` restores OpenMP for programs that never fork.
* **TBB from pip.** TBB hands a batch to its threads faster than ``workqueue``, whose
  sleeping workers every step must wake. Measured on a 2-core virtual machine: the
  threaded step of 1024 ``train`` environments took a median 2.1 ms on TBB against 2.7
  ms on workqueue (serial 4.0 ms); ``python benchmarks/benchmark.py families``, which
  prints the layer, gave TorchRL ``compound`` / VMAS 4.2x and 4.7x on TBB against 3.5x
  and 3.7x on workqueue (two runs each, alternating). The ``[fast]`` extra (in
  ``[all]``) installs PyPI's ``tbb`` wheel, which puts ``libtbb.so.12`` in
  ``<prefix>/lib``: conda's library folder, but off the loader's path in a virtual
  environment, where numba would not find it and would quietly fall back to
  ``workqueue``. :func:`_load_pip_tbb` loads it from there by path
  (``RTLD_GLOBAL``), so that numba's own load by name finds it already loaded.
"""

from __future__ import annotations

import warnings

import numba
from numba.core import config as _config


class CacheWarning(RuntimeWarning):
    """numba cannot cache lfdo_env's kernels here; they are compiled in every process."""


_cache_ok: bool | None = None  # None: not decided yet; then True / False for the process


TBB_LIBRARY = {"linux": "libtbb.so.12", "darwin": "libtbb.12.dylib"}
"""The TBB runtime numba's TBB layer loads by name, per platform (numba's own names)."""


def pip_tbb_path() -> str | None:
    """Where PyPI's ``tbb`` wheel puts the TBB runtime in this environment
    (``sys.prefix/lib``), if it is there; None otherwise."""
    import os
    import sys

    name = TBB_LIBRARY.get(sys.platform)
    path = os.path.join(sys.prefix, "lib", name) if name else None
    return path if path is not None and os.path.exists(path) else None


def _load_pip_tbb() -> str | None:
    """Load :func:`pip_tbb_path`'s library (module docstring); returns its path, or None
    where there is none (or it does not load: numba then uses ``workqueue``, as without
    TBB)."""
    import ctypes

    path = pip_tbb_path()
    if path is None:
        return None
    try:
        ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
    except OSError:
        return None
    return path


def _select_threading_layer() -> str:
    # "default" is numba's value when nobody set the layer (environment or code).
    if str(_config.THREADING_LAYER).lower() == "default":
        _config.THREADING_LAYER = "forksafe"
    # every layer request under which numba tries TBB (first)
    if str(_config.THREADING_LAYER).lower() in ("forksafe", "threadsafe", "safe", "tbb"):
        _load_pip_tbb()
    return str(_config.THREADING_LAYER)


THREADING_LAYER = _select_threading_layer()
"""The layer requested from numba at import ("forksafe" unless the user chose one)."""


OPT_LEVEL = 1
"""LLVM optimisation level of lfdo_env's kernels (numba's default is 3; see above)."""


def _at_opt_level(disp):
    """Make ``disp`` compile at :data:`OPT_LEVEL`: its ``compile`` (what numba calls for a
    new signature, from Python or from a calling kernel's type inference; a cache hit
    loads without compiling) sets ``config.OPT`` under the compiler lock, and restores it."""
    from numba.core.compiler_lock import global_compiler_lock

    compile_ = getattr(disp, "compile", None)
    if compile_ is None:  # NUMBA_DISABLE_JIT: numba returned the Python function
        return disp
    level = type(_config.OPT)(OPT_LEVEL)

    def compile(sig):
        with global_compiler_lock:
            old = _config.OPT
            _config.OPT = level
            try:
                return compile_(sig)
            finally:
                _config.OPT = old

    disp.compile = compile
    return disp


KERNEL_CONSTANT_SOURCES = ("core/axes.py", "core/errors.py", "core/_jit.py")
"""Source files without kernels whose constants kernels freeze at compile time (the axes
table numbers the config slots; ``FLOAT32_SAFE``; this module's compile options and
cache scheme): part of the cache digest too."""


def _kernel_sources_digest() -> str:
    """SHA-256 of every lfdo_env source file that defines kernels (imports this module's
    :func:`jit`) or holds constants they freeze (:data:`KERNEL_CONSTANT_SOURCES`),
    computed once per process."""
    if not _DIGEST:
        import hashlib
        from pathlib import Path

        root = Path(__file__).resolve().parents[1]
        h = hashlib.sha256()
        for path in sorted(root.rglob("*.py")):
            text = path.read_bytes()
            rel = path.relative_to(root).as_posix()
            if b"_jit import jit" in text or rel in KERNEL_CONSTANT_SOURCES:
                h.update(rel.encode() + b"\0" + text)
        _DIGEST.append(h.hexdigest())
    return _DIGEST[0]


_DIGEST: list = []


def _data_named_by_key(files) -> None:
    """Make ``files`` (numba's ``IndexDataCacheFile`` of one kernel) name each data file by
    a digest of its entry's key, and write the data before the index.

    Every signature a kernel is compiled for (float32 or float64 inputs, another batch
    bundle type) is an entry of the kernel's one index file, and numba names a new entry's
    data file by the first number free in the index it has just read. Two processes
    compiling two signatures at once (pytest-xdist's workers, a pool of evaluators) can
    both read the same index and pick ``.1.nbc``; interleaved (index A, index B, data B,
    data A) the index then maps signature B to A's machine code. Named by key, two entries
    never share a file; a race can still lose an index entry, which costs one compile,
    never a wrong kernel. The data is written first, so an index never names a file not
    yet written by the same source. Indexes written under numba's numbering are ignored:
    this module is part of the sources' digest."""
    import hashlib

    base = files._index_name[: -len(".nbi")]

    def save(key, data):
        name = f"{base}.{hashlib.sha256(repr(key).encode()).hexdigest()[:16]}.nbc"
        files._save_data(name, data)
        overloads = files._load_index()
        if overloads.get(key) != name:
            overloads[key] = name
            files._save_index(overloads)

    files.save = save


def _cached(disp):
    """Give ``disp`` numba's per-function cache, made stale by an edit of *any* kernel
    source file, and compile it at :data:`OPT_LEVEL`.

    Numba keys a cached kernel by its own source file only, yet a kernel's machine code
    holds every kernel it calls: with the core split into modules, an edited
    ``observers.py`` would leave the cached ``kernel.advance_serial`` running the old
    observers. The index's source stamp therefore also carries a digest of all kernel
    sources (:func:`_kernel_sources_digest`), so any edit recompiles every kernel once.
    Raises numba's ``RuntimeError("cannot cache ...")`` where no cache location works."""
    from numba.core.caching import FunctionCache

    if not hasattr(disp, "enable_caching"):  # NUMBA_DISABLE_JIT: a plain Python function
        return disp
    cache = FunctionCache(disp.py_func)
    stamp = cache._cache_file._source_stamp
    cache._cache_file._source_stamp = (stamp, _kernel_sources_digest())
    _data_named_by_key(cache._cache_file)
    # Numba keys an entry by signature, bytecode and closure only: two variants of one
    # factory that differ in their compile options alone (the serial and the threaded
    # batch entry point, ``parallel=False/True``) would share an entry, and the second
    # would load the first's machine code. _name_variant gives ``parallel`` variants
    # files of their own; the options also join the key, for any other option.
    options = repr(sorted((k, repr(v)) for k, v in disp.targetoptions.items()))
    index_key = cache._index_key
    cache._index_key = lambda sig, codegen: index_key(sig, codegen) + (options,)
    disp._cache = _guarded(cache)
    return _at_opt_level(disp)


_cache_warned: list = []  # one CacheWarning per process, whatever went wrong


def _cache_warning(text: str) -> None:
    if not _cache_warned:
        _cache_warned.append(text)
        warnings.warn(f"lfdo_env: {text}", CacheWarning, stacklevel=4)


_saving = [True]  # False once a save failed: the cache is full or unwritable here


def _guarded(cache):
    """``cache`` (numba's FunctionCache of one kernel) made safe against damaged files and
    full or unwritable cache directories (see the module doc): its ``load_overload``
    returns ``None`` (compile) for an entry that does not load, removing the index so that
    the new entry replaces it; its ``save_overload`` stops saving, for every kernel of the
    process, after the first failure. One :class:`CacheWarning` per process."""
    import os

    load, save = cache.load_overload, cache.save_overload
    files = cache._cache_file

    def load_overload(sig, target_context):
        try:
            return load(sig, target_context)
        except Exception as exc:  # UnpicklingError, EOFError, ValueError, OSError, ...
            try:
                os.unlink(files._index_path)
            except OSError:
                cache.disable()  # cannot even remove it: do not touch this cache again
            _cache_warning(f"a numba cache file of {cache._name} in {cache.cache_path!r} "
                           f"is damaged ({type(exc).__name__}: {str(exc)[:120]}); ignoring "
                           "it and compiling the kernels again (a few seconds)")
            return None

    def save_overload(sig, data):
        if not _saving[0]:
            return None
        try:
            return save(sig, data)
        except Exception as exc:  # OSError: ENOSPC, EROFS, EACCES, EDQUOT; a damaged index
            _saving[0] = False
            _cache_warning(f"cannot write numba's cache in {cache.cache_path!r} "
                           f"({type(exc).__name__}: {getattr(exc, 'strerror', None) or exc}); "
                           "compiling without caching from here on, so the next process "
                           "compiles again. Free space there or set NUMBA_CACHE_DIR to a "
                           "writable directory")
            return None

    cache.load_overload = load_overload
    cache.save_overload = save_overload
    return cache


def cache_enabled() -> bool | None:
    """Whether kernels are cached (``None`` before the first kernel was decorated)."""
    return _cache_ok


def _name_variant(fn, kwargs: dict) -> None:
    """Give a factory's kernel (a closure: ``make_observe(axes)``'s ``observe``) a name of
    its own per variant: ``make_observe.<locals>.observe[axes=True]``, from its closure's
    plain values (bool, int, float, str) and the ``parallel`` option.

    Numba names a kernel's machine code (its LLVM symbol) by the qualified name and a
    counter of the process that compiled it, and caches it under that name. The paper's
    and the axes' variant of one factory share the qualified name, so two processes that
    compiled one each (pytest-xdist's workers) could store them under one symbol; a later
    process that loads both from the cache links every caller to whichever came first.
    That was CI's failing reward-normalisation test: in some processes fastdraw's reset
    observed noisy environments with the paper's kernel (no noise drawn at step 0), in
    others the paper's environments with the axes' one, depending on the order of loading.
    Distinct names give distinct symbols and cache files (``tests/test_processes.py``)."""
    if fn.__closure__ is None:
        return
    tags = [f"{name}={cell.cell_contents!r}"
            for name, cell in zip(fn.__code__.co_freevars, fn.__closure__, strict=True)
            if isinstance(cell.cell_contents, (bool, int, float, str))]
    if "parallel" in kwargs:
        tags.append(f"parallel={kwargs['parallel']!r}")
    if tags:
        fn.__qualname__ = f"{fn.__qualname__}[{','.join(tags)}]"


def jit(wrapper: bool = True, **kwargs):
    """``numba.njit(cache=True, **kwargs)``, or without ``cache`` where numba cannot cache;
    compiled at :data:`OPT_LEVEL`. ``wrapper=False``: an inner kernel, only called from
    other kernels (it cannot be called from Python) and allocating nothing (no reference
    counting); see the module doc.

    The first decorated kernel decides for the process: if numba finds no writable cache
    location for it, that kernel and every later one compile uncached, with one
    :class:`CacheWarning`. A later kernel that fails on its own (another directory) falls
    back the same way.
    """
    if not wrapper:
        kwargs.update(no_cpython_wrapper=True, no_cfunc_wrapper=True, _nrt=False)

    def decorate(fn):
        global _cache_ok
        _name_variant(fn, kwargs)
        if _cache_ok is not False:
            try:
                out = _cached(numba.njit(**kwargs)(fn))
                _cache_ok = True
                return out
            except RuntimeError as exc:
                if "cannot cache" not in str(exc):
                    raise
                _cache_ok = False  # from here on: no cache, and no second warning
                _cache_warned.append("cannot cache")
                warnings.warn(
                    f"lfdo_env: numba cannot cache compiled kernels here ({exc}); "
                    "compiling without a cache, so every new process compiles them again "
                    "(about 10 s). Set NUMBA_CACHE_DIR to a writable directory to cache "
                    "them.", CacheWarning, stacklevel=2)
        return _at_opt_level(numba.njit(**kwargs)(fn))

    return decorate


_announced: set = set()


def needs_compile(kernel) -> bool:
    """True when calling ``kernel`` will compile it: not compiled in this process and no
    valid entry in numba's cache (missing, stale after an upgrade, or no cache here)."""
    if not hasattr(kernel, "signatures"):  # NUMBA_DISABLE_JIT: plain Python, nothing to compile
        return False
    if kernel.signatures:
        return False
    try:
        return not kernel._cache._cache_file._load_index()  # {} when absent or stale
    except Exception:  # no cache (NullCache) or an unreadable index: it will compile
        return True


def announce_compile(kernels, what: str = "the simulation kernels") -> bool:
    """Print one line to stderr, once per process and ``what``, if any of ``kernels`` is
    about to be compiled, so that the first use after installing does not look hung."""
    import sys

    if what in _announced or not any(needs_compile(k) for k in kernels):
        return False
    _announced.add(what)
    where = "a few seconds, once per install" if _cache_ok else \
        "no cache here: every process compiles"
    print(f"lfdo_env: compiling {what} with numba ({where})",  # within 100 columns
          file=sys.stderr, flush=True)
    return True
