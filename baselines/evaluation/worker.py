"""What a worker of lfdo-eval runs, in a process of the pool or a Ray actor: its set-up
(thread limits, no second compile notice, the user's policy modules) and a work unit with
every failure turned into rows. Both :mod:`.schedule` (the pool) and
:mod:`lfdo_env.baselines.raycluster` (the actors) import it; it imports neither."""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from pathlib import Path

from lfdo_env.core import _jit

from .policies import set_models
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
    set_models(None)  # the run's --model table, from MODELS_ENV


IMPORTS_ENV = "LFDO_EVAL_IMPORT"
"""Modules that register user policies (``lfdo-eval --import``), comma-separated, for the
workers (which inherit the environment) to import at start."""


def import_user_modules(modules=None) -> list:
    """Import the modules that register user policies (:func:`lfdo_env.register_policy`):
    ``modules``, else those of :data:`IMPORTS_ENV`, each by :func:`import_user_module`;
    returns what each resolved to (a module name or a file's absolute path)."""
    if modules is None:
        modules = [m for m in os.environ.get(IMPORTS_ENV, "").split(",") if m]
    return [import_user_module(m) for m in modules]


def _is_path(spec: str) -> bool:
    return spec.endswith(".py") or "/" in spec or os.sep in spec


def import_user_module(spec: str) -> str:
    """Import what ``lfdo-eval --import SPEC`` names: a ``.py`` file (``./mypol.py``,
    ``/abs/mypol.py``: imported as module ``mypol``, its folder appended to ``sys.path`` for
    its own imports), a module on ``sys.path`` (``mypackage.policies``), or a module in the
    current directory (``mypol``: ``./mypol.py`` or the package ``./mypol/``), which a
    console script does not see on its path. Returns what the workers import: the module
    name, or the file's absolute path. A file imported before is not run again. Raises
    ``ModuleNotFoundError`` (naming what was looked for) or what the module raised."""
    if _is_path(spec):
        path = Path(spec).expanduser().resolve()
        if path.is_dir() and (path / "__init__.py").is_file():
            path = path / "__init__.py"
        if not path.is_file():
            raise ModuleNotFoundError(f"no file {str(path)!r}")
        _import_file(path)
        return str(path)
    try:
        importlib.import_module(spec)
        return spec
    except ModuleNotFoundError as exc:
        if exc.name != spec.split(".")[0] or "." in spec:  # a module it imports is missing
            raise
    here = Path.cwd()
    for path in (here / f"{spec}.py", here / spec / "__init__.py"):
        if path.is_file():
            _import_file(path)
            return str(path)
    raise ModuleNotFoundError(f"no module named {spec!r} on the path and no {spec}.py in "
                              f"{str(here)!r}")


def _import_file(path: Path):
    """The module of the file ``path`` (``NAME.py``, or ``NAME/__init__.py`` a package),
    imported as ``NAME`` once per process."""
    package = path.name == "__init__.py"
    name = path.parent.name if package else path.stem
    if not name.isidentifier():
        raise ImportError(f"{path.name if not package else path.parent.name!r} is not a module "
                          "name (letters, digits and _)")
    old = sys.modules.get(name)
    if old is not None:
        if getattr(old, "__file__", None) and Path(old.__file__).resolve() == path:
            return old
        raise ImportError(f"a module {name!r} is already imported (from "
                          f"{getattr(old, '__file__', None) or 'built-in'}); rename {path.name}")
    folder = str(path.parent.parent if package else path.parent)
    if folder not in sys.path:
        sys.path.append(folder)  # its own imports of files beside it
    spec = importlib.util.spec_from_file_location(
        name, path, submodule_search_locations=[str(path.parent)] if package else None)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    return module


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
           "import_user_module", "safe_episode", "safe_group"]
