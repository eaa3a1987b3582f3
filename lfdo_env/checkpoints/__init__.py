"""Model files that cannot run code: how lfdo_env saves and loads SB3 models, in three
modules, one job each: :mod:`.zipio` (safe zip I/O), :mod:`.config` (the config beside a
model) and :mod:`.policy` (the policy objects and :func:`load_policy`); this package
re-exports their public names.

A stable-baselines3 ``.zip`` keeps most of its attributes as JSON, but some (the policy
class, the spaces, the learning-rate schedule, buffers) as base64 *cloudpickle* in its
``data`` entry. ``PPO.load`` unpickles them, and unpickling runs whatever code the file's
author chose. lfdo_env therefore never lets SB3 unpickle:

- :func:`load_sb3` reads ``data`` as plain JSON itself and passes SB3 a ``custom_objects``
  entry for every key: each pickled one rebuilt from what we know (the algorithm's
  ``MlpPolicy``, the spaces of the env the model was trained on, constant schedules,
  empty buffers), each other one its checked JSON value. A pickled key it does not know
  is refused, not loaded. The tensors (``*.pth``) are read
  by SB3 with ``torch.load(weights_only=True)``, which loads tensors and plain containers
  only.
- :func:`save_sb3` writes SB3's zip with every pickled payload removed (its ``:type:``
  label is kept for the reader), to a temporary name first and then ``os.replace``: the
  file is whole or absent, and it holds no pickle at all.

So a model file may hold weights and JSON; it cannot execute anything when loaded here.
Nor can its JSON make SB3 import anything (SB3 hands ``data["env"]``, a plain string, to
``gym.make``, which imports the module named before ``:``): :func:`check_zip` type-checks
every key of ``data`` against :data:`DATA_KEYS` (an unknown key, or ``env``, is refused)
and :func:`load_sb3` gives SB3 an in-memory copy of the checked entries whose every
``data`` key is replaced through ``custom_objects`` by the checked value. The file is read
within caps, before any tensor is allocated: :data:`MAX_ENTRY_BYTES` per entry,
:data:`MAX_ZIP_BYTES` in all, :data:`MAX_PARAMS` network parameters, :data:`MAX_BUFFER`
buffer transitions.

The JSON config beside a model (``config.json`` or ``<checkpoint>.json``) is checked by
:func:`check_config` before anything is built from it. Its ``env_kwargs`` may set only the
policy's interface (:data:`POLICY_KEYS`: control mode, action scale, observation options),
which is what :class:`LearnedPolicy` applies to an env; the training options
(:data:`TRAINING_KEYS`: scenario, family, order, dim, duration, reward weights) are kept as
metadata and never applied to an evaluation env; anything else (a scenario field such as
``leader_disturbance``, ``x_init``, ``k`` or ``graph``) is refused: the scenario, its
signals, graph and initial conditions come from the evaluation alone.

:func:`load_policy` turns a shipped name or an ``lfdo-train`` run into a plain policy
object (observations dict -> actions dict, like
:class:`~lfdo_env.envs.policies.ReferencePolicy`) that carries its env options and
observation statistics; ``lfdo-eval`` rolls its learned policies through it. It takes the
classical controllers' names too (``reference``, ``reference-tuned``, ``consensus``, the
observer ablations), as a :class:`~lfdo_env.envs.policies.ClassicalPolicy` with the same
interface.

:func:`check_policy` (:mod:`.check`) checks any policy object against that interface
before ``lfdo-eval`` rolls it, naming what is missing or wrong.
"""

from ..shipped import models_dir
from ..shipped import reference_tuned_path as tuned_path
from .check import ENV_OPTION_KEYS, PolicyLayoutError, check_policy
from .config import (
    MAX_STAT,
    MIN_NORM_VAR,
    POLICY_KEYS,
    SCENARIO_KEYS,
    TRAINING_GAINS,
    TRAINING_KEYS,
    check_config,
    check_env_kwargs,
    check_stats,
    config_layout,
    config_path,
    policy_layout,
    read_config,
)
from .policy import (
    SHIPPED,
    LearnedPolicy,
    default_seed,
    load_classical,
    load_policy,
    policy_names,
    resolve_model,
    shipped_models,
)
from .zipio import (
    ALGOS,
    DATA_KEYS,
    MAX_BUFFER,
    MAX_CONFIG_BYTES,
    MAX_DATA_BYTES,
    MAX_ENTRIES,
    MAX_ENTRY_BYTES,
    MAX_JSON_DEPTH,
    MAX_PARAMS,
    MAX_ZIP_BYTES,
    atomic_write_bytes,
    atomic_write_text,
    check_zip,
    config_spaces,
    has_pickles,
    load_sb3,
    pickled_keys,
    save_sb3,
)

__all__ = ["LearnedPolicy", "load_policy", "load_classical", "policy_names", "tuned_path",
           "models_dir", "resolve_model", "shipped_models", "default_seed", "SHIPPED",
           "atomic_write_bytes", "atomic_write_text", "save_sb3", "load_sb3", "check_zip",
           "has_pickles", "pickled_keys", "check_config", "check_stats", "read_config",
           "config_path", "config_layout", "policy_layout", "check_env_kwargs", "POLICY_KEYS",
           "TRAINING_KEYS", "TRAINING_GAINS", "SCENARIO_KEYS", "DATA_KEYS", "ALGOS",
           "MAX_PARAMS", "MAX_ENTRY_BYTES", "MAX_ZIP_BYTES", "MAX_CONFIG_BYTES",
           "MAX_DATA_BYTES", "MAX_ENTRIES", "MAX_JSON_DEPTH", "MAX_BUFFER", "MIN_NORM_VAR",
           "MAX_STAT", "config_spaces", "check_policy", "PolicyLayoutError",
           "ENV_OPTION_KEYS"]
