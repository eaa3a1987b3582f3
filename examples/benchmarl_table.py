"""BenchMARL's MAPPO, IPPO and MASAC on three families against the classical controllers.

    pip install -c constraints.txt -e ".[benchmarl]"
    python examples/benchmarl_table.py run     # 27 runs, resumable: docs/data/benchmarl/table.json
    python examples/benchmarl_table.py render  # the table in docs/integrations.md
    python examples/benchmarl_table.py render --check  # exit 1 if the page is stale

``run`` trains every ``--algorithms`` x ``--seeds`` x ``--families`` combination with
BenchMARL (CPU only, CSV logger, no network; BenchMARL's default hyper-parameters, only
the frame budget ``--frames`` set) on the task :class:`lfdo_env.integrations.benchmarl.LfdoTask`
of the training family, then evaluates the trained policy deterministically (BenchMARL's
``evaluation_deterministic_actions``: the mode of its action distribution) on the
evaluation family of that training family (:data:`FAMILIES`: ``train`` is evaluated on
``heldout``, a robustness family on itself), on the first ``--episodes`` development
seeds of that family (``split_seeds("dev", family)``, the seeds ``lfdo-eval --split dev``
plays; never a training seed, never the sealed ``TEST_SEEDS``).

The comparison is paired and fair: the BenchMARL tasks are *residual* on the paper's
controller (``control="residual"``, the default controller ``reference``), so a learned
policy adds its action to the paper's controller. On the same episodes (same seeds, the
same draw), ``reference`` is that env with zero actions (the paper's controller alone)
and ``lqr-tuned`` (the strongest classical controller of the policy registry, fixed on
dev seeds) is the env with ``controller="lqr-tuned"`` and zero actions. Every policy is
rolled in lfdo_env's own batched env (:class:`lfdo_env.envs.batched.BatchedEnv`, what the
TorchRL env BenchMARL trains in steps), and the metric is the benchmark's: ``rms_error``
of ``lfdo-eval`` (``lfdo_env/metrics.py``), the root mean square over
followers and recorded steps (``t = 0`` included, up to a divergence) of ``||x_i - x_0||``,
averaged over the episodes; with it the episode reward (summed over the episode, mean over
followers, as BenchMARL's ``episode_reward_mean``).

The tasks are v1's (the ``log-tracking`` reward) with the tasks' residual scale, lfdo-train's
rule on the training family (:meth:`lfdo_env.integrations.benchmarl.LfdoClass.residual_scale`);
``--reward`` and ``--residual-scale`` set either (``--reward input --residual-scale 20``:
the v0 tasks of ``docs/data/benchmarl/table_v0.json``). The learned policy is rolled with
the scale it was trained with, and each cell gives its paired ratio to both classical
controllers (:func:`paired_to_baselines`).

Resumable: each run writes ``<out>/runs/<algorithm>-<family>-s<seed>/result.json`` when
it is done and is skipped when that file exists (an unfinished run's folder is redone);
the classical baselines of each evaluation family are stored once in
``<out>/baselines/<family>.json``. The table JSON (``--json``, default
``docs/data/benchmarl/table.json``) is rewritten after every run from everything done so
far. Each run prints one progress line with the time left, estimated from the runs done.

Cost: the defaults (:data:`FRAMES` frames per run, :data:`EPISODES` episodes, one torch
thread) are sized so that the 27 runs take about 30 to 40 minutes on a 2-core machine:
on the development machine (2 cores, other jobs running) one 6000-frame iteration took
14 to 22 s (MAPPO, IPPO, MASAC: :data:`SECONDS_PER_KFRAME`), one whole MASAC run at the
defaults 85 s, evaluation included, so the table is estimated at about 39 minutes;
``run`` prints its estimate before it starts and one from the runs done after each run.
BenchMARL's default hyper-parameters make 675 (PPO) or 1000 (SAC) gradient steps per
iteration: training, not the environment, takes about 90% of the time.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from lfdo_env.checkpoints.zipio import atomic_write_text

ROOT = Path(__file__).resolve().parent.parent
TABLE = ROOT / "docs" / "data" / "benchmarl" / "table.json"
PAGE = ROOT / "docs" / "integrations.md"
BEGIN, END = "<!-- benchmarl:table -->", "<!-- /benchmarl:table -->"
TABLE_V0 = ROOT / "docs" / "data" / "benchmarl" / "table_v0.json"
"""The table made with the ``leader_follower_v0`` tasks (schema 1), kept as it was."""
BEGIN_V0, END_V0 = "<!-- benchmarl:table-v0 -->", "<!-- /benchmarl:table-v0 -->"
OUT = ROOT / "runs" / "benchmarl-table-v1"

ALGORITHMS = ("mappo", "ippo", "masac")
"""The table's default algorithms."""
CONTINUOUS = ALGORITHMS + ("isac", "maddpg", "iddpg")
"""Every BenchMARL algorithm with continuous actions (``--algorithms`` may name any; the
pilot script too): IQL, VDN and QMIX act discretely, and the task's actions are not."""
SEEDS = (0, 1, 2)
FAMILIES = {"train": "heldout", "attack-links": "attack-links", "switching": "switching"}
"""The table's training families -> their evaluation families. ``train`` -> ``heldout`` is
the benchmark's held-out protocol (same distribution, disjoint seeds); ``attack-links``
(false-data injection on the links) and ``switching`` (the graph switched adversarially)
are two robustness families of different kinds, each evaluated on its own development
seeds. ``noisy`` and ``delayed``, the other kinds, are not defaults: ``lqr-tuned``
diverges on their development episodes, so the comparison with the strongest classical
controller would be empty there (``--families train,noisy`` runs them anyway; every
family of :data:`OTHER_FAMILIES` may be named)."""
OTHER_FAMILIES = ("noisy", "delayed", "uncertain-gain", "attack-ramp", "byzantine",
                  "nonlinear", "directed", "compound", "ood-fast")
"""Families ``--families`` may name besides the defaults (each evaluated on itself)."""
EVAL_FAMILY = {**FAMILIES, **{f: f for f in OTHER_FAMILIES}}
BASELINES = ("reference", "lqr-tuned")
"""The classical controllers every learned policy is compared with, on the same episodes:
the paper's controller and the strongest classical controller of the registry."""
SPLIT = "dev"

FRAMES = 24_000
"""Frames per run: 4 of BenchMARL's default 6000-frame iterations (:func:`estimate`)."""
EPISODES = 20
TORCH_THREADS = 1
"""torch's intra-op threads during training: on the 2-core development machine, with
other jobs running, two threads made one MAPPO iteration about 8x slower than one."""
SECONDS_PER_KFRAME = {"mappo": 2.9, "ippo": 3.7, "masac": 3.2}
"""CPU seconds per 1000 training frames with BenchMARL's defaults on the lfdo tasks and
one torch thread, measured on the 2-core development machine under load (one 6000-frame
iteration per algorithm): the estimate ``run`` prints before its first run; afterwards it
extrapolates from the runs done."""
SETUP_SECONDS = 8.0
"""Per run, outside training: building the experiment and the evaluation."""

SMOKE = {"num_envs": 2, "frames_per_batch": 200, "minibatch_size": 100, "minibatch_iters": 1,
         "optimizer_steps": 4, "train_batch_size": 64, "num_cells": [32, 32]}
"""``--smoke``: tiny iterations and networks, to check that everything fits together."""


def _family_key(family: str) -> str:
    return family.replace("-", "_")


def run_name(algorithm: str, family: str, seed: int) -> str:
    return f"{algorithm}-{family}-s{seed}"


def eval_seeds(family: str, episodes: int) -> list:
    """The reset seeds of the first ``episodes`` development episodes of ``family``
    (lfdo-eval's ``episode_seed(family, k, "dev")``); refuses the sealed test split."""
    from lfdo_env.envs.families import refuse_test_seeds, split_seeds

    seeds = [int(s) for s in split_seeds(SPLIT, family)[:episodes]]
    refuse_test_seeds("episodes", seeds)
    return seeds


# -- training ------------------------------------------------------------------------------
def build_experiment(algorithm: str, family: str, seed: int, frames: int, folder: Path,
                     smoke: bool = False, num_envs: int | None = None,
                     options: dict | None = None, obs_norm: bool = False):
    """The BenchMARL Experiment of one run (nothing run yet): BenchMARL's default
    algorithm, model and experiment configs, on CPU, CSV logger, its own evaluation off
    (this script evaluates), ``frames`` frames; ``options``: the task's env options
    (none for the table; examples/benchmarl_pilot.py passes its residual scale);
    ``obs_norm``: the task's observation standardisation (``TaskConfig.obs_norm``)."""
    from benchmarl import algorithms as alg
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    from lfdo_env.integrations.benchmarl import LfdoTask

    config = {"options": dict(options)} if options else {}
    if obs_norm:
        config["obs_norm"] = True
    task = LfdoTask[_family_key(family).upper()].get_task(config)
    if task.config["control"] != "residual" or task.config["options"] != (options or {}):
        raise RuntimeError("the table assumes residual tasks on the paper's controller")
    if algorithm not in CONTINUOUS:
        raise ValueError(f"algorithm: {algorithm!r} is not one of {CONTINUOUS}")
    algo = getattr(alg, algorithm.capitalize() + "Config")  # e.g. maddpg -> MaddpgConfig
    model, critic = MlpConfig.get_from_yaml(), MlpConfig.get_from_yaml()
    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.loggers = ["csv"]  # wandb would need a network
    cfg.render = False
    cfg.evaluation = False  # evaluated below, on the evaluation family's dev seeds
    cfg.create_json = False
    cfg.checkpoint_interval = 0
    cfg.checkpoint_at_end = False
    cfg.save_folder = str(folder)
    cfg.max_n_frames, cfg.max_n_iters = int(frames), None
    if smoke:
        s = SMOKE
        cfg.on_policy_n_envs_per_worker = cfg.off_policy_n_envs_per_worker = s["num_envs"]
        per = min(s["frames_per_batch"], int(frames))
        cfg.on_policy_collected_frames_per_batch = cfg.off_policy_collected_frames_per_batch = per
        cfg.on_policy_minibatch_size = min(s["minibatch_size"], per)
        cfg.on_policy_n_minibatch_iters = s["minibatch_iters"]
        cfg.off_policy_n_optimizer_steps = s["optimizer_steps"]
        cfg.off_policy_train_batch_size = s["train_batch_size"]
        cfg.off_policy_memory_size = 10_000
        model.num_cells = critic.num_cells = list(s["num_cells"])
    if num_envs:
        cfg.on_policy_n_envs_per_worker = cfg.off_policy_n_envs_per_worker = int(num_envs)
    return Experiment(task=task, algorithm_config=algo.get_from_yaml(), model_config=model,
                      critic_model_config=critic, seed=int(seed), config=cfg)


def task_options(family: str, options: dict) -> tuple:
    """``(residual_scale, reward)`` of the BenchMARL task of ``family`` with ``options``:
    what its envs are built with (the task's defaults where ``options`` is silent)."""
    from lfdo_env.envs.options import DEFAULTS
    from lfdo_env.integrations.benchmarl import LfdoTask

    task = LfdoTask[_family_key(family).upper()].get_task(
        {"options": dict(options)} if options else {})
    return task.residual_scale(), options.get("reward", DEFAULTS.reward)


class ActorPolicy:
    """A trained BenchMARL policy as a NumPy function: observations ``(M * N, obs_dim)``
    (M environments of N followers, float32) -> actions ``(M * N, dim)``, the mode of its
    action distribution (BenchMARL's deterministic evaluation). ``obs_norm``: the task's
    ``(mean, std)`` (:meth:`LfdoClass.obs_stats`), applied as its transform applies them
    in training (float32, ``(obs - mean) / std`` clipped to +-``OBS_CLIP``)."""

    def __init__(self, policy, n: int, obs_dim: int, dim: int, obs_norm=None):
        self.policy, self.n, self.obs_dim, self.dim = policy, n, obs_dim, dim
        self.norm = None if obs_norm is None else tuple(
            np.asarray(v, np.float32) for v in obs_norm)

    def __call__(self, obs):
        import torch
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        x = np.asarray(obs, np.float32)
        if self.norm is not None:
            from lfdo_env.integrations.benchmarl import OBS_CLIP

            x = np.clip((x.reshape(-1, self.obs_dim) - self.norm[0]) / self.norm[1],
                        -OBS_CLIP, OBS_CLIP)
        x = torch.as_tensor(x).reshape(-1, self.n, self.obs_dim)
        m = x.shape[0]
        td = TensorDict({"followers": TensorDict({"observation": x}, batch_size=[m, self.n])},
                        batch_size=[m])
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            out = self.policy(td)
        return out["followers", "action"].reshape(-1, self.dim).numpy()


def lfdo_env_of(exp):
    """The lfdo TorchRL env under the transforms of BenchMARL experiment ``exp``'s test env."""
    base = exp.test_env
    while hasattr(base, "base_env"):
        base = base.base_env
    return base


def policy_of(exp) -> ActorPolicy:
    """The trained policy of BenchMARL experiment ``exp`` on its task's observations."""
    base = lfdo_env_of(exp)
    stats = exp.task.obs_stats()
    return ActorPolicy(exp.policy, base.n_agents, base.core.obs_dim, base.dim,
                       obs_norm=None if stats is None else stats["observation"])


# -- evaluation ----------------------------------------------------------------------------
def rollout(family: str, seeds: list, controller: str = "reference", policy=None,
            **options) -> dict:
    """Every episode of ``seeds`` of ``family`` (paper base, residual control on
    ``controller``) rolled at once in lfdo_env's batched env, ``policy`` acting (None: zero
    actions, the base controller alone). Per episode: ``rms`` (lfdo-eval's ``rms_error``:
    RMS of ``||x_i - x_0||`` over followers and recorded steps, the initial state included,
    up to and including the step that diverged), ``reward`` (summed over the episode, mean
    over followers) and ``diverged``. ``options``: other :func:`lfdo_env.make_env` options
    of the env (``residual_scale``, ``reward``: what the policy was trained with)."""
    from lfdo_env.envs.batched import BatchedEnv

    env = BatchedEnv("paper", num_envs=len(seeds), family=family, control="residual",
                     controller=controller, **options)
    obs = env.reset(seeds=list(seeds))
    E, n, dim = env.E, env.n, env.dim
    b = env.batch

    def err2():
        return ((b.block("x") - b.block("x0")[:, None]) ** 2).sum(axis=2)  # (E, N)

    sq = err2().copy()
    count = np.ones(E)
    reward = np.zeros((E, n))
    alive = np.ones(E, bool)
    diverged = np.zeros(E, bool)
    zero = np.zeros((E, n, dim))
    for _ in range(int(env.n_steps.max())):
        act = zero if policy is None else \
            np.asarray(policy(obs.astype(np.float32).reshape(E * n, -1))).reshape(E, n, dim)
        act = np.where(alive[:, None, None], act, 0.0)
        obs, rew, term, trunc = env.step(act)
        e2 = err2()
        sq[alive] += e2[alive]
        count[alive] += 1
        reward[alive] += rew[alive]
        diverged |= term & alive
        alive &= ~(term | trunc)
        if not alive.any():
            break
    rms = np.sqrt(sq.sum(axis=1) / (count * n))
    env.close()
    return {"rms": [float(v) for v in rms], "reward": [float(v) for v in reward.mean(axis=1)],
            "diverged": [bool(v) for v in diverged]}


def summary(ep: dict) -> dict:
    """Mean RMS and reward over the episodes of one rollout, and its divergences."""
    return {"mean_rms": float(np.mean(ep["rms"])), "mean_reward": float(np.mean(ep["reward"])),
            "diverged": int(sum(ep["diverged"])), "episodes": len(ep["rms"])}


def baselines(family: str, seeds: list, out: Path) -> dict:
    """``reference`` and ``lqr-tuned`` on the episodes ``seeds`` of ``family``, stored in
    ``<out>/baselines/<family>.json`` (reused when its seeds are the same)."""
    path = out / "baselines" / f"{family}.json"
    if path.exists():
        got = json.loads(path.read_text())
        if got.get("seeds") == seeds:
            return got
    res = {"family": family, "split": SPLIT, "seeds": seeds}
    for c in BASELINES:
        ep = rollout(family, seeds, controller=c)
        res[c] = {**summary(ep), "episodes_rms": ep["rms"], "episodes_reward": ep["reward"]}
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(res))
    return res


# -- one run -------------------------------------------------------------------------------
def one_run(algorithm: str, family: str, seed: int, args, out: Path) -> dict:
    """Train one policy and evaluate it; writes and returns its ``result.json``."""
    import torch

    folder = out / "runs" / run_name(algorithm, family, seed)
    if folder.exists():
        shutil.rmtree(folder)  # an unfinished run: redo it
    folder.mkdir(parents=True)
    t0, c0 = time.perf_counter(), time.process_time()
    exp = build_experiment(algorithm, family, seed, args.frames, folder, smoke=args.smoke,
                           num_envs=args.num_envs, options=args.options)
    exp.run()
    train_s = time.perf_counter() - t0
    base = lfdo_env_of(exp)
    actor = policy_of(exp)
    torch.save(exp.policy.state_dict(), folder / "policy.pt")
    target = EVAL_FAMILY[family]
    seeds = eval_seeds(target, args.episodes)
    opts = base.core.prototype.options  # what the policy was trained with
    scale, reward = opts.residual_scale, opts.reward
    ep = rollout(target, seeds, policy=actor, residual_scale=scale, reward=reward)
    res = {"algorithm": algorithm, "family": family, "eval_family": target, "seed": seed,
           "frames": int(exp.total_frames), "iterations": int(exp.n_iters_performed),
           "residual_scale": scale, "reward": reward,
           "train_wall_s": round(train_s, 1), "wall_s": round(time.perf_counter() - t0, 1),
           "cpu_s": round(time.process_time() - c0, 1), "eval_seeds": seeds, **summary(ep),
           "episodes_rms": ep["rms"], "episodes_reward": ep["reward"], "smoke": bool(args.smoke)}
    atomic_write_text(folder / "result.json", json.dumps(res))  # kill -9: whole or absent
    return res


# -- the table JSON ------------------------------------------------------------------------
def _g(x: float) -> float:
    return float(f"{x:.6g}")


def _git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                              capture_output=True, timeout=10).stdout.strip() or None
    except Exception:
        return None


def machine() -> dict:
    import benchmarl
    import torch
    import torchrl

    import lfdo_env

    cpu = None
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")),
                       None)
    except OSError:
        pass
    return {"platform": platform.platform(), "processor": cpu or platform.processor() or None,
            "cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(),
            "python": platform.python_version(), "torch": torch.__version__,
            "torchrl": torchrl.__version__, "benchmarl": getattr(benchmarl, "__version__", None),
            "lfdo_env": lfdo_env.__version__, "commit": _git_commit()}


def paired_to_baselines(cell: dict, classical: dict) -> dict:
    """Per classical controller of ``classical`` (one evaluation family's baselines), the
    cell's paired ratio of mean RMS to it on the same episodes with its 95% interval
    (:func:`lfdo_env.baselines.evaluation.stats.paired`: the seeds pooled as runs, a
    cluster bootstrap over the episodes)."""
    from lfdo_env.baselines.evaluation.stats import paired

    learned = np.array([s["episodes_rms"] for s in cell["seeds"].values()], float)[:, :, None]
    out = {}
    for name in BASELINES:
        ref = np.asarray(classical[name]["episodes_rms"], float)[None, :, None]
        if ref.shape[1] == learned.shape[1]:
            pr = paired(learned, ref)[0]
            out[name] = {k: _g(pr[k]) for k in ("ratio", "ci_low", "ci_high")}
    return out


def build_table(results: list, bases: dict, args, total_wall: float) -> dict:
    """The table JSON: per algorithm x training family the per-seed mean RMS and reward on
    the evaluation episodes, their mean and range over seeds; per evaluation family the
    classical controllers on the same episodes."""
    cells: dict = {}
    for r in sorted(results, key=lambda r: (r["family"], r["algorithm"], r["seed"])):
        c = cells.setdefault(f"{r['algorithm']}/{r['family']}", {
            "algorithm": r["algorithm"], "family": r["family"], "eval_family": r["eval_family"],
            "seeds": {}})
        c["seeds"][str(r["seed"])] = {
            "mean_rms": _g(r["mean_rms"]), "mean_reward": _g(r["mean_reward"]),
            "diverged": r["diverged"], "episodes": r["episodes"], "frames": r["frames"],
            "wall_s": r["wall_s"], "cpu_s": r["cpu_s"],
            "residual_scale": r.get("residual_scale"), "reward": r.get("reward"),
            "episodes_rms": [_g(v) for v in r["episodes_rms"]]}
    for c in cells.values():
        c["paired"] = paired_to_baselines(c, bases[c["eval_family"]])
        rms = [s["mean_rms"] for s in c["seeds"].values()]
        rew = [s["mean_reward"] for s in c["seeds"].values()]
        c.update(mean_rms=_g(np.mean(rms)), min_rms=_g(min(rms)), max_rms=_g(max(rms)),
                 mean_reward=_g(np.mean(rew)), n_seeds=len(rms),
                 diverged=sum(s["diverged"] for s in c["seeds"].values()))
    base_out = {}
    for fam, b in bases.items():
        base_out[fam] = {"seeds": b["seeds"], **{
            c: {"mean_rms": _g(b[c]["mean_rms"]), "mean_reward": _g(b[c]["mean_reward"]),
                "diverged": b[c]["diverged"], "episodes": b[c]["episodes"],
                "episodes_rms": [_g(v) for v in b[c]["episodes_rms"]]} for c in BASELINES}}
    return {
        "schema": 2,
        "what": "BenchMARL algorithms (default hyper-parameters, residual on the paper's "
                "controller) against reference and lqr-tuned on the same dev episodes; "
                "metric: lfdo-eval's rms_error (mean over episodes); paired: ratio of means "
                "over the episodes, seeds pooled, 95% cluster bootstrap over episodes",
        "options": dict(args.options),
        "task_options": {f: dict(zip(("residual_scale", "reward"), args.task_options[f],
                                     strict=True)) for f in args.families},
        "command": "python examples/benchmarl_table.py " + " ".join(args.argv),
        "frames": args.frames, "episodes": args.episodes, "smoke": bool(args.smoke),
        "torch_threads": args.torch_threads,
        "split": SPLIT, "families": {f: EVAL_FAMILY[f] for f in args.families},
        "algorithms": list(args.algorithms), "seeds": list(args.seeds),
        "baselines": list(BASELINES), "runs": len(results),
        "wall_s": round(sum(r["wall_s"] for r in results), 1),
        "cpu_s": round(sum(r["cpu_s"] for r in results), 1),
        "this_invocation_wall_s": round(total_wall, 1),
        "machine": machine(), "cells": cells, "classical": base_out,
    }


def estimate(todo: list, frames: int) -> float:
    """Seconds for the runs ``todo`` from :data:`SECONDS_PER_KFRAME` (an algorithm not
    measured there counts as the slowest that is)."""
    slowest = max(SECONDS_PER_KFRAME.values())
    return sum(SETUP_SECONDS + SECONDS_PER_KFRAME.get(a, slowest) * frames / 1000
               for a, _, _ in todo)


def cmd_run(args) -> int:
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    plan = [(a, f, s) for f in args.families for a in args.algorithms for s in args.seeds]
    done = {}
    # what each family's task builds, once per invocation (the skip test, the table JSON)
    want = args.task_options = {f: task_options(f, args.options) for f in args.families}
    for a, f, s in plan:
        p = out / "runs" / run_name(a, f, s) / "result.json"
        if p.exists():
            r = json.loads(p.read_text())
            if r["frames"] >= args.frames and r["episodes"] == args.episodes \
                    and r.get("smoke", False) == bool(args.smoke) \
                    and (r.get("residual_scale"), r.get("reward")) == want[f]:
                done[(a, f, s)] = r
    todo = [k for k in plan if k not in done]
    est = estimate(todo, args.frames)
    print(f"{len(plan)} runs ({len(done)} done), {args.frames} frames each, {args.episodes} "
          f"evaluation episodes; estimated {est / 60:.0f} min for the {len(todo)} left "
          f"(from SECONDS_PER_KFRAME; CPU only); outputs in {out}", flush=True)
    import torch

    torch.set_num_threads(args.torch_threads)
    t_start = time.perf_counter()
    bases = {}
    for target in dict.fromkeys(EVAL_FAMILY[f] for f in args.families):
        bases[target] = baselines(target, eval_seeds(target, args.episodes), out)
    json_path = Path(args.json)
    spent: dict = {}
    for i, key in enumerate(todo):
        a, f, s = key
        r = one_run(a, f, s, args, out)
        done[key] = r
        spent.setdefault(a, []).append(r["wall_s"])
        left = todo[i + 1:]
        per = {x: np.mean(v) for x, v in spent.items()}
        mean_all = np.mean([w for v in spent.values() for w in v])
        eta = sum(per.get(x, mean_all) for x, _, _ in left)
        b = bases[EVAL_FAMILY[f]]
        div = f", {r['diverged']} diverged" if r["diverged"] else ""
        print(f"[{len(done)}/{len(plan)}] {a} on {f} seed {s}: {r['frames']} frames, "
              f"{r['wall_s']:.0f} s; {EVAL_FAMILY[f]} RMS {r['mean_rms']:.4g}{div} (reference "
              f"{b['reference']['mean_rms']:.4g}, lqr-tuned {b['lqr-tuned']['mean_rms']:.4g}); "
              f"about {eta / 60:.0f} min left", flush=True)
        _write(json_path, [done[k] for k in plan if k in done], bases, args,
               time.perf_counter() - t_start)
    _write(json_path, [done[k] for k in plan if k in done], bases, args,
           time.perf_counter() - t_start)
    print(f"wrote {json_path}")
    return 0


def _write(path: Path, results: list, bases: dict, args, wall: float) -> None:
    table = build_table(results, bases, args, wall)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(table, indent=1) + "\n")


# -- the docs table ------------------------------------------------------------------------
def _f(x: float) -> str:
    return f"{x:.3g}"


def _classical(x: dict) -> str:
    div = f" ({x['diverged']}/{x['episodes']} diverged)" if x["diverged"] else ""
    return _f(x["mean_rms"]) + div


def _ratio(p: dict | None) -> str:
    if not p:
        return "-"
    return f"{p['ratio']:.3g} [{p['ci_low']:.3g}, {p['ci_high']:.3g}]"


def _task_line(t: dict) -> str:
    """What the tasks were: v1's reward and residual scale (schema 2) or v0's (schema 1)."""
    if t.get("schema", 1) < 2:
        return ("The tasks of `leader_follower_v0` (`reward=\"input\"`, `residual_scale = "
                "20`).")
    opts = t["task_options"]
    rewards = sorted({o["reward"] for o in opts.values()})
    scales = ", ".join(f"{o['residual_scale']:g} on `{f}`" for f, o in opts.items())
    rule = ("" if "residual_scale" in t["options"]
            else " (lfdo-train's rule on each training family)")
    return f"Tasks: reward {', '.join(f'`{r}`' for r in rewards)}, residual scale {scales}{rule}."


def render_table(t: dict | None) -> str:
    """The markdown between the markers: the table of ``t`` (or a note that it has not
    been produced yet)."""
    if t is None:
        return ("No results yet: `python examples/benchmarl_table.py run` then "
                "`python examples/benchmarl_table.py render` write them here.\n")
    m = t["machine"]
    lines = [
        "<!-- Generated by examples/benchmarl_table.py render from "
        "docs/data/benchmarl/; do not edit by hand. -->",
        "",
        f"Mean RMS tracking error (lfdo-eval's `rms_error`, lower is better) on the first "
        f"{t['episodes']} `{t['split']}` episodes of each evaluation family; learned: the "
        f"mean over {len(t['seeds'])} training seeds, [min, max] over seeds; `reference` "
        f"and `lqr-tuned` on the same episodes; the paired ratios (learned over each, the "
        f"seeds pooled, [95% bootstrap interval over episodes]; below 1: the learned policy "
        f"is better). {_task_line(t)} {t['frames']} frames per run, BenchMARL "
        f"{m['benchmarl']}'s default hyper-parameters, {t['torch_threads']} torch thread(s); "
        f"{t['runs']} runs, {t['cpu_s'] / 60:.0f} min of CPU time in all on a machine with "
        f"{m['cpus']} CPU cores (`{t['command']}`; the CPU time, since the wall time depends "
        "on what else runs).",
        "",
        "| trained on -> evaluated on | algorithm | learned | `reference` | `lqr-tuned` "
        "| learned / `reference` | learned / `lqr-tuned` "
        "| episode reward: learned / `reference` / `lqr-tuned` |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for fam, target in t["families"].items():
        b = t["classical"][target]
        for alg in t["algorithms"]:
            c = t["cells"].get(f"{alg}/{fam}")
            if c is None:
                continue
            learned = f"{_f(c['mean_rms'])} [{_f(c['min_rms'])}, {_f(c['max_rms'])}]"
            if c["n_seeds"] != len(t["seeds"]):
                learned += f" ({c['n_seeds']} seeds)"
            if c["diverged"]:
                learned += f" ({c['diverged']}/{c['n_seeds'] * t['episodes']} diverged)"
            pr = c.get("paired") or paired_to_baselines(c, b)
            rew = " / ".join(_f(v) for v in (c["mean_reward"], b["reference"]["mean_reward"],
                                              b["lqr-tuned"]["mean_reward"]))
            lines.append(f"| `{fam}` -> `{target}` | {alg.upper()} | {learned} | "
                         f"{_classical(b['reference'])} | {_classical(b['lqr-tuned'])} | "
                         f"{_ratio(pr.get('reference'))} | {_ratio(pr.get('lqr-tuned'))} | "
                         f"{rew} |")
    if t.get("smoke"):
        lines += ["", "(smoke-size run: tiny networks and iterations, not a result)"]
    return "\n".join(lines) + "\n"


def render_page(page: str, t: dict | None, begin: str = BEGIN, end: str = END) -> str:
    if begin not in page or end not in page:
        raise SystemExit(f"{PAGE}: markers {begin} ... {end} missing")
    head, rest = page.split(begin, 1)
    _, tail = rest.split(end, 1)
    return head + begin + "\n" + render_table(t) + end + tail


def cmd_render(args) -> int:
    path, page_path = Path(args.json), Path(args.page)
    page = page_path.read_text()
    new = page
    for json_path, (begin, end) in ((path, (BEGIN, END)), (TABLE_V0, (BEGIN_V0, END_V0))):
        if begin == BEGIN_V0 and begin not in page:
            continue  # the v0 table is optional on a page; the v1 table is not
        t = json.loads(json_path.read_text()) if json_path.exists() else None
        new = render_page(new, t, begin, end)
    if args.check:
        if new != page:
            print(f"{page_path} is stale: run python examples/benchmarl_table.py render",
                  file=sys.stderr)
            return 1
        return 0
    page_path.write_text(new)
    return 0


# -- command line --------------------------------------------------------------------------
def _csv(kind, choices=None):
    def parse(text):
        items = [kind(x) for x in text.split(",") if x]
        if not items:
            raise argparse.ArgumentTypeError("expected a comma-separated list")
        for x in items:
            if choices is not None and x not in choices:
                raise argparse.ArgumentTypeError(f"{x!r} not one of {list(choices)}")
        return items
    return parse


def parse_args(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    r = sub.add_parser("run", help="train and evaluate every run (resumable)")
    r.add_argument("--algorithms", type=_csv(str, CONTINUOUS), default=list(ALGORITHMS))
    r.add_argument("--seeds", type=_csv(int), default=list(SEEDS))
    r.add_argument("--families", type=_csv(str, EVAL_FAMILY), default=list(FAMILIES))
    r.add_argument("--frames", type=int, default=FRAMES, help="training frames per run")
    r.add_argument("--episodes", type=int, default=EPISODES,
                   help="evaluation episodes (dev seeds) per run")
    r.add_argument("--num-envs", type=int, default=None,
                   help="training envs (default: BenchMARL's, 10; 2 with --smoke)")
    r.add_argument("--torch-threads", type=int, default=TORCH_THREADS,
                   help=f"torch threads for training (default {TORCH_THREADS})")
    r.add_argument("--residual-scale", type=float, default=None,
                   help="the tasks' residual_scale (default: theirs, lfdo-train's rule on the "
                        "training family)")
    r.add_argument("--reward", default=None,
                   help="the tasks' reward (default: theirs, v1's; 'input' for the v0 table)")
    r.add_argument("--smoke", action="store_true",
                   help="tiny iterations and networks (a check, not a result)")
    r.add_argument("--out", default=str(OUT), help="run folders (default: runs/benchmarl-table)")
    r.add_argument("--json", default=str(TABLE), help="the table JSON to write")
    d = sub.add_parser("render", help="write the table into docs/integrations.md")
    d.add_argument("--check", action="store_true", help="exit 1 if the page is stale")
    d.add_argument("--json", default=str(TABLE))
    d.add_argument("--page", default=str(PAGE))
    args = p.parse_args(argv)
    args.argv = argv
    if args.what == "run":
        if args.frames < 1:
            p.error(f"--frames: expected a positive integer, got {args.frames}")
        if args.episodes < 1:
            p.error(f"--episodes: expected a positive integer, got {args.episodes}")
        if args.num_envs is not None and args.num_envs < 1:
            p.error(f"--num-envs: expected a positive integer, got {args.num_envs}")
        if args.torch_threads < 1:
            p.error(f"--torch-threads: expected a positive integer, got {args.torch_threads}")
        if any(s < 0 for s in args.seeds):
            p.error("--seeds: expected non-negative integers")
        if args.residual_scale is not None and not args.residual_scale > 0:
            p.error(f"--residual-scale: expected a positive number, got {args.residual_scale}")
        args.options = {k: v for k, v in (("residual_scale", args.residual_scale),
                                          ("reward", args.reward)) if v is not None}
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    return cmd_run(args) if args.what == "run" else cmd_render(args)


if __name__ == "__main__":
    sys.exit(main())
