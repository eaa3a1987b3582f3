"""Your own policy next to the baselines, from Python: :func:`evaluate_policy` takes any
callable ``obs -> actions`` (or an SB3 model), checks it
(:func:`~lfdo_env.checkpoints.check_policy`) and runs ``lfdo-eval`` on it and the
baselines, on the same episodes, in this process; it returns lfdo-eval's summary, with
``paired`` against each baseline. :class:`UserPolicy` is the adapter that gives the
callable the interface lfdo-eval rolls."""

from __future__ import annotations

import contextlib
import csv
import io
import shutil
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from lfdo_env.envs import make_env
from lfdo_env.errors import ConfigError
from lfdo_env.registry import policy_names, register_policy, unregister_policy

from .cli import check_runs, evaluate
from .jobs import FAMILIES, FIXED, TUNED, is_learned, scenario_order
from .policies import _CACHE, dev_scores
from .stats import strongest_classical

OBS_KINDS = ("dict", "array")
SCENARIOS = tuple(s for s in FIXED + FAMILIES if scenario_order(s) == 2)
""":func:`evaluate_policy`'s default scenarios: lfdo-eval's default suite, second order
(``paper`` and the families ``heldout``, ``ood-large``, ``ood-fast``)."""


def default_baselines() -> tuple:
    """The baselines :func:`evaluate_policy` compares with by default: the strongest
    classical controller of the shipped development scores (the headline's opponent,
    :func:`~.stats.strongest_classical`; ``lqr-tuned``) and ``reference`` (the paper's
    controller at the paper's gains)."""
    classical = [p for p in policy_names() if not is_learned(p)] + [TUNED]
    best = strongest_classical(classical, dev_scores())
    return tuple(dict.fromkeys(([best] if best else []) + ["reference"]))


def _is_sb3(model) -> bool:
    return hasattr(model, "predict") and hasattr(model, "observation_space") \
        and hasattr(model, "policy")


class UserPolicy:
    """A callable or an SB3 model with the interface lfdo-eval rolls (that of
    :class:`~lfdo_env.checkpoints.LearnedPolicy`): ``policy(obs_array) -> actions`` on the
    stacked observations ``(n, obs_dim)`` of every follower of the episodes that step
    together, ``env_options`` and ``obs_dim``.

    ``fn``: an SB3 model (``model.predict(obs, deterministic=True)``; ``obs_dim`` from its
    observation space), or a callable. ``obs`` (default: ``"array"`` for an object with
    ``env_options``, the interface of :class:`~lfdo_env.checkpoints.LearnedPolicy`, else
    ``"dict"``): with ``"dict"`` the callable is called as a
    PettingZoo policy, on a dict agent -> observation (the agents ``follower_1``,
    ``follower_2``, ...; lfdo-eval's episodes step together, so the dict holds the followers
    of several episodes: act on each agent's own observation) and returns a dict agent ->
    action; with ``obs="array"``, on the array ``(n, obs_dim)``, returning ``(n, dim)``."""

    def __init__(self, fn, env_options: Mapping | None = None, obs: str | None = None):
        if obs is None:  # lfdo's interface (an object with env_options) reads arrays
            obs = "array" if hasattr(fn, "env_options") else "dict"
        if obs not in OBS_KINDS:
            raise ConfigError(f"obs: expected one of {list(OBS_KINDS)}, got {obs!r}")
        self.fn, self.obs, self.sb3 = fn, obs, _is_sb3(fn)
        if env_options is None:
            env_options = getattr(fn, "env_options", {})
        self.env_options = env_options
        if self.sb3:
            self.obs_dim = int(fn.observation_space.shape[0])
        else:
            self.obs_dim = getattr(fn, "obs_dim", None)

    def make_env(self, scenario="paper", **options):
        """:func:`lfdo_env.make_env` with the policy's env options (``options`` win)."""
        return make_env(scenario, **{**dict(self.env_options), **options})

    def __call__(self, obs):
        arr = np.asarray(obs)
        if self.sb3:
            return self.fn.predict(arr, deterministic=True)[0]
        if self.obs == "array":
            return self.fn(arr)
        agents = [f"follower_{i + 1}" for i in range(len(arr))]
        got = self.fn(dict(zip(agents, arr, strict=True)))
        if not isinstance(got, Mapping):
            raise ConfigError(f"returned {type(got).__name__}, not a dict agent -> action "
                              "(obs='dict'; a policy of arrays: UserPolicy(fn, obs='array'))")
        missing = [a for a in agents if a not in got]
        if missing:
            raise ConfigError(f"returned no action for agents {missing[:3]}"
                              f"{' ...' if len(missing) > 3 else ''} ({len(missing)} of "
                              f"{len(agents)} missing; expected a dict with every agent key)")
        return np.stack([np.asarray(got[a]) for a in agents])

    def __repr__(self) -> str:
        return f"UserPolicy({self.fn!r}, env_options={self.env_options!r}, obs={self.obs!r})"


def evaluate_policy(policy, name: str = "my-policy", *, env_options: Mapping | None = None,
                    baselines=None, scenarios=None, n_seeds: int = 100, split: str = "test",
                    out=None) -> dict:
    """Evaluate your own policy next to the baselines, as ``lfdo-eval`` does, on the same
    episodes; returns lfdo-eval's summary (``summary.json``'s dict): per policy and
    scenario the statistics, and ``summary["paired"][f"{name}/{baseline}"][scenario]
    ["rms_error"]``: ``ratio`` (mean RMS error of yours over the baseline's; below 1:
    yours tracks better), ``ci_low``/``ci_high`` (its paired 95% interval), ``poi`` (the
    probability that your episode is better).

    ``policy``: a callable ``obs -> actions`` on a dict agent -> observation, returning a
    dict agent -> action (a PettingZoo policy; :class:`UserPolicy`), an SB3 model (trained
    on :func:`lfdo_env.make_vec_env`; called ``predict(obs, deterministic=True)``), an
    object with :class:`~lfdo_env.checkpoints.LearnedPolicy`'s interface (a callable with
    ``env_options``, called on the array ``(n, obs_dim)``), or ``UserPolicy(fn,
    obs="array")`` for a plain function of arrays. ``name``: its label in the tables.
    ``env_options``: the :func:`lfdo_env.make_env` options it acts in (the interface, e.g.
    ``{"control": "direct"}`` or ``{"obs_specs": True}``; default: the policy's
    ``env_options`` attribute, else the env's defaults).

    ``baselines``: the policies to compare with (default :func:`default_baselines`: the
    strongest classical controller, ``lqr-tuned``, and ``reference``). ``scenarios``
    (default :data:`SCENARIOS`), ``n_seeds`` (episodes per family) and ``split`` (``test``,
    the sealed seeds; ``dev`` for decisions) are lfdo-eval's ``--scenarios``,
    ``--n-seeds`` and ``--split``. ``out``: the output folder (lfdo-eval's ``--out``, with
    ``results.csv`` and the figures; default: a temporary one, removed). Nothing is
    printed: ``print_table(summary, scenarios)`` (:mod:`~.output`) prints lfdo-eval's
    tables.

    The policy is registered under ``name`` for the run (a name already taken is refused)
    and checked first as lfdo-eval checks it (:func:`~lfdo_env.checkpoints.check_policy`
    once per order of ``scenarios``; an order whose observation length is not its
    ``obs_dim`` is skipped, as lfdo-eval skips those episodes; a
    :class:`~lfdo_env.errors.ConfigError` naming it and what is wrong); then lfdo-eval
    runs in this process (``--workers 1``: the policy object is not sent to other
    processes), without the Pareto sweep and the paper figure. An argument lfdo-eval
    refuses is a ConfigError; episodes that fail, a RuntimeError naming the first."""
    if not isinstance(name, str) or name in policy_names():
        raise ConfigError(f"name: {name!r} is already a policy name (or not a string); "
                          "choose another")
    user = policy if isinstance(policy, UserPolicy) and env_options is None else \
        UserPolicy(policy.fn if isinstance(policy, UserPolicy) else policy, env_options,
                   policy.obs if isinstance(policy, UserPolicy) else None)
    scenarios = list(SCENARIOS if scenarios is None else
                     ([scenarios] if isinstance(scenarios, str) else scenarios))
    baselines = list(default_baselines() if baselines is None else
                     ([baselines] if isinstance(baselines, str) else baselines))
    tmp = None
    if out is None:
        tmp = tempfile.mkdtemp(prefix="lfdo-evaluate-policy-")
        out = Path(tmp) / "out"
    argv = (["--policies", name, *baselines, "--scenarios", *scenarios, "--n-seeds",
             str(n_seeds), "--split", split, "--out", str(out), "--workers", "1",
             "--no-progress", "--no-figure", "--no-pareto"])
    register_policy(name, lambda order, train_seed: user, summary="evaluate_policy")
    err = io.StringIO()
    try:
        known = [s for s in scenarios if s in FIXED + FAMILIES]  # lfdo-eval names the others
        check_runs(name, known)  # as lfdo-eval checks it: once per order, before any episode
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            return evaluate(argv)
    except SystemExit as exc:
        lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
        if exc.code == 2:
            why = lines[-1] if lines else "lfdo-eval refused the arguments"
            err.seek(0)
            err.truncate()  # said once, by the error
            raise ConfigError(why.removeprefix("lfdo-eval: error: ")) from None
        failed = _first_error(Path(out) / "results.csv")
        raise RuntimeError(f"evaluate_policy: episodes failed ({failed}); the rows are in "
                           f"{'a removed temporary folder' if tmp else str(out)}") from None
    finally:
        unregister_policy(name)
        for key in [k for k in _CACHE if k[0] == name]:
            del _CACHE[key]
        rest = err.getvalue()
        if rest and not rest.isspace():
            sys.stderr.write(rest)
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def _first_error(path: Path) -> str:
    try:
        with open(path, newline="") as fh:
            for row in csv.DictReader(fh):
                if str(row.get("status", "")).startswith("error"):
                    return f"{row['policy']} on {row['scenario']} seed {row['seed']}: " \
                           f"{row['status']}"
    except OSError:
        pass
    return "see results.csv"


__all__ = ["evaluate_policy", "UserPolicy", "default_baselines", "SCENARIOS", "OBS_KINDS"]
