"""The compiled core's entry points: advance a batch of closed-loop leader-follower systems
by one control step, or fill its outputs without advancing.

Everything that moves in lfdo_env goes through :func:`advance`: plant
(:mod:`~lfdo_env.core.plant`), the followers' observers (:mod:`~lfdo_env.core.observers`),
their controller (:mod:`~lfdo_env.core.controller`), the closed-loop right-hand side
(:mod:`~lfdo_env.core.rhs`), the integrators (:mod:`~lfdo_env.core.integrators`) and, for
the robustness axes, measurement noise and sampled communication
(:mod:`~lfdo_env.core.comm`). The memory layout (packed state, config, outputs, the
:class:`Sys` bundle) is :mod:`~lfdo_env.core.layout`; its names are re-exported here.

It is batched over environments; a single environment is a batch of one, so "batched
equals looped" holds by construction (and is still tested).

Every kernel is written once and compiled in two variants: the paper's system, which holds
no code of the robustness axes (so they cost nothing when off: no branch in the inner
loops, no compile time; tests/test_axes.py checks it bitwise), and the one with them. An
environment with any axis on has ``cfg[e, CFG_AXES] = 1`` and is advanced by the axes
variant; every other one by the paper's. A batch without any axis on runs (and compiles)
only the latter. **To add an axis**: see CONTRIBUTING.md.
"""

from __future__ import annotations

import os
import threading

import numpy as np
from numba import prange

from ._jit import jit
from .comm import rand_bits, rand_normal, rand_uniform, step_axes  # noqa: F401  (public helpers)
from .controller import write_outputs_axes, write_outputs_paper
from .errors import check_int
from .integrators import advance_one_axes, advance_one_paper
from .layout import (  # noqa: F401  (the layout's names, re-exported)
    ATK_BYZ,
    ATK_LINK,
    CFG_ALPHA,
    CFG_ATK_FRAC,
    CFG_ATK_MAG,
    CFG_ATK_MODE,
    CFG_ATK_START,
    CFG_AXES,
    CFG_BYZ,
    CFG_BYZ_MAG,
    CFG_BYZ_MODE,
    CFG_CTRL,
    CFG_DEAD,
    CFG_DELAY,
    CFG_F0_RATE,
    CFG_F_RATE,
    CFG_K,
    CFG_KV,
    CFG_L,
    CFG_LEAK,
    CFG_LOSS,
    CFG_NOISE_REL,
    CFG_NOISE_U0,
    CFG_NOISE_X,
    CFG_NONLIN,
    CFG_USE_F,
    CFG_USE_F0,
    CFG_USE_U0,
    CH_ATTACK,
    CH_BYZ,
    CH_LOSS,
    CTRL_CONSENSUS,
    CTRL_OBSERVER_PD,
    CTRL_REFERENCE,
    EULER,
    N_CFG,
    N_MSG,
    N_NZ,
    N_OUT,
    NZ_REL0,
    NZ_RELN,
    NZ_U0,
    NZ_X,
    NZ_X0,
    OUT_F,
    OUT_F0,
    OUT_GAIN,
    OUT_U,
    OUT_U0,
    OUT_UREF,
    OUT_V,
    OUT_V0,
    RK4,
    SEMI_IMPLICIT,
    Env,
    Sys,
    block_slices,
    comm_cfg,
    env_view,
    noisy_cfg,
    state_size,
    work_size,
)
from .plant import eval_signals
from .rhs import rhs_axes, rhs_paper

PARALLEL_MIN_WORK = 1280
"""Batches with at least this many follower slots (environments x followers, 256 paper
environments) run on numba's threads (:func:`advance_parallel`); smaller ones serially.
Handing a step to the threads costs about 130 us on the fork-safe ``workqueue`` layer
(TBB or workqueue unless the user chose one, :mod:`lfdo_env.core._jit`), and a paper
environment's step about 1.3 us: on 2 cores threads broke even near 230 paper
environments (``python benchmarks/benchmark.py core`` prints both paths for a small and a
large batch). One environment gains nothing from threads, and on a loaded machine the
hand-off collapsed a single env from 45 000 to 130 steps/s."""


_THREADS: list = []  # [n] once chosen


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask, e.g. a container's CPU set)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def threads() -> int:
    """Threads of the batched path: :func:`set_threads`'s value, else ``NUMBA_NUM_THREADS``
    if set, else the CPUs this process may use (numba's own default counts every CPU of
    the machine, which oversubscribes a CPU-limited container). 1 means serial."""
    if not _THREADS:
        import os

        import numba

        n = numba.config.NUMBA_NUM_THREADS
        if "NUMBA_NUM_THREADS" not in os.environ:
            n = min(n, usable_cpus())
        set_threads(n)
    return _THREADS[0]


def set_threads(num_threads: int) -> None:
    """Run batches of :data:`PARALLEL_MIN_WORK` or more follower slots on ``num_threads``
    threads (1: always serial). Results do not depend on it (tested)."""
    import numba

    n = check_int("num_threads", num_threads, 1, numba.config.NUMBA_NUM_THREADS)
    _THREADS[:] = [n]
    if n > 1:
        numba.set_num_threads(n)


def threaded_batch(num_envs: int, n_followers: int) -> bool:
    """Whether a batch of ``num_envs`` environments of ``n_followers`` runs on numba's
    threads (:data:`PARALLEL_MIN_WORK`, :func:`threads`)."""
    return num_envs * n_followers >= PARALLEL_MIN_WORK and threads() > 1


def advance(s_, entries=None, axes=False):
    """Advance every environment of the batch bundle ``s_`` (a :class:`Sys`, fields in
    :mod:`lfdo_env.core.layout`) by one control step ``dt``, in place.

    ``axes``: some environment has a robustness axis on (``cfg[e, CFG_AXES]``). Then the
    ``*_axes`` entry points run, which advance each such environment with the axes
    variant and every other with the paper's; without, only the paper's variant is
    compiled and run.

    ``entries``, a dict the caller keeps for this bundle (and empties when it rebuilds
    the bundle), caches the compiled entry points so that repeated calls skip numba's
    type dispatch; None dispatches every call. Both paths run the same per-environment
    code, so results do not depend on the batch size.
    """
    threaded = threaded_batch(s_.y.shape[0], s_.n)
    if axes:
        fn = advance_parallel_axes if threaded else advance_serial_axes
    else:
        fn = advance_parallel if threaded else advance_serial
    if threaded:
        with PARALLEL_LOCK:
            _call(fn, s_, entries)
    else:
        _call(fn, s_, entries)


PARALLEL_LOCK = threading.Lock()
"""Held while a batch runs on numba's threads. Numba's ``workqueue`` threading layer (the
fork-safe one lfdo_env asks for where TBB is not installed, :mod:`lfdo_env.core._jit`)
is not thread-safe: two Python threads in parallel kernels at once abort the process
("Numba workqueue threading layer is terminating: Concurrent access"). With the lock a
second thread waits for the first one's step (about 100 ns per step when uncontended,
against at least the 130 us a threaded step costs); serial batches take no lock."""


def _call(fn, s_, entries) -> None:
    if entries is None:
        fn(s_)
        return
    ep = entries.get(fn)
    if ep is not None:
        ep(s_)
        return
    fn(s_)  # compiles (or loads from the cache) on first use
    entries[fn] = _entry_point(fn, s_)


def _entry_point(fn, s_):
    """``fn``'s compiled entry for the type of ``s_``, or None (e.g. ``NUMBA_DISABLE_JIT``).

    Calling it skips the dispatcher's per-call ``typeof`` of the bundle, which for a
    NamedTuple runs in Python: about 1.5 us per call, some 10 % of a one-env step."""
    import numba

    cres = getattr(fn, "overloads", {}).get((numba.typeof(s_),))
    return cres.entry_point if cres is not None else None


def make_advance(axes: bool, parallel: bool):
    """The batch entry point: serial or over numba's threads (one environment per
    iteration), for a batch without (``axes=False``) or with robustness axes."""

    @jit(parallel=parallel)
    def advance_batch(s_):
        # The increment goes through a local: numba's parfor lowering drops a setitem on
        # an array reached as ``s_.step_idx[e]`` inside the prange body (counts stayed 0).
        step_idx = s_.step_idx
        for e in prange(s_.y.shape[0]):
            if axes and s_.cfg[e, CFG_AXES] > 0.0:
                advance_one_axes(s_, e)
            else:
                advance_one_paper(s_, e)
            step_idx[e] += 1

    return advance_batch


def make_observe(axes: bool):
    """:func:`observe` for an environment without (``axes=False``) or with the axes."""

    @jit()
    def observe(s_, e):
        """Fill ``s_.out[e]`` at environment ``e``'s current time without advancing (used
        at reset); ``s_.extra[e, 0]`` holds its callable-signal samples at that time."""
        ev = env_view(s_, e)
        C = s_.sig.shape[1]
        sv = np.empty(C)
        dy = np.empty(s_.y.shape[1])
        u = np.empty((ev.n, ev.dim))
        uref = np.empty((ev.n, ev.dim))
        eval_signals(s_.sig[e], s_.n_sin, s_.n_step, s_.step_idx[e] * s_.dt, s_.extra[e, 0],
                     s_.has_extra, sv, C)
        if s_.has_extra:  # not kept with callables (Sys.sv_now): stale
            s_.sv_at[e] = -1
        else:  # the signals now, for the next step and the features
            s_.sv_now[e, :] = sv
            s_.sv_at[e] = s_.step_idx[e]
        if axes:
            step_axes(s_, e, ev, s_.step_idx[e])  # idempotent: same draws, same messages
            rhs_axes(ev, s_.y[e], sv, dy, u, uref)
            write_outputs_axes(ev, s_.y[e], u, uref, s_.out[e])
        else:
            rhs_paper(ev, s_.y[e], sv, dy, u, uref)
            write_outputs_paper(ev, s_.y[e], u, uref, s_.out[e])

    return observe


advance_serial = make_advance(False, False)
advance_parallel = make_advance(False, True)
advance_serial_axes = make_advance(True, False)
advance_parallel_axes = make_advance(True, True)
observe = make_observe(False)
observe_axes = make_observe(True)
