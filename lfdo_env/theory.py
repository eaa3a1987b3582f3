"""Public alias of :mod:`lfdo_env.core.theory` (``lfdo_env.theory.first_order_bound``)."""

from .core.theory import (  # noqa: F401
    check_assumptions,
    first_order_bound,
    lyapunov,
    q_matrices,
    rate_bounds,
    second_order_bounds,
    u0_error_bound,
)
