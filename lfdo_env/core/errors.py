"""Exceptions raised by lfdo_env for bad input, and the checks that raise them.

Every one is a :class:`ValueError` (so ``except ValueError`` keeps working) and its
message starts with the name of the offending argument.

The checks share one notion of a number: a real (not complex) scalar that is not a
``bool`` (``True`` is not a gain or a count here), not a string, and that converts to a
finite float64 (so ``10**400`` and ``inf`` are refused, never an ``OverflowError``).
Arrays accept the same entries (numeric dtypes only: no bools, strings or complex).
"""

from __future__ import annotations

import numbers

import numpy as np


class ConfigError(ValueError):
    """An argument, override or option has a value lfdo_env cannot use."""


class GraphError(ConfigError):
    """The communication graph or the leader links are invalid."""


class UnknownOptionError(ConfigError, TypeError):
    """An unknown keyword argument. A :class:`TypeError`, as Python raises for any unknown
    keyword (frameworks such as TorchRL probe optional keywords and catch exactly that),
    and a :class:`ConfigError`, so ``except ValueError`` keeps working."""


def unknown_option(name: str, where: str) -> UnknownOptionError:
    """The error for an unknown keyword ``name``; ``where`` lists the valid ones."""
    return UnknownOptionError(f"{name}: got an unexpected keyword argument {name!r}; {where}")


FLOAT32_SAFE = 1e30
"""Magnitude below which observations, rewards and states are guaranteed to fit float32
(max 3.4e38) with room for sums over followers; beyond it an environment is diverged."""

_BAD_SCALARS = (bool, np.bool_, str, bytes, complex, np.complexfloating)


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _real(name: str, value, what: str) -> float:
    """``value`` as a float, or a ConfigError saying it is not ``what``."""
    if isinstance(value, _BAD_SCALARS) or (isinstance(value, np.ndarray) and value.ndim != 0):
        raise ConfigError(f"{name}: expected {what}, got {_short(value)}")
    if isinstance(value, np.ndarray) and value.dtype.kind not in "fiu":
        raise ConfigError(f"{name}: expected {what}, got {_short(value)}")
    if not isinstance(value, (numbers.Real, np.ndarray, np.number)):
        raise ConfigError(f"{name}: expected {what}, got {_short(value)} "
                          f"({type(value).__name__})")
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(f"{name}: expected {what}, got {_short(value)} "
                          "(not representable as a float64)") from None
    if not np.isfinite(v):
        raise ConfigError(f"{name}: expected {what}, got {_short(value)}")
    return v


def check_real(name: str, value) -> float:
    """A finite real scalar (not a bool, string, complex or array)."""
    return _real(name, value, "a finite real number")


def check_positive(name: str, value, maximum: float | None = None) -> float:
    """A finite, strictly positive scalar (at most ``maximum`` if given)."""
    v = _real(name, value, "a positive finite number")
    if v <= 0:
        raise ConfigError(f"{name}: expected a positive finite number, got {_short(value)}")
    if maximum is not None and v > maximum:
        raise ConfigError(f"{name}: must be at most {maximum:g}, got {_short(value)}")
    return v


def check_nonneg(name: str, value) -> float:
    """A finite, non-negative scalar."""
    v = _real(name, value, "a non-negative finite number")
    if v < 0:
        raise ConfigError(f"{name}: expected a non-negative finite number, got {_short(value)}")
    return v


def check_int(name: str, value, minimum: int | None = 1, maximum: int | None = None, *,
              allow_float: bool = False) -> int:
    """An integer in ``[minimum, maximum]`` (bools refused; whole floats such as ``5.0``
    only with ``allow_float``). Returns a Python int."""
    rng = (f" in [{minimum}, {maximum}]" if maximum is not None else
           f" >= {minimum}" if minimum is not None else "")
    what = f"an integer{rng}"
    if isinstance(value, (bool, np.bool_)):
        raise ConfigError(f"{name}: expected {what}, got {value!r} (a bool)")
    if isinstance(value, (numbers.Integral, np.integer)):
        v = int(value)
    elif allow_float and isinstance(value, (float, np.floating)) and np.isfinite(value) \
            and float(value).is_integer():
        v = int(value)
    else:
        raise ConfigError(f"{name}: expected {what}, got {_short(value)}")
    if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        raise ConfigError(f"{name}: expected {what}, got {_short(value)}")
    return v


def check_bool(name: str, value) -> bool:
    """A real boolean (``bool`` or ``numpy.bool_``): ``bool("no")`` is True, so strings,
    numbers and None are refused."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise ConfigError(f"{name}: expected True or False, got {_short(value)}")


def check_array(name: str, value, shape: tuple | None = None, *, finite: bool = True,
                nonneg: bool = False, dtype=float) -> np.ndarray:
    """Convert ``value`` to an array and check it, naming ``name`` in any error.

    Entries must be real numbers: bools, strings, complex numbers and objects are
    refused, as are integers too large for float64. ``shape`` entries may be ``None``
    (any size). Raises :class:`ConfigError`.
    """
    try:
        raw = np.asarray(value)
        kind = raw.dtype.kind
        if kind in "bcUSVMm" or (kind == "O" and any(isinstance(v, _BAD_SCALARS)
                                                     for v in raw.ravel().tolist())):
            raise TypeError(f"entries of dtype {raw.dtype} are not real numbers")
        arr = (raw.astype(dtype, copy=False) if kind != "O"
               else np.asarray(raw.tolist(), dtype=dtype))
    except (TypeError, ValueError, OverflowError) as exc:
        raise ConfigError(f"{name}: expected a numeric array, "
                          f"got {_short(value)} ({exc})") from None
    if shape is not None:
        ok = arr.ndim == len(shape) and all(s is None or s == a
                                            for s, a in zip(shape, arr.shape, strict=False))
        if not ok:
            want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
            raise ConfigError(f"{name}: expected shape {want} but found {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name}: every entry must be finite, found {arr[~np.isfinite(arr)][:3]}")
    if nonneg and np.any(arr < 0):
        raise ConfigError(f"{name}: every entry must be non-negative, found {arr[arr < 0][:3]}")
    return arr


def check_choice(name: str, value, choices) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(f"{name}: unknown value {_short(value)}; "
                          f"expected one of {sorted(choices)}")
    return value
