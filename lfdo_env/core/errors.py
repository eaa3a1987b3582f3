"""Exceptions raised by lfdo_env for bad input, and the checks that raise them.

Every one is a :class:`ValueError` (so ``except ValueError`` keeps working) and its
message starts with the name of the offending argument.

The checks share one notion of a number: a real (not complex) scalar that is not a
``bool`` (``True`` is not a gain or a count here), not a string, and that converts to a
finite float64 (so ``10**400`` and ``inf`` are refused, never an ``OverflowError``).
Arrays accept the same entries (numeric dtypes only: no bools, strings or complex).
"""

from __future__ import annotations

import difflib
import numbers
import re

import numpy as np


class ConfigError(ValueError):
    """An argument, override or option has a value lfdo_env cannot use."""


class GraphError(ConfigError):
    """The communication graph or the leader links are invalid."""


class UnknownOptionError(ConfigError, TypeError):
    """An unknown keyword argument. A :class:`TypeError`, as Python raises for any unknown
    keyword (frameworks such as TorchRL probe optional keywords and catch exactly that),
    and a :class:`ConfigError`, so ``except ValueError`` keeps working."""


ALIASES = {
    # what other packages (and their users) call a name -> lfdo_env's; only a name among the
    # choices of the refusal at hand is ever suggested
    "n_agents": "n_followers", "num_agents": "n_followers",
    "num_followers": "n_followers", "agents": "n_followers", "followers": "n_followers",
    "n_envs": "num_envs", "nenvs": "num_envs", "num_env": "num_envs", "envs": "num_envs",
    "n_env": "num_envs",
    "topology": "graph", "graph_type": "graph", "adjacency": "graph",
    "horizon": "duration", "episode_length": "duration", "max_steps": "duration",
    "max_episode_steps": "duration", "t_final": "duration", "timestep": "dt",
    "time_step": "dt", "step_size": "dt", "render": "render_mode",
    "test": "heldout", "control_mode": "control",
    "paper-controller": "reference", "paper": "reference", "baseline": "reference",
    "lqr": "lqr-tuned", "ppo": "residual-ppo",
}
"""Common other names of lfdo_env's names (``n_agents`` for ``n_followers``, ``n_envs``
for ``num_envs``, ``held_out`` needs none: case, ``-`` and ``_`` are ignored anyway), read
by :func:`close_matches`."""

MAX_LISTED = 120
"""Longest list of valid names (in characters) that a refusal prints; a longer one is
replaced by a pointer to where the names are listed."""


def _norm(text: str) -> str:
    return re.sub(r"[-_\s.]", "", text.lower())


def close_matches(value, choices, n: int = 3) -> list:
    """Up to ``n`` names of ``choices`` that ``value`` may have meant, best first: the same
    name up to case, ``-``, ``_``, ``.`` and spaces, or a known other name
    (:data:`ALIASES`), alone; else :func:`difflib.get_close_matches` (on lower case).
    Empty for a non-string."""
    if not isinstance(value, str) or not value:
        return []
    names = [c for c in dict.fromkeys(choices) if isinstance(c, str)]
    out = [c for c in names if _norm(c) == _norm(value)]
    alias = ALIASES.get(next((k for k in ALIASES if _norm(k) == _norm(value)), ""))
    if alias in names:
        out.append(alias)
    if not out:  # else the same name spelled otherwise, or its other name: no more guesses
        lower = {c.lower(): c for c in names}
        out = [lower[m] for m in difflib.get_close_matches(value.lower(), list(lower), n, 0.6)]
    return list(dict.fromkeys(m for m in out if m != value))[:n]


MAX_SUGGESTED = 45
"""Most characters of the names a "did you mean" quotes (the best match always)."""


def did_you_mean(value, choices) -> str:
    """``" (did you mean 'a'?)"`` / ``" (did you mean 'a' or 'b'?)"`` for the
    :func:`close_matches` of ``value`` (as many as fit :data:`MAX_SUGGESTED`), or ``""``."""
    quoted: list = []
    for m in close_matches(value, choices):
        if quoted and len(", ".join([*quoted, repr(m)])) > MAX_SUGGESTED:
            break
        quoted.append(repr(m))
    if not quoted:
        return ""
    head = ", ".join(quoted[:-1])
    return f" (did you mean {head + ' or ' if head else ''}{quoted[-1]}?)"


def name_list(choices, where: str | None = None, limit: int = MAX_LISTED) -> str:
    """The valid names as ``"expected one of [...]"`` when that list is short (at most
    ``limit`` characters) or there is no ``where``, else ``"expected one of <count> names
    (see <where>)"``, ``where`` saying where they are listed (``"lfdo-eval --list"``)."""
    names = list(choices)
    text = repr(names)
    if where is None or len(text) <= limit:
        return f"expected one of {text}"
    return f"expected one of {len(names)} names (see {where})"


def unknown_name(label: str, value, choices, what: str = "value", where: str | None = None,
                 also: str = "") -> str:
    """The message refusing the name ``value`` of the argument ``label``: ``"label:
    unknown <what> 'x' (did you mean 'y'?); expected one of [...]"`` (for a long list of
    names, :func:`name_list`'s pointer ``where`` instead), then ``also`` (e.g. ``" or a
    mixture such as 'a+b'"``): short whatever the number of names."""
    return (f"{label}: unknown {what} {_short(value)}{did_you_mean(value, choices)}; "
            f"{name_list(choices, where)}{also}")


def unknown_option(name: str, where: str, choices=()) -> UnknownOptionError:
    """The error for an unknown keyword ``name``: the valid names ``choices`` it may have
    meant first (:func:`did_you_mean`), then ``where`` (where the valid ones are listed,
    or the list)."""
    return UnknownOptionError(f"{name}: got an unexpected keyword argument {name!r}"
                              f"{did_you_mean(name, choices)}; {where}")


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
    """``value`` if it is one of the names ``choices``, else a ConfigError naming ``name``
    with the close matches first (:func:`unknown_name`)."""
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(unknown_name(name, value, sorted(choices)))
    return value
