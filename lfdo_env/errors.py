"""Exceptions raised by lfdo_env for bad input, and the checks that raise them: the public
name of :mod:`lfdo_env.core.errors`, where they are defined (the core is the bottom floor
and imports nothing above it, so its checks live there).

Every one is a :class:`ValueError` (so ``except ValueError`` keeps working) and its
message starts with the name of the offending argument.
"""

from .core.errors import (
    ALIASES,
    FLOAT32_SAFE,
    ConfigError,
    GraphError,
    UnknownOptionError,
    _short,
    check_array,
    check_bool,
    check_choice,
    check_int,
    check_nonneg,
    check_positive,
    check_real,
    close_matches,
    did_you_mean,
    name_list,
    unknown_name,
    unknown_option,
)

__all__ = ["FLOAT32_SAFE", "ConfigError", "GraphError", "UnknownOptionError", "unknown_option",
           "check_real", "check_positive", "check_nonneg", "check_int", "check_bool",
           "check_array", "check_choice", "_short", "ALIASES", "close_matches", "did_you_mean",
           "name_list", "unknown_name"]
