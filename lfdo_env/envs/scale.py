"""Scales measured on the base controller's own episodes: the residual scale matched to its
base (lfdo-train's ``--residual-scale auto`` and the BenchMARL tasks' default, one rule,
:data:`AUTO_SCALE_RULE`, docs/baselines.md) and the observation statistics of the BenchMARL
tasks' ``obs_norm`` (:func:`base_obs_stats`, :data:`OBS_NORM_RULE`).

A residual action ``a`` in [-1, 1] adds ``residual_scale * a`` to the base controller's
input. A constant scale (20, v0's) is small next to a stiff base's inputs and large next to
the paper's controller's; half the base's own median input gives every base a residual of
the same relative authority."""

from __future__ import annotations

import numpy as np

from ..core import layout as lo
from .batched import BatchedEnv

AUTO_SCALE_RULE = ("residual_scale = 0.5 * median |u_i| of the base controller under the "
                   "zero residual, over one episode of each of num_envs environments of the "
                   "run's first family (seeds seed + e * N), every step, follower and axis")
"""The documented rule (docs/baselines.md), recorded beside the scale it gave."""

_CACHE: dict = {}


def auto_residual_scale(env_kwargs: dict, num_envs: int, seed: int) -> float:
    """:data:`AUTO_SCALE_RULE` on the envs of ``env_kwargs`` (:func:`lfdo_env.make_env`
    options; a ``family`` mixture ``"a+b"`` counts its first family; ``residual_scale`` is
    ignored): half the median ``|u_i|`` of the zero residual, rounded to 3 significant
    digits, at least 1e-3 (a base that needs no input still gets a residual). The batched
    core is stepped as a training VecEnv steps it (finished environments reset at once),
    without stable-baselines3; the same arguments give the same number, measured once."""
    kw, key = _first_family(
        {k: v for k, v in env_kwargs.items() if k != "residual_scale"}, num_envs, seed)
    if key not in _CACHE:
        _CACHE[key] = _median_input(kw, num_envs, seed)
    return _CACHE[key]


def _first_family(env_kwargs: dict, num_envs: int, seed: int) -> tuple:
    """``(kwargs, cache key)`` of a measurement on the base's episodes: a ``family``
    mixture ``"a+b"`` counts its first family."""
    kw = dict(env_kwargs)
    if isinstance(kw.get("family"), str):
        kw["family"] = kw["family"].split("+")[0]
    return kw, repr(sorted(kw.items(), key=lambda kv: kv[0])) + f"|{num_envs}|{seed}"


def _median_input(kw: dict, num_envs: int, seed: int) -> float:
    core = BatchedEnv(num_envs=num_envs, seed=seed, residual_scale=1.0, **kw)
    core.reset()
    zero = np.zeros((core.E, core.n, core.dim))
    mags = []
    for _ in range(int(core.n_steps.max())):
        _, _, terminated, truncated = core.step(zero)
        mags.append(np.abs(core.batch.out[:, lo.OUT_U]).ravel())
        ended = terminated | truncated
        if ended.any():
            core.reset_envs(np.flatnonzero(ended))
    core.close()
    med = float(np.median(np.concatenate(mags)))
    return max(float(f"{0.5 * med:.3g}"), 1e-3)


OBS_NORM_RULE = ("observation and state entries standardised by their mean and standard "
                 "deviation over one episode of the base controller under the zero residual "
                 "on each of num_envs environments of the first family (seeds seed + e * N), "
                 "every step and follower; an entry that does not vary (std < 1e-6) is only "
                 "shifted")
"""What :func:`base_obs_stats` measures (the BenchMARL tasks' ``obs_norm``)."""

_STATS: dict = {}


def base_obs_stats(env_kwargs: dict, num_envs: int, seed: int) -> dict:
    """:data:`OBS_NORM_RULE` on the envs of ``env_kwargs`` (as
    :func:`auto_residual_scale`: a mixture counts its first family): ``{"observation":
    (mean, std), "state": (mean, std)}``, float64 arrays of one follower's ``obs_dim`` and
    of ``state_dim`` entries, the std at least 1e-6 (a constant entry gets 1). Stepped with
    the env's own residual scale (the zero action does not depend on it); the same
    arguments give the same numbers, measured once per process."""
    kw, key = _first_family(env_kwargs, num_envs, seed)
    if key not in _STATS:
        _STATS[key] = _base_stats(kw, num_envs, seed)
    return {k: (m.copy(), s.copy()) for k, (m, s) in _STATS[key].items()}


def _base_stats(kw: dict, num_envs: int, seed: int) -> dict:
    core = BatchedEnv(num_envs=num_envs, seed=seed, **kw)
    obs = [core.reset().reshape(-1, core.feats.obs.shape[-1]).copy()]
    states = [core.state().copy()]
    zero = np.zeros((core.E, core.n, core.dim))
    live = np.ones(core.E, bool)  # one episode per env: rows of finished envs are dropped
    for _ in range(int(core.n_steps.max())):
        o, _, terminated, truncated = core.step(zero)
        if not live.any():
            break
        obs.append(o[live].reshape(-1, o.shape[-1]).copy())
        states.append(core.state()[live].copy())
        live &= ~(terminated | truncated)
    core.close()

    def moments(rows):
        x = np.concatenate(rows)
        x = x[np.isfinite(x).all(axis=1)]
        std = x.std(axis=0)
        return x.mean(axis=0), np.where(std < 1e-6, 1.0, std)

    return {"observation": moments(obs), "state": moments(states)}
