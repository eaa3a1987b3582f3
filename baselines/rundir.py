"""One writer per output directory, and output locations checked before any work.

Every CLI that writes a run directory (``lfdo-eval``, ``lfdo-train``, ``lfdo-distill``,
``lfdo-sweep``) claims its ``--out`` with :func:`claim` before it reads or writes
anything there:

* **The lock** is the file ``OUT/.lfdo.lock`` (:data:`LOCK_NAME`), holding the holder's
  program, PID and host as JSON, with an exclusive ``flock`` on it for as long as the
  process lives. A second run on the same directory finds the ``flock`` taken and exits
  at once with one line naming the directory and the holder. The kernel drops a
  ``flock`` when its process dies (kill -9 included), so a lock file left behind by a
  dead run is *stale*: the next run takes it over with one warning line. Where the
  filesystem has no ``flock`` (some network mounts), the PID and host decide: a lock of a
  dead PID on this host is stale, any other is held. The lock file is removed when the
  run ends (:func:`release`, or at interpreter exit).
* **Writability and space**: :func:`check_writable` creates a temporary file in ``OUT``
  and checks that at least :data:`MIN_FREE_BYTES` are free, so that a read-only or full
  location fails before the first episode or training step, as a
  :class:`~lfdo_env.errors.ConfigError` naming the path.
* **File names from user values** (:func:`bounded_name`) are cut to
  :data:`MAX_NAME` characters, a hash of the whole value keeping them distinct.
* :func:`os_error_line` turns an ``OSError`` raised later (a disk that fills during the
  run) into one line naming the path.
* **A refused run leaves nothing behind**: :func:`missing_dirs` before :func:`claim`
  says which directories claiming ``OUT`` creates, :func:`remove_created` removes those
  that are still empty when the run is refused.
* **The extras**: :func:`require_extra` is a ConfigError saying which extra to install,
  before any work, instead of a ``ModuleNotFoundError`` traceback mid-run.
"""

from __future__ import annotations

import atexit
import contextlib
import errno
import hashlib
import json
import os
import shutil
import socket
import sys
import tempfile
from pathlib import Path

from lfdo_env.errors import ConfigError

LOCK_NAME = ".lfdo.lock"
"""The lock file of a run directory (ignored by the "is --out empty" checks)."""

MIN_FREE_BYTES = 4 * 1024 * 1024
"""Free space --out must have before a run starts (a few MB: configs, curves, a model)."""

MAX_NAME = 120
"""Longest file name derived from a user value (most filesystems allow 255 bytes)."""

_HELD: dict = {}  # resolved out path -> open file descriptor of its lock


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def _holder(path: Path) -> dict:
    try:
        data = json.loads(path.read_text() or "{}")
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def _describe(h: dict) -> str:
    if not h:
        return "an unknown process"
    return f"{h.get('prog', 'a run')} (PID {h.get('pid', '?')} on {h.get('host', '?')})"


def entries(out: Path) -> list:
    """The entries of ``out`` other than its lock file."""
    return [p for p in Path(out).iterdir() if p.name != LOCK_NAME]


def claim(out, prog: str) -> Path:
    """Make ``out`` (created if absent) this process's: the one writer of the directory
    until :func:`release` or exit. ConfigError ``out: ...`` when another run holds it or
    when ``out`` cannot be created. Claiming a directory this process holds is a no-op."""
    import fcntl

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"out: {str(out)!r} exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"out: cannot create {str(out)!r} ({exc.strerror or exc})") from None
    key = str(out.resolve())
    if key in _HELD:
        return out
    path = out / LOCK_NAME
    me = {"prog": prog, "pid": os.getpid(), "host": socket.gethostname()}
    for _ in range(5):
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise ConfigError(f"out: cannot write to {str(out)!r} ({exc.strerror or exc})") \
                from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            locked = True
        except BlockingIOError:
            os.close(fd)
            raise ConfigError(f"out: {str(out)!r} is in use by {_describe(_holder(path))}; "
                              "wait for that run to end or use another --out") from None
        except OSError:  # no flock here: the PID and host decide
            locked = False
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if not same:  # removed by its releasing holder between our open and flock
            os.close(fd)
            continue
        old = _holder(path)
        if old and not locked and (old.get("host") != me["host"] or _alive(int(old.get("pid", 0)))):
            os.close(fd)
            raise ConfigError(f"out: {str(out)!r} is in use by {_describe(old)}; wait for that "
                              "run to end or use another --out")
        if old:
            print(f"{prog}: warning: taking over the stale lock {str(path)!r} of "
                  f"{_describe(old)}, which is no longer running", file=sys.stderr, flush=True)
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps(me).encode())
        _HELD[key] = (fd, path)
        return out
    raise ConfigError(f"out: could not lock {str(out)!r} (its lock file keeps changing)")


def release(out) -> None:
    """Give up the lock of ``out`` (removing its lock file); nothing if not held."""
    held = _HELD.pop(str(Path(out).resolve()), None)
    if held is None:
        return
    fd, path = held
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass
    os.close(fd)


@atexit.register
def _release_all() -> None:
    for key in list(_HELD):
        release(key)


def missing_dirs(out) -> list:
    """``out`` and those of its parents that do not exist yet, deepest first: what
    :func:`claim` creates."""
    out = Path(out)
    return [d for d in (out, *out.parents) if not d.exists()]


def remove_created(dirs: list) -> None:
    """Remove the directories of :func:`missing_dirs`, deepest first, while they are empty
    (call it after :func:`release`): a refused run leaves no ``--out`` behind, a run that
    wrote anything keeps it."""
    for d in dirs:
        try:
            d.rmdir()
        except OSError:
            break


@contextlib.contextmanager
def claimed(out, prog: str):
    """``out`` claimed (:func:`claim`) for the body and released after it; a body that
    raises (a refused run) also removes the directories the claim created, while they are
    empty (:func:`remove_created`): a refused run leaves no ``--out`` behind, a run that
    wrote anything keeps it."""
    created = missing_dirs(out)
    claim(out, prog)
    try:
        yield Path(out)
    except BaseException:
        release(out)
        remove_created(created)
        raise
    finally:
        release(out)


def require_extra(prog: str, extra: str, modules: tuple) -> None:
    """ConfigError ``MODULE: not installed; PROG needs the EXTRA extra: pip install
    'lfdo_env[EXTRA]'`` for the first of ``modules`` that does not import (MODULE: the one
    missing, e.g. torch under stable_baselines3)."""
    import importlib

    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError as exc:
            raise ConfigError(f"{exc.name or name}: not installed; {prog} needs the {extra} "
                              f"extra: pip install 'lfdo_env[{extra}]'") from None


def check_writable(out, min_free: int = MIN_FREE_BYTES) -> None:
    """ConfigError ``out: ...`` unless a file can be created in ``out`` and at least
    ``min_free`` bytes are free there."""
    out = Path(out)
    try:
        with tempfile.TemporaryFile(dir=out):
            pass
        free = shutil.disk_usage(out).free
    except OSError as exc:
        raise ConfigError(f"out: cannot write to {str(out)!r} ({exc.strerror or exc})") from None
    if free < min_free:
        raise ConfigError(f"out: only {free // 1024} KiB free on {str(out)!r}; at least "
                          f"{min_free // (1024 * 1024)} MiB needed")


def bounded_name(text: str, limit: int = MAX_NAME) -> str:
    """``text`` (a file-name stem made of user values) if at most ``limit`` characters,
    else its first characters and a hash of the whole."""
    if len(text) <= limit:
        return text
    digest = hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()[:16]
    return text[:limit - 17] + "-" + digest


def os_error_line(exc: OSError) -> str:
    """One line for an OSError met while writing: what failed, and on which path."""
    where = exc.filename if exc.filename is not None else "the output directory"
    why = exc.strerror or str(exc)
    if exc.errno == errno.ENOSPC:
        why = "no space left on the device"
    return f"cannot write {str(where)!r} ({why}); the files written before are kept"
