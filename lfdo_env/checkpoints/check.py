"""The policy checker: what ``pettingzoo.test.parallel_api_test`` is for an env,
:func:`check_policy` is for a policy object that ``lfdo-eval`` (and
``lfdo_env.baselines.evaluate_policy``) will roll. It builds the env the policy asks for,
resets it, calls the policy the way the evaluation does and steps once, and names in one
line what is missing or wrong, so that a bad policy is refused before any episode runs
instead of becoming error rows after all of them."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ..core.errors import ConfigError, _short
from ..envs import make_env
from .config import POLICY_KEYS

ENV_OPTION_KEYS = POLICY_KEYS + ("controller",)
"""The keys a policy's ``env_options`` may set: its interface (:data:`POLICY_KEYS`) and the
base ``controller`` a residual sits on; the scenario comes from the evaluation."""

INTERFACE = ("a policy is a callable policy(obs) -> actions on an observation array (n, "
             "obs_dim) giving actions (n, dim), with env_options (a dict of make_env "
             "options, {} for the env's defaults) and obs_dim (an int, or None)")
"""What lfdo-eval calls, in one sentence (every message of :func:`check_policy` ends
with it where the interface itself is at fault)."""


class PolicyLayoutError(ConfigError):
    """The policy reads observations of another length or layout than the scenario's:
    ``lfdo-eval`` skips such a scenario (its rows say so) instead of refusing the run."""


def _scenario(order: int) -> str:
    return "paper" if order == 2 else "paper-first-order"


def check_policy(policy, name: str | None = None, order: int = 2, scenario: str | None = None,
                 seed: int = 0) -> None:
    """Check that ``policy`` can be evaluated, before any episode: raise a
    :class:`~lfdo_env.errors.ConfigError` of one line naming the policy and what is
    missing or wrong; return None when it passes.

    The interface (:class:`~lfdo_env.checkpoints.LearnedPolicy`'s, which ``lfdo-eval``
    calls): ``policy(obs)`` with ``obs`` an array ``(n, obs_dim)`` of float32 (the
    observations of every follower of the episodes that step together, stacked) returns
    actions ``(n, dim)`` (``(n,)`` when dim is 1), finite numbers; ``policy.env_options``
    is a dict of :func:`lfdo_env.make_env` options among :data:`ENV_OPTION_KEYS` (``{}``:
    the env's defaults); ``policy.obs_dim``, if set (not None), is the observation length
    it reads; a ``check_env(env)`` method, if present, refuses an env of another layout.

    What runs: the env of ``scenario`` (default ``paper``, or ``paper-first-order`` for
    ``order=1``) with the policy's env options, ``reset(seed=seed)``, one call on the
    followers' observations, one on two episodes' worth stacked (lfdo-eval batches
    episodes), and one ``env.step`` with the actions. What it names: no ``env_options``
    or one that is not a dict, a key the policy may not set or a value the env refuses, an
    observation length or layout other than the policy's (:class:`PolicyLayoutError`), an
    exception in the call, actions that are not an array of numbers, of the wrong shape,
    or NaN/inf, and a step that fails.

    >>> import numpy as np, lfdo_env as L
    >>> class Zero:
    ...     env_options, obs_dim = {}, None
    ...     def __call__(self, obs):
    ...         return np.zeros((len(obs), 1), np.float32)
    >>> L.check_policy(Zero(), "zero")
    >>> class Nameless:
    ...     def __call__(self, obs):
    ...         return np.zeros((len(obs), 1), np.float32)
    >>> L.check_policy(Nameless(), "nameless")
    Traceback (most recent call last):
    ...
    lfdo_env.core.errors.ConfigError: policy 'nameless': has no env_options ...
    """
    where = f"policy {name!r}" if name is not None else f"policy {_short(policy)}"
    try:
        _check(policy, order, scenario or _scenario(order), seed)
    except PolicyLayoutError as exc:
        raise PolicyLayoutError(f"{where}: {exc}") from None
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _check(policy, order: int, scenario: str, seed: int) -> None:
    if not callable(policy):
        raise ConfigError(f"is a {type(policy).__name__}, not callable; {INTERFACE}")
    if not hasattr(policy, "env_options"):
        raise ConfigError("has no env_options (the make_env options it acts in, e.g. "
                          "{'control': 'residual'}; set policy.env_options = {} for the env's "
                          "defaults)")
    options = policy.env_options
    if not isinstance(options, Mapping):
        raise ConfigError(f"env_options is a {type(options).__name__}, not a dict of make_env "
                          "options")
    bad = [k for k in options if k not in ENV_OPTION_KEYS]
    if bad:
        raise ConfigError(f"env_options sets {bad[0]!r}; a policy may set only "
                          f"{list(ENV_OPTION_KEYS)} (the scenario comes from the evaluation)")
    try:
        env = make_env(scenario, **dict(options))
    except ConfigError as exc:
        raise ConfigError(f"env_options {_short(dict(options))} do not build an env: {exc}") \
            from None
    agents = list(env.possible_agents)
    obs_len = int(env.observation_space(agents[0]).shape[0])
    dim = int(env.action_space(agents[0]).shape[0])
    obs_dim = getattr(policy, "obs_dim", None)
    if obs_dim is not None and obs_dim != obs_len:
        raise PolicyLayoutError(
            f"obs_dim is {obs_dim!r}, but {scenario!r} (order {env.order}, dim {env.dim}) with "
            f"its env_options {_short(dict(options))} observes {obs_len} numbers per follower; "
            "set obs_dim to the length it reads (None: any), or leave out the scenarios of "
            "another order or dim")
    if hasattr(policy, "check_env"):
        try:
            policy.check_env(env)
        except ConfigError as exc:
            raise PolicyLayoutError(str(exc)) from None
    obs, _ = env.reset(seed=seed)
    arr = np.stack([obs[a] for a in agents]).astype(np.float32)
    acts = _call(policy, arr, len(agents), dim)
    _call(policy, np.concatenate([arr, arr]), 2 * len(agents), dim)
    try:
        env.step({a: acts[i].reshape(dim) for i, a in enumerate(agents)})
    except Exception as exc:
        raise ConfigError(f"its actions fail env.step ({type(exc).__name__}: "
                          f"{_first_line(exc)})") from None


def _first_line(exc) -> str:
    return str(exc).splitlines()[0] if str(exc) else ""


def _call(policy, arr: np.ndarray, n: int, dim: int) -> np.ndarray:
    """``policy(arr)`` as an array ``(n, dim)``, checked."""
    try:
        got = policy(arr)
    except ConfigError as exc:
        raise ConfigError(f"on observations of shape {arr.shape} float32: {exc}") from None
    except Exception as exc:
        raise ConfigError(f"raised {type(exc).__name__} ({_first_line(exc)[:200]}) when called "
                          f"on observations of shape {arr.shape} float32; {INTERFACE}") from None
    if isinstance(got, Mapping):
        raise ConfigError(f"returned a dict on an observation array of shape {arr.shape}; "
                          f"{INTERFACE}")
    try:
        out = np.asarray(got)
    except Exception as exc:
        raise ConfigError(f"returned {type(got).__name__}, not an array of actions "
                          f"({type(exc).__name__})") from None
    if out.dtype.kind not in "fiu":
        raise ConfigError(f"returned actions of dtype {out.dtype} on observations of shape "
                          f"{arr.shape}; expected numbers (float32)")
    if out.shape != (n, dim) and not (dim == 1 and out.shape == (n,)):
        raise ConfigError(f"returned actions of shape {out.shape} on observations of shape "
                          f"{arr.shape}; expected ({n}, {dim}): one action of length {dim} per "
                          "row (lfdo-eval stacks the followers of several episodes)")
    if not np.isfinite(out).all():
        bad = int((~np.isfinite(out)).reshape(n, -1).any(axis=1).sum())
        raise ConfigError(f"returned NaN or inf actions for {bad} of {n} followers on "
                          f"observations of shape {arr.shape}")
    return out.reshape(n, dim)


__all__ = ["check_policy", "PolicyLayoutError", "ENV_OPTION_KEYS"]
