"""Leader inputs and disturbances: pure functions of time and their parameters.

Every agent's disturbance ``f_i(t)`` and the leader's input ``u0(t)`` are
:class:`Signal` objects. A parametric signal is

    s(t) = c + r t + sum_m A_m sin(w_m t + phi_m) + sum_p h_p [t >= t_p]

(per axis), which covers constants, ramps, sinusoids, steps and their sums, and is
evaluated inside the compiled core. :func:`smooth_random` is a template whose
amplitudes and phases are drawn at reset from the environment's RNG; user callables
wrap any ``f(t) -> array (dim,)`` (evaluated in Python, slower).

Rate bounds: ``rate_bound(dim)`` is an upper bound of ``sup_t ||s'(t)||_2``, the
quantities ``w``, ``q0``, ``q1`` of the paper's Assumptions 1-2 are built from them in
:mod:`lfdo_env.core.theory`. It is ``inf`` for steps and ``None`` when unknown.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .errors import (
    ConfigError,
    _short,
    check_array,
    check_int,
    check_nonneg,
    check_real,
    close_matches,
)


def _vec(name: str, value) -> np.ndarray:
    try:
        arr = np.atleast_1d(check_array(name, value))
    except ConfigError:
        arr = None
    if arr is None or arr.ndim != 1 or arr.shape[0] == 0:
        raise ConfigError(f"{name}: expected a finite scalar or 1-D array, got {_short(value)}")
    return arr


def _num(name: str, value) -> float:
    """A finite real scalar parameter (times, frequencies): NaN would make a step never
    fire and a sinusoid NaN, so it is refused here, not in the kernel."""
    return check_real(name, value)


def _fit(arr: np.ndarray, dim: int, name: str) -> np.ndarray:
    if arr.shape[0] == dim:
        return arr
    if arr.shape[0] == 1:
        return np.repeat(arr, dim)
    raise ConfigError(f"{name}: has {arr.shape[0]} axes but dim={dim}")


class Signal:
    """Base class: a (possibly random) signal of time with ``dim`` axes."""

    def sample(self, rng: np.random.Generator, dim: int) -> Signal:
        """Concrete signal for one episode (random templates draw here)."""
        return self

    def rate_bound(self, dim: int = 1) -> float | None:
        raise NotImplementedError

    def __call__(self, t, dim: int = 1) -> np.ndarray:
        """Values at times ``t``: shape ``t.shape + (dim,)``."""
        raise NotImplementedError

    def __add__(self, other: Signal) -> Signal:
        if not isinstance(other, Signal):
            return NotImplemented
        return Sum((self, other))


@dataclass(frozen=True, eq=False)
class Parametric(Signal):
    """``c + r t + sum_m A_m sin(w_m t + phi_m) + sum_p h_p [t >= t_p]``.

    ``const``, ``slope``: (1,) or (dim,); ``sines``: tuple of (A, w, phi) with A, phi
    (1,) or (dim,) and scalar frequency w in rad/s; ``steps``: tuple of (t_p, h_p).
    """

    const: np.ndarray = field(default_factory=lambda: np.zeros(1))
    slope: np.ndarray = field(default_factory=lambda: np.zeros(1))
    sines: tuple = ()
    steps: tuple = ()
    label: str = ""

    def __post_init__(self):
        # Every parameter finite (the constructors below name their own arguments; this
        # catches a Parametric built by hand). Arrays are normalised to 1-D float.
        s = object.__setattr__
        what = f"signal {self.label}" if self.label else "signal"
        s(self, "const", _vec(f"{what} const", self.const))
        s(self, "slope", _vec(f"{what} slope", self.slope))
        sines = []
        for m, term in enumerate(self.sines):
            try:
                a, w, p = term
            except (TypeError, ValueError):
                raise ConfigError(f"{what} sines[{m}]: expected (amplitude, frequency, phase), "
                                  f"got {term!r}") from None
            sines.append((_vec(f"{what} sines[{m}] amplitude", a),
                          _num(f"{what} sines[{m}] frequency", w),
                          _vec(f"{what} sines[{m}] phase", p)))
        s(self, "sines", tuple(sines))
        steps = []
        for q, term in enumerate(self.steps):
            try:
                tp, hgt = term
            except (TypeError, ValueError):
                raise ConfigError(f"{what} steps[{q}]: expected (time, height), "
                                  f"got {term!r}") from None
            steps.append((_num(f"{what} steps[{q}] time", tp),
                          _vec(f"{what} steps[{q}] height", hgt)))
        s(self, "steps", tuple(steps))

    def axes(self) -> int:
        sizes = {self.const.shape[0], self.slope.shape[0]}
        for a, _, p in self.sines:
            sizes |= {a.shape[0], p.shape[0]}
        for _, hgt in self.steps:
            sizes.add(hgt.shape[0])
        sizes.discard(1)
        if len(sizes) > 1:
            raise ConfigError(f"signal {self.label or self}: inconsistent axis counts {sizes}")
        return sizes.pop() if sizes else 1

    def rate_bound(self, dim: int = 1) -> float:
        if self.steps:
            return float("inf")
        per_axis = np.abs(_fit(self.slope, dim, "signal")).copy()
        for a, w, _ in self.sines:
            per_axis += np.abs(_fit(a, dim, "signal")) * abs(w)
        return float(np.linalg.norm(per_axis))

    def __call__(self, t, dim: int = 1) -> np.ndarray:
        t = np.asarray(t, dtype=float)[..., None]
        out = _fit(self.const, dim, "signal") + _fit(self.slope, dim, "signal") * t
        for a, w, p in self.sines:
            out = out + _fit(a, dim, "signal") * np.sin(w * t + _fit(p, dim, "signal"))
        for tp, hgt in self.steps:
            out = out + _fit(hgt, dim, "signal") * (t >= tp)
        return out

    def __repr__(self) -> str:
        return self.label or (f"Parametric(const={self.const.tolist()}, "
                              f"slope={self.slope.tolist()}, "
                              f"sines={len(self.sines)}, steps={len(self.steps)})")


@dataclass(frozen=True, eq=False)
class Sum(Signal):
    terms: tuple

    def sample(self, rng, dim):
        return _merge([t.sample(rng, dim) for t in self.terms], dim)

    def rate_bound(self, dim: int = 1):
        bounds = [t.rate_bound(dim) for t in self.terms]
        return None if any(b is None for b in bounds) else float(sum(bounds))

    def __call__(self, t, dim: int = 1):
        return sum(term(t, dim) for term in self.terms)

    def __repr__(self) -> str:
        return " + ".join(repr(t) for t in self.terms)


def _merge(parts: list, dim: int) -> Signal:
    if not all(isinstance(p, Parametric) for p in parts):
        return Sum(tuple(parts))
    return Parametric(
        const=sum(_fit(p.const, dim, "signal") for p in parts),
        slope=sum(_fit(p.slope, dim, "signal") for p in parts),
        sines=tuple(s for p in parts for s in p.sines),
        steps=tuple(s for p in parts for s in p.steps),
        label=" + ".join(repr(p) for p in parts),
    )


@dataclass(frozen=True, eq=False)
class FromCallable(Signal):
    """A user function ``fn(t: float) -> float or array (dim,)``.

    ``rate`` is the user's bound on ``||fn'(t)||`` (``None`` if unknown). Evaluated in
    Python at every integration point, so much slower than a parametric signal.
    """

    fn: Callable
    rate: float | None = None
    label: str = ""
    name: str = ""
    """The argument the callable was given as (``disturbance``, ``u0``, ...): errors name it."""

    def __post_init__(self):
        if not callable(self.fn):
            raise ConfigError(f"signal fn: expected a callable t -> value, got {self.fn!r}")
        if self.rate is not None:
            r = check_real("signal rate", self.rate) if self.rate != float("inf") else self.rate
            if r < 0:
                raise ConfigError(f"signal rate: expected a non-negative bound, got {self.rate!r}")

    def rate_bound(self, dim: int = 1):
        return self.rate

    def __call__(self, t, dim: int = 1):
        t = np.asarray(t, dtype=float)
        vals = np.array([self._value(float(s), dim) for s in t.ravel()])
        if not np.all(np.isfinite(vals)):
            raise ConfigError(f"{self.name or 'signal'}: the callable {self!r} returned a "
                              "non-finite value")
        return vals.reshape(t.shape + (dim,))

    def _value(self, s: float, dim: int) -> np.ndarray:
        """``fn(s)`` as a float array of shape ``(dim,)`` (a scalar is broadcast), or a
        ConfigError naming the argument and what the callable returned."""
        out = self.fn(s)
        try:
            raw = np.asarray(out)
            if raw.dtype.kind not in "fiu":
                raise TypeError
            return np.broadcast_to(raw.astype(float), (dim,))
        except (TypeError, ValueError, OverflowError):
            got = (f"an array of shape {out.shape} and dtype {out.dtype}"
                   if isinstance(out, np.ndarray) else " ".join(_short(out).split()))
            raise ConfigError(f"{self.name or 'signal'}: the callable {self!r} returned "
                              f"{got} at t={s:g}; expected a real number or an "
                              f"array of shape ({dim},)") from None

    def __repr__(self) -> str:
        return self.label or f"FromCallable({getattr(self.fn, '__name__', self.fn)!r})"


@dataclass(frozen=True, eq=False)
class SmoothRandom(Signal):
    """Template: a random sum of ``n_terms`` sinusoids with ``sup ||s'|| <= rate``.

    At :meth:`sample`, frequencies are drawn uniformly in ``freq_range`` (rad/s), phases
    uniformly, and amplitudes scaled so that the per-axis derivative bound is
    ``rate / sqrt(dim)``; ``offset`` is added (a constant).
    """

    rate: float
    n_terms: int = 3
    freq_range: tuple = (0.05, 0.5)
    offset: float = 0.0

    def __post_init__(self):
        s = object.__setattr__
        s(self, "rate", check_nonneg("smooth_random rate", self.rate))
        s(self, "n_terms", check_int("smooth_random n_terms", self.n_terms, 1, 1000))
        try:
            lo, hi = self.freq_range
        except (TypeError, ValueError):
            raise ConfigError(f"smooth_random freq_range: expected (low, high), got "
                              f"{self.freq_range!r}") from None
        lo = check_real("smooth_random freq_range", lo)
        hi = check_real("smooth_random freq_range", hi)
        if not 0 < lo <= hi:
            raise ConfigError(f"smooth_random freq_range: expected 0 < low <= high, got "
                              f"{self.freq_range!r}")
        s(self, "freq_range", (lo, hi))
        s(self, "offset", check_real("smooth_random offset", self.offset))

    def sample(self, rng, dim):
        w = rng.uniform(*self.freq_range, size=self.n_terms)
        weights = rng.dirichlet(np.ones(self.n_terms), size=dim).T  # (n_terms, dim)
        sign = rng.choice([-1.0, 1.0], size=(self.n_terms, dim))
        phase = rng.uniform(0, 2 * np.pi, size=(self.n_terms, dim))
        amp = sign * weights * (self.rate / np.sqrt(dim)) / w[:, None]
        sines = tuple((amp[m], float(w[m]), phase[m]) for m in range(self.n_terms))
        return Parametric(const=np.full(1, float(self.offset)), sines=sines,
                          label=f"smooth_random(rate={self.rate:g}, sampled)")

    def rate_bound(self, dim: int = 1):
        return float(self.rate)

    def __call__(self, t, dim: int = 1):
        raise ConfigError("signal: a smooth_random template has no values until sampled; "
                          "call .sample(rng, dim) first")

    def __repr__(self) -> str:
        return f"smooth_random(rate={self.rate:g}, n_terms={self.n_terms})"


# ----------------------------------------------------------------- constructors
def constant(value=0.0) -> Parametric:
    """``s(t) = value``."""
    return Parametric(const=_vec("constant", value), label=f"constant({value})")


def ramp(slope, offset=0.0) -> Parametric:
    """``s(t) = offset + slope * t`` (the paper's follower disturbances ``c_i t``)."""
    return Parametric(const=_vec("ramp offset", offset), slope=_vec("ramp slope", slope),
                      label=f"ramp({slope})")


def sinusoid(amplitude, frequency, phase=0.0) -> Parametric:
    """``s(t) = amplitude * sin(frequency * t + phase)``, frequency in rad/s."""
    w = _num("sinusoid frequency", frequency)
    return Parametric(sines=((_vec("sinusoid amplitude", amplitude), w,
                              _vec("sinusoid phase", phase)),),
                      label=f"sinusoid({amplitude}, {w:g})")


def cosine(amplitude, frequency) -> Parametric:
    """``s(t) = amplitude * cos(frequency * t)`` (the paper's ``u0`` and ``f0``)."""
    p = sinusoid(amplitude, frequency, np.pi / 2)
    return Parametric(sines=p.sines, label=f"{amplitude}*cos({frequency:g} t)")


def step(time, height, initial=0.0) -> Parametric:
    """``s(t) = initial + height * [t >= time]`` (violates the rate assumption: bound inf)."""
    tp = _num("step time", time)
    return Parametric(const=_vec("step initial", initial),
                      steps=((tp, _vec("step height", height)),),
                      label=f"step({tp:g}, {height})")


def smooth_random(rate: float, n_terms: int = 3, freq_range=(0.05, 0.5),
                  offset=0.0) -> SmoothRandom:
    """Random smooth signal with ``sup_t ||s'(t)|| <= rate``, drawn at reset."""
    return SmoothRandom(rate, n_terms, freq_range, offset)  # validated there


def as_signal(name: str, value) -> Signal:
    """Coerce a number, array or callable into a :class:`Signal`, naming ``name`` on error."""
    if isinstance(value, Signal):
        return value
    if callable(value):
        return FromCallable(value, name=name)
    if isinstance(value, (int, float, np.integer, np.floating, np.ndarray, list, tuple)) \
            and not isinstance(value, (bool, np.bool_)):
        try:
            return constant(value)
        except ConfigError:
            pass
    hint = ""
    if isinstance(value, str):  # a signal is built, not named: say which constructor
        found = close_matches(value, SIGNAL_NAMES, 1)
        hint = f" (a name; did you mean lfdo_env.signals.{found[0]}(...)?)" if found else ""
    raise ConfigError(f"{name}: expected a Signal (constant, ramp, sinusoid, step, "
                      f"smooth_random, sums), a number or a callable t -> value, got "
                      f"{_short(value)}{hint}")


SIGNAL_NAMES = ("constant", "ramp", "sinusoid", "cosine", "step", "smooth_random")
"""The signal constructors of this module (what a signal given by name may have meant)."""


# ----------------------------------------------------------------- packing for the kernel
def pack(channels: list, dim: int, n_sin: int, n_step: int) -> np.ndarray:
    """Pack concrete signals into the kernel layout ``(C, 2 + 3 n_sin + 2 n_step)``.

    ``channels`` lists one concrete signal per agent (u0, f0, f_1..f_N); each expands to
    ``dim`` channels. Callables contribute zeros (their values travel in ``extra``).
    """
    width = 2 + 3 * n_sin + 2 * n_step
    out = np.zeros((len(channels) * dim, width))
    for k, sig in enumerate(channels):
        rows = slice(k * dim, (k + 1) * dim)
        if not isinstance(sig, Parametric):
            continue
        out[rows, 0] = _fit(sig.const, dim, "signal")
        out[rows, 1] = _fit(sig.slope, dim, "signal")
        for m, (a, w, p) in enumerate(sig.sines):
            out[rows, 2 + 3 * m] = _fit(a, dim, "signal")
            out[rows, 3 + 3 * m] = w
            out[rows, 4 + 3 * m] = _fit(p, dim, "signal")
        base = 2 + 3 * n_sin
        for q, (tp, hgt) in enumerate(sig.steps):
            out[rows, base + 2 * q] = tp
            out[rows, base + 2 * q + 1] = _fit(hgt, dim, "signal")
    return out


def counts(sig: Signal) -> tuple[int, int]:
    """(number of sinusoid terms, number of steps) of a concrete signal."""
    if isinstance(sig, Parametric):
        return len(sig.sines), len(sig.steps)
    return 0, 0
