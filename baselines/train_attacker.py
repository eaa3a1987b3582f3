"""``lfdo-attack``: train a learned attacker (SB3 PPO on
:class:`~lfdo_env.attacker.AttackerEnv`) against a frozen defender, and evaluate it
against the fixed attack modes at the same budget (docs/attacks.md).

``lfdo-attack train --defender lqr-tuned --family attack-links --attack-budget 10
--total-timesteps 200000 --seed 0 --out runs/attacker`` writes ``OUT/model.zip`` (SB3's),
``OUT/policy.pt`` (the policy's weights alone, loaded with ``torch.load(weights_only=True)``:
nothing is unpickled), ``OUT/config.json`` (every setting, the observation statistics, the
steps and wall time) and ``OUT/training_curve.csv``. Training seeds: environment ``e`` of
``--n-envs`` is reset with ``seed + e`` once (its RNG then draws every episode); they must lie
in ``[0, 10**6)`` and never in the sealed ``TEST_SEEDS``.

``lfdo-attack eval --model OUT --split dev --episodes 50`` plays, on the same episodes (the
split's seeds of the family), the defender with no attack, under each fixed mode
(:data:`~lfdo_env.attacker.FIXED_MODES`) and under the learned attacker, and reports
the defender's mean RMS tracking error and the paired ratio learned / strongest fixed mode
with its 95% bootstrap interval (:func:`lfdo_env.baselines.evaluation.stats.paired`). The
strongest fixed mode is the one with the largest mean RMS error on DEV episodes: on
``--split test`` it is chosen on ``--select-episodes`` DEV episodes first (or given by
``--strongest``), never on test.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import lfdo_env
from lfdo_env.attacker import (
    ATTACKERS,
    DEFAULT_BUDGET,
    DEFAULT_DEFENDER,
    DEFAULT_FAMILY,
    DEFAULT_SCALE,
    FIXED_MODES,
    AttackerEnv,
    NoAttack,
    ResidualAttackerEnv,
    on_base,
)
from lfdo_env.checkpoints.zipio import atomic_write_text
from lfdo_env.envs.families import refuse_test_seeds, split_seeds
from lfdo_env.errors import ConfigError, check_int, check_positive, unknown_name

from .evaluation.stats import paired, rounded

TRAIN_SEEDS = range(0, 10**6)
"""Where training seeds lie (lfdo-train's convention)."""
JSON_DIGITS = 5
"""Significant digits of the floats of ``eval --json`` (docs/data stays small)."""
RUN_FILES = ("model.zip", "policy.pt", "config.json", "training_curve.csv")


def _need_sb3() -> None:
    try:
        import stable_baselines3  # noqa: F401
        import torch  # noqa: F401
    except ImportError as exc:
        raise ConfigError(f"stable-baselines3: lfdo-attack trains and plays its attacker with "
                          f"SB3 and torch: pip install 'lfdo_env[sb3]' ({exc})") from None


# -- the learned attacker as a policy -----------------------------------------------------------
def _policy(observation_space, action_space, net_arch, log_std_init):
    from stable_baselines3.common.policies import ActorCriticPolicy

    return ActorCriticPolicy(observation_space, action_space, lambda _: 0.0,
                             net_arch=list(net_arch), log_std_init=log_std_init)


class LearnedAttacker:
    """A trained attacker (``lfdo-attack train``'s run) as a policy of ``attacker_0``, with
    the scripted attackers' interface: ``reset(env, seed)``, ``attacker(obs) -> action``
    (deterministic: the policy's mean, with the saved observation statistics; a run
    trained with ``--base-mode`` adds it to its fixed mode's action, :func:`on_base`)."""

    mode = "learned"

    def __init__(self, run):
        _need_sb3()
        import torch

        run = Path(run)
        if run.suffix == ".json" or run.suffix == ".pt" or run.suffix == ".zip":
            run = run.parent
        cfg_path = run / "config.json"
        if not cfg_path.is_file():
            raise ConfigError(f"model: no config.json in {str(run)!r} (expected an "
                              "lfdo-attack train --out folder)")
        self.config = json.loads(cfg_path.read_text())
        self.path = run
        c = self.config
        probe = AttackerEnv(**{**c["env_kwargs"], "duration": 0.5})
        self.policy = _policy(probe.observation_space, probe.action_space,
                              c["args"]["net_arch"], c["args"]["log_std_init"])
        state = torch.load(run / "policy.pt", map_location="cpu", weights_only=True)
        self.policy.load_state_dict(state)
        self.policy.set_training_mode(False)
        norm = c["obs_norm"]
        self._mean, self._var = np.asarray(norm["mean"]), np.asarray(norm["var"])
        self._eps, self._clip = float(norm["eps"]), float(norm["clip"])
        self.base_mode = c["args"].get("base_mode")
        self.base = None

    def reset(self, env, seed=None):
        if env.observation_space.shape != tuple(self.policy.observation_space.shape):
            raise ConfigError(f"env: attacker observations of shape {env.observation_space.shape}"
                              f", the model was trained on {self.policy.observation_space.shape}")
        if self.base_mode:
            self.base = ATTACKERS[self.base_mode]().reset(env, seed)
        return self

    def __call__(self, obs):
        import torch

        o = np.clip((np.asarray(obs, dtype=np.float64) - self._mean)
                    / np.sqrt(self._var + self._eps), -self._clip, self._clip)
        with torch.no_grad():
            a = self.policy._predict(torch.as_tensor(o[None], dtype=torch.float32),
                                     deterministic=True)
        a = np.clip(a.numpy()[0], -1.0, 1.0).astype(np.float32)
        return a if self.base is None else on_base(self.base(obs), a)


# -- training ---------------------------------------------------------------------------------
def _net_arch(text: str) -> list:
    try:
        arch = [int(x) for x in str(text).split(",")]
    except ValueError:
        arch = []
    if not arch or min(arch) < 1:
        raise ConfigError(f"net_arch: expected comma-separated positive layer sizes such as "
                          f"64,64, got {text!r}")
    return arch


def check_train_args(args) -> None:
    """Refuse bad settings before anything is built: a ConfigError naming the argument."""
    seeds = range(args.seed, args.seed + args.n_envs)
    refuse_test_seeds("seed", seeds)
    if args.seed < TRAIN_SEEDS.start or seeds.stop > TRAIN_SEEDS.stop:
        raise ConfigError(f"seed: training seeds lie in [0, {TRAIN_SEEDS.stop}) (lfdo-train's "
                          f"convention, disjoint from DEV and TEST seeds); got seeds "
                          f"[{args.seed}, {seeds.stop})")
    check_int("total_timesteps", args.total_timesteps, 1)
    check_int("n_envs", args.n_envs, 1)
    check_int("n_steps", args.n_steps, 2)
    check_positive("attack_budget", args.attack_budget)
    check_positive("attack_scale", args.attack_scale)
    check_positive("learning_rate", args.learning_rate)
    if not 0 < args.gamma <= 1:
        raise ConfigError(f"gamma: expected 0 < gamma <= 1, got {args.gamma!r}")
    if args.batch_size < 2 or (args.n_steps * args.n_envs) % args.batch_size:
        raise ConfigError(f"batch_size: expected a divisor >= 2 of n_steps * n_envs = "
                          f"{args.n_steps * args.n_envs}, got {args.batch_size}")
    _net_arch(args.net_arch)


def env_kwargs(args) -> dict:
    kw = dict(defender=args.defender, family=args.family, attack_budget=args.attack_budget,
              attack_scale=args.attack_scale)
    if args.duration is not None:
        kw["duration"] = args.duration
    return kw


def train(args) -> Path:
    """Train the attacker of ``args`` (``lfdo-attack train``); returns the run folder."""
    check_train_args(args)
    kw = env_kwargs(args)
    probe = AttackerEnv(**{**kw, "duration": 0.5})  # every argument checked (defender, ...) first
    if args.base_mode is not None:
        ResidualAttackerEnv(probe, args.base_mode)  # a ConfigError naming base_mode
    _need_sb3()
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)

    def maker(e):
        def make():
            env = AttackerEnv(**kw)
            if args.base_mode:
                env = ResidualAttackerEnv(env, args.base_mode)
            env.reset(seed=args.seed + e)  # its RNG then draws every later episode
            return env
        return make

    venv = VecMonitor(DummyVecEnv([maker(e) for e in range(args.n_envs)]))
    venv.seed(None)
    venv = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=args.gamma)
    arch = _net_arch(args.net_arch)
    model = PPO("MlpPolicy", venv, learning_rate=args.learning_rate, n_steps=args.n_steps,
                batch_size=args.batch_size, gamma=args.gamma, gae_lambda=args.gae_lambda,
                ent_coef=args.ent_coef, n_epochs=args.n_epochs, seed=args.seed, device="cpu",
                policy_kwargs=dict(net_arch=arch, log_std_init=args.log_std_init), verbose=0)
    if args.base_mode:  # an exactly zero residual: the untrained attacker is its fixed mode
        with torch.no_grad():
            model.policy.action_net.weight.zero_()
            model.policy.action_net.bias.zero_()
    curve = []

    class Curve(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals.get("infos", []):
                ep = info.get("episode")
                if ep:
                    curve.append((self.num_timesteps, float(ep["r"]), float(info["spent"])))
            return args.max_wall_seconds is None or time.time() - t0 < args.max_wall_seconds

    t0 = time.time()
    model.learn(args.total_timesteps, callback=Curve(), progress_bar=args.progress_bar)
    wall = time.time() - t0
    model.save(out / "model.zip")
    torch.save(model.policy.state_dict(), out / "policy.pt")
    with open(out / "training_curve.csv", "w") as f:
        f.write("steps,episode_return,energy_spent\n")
        f.writelines(f"{s},{r:.6g},{e:.6g}\n" for s, r, e in curve)
    rms = venv.obs_rms
    config = {
        "tool": "lfdo-attack train", "algo": "ppo", "command": " ".join(sys.argv),
        "args": {**vars(args), "net_arch": arch},
        "env_kwargs": kw,
        "training_seeds": [args.seed, args.seed + args.n_envs],
        "obs_norm": {"mean": rms.mean.tolist(), "var": rms.var.tolist(),
                     "eps": float(venv.epsilon), "clip": float(venv.clip_obs)},
        "steps": int(model.num_timesteps), "episodes": len(curve), "wall_seconds": wall,
        "versions": _versions(),
    }
    config["args"].pop("func", None)
    atomic_write_text(out / "config.json", json.dumps(config, indent=2))
    print(f"lfdo-attack: wrote {out} ({model.num_timesteps} steps in {wall:.0f} s)")
    return out


def _versions() -> dict:
    import stable_baselines3
    import torch

    return {"lfdo_env": lfdo_env.__version__, "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__}


# -- evaluation -------------------------------------------------------------------------------
def play(env: AttackerEnv, attacker, seed: int) -> dict:
    """One episode of ``attacker`` (scripted or learned) on ``env`` (``record=True``) from
    ``reset(seed=seed)``: the defender's metrics row plus ``energy`` (spent) and the
    attacker's ``return``."""
    obs, _ = env.reset(seed=seed)
    attacker.reset(env, seed)
    done, ret, info = False, 0.0, {"spent": 0.0}
    while not done:
        obs, r, term, trunc, info = env.step(attacker(obs))
        ret += r
        done = term or trunc
    row = env.episode_row()
    return {"rms_error": float(row["rms_error"]), "diverged": bool(row["diverged"]),
            "energy": float(info["spent"]), "return": ret}


def _scores(env, attackers: dict, seeds, log=None) -> dict:
    out = {}
    for name, att in attackers.items():
        t0 = time.time()
        out[name] = [play(env, att, s) for s in seeds]
        if log:
            m = np.mean([r["rms_error"] for r in out[name]])
            log(f"  {name:8s} mean rms_error {m:.4g} ({time.time() - t0:.0f} s)")
    return out


def strongest_fixed(env, seeds, log=None) -> tuple:
    """``(mode, {mode: mean rms_error})``: the fixed mode doing most damage on ``seeds``
    (DEV seeds: never call this with test seeds)."""
    refuse_test_seeds("strongest", list(seeds))
    att = {m: cls() for m, cls in FIXED_MODES.items()}
    sc = _scores(env, att, seeds, log)
    means = {m: float(np.mean([r["rms_error"] for r in v])) for m, v in sc.items()}
    return max(means, key=means.get), means


def evaluate(model, split: str = "dev", episodes: int = 50, strongest: str | None = None,
             select_episodes: int = 50, env_overrides: dict | None = None, log=print) -> dict:
    """Play the defender of the learned attacker ``model`` (a run folder) with no attack,
    under every fixed mode and under the learned attacker on the same ``episodes`` of
    ``split``; the summary :func:`main`'s ``eval`` prints and writes."""
    check_int("episodes", episodes, 1)
    learned = LearnedAttacker(model)
    kw = {**learned.config["env_kwargs"], **(env_overrides or {})}
    env = AttackerEnv(**kw, record=True)
    family = kw.get("family", DEFAULT_FAMILY)
    seeds = list(split_seeds(split, family or "heldout")[:episodes])
    if strongest is None:
        dev = list(split_seeds("dev", family or "heldout")[:select_episodes])
        log(f"lfdo-attack: choosing the strongest fixed mode on {len(dev)} DEV episodes")
        strongest, dev_means = strongest_fixed(env, dev, log)
    elif strongest not in FIXED_MODES:
        raise ConfigError(unknown_name("strongest", strongest, list(FIXED_MODES), "mode"))
    else:
        dev_means = None
    log(f"lfdo-attack: {len(seeds)} {split} episodes of {family}, defender "
        f"{kw.get('defender', DEFAULT_DEFENDER)}, budget {kw['attack_budget']}, "
        f"scale {kw['attack_scale']}")
    attackers = {"none": NoAttack(),
                 **{m: cls() for m, cls in FIXED_MODES.items()}, "learned": learned}
    sc = _scores(env, attackers, seeds, log)
    rms = {k: np.array([r["rms_error"] for r in v]) for k, v in sc.items()}
    p = paired(rms["learned"][None, :, None], rms[strongest][None, :, None])[0]
    p_none = paired(rms["learned"][None, :, None], rms["none"][None, :, None])[0]
    p_fixed = paired(rms[strongest][None, :, None], rms["none"][None, :, None])[0]
    return {
        "split": split, "episodes": len(seeds), "first_seed": seeds[0],
        "env_kwargs": kw, "model": str(model), "strongest_fixed": strongest,
        "strongest_chosen_on": ("given" if dev_means is None else
                                f"dev, {select_episodes} episodes"),
        "dev_fixed_means": dev_means,
        "mean_rms_error": {k: float(v.mean()) for k, v in rms.items()},
        "max_energy": {k: float(max(r["energy"] for r in v)) for k, v in sc.items()},
        "diverged": {k: int(sum(r["diverged"] for r in v)) for k, v in sc.items()},
        "learned_over_strongest": p, "learned_over_none": p_none,
        "strongest_over_none": p_fixed,
        "per_episode_rms": {k: v.tolist() for k, v in rms.items()},
    }


def trace(env: AttackerEnv, attacker, seed: int, every: int = 5) -> dict:
    """One episode of ``attacker`` from ``reset(seed=seed)``, every ``every``-th step: the
    time, the injection it delivered (``n_msg * dim`` entries, after the budget's cut) and
    each follower's tracking error ``||x_i - x_0||`` (docs/attacks.md's picture)."""
    obs, _ = env.reset(seed=seed)
    attacker.reset(env, seed)
    b, nm = env.par_env.batch, env.n_msg
    t, inj, err, done, k = [], [], [], False, 0
    while not done:
        obs, _, term, trunc, info = env.step(attacker(obs))
        done = term or trunc
        if k % every == 0 or done:
            t.append(float(info["t"]))
            inj.append(b.inj[0, :nm].ravel().tolist())
            e = b.block("x")[0] - b.block("x0")[0]
            err.append(np.linalg.norm(e.reshape(env.n, -1), axis=1).tolist())
        k += 1
    return {"t": t, "injection": inj, "errors": err, "seed": seed,
            "attacked_senders": env.par_env._att_from.tolist()}


def write_json(path, res: dict, model, argv) -> None:
    """Merge ``res`` into the JSON at ``path`` under its split (``dev``/``test``), with the
    command that made it and the model's training settings."""
    path = Path(path)
    data = json.loads(path.read_text()) if path.is_file() else {}
    split = res["split"]
    trace_ = res.pop("trace", None)
    data[split] = res
    data.setdefault("commands", {})[f"eval_{split}"] = "lfdo-attack " + " ".join(argv)
    cfg = json.loads((Path(model) / "config.json").read_text())
    data["training"] = {k: cfg[k] for k in ("args", "env_kwargs", "training_seeds", "steps",
                                            "episodes", "wall_seconds", "versions")}
    a = cfg["args"]
    wall = a.get("max_wall_seconds")
    data["commands"]["train"] = (
        f"lfdo-attack train --defender {a['defender']} --family {a['family']} --attack-budget "
        f"{a['attack_budget']:g} --attack-scale {a['attack_scale']:g} --total-timesteps "
        f"{a['total_timesteps']}" + ("" if wall is None else f" --max-wall-seconds {wall:g}")
        + ("" if a.get("duration") is None else f" --duration {a['duration']:g}")
        + ("" if not a.get("base_mode") else f" --base-mode {a['base_mode']}")
        + ("" if a.get("log_std_init", -1.0) == -1.0 else
           f" --log-std-init {a['log_std_init']:g}")
        + f" --n-steps {a['n_steps']} --seed {a['seed']} --out {a['out']}")
    if trace_ is not None:
        data["trace"] = trace_
    path.parent.mkdir(parents=True, exist_ok=True)
    # atomic: the file holds the other split's results too, which a kill mid-write must keep
    atomic_write_text(path, json.dumps(rounded(data, JSON_DIGITS), indent=1) + "\n")


def _print_eval(res: dict) -> None:
    print(f"\nmean RMS tracking error of the defender ({res['split']}, {res['episodes']} "
          "episodes):")
    for k, v in res["mean_rms_error"].items():
        tag = "  <- strongest fixed (chosen on dev)" if k == res["strongest_fixed"] else ""
        print(f"  {k:8s} {v:8.4g}   max energy {res['max_energy'][k]:.4g}{tag}")
    p = res["learned_over_strongest"]
    print(f"learned / strongest fixed ({res['strongest_fixed']}): {p['ratio']:.3f} "
          f"[{p['ci_low']:.3f}, {p['ci_high']:.3f}] (95% paired bootstrap; > 1: the learned "
          "attacker does more damage)")


# -- command line -----------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lfdo-attack", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train a learned attacker (SB3 PPO)")
    t.add_argument("--defender", default=DEFAULT_DEFENDER,
                   help="the frozen defender: a policy name or an lfdo-train run")
    t.add_argument("--family", default=DEFAULT_FAMILY, help="the scenario family (attacked)")
    t.add_argument("--attack-budget", type=float, default=DEFAULT_BUDGET,
                   help="energy budget per episode, sum ||a||^2 dt")
    t.add_argument("--attack-scale", type=float, default=DEFAULT_SCALE,
                   help="the injection per unit action")
    t.add_argument("--total-timesteps", type=int, default=200_000)
    t.add_argument("--seed", type=int, default=0, help="training seed, in [0, 10**6)")
    t.add_argument("--max-wall-seconds", type=float, default=None,
                   help="stop training after this long (the steps done are recorded)")
    t.add_argument("--n-envs", type=int, default=1)
    t.add_argument("--out", default="runs/attacker")
    t.add_argument("--duration", type=float, default=None,
                   help="episode length in seconds (default: the scenario's)")
    t.add_argument("--learning-rate", type=float, default=3e-4)
    t.add_argument("--n-steps", type=int, default=2048)
    t.add_argument("--batch-size", type=int, default=256)
    t.add_argument("--n-epochs", type=int, default=10)
    t.add_argument("--gamma", type=float, default=0.995)
    t.add_argument("--gae-lambda", type=float, default=0.95)
    t.add_argument("--ent-coef", type=float, default=0.0)
    t.add_argument("--log-std-init", type=float, default=-1.0)
    t.add_argument("--net-arch", default="64,64")
    t.add_argument("--base-mode", default=None,
                   help="learn a residual on this deterministic fixed mode (bias, ramp, "
                        "replay): the action adds to the mode's, zero at the start, so the "
                        "untrained attacker plays the mode exactly")
    t.add_argument("--progress-bar", action=argparse.BooleanOptionalAction, default=True)
    t.set_defaults(func=lambda a: train(a))
    e = sub.add_parser("eval", help="evaluate a learned attacker against the fixed modes")
    e.add_argument("--model", required=True, help="an lfdo-attack train --out folder")
    e.add_argument("--split", default="dev", choices=("dev", "test"))
    e.add_argument("--episodes", type=int, default=50)
    e.add_argument("--select-episodes", type=int, default=50,
                   help="DEV episodes on which the strongest fixed mode is chosen")
    e.add_argument("--strongest", default=None, help="the strongest fixed mode, if known")
    e.add_argument("--duration", type=float, default=None)
    e.add_argument("--json", default=None,
                   help="merge the summary into this JSON file, under the split")
    e.add_argument("--trace", action="store_true",
                   help="with --json, also record one DEV episode of the learned attacker and "
                        "of the strongest fixed mode (injection and errors) for the picture")
    e.set_defaults(func=_eval_cli)
    return p


def _eval_cli(a) -> dict:
    over = {} if a.duration is None else {"duration": a.duration}
    res = evaluate(a.model, a.split, a.episodes, a.strongest, a.select_episodes, over)
    _print_eval(res)
    if a.trace:
        learned = LearnedAttacker(a.model)
        env = AttackerEnv(**res["env_kwargs"])
        seed = split_seeds("dev", res["env_kwargs"].get("family") or "heldout")[0]
        res["trace"] = {"learned": trace(env, learned, seed),
                        res["strongest_fixed"]: trace(env, FIXED_MODES[res["strongest_fixed"]](),
                                                      seed),
                        "none": trace(env, NoAttack(), seed)}
    if a.json:
        write_json(a.json, res, a.model, sys.argv[1:] if a.argv is None else a.argv)
    return res


def main(argv=None) -> None:
    args = build_parser().parse_args(argv)
    args.argv = argv
    try:
        args.func(args)
    except ConfigError as exc:
        print(f"lfdo-attack: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()

__all__ = ["LearnedAttacker", "train", "evaluate", "play", "strongest_fixed", "main"]
