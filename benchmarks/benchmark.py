"""Speed benchmarks of lfdo_env. Prints measured figures and their ratio to the targets
(and to reference implementations measured in the same run). Not a test: these machines
are shared and noisy, so read ratios, not absolute numbers.

    python benchmarks/benchmark.py            # everything
    python benchmarks/benchmark.py core       # only the core (also: cold, theory, env, ppo,
                                              # torchrl, axes, resets,
                                              # families, marl, eval, followers;
                                              # --json PATH)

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


def bench_followers(sizes=(200, 500, 1000, 2000, 10_000), seconds: float = 3.0) -> None:
    """Control steps per second of one environment on a ring of N followers under the
    default (semi-implicit) integrator, whose implicit u0 step solves an N x N system per
    sub-step inside its envelope (O(N) on a ring; the dense elimination was O(N^2) per
    solve), and the graph's elimination_work per solve."""
    import lfdo_env as L
    from lfdo_env.core.system import Batch, instantiate

    for n in sizes:
        t = time.perf_counter()
        sc = L.get_scenario("paper", graph="ring", n_followers=n, leader_links=np.eye(n)[0],
                            x_init=np.linspace(-1, 1, n + 1), v_init=np.zeros(n + 1),
                            follower_disturbances=0.1)
        batch = Batch([instantiate(sc, np.random.default_rng(0))])
        batch.step()
        setup = time.perf_counter() - t
        steps, t = 0, time.perf_counter()
        while time.perf_counter() - t < seconds:
            batch.step()
            steps += 1
        rate = steps / (time.perf_counter() - t)
        print(f"[followers] ring of {n}: {rate:.1f} control steps/s (an episode of "
              f"{sc.n_steps} steps: {sc.n_steps / rate:.0f} s; set-up {setup:.1f} s; "
              f"elimination_work {sc.graph_obj.elimination_work:.2g} per solve)")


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


# -- family resets, families against VMAS, the MAPPO loop (issue: MARL at scale) ----------
RESULTS: dict = {}
"""What the family benchmarks measured, written by ``--json PATH``."""

RESET_FAMILIES = ("train", "heldout", "ood-large", "ood-fast", "directed", "switching",
                  "noisy", "delayed", "uncertain-gain", "compound", "attack-links",
                  "attack-ramp", "byzantine", "nonlinear", "saturated", "train+compound")
"""Every family (``tests/test_fastdraw.py`` checks the list against FAMILIES) and a
mixture; a family that takes the reference path says so."""
FAMILY_BENCH = ("train", "compound")
"""The families of ``bench_families`` (``compound``: every axis at once, the hardest)."""


def _spread(vals) -> str:
    v = np.asarray(vals, dtype=float)
    return f"median {np.median(v):.3g} (min {v.min():.3g}, max {v.max():.3g}, n={v.size})"


def bench_resets(num_envs: int = 256, repeat: int = 3, families=RESET_FAMILIES) -> None:
    """Cost per environment of a family reset of all ``num_envs`` environments of a
    BatchedEnv (what a TorchRL or SB3 auto-reset calls), the compiled path against the
    reference path (``Family.sample`` + ``instantiate`` per environment, the draws the
    compiled path reproduces bitwise), in one process, alternating (target: <= 0.1 ms per
    env for every family)."""
    import lfdo_env.envs.batched as bm

    envs = {}
    for fam in families:
        for fast in (True, False):
            bm.FAST_RESETS = fast
            benv = bm.BatchedEnv("paper", num_envs=num_envs, family=fam, seed=0)
            benv.reset(seeds=0)
            envs[fam, fast] = benv
    bm.FAST_RESETS = True
    times = {k: [] for k in envs}
    for _ in range(repeat):
        for key, benv in envs.items():
            t = time.perf_counter()
            benv.reset_envs(range(num_envs))
            times[key].append((time.perf_counter() - t) / num_envs * 1e3)
    out = RESULTS.setdefault("resets", {})
    for fam in families:
        fast, ref = times[fam, True], times[fam, False]
        compiled = envs[fam, True]._fast is not None
        out[fam] = {"fast_ms": fast, "reference_ms": ref}
        print(f"[resets] family={fam!r}, {num_envs} envs: {np.median(fast):.4f} ms per env "
              f"({_spread(fast)}; target <= 0.1 ms: {'met' if np.median(fast) <= 0.1 else 'MISSED'}"
              f"{'' if compiled else ', not compiled: the reference path'}); reference path "
              f"{np.median(ref):.3f} ms per env; reference / compiled "
              f"{np.median(ref) / np.median(fast):.0f}x")


def _vec_rate(venv, steps: int, rng) -> float:
    """Agent-steps/s of ``steps`` SB3 ``VecEnv`` steps with random actions (finished
    environments reset inside the step, as SB3 needs)."""
    n_slots = venv.num_envs
    dim = venv.action_space.shape[0]
    acts = [rng.uniform(-1, 1, (n_slots, dim)).astype(np.float32) for _ in range(4)]
    venv.reset()
    t = time.perf_counter()
    for k in range(steps):
        venv.step(acts[k % 4])
    return n_slots * steps / (time.perf_counter() - t)


def bench_families(num_envs: int = 1024, steps: int = 200, episode: int = 100,
                   repeat: int = 3, threads: int = 1) -> None:
    """``make_torchrl_env(family=...)`` (100-step episodes: ``duration`` = 100 control
    steps, auto-reset drawing a new scenario) and ``make_vec_env(family=...)`` against
    VMAS navigation (5 agents, ``episode``-step episodes, CPU), ``num_envs`` envs each,
    agent-steps/s: TorchRL ``rollout(steps, break_when_any_done=False)`` from a fresh
    reset for the TorchRL envs and VMAS, ``steps`` random-action ``step`` calls for the
    VecEnv; all in one process, alternating, ``repeat`` repetitions; the ratio to VMAS
    of each repetition is printed with its spread (target >= 4x). Torch runs on
    ``threads`` threads (1: on a shared, loaded machine VMAS on two torch threads ran
    ten times slower than on one, which would flatter the ratio)."""
    import torch

    from lfdo_env import make_torchrl_env

    torch.manual_seed(0)
    default_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    dur = episode * 0.05
    envs = {f"torchrl {f}": make_torchrl_env("paper", num_envs=num_envs, family=f, seed=0,
                                             duration=dur) for f in FAMILY_BENCH}
    vecs = {}
    try:
        from lfdo_env import make_vec_env

        vecs = {f"vec_env {f}": make_vec_env("paper", num_envs=num_envs, family=f, seed=0,
                                             duration=dur) for f in FAMILY_BENCH}
    except ImportError:
        print("[families] stable-baselines3 not installed: no make_vec_env lines")
    try:
        import vmas  # noqa: F401
        from torchrl.envs.libs.vmas import VmasEnv
    except ImportError:
        print("[families] vmas not installed, no side-by-side")
        return
    envs["VMAS navigation"] = VmasEnv("navigation", num_envs=num_envs, n_agents=5,
                                      continuous_actions=True, max_steps=episode,
                                      device="cpu", seed=0)
    rng = np.random.default_rng(0)
    for env in envs.values():
        env.rollout(3, break_when_any_done=False)  # warm-up
    for v in vecs.values():
        _vec_rate(v, 3, rng)
    rates = {k: [] for k in list(envs) + list(vecs)}
    for _ in range(repeat):
        for name, env in envs.items():
            rates[name].append(float(_rollout_rate(env, steps)[0]))
        for name, v in vecs.items():
            rates[name].append(_vec_rate(v, steps, rng))
    vm = np.array(rates["VMAS navigation"])
    out = RESULTS.setdefault("families", {"num_envs": num_envs, "episode": episode,
                                          "rates": rates})
    out["ratios"] = {}
    out["threading_layer"] = _layer()
    for name, r in rates.items():
        line = (f"[families] {name} ({num_envs} envs x 5 agents, {episode}-step episodes): "
                f"{np.median(r) / 1e6:.3f} M agent-steps/s ({_spread(np.array(r) / 1e6)})")
        if name != "VMAS navigation":
            ratio = np.array(r) / vm  # per repetition, measured side by side
            out["ratios"][name] = ratio.tolist()
            line += (f"; / VMAS {_spread(ratio)} (target >= 4: "
                     f"{'met' if np.median(ratio) >= 4 else 'MISSED'})")
        print(line)
    torch.set_num_threads(default_threads)
    from lfdo_env.core import kernel as kn

    print(f"[families] torch threads {threads}; our batches on {kn.threads()} numba threads "
          f"({_layer()} layer; workqueue where TBB is not installed: pip install -e "
          f"'.[fast]'); load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


class _EnvClock:
    """Seconds spent inside an env's ``_step`` and ``_reset`` (TorchRL's hooks: the
    simulation and the building of its output)."""

    def __init__(self, env):
        self.seconds = 0.0
        for hook in ("_step", "_reset"):
            setattr(env, hook, self._timed(getattr(env, hook)))

    def _timed(self, fn):
        def run(*args, **kwargs):
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t
        return run


def _mappo(env, frames: int, frames_per_batch: int, epochs: int = 2,
           minibatch: int = 1000) -> dict:
    """TorchRL's multi-agent PPO tutorial loop (MAPPO: shared-parameter MultiAgentMLP
    policy with a TanhNormal head, centralised MultiAgentMLP critic, GAE, ClipPPOLoss,
    SyncDataCollector) for ``frames`` frames on ``env``; wall seconds in all and inside
    the env's step/reset."""
    import torch
    from tensordict.nn import TensorDictModule
    from tensordict.nn.distributions import NormalParamExtractor
    from torch import nn
    try:  # TorchRL 0.15 renamed it
        from torchrl.collectors import Collector as SyncDataCollector
    except ImportError:
        from torchrl.collectors import SyncDataCollector
    from torchrl.data.replay_buffers import ReplayBuffer
    from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
    from torchrl.data.replay_buffers.storages import LazyTensorStorage
    from torchrl.envs import RewardSum, TransformedEnv
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    torch.manual_seed(0)
    env.rollout(3, break_when_any_done=False)  # warm-up: numba's cache loads, first calls
    clock = _EnvClock(env)
    group = next(iter(env.group_map))
    n = len(env.group_map[group])
    env = TransformedEnv(env, RewardSum(in_keys=[env.reward_key], out_keys=[(group, "r")]))
    obs_dim = env.observation_spec[group, "observation"].shape[-1]
    act_spec = env.full_action_spec[env.action_key]
    act_dim = act_spec.shape[-1]
    policy_net = nn.Sequential(
        MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=2 * act_dim, n_agents=n,
                      centralised=False, share_params=True, depth=2, num_cells=64,
                      activation_class=nn.Tanh),
        NormalParamExtractor())
    module = TensorDictModule(policy_net, in_keys=[(group, "observation")],
                              out_keys=[(group, "loc"), (group, "scale")])
    low, high = act_spec.space.low, act_spec.space.high
    policy = ProbabilisticActor(module=module, spec=act_spec, in_keys=[(group, "loc"),
                                (group, "scale")], out_keys=[env.action_key],
                                distribution_class=TanhNormal,
                                distribution_kwargs={"low": low, "high": high},
                                return_log_prob=True, log_prob_key=(group, "sample_log_prob"))
    critic = TensorDictModule(
        MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=1, n_agents=n, centralised=True,
                      share_params=True, depth=2, num_cells=64, activation_class=nn.Tanh),
        in_keys=[(group, "observation")], out_keys=[(group, "state_value")])
    collector = SyncDataCollector(env, policy, frames_per_batch=frames_per_batch,
                                  total_frames=frames, device="cpu")
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames_per_batch, device="cpu"),
                          sampler=SamplerWithoutReplacement(), batch_size=minibatch)
    loss = ClipPPOLoss(actor_network=policy, critic_network=critic, clip_epsilon=0.2,
                       entropy_coeff=1e-4, normalize_advantage=False)
    loss.set_keys(reward=env.reward_key, action=env.action_key,
                  sample_log_prob=(group, "sample_log_prob"), value=(group, "state_value"),
                  done=(group, "done"), terminated=(group, "terminated"))
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.9)
    gae = loss.value_estimator
    optim = torch.optim.Adam(loss.parameters(), 3e-4)
    t0 = time.perf_counter()
    done = 0
    for data in collector:
        for key in ("done", "terminated"):  # the tutorial: flags expanded to the agents
            flag = data.get(("next", key))
            data.set(("next", group, key),
                     flag.unsqueeze(-1).expand(data.get_item_shape(("next", env.reward_key))))
        with torch.no_grad():
            gae(data, params=loss.critic_network_params,
                target_params=loss.target_critic_network_params)
        buffer.extend(data.reshape(-1))
        for _ in range(epochs):
            for _ in range(frames_per_batch // minibatch):
                sub = buffer.sample()
                vals = loss(sub)
                total = vals["loss_objective"] + vals["loss_critic"] + vals["loss_entropy"]
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
                optim.step()
                optim.zero_grad()
        collector.update_policy_weights_()
        done += data.numel()
    wall = time.perf_counter() - t0
    collector.shutdown()
    return {"wall_s": wall, "env_s": clock.seconds, "frames": done}


def bench_marl(num_envs: int = 60, frames: int = 24_000, episode: int = 100,
               repeat: int = 2) -> None:
    """The MAPPO loop of TorchRL's multi-agent PPO tutorial (:func:`_mappo`) for a fixed
    frame budget (``num_envs`` x ``episode`` frames per batch) on ``make_torchrl_env(
    family="train")`` and on VMAS navigation (5 agents), ``episode``-step episodes each;
    prints the env's share of the wall time (inside its step/reset over all; ours should
    be at most VMAS's); the two alternate, ``repeat`` times, on fresh envs."""
    import torch

    from lfdo_env import make_torchrl_env

    torch.set_num_threads(1)  # see bench_families: a loaded machine punishes torch threads
    fpb = num_envs * episode
    runs = {"ours, family train": lambda: make_torchrl_env(
        "paper", num_envs=num_envs, family="train", seed=0, duration=episode * 0.05)}
    try:
        import vmas  # noqa: F401
        from torchrl.envs.libs.vmas import VmasEnv

        runs["VMAS navigation"] = lambda: VmasEnv("navigation", num_envs=num_envs, n_agents=5,
                                                  continuous_actions=True, max_steps=episode,
                                                  device="cpu", seed=0)
    except ImportError:
        print("[marl] vmas not installed, no side-by-side")
    out = RESULTS.setdefault("marl", {"frames": frames, "num_envs": num_envs})
    for _ in range(repeat):
        for name, make in runs.items():
            r = _mappo(make(), frames, fpb)
            share = r["env_s"] / r["wall_s"]
            out.setdefault(name, []).append({**r, "env_share": share})
            print(f"[marl] {name}: MAPPO {r['frames']} frames ({num_envs} envs x {episode} "
                  f"steps per batch) in {r['wall_s']:.1f} s, {r['frames'] / r['wall_s']:.0f} "
                  f"frames/s; env step/reset {r['env_s']:.1f} s = {100 * share:.0f}% of the "
                  "wall time")
    if len(runs) == 2:
        a = np.median([r["env_share"] for r in out["ours, family train"]])
        b = np.median([r["env_share"] for r in out["VMAS navigation"]])
        print(f"[marl] median env share ours {100 * a:.0f}%, VMAS {100 * b:.0f}%: ours / VMAS "
              f"{a / b:.2f} (target <= 1: {'met' if a <= b else 'MISSED'}); load average "
              f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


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
                        default=["cold", "core", "axes", "theory", "env", "ppo", "torchrl",
                                 "resets", "families", "marl"])
    parser.add_argument("--json", default=None, metavar="PATH",
                        help="resets, families, marl: write what they measured to PATH")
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
    if "resets" in args.parts:
        bench_resets()
    if "families" in args.parts:
        bench_families()
    if "marl" in args.parts:
        bench_marl()
    if "eval" in args.parts:
        bench_eval(args.n_seeds)
    if "followers" in args.parts:
        bench_followers()
    if args.json and RESULTS:
        import json

        Path(args.json).write_text(json.dumps(RESULTS, indent=1) + "\n")


# -- render: rgb_array frames (self-contained; `python benchmarks/benchmark.py render`) --------
def bench_render(repeats: int = 3, frames: int = 30) -> None:
    """ms per rgb_array frame: the NumPy raster (what every env's rgb_array render draws
    now) against matplotlib's full Agg redraw of the same picture (the human-mode figure,
    what rgb_array drew before), on one episode at 1, 500 and 2000 recorded steps, and
    the TorchRL env's render() after a 2000-step rollout of 64 envs."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from lfdo_env import make_env, make_torchrl_env
    from lfdo_env.envs.parallel import draw

    def per_frame(fn, n):
        best = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            best.append(1e3 * (time.perf_counter() - t0) / n)
        return np.median(best), min(best), max(best)

    for dim in (1, 2):
        env = make_env("paper", dim=dim, family="train", render_mode="rgb_array")
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        for _ in range(2000):
            env.step({a: rng.uniform(-0.2, 0.2, dim) for a in env.agents})
        hist = env._history
        fig = Figure(figsize=(6, 4), dpi=80)
        FigureCanvasAgg(fig)

        def mpl(env=env, fig=fig):
            draw(env, fig)
            fig.canvas.draw()
            return np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()

        for steps in (1, 500, 2000):
            env._history = hist[:steps]
            r = per_frame(env.render, frames)
            m = per_frame(mpl, max(3, frames // 10))
            print(f"render dim {dim}, {steps:4d} steps: raster {r[0]:6.2f} ms/frame "
                  f"[{r[1]:.2f}-{r[2]:.2f}], matplotlib Agg {m[0]:6.1f} ms/frame "
                  f"[{m[1]:.1f}-{m[2]:.1f}], ratio {m[0] / r[0]:.0f}x")
        env._history = hist
    tenv = make_torchrl_env("paper", num_envs=64, dim=2, family="train", seed=0)
    tenv.rollout(2000, break_when_any_done=False)
    r = per_frame(tenv.render, frames)
    print(f"render TorchRL env (64 envs, env 0 after 2000 steps): {r[0]:.2f} ms/frame "
          f"[{r[1]:.2f}-{r[2]:.2f}] (target <= 20 ms); load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    if sys.argv[1:] == ["render"]:
        bench_render()
    else:
        main()
