"""Train a residual (or direct) follower policy with stable-baselines3, CleanRL style.

One file: the documented arguments (``Args``), a seeding block, and ``main``. The policy
is shared by every follower (parameter sharing over ``lfdo_env.make_vec_env``) and acts
on its local observation. In ``residual`` mode (default) its action adds
``residual_scale * a`` to the paper's controller; ``direct`` is the pure-RL baseline.

    lfdo-train --total-timesteps 2000000 --out runs/my-residual
    python -m lfdo_env.baselines.train_residual --algo sac --total-timesteps 200000

Writes ``OUT/model.zip`` (SB3, no pickles: see :mod:`lfdo_env.checkpoints`),
``OUT/config.json`` (these arguments, the env options and the observation and reward
normalisation statistics: what ``lfdo-eval --model OUT/model.zip`` and ``--resume``
need), ``OUT/training_curve.csv`` (created at the first finished episode and appended as
training goes) and ``OUT/training_curve.png`` (a run that finishes no episode writes
neither, and a warning before training says so), checkpoints in ``OUT/checkpoints/``
(each ``.zip`` with its ``.json``) and, with ``--tensorboard``, TensorBoard logs in
``OUT/tb/``.

Crash safety: every file is written to a temporary name and moved into place, the
``.json`` of a checkpoint before its ``.zip``, so a checkpoint whose ``.zip`` exists is
whole. Ctrl-C (SIGINT) or SIGTERM stops training at the next step and saves the model,
config and curve like a finished run (``"interrupted"`` in config.json); a second Ctrl-C
aborts at once. ``--resume OUT/model.zip`` (or a checkpoint) continues until
``--total-timesteps`` follower-steps in all. A non-empty ``--out`` is refused unless
``--overwrite`` is given (which first removes the previous run's files) or the run
resumes from a checkpoint inside it. One run at a time writes a directory: ``--out``
is locked (``OUT/.lfdo.lock``, :mod:`~lfdo_env.baselines.rundir`) and a second run there
exits at once; a read-only or full ``--out`` is refused before training, and resuming
rewrites ``training_curve.csv`` to the rows up to the checkpoint's step.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import random
import re
import shutil
import signal
import sys
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import lfdo_env
from lfdo_env import plotting
from lfdo_env.attacker import DEFAULT_BUDGET, DEFAULT_SCALE
from lfdo_env.baselines.helpformat import HelpFormatter
from lfdo_env.baselines.rundir import (
    check_writable,
    claimed,
    entries,
    os_error_line,
    require_extra,
)
from lfdo_env.checkpoints import (
    SHIPPED,
    atomic_write_text,
    check_zip,
    config_path,
    load_sb3,
    read_config,
    resolve_model,
    save_sb3,
)
from lfdo_env.core.scenario import get_scenario
from lfdo_env.core.simulate import record
from lfdo_env.core.system import Batch
from lfdo_env.envs.batched import check_num_envs
from lfdo_env.envs.families import get_family
from lfdo_env.envs.families import refuse_test_seeds as refuse_test_seeds_in
from lfdo_env.envs.features import obs_dim
from lfdo_env.envs.options import OPTIONS, check_option
from lfdo_env.envs.reward import trajectory_reward_terms
from lfdo_env.envs.scale import AUTO_SCALE_RULE
from lfdo_env.envs.scale import auto_residual_scale as scale_rule
from lfdo_env.errors import (
    ConfigError,
    check_int,
    check_nonneg,
    check_positive,
    check_real,
    did_you_mean,
    unknown_name,
)
from lfdo_env.registry import base_controllers, find_policy


def env_option(name: str):
    """An :class:`Args` field for the env option ``name``: its default and (unless the
    field has a docstring of its own) its help from :data:`lfdo_env.envs.options.OPTIONS`."""
    opt = OPTIONS[name]
    return dataclasses.field(default=opt.default, metadata={"env_option": name, "help": opt.help})


@dataclass
class Args:
    algo: str = "ppo"
    """``ppo``, ``sac`` or ``td3`` (stable-baselines3)"""
    control: str = env_option("control")
    scenario: str = env_option("scenario")
    """base scenario: its order, dim, dt, duration and gains are kept"""
    family: str = "train"
    """randomised scenario family drawn at every reset (``none``: the fixed scenario)"""
    order: int = 2
    """1 or 2 (first- or second-order agents)"""
    dim: int = 1
    """spatial dimension"""
    duration: float = 100.0
    """episode length in seconds (2000 control steps at dt = 0.05)"""
    controller: str = env_option("controller")
    """the base controller under the residual: a classical or tuned entry of the policy
    registry (``lfdo_env.list_policies``), e.g. ``lqr-tuned``, the strongest classical
    controller; it runs with its own gains and substeps and is recorded in the model's
    config, so every env the policy acts in runs it (``reference``: the paper's)"""
    k: float | None = None
    """control gain k of the paper's controller under the residual (default: the
    scenario's, 0.5); e.g. the tuned gains of ``baselines/models/reference-tuned.json``"""
    l: float | None = None
    """observer gain l (default: the scenario's, 1.0)"""
    tau: float | None = None
    """adaptive-gain rate tau, all followers (default: the scenario's, 1.0)"""
    num_envs: int = 16
    """environments in the batch (at most lfdo_env.envs.batched.MAX_NUM_ENVS = 2**20); the
    VecEnv has num_envs * N follower slots"""
    total_timesteps: int = 20_000_000
    """follower-steps to train for (SB3 counts one step per slot), rounded up to whole
    rollouts (PPO) or steps of the batch (SAC, TD3), as SB3 trains (one line says so)"""
    seed: int = 0
    """seeds torch, numpy, random and the environments (slot seeds seed + idx)"""
    residual_scale: str = "auto"
    """residual mode: the action a in [-1, 1] adds residual_scale * a to the base's input;
    ``auto``: half the base controller's median |u_i| over one episode of each training
    environment under the zero residual (AUTO_SCALE_RULE: a residual matched to its base,
    neither dwarfed by nor dwarfing it), recorded in config.json as the number"""
    u_max: float = env_option("u_max")
    reward: str = env_option("reward")
    w_pos: float = env_option("w_pos")
    w_vel: float = env_option("w_vel")
    w_u: float = env_option("w_u")
    obs_integral: bool = env_option("obs_integral")
    zero_init: bool = True
    """start from an exactly zero residual: the policy's last layer (its mean action) is
    zeroed, so the untrained policy's deterministic action is 0 and it acts as its base;
    the exploration spread starts at exp(log-std-init)"""
    warmup_steps: int = 409_600
    """follower-steps during which only the critic learns (the actor's weights are frozen):
    the value function learns the base's returns before the residual moves (0: none)"""
    learning_rate: float = 3e-4
    """optimizer step size"""
    n_steps: int = 256
    """PPO: steps per slot per rollout"""
    batch_size: int = 4096
    """minibatch size (PPO) / batch size (SAC, TD3); PPO's minibatches split each rollout
    (n-steps x num-envs x N follower-steps) evenly: a size that does not divide it is
    lowered to the largest one that does (one line says so), the whole rollout at most,
    and refused where that would more than halve it"""
    n_epochs: int = 5
    """PPO: epochs per rollout"""
    gamma: float = 0.98
    """discount"""
    gae_lambda: float = 0.95
    """PPO: GAE lambda"""
    clip_range: float = 0.2
    """PPO: clip range"""
    ent_coef: float = 0.0
    """PPO: entropy bonus"""
    log_std_init: float = -1.5
    """initial log std of the Gaussian policy (small: the reference is already good)"""
    net_arch: str = "64,64"
    """hidden layer sizes of the policy and value networks"""
    norm_reward: bool = True
    """normalise rewards with VecNormalize during training"""
    reward_norm: str = "none"
    """``reference``: divide each episode's rewards by the paper controller's mean cost per
    step and follower on that very episode (same scenario and seed, computed at its
    reset), so that every scenario of a family weighs alike; ``none``: raw rewards"""
    obs_specs: bool = env_option("obs_specs")
    norm_obs: bool = True
    """normalise observations with VecNormalize (the statistics are saved in config.json
    and applied by the evaluation)"""
    obs_norm: str = "running"
    """with norm-obs: ``running``, VecNormalize's running statistics of everything the
    run sees; ``train``, statistics of one episode of the paper's controller on every
    environment of the clean ``train`` family, frozen for the whole run, so that noisy
    episodes of a mixture do not squash the clean ones' inputs (the obs-specs entries
    pass through unscaled)"""
    attackers: str = ""
    """train against attackers (robustness as a game, ``lfdo-game``): a comma-separated
    population of fixed attack modes (``bias``, ``ramp``, ``random``, ``replay``) and
    ``lfdo-attack train`` run folders; each episode's ``attacker_0`` is drawn from it
    uniformly (lfdo_env.game.DefenderVecEnv: the followers of --num-envs attacked
    PettingZoo envs, stepped in Python); the family must attack links (default: none, the
    plain batched env)"""
    attack_budget: float = DEFAULT_BUDGET
    """with --attackers: the attacker's energy budget per episode (lfdo-attack's default)"""
    attack_scale: float = DEFAULT_SCALE
    """with --attackers: the attacker's injection per unit action (lfdo-attack's default)"""
    out: str = "runs/residual-ppo"
    """output directory"""
    tensorboard: bool = False
    """write TensorBoard logs to OUT/tb"""
    checkpoint_freq: int = 5_000_000
    """save a checkpoint every this many follower-steps (0: never)"""
    init_from: str = ""
    """start from a trained run (its directory, model.zip or a checkpoint .zip) or a
    shipped name (``residual-ppo``: this order and seed) instead of a fresh network: its
    policy and value weights, its reward statistics and its observation statistics, which
    stay frozen. This run may add --obs-specs (the new inputs' weights start at zero, so
    training starts from that very policy mean) and train on another family: a
    curriculum, e.g. ``train`` first, then ``train+hard``. The exploration noise restarts
    at log-std-init (default: none, a fresh network)"""
    resume: str = ""
    """path of a checkpoint (.zip with its .json) or a run's model.zip to continue from;
    training goes on until total-timesteps follower-steps in all (default: none, a new run)"""
    overwrite: bool = False
    """allow a non-empty --out: the previous run's files there are removed first"""
    progress_bar: bool = True
    """show a progress bar"""
    device: str = "cpu"
    """torch device; small MLPs train fastest on the CPU"""
    threads: int = 1
    """torch CPU threads (0: torch's default; 1 is fastest for these small networks)"""


def _plain(text: str) -> str:
    """A docstring's text for a terminal: Sphinx roles (``:func:`x```) and literals
    (````x````) without their markup."""
    return re.sub(r":[a-z]+:`~?([^`]+)`", r"\1", text).replace("``", "")


def _field_docs() -> dict:
    """Each :class:`Args` field's docstring (which may run over several lines)."""
    doc = {}
    src = Path(__file__).read_text().split("class Args:")[1].split("\n\n\n")[0].splitlines()
    for i, line in enumerate(src):
        if (":" in line and "=" in line and i + 1 < len(src)
                and src[i + 1].strip().startswith('"""')):
            text = []
            for nxt in src[i + 1:]:
                text.append(nxt.strip().strip('"'))
                if nxt.rstrip().endswith('"""') and (len(text) > 1 or nxt.count('"""') == 2):
                    break
            doc[line.split(":")[0].strip()] = _plain(" ".join(t for t in text if t))
    return doc


def build_parser() -> argparse.ArgumentParser:
    """lfdo-train's flags, generated from :class:`Args` (``--total-timesteps`` etc.), each
    help its field's docstring (an env option without one: the option's help in
    :data:`lfdo_env.envs.options.OPTIONS`) and the true default (stated once: a docstring that
    names the default, as for the gains whose default is the scenario's, keeps its own)."""
    doc = _field_docs()
    parser = argparse.ArgumentParser(prog="lfdo-train", description=__doc__.split("\n\n")[0],
                                     formatter_class=HelpFormatter)
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        text = doc.get(f.name) or _plain(f.metadata.get("help", ""))
        if f.type in ("bool", bool):
            shown = flag if f.default else "--no-" + flag[2:]
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default,
                                help=f"{text} (default: {shown})")
            continue
        typ = {"int": int, "float": float, "str": str, "float | None": float}.get(str(f.type), str)
        if "(default" not in text:
            text += f" (default: {f.default})"
        parser.add_argument(flag, type=typ, default=f.default, help=text)
    return parser


def parse_args(argv=None) -> Args:
    """Command-line flags generated from :class:`Args` (:func:`build_parser`)."""
    return Args(**vars(build_parser().parse_args(argv)))


def env_kwargs(args: Args) -> dict:
    """The options of :func:`lfdo_env.make_env` this run uses (saved in config.json)."""
    kw = dict(scenario=args.scenario, control=args.control, order=args.order, dim=args.dim,
              duration=args.duration, w_pos=args.w_pos, w_vel=args.w_vel, w_u=args.w_u,
              reward=args.reward)
    if args.family.lower() != "none":
        kw["family"] = args.family
    if args.controller != "reference":  # recorded only off the default: configs unchanged
        kw["controller"] = args.controller
    for gain in ("k", "l", "tau"):  # the base controller's gains, when not the scenario's
        if getattr(args, gain) is not None:
            kw[gain] = float(getattr(args, gain))
    if args.obs_specs:
        kw["obs_specs"] = True
    if args.obs_integral:
        kw["obs_integral"] = True
    if args.control == "residual":
        kw["residual_scale"] = float(args.residual_scale)
    else:
        kw["u_max"] = args.u_max
    return kw


RUN_FILES = ("model.zip", "config.json", "training_curve.csv", "training_curve.png")
RUN_DIRS = ("checkpoints", "tb")
"""What a run writes in ``--out`` (``--overwrite`` removes exactly these)."""


MAX_STEPS = 10**15
"""The most follower-steps a run or a resumed checkpoint may count."""

MAX_SEED = 2**32 - 1
"""Seeds are NumPy's (``np.random.seed``): 0 .. 2**32 - 1."""


def check_hyperparameters(args: Args) -> None:
    """The numbers SB3 and torch would take silently or fail on with a traceback:
    ConfigError naming the argument."""
    check_int("seed", args.seed, 0, MAX_SEED)
    check_int("total_timesteps", args.total_timesteps, 1, MAX_STEPS)
    check_int("threads", args.threads, 0, 4096)
    # num_envs before the seed check, whose slot seeds seed + e * N it spans: 10**7
    # environments reached the sealed test split first and the error named the seed
    check_num_envs(args.num_envs)
    for name in ("n_steps", "batch_size", "n_epochs"):
        check_int(name, getattr(args, name), 1, 10**7)
    check_int("checkpoint_freq", args.checkpoint_freq, 0, MAX_STEPS)
    if check_nonneg("learning_rate", args.learning_rate) > 1.0:  # 0: the weights stay put
        raise ConfigError(f"learning_rate: must be at most 1, got {args.learning_rate!r}")
    gamma = check_positive("gamma", args.gamma)
    if gamma > 1:
        raise ConfigError(f"gamma: expected a discount in (0, 1], got {args.gamma!r}")
    lam = check_nonneg("gae_lambda", args.gae_lambda)
    if lam > 1:
        raise ConfigError(f"gae_lambda: expected a value in [0, 1], got {args.gae_lambda!r}")
    check_positive("clip_range", args.clip_range)
    check_nonneg("ent_coef", args.ent_coef)
    ls = check_real("log_std_init", args.log_std_init)
    if not -20.0 <= ls <= 2.0:
        raise ConfigError(f"log_std_init: expected a log standard deviation in [-20, 2] (the "
                          f"std exp(value) of an action in [-1, 1]), got {args.log_std_init!r}")
    for f in dataclasses.fields(Args):  # the env options' own checks
        if f.metadata.get("env_option"):
            check_option(f.name, getattr(args, f.name))
    residual_scale(args)
    check_int("warmup_steps", args.warmup_steps, 0, MAX_STEPS)
    check_positive("duration", args.duration)
    for name in ("k", "l", "tau"):
        if getattr(args, name) is not None:
            check_positive(name, getattr(args, name))
    check_base_controller(args.controller, args.control)
    net_arch(args)
    check_device(args.device)


def residual_scale(args: Args) -> float | None:
    """``--residual-scale`` as a number, None for ``auto`` (resolved by
    :func:`auto_residual_scale` before the env is built); ConfigError naming it otherwise."""
    value = args.residual_scale
    if isinstance(value, str) and value.strip().lower() == "auto":
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"residual_scale: expected 'auto' or a positive number, got "
                          f"{value!r}") from None
    return check_option("residual_scale", number)


def zero_action_args(args: Args) -> Args:
    """``args`` for envs that only ever take the zero action (their residual scale, maybe
    still ``auto``, changes nothing there)."""
    return args if residual_scale(args) is not None else \
        dataclasses.replace(args, residual_scale=1.0)


def auto_residual_scale(args: Args) -> float:
    """:data:`AUTO_SCALE_RULE` (:mod:`lfdo_env.envs.scale`) on the run's training
    environments: ``--num-envs`` environments seeded from ``--seed``, its first family."""
    kw = env_kwargs(zero_action_args(args))
    return scale_rule(kw, args.num_envs, args.seed)


def check_base_controller(controller, control: str) -> str:
    """``--controller``: a registry entry of kind classical, ablation or tuned (a learned or
    user policy is not a base), and only under ``--control residual`` (a direct policy
    replaces the controller). ConfigError naming ``controller`` otherwise."""
    bases = base_controllers()
    if not isinstance(controller, str) or controller not in bases:
        entry = find_policy(controller)
        what = f" (a {entry.kind} policy)" if entry is not None else ""
        raise ConfigError(f"controller: expected a base controller, got {controller!r}{what}"
                          f"{did_you_mean(controller, bases)}; the {len(bases)} bases are the "
                          "classical, ablation and tuned names of lfdo-eval --list")
    if controller != "reference" and control != "residual":
        raise ConfigError(f"controller: {controller!r} is a base under a residual; "
                          f"--control {control} has no base controller")
    return controller


def env_seed_range(args: Args) -> range:
    """Every seed a run draws from: torch/NumPy's ``seed`` and the VecEnv's slot seeds
    ``seed + idx``, ``idx < num_envs * N`` (environment ``e`` is seeded with ``seed + e * N``;
    N the family's follower count, the base scenario's without a family)."""
    return range(args.seed, args.seed + max(1, args.num_envs) * followers(args, unknown=10))


def followers(args: Args, unknown: int | None = None) -> int | None:
    """N, the followers of each environment: the family's follower count, the base
    scenario's without a family; ``unknown`` where the family or scenario is not one
    (reported by the env check)."""
    try:
        return get_family(args.family).n_followers if args.family.lower() != "none" \
            else get_scenario(args.scenario).n
    except Exception:  # reported by the env check
        return unknown


def fit_batch_size(batch_size: int, n_steps: int, slots: int) -> int:
    """PPO's minibatch size for a rollout of ``n_steps * slots`` follower-steps: minibatches
    split each rollout evenly (SB3 otherwise trains on a truncated last minibatch, with a
    warning). ``batch_size`` if it divides the rollout; the whole rollout if it is at least
    as large; else the largest divisor of the rollout below it, if at least half of it.
    ConfigError naming ``batch_size`` (and a size that fits) otherwise."""
    rollout = n_steps * slots
    if rollout % batch_size == 0:
        return batch_size
    if batch_size >= rollout:
        return rollout
    fits = {a * b for a in _divisors(n_steps) for b in _divisors(slots)}  # all of rollout's
    below = max(d for d in fits if d < batch_size)
    if 2 * below >= batch_size:
        return below
    near = min(fits, key=lambda d: (abs(d - batch_size), d))
    raise ConfigError(f"batch_size: {batch_size} does not divide PPO's rollout of {rollout} "
                      f"follower-steps (n_steps {n_steps} x {slots} slots) and no size from "
                      f"{(batch_size + 1) // 2} to {batch_size} does; pass a --batch-size that "
                      f"divides {rollout}, e.g. {near}, or another --n-steps")


def _divisors(n: int) -> set:
    return {d for k in range(1, math.isqrt(n) + 1) if n % k == 0 for d in (k, n // k)}


def refuse_test_seeds(args: Args) -> None:
    """A run never draws from the sealed test split: ConfigError naming ``seed`` if any seed
    of :func:`env_seed_range` lies in ``lfdo_env.envs.families.TEST_SEEDS``."""
    refuse_test_seeds_in("seed", env_seed_range(args))


def net_arch(args: Args) -> list:
    """``--net-arch`` as a list of layer sizes; ConfigError naming it otherwise."""
    parts = [x.strip() for x in str(args.net_arch).split(",") if x.strip()]
    if not all(x.isascii() and x.isdigit() and 1 <= int(x) <= 65536 for x in parts):
        raise ConfigError(f"net_arch: expected comma-separated layer sizes in [1, 65536] "
                          f"(e.g. 64,64), got {args.net_arch!r}")
    return [int(x) for x in parts]


def check_device(device: str) -> None:
    """``--device``: a torch device that exists here (``cpu``, ``cuda``, ``cuda:1``, ...).
    Without torch (only the ``test`` extra) there is no device to check: the other
    arguments are still checked, and training itself needs the ``sb3`` extra."""
    try:
        import torch
    except ImportError:
        return

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise ConfigError(f"device: unknown torch device {device!r}; expected e.g. cpu, cuda "
                          "or cuda:0") from None
    if dev.type == "cpu" or device == "auto":
        return
    if dev.type == "cuda" and torch.cuda.is_available() and \
            (dev.index is None or dev.index < torch.cuda.device_count()):
        return
    if dev.type == "mps" and getattr(torch.backends, "mps", None) is not None and \
            torch.backends.mps.is_available():
        return
    raise ConfigError(f"device: {device!r} is not available on this machine (use --device cpu)")


def _resumed_steps(ckpt: Path, cfg: dict) -> int:
    """The follower-steps of a checkpoint: its config's ``follower_steps`` and the
    ``num_timesteps`` in its zip, both whole numbers in [0, MAX_STEPS] (a damaged or edited
    file could say ``"abc"``, null or -10**30, and resume would fail late or never end)."""
    try:
        with zipfile.ZipFile(ckpt) as z:
            data = json.loads(z.read("data"))
        n = data["num_timesteps"]
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, TypeError):
        raise ConfigError(f"resume: {str(ckpt)!r} is not a readable SB3 model (no "
                          "num_timesteps in its data)") from None
    try:
        n = check_int("num_timesteps", n, 0, MAX_STEPS)
        if "follower_steps" in cfg:
            check_int("follower_steps", cfg["follower_steps"], 0, MAX_STEPS)
    except ConfigError as exc:
        raise ConfigError(f"resume: {str(ckpt)!r}: {exc}") from None
    return n


def check_args(args: Args) -> dict | None:
    """Check the arguments before anything is built; returns the resumed config (or None).

    Raises :class:`~lfdo_env.errors.ConfigError` naming the argument.
    """
    if args.algo not in ALGOS:
        raise ConfigError(f"algo: expected one of {ALGOS}, got {args.algo!r}")
    if args.control not in ("residual", "direct"):
        raise ConfigError(f"control: expected 'residual' or 'direct', got {args.control!r}")
    for name in ("total_timesteps", "num_envs", "n_steps", "batch_size", "n_epochs"):
        if getattr(args, name) < 1:
            raise ConfigError(f"{name}: expected a positive integer, got {getattr(args, name)}")
    check_hyperparameters(args)
    refuse_test_seeds(args)
    n = followers(args)
    if args.algo == "ppo" and not args.resume and n is not None:
        fit_batch_size(args.batch_size, args.n_steps, args.num_envs * n)  # or refused here
    if args.reward_norm not in ("none", "reference"):
        raise ConfigError(f"reward_norm: expected 'none' or 'reference', got {args.reward_norm!r}")
    if args.attackers:
        attacker_population(args.attackers)  # every entry known, before anything is built
        check_positive("attack_budget", args.attack_budget)
        check_positive("attack_scale", args.attack_scale)
        if args.reward_norm != "none" or args.obs_norm == "train":
            raise ConfigError("attackers: the game's env has no reference costs or clean "
                              "statistics of its own; use --reward-norm none and --obs-norm "
                              "running")
        if args.family.lower() == "none":
            raise ConfigError("attackers: needs a --family that attacks links, e.g. "
                              "attack-links")
    if args.reward_norm == "reference" and args.control != "residual":
        raise ConfigError("reward_norm: 'reference' needs control='residual' (the reference "
                          "cost is the residual's zero action)")
    if args.obs_norm not in ("running", "train"):
        raise ConfigError(f"obs_norm: expected 'running' or 'train', got {args.obs_norm!r}")
    if args.obs_norm == "train" and (args.control != "residual" or not args.norm_obs):
        raise ConfigError("obs_norm: 'train' needs control='residual' (its statistics come "
                          "from the residual's zero action) and --norm-obs")
    if args.control == "residual" and residual_scale(args) is None:
        # the rule, before anything reads it; a resumed or initial network keeps the scale
        # its actions were trained in
        recorded = _recorded_scale(args)
        args.residual_scale = recorded if recorded is not None else auto_residual_scale(args)
        args.auto_scale = True
    if args.init_from:
        if args.resume:
            raise ConfigError("init_from: give either --init-from (a new run from trained "
                              "weights) or --resume (continue a run), not both")
        if not args.norm_obs:
            raise ConfigError("init_from: needs --norm-obs (the observation statistics of "
                              "the initial policy come with it)")
        _init_source(args)  # raises for a missing or incompatible model
    if args.checkpoint_freq < 0:
        raise ConfigError(f"checkpoint_freq: expected >= 0, got {args.checkpoint_freq}")
    if not str(args.out).strip():
        raise ConfigError("out: --out is empty; expected an output directory")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"out: {args.out!r} exists and is not a directory")
    resumed = None
    if args.resume:
        ckpt = Path(args.resume)
        if not ckpt.is_file():
            raise ConfigError(f"resume: no checkpoint file at {args.resume!r}")
        cfg = config_path(ckpt)
        if not cfg.is_file():
            raise ConfigError(f"resume: {args.resume!r} has no {cfg.name} beside it (an "
                              "incomplete checkpoint); resume from another checkpoint")
        try:
            resumed = read_config(cfg, use="training")
            check_zip(ckpt, resumed)  # before anything is built: every data key, the caps
        except ConfigError as exc:
            raise ConfigError(f"resume: {exc}") from None
        if (args.norm_obs and not resumed.get("obs_norm")) or \
                (args.norm_reward and not resumed.get("ret_norm")):
            raise ConfigError(f"resume: {cfg.name} lacks the normalisation statistics "
                              "(obs_norm / ret_norm) this run needs; resume from a checkpoint "
                              "written by this version of lfdo-train")
        _resumed_steps(ckpt, resumed)
        if resumed["algo"] != args.algo:
            raise ConfigError(f"resume: the checkpoint was trained with algo={resumed['algo']!r}, "
                              f"this run has algo={args.algo!r}")
        theirs, mine = _legacy_kwargs(resumed["env_kwargs"]), env_kwargs(args)
        diff = sorted(k for k in set(theirs) | set(mine) if theirs.get(k) != mine.get(k))
        if diff:
            k = diff[0]
            raise ConfigError(f"resume: the checkpoint was trained with {k}={theirs.get(k)!r}, "
                              f"this run has {k}={mine.get(k)!r}; pass the same env options")
    if out.is_dir() and entries(out) and not args.overwrite:
        if not _resumes_inside(args):
            raise ConfigError(f"out: {args.out!r} is not empty; pass --overwrite to replace the "
                              "run there, or another --out")
    return resumed


ALGOS = ("ppo", "sac", "td3")


def _legacy_kwargs(env_kw: dict) -> dict:
    """A recorded run's env options, with the reward of the runs written before the env
    option existed (``"input"``, leader_follower_v0) filled in."""
    return {"reward": "input", **env_kw}


def _recorded_scale(args: Args) -> float | None:
    """The residual scale of the run ``--resume`` continues or ``--init-from`` starts from
    (None without one, or when its config is unreadable: the checks below report it)."""
    try:
        if args.resume:
            cfg = read_config(config_path(Path(args.resume)), use="training")
        elif args.init_from:
            path = resolve_model(args.init_from, args.order,
                                 args.seed if args.init_from in SHIPPED else None)
            cfg = read_config(config_path(path), use="training")
        else:
            return None
    except (ConfigError, OSError):
        return None
    scale = cfg["env_kwargs"].get("residual_scale")
    return float(scale) if isinstance(scale, (int, float)) else None


def main(argv=None) -> None:
    """Console entry point (``lfdo-train``); see :func:`train` for the Python API.

    Bad arguments end with one line ``lfdo-train: error: ...`` and exit status 2.
    """
    try:
        train(argv)
    except ConfigError as exc:
        print(f"lfdo-train: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    except OSError as exc:  # a disk that fills or turns read-only during the run
        print(f"lfdo-train: error: {os_error_line(exc)}", file=sys.stderr)
        raise SystemExit(1) from None


class _StopFlag:
    """SIGINT/SIGTERM handlers that ask training to stop at the next step (a second
    SIGINT raises KeyboardInterrupt at once)."""

    def __init__(self):
        self.signal: str | None = None
        self._old: dict = {}

    def __enter__(self):
        def handler(signum, frame):
            name = signal.Signals(signum).name
            if self.signal is not None and signum == signal.SIGINT:
                raise KeyboardInterrupt
            self.signal = name
            print(f"\nlfdo-train: {name} received; saving the model, config and curve "
                  "(Ctrl-C again to abort without saving)", file=sys.stderr, flush=True)

        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, handler)
            except ValueError:  # not the main thread: leave the handlers alone
                pass
        return self

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


def _resumes_inside(args: Args) -> bool:
    """True when the run resumes from a file inside its own ``--out``."""
    return bool(args.resume) and Path(args.resume).resolve().is_relative_to(
        Path(args.out).resolve())


def _clear_run(out: Path) -> None:
    for name in RUN_FILES:
        (out / name).unlink(missing_ok=True)
    for name in RUN_DIRS:
        if (out / name).is_dir():
            shutil.rmtree(out / name)


def reference_costs(vec, envs) -> np.ndarray:
    """For each environment ``e`` in ``envs`` of ``vec`` (a LeaderFollowerVecEnv at the
    start of an episode), the mean cost per control step and follower, ``-r``, that the
    paper's controller (the residual's zero action) pays over that episode: the same
    scenario instance and seed, so the same disturbances, noise and losses."""
    envs = [int(e) for e in envs]
    insts = [vec.batch.instances[e] for e in envs]
    steps = [int(inst.scenario.n_steps) for inst in insts]
    f = vec.feats
    out = np.empty(len(envs))
    for k, tr in enumerate(record(Batch(insts), max(steps))):
        n = min(steps[k], len(tr.t) - 1)  # a diverged reference run ends early
        # rows 1..n; a base that diverges within its first step has only row 0 (its start)
        rows = slice(1, n + 1) if n >= 1 else slice(0, 1)
        # the env's own (compiled) reward terms of these rows, (rows, 3, N), each times dt
        terms = trajectory_reward_terms(tr, rows, w_pos=f.w_pos, w_vel=f.w_vel, w_u=f.w_u,
                                        dt=vec.batch.dt, reward=f.reward_name)
        c = -float(terms.sum(axis=1).mean())
        # an overflowing cost (a diverged base) gives the episode zero weight, never NaN
        out[k] = max(c, 1e-8) if np.isfinite(c) else np.inf
    return out


def reference_normalized(env, vec):
    """``env`` (SB3 VecEnv over ``vec``, a LeaderFollowerVecEnv, slots ordered env by env)
    with each reward divided by :func:`reference_costs` of its episode (``--reward-norm
    reference``): the reference controller then earns about -1 per step on every
    scenario, whatever its own error there."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class ReferenceNormalizedReward(VecEnvWrapper):
        def __init__(self, venv):
            super().__init__(venv)
            self.scale = np.ones(venv.num_envs, dtype=np.float32)

        def _start(self, envs) -> None:
            for e, c in zip(envs, reference_costs(vec, envs), strict=False):
                self.scale[e * vec.n:(e + 1) * vec.n] = 1.0 / c

        def reset(self):
            obs = self.venv.reset()
            self._start(range(vec.E))
            return obs

        def step_wait(self):
            obs, rew, dones, infos = self.venv.step_wait()
            rew = rew * self.scale  # this step's episode (the new one starts below)
            ended = np.flatnonzero(dones.reshape(vec.E, vec.n).any(axis=1))
            if ended.size:  # vec reset them already: their new episodes' costs
                self._start(ended)
            return obs, rew, dones, infos

    return ReferenceNormalizedReward(env)


def _seed(args) -> None:
    """Seed Python, NumPy and torch from ``args.seed``; torch's threads from ``--threads``."""
    import torch

    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    if args.threads:
        torch.set_num_threads(args.threads)


def _prepare_out(args) -> Path:
    """The run directory: cleared with ``--overwrite`` (unless resuming inside it), created,
    and rid of the temporaries of a run killed mid-write."""
    out = Path(args.out)
    if args.overwrite and out.is_dir() and not _resumes_inside(args):
        _clear_run(out)
    out.mkdir(parents=True, exist_ok=True)
    for folder in (out, out / "checkpoints"):
        for junk in folder.glob(".*.tmp") if folder.is_dir() else ():
            junk.unlink(missing_ok=True)
    return out


def attacker_population(text: str) -> list:
    """``--attackers``' population as :class:`lfdo_env.game.DefenderVecEnv` takes it: per
    entry a factory ``() -> attacker``, a fixed mode's class (:data:`lfdo_env.attacker.
    ATTACKERS`) or a loaded ``lfdo-attack train`` run shared by a lambda."""
    from lfdo_env.attacker import ATTACKERS  # the game's modules: only when asked for

    out = []
    for s in (x.strip() for x in str(text).split(",")):
        if s in ATTACKERS:
            out.append(ATTACKERS[s])
        elif s and Path(s).is_dir():
            from lfdo_env.baselines.train_attacker import LearnedAttacker  # loads torch

            learned = LearnedAttacker(s)
            out.append(lambda learned=learned: learned)
        else:
            raise ConfigError(unknown_name("attackers", s, list(ATTACKERS), "attack mode",
                                           also=" or an lfdo-attack train --out folder"))
    return out


def _training_env(args, resumed, kw: dict):
    """``(venv, env)``: the batched env and the wrapped one the model learns on (monitor,
    reference-normalised rewards, VecNormalize with statistics resumed, initialised,
    frozen or fresh as the arguments say)."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from lfdo_env import make_vec_env  # the SB3 VecEnv: needs stable-baselines3 (sb3 extra)

    if args.attackers:
        from lfdo_env.game import DefenderVecEnv  # subclasses SB3's VecEnv (sb3 extra)

        venv = DefenderVecEnv(attacker_population(args.attackers), num_envs=args.num_envs,
                              seed=args.seed, attack_budget=args.attack_budget,
                              attack_scale=args.attack_scale, **kw)
    else:
        venv = make_vec_env(num_envs=args.num_envs, seed=args.seed, **kw)
    env = VecMonitor(venv)
    if args.reward_norm == "reference":
        env = reference_normalized(env, venv)
    if args.norm_reward or args.norm_obs:
        env = VecNormalize(env, norm_obs=args.norm_obs, norm_reward=args.norm_reward,
                           gamma=args.gamma, clip_obs=10.0)
        if resumed is not None:
            _load_norm(env, resumed)
        elif args.init_from:
            src = _init_source(args)[1]
            _load_norm(env, src, obs_dim=venv.observation_space.shape[0])
            if (src.get("args") or {}).get("reward_norm", "none") != args.reward_norm:
                from stable_baselines3.common.running_mean_std import RunningMeanStd

                env.ret_rms = RunningMeanStd(shape=())  # other rewards: other statistics
        elif args.obs_norm == "train":
            env.obs_rms.mean, env.obs_rms.var, env.obs_rms.count = clean_obs_stats(args)
        run_args = resumed["args"] if resumed is not None else dataclasses.asdict(args)
        if run_args.get("obs_norm") == "train" or run_args.get("init_from"):
            freeze_obs_stats(env)
    return venv, env


def _model(args, env, resumed, out: Path, n_slots: int):
    """The SB3 model: resumed from ``--resume``, or a new PPO / SAC (then initialised from
    ``--init-from``)."""
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.noise import NormalActionNoise

    arch = net_arch(args)
    tb = str(out / "tb") if args.tensorboard else None
    policy_kwargs = dict(net_arch=arch, log_std_init=args.log_std_init)
    if resumed is not None:
        model = load_sb3(args.resume, resumed, env=env, device=args.device, tensorboard_log=tb)
    elif args.algo == "td3":
        dim = env.action_space.shape[0]
        noise = NormalActionNoise(np.zeros(dim), np.full(dim, np.exp(args.log_std_init)))
        model = TD3("MlpPolicy", env, learning_rate=args.learning_rate,
                    batch_size=args.batch_size, gamma=args.gamma, train_freq=1,
                    gradient_steps=1, learning_starts=10 * n_slots, action_noise=noise,
                    policy_kwargs=dict(net_arch=arch), tensorboard_log=tb, seed=args.seed,
                    device=args.device, verbose=0)
    elif args.algo == "ppo":
        model = PPO("MlpPolicy", env, learning_rate=args.learning_rate, n_steps=args.n_steps,
                    batch_size=args.batch_size, n_epochs=args.n_epochs, gamma=args.gamma,
                    gae_lambda=args.gae_lambda, clip_range=args.clip_range, ent_coef=args.ent_coef,
                    policy_kwargs=policy_kwargs, tensorboard_log=tb, seed=args.seed,
                    device=args.device, verbose=0)
    else:
        model = SAC("MlpPolicy", env, learning_rate=args.learning_rate, batch_size=args.batch_size,
                    gamma=args.gamma, train_freq=1, gradient_steps=1, learning_starts=10 * n_slots,
                    policy_kwargs=policy_kwargs, tensorboard_log=tb, seed=args.seed,
                    device=args.device, verbose=0)
    if args.init_from:
        init_weights(model, *_init_source(args))
    elif resumed is None and args.zero_init:
        zero_residual(model, args.log_std_init)
    return model


def zero_residual(model, log_std_init: float) -> None:
    """Zero the last layer of ``model``'s actor (PPO's ``action_net``, SAC's ``mu``, TD3's
    last linear layer, and their targets), so that its deterministic action is exactly 0:
    a residual that starts at its base. SAC's state-dependent log std starts at
    ``log_std_init`` everywhere (its weights zeroed, its bias set), a small initial spread."""
    import torch

    def last_linear(module):
        return [m for m in module.modules() if isinstance(m, torch.nn.Linear)][-1]

    with torch.no_grad():
        if hasattr(model.policy, "action_net"):  # PPO
            layers = [model.policy.action_net]
        elif hasattr(model.actor, "log_std"):  # SAC
            layers = [model.actor.mu]
            model.actor.log_std.weight.zero_()
            model.actor.log_std.bias.fill_(log_std_init)
        else:  # TD3: mu = [..., Linear, Tanh]
            layers = [last_linear(model.actor.mu)]
        for layer in layers:
            layer.weight.zero_()
            layer.bias.zero_()
        if getattr(model, "actor_target", None) is not None:
            model.actor_target.load_state_dict(model.actor.state_dict())


def actor_parameters(model) -> list:
    """The parameters of ``model``'s actor (what the critic warm-up freezes): PPO's policy
    network, action layer and log std; SAC's and TD3's actor."""
    pol = model.policy
    if hasattr(pol, "action_net"):
        params = list(pol.mlp_extractor.policy_net.parameters()) + \
            list(pol.action_net.parameters())
        return params + ([pol.log_std] if isinstance(getattr(pol, "log_std", None),
                                                     type(params[0])) else [])
    return list(model.actor.parameters())


CURVE_HEADER = "follower_steps,mean_episode_return,episodes"
"""The header of ``training_curve.csv``."""


class CurveFile:
    """``training_curve.csv``, created (with its header) at the first finished episode and
    appended to as episodes end: a run that finishes no episode writes no curve file. An
    existing file (the rows of the checkpoint resumed from) is appended to."""

    def __init__(self, path: Path):
        self.path, self.fh = Path(path), None

    def write(self, steps: int, mean_return: float, episodes: int) -> None:
        if self.fh is None:
            fresh = not self.path.is_file()
            self.fh = open(self.path, "a")
            if fresh:
                self.fh.write(CURVE_HEADER + "\n")
        self.fh.write(f"{steps},{mean_return:.6g},{episodes}\n")
        self.fh.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.fh is not None:
            self.fh.close()
        return False


def _run_callbacks(curve: CurveFile, stop, make_config, every: int, folder: Path) -> list:
    """The run's own callbacks: the training curve (which also stops on a signal) and,
    with ``every > 0`` calls, the checkpoints."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Curve(BaseCallback):
        """Mean episode return per follower (from VecMonitor) against follower-steps,
        appended to training_curve.csv as episodes end; stops training on a signal."""

        def _on_step(self) -> bool:
            eps = [i["episode"]["r"] for i in self.locals["infos"] if "episode" in i]
            if eps:
                curve.write(int(self.num_timesteps), float(np.mean(eps)), len(eps))
            return stop.signal is None

    class Checkpoint(BaseCallback):
        """``ckpt_<steps>_steps.json`` (config and statistics), then the ``.zip``: both
        atomic, so a checkpoint whose zip exists is whole and resumes on its own."""

        def _on_step(self) -> bool:
            if self.n_calls % every == 0:
                folder.mkdir(parents=True, exist_ok=True)
                stem = folder / f"ckpt_{self.num_timesteps}_steps"
                atomic_write_text(stem.with_suffix(".json"), json.dumps(make_config(), indent=1))
                save_sb3(self.model, stem.with_suffix(".zip"))
            return True

    return [Curve()] + ([Checkpoint()] if every > 0 else [])


def warmup_callback(model, until: int):
    """An SB3 callback that keeps the actor's weights frozen (``requires_grad`` off, so the
    optimiser leaves them) while ``num_timesteps < until`` follower-steps: the critic warms
    up on the base's returns before the residual moves (Silver et al. 2018)."""
    from stable_baselines3.common.callbacks import BaseCallback

    params = actor_parameters(model)

    class Warmup(BaseCallback):
        def _set(self) -> None:
            on = self.num_timesteps >= until
            for p in params:
                p.requires_grad_(on)

        def _on_training_start(self) -> None:
            self._set()

        def _on_rollout_end(self) -> None:
            self._set()

        def _on_step(self) -> bool:
            return True

    return Warmup()


def _report(out: Path, config: dict, start_steps: int, signal) -> None:
    """The closing lines; a run stopped by a signal says how to continue and exits 130/143."""
    done = config["follower_steps"] - start_steps
    print(f"{'stopped by ' + signal + '; ' if signal else ''}saved {out / 'model.zip'} "
          f"and {out / 'config.json'} ({done} follower-steps in {config['wall_seconds']:.0f} s, "
          f"{config['steps_per_second']:.0f} steps/s; {config['follower_steps']} in all)")
    _plot_curve(out)
    if signal:
        print(f"continue with: lfdo-train --resume {out / 'model.zip'} --out {out} "
              f"(and the same options)")
        raise SystemExit(130 if signal == "SIGINT" else 143)


def train(argv=None, callbacks=()) -> Path:
    """Train with command-line style ``argv``; returns the path of the saved model.

    ``callbacks``: extra SB3 callbacks run after the run's own (``lfdo-sweep`` reports the
    training curve to Ray Tune through one)."""
    args = parse_args(argv)
    if not str(args.out).strip():
        raise ConfigError("out: --out is empty; expected an output directory")
    with claimed(args.out, "lfdo-train"):  # one writer per run directory, before looking inside
        resumed = check_args(args)  # runs without stable-baselines3 (lfdo-sweep's checks)
        check_writable(args.out)
        require_extra("lfdo-train", "sb3", ("stable_baselines3", "torch"))
        return _train(args, resumed, callbacks)


def trim_curve(path: Path, steps: int) -> int:
    """Rewrite ``training_curve.csv`` (atomically) to the rows of the checkpoint resumed
    from: rows up to ``steps`` follower-steps, whole and well-formed. A run killed after
    its last checkpoint wrote rows of a segment that resuming trains again (the steps
    would go backwards); a torn last line is dropped too. No row left (a checkpoint before
    the first finished episode): the file is removed, never left empty. Returns the rows
    kept."""
    text = path.read_text(errors="replace") if path.is_file() else ""
    lines = text.split("\n")
    if not text.endswith("\n"):
        lines = lines[:-1]  # a line cut by a crash (or the empty tail)
    kept = []
    for line in lines[1:]:
        parts = line.split(",")
        try:
            n, ret, eps = int(parts[0]), float(parts[1]), int(parts[2])
        except (ValueError, IndexError):
            continue
        if len(parts) == 3 and 0 <= n <= steps and np.isfinite(ret) and eps > 0 and \
                (not kept or n >= kept[-1][0]):
            kept.append((n, line))
    if not kept:
        path.unlink(missing_ok=True)
        return 0
    atomic_write_text(path, "\n".join([CURVE_HEADER] + [line for _, line in kept]) + "\n")
    return len(kept)


def _train(args: Args, resumed, callbacks) -> Path:
    """:func:`train` once the run directory is this process's."""
    from stable_baselines3.common.callbacks import CallbackList

    _seed(args)
    out = _prepare_out(args)
    kw = env_kwargs(args)
    venv, env = _training_env(args, resumed, kw)
    n_slots = venv.num_envs
    if args.algo == "ppo" and resumed is None:  # a resumed model keeps its own batch size
        fitted = fit_batch_size(args.batch_size, args.n_steps, n_slots)
        if fitted != args.batch_size:
            print(f"lfdo-train: --batch-size {args.batch_size} does not divide PPO's rollout "
                  f"of {args.n_steps * n_slots:,} follower-steps (n_steps {args.n_steps} x "
                  f"{n_slots} slots); training with minibatches of {fitted} "
                  f"({args.n_steps * n_slots // fitted} per epoch)", flush=True)
            args.batch_size = fitted  # config.json records the size trained with
    model = _model(args, env, resumed, out, n_slots)
    try:
        start_steps = check_int("num_timesteps", model.num_timesteps, 0, MAX_STEPS)
    except ConfigError as exc:
        raise ConfigError(f"resume: {exc}") from None
    remaining = args.total_timesteps - start_steps
    if remaining > 0:
        remaining = planned_steps(args, model, venv, remaining, start_steps)
    curve_path = out / "training_curve.csv"
    t0 = time.perf_counter()
    stop = _StopFlag()

    def make_config(interrupted: str | None = None) -> dict:
        wall = time.perf_counter() - t0
        steps = int(model.num_timesteps)
        return {"args": dataclasses.asdict(args), "env_kwargs": kw, "algo": args.algo,
                "obs_norm": _obs_norm(env), "ret_norm": _ret_norm(env),
                "follower_steps": steps, "resumed_from_steps": start_steps,
                "wall_seconds": wall,  # this run only
                "steps_per_second": (steps - start_steps) / max(wall, 1e-9),  # this run only
                "interrupted": interrupted,
                "obs_dim": int(venv.observation_space.shape[0]),
                "obs_layout": venv.obs_layout, "lfdo_env_version": _version(),
                "residual_scale_rule": AUTO_SCALE_RULE if getattr(args, "auto_scale", False)
                else "given"}

    if resumed is not None and curve_path.is_file():
        # the curve of the checkpoint resumed from, not of a lost segment
        trim_curve(curve_path, start_steps)
    else:
        curve_path.unlink(missing_ok=True)
    with CurveFile(curve_path) as curve, stop:
        every = max(1, args.checkpoint_freq // n_slots) if args.checkpoint_freq > 0 else 0
        run_callbacks = _run_callbacks(curve, stop, make_config, every, out / "checkpoints")
        if args.warmup_steps > 0:
            run_callbacks.append(warmup_callback(model, args.warmup_steps))
        run_callbacks += list(callbacks)
        if remaining > 0:
            # SB3 adds the resumed steps itself (reset_num_timesteps=False)
            model.learn(total_timesteps=remaining, callback=CallbackList(run_callbacks),
                        progress_bar=args.progress_bar, reset_num_timesteps=resumed is None)
        else:
            print(f"lfdo-train: the checkpoint already has {start_steps} >= "
                  f"{args.total_timesteps} follower-steps; saving it unchanged")
        config = make_config(stop.signal)
        atomic_write_text(out / "config.json", json.dumps(config, indent=2))
        save_sb3(model, out / "model.zip")
    _report(out, config, start_steps, stop.signal)
    return out / "model.zip"


def planned_steps(args: Args, model, venv, remaining: int, start_steps: int = 0) -> int:
    """The follower-steps this run trains for ``remaining`` more: SB3 trains PPO in whole
    rollouts (``n_steps`` x slots follower-steps) and SAC / TD3 in whole steps of the batch
    (one follower-step per slot), so ``remaining`` rounded up to those; passed to
    ``learn``, which then runs exactly as it would with ``remaining`` (the learning rate and
    clip range are constants) while its progress bar shows the true total. One line says
    so when rounding changes the count, and a warning line before training when no episode
    will end in it (no training curve then): how many follower-steps one episode takes
    at this ``--num-envs`` and what ``--total-timesteps`` finishes one and ten."""
    slots = venv.num_envs
    unit = model.n_steps * slots if args.algo == "ppo" else slots
    run = -(-remaining // unit) * unit
    if run != remaining:
        what = (f"rollouts of {unit:,} (n_steps {model.n_steps} x {slots} slots)"
                if args.algo == "ppo" else f"steps of the batch ({slots} slots)")
        also = f" (to {start_steps + run:,} in all)" if start_steps else ""
        print(f"lfdo-train: training {run:,} follower-steps{also}: --total-timesteps "
              f"{args.total_timesteps:,} rounded up to whole {what}", flush=True)
    length = (venv.episode_steps if hasattr(venv, "episode_steps")  # DefenderVecEnv
              else int(venv.core.n_steps.max()))  # control steps of an episode
    episode = length * slots
    if run < episode:
        print(f"lfdo-train: warning: no episode will finish, so no training curve: one "
              f"episode is {episode:,} follower-steps at --num-envs {args.num_envs} "
              f"({length:,} control steps x {slots} slots), this run trains {run:,}; "
              f"--total-timesteps {start_steps + episode} finishes one per environment, "
              f"{start_steps + 10 * episode} ten", file=sys.stderr, flush=True)
    return run


def clean_obs_stats(args: Args) -> tuple:
    """(mean, var, count) of the observations of one whole episode of the paper's
    controller (the zero residual) on each of ``num_envs`` environments of the ``train``
    family, seeded with ``seed`` (``--obs-norm train``). The obs-specs entries get mean 0
    and variance 1: they pass through as they are."""
    from lfdo_env import make_vec_env  # the SB3 VecEnv: needs stable-baselines3 (sb3 extra)

    kw = {**env_kwargs(zero_action_args(args)), "family": "train"}
    vec = make_vec_env(num_envs=args.num_envs, seed=args.seed, **kw)
    rows = [vec.reset()]
    zero = np.zeros((vec.num_envs, vec.dim), dtype=np.float32)
    for _ in range(int(vec.core.n_steps.max()) - 1):  # the last step's obs is a reset's
        rows.append(vec.step(zero)[0])
    vec.close()
    obs = np.concatenate(rows).astype(np.float64)
    mean, var = obs.mean(axis=0), obs.var(axis=0)
    base = obs_dim(args.order, args.dim, obs_integral=args.obs_integral)
    mean[base:], var[base:] = 0.0, 1.0
    return mean, var, float(len(obs))


def freeze_obs_stats(env) -> None:
    """Stop a VecNormalize from updating its observation statistics (the reward's
    statistics keep running)."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    class Frozen(RunningMeanStd):
        def update(self, arr) -> None:
            pass

    frozen = Frozen(shape=env.obs_rms.mean.shape)
    frozen.mean, frozen.var, frozen.count = env.obs_rms.mean, env.obs_rms.var, env.obs_rms.count
    env.obs_rms = frozen


def _init_source(args: Args) -> tuple:
    """(path, checked config) of ``--init-from``; ConfigError unless it is a model this
    run can start from (same algo, control, residual scale, order, dim, network; the run
    may add the obs-specs entries, not drop them)."""
    try:
        path = resolve_model(args.init_from, args.order, args.seed if args.init_from in SHIPPED
                             else None)
        config = read_config(config_path(path), use="training")
        check_zip(path, config)  # before anything is built: every data key, the caps
    except ConfigError as exc:
        raise ConfigError(f"init_from: {exc}") from None
    theirs, mine = config["env_kwargs"], env_kwargs(args)
    for key in ("control", "order", "dim", "residual_scale", "u_max", "obs_integral"):
        if theirs.get(key) != mine.get(key):
            raise ConfigError(f"init_from: {str(path)!r} was trained with {key}="
                              f"{theirs.get(key)!r}, this run has {key}={mine.get(key)!r}")
    if theirs.get("obs_specs") and not mine.get("obs_specs"):
        raise ConfigError(f"init_from: {str(path)!r} observes the obs-specs entries; pass "
                          "--obs-specs")
    if mine.get("obs_specs") and not theirs.get("obs_specs") and args.algo != "ppo":
        raise ConfigError("init_from: adding the obs-specs inputs to a trained network is "
                          "supported for ppo (SAC's critics also take the action)")
    src = config.get("args") or {}
    for key in ("algo", "net_arch"):
        if src.get(key, getattr(args, key)) != getattr(args, key):
            raise ConfigError(f"init_from: {str(path)!r} was trained with {key}="
                              f"{src.get(key)!r}, this run has {key}={getattr(args, key)!r}")
    if not config.get("obs_norm"):
        raise ConfigError(f"init_from: {str(path)!r} has no observation statistics")
    return path, config


def init_weights(model, path, config) -> None:
    """Copy the policy and value weights of the model at ``path`` into ``model``; input
    layers that are wider here (the obs-specs entries) get zero weights for the extra
    inputs, so ``model``'s deterministic actions and values are exactly that model's.
    The log standard deviation of the actions is not copied: exploration restarts at
    ``model``'s ``log_std_init``."""
    import torch

    src = load_sb3(path, config, device=model.device).policy.state_dict()
    dst = model.policy.state_dict()
    with torch.no_grad():
        for name, w in dst.items():
            if name == "log_std":
                continue
            v = src[name]
            if v.shape == w.shape:
                w.copy_(v)
            else:  # an input layer: (out, old obs_dim) -> (out, obs_dim)
                w.zero_()
                w[:, :v.shape[1]] = v
    model.policy.load_state_dict(dst)


def _obs_norm(env) -> dict | None:
    """Observation-normalisation statistics of a VecNormalize (None if not normalising)."""
    if not getattr(env, "norm_obs", False):
        return None
    return {"mean": env.obs_rms.mean.tolist(), "var": env.obs_rms.var.tolist(),
            "count": float(env.obs_rms.count), "clip": float(env.clip_obs),
            "eps": float(env.epsilon)}


def _ret_norm(env) -> dict | None:
    """Return-normalisation statistics of a VecNormalize (None if not normalising rewards)."""
    if not getattr(env, "norm_reward", False):
        return None
    return {"mean": np.atleast_1d(env.ret_rms.mean).tolist(),
            "var": np.atleast_1d(env.ret_rms.var).tolist(), "count": float(env.ret_rms.count)}


def _load_norm(env, config: dict, obs_dim: int | None = None) -> None:
    """Restore both running statistics of a VecNormalize from a checked config.
    ``obs_dim`` longer than the config's: the extra (obs-specs) entries get mean 0 and
    variance 1."""
    norm = config.get("obs_norm")
    if norm and getattr(env, "norm_obs", False):
        n = len(norm["mean"])
        size = n if obs_dim is None else obs_dim
        env.obs_rms.mean = np.zeros(size)
        env.obs_rms.var = np.ones(size)
        env.obs_rms.mean[:n] = norm["mean"]
        env.obs_rms.var[:n] = norm["var"]
        env.obs_rms.count = float(norm["count"])
    ret = config.get("ret_norm")
    if ret and getattr(env, "norm_reward", False):
        env.ret_rms.mean = np.float64(ret["mean"][0])
        env.ret_rms.var = np.float64(ret["var"][0])
        env.ret_rms.count = float(ret["count"])


def _version() -> str:
    return lfdo_env.__version__


def read_curve(out) -> np.ndarray:
    """The rows of ``OUT/training_curve.csv`` as an array (follower-steps, mean episode
    return, episodes), shape (rows, 3); (0, 3) where the run finished no episode (no
    file). Lines that are not three numbers (a line torn by a crash) are skipped."""
    path = Path(out) / "training_curve.csv"
    rows = []
    for line in path.read_text(errors="replace").splitlines()[1:] if path.is_file() else ():
        try:
            row = [float(x) for x in line.split(",")]
        except ValueError:
            continue
        if len(row) == 3:
            rows.append(row)
    return np.array(rows, dtype=float).reshape(-1, 3)


def _plot_curve(out: Path) -> None:
    """``training_curve.png`` from ``training_curve.csv`` (skipped without matplotlib); a
    run that finished no episode has neither (one line says so, and a figure left by an
    earlier segment of a resumed run is removed)."""
    rows = read_curve(out)
    if not rows.size:
        (out / "training_curve.png").unlink(missing_ok=True)
        print("lfdo-train: no episode finished: no training_curve.csv or training_curve.png "
              "written", flush=True)
        return
    try:
        import matplotlib  # noqa: F401
    except ImportError:  # plotting extra not installed
        return
    plotting.training_curve_figure(rows[:, 0], rows[:, 1], out / "training_curve.png")


if __name__ == "__main__":
    main(sys.argv[1:])
