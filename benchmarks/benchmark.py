"""Speed benchmarks of lfdo_env. Prints measured figures and their ratio to the targets
(and to reference implementations measured in the same run). Not a test: these machines
are shared and noisy, so read ratios, not absolute numbers.

    python benchmarks/benchmark.py            # everything
    python benchmarks/benchmark.py core       # only the core (also: cold, theory, env, ppo,
                                              # torchrl, axes, eval)

``eval`` runs the main job (``lfdo-eval``'s defaults, into a temporary directory; ``--n-seeds``
for fewer seeds per family) and prints its episodes per second against the target (the
default job within 3 minutes), and the speed of the batched rollout against one env per
episode on the same episodes, measured in the same run.

``axes`` prints the follower-steps/s of the batched core with every robustness axis off
and with each axis on, and times the previous release's kernel (commit ``PREVIOUS``, the
last one whose kernel had twin ``_ax`` functions, read from git; ``--baseline REV`` for
another commit with a single-file ``lfdo_env/core/kernel.py``, or a path to such a file)
on the same batch in the same process, interleaved: the printed ``this / baseline`` is
the speed of today's kernel against it with every axis off (target >= 0.97). ``cold``
times a cold start of this tree and of the ``PREVIOUS`` tree, alternating, in fresh
processes with empty numba caches.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def _best(fn, repeat=3):
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench_core(sizes=(64, 1024)) -> None:
    import lfdo_env as L
    from lfdo_env.core import kernel as kn
    from lfdo_env.core.system import Batch, instantiate

    L.simulate("paper", duration=1.0)  # compile
    wall = _best(lambda: L.simulate("paper"))
    print(f"[core] one env, paper scenario 100 s (2000 control steps): {wall * 1e3:.1f} ms "
          f"(target <= 100 ms: {0.1 / wall:.1f}x headroom)")
    sc = L.get_scenario("paper")
    threads = kn.threads()
    for num_envs in sizes:
        batch = Batch([instantiate(sc)] * num_envs)
        batch.step()
        n_steps = sc.n_steps if num_envs >= 256 else sc.n_steps // 2

        # the defaults bind this iteration's batch and sizes (roll runs within it)
        def roll(batch=batch, num_envs=num_envs, n_steps=n_steps):
            for e in range(num_envs):
                batch.reset_state(e)
            for _ in range(n_steps):
                batch.step()

        rates = {}
        for label, n in (("batch", threads), ("serial", 1), ("batch", threads)):
            kn.set_threads(n)
            batch.step()  # warm (compiles the path)
            rate = num_envs * sc.n * n_steps / _best(roll, repeat=2)
            rates[label] = max(rate, rates.get(label, 0.0))
        kn.set_threads(threads)
        rate, serial = rates["batch"], rates["serial"]
        how = (f"on {threads} threads" if kn.threaded_batch(num_envs, sc.n)
               else f"serially (below PARALLEL_MIN_WORK = {kn.PARALLEL_MIN_WORK} follower slots)")
        target = f"; target >= 5 M: ratio {rate / 5e6:.2f}" if num_envs >= 1024 else ""
        print(f"[core] batch of {num_envs} envs x 5 followers, whole episodes: "
              f"{rate / 1e6:.2f} M follower-steps/s, run {how} ({kn.usable_cpus()} usable "
              f"CPUs, {'numba ' + _layer()} layer{target}); serial {serial / 1e6:.2f} M; "
              f"batch path / serial = {rate / serial:.2f} (must be >= 1, up to noise)")


def _load_kernel(path: str):
    """A second copy of the kernel module, from ``path`` (e.g. the pre-axes kernel.py:
    ``git show e318de9:lfdo_env/core/kernel.py > /tmp/kernel_old/kernel.py``), loaded
    as part of lfdo_env.core so that it shares the process's numba settings; its numba
    cache lives beside ``path``."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("lfdo_env.core._kernel_baseline", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


PREVIOUS = "b349006"
"""The last commit whose kernel was written twice (paper and ``_ax`` twins): today's
single-source kernel is timed against it."""


def _git_file(rev: str, path: str, dest: Path) -> str | None:
    """``path`` at commit ``rev`` from git, written to ``dest`` once; None outside a git
    checkout."""
    if not dest.is_file():
        root = Path(__file__).resolve().parents[1]
        try:
            src = subprocess.run(["git", "-C", str(root), "show", f"{rev}:{path}"],
                                 capture_output=True, text=True, check=True).stdout
        except (OSError, subprocess.CalledProcessError):
            return None
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_text(src)
    return str(dest)


def _baseline_kernel(baseline: str | None) -> str | None:
    """A path to the baseline kernel file: ``baseline`` itself if it is a file, else that
    commit's (default :data:`PREVIOUS`) ``lfdo_env/core/kernel.py`` from git."""
    if baseline is not None and Path(baseline).is_file():
        return baseline
    rev = baseline or PREVIOUS
    root = Path(__file__).resolve().parents[1]
    got = _git_file(rev, "lfdo_env/core/kernel.py", root / ".bench_cache" / rev / "kernel.py")
    if got is None:
        print(f"[axes] no git history here: pass --baseline PATH to compare with the "
              f"kernel of {rev}")
    return got


def _previous_tree(rev: str = PREVIOUS) -> str | None:
    """The ``lfdo_env`` package of commit ``rev``, exported once into ``.bench_cache``
    (for the cold-start comparison); None outside a git checkout."""
    root = Path(__file__).resolve().parents[1]
    dest = root / ".bench_cache" / f"{rev}-tree"
    if not (dest / "lfdo_env" / "__init__.py").is_file():
        dest.mkdir(parents=True, exist_ok=True)
        try:
            tar = subprocess.run(["git", "-C", str(root), "archive", rev, "lfdo_env"],
                                 capture_output=True, check=True).stdout
            subprocess.run(["tar", "-x", "-C", str(dest)], input=tar, check=True)
        except (OSError, subprocess.CalledProcessError):
            return None
    return str(dest)


def bench_axes(num_envs: int = 1024, n_steps: int = 200, repeat: int = 5,
               baseline: str | None = None) -> None:
    import lfdo_env as L
    from lfdo_env.core import kernel as kn
    from lfdo_env.core.scenario import OVERRIDES
    from lfdo_env.core.system import Batch, instantiate

    sc = L.get_scenario("paper", duration=n_steps * 0.05)
    cases = [("axes off", {})]
    if "noise_std" in OVERRIDES:
        cases += [("noise 0.1", dict(noise_std=0.1)),
                  ("delay 2 steps + loss 0.1", dict(delay=0.1, packet_loss=0.1)),
                  ("input gain 0.8", dict(input_gain=0.8)),
                  ("noise + leak", dict(noise_std=0.1, gain_leak=0.05))]
    where = os.path.dirname(os.path.dirname(L.__file__))
    threads = kn.threads()
    baseline = _baseline_kernel(baseline)
    old = _load_kernel(baseline) if baseline else None
    for label, axes in cases:
        s = sc.replace(**axes)
        batch = Batch([instantiate(s, np.random.default_rng(e)) for e in range(num_envs)])
        runs = [("this", lambda batch=batch: batch.step())]
        if old is not None and not axes:
            # the same batch's arrays through the baseline kernel (its bundle has a subset
            # of the fields), interleaved with this kernel in one process
            old_sys = old.Sys(**{f: getattr(batch.sys, f) for f in old.Sys._fields})
            runs.append(("baseline", lambda old_sys=old_sys: old.advance(old_sys)))

        rates = {}
        # each path in a block of its own, this and the baseline alternating which goes
        # first, 20 warm-up steps before each timing: with the paths interleaved, the first
        # kernel on threads that had idled through a serial run paid their wake-up (the
        # ratio flipped from 0.85 to 1.31 with the order)
        for name, n in (("serial", 1), ("threaded", threads)):
            kn.set_threads(n)
            if old is not None:
                old.set_threads(n)
            for rep in range(repeat):
                for who, step in (runs if rep % 2 == 0 else runs[::-1]):
                    for _ in range(20):
                        step()  # compile / warm
                    for e in range(num_envs):
                        batch.reset_state(e)
                    t = time.perf_counter()
                    for _ in range(n_steps):
                        step()
                    r = num_envs * s.n * n_steps / (time.perf_counter() - t) / 1e6
                    rates[who, name] = max(r, rates.get((who, name), 0.0))
        kn.set_threads(threads)
        line = (f"[axes] {label:26s} {num_envs} envs x {s.n} followers: serial "
                f"{rates['this', 'serial']:.3f} M follower-steps/s, threaded ({threads}) "
                f"{rates['this', 'threaded']:.3f} M  (lfdo_env from {where})")
        if ("baseline", "serial") in rates:
            line += (f"\n[axes]   baseline kernel {baseline}: serial "
                     f"{rates['baseline', 'serial']:.3f} M, threaded "
                     f"{rates['baseline', 'threaded']:.3f} M; this / baseline = serial "
                     f"{rates['this', 'serial'] / rates['baseline', 'serial']:.3f}, threaded "
                     f"{rates['this', 'threaded'] / rates['baseline', 'threaded']:.3f} "
                     "(target >= 0.97 axes-off; best of interleaved repeats, one process)")
        print(line)


def _layer() -> str:
    try:
        import numba

        return numba.threading_layer()
    except ValueError:
        return "no"


def bench_cold(repeat: int = 2) -> None:
    """make_env + reset + first step in a fresh process with an empty numba cache, for this
    tree and for the :data:`PREVIOUS` release's, alternating."""
    import tempfile

    code = ("import time; t = time.perf_counter(); import lfdo_env as L; "
            "env = L.make_env('paper'); env.reset(seed=0); "
            "env.step({a: env.action_space(a).sample() for a in env.agents}); "
            "print(time.perf_counter() - t)")
    trees = {"this": None}
    prev = _previous_tree()
    if prev is not None:
        trees[PREVIOUS] = prev
    cold = {k: [] for k in trees}
    warm = {k: [] for k in trees}
    for _ in range(repeat):
        for who, tree in trees.items():
            with tempfile.TemporaryDirectory() as cache:
                env = dict(os.environ, NUMBA_CACHE_DIR=cache)
                if tree is not None:
                    env["PYTHONPATH"] = tree + os.pathsep + env.get("PYTHONPATH", "")
                for out in (cold, warm):
                    res = subprocess.run([sys.executable, "-c", code], env=env,
                                         capture_output=True, text=True, check=True)
                    out[who].append(float(res.stdout.strip().splitlines()[-1]))
    print(f"[cold] import + make_env + reset + first step, empty numba cache: "
          f"{min(cold['this']):.1f} s (target <= 5 s on a quiet 2-core machine: ratio "
          f"{5 / min(cold['this']):.2f}); cached: {min(warm['this']):.2f} s")
    if PREVIOUS in cold:
        print(f"[cold] the same for {PREVIOUS} (the twin kernels), alternating: "
              f"{min(cold[PREVIOUS]):.1f} s, cached {min(warm[PREVIOUS]):.2f} s; this / "
              f"{PREVIOUS} = {min(cold['this']) / min(cold[PREVIOUS]):.2f} cold (target <= 1)")


THEORY_SNIPPET = """
import time
import numpy as np
import lfdo_env as L
from lfdo_env.core import signals as sg
n = 100
sc = L.get_scenario("paper", graph="ring", n_followers=n, leader_links=np.eye(n)[0],
                    x_init=np.linspace(-1, 1, n + 1), v_init=np.zeros(n + 1),
                    follower_disturbances=[sg.ramp(0.1)] * n)
L.theory.second_order_bounds("paper")  # imports scipy
best = float("inf")
for _ in range(3):
    t = time.perf_counter()
    L.theory.second_order_bounds(sc)
    best = min(best, time.perf_counter() - t)
print(best)
"""


def bench_theory() -> None:
    """Theorem 2's bounds for 100 followers (three 200 x 200 Lyapunov equations)."""
    runs = [("BLAS threads as configured", {})]
    one = {k: "1" for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    runs.append(("BLAS on 1 thread", one))
    for label, extra in runs:
        env = dict(os.environ, **extra)
        out = subprocess.run([sys.executable, "-c", THEORY_SNIPPET], env=env, check=True,
                             capture_output=True, text=True).stdout
        wall = float(out.split()[-1])
        print(f"[theory] second_order_bounds, 100 followers ({label}): {wall * 1e3:.0f} ms "
              f"(target < 1 s: ratio {1.0 / wall:.1f})")


def _steps_per_second(env, n: int) -> float:
    """ParallelEnv.step rate with fixed zero actions, resets included."""
    env.reset(seed=0)
    acts = {a: np.zeros(env.action_space(a).shape, env.action_space(a).dtype) for a in env.agents}
    t = time.perf_counter()
    for _ in range(n):
        if not env.agents:
            env.reset()
        env.step(acts)
    return n / (time.perf_counter() - t)


def bench_env() -> None:
    from lfdo_env import make_env

    ours = make_env("paper")
    _steps_per_second(ours, 100)
    rate = max(_steps_per_second(ours, 20000) for _ in range(2))
    line = (f"[env] paper ParallelEnv.step: {rate / 1e3:.1f} k steps/s "
            f"(target >= 20 k: ratio {rate / 2e4:.2f})")
    try:
        from mpe2 import simple_spread_v3
    except ImportError:
        print(line + "; mpe2 not installed, no side-by-side")
        return
    mpe = simple_spread_v3.parallel_env(N=5, max_cycles=25, continuous_actions=True)
    _steps_per_second(mpe, 100)
    ref = max(_steps_per_second(mpe, 3000) for _ in range(2))
    print(line + f"; MPE2 simple_spread (5 agents) {ref / 1e3:.2f} k steps/s; "
          f"ratio lfdo / MPE2 = {rate / ref:.1f}")


def bench_ppo(num_envs: int = 16, timesteps: int = 200_000) -> None:
    """PPO ``learn`` throughput: our VecEnv vs SuperSuit over the ParallelEnv, same PPO."""
    import torch
    from stable_baselines3 import PPO

    from lfdo_env import make_env, make_vec_env

    torch.set_num_threads(1)
    torch.manual_seed(0)
    kw = dict(family="train")
    n = 5
    # no PPO seed: SuperSuit's ConcatVecEnv has no seed() for SB3 to call
    hp = dict(n_steps=256, batch_size=4096, n_epochs=5, device="cpu", verbose=0)

    def rate(venv) -> float:
        model = PPO("MlpPolicy", venv, **hp)
        model.learn(num_envs * n * 256)  # warm-up rollout
        t = time.perf_counter()
        model.learn(timesteps, reset_num_timesteps=False)
        return timesteps / (time.perf_counter() - t)

    ours = rate(make_vec_env("paper", num_envs=num_envs, seed=0, **kw))
    line = (f"[ppo] PPO learn on make_vec_env ({num_envs} envs x 5 followers): "
            f"{ours / 1e3:.1f} k steps/s")
    try:
        import supersuit as ss
    except ImportError:
        print(line + "; supersuit not installed, no side-by-side")
        return
    vec = ss.pettingzoo_env_to_vec_env_v1(make_env("paper", **kw))
    theirs = rate(ss.concat_vec_envs_v1(vec, num_envs, num_cpus=0, base_class="stable_baselines3"))
    print(line + f"; SuperSuit pettingzoo_env_to_vec_env_v1 + concat_vec_envs_v1 over the "
          f"ParallelEnv: {theirs / 1e3:.1f} k steps/s; ratio {ours / theirs:.2f}")


def _rollout_rate(env, steps: int) -> np.ndarray:
    """Agent-steps per second of wall time and per second of this process's CPU time (all
    its threads) of ``env.rollout(steps, break_when_any_done=False)``: a fresh reset
    (counted), random actions from the action spec, TorchRL's auto-reset of finished
    envs, and the stacking of the ``steps`` results (all counted)."""
    group = next(iter(env.group_map))
    n = env.batch_size[0] * env.full_action_spec[group, "action"].shape[1]
    t, c = time.perf_counter(), time.process_time()
    env.rollout(steps, break_when_any_done=False)
    return n * steps / np.array([time.perf_counter() - t, time.process_time() - c])


def _null_torchrl_env(env):
    """``env`` (a make_torchrl_env) with its simulation replaced by fresh copies of one
    reset's and one step's output: what TorchRL's rollout costs with our specs and no
    work of ours (the floor under any env with these specs)."""
    first = env.reset()
    after = env.rand_step(first.clone())["next"]
    env._step = lambda td: after.clone()
    env._reset = lambda td=None, **kw: first.clone()
    return env


def bench_torchrl(num_envs: int = 1024, steps: int = 200, episode: int = 100,
                  repeat: int = 3) -> None:
    """make_torchrl_env vs VMAS (navigation, 5 agents) through TorchRL's VmasEnv, 1024 envs
    each on the CPU, one protocol for both: ``env.rollout(steps, break_when_any_done=False)``
    from a fresh reset, random actions, auto-reset (target: ratio >= 10).

    VMAS's episodes are ``episode`` (100, BenchMARL's navigation) steps; ours run once with
    the same length (``duration=5.0`` s of the paper scenario) so that both do the same
    resets, and once with the paper's 100 s (2000 steps). Each torch thread count (1, and
    this process's default) is measured for every env, envs in turn within a repetition,
    ``repeat`` repetitions; rates are medians (best in brackets). The CPU-time rates
    (agent-steps per CPU-second of all the process's threads) move less with the load of a
    shared machine; ours pays there for the numba threads of its kernel.
    """
    import torch

    from lfdo_env import make_torchrl_env

    torch.manual_seed(0)
    envs = {  # name: env
        f"ours, paper {episode}-step episodes": make_torchrl_env(
            "paper", num_envs=num_envs, seed=0, duration=episode * 0.05),
        "ours, paper 2000-step episodes": make_torchrl_env("paper", num_envs=num_envs, seed=0),
    }
    try:
        import vmas  # noqa: F401
        from torchrl.envs.libs.vmas import VmasEnv
    except ImportError:
        have_vmas = False
    else:
        have_vmas = True
        envs["VMAS navigation"] = VmasEnv("navigation", num_envs=num_envs, n_agents=5,
                                          continuous_actions=True, max_steps=episode,
                                          device="cpu", seed=0)
    envs["TorchRL floor (our specs, no simulation)"] = _null_torchrl_env(
        make_torchrl_env("paper", num_envs=num_envs, seed=0, duration=episode * 0.05))
    default = torch.get_num_threads()
    threads = sorted({1, default})
    rates = {(name, th): [] for name in envs for th in threads}
    for env in envs.values():
        env.rollout(3, break_when_any_done=False)  # warm-up
    for _ in range(repeat):
        for th in threads:
            torch.set_num_threads(th)
            for name, env in envs.items():
                rates[name, th].append(_rollout_rate(env, steps))
    torch.set_num_threads(default)
    cpu = {k: float(np.median([r[1] for r in v])) for k, v in rates.items()}
    med = {k: float(np.median([r[0] for r in v])) for k, v in rates.items()}
    for (name, th), v in rates.items():
        print(f"[torchrl] {name} ({num_envs} envs x 5 agents, torch threads {th}): "
              f"{med[name, th] / 1e6:.3f} M agent-steps/s ({max(r[0] for r in v) / 1e6:.3f}); "
              f"{cpu[name, th] / 1e6:.3f} M per CPU-second")
    if not have_vmas:
        print("[torchrl] vmas not installed, no side-by-side")
        return
    ours = f"ours, paper {episode}-step episodes"
    for th in threads:
        print(f"[torchrl] ratio ours / VMAS, same episodes, torch threads {th}: "
              f"{med[ours, th] / med['VMAS navigation', th]:.1f} (target >= 10); per CPU-second "
              f"{cpu[ours, th] / cpu['VMAS navigation', th]:.1f}")
    best_ours = max(med[ours, th] for th in threads)
    best_vmas = max(med["VMAS navigation", th] for th in threads)
    print(f"[torchrl] ratio ours / VMAS, each at its best thread count: "
          f"{best_ours / best_vmas:.1f} (target >= 10); rollout({steps}) from a fresh reset, "
          f"{episode}-step episodes; load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores (every rate here drops several-fold on a busy machine)")


def bench_eval(n_seeds=None) -> None:
    import tempfile

    from lfdo_env.baselines import evaluate as ev

    jobs = [ev.Job(p, "heldout", k, ts, split="test") for p, ts in
            (("reference", None), ("residual-ppo", 0)) for k in range(8)]
    ev.run_group(jobs[:2])  # load the model and compile outside the timings
    fast = _best(lambda: ev.run_group(jobs), repeat=1)
    slow = _best(lambda: ev.run_group_envs(jobs), repeat=1)
    print(f"[eval] batched rollout: {len(jobs) / fast:.1f} episodes/s, one env per episode: "
          f"{len(jobs) / slow:.1f} episodes/s (batched / one env: {slow / fast:.1f}x)")
    with tempfile.TemporaryDirectory() as tmp:
        argv = ["--out", tmp + "/out", "--no-progress", "--no-figure"]
        if n_seeds is not None:
            argv += ["--n-seeds", str(n_seeds)]
        t = time.perf_counter()
        ev.evaluate(argv)
        wall = time.perf_counter() - t
        n = len({(r["policy"], r["scenario"], r["seed"], r["train_seed"])
                 for r in ev.read_rows(Path(tmp) / "out" / "results.csv")})
    target = 180.0 if n_seeds is None else None
    print(f"[eval] main job{'' if n_seeds is None else f' ({n_seeds} seeds per family)'}: "
          f"{n} episodes in {wall:.0f} s, {n / wall:.1f} episodes/s"
          + (f" (target <= {target:.0f} s: {target / wall:.2f}x headroom)" if target else ""))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("parts", nargs="*",
                        default=["cold", "core", "axes", "theory", "env", "ppo", "torchrl"])
    parser.add_argument("--n-seeds", type=int, default=None,
                        help="eval: seeds per family (default: lfdo-eval's)")
    parser.add_argument("--baseline", default=None,
                        help="axes: a commit (or a kernel.py file) whose single-file kernel "
                             f"to time in the same process (default: {PREVIOUS}, from git)")
    args = parser.parse_args()
    if "cold" in args.parts:
        bench_cold()
    if "core" in args.parts:
        bench_core()
    if "theory" in args.parts:
        bench_theory()
    if "env" in args.parts:
        bench_env()
    if "ppo" in args.parts:
        bench_ppo()
    if "torchrl" in args.parts:
        bench_torchrl()
    if "axes" in args.parts:
        bench_axes(baseline=args.baseline)
    if "eval" in args.parts:
        bench_eval(args.n_seeds)


if __name__ == "__main__":
    main()
