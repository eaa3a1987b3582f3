"""What a worker of lfdo-eval runs, in a process of the pool or a Ray actor: its set-up
(thread limits, no second compile notice, the user's policy modules) and a work unit with
every failure turned into rows. Both :mod:`.schedule` (the pool) and
:mod:`lfdo_env.baselines.raycluster` (the actors) import it; it imports neither."""

from __future__ import annotations

import importlib
import os

from lfdo_env.core import _jit

from .rollout import error_rows, run_group


class Everything(frozenset):
    """A set that holds every name: ``lfdo_env.core._jit``'s record of the compile notices
    already printed, in a worker, so that it prints none (the parent printed it)."""

    def __contains__(self, item):
        return True


def init_worker(quiet: bool = False):
    """A worker's set-up: one torch thread; ``quiet``: no numba compile notice (the parent
    printed it before the progress bar, :func:`.schedule.warm_up`)."""
    if quiet:
        _jit._announced = Everything()
    try:
        import torch  # optional (the sb3 extra): one thread per worker where it is

        torch.set_num_threads(1)
    except ImportError:
        pass
    import_user_modules()


IMPORTS_ENV = "LFDO_EVAL_IMPORT"
"""Modules that register user policies (``lfdo-eval --import``), comma-separated, for the
workers (which inherit the environment) to import at start."""


def import_user_modules(modules=None) -> None:
    """Import the modules that register user policies (:func:`lfdo_env.register_policy`):
    ``modules``, else those of :data:`IMPORTS_ENV`."""
    if modules is None:
        modules = [m for m in os.environ.get(IMPORTS_ENV, "").split(",") if m]
    for m in modules:
        importlib.import_module(m)


def safe_episode(job) -> dict:
    """The first row of :func:`run_group` of ``job`` alone, with a failure turned into a
    row (status ``error: ...``) so that one bad job cannot take the others' results down."""
    return safe_group((job,))[0]


def safe_group(jobs: tuple) -> list:
    """:func:`run_group` (failures already rows), with a failure outside any episode
    turned into error rows too."""
    try:
        return run_group(list(jobs))
    except Exception as exc:
        return [r for j in jobs for r in error_rows(j, exc)]


__all__ = ["Everything", "init_worker", "IMPORTS_ENV", "import_user_modules",
           "safe_episode", "safe_group"]
