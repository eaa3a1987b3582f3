"""Where the data shipped with the package lives, and its readers: the one module through
which the library finds ``baselines/models/`` (the learned models and their configs, the
tuned gains of ``reference-tuned.json`` and ``classical-tuned.json``).

Nothing here reads a file at import: every function opens what it is asked for when it
is called. The folder is located without importing ``lfdo_env.baselines`` (the
applications): :func:`importlib.util.find_spec` reports where that package's files are
without running its ``__init__``, so the library never executes the layer above it.

    >>> from lfdo_env import shipped
    >>> shipped.models_dir().name
    'models'
    >>> shipped.reference_tuned_path().name
    'reference-tuned.json'
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

from .core.scenario import GAIN_FIELDS
from .errors import ConfigError

REFERENCE_TUNED_FILE = "reference-tuned.json"
"""The paper's controller tuned over its whole gain vector (``reference-tuned``)."""
CLASSICAL_TUNED_FILE = "classical-tuned.json"
"""The tuned policies of ``lfdo-sweep --classical`` (fronts, per-family gains, ADRC, LQR)."""
_PACKAGE = "lfdo_env.baselines"  # setuptools maps the top-level baselines/ folder here
SHIP_STAGING = ".ship-new"
SHIP_RETIRED = ".ship-old"
"""Suffixes of the folders beside ``models/`` that ``final_training ship`` uses: it builds
the new set in ``models.ship-new``, then swaps whole folders (``models`` ->
``models.ship-old``, ``models.ship-new`` -> ``models``), so the folder read is always one
whole set (:func:`ship_aside`)."""


def ship_aside(models) -> tuple:
    """``(staging, retired)``: the folders beside ``models`` where a ship builds the new
    set and puts the old one while it swaps them (:data:`SHIP_STAGING`)."""
    models = Path(models)
    return (models.with_name(models.name + SHIP_STAGING),
            models.with_name(models.name + SHIP_RETIRED))


def _package_dir() -> Path:
    spec = importlib.util.find_spec(_PACKAGE)  # locates, does not import, the package
    if spec is None or not spec.submodule_search_locations:
        raise ConfigError(f"models: the package data {_PACKAGE!r} is not installed "
                          "(pip install -e . installs it with lfdo_env)")
    return Path(list(spec.submodule_search_locations)[0]).resolve()


def models_dir() -> Path:
    """Folder of the shipped models and tuned gains: ``models/`` of the folder installed as
    ``lfdo_env.baselines`` (the repository's top-level ``baselines/``). A ConfigError when
    a ship was interrupted between its two renames (the folder is missing, both sets are
    whole beside it: rerun it to finish)."""
    d = _package_dir() / "models"
    if not d.is_dir() and ship_aside(d)[0].is_dir():
        raise ConfigError(f"models: {str(d)!r} is missing: 'python -m lfdo_env.baselines."
                          "final_training ship' was interrupted while it swapped the model "
                          "sets; rerun it to finish")
    return d


def reference_tuned_path() -> Path:
    """The shipped gains of ``reference-tuned`` (``lfdo-sweep --classical --json PATH``
    writes such a file)."""
    return models_dir() / REFERENCE_TUNED_FILE


def classical_tuned_path() -> Path:
    """The shipped tuned policies of ``lfdo-sweep --classical``."""
    return models_dir() / CLASSICAL_TUNED_FILE


def read_tuned_json(path):
    """The parsed JSON of a tuned-parameters file, or a ConfigError naming it (``tuned:
    'PATH' is unreadable or not JSON (Type: message)``): every reader of
    ``classical-tuned.json`` and ``reference-tuned.json`` opens them through here."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError, RecursionError) as exc:
        raise ConfigError(f"tuned: {str(path)!r} is unreadable or not JSON "
                          f"({type(exc).__name__}: {exc})") from None


# -- reference-tuned.json -----------------------------------------------------------------
REFERENCE_TUNED = "reference-tuned"
TUNED_KEYS = ("policy", "command", "family", "selection", "effort_budget", "orders")
TUNED_GAINS = GAIN_FIELDS
"""The gain vector (:data:`lfdo_env.core.scenario.GAIN_FIELDS`); a file without the last
three (written before they existed) runs them at the paper's 1.0."""
TUNED_REQUIRED = ("k", "l", "tau")
TUNED_SETTINGS = TUNED_GAINS + ("substeps",)
"""What a ``reference-tuned`` order entry sets: the gains and ``substeps`` (physics
sub-steps per control step, an integer; 1, today's, when absent)."""
TUNED_ORDER_KEYS = TUNED_SETTINGS + ("rms", "effort", "paper_rms", "paper_effort")


def read_tuned(path) -> dict:
    """The tuned gains ``{order: {"k", "l", "tau", ...}}`` of a ``reference-tuned.json``,
    checked (:func:`check_tuned`). Raises ``ConfigError`` naming the file and the field.
    The one reader of that file: :func:`lfdo_env.load_policy` and ``lfdo-eval`` both call
    it."""
    return check_tuned(read_tuned_json(path), f"tuned: {str(path)!r}")


def check_tuned(data, where: str) -> dict:
    """The tuned gains of a parsed ``reference-tuned.json`` document, checked: known keys
    only, the gains positive and finite, the other numbers finite. A ConfigError starting
    with ``where`` (the file) and naming the field otherwise; ``lfdo-sweep --classical``
    checks its document here before writing it."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a JSON object, got {type(data).__name__}")
    unknown = sorted(set(data) - set(TUNED_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown field {unknown[0]!r}; expected {list(TUNED_KEYS)}")
    if data.get("policy", REFERENCE_TUNED) != REFERENCE_TUNED:
        raise ConfigError(f"{where}: policy: expected {REFERENCE_TUNED!r}, got "
                          f"{data.get('policy')!r}")
    orders = data.get("orders")
    if not isinstance(orders, dict) or not orders:
        raise ConfigError(f"{where}: orders: expected a non-empty mapping of order -> gains")

    def number(name, v, positive):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or (positive and v <= 0):
            raise ConfigError(f"{where}: {name}: expected a {'positive ' if positive else ''}"
                              f"finite number, got {v!r}")
        return float(v)

    if "effort_budget" in data:
        number("effort_budget", data["effort_budget"], True)
    out = {}
    for o, entry in orders.items():
        if o not in ("1", "2"):
            raise ConfigError(f"{where}: orders: unknown order {o!r}; expected '1' or '2'")
        if not isinstance(entry, dict):
            raise ConfigError(f"{where}: orders.{o}: expected a mapping, "
                              f"got {type(entry).__name__}")
        bad = sorted(set(entry) - set(TUNED_ORDER_KEYS))
        if bad:
            raise ConfigError(f"{where}: orders.{o}.{bad[0]}: unknown field; expected "
                              f"{list(TUNED_ORDER_KEYS)}")
        for g in TUNED_REQUIRED:
            if g not in entry:
                raise ConfigError(f"{where}: orders.{o}.{g}: missing")
        out[int(o)] = {key: number(f"orders.{o}.{key}", v, key in TUNED_SETTINGS)
                       for key, v in entry.items() if v is not None}
        if "substeps" in out[int(o)]:
            s = out[int(o)]["substeps"]
            if s != int(s):
                raise ConfigError(f"{where}: orders.{o}.substeps: expected a positive "
                                  f"integer, got {entry['substeps']!r}")
            out[int(o)]["substeps"] = int(s)
    return out


__all__ = ["REFERENCE_TUNED_FILE", "CLASSICAL_TUNED_FILE", "models_dir", "ship_aside",
           "SHIP_STAGING", "SHIP_RETIRED",
           "reference_tuned_path", "classical_tuned_path", "read_tuned_json", "read_tuned",
           "check_tuned",
           "TUNED_KEYS", "TUNED_GAINS", "TUNED_REQUIRED", "TUNED_SETTINGS", "TUNED_ORDER_KEYS"]
