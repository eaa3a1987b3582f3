"""Train a residual (or direct) follower policy with stable-baselines3, CleanRL style.

One file: the documented arguments (``Args``), a seeding block, and ``main``. The policy
is shared by every follower (parameter sharing over ``lfdo_env.make_vec_env``) and acts
on its local observation. In ``residual`` mode (default) its action adds
``residual_scale * a`` to the paper's controller; ``direct`` is the pure-RL baseline.

    lfdo-train --total-timesteps 2000000 --out runs/my-residual
    python -m lfdo_env.baselines.train_residual --algo sac --total-timesteps 200000

Writes ``OUT/model.zip`` (SB3), ``OUT/config.json`` (these arguments and the env
options: what ``lfdo-eval --policy OUT/model.zip`` needs), ``OUT/training_curve.csv`` and
``OUT/training_curve.png``, checkpoints in ``OUT/checkpoints/`` and, with
``--tensorboard``, TensorBoard logs in ``OUT/tb/``. ``--resume CKPT.zip`` continues a run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import random
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class Args:
    algo: str = "ppo"
    """``ppo`` or ``sac`` (stable-baselines3)"""
    control: str = "residual"
    """``residual`` (learned correction on top of the paper's controller) or ``direct``"""
    scenario: str = "paper"
    """base scenario: its order, dim, dt, duration and gains are kept"""
    family: str = "train"
    """randomised scenario family drawn at every reset (``none``: the fixed scenario)"""
    order: int = 2
    """1 or 2 (first- or second-order agents)"""
    dim: int = 1
    """spatial dimension"""
    duration: float = 100.0
    """episode length in seconds (2000 control steps at dt = 0.05)"""
    num_envs: int = 16
    """environments in the batch; the VecEnv has num_envs * N follower slots"""
    total_timesteps: int = 20_000_000
    """follower-steps to train for (SB3 counts one step per slot)"""
    seed: int = 0
    """seeds torch, numpy, random and the environments (slot seeds seed + idx)"""
    residual_scale: float = 20.0
    """residual mode: action a in [-1, 1] adds residual_scale * a to u_ref"""
    u_max: float = 100.0
    """direct mode: actions are inputs in [-u_max, u_max]"""
    w_pos: float = 1.0
    """reward weight of ||x_i - x_0||^2"""
    w_vel: float = 0.1
    """reward weight of ||v_i - v_0||^2 (second order)"""
    w_u: float = 0.01
    """reward weight of ||u_i||^2"""
    learning_rate: float = 3e-4
    """optimizer step size"""
    n_steps: int = 256
    """PPO: steps per slot per rollout"""
    batch_size: int = 4096
    """minibatch size (PPO) / batch size (SAC)"""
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
    norm_obs: bool = True
    """normalise observations with VecNormalize (the statistics are saved in config.json
    and applied by the evaluation)"""
    out: str = "runs/residual-ppo"
    """output directory"""
    tensorboard: bool = False
    """write TensorBoard logs to OUT/tb"""
    checkpoint_freq: int = 5_000_000
    """save a checkpoint every this many follower-steps (0: never)"""
    resume: str = ""
    """path of a checkpoint (.zip) to continue from"""
    progress_bar: bool = True
    """show a progress bar"""
    device: str = "cpu"
    """torch device; small MLPs train fastest on the CPU"""
    threads: int = 1
    """torch CPU threads (0: torch's default; 1 is fastest for these small networks)"""


def parse_args(argv=None) -> Args:
    """Command-line flags generated from :class:`Args` (``--total-timesteps`` etc.)."""
    doc = {}
    src = Path(__file__).read_text().split("class Args:")[1].split("\n\n\n")[0].splitlines()
    for i, line in enumerate(src):
        if ":" in line and "=" in line and i + 1 < len(src) and '"""' in src[i + 1]:
            doc[line.split(":")[0].strip()] = src[i + 1].strip().strip('"')
    parser = argparse.ArgumentParser(prog="lfdo-train", description=__doc__.split("\n\n")[0])
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("bool", bool):
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default,
                                help=doc.get(f.name, ""))
        else:
            typ = {"int": int, "float": float, "str": str}.get(str(f.type), str)
            parser.add_argument(flag, type=typ, default=f.default, help=doc.get(f.name, "") +
                                f" (default: {f.default})")
    return Args(**vars(parser.parse_args(argv)))


def env_kwargs(args: Args) -> dict:
    """The options of :func:`lfdo_env.make_env` this run uses (saved in config.json)."""
    kw = dict(scenario=args.scenario, control=args.control, order=args.order, dim=args.dim,
              duration=args.duration, w_pos=args.w_pos, w_vel=args.w_vel, w_u=args.w_u)
    if args.family.lower() != "none":
        kw["family"] = args.family
    if args.control == "residual":
        kw["residual_scale"] = args.residual_scale
    else:
        kw["u_max"] = args.u_max
    return kw


def check_args(args: Args) -> None:
    from lfdo_env.errors import ConfigError

    if args.algo not in ("ppo", "sac"):
        raise ConfigError(f"algo: expected 'ppo' or 'sac', got {args.algo!r}")
    if args.control not in ("residual", "direct"):
        raise ConfigError(f"control: expected 'residual' or 'direct', got {args.control!r}")
    for name in ("total_timesteps", "num_envs", "n_steps", "batch_size", "n_epochs"):
        if getattr(args, name) < 1:
            raise ConfigError(f"{name}: expected a positive integer, got {getattr(args, name)}")
    if args.resume and not Path(args.resume).is_file():
        raise ConfigError(f"resume: no checkpoint file at {args.resume!r}")


def main(argv=None) -> None:
    """Console entry point (``lfdo-train``); see :func:`train` for the Python API."""
    train(argv)


def train(argv=None) -> Path:
    """Train with command-line style ``argv``; returns the path of the saved model."""
    args = parse_args(argv)
    check_args(args)
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from lfdo_env import make_vec_env

    # -- seeding ---------------------------------------------------------------------------
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    if args.threads:
        torch.set_num_threads(args.threads)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    kw = env_kwargs(args)
    venv = make_vec_env(num_envs=args.num_envs, seed=args.seed, **kw)
    n_slots = venv.num_envs
    env = VecMonitor(venv)
    if args.norm_reward or args.norm_obs:
        env = VecNormalize(env, norm_obs=args.norm_obs, norm_reward=args.norm_reward,
                           gamma=args.gamma, clip_obs=10.0)
        if args.resume and Path(args.resume).with_suffix(".json").is_file():
            _load_obs_norm(env, json.loads(Path(args.resume).with_suffix(".json").read_text()))
    arch = [int(x) for x in args.net_arch.split(",") if x.strip()]
    tb = str(out / "tb") if args.tensorboard else None
    if args.resume:
        algo_cls = PPO if args.algo == "ppo" else SAC
        model = algo_cls.load(args.resume, env=env, device=args.device, tensorboard_log=tb)
    elif args.algo == "ppo":
        model = PPO("MlpPolicy", env, learning_rate=args.learning_rate, n_steps=args.n_steps,
                    batch_size=args.batch_size, n_epochs=args.n_epochs, gamma=args.gamma,
                    gae_lambda=args.gae_lambda, clip_range=args.clip_range, ent_coef=args.ent_coef,
                    policy_kwargs=dict(net_arch=arch, log_std_init=args.log_std_init),
                    tensorboard_log=tb, seed=args.seed, device=args.device, verbose=0)
    else:
        model = SAC("MlpPolicy", env, learning_rate=args.learning_rate, batch_size=args.batch_size,
                    gamma=args.gamma, train_freq=1, gradient_steps=1, learning_starts=10 * n_slots,
                    policy_kwargs=dict(net_arch=arch, log_std_init=args.log_std_init),
                    tensorboard_log=tb, seed=args.seed, device=args.device, verbose=0)

    class Curve(BaseCallback):
        """Mean episode return per follower (from VecMonitor) against follower-steps."""

        def __init__(self):
            super().__init__()
            self.rows: list[tuple[int, float, int]] = []

        def _on_step(self) -> bool:
            eps = [i["episode"]["r"] for i in self.locals["infos"] if "episode" in i]
            if eps:
                self.rows.append((int(self.num_timesteps), float(np.mean(eps)), len(eps)))
            return True

    t0 = time.perf_counter()

    def make_config() -> dict:
        wall = time.perf_counter() - t0
        return {"args": dataclasses.asdict(args), "env_kwargs": kw, "algo": args.algo,
                "obs_norm": _obs_norm(env), "wall_seconds": wall,
                "follower_steps": int(model.num_timesteps),
                "steps_per_second": model.num_timesteps / max(wall, 1e-9),
                "obs_dim": int(venv.observation_space.shape[0]), "lfdo_env_version": _version()}

    class Checkpoint(CheckpointCallback):
        """SB3 checkpoints plus ``<checkpoint>.json`` (env options, observation statistics),
        so that a checkpoint evaluates (``lfdo-eval --model``) and resumes on its own."""

        def _on_step(self) -> bool:
            due = self.n_calls % self.save_freq == 0
            ok = super()._on_step()
            if due:
                Path(self._checkpoint_path(extension="json")).write_text(json.dumps(make_config()))
            return ok

    curve = Curve()
    callbacks = [curve]
    if args.checkpoint_freq > 0:
        callbacks.append(Checkpoint(max(1, args.checkpoint_freq // n_slots),
                                    str(out / "checkpoints"), name_prefix="ckpt"))
    model.learn(total_timesteps=args.total_timesteps, callback=CallbackList(callbacks),
                progress_bar=args.progress_bar, reset_num_timesteps=not args.resume)
    model.save(out / "model.zip")
    config = make_config()
    (out / "config.json").write_text(json.dumps(config, indent=2))
    print(f"saved {out / 'model.zip'} ({model.num_timesteps} follower-steps in "
          f"{config['wall_seconds']:.0f} s, {config['steps_per_second']:.0f} steps/s)")
    _write_curve(out, curve.rows)
    return out / "model.zip"


def _obs_norm(env) -> dict | None:
    """Observation-normalisation statistics of a VecNormalize (None if not normalising)."""
    if not getattr(env, "norm_obs", False):
        return None
    return {"mean": env.obs_rms.mean.tolist(), "var": env.obs_rms.var.tolist(),
            "count": float(env.obs_rms.count), "clip": float(env.clip_obs), "eps": float(env.epsilon)}


def _load_obs_norm(env, config: dict) -> None:
    norm = config.get("obs_norm")
    if norm and getattr(env, "norm_obs", False):
        env.obs_rms.mean = np.asarray(norm["mean"])
        env.obs_rms.var = np.asarray(norm["var"])
        env.obs_rms.count = norm["count"]


def normalize_obs(obs: np.ndarray, config: dict) -> np.ndarray:
    """Apply a saved model's observation normalisation (identity if it had none)."""
    norm = config.get("obs_norm")
    if not norm:
        return obs
    z = (obs - np.asarray(norm["mean"])) / np.sqrt(np.asarray(norm["var"]) + norm["eps"])
    return np.clip(z, -norm["clip"], norm["clip"]).astype(np.float32)


def _version() -> str:
    import lfdo_env

    return lfdo_env.__version__


def _write_curve(out: Path, rows: list) -> None:
    with open(out / "training_curve.csv", "w") as fh:
        fh.write("follower_steps,mean_episode_return,episodes\n")
        for r in rows:
            fh.write(f"{r[0]},{r[1]:.6g},{r[2]}\n")
    try:
        from matplotlib.figure import Figure
    except ImportError:  # plotting extra not installed
        return
    fig = Figure(figsize=(6, 3.5))
    ax = fig.add_subplot()
    if rows:
        steps, ret, _ = zip(*rows)
        ax.plot(steps, ret, ".-", ms=3)
    ax.set_xlabel("follower-steps")
    ax.set_ylabel("mean episode return per follower")
    ax.set_title("training curve")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "training_curve.png", dpi=120)


if __name__ == "__main__":
    main(sys.argv[1:])
