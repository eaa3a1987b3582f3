"""BenchMARL tasks for the leader-follower env (``pip install 'lfdo_env[benchmarl]'``).

Follows BenchMARL's ``TaskClass`` pattern (as its VMAS and PettingZoo tasks): an
``Enum`` of tasks, :class:`LfdoTask`, whose members build a :class:`LfdoClass`; that
class makes the batched TorchRL env (:func:`lfdo_env.make_torchrl_env`, one group
``"followers"``, a global ``"state"`` for centralised critics) and reports its specs.

==================  =====================================================================
task                episodes
==================  =====================================================================
``PAPER``           the paper's scenario (fixed graph and signals), 100 s
``TRAIN``           family ``train``: graph, links, signals and initial states drawn per reset
``HELDOUT``         family ``heldout``, seeds offset into ``HELDOUT_SEEDS`` (evaluation)
``OOD_LARGE``       family ``ood-large`` (10 followers)
``OOD_FAST``        family ``ood-fast`` (disturbances 3x faster)
``HARD``, ...       every other family of :func:`lfdo_env.envs.families.list_families`
                    (``-`` written ``_``: ``UNCERTAIN_GAIN``), family ``<name>``
==================  =====================================================================

Evaluation: BenchMARL evaluates on an env made by the same task. ``test_family`` (None:
the training family) makes that evaluation env play another family, and ``test_seeds``
``"heldout"`` seeds it with ``seed + HELDOUT_SEEDS.start`` (env ``e``: ``+ e * N``),
never a training seed; ``"train"`` (the default) seeds it as the training env, as
before. The evaluation env is the first env BenchMARL's ``Experiment`` builds
(``get_env_fun(..., evaluation=None)`` recognises that call; pass ``evaluation=True``
yourself elsewhere). It must have the training env's followers and observations
(BenchMARL reads the specs from it).

Hydra: the package ships one YAML task per family under ``task/lfdo/`` (folder
``lfdo_env/integrations/benchmarl_conf``) and a hydra search-path plugin
(``hydra_plugins/lfdo_benchmarl``) that adds it to BenchMARL's search path and registers
these tasks, so ``python -m benchmarl.run task=lfdo/train algorithm=mappo`` works, with
``-m`` multiruns. Those YAML tasks evaluate on held-out seeds (``test_seeds: heldout``),
and ``lfdo/heldout`` is the held-out protocol: trained on ``train``, evaluated on
``heldout``.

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
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from benchmarl.environments.common import Task, TaskClass
from torchrl.data import Composite
from torchrl.envs import EnvBase

from ..envs.families import HELDOUT_SEEDS, get_family, list_families
from ..envs.parallel import make_env
from ..envs.scale import auto_residual_scale, base_obs_stats
from ..envs.torchrl_env import GROUP, make_torchrl_env
from ..errors import ConfigError, did_you_mean


@dataclass
class TaskConfig:
    """Configuration of an lfdo task (fields of :func:`lfdo_env.make_env`).

    ``duration`` None keeps the scenario's (100 s for ``paper``); ``seed_offset`` is added
    to BenchMARL's seed (environment ``e`` of a batch gets ``seed + seed_offset + e * N``);
    ``test_family`` (None: ``family``) is the family of the evaluation env and
    ``test_seeds`` its seeds: ``"train"`` as the training env, ``"heldout"`` offset by
    ``HELDOUT_SEEDS.start`` instead of ``seed_offset``; ``render`` True lets BenchMARL's
    ``experiment.render`` log a video of evaluation env 0 (off by default: BenchMARL's CSV
    logger writes it as mp4 through ``torchvision.io.write_video``: a torchvision matching
    the installed torch that still has it (0.24.1 does, 0.29.1 not) and PyAV;
    docs/integrations.md);
    ``options`` holds any other :func:`lfdo_env.make_env` option or scenario override
    (``w_u``, ``residual_scale``, ``order``, ``dim``, ...). Without a ``residual_scale``
    there, a residual task's scale is lfdo-train's rule
    (:data:`lfdo_env.envs.scale.AUTO_SCALE_RULE`, 8 envs from seed 0 of the training
    family, the same for the evaluation env: :meth:`LfdoClass.residual_scale`), not the
    env's constant default. ``obs_norm`` True standardises the followers' observations
    and the global state with fixed statistics of the base controller's own episodes on
    the training family (:func:`lfdo_env.envs.scale.base_obs_stats`, 8 envs from seed 0,
    as the scale): an observation transform of the task (:meth:`LfdoClass.obs_stats`,
    applied to the training and the evaluation env alike), so that BenchMARL's networks
    see inputs of unit scale where the raw entries' spreads differ by 10^4, clipped to
    +-:data:`OBS_CLIP`.
    """

    scenario: str = "paper"
    family: str | None = None
    control: str = "residual"
    duration: float | None = None
    shared_reward: bool = False
    seed_offset: int = 0
    test_family: str | None = None
    test_seeds: str = "train"
    render: bool = False
    obs_norm: bool = False
    options: dict[str, Any] = field(default_factory=dict)


TASK_CONFIGS: dict[str, TaskConfig] = {
    "paper": TaskConfig(),
    "train": TaskConfig(family="train"),
    "heldout": TaskConfig(family="heldout", seed_offset=HELDOUT_SEEDS.start),
    "ood_large": TaskConfig(family="ood-large"),
    "ood_fast": TaskConfig(family="ood-fast"),
}
for _family in list_families():  # every other family, under its name with "_" for "-"
    TASK_CONFIGS.setdefault(_family.replace("-", "_"), TaskConfig(family=_family))
"""The default configuration of each task (what ``get_from_yaml()`` returns)."""

TEST_SEEDS = ("train", "heldout")
OBS_CLIP = 10.0
"""With ``obs_norm``, standardised entries are clipped to +-OBS_CLIP (as lfdo-train's
VecNormalize clips its normalised observations)."""


def hydra_task_config(name: str) -> TaskConfig:
    """The config of the shipped hydra task ``lfdo/<name>`` (its YAML file): the task's
    family, evaluated on held-out seeds; ``heldout`` trains on ``train`` and evaluates on
    the ``heldout`` family."""
    if name == "heldout":
        return TaskConfig(family="train", test_family="heldout", test_seeds="heldout")
    return dataclasses.replace(TASK_CONFIGS[name], seed_offset=0, test_seeds="heldout")


def task_yaml(name: str) -> str:
    """The text of ``benchmarl_conf/task/lfdo/<name>.yaml`` (see :func:`write_task_configs`)."""
    import yaml

    cfg = dataclasses.asdict(hydra_task_config(name))
    fam = cfg["family"] or f"none (scenario {cfg['scenario']})"
    test = cfg["test_family"] or "the same family"
    head = (f"# BenchMARL task lfdo/{name} (python -m benchmarl.run task=lfdo/{name} ...).\n"
            f"# Trains on family {fam}; evaluates on {test} with held-out seeds\n"
            "# (test_seeds: heldout = seed + HELDOUT_SEEDS.start, never a training seed).\n"
            "# Fields: lfdo_env.integrations.benchmarl.TaskConfig. Written by\n"
            "# lfdo_env.integrations.benchmarl.write_task_configs(); do not edit by hand.\n")
    return head + yaml.safe_dump(cfg, sort_keys=False)


def write_task_configs(folder=None) -> list:
    """Write one YAML file per task (:data:`TASK_CONFIGS`) into ``folder`` (default: the
    package's ``benchmarl_conf/task/lfdo``); returns the paths."""
    folder = folder or os.path.join(os.path.dirname(__file__), "benchmarl_conf", "task", "lfdo")
    os.makedirs(folder, exist_ok=True)
    paths = []
    for name in TASK_CONFIGS:
        path = os.path.join(folder, f"{name}.yaml")
        with open(path, "w") as fh:
            fh.write(task_yaml(name))
        paths.append(path)
    return paths


def _check_config(name: str, config: dict[str, Any]) -> dict[str, Any]:
    """The config as a plain dict of TaskConfig fields (unknown keys named)."""
    names = [f.name for f in dataclasses.fields(TaskConfig)]
    bad = sorted(set(config) - set(names))
    if bad:
        raise ConfigError(f"{bad[0]}: unknown option of task {name.lower()!r}"
                          f"{did_you_mean(bad[0], names)}; task options "
                          f"are {names} (other make_env options go in 'options')")
    out = dataclasses.asdict(TaskConfig(**config))
    if not isinstance(out["obs_norm"], bool):
        raise ConfigError(f"obs_norm: expected true or false, got {out['obs_norm']!r}")
    if out["test_seeds"] not in TEST_SEEDS:
        raise ConfigError(f"test_seeds: expected one of {list(TEST_SEEDS)}, got "
                          f"{out['test_seeds']!r}")
    if out["test_family"] is not None:
        try:
            get_family(out["test_family"])
        except ConfigError as exc:  # the field is test_family, not the env's family
            raise ConfigError(f"test_family: {exc}") from None
        kw = {k: out[k] for k in ("scenario", "control")}
        kw.update(out["options"])

        def shape(family):
            env = make_env(family=family, **kw)
            return (len(env.possible_agents), env.observation_space(env.possible_agents[0]).shape,
                    env.state_space.shape)

        if shape(out["test_family"]) != shape(out["family"]):
            raise ConfigError(f"test_family: {out['test_family']!r} has other followers or "
                              f"observations than the training family {out['family']!r} "
                              "(BenchMARL takes the specs from the evaluation env)")
    return out


class LfdoClass(TaskClass):
    """A BenchMARL task over :func:`lfdo_env.make_torchrl_env`."""

    def __init__(self, name: str, config: dict[str, Any] | None):
        base = dataclasses.asdict(TASK_CONFIGS[name.lower()])
        base.update(config or {})
        super().__init__(name=name, config=_check_config(name, base))

    def residual_scale(self) -> float | None:
        """The task's ``residual_scale``: ``options``'s, else (residual control) lfdo-train's
        rule on the training env's options (measured once per process), else None."""
        kw = self._env_kwargs(evaluation=False, scale=False)
        if "residual_scale" in kw:
            return float(kw["residual_scale"])
        if kw.get("control", "residual") != "residual":
            return None
        rule = {k: v for k, v in kw.items() if k != "seed_offset"}
        return auto_residual_scale(rule, 8, 0)

    def obs_stats(self) -> dict | None:
        """With ``obs_norm``: ``{"observation": (mean, std), "state": (mean, std)}``, what the
        task's :class:`torchrl.envs.ObservationNorm` transforms subtract and divide by
        (:func:`lfdo_env.envs.scale.base_obs_stats` on the training env's options, its
        residual scale included; measured once per process); else None."""
        if not self.config["obs_norm"]:
            return None
        rule = {k: v for k, v in self._env_kwargs(evaluation=False).items()
                if k != "seed_offset"}
        return base_obs_stats(rule, 8, 0)

    def get_env_transforms(self, env: EnvBase) -> list:
        stats = self.obs_stats()
        if stats is None:
            return []
        import torch
        from torchrl.envs import ObservationNorm
        from torchrl.envs.transforms import ClipTransform

        out = []
        for key, name in (((GROUP, "observation"), "observation"), ("state", "state")):
            mean, std = stats[name]
            out.append(ObservationNorm(loc=torch.as_tensor(mean, dtype=torch.float32),
                                       scale=torch.as_tensor(std, dtype=torch.float32),
                                       in_keys=[key], standard_normal=True))
            out.append(ClipTransform(in_keys=[key], low=-OBS_CLIP, high=OBS_CLIP))
        return out

    def _env_kwargs(self, evaluation: bool = False, scale: bool = True) -> dict[str, Any]:
        cfg = copy.deepcopy(self.config)
        kw = dict(cfg.pop("options"))
        if scale and "residual_scale" not in kw and cfg["control"] == "residual":
            kw["residual_scale"] = self.residual_scale()
        offset = cfg.pop("seed_offset")
        test_family, test_seeds = cfg.pop("test_family"), cfg.pop("test_seeds")
        cfg.pop("render")
        cfg.pop("obs_norm")
        if evaluation:
            if test_family is not None:
                cfg["family"] = test_family
            if test_seeds == "heldout":
                offset = HELDOUT_SEEDS.start
        if cfg.get("duration") is None:
            cfg.pop("duration", None)
        kw.update(cfg)
        kw["seed_offset"] = int(offset)
        return kw

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device, evaluation: bool | None = None) -> Callable[[], EnvBase]:
        """The env maker BenchMARL calls; ``evaluation`` True makes the evaluation env
        (``test_family``, ``test_seeds``), None recognises the evaluation env of
        BenchMARL's ``Experiment`` (the first of its two calls, made before its
        ``test_env`` exists), False the training env."""
        if not continuous_actions:
            raise ConfigError("continuous_actions: lfdo tasks have continuous actions only")
        if evaluation is None:
            evaluation = _called_for_benchmarls_test_env()
        kw = self._env_kwargs(evaluation=bool(evaluation))
        if seed is not None:
            seed = int(seed)
        return lambda: make_torchrl_env(num_envs=num_envs, device=device, seed=seed, **kw)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_state(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        # env.render(mode="rgb_array"): environment 0 of the evaluation batch (NumPy raster)
        return bool(self.config["render"])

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


def _called_for_benchmarls_test_env() -> bool:
    """Whether ``get_env_fun`` is being called by BenchMARL's ``Experiment._setup_task`` for
    its evaluation env: that method builds ``test_env`` first, then the training env."""
    frame = sys._getframe(2)  # _setup_task -> get_env_fun -> here
    code = frame.f_code
    return (code.co_name == "_setup_task" and "benchmarl" in code.co_filename
            and "test_env" not in frame.f_locals)


def _base(env):
    while hasattr(env, "base_env"):
        env = env.base_env
    return env


class _LfdoTasks(Task):
    """The methods of :class:`LfdoTask` (an Enum with members cannot be subclassed, so its
    members, one per task of TASK_CONFIGS, are added by the functional API below)."""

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


LfdoTask = _LfdoTasks("LfdoTask", [name.upper() for name in TASK_CONFIGS], module=__name__,
                      qualname="LfdoTask")
LfdoTask.__doc__ = """BenchMARL tasks of lfdo_env, one per :data:`TASK_CONFIGS` entry (``PAPER``,
``TRAIN``, ``HELDOUT``, ``OOD_LARGE``, ``OOD_FAST``, then the other families); see the
module docstring."""


def register_tasks() -> None:
    """Add the tasks to BenchMARL's registry as ``lfdo/<name>`` (what its hydra entry
    point looks up; the search-path plugin calls this)."""
    from benchmarl.environments import task_config_registry

    for member in LfdoTask:
        task_config_registry.setdefault(f"lfdo/{member.name.lower()}", member)


__all__ = ["LfdoTask", "LfdoClass", "TaskConfig", "TASK_CONFIGS", "register_tasks",
           "write_task_configs", "hydra_task_config"]
