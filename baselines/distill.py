"""Distil several trained residuals into one network (policy distillation with DAgger).

Each training family gets a teacher: policies that are good where they were trained, by
default the mean action of every shipped seed of the train-only ``residual-ppo`` on the
clean families and of ``residual-ppo-robust`` on the noisy ones. The student, one
shared MLP started from ``--init-from``, acts in every family; each teacher labels the
observations of its own family with its deterministic action, and the student regresses
on all labels gathered so far (DAgger: Ross, Gordon & Bagnell 2011). Round 0 rolls the
teachers themselves out. The student keeps the interface of ``--init-from``: its env
options, its observation statistics (frozen) and, with them, the obs-specs entries that
tell a noisy episode from a clean one. A teacher that does not observe those entries sees
the observation without them.

    lfdo-distill --order 2 --seed 0 --out runs/residual-ppo-distilled-order2-seed0

Why: one policy trained by RL on a mixture of clean and noisy families pays on the clean
episodes for what the noisy ones need (shared observation statistics, shared
exploration noise, a shared reward scale; README, "The shipped residuals"). Supervised
regression on teachers' actions has none of those couplings.

Writes ``OUT/model.zip`` (SB3, no pickles), ``OUT/config.json`` (the init model's config,
its ``args`` those of the init's training; this run's ``command``, and its arguments and
per-family fit under ``"distill"``) and ``OUT/distill_curve.csv``, all three together
after every round (written aside, then moved into place with Ctrl-C held back): a killed
or interrupted run, or one whose disk fills, keeps its last whole round. ``--out`` is
held by one run at a time (``OUT/.lfdo.lock``, :mod:`~lfdo_env.baselines.rundir`).
Rollouts use training seeds only (below ``VALIDATION_SEEDS``), never the held-out seeds
that ``lfdo-eval`` scores on.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shlex
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lfdo_env.baselines.helpformat import HelpFormatter
from lfdo_env.baselines.rundir import (
    check_writable,
    claimed,
    entries,
    os_error_line,
    require_extra,
)
from lfdo_env.checkpoints import SHIPPED, atomic_write_text, load_policy, save_sb3, shipped_models
from lfdo_env.envs.families import VALIDATION_SEEDS, get_family
from lfdo_env.envs.families import refuse_test_seeds as refuse
from lfdo_env.envs.features import obs_dim
from lfdo_env.errors import ConfigError

DEFAULT_TEACHERS = {"train": "residual-ppo@all", "delayed": "residual-ppo@all",
                    "switching": "residual-ppo@all", "directed": "residual-ppo@all",
                    "uncertain-gain": "residual-ppo@all", "noisy": "residual-ppo-robust@all",
                    "compound": "residual-ppo-robust@all",
                    "attack-links": "residual-ppo-robust@all",
                    "attack-ramp": "residual-ppo-robust@all",
                    "byzantine": "residual-ppo-robust@all", "nonlinear": "residual-ppo-robust@all"}
"""Family -> teacher: the mean action of every shipped seed of the robust residual where
there is measurement noise (the axis the robust residual of draw version 1 beat the
train-only residual on) and on the attack and nonlinear families (only the robust residual
trains on them), of the train-only residual everywhere else. The distilled student is a
recipe of this tool, no longer a shipped policy: the one shipped before was distilled on
draw version 1's families and is retired."""

MAX_SEED = 2**32 - 1
"""Seeds are NumPy's (``np.random.seed``): 0 .. 2**32 - 1."""

_MATCH = ("control", "order", "dim", "residual_scale", "u_max", "obs_integral")
"""Env options the teachers and the student must share (they define what an action is)."""


def build_parser() -> argparse.ArgumentParser:
    """lfdo-distill's arguments; every help text states the true default."""
    p = argparse.ArgumentParser(prog="lfdo-distill", description=__doc__.split("\n\n")[0],
                                formatter_class=HelpFormatter)
    p.add_argument("--order", type=int, default=2, help="1 or 2 (default: 2)")
    p.add_argument("--seed", type=int, default=0,
                   help="seeds torch and the rollouts; a shipped teacher or init is taken "
                        "at this training seed (default: 0)")
    p.add_argument("--teachers", nargs="+", metavar="FAMILY=POLICY",
                   default=[f"{f}={t}" for f, t in DEFAULT_TEACHERS.items()],
                   help="the training families and each one's teacher: comma-separated "
                        "policies whose clipped actions are averaged, each an lfdo-train "
                        "run or a shipped name (at --seed; NAME@S: training seed S; "
                        "NAME@all: every shipped seed) (default: "
                        + " ".join(f"{f}={t}" for f, t in DEFAULT_TEACHERS.items()) + ")")
    p.add_argument("--init-from", default="residual-ppo-robust",
                   help="the student's starting weights, env options and observation "
                        "statistics (default: residual-ppo-robust)")
    p.add_argument("--rounds", type=int, default=5,
                   help="DAgger rounds; round 0 rolls the teachers out (default: 5)")
    p.add_argument("--num-envs", type=int, default=16,
                   help="environments per family and round, N followers each (default: 16)")
    p.add_argument("--duration", type=float, default=None,
                   help="episode length of the rollouts in seconds (default: the init "
                        "model's training episodes)")
    p.add_argument("--epochs", type=int, default=6,
                   help="passes over the aggregated data after each round (default: 6)")
    p.add_argument("--final-epochs", type=int, default=15,
                   help="passes after the last round (default: 15)")
    p.add_argument("--learning-rate", type=float, default=3e-4, help="Adam step (default: 0.0003)")
    p.add_argument("--batch-size", type=int, default=4096, help="minibatch (default: 4096)")
    p.add_argument("--out", default="runs/residual-ppo-distilled",
                   help="output directory (default: runs/residual-ppo-distilled)")
    p.add_argument("--overwrite", action="store_true",
                   help="allow a non-empty --out (its files are replaced)")
    p.add_argument("--progress-bar", action=argparse.BooleanOptionalAction, default=True,
                   help="show a progress bar (default: --progress-bar)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default: 1)")
    return p


def parse_args(argv=None) -> argparse.Namespace:
    return build_parser().parse_args(argv)


def _positive_int(name: str, value, low: int = 1) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(f"{name}: expected an integer >= {low}, got {value!r}")


def parse_teachers(items) -> dict:
    """``["family=policy", ...]`` -> ``{family: policy}``; ConfigError naming ``teachers``."""
    out = {}
    for item in items:
        fam, sep, pol = str(item).partition("=")
        if not sep or not fam or not pol:
            raise ConfigError(f"teachers: expected FAMILY=POLICY, got {item!r}")
        if fam in out:
            raise ConfigError(f"teachers: family {fam!r} is given twice")
        try:
            get_family(fam)
        except ConfigError as exc:
            raise ConfigError(f"teachers: {exc}") from None
        out[fam] = pol
    if not out:
        raise ConfigError("teachers: expected at least one FAMILY=POLICY")
    return out


class Teacher:
    """The mean of several policies' deterministic actions, each clipped to [-1, 1] as the
    env applies it (one member: that policy's action). A member that does not observe the
    obs-specs entries gets the observation without them."""

    def __init__(self, members: list, spec: str):
        self.members, self.spec = members, spec
        self.obs_specs = any(m.env_options.get("obs_specs") for m in members)

    def act(self, obs, base_dim: int) -> np.ndarray:
        acts = [np.clip(m.act(obs if m.env_options.get("obs_specs") else obs[:, :base_dim]),
                        -1.0, 1.0) for m in self.members]
        return np.mean(acts, axis=0, dtype=np.float64).astype(np.float32)

    @property
    def files(self) -> list:
        return [m.path.name for m in self.members]


def _load(name: str, what: str, order: int, seed: int):
    try:
        return load_policy(name, order, seed if name in SHIPPED else None)
    except ConfigError as exc:
        raise ConfigError(f"{what}: {exc}") from None


def load_teacher(spec: str, order: int, seed: int) -> list:
    """The members of a teacher ``spec``: comma-separated policies, each a run (directory
    or zip) or a shipped name at this ``seed``, ``name@S`` (training seed S) or
    ``name@all`` (every shipped seed)."""
    members = []
    for part in str(spec).split(","):
        name, at, which = part.strip().partition("@")
        if at and name not in SHIPPED:
            raise ConfigError(f"teachers: {part!r}: '@' selects training seeds of a shipped "
                              f"name {sorted(SHIPPED)}")
        if not at:
            members.append(_load(name, "teachers", order, seed))
        elif which == "all":
            seeds = list(shipped_models(name, order))
            if not seeds:
                raise ConfigError(f"teachers: no shipped {name!r} model for order {order}")
            members += [_load(name, "teachers", order, s) for s in seeds]
        elif which.isascii() and which.isdigit():  # not '²': str.isdigit takes it, int not
            members.append(_load(name, "teachers", order, int(which)))
        else:
            raise ConfigError(f"teachers: {part!r}: expected {name}@all or {name}@<seed>")
    return members


def check(args) -> tuple:
    """(student LearnedPolicy, {family: Teacher}) after checking every argument;
    ConfigError naming the argument otherwise."""
    if args.order not in (1, 2):
        raise ConfigError(f"order: expected 1 or 2, got {args.order!r}")
    for name in ("rounds", "num_envs", "epochs", "batch_size"):
        _positive_int(name, getattr(args, name))
    _positive_int("final_epochs", args.final_epochs, 0)
    _positive_int("seed", args.seed, 0)
    if args.seed > MAX_SEED:
        raise ConfigError(f"seed: expected an integer in [0, {MAX_SEED}] (NumPy's seeds), "
                          f"got {args.seed!r}")
    _positive_int("threads", args.threads, 0)
    if args.threads > 4096:
        raise ConfigError(f"threads: expected an integer in [0, 4096], got {args.threads!r}")
    if not (args.learning_rate > 0 and np.isfinite(args.learning_rate)):
        raise ConfigError(f"learning_rate: expected a positive number, got {args.learning_rate!r}")
    if args.duration is not None and not (args.duration > 0 and np.isfinite(args.duration)):
        raise ConfigError(f"duration: expected a positive number of seconds, got "
                          f"{args.duration!r}")
    teachers = parse_teachers(args.teachers)
    refuse_test_seeds(args, teachers)
    student = _load(args.init_from, "init_from", args.order, args.seed)
    if student.config["algo"] != "ppo":
        raise ConfigError("init_from: the student must be a ppo model (its Gaussian mean is "
                          f"what is regressed), got {student.config['algo']!r}")
    loaded = {}
    for fam, spec in teachers.items():
        if spec not in loaded:
            loaded[spec] = Teacher(load_teacher(spec, args.order, args.seed), spec)
        for t in loaded[spec].members:
            name = t.path.name
            for key in _MATCH:
                mine, theirs = student.env_options.get(key), t.env_options.get(key)
                if key == "order":
                    mine, theirs = student.order, t.order
                if key == "dim":
                    mine, theirs = student.dim, t.dim
                if mine != theirs:
                    raise ConfigError(f"teachers: {name!r} ({fam}) has {key}={theirs!r}, the "
                                      f"student (init_from {args.init_from!r}) {key}={mine!r}")
            if t.env_options.get("obs_specs") and not student.env_options.get("obs_specs"):
                raise ConfigError(f"teachers: {name!r} ({fam}) observes the obs-specs entries "
                                  f"and the student (init_from {args.init_from!r}) does not")
    return student, {fam: loaded[spec] for fam, spec in teachers.items()}


def _loss(mean, label):
    """Mean squared error between the student's Gaussian mean and the teacher's action as
    the env applies it (in [-1, 1]): where the teacher's action is saturated, a student
    mean beyond it on the same side applies the same action and costs nothing."""
    import torch

    sat = label.abs() >= 1.0
    pred = torch.where(sat, mean.clamp(-1.0, 1.0), mean)
    return ((pred - label) ** 2).mean()


def refuse_test_seeds(args, teachers: dict) -> None:
    """Distillation never draws from the sealed test split: ConfigError naming ``seed`` if
    torch's seed or any rollout slot seed of any round (:func:`_seed_base`, every family's
    batch) lies in ``lfdo_env.envs.families.TEST_SEEDS``."""
    slots = args.num_envs * max(_n(f) for f in teachers) if teachers else args.num_envs
    refuse("seed", range(args.seed, args.seed + slots * (1 + args.rounds * max(1, len(teachers)))))


def _seed_base(seed: int, rnd: int, j: int, n_fam: int, slots: int) -> int:
    """First slot seed of family ``j``'s batch in round ``rnd`` (training range only)."""
    base = seed + slots * (1 + rnd * n_fam + j)
    if base + slots > VALIDATION_SEEDS.start:
        raise ConfigError(f"rounds: {rnd + 1} rounds of {n_fam} families x {slots} slots run "
                          "past the training seeds; use fewer rounds or environments")
    return base


def distill(argv=None) -> Path:
    """Run the distillation with command-line style ``argv``; returns the model path."""
    args = parse_args(argv)
    args.command = "lfdo-distill " + shlex.join(str(a) for a in (
        sys.argv[1:] if argv is None else argv))
    if not str(args.out).strip():
        raise ConfigError("out: --out is empty; expected an output directory")
    out = Path(args.out)
    had_files = out.is_dir() and bool(entries(out))
    with claimed(out, "lfdo-distill"):  # one writer per directory, before the teachers load
        if had_files and not args.overwrite:
            raise ConfigError(f"out: {str(out)!r} is not empty; pass --overwrite to replace it")
        check_writable(out)
        require_extra("lfdo-distill", "sb3", ("stable_baselines3", "torch"))  # loads models
        student, teachers = check(args)
        return _distill(args, out, student, teachers)


def _distill(args, out: Path, student, teachers) -> Path:
    """:func:`distill` once ``out`` is this process's."""
    import torch

    from lfdo_env.envs.vec_env import make_vec_env  # needs stable-baselines3 (sb3 extra)

    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    if args.threads:
        torch.set_num_threads(args.threads)
    out.mkdir(parents=True, exist_ok=True)

    for junk in out.glob(".round-*.tmp"):  # the unfinished round of a killed run
        shutil.rmtree(junk, ignore_errors=True)
    model, policy = student.model, student.model.policy
    # the observation without the obs-specs entries (the error integral, if any, stays)
    base_dim = obs_dim(student.order, student.dim,
                       obs_integral=bool(student.env_options.get("obs_integral")))
    kw = {k: v for k, v in student.config["env_kwargs"].items() if k != "family"}
    if args.duration is not None:
        kw["duration"] = float(args.duration)
    fams = list(teachers)
    vecs = {f: make_vec_env(num_envs=args.num_envs, seed=0, **{**kw, "family": f})
            for f in fams}
    params = list(policy.mlp_extractor.policy_net.parameters()) \
        + list(policy.action_net.parameters())
    opt = torch.optim.Adam(params, lr=args.learning_rate)

    def student_mean(x_norm, grad: bool = False):
        with torch.set_grad_enabled(grad):
            return policy.get_distribution(torch.as_tensor(x_norm)).distribution.mean

    def label(teacher, obs):
        return teacher.act(obs, base_dim)

    steps = {f: int(vecs[f].core.n_steps.max()) for f in fams}
    _seed_base(args.seed, args.rounds - 1, len(fams) - 1, len(fams),
               max(v.num_envs for v in vecs.values()))  # all rounds fit the training seeds
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm comes with stable-baselines3's extras
        tqdm = None
    bar = tqdm(total=args.rounds * sum(steps.values()), desc="distill rollouts",
               unit="step") if args.progress_bar and tqdm is not None else None
    xs, ys, curve = [], [], []
    t0 = time.perf_counter()
    for rnd in range(args.rounds):
        fit = {}
        for j, fam in enumerate(fams):
            vec = vecs[fam]
            vec.seed(_seed_base(args.seed, rnd, j, len(fams), vec.num_envs))
            fx, fy = _rollout(vec, steps[fam], lambda obs, fam=fam: label(teachers[fam], obs),
                              student,
                              None if rnd == 0 else student_mean, bar)
            # the student's error on data it has not trained on yet: its own fresh rollout
            pred = np.clip(student_mean(fx).numpy(), -1.0, 1.0)  # the action the env applies
            fit[fam] = (float(np.mean((pred - fy) ** 2)), float(np.var(fy)))
            xs.append(fx)
            ys.append(fy)
        X, Y = torch.as_tensor(np.concatenate(xs)), torch.as_tensor(np.concatenate(ys))
        epochs = args.epochs if rnd < args.rounds - 1 else args.epochs + args.final_epochs
        _fit(policy, opt, X, Y, epochs, args.batch_size, student_mean)
        train_mse = float(((np.clip(student_mean(X).numpy(), -1, 1) - Y.numpy()) ** 2).mean())
        for fam, (mse, var) in fit.items():
            curve.append((rnd, fam, len(X), mse, var, train_mse, time.perf_counter() - t0))
        _save(out, model, student, args, teachers, curve, fams)
        if bar is not None:
            bar.set_postfix(round=rnd, mse=f"{train_mse:.2e}")
    if bar is not None:
        bar.close()
    for v in vecs.values():
        v.close()
    print(f"saved {out / 'model.zip'} and {out / 'config.json'} ({args.rounds} rounds, "
          f"{len(X)} labelled observations, training MSE {train_mse:.3g}, "
          f"{time.perf_counter() - t0:.0f} s)")
    return out / "model.zip"


def _rollout(vec, n_steps: int, label, student, student_mean, bar) -> tuple:
    """One family's labelled rollout: ``(x, y)``, the student's normalised observations
    and the teacher's actions on them, over ``n_steps`` steps of ``vec``. The env is
    driven by the teacher's actions (``student_mean`` None: round 0) or the student's
    (DAgger)."""
    obs = vec.reset()
    fx, fy = [], []
    for _ in range(n_steps):
        y = label(obs)
        x = student.normalize(obs)
        fx.append(x)
        fy.append(y)
        act = y if student_mean is None else student_mean(x).numpy()
        obs = vec.step(np.clip(act, -1.0, 1.0))[0]
        if bar is not None:
            bar.update(1)
    return np.concatenate(fx), np.concatenate(fy)


def _fit(policy, opt, X, Y, epochs: int, batch_size: int, student_mean) -> None:
    """``epochs`` passes of minibatch regression of the student's mean on the labels."""
    import torch

    policy.set_training_mode(True)
    for _ in range(epochs):
        perm = torch.randperm(len(X))
        for k in range(0, len(perm), batch_size):
            idx = perm[k:k + batch_size]
            loss = _loss(student_mean(X[idx], grad=True), Y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    policy.set_training_mode(False)


def _save(out, model, student, args, teachers, curve, fams):
    """The run's files after a round: model, config and curve of the same round, or (a
    full disk, Ctrl-C) the previous round's, untouched. All three are written to a
    temporary folder in ``out`` first (where a full disk fails); they are then moved into
    place with SIGINT and SIGTERM held back, so that Ctrl-C cannot leave the curve a round
    ahead of the model."""
    tmp = Path(tempfile.mkdtemp(dir=out, prefix=".round-", suffix=".tmp"))
    try:
        _write_round(tmp, model, student, args, teachers, curve, fams, atomic_write_text,
                     save_sb3)
        held = {signal.SIGINT, signal.SIGTERM}
        old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
        try:
            for name in ("model.zip", "config.json", "distill_curve.csv"):
                os.replace(tmp / name, out / name)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _write_round(out, model, student, args, teachers, curve, fams, atomic_write_text,
                 save_sb3):
    """The round's model.zip, config.json and distill_curve.csv in ``out``."""

    last = {fam: {"fresh_mse": mse, "label_var": var}
            for rnd, fam, _, mse, var, _, _ in curve if rnd == curve[-1][0]}
    config = dict(student.config)
    config["env_kwargs"] = {**config["env_kwargs"], "family": "+".join(fams)} \
        if len({_n(f) for f in fams}) == 1 else dict(config["env_kwargs"])
    config["init_command"] = config.pop("command", None)  # how the init was trained
    config["command"] = args.command
    config["distill"] = {
        "teachers": {fam: t.files for fam, t in teachers.items()},
        "teacher_specs": {fam: t.spec for fam, t in teachers.items()},
        "init_from": args.init_from, "seed": args.seed, "rounds": curve[-1][0] + 1,
        "num_envs": args.num_envs, "duration": args.duration, "epochs": args.epochs,
        "final_epochs": args.final_epochs,
        "learning_rate": args.learning_rate, "batch_size": args.batch_size,
        "labelled_observations": curve[-1][2], "train_mse": curve[-1][5],
        "last_round": last, "wall_seconds": curve[-1][6]}
    lines = ["round,family,observations,fresh_mse,label_var,train_mse,seconds"]
    lines += [f"{r},{f},{n},{m:.6g},{v:.6g},{t:.6g},{s:.1f}" for r, f, n, m, v, t, s in curve]
    save_sb3(model, out / "model.zip")
    atomic_write_text(out / "config.json", json.dumps(config, indent=2))
    atomic_write_text(out / "distill_curve.csv", "\n".join(lines) + "\n")


def _n(fam: str) -> int:
    return get_family(fam).n_followers


def main(argv=None) -> None:
    try:
        distill(argv)
    except ConfigError as exc:
        print(f"lfdo-distill: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    except OSError as exc:  # a disk that fills during the run: the last whole round stays
        print(f"lfdo-distill: error: {os_error_line(exc)}", file=sys.stderr)
        raise SystemExit(1) from None
    except KeyboardInterrupt:
        print("lfdo-distill: interrupted; OUT holds the last whole round (if any)",
              file=sys.stderr)
        raise SystemExit(130) from None


if __name__ == "__main__":
    main()
