"""The applications of lfdo_env (installed as ``lfdo_env.baselines``): lfdo-eval
(:mod:`.evaluate`), lfdo-train (:mod:`.train_residual`), lfdo-sweep and lfdo-distill.

``lfdo_env.baselines.evaluate_policy(policy, name)`` scores your own policy (any callable
``obs -> actions``, or an SB3 model) next to the baselines, as lfdo-eval does
(:func:`~lfdo_env.baselines.evaluation.user.evaluate_policy`); ``check_policy`` is
:func:`lfdo_env.checkpoints.check_policy`. Both load on first use, so that importing one
application does not import the evaluation.
"""

_LAZY = {"evaluate_policy": "evaluate_policy", "UserPolicy": "UserPolicy",
         "default_baselines": "default_baselines"}

__all__ = [*_LAZY, "check_policy"]


def __getattr__(name: str):
    if name == "check_policy":
        from lfdo_env.checkpoints import check_policy  # lazy: see the module docstring

        return check_policy
    if name in _LAZY:
        from .evaluation import user  # lazy: importing lfdo-train need not load lfdo-eval

        return getattr(user, _LAZY[name])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
