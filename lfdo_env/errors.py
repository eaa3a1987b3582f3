"""Exceptions raised by lfdo_env for bad input.

Every one is a :class:`ValueError` (so ``except ValueError`` keeps working) and its
message starts with the name of the offending argument.
"""

from __future__ import annotations

import numpy as np


class ConfigError(ValueError):
    """An argument, override or option has a value lfdo_env cannot use."""


class GraphError(ConfigError):
    """The communication graph or the leader links are invalid."""


def check_array(name: str, value, shape: tuple | None = None, *, finite: bool = True,
                nonneg: bool = False, dtype=float) -> np.ndarray:
    """Convert ``value`` to an array and check it, naming ``name`` in any error.

    ``shape`` entries may be ``None`` (any size). Raises :class:`ConfigError`.
    """
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name}: expected a numeric array, got {value!r} ({exc})") from None
    if shape is not None:
        ok = arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape))
        if not ok:
            want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
            raise ConfigError(f"{name}: expected shape {want} but found {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name}: every entry must be finite, found {arr[~np.isfinite(arr)][:3]}")
    if nonneg and np.any(arr < 0):
        raise ConfigError(f"{name}: every entry must be non-negative, found {arr[arr < 0][:3]}")
    return arr


def check_positive(name: str, value) -> float:
    """A finite, strictly positive scalar."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected a positive number, got {value!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise ConfigError(f"{name}: expected a positive finite number, got {value!r}")
    return v


def check_choice(name: str, value, choices) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(f"{name}: unknown value {value!r}; expected one of {sorted(choices)}")
    return value
