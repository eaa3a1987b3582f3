"""BenchMARL tasks for the leader-follower env (``pip install 'lfdo_env[benchmarl]'``).

Follows BenchMARL's ``TaskClass`` pattern (as its VMAS and PettingZoo tasks): an
``Enum`` of tasks, :class:`LfdoTask`, whose members build a :class:`LfdoClass`; that
class makes the batched TorchRL env (:func:`lfdo_env.make_torchrl_env`, one group
``"followers"``, a global ``"state"`` for centralised critics) and reports its specs.

==============  =========================================================================
task            episodes
==============  =========================================================================
``PAPER``       the paper's scenario (fixed graph and signals), 100 s
``TRAIN``       family ``train``: graph, links, signals and initial states drawn per reset
``HELDOUT``     family ``heldout``, seeds offset into ``HELDOUT_SEEDS`` (evaluation)
``OOD_LARGE``   family ``ood-large`` (10 followers)
``OOD_FAST``    family ``ood-fast`` (disturbances 3x faster)
==============  =========================================================================

Usage::

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig
    from lfdo_env.integrations.benchmarl import LfdoTask

    task = LfdoTask.TRAIN.get_from_yaml()           # the defaults of TASK_CONFIGS
    task = LfdoTask.TRAIN.get_task({"duration": 20.0})  # or any TaskConfig fields
    Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(), ...).run()

A task's config is a :class:`TaskConfig` (every field a :func:`lfdo_env.make_env`
option, plus ``seed_offset``); ``get_from_yaml(path)`` reads one from a YAML file.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from benchmarl.environments.common import Task, TaskClass
from torchrl.data import Composite
from torchrl.envs import EnvBase

from ..envs.families import HELDOUT_SEEDS
from ..envs.torchrl_env import GROUP, make_torchrl_env
from ..errors import ConfigError


@dataclass
class TaskConfig:
    """Configuration of an lfdo task (fields of :func:`lfdo_env.make_env`).

    ``duration`` None keeps the scenario's (100 s for ``paper``); ``seed_offset`` is added
    to BenchMARL's seed (environment ``e`` of a batch gets ``seed + seed_offset + e * N``);
    ``options`` holds any other :func:`lfdo_env.make_env` option or scenario override
    (``w_u``, ``residual_scale``, ``order``, ``dim``, ...).
    """

    scenario: str = "paper"
    family: str | None = None
    control: str = "residual"
    duration: float | None = None
    shared_reward: bool = False
    seed_offset: int = 0
    options: dict[str, Any] = field(default_factory=dict)


TASK_CONFIGS: dict[str, TaskConfig] = {
    "paper": TaskConfig(),
    "train": TaskConfig(family="train"),
    "heldout": TaskConfig(family="heldout", seed_offset=HELDOUT_SEEDS.start),
    "ood_large": TaskConfig(family="ood-large"),
    "ood_fast": TaskConfig(family="ood-fast"),
}
"""The default configuration of each task (what ``get_from_yaml()`` returns)."""


def _check_config(name: str, config: dict[str, Any]) -> dict[str, Any]:
    """The config as a plain dict of TaskConfig fields (unknown keys named)."""
    names = [f.name for f in dataclasses.fields(TaskConfig)]
    bad = sorted(set(config) - set(names))
    if bad:
        raise ConfigError(f"{bad[0]}: unknown option of task {name.lower()!r}; task options "
                          f"are {names} (other make_env options go in 'options')")
    return dataclasses.asdict(TaskConfig(**config))


class LfdoClass(TaskClass):
    """A BenchMARL task over :func:`lfdo_env.make_torchrl_env`."""

    def __init__(self, name: str, config: dict[str, Any] | None):
        base = dataclasses.asdict(TASK_CONFIGS[name.lower()])
        base.update(config or {})
        super().__init__(name=name, config=_check_config(name, base))

    def _env_kwargs(self) -> dict[str, Any]:
        cfg = copy.deepcopy(self.config)
        kw = dict(cfg.pop("options"))
        cfg.pop("seed_offset")
        if cfg.get("duration") is None:
            cfg.pop("duration", None)
        kw.update(cfg)
        return kw

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device) -> Callable[[], EnvBase]:
        if not continuous_actions:
            raise ConfigError("continuous_actions: lfdo tasks have continuous actions only")
        kw = self._env_kwargs()
        if seed is not None:
            seed = int(seed) + int(self.config["seed_offset"])
        return lambda: make_torchrl_env(num_envs=num_envs, device=device, seed=seed, **kw)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_state(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        # every episode of a task has the base scenario's length (families keep it)
        return int(_base(env).core.base_scenario.n_steps)

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return {GROUP: list(_base(env).group_map[GROUP])}

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = env.full_observation_spec_unbatched.clone()
        del spec[(GROUP, "info")]
        del spec["state"]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        spec = env.full_observation_spec_unbatched.clone()
        del spec[(GROUP, "observation")]
        del spec["state"]
        return spec

    def state_spec(self, env: EnvBase) -> Composite | None:
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    @staticmethod
    def env_name() -> str:
        return "lfdo"


def _base(env):
    while hasattr(env, "base_env"):
        env = env.base_env
    return env


class LfdoTask(Task):
    """BenchMARL tasks of lfdo_env (see the module docstring)."""

    PAPER = None
    TRAIN = None
    HELDOUT = None
    OOD_LARGE = None
    OOD_FAST = None

    @staticmethod
    def associated_class():
        return LfdoClass

    def get_from_yaml(self, path: str | None = None) -> TaskClass:
        """The task with its default config (:data:`TASK_CONFIGS`), or with the one in the
        YAML file ``path`` (TaskConfig fields; missing ones keep their defaults)."""
        if path is None:
            return self.get_task(config={})
        import yaml

        with open(path) as fh:
            config = yaml.safe_load(fh) or {}
        config.pop("defaults", None)
        return self.get_task(config=config)

    def get_task(self, config: dict[str, Any] | None = None) -> TaskClass:
        return LfdoClass(name=self.name, config=config or {})


__all__ = ["LfdoTask", "LfdoClass", "TaskConfig", "TASK_CONFIGS"]
