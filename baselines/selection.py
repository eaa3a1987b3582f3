"""Model selection on validation seeds, and learning curves, for ``lfdo-train`` runs.

A run directory (``lfdo-train --out OUT``) holds checkpoints
``OUT/checkpoints/ckpt_<steps>_steps.zip`` (each with its ``.json``) and the final
``OUT/model.zip`` (with ``config.json``). :func:`score_run` plays every one of them, and
the zero residual (the run's base controller alone: the same env with action 0), on the
same validation episodes, and scores each by the benchmark's main metric, ``rms_error``
(:data:`lfdo_env.metrics.METRICS`), as the paired ratio of means ``mean(rms_policy) /
mean(rms_base)`` with its 95% paired bootstrap interval (lfdo-eval's
:func:`~lfdo_env.baselines.evaluation.stats.paired`). :func:`select` picks the candidate
with the lowest geometric mean of that ratio over the families (the zero residual, ratio
1.0 at steps 0, is a candidate) and writes ``OUT/validation.csv`` and
``OUT/validation.json``; :func:`learning_curves` draws the ratio against follower-steps
for several runs (independent training pipelines).

**The episodes.** Episode ``k`` of family ``F`` is what ``make_env(scenario,
family=F, **run options).reset(seed=seeds[k])`` plays, with ``seeds`` the validation
seeds :data:`~lfdo_env.envs.families.VALIDATION_SEEDS` (never the sealed ``TEST_SEEDS``:
:func:`~lfdo_env.envs.families.refuse_test_seeds`): the family draw, then the
instance's random parts, from one RNG, exactly as lfdo-eval plays an episode
(:func:`lfdo_env.baselines.evaluation.jobs.episode_seed`; for the ``train`` family its
``--split dev`` episode ``k`` is this one). The env is the run's training env (its
``env_kwargs``: base scenario, order, dim, duration, base controller and gains, the
policy's interface) with the family replaced by ``F``; for a run trained on the paper's
scenario at its duration that is lfdo-eval's env too. The episodes are rolled in
batches (:class:`~lfdo_env.envs.batched.BatchedEnv`, environment ``e`` reset with its
own seed; one policy call per step for the whole batch) and recorded as lfdo-eval
records them, so every per-episode value equals lfdo-eval's (tested). The base is
rolled once per family on the same seeds and reused for every checkpoint: base and
policy are paired episode by episode.

    python -m lfdo_env.baselines.selection runs/seed0 runs/seed1 --episodes 32 \\
        --curves runs/curves.png

Nothing here reads ``TEST_SEEDS``; ``lfdo-eval --split test`` scores the selected model.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import math
import re
import sys
import warnings
from pathlib import Path

import numpy as np

from lfdo_env.checkpoints import (
    LearnedPolicy,
    atomic_write_bytes,
    atomic_write_text,
    config_path,
    load_sb3,
    read_config,
)
from lfdo_env.envs.batched import BatchedEnv
from lfdo_env.envs.families import DEV_SEEDS, VALIDATION_SEEDS, get_family, refuse_test_seeds
from lfdo_env.errors import ConfigError, check_int
from lfdo_env.metrics import get_metric, metric_values

from .evaluation import rollout
from .evaluation.stats import BOOTSTRAP_REPS, paired

METRIC = get_metric("rms_error").name
"""The score of an episode: the benchmark's main metric (lfdo-eval's ``rms_error``)."""

N_EPISODES = 32
"""Validation episodes per family and candidate (:func:`score_run`'s default)."""

BATCH = 64
"""Most episodes rolled in one batch (the recording holds every step of each)."""

CSV_NAME, JSON_NAME = "validation.csv", "validation.json"
"""What :func:`select` writes in the run directory."""

COLUMNS = ("steps", "checkpoint", "family", "ratio", "ci_low", "ci_high", "episodes",
           "mean_rms", "base_mean_rms", "diverged", "base_diverged", "sha1")
"""The columns of ``validation.csv`` (one row per candidate and family): the keys of
:func:`score_run`'s rows."""

RULE = ("lowest geometric mean over the families of the paired ratio mean(rms_error) / "
        "mean(rms_error of the base) on the validation episodes, among the checkpoints, the "
        "final model and the zero residual (ratio 1.0 at steps 0) that diverge on no more "
        "episodes of any family than the base; ties go to the fewest steps")
"""The selection rule, as :func:`select` states it in ``validation.json``."""

_CKPT = re.compile(r"ckpt_(\d+)_steps\.zip")


# -- the run --------------------------------------------------------------------------------
def _run(run_dir) -> Path:
    run = Path(run_dir)
    if not run.is_dir():
        raise ConfigError(f"run_dir: no run directory at {str(run)!r} (lfdo-train --out "
                          "writes one)")
    return run


def candidates(run_dir) -> list:
    """``[(steps, zip path), ...]`` of a run: every checkpoint
    ``checkpoints/ckpt_<steps>_steps.zip`` and the final ``model.zip`` (its config's
    ``follower_steps``), by steps (the final model after a checkpoint of the same steps).
    A ConfigError naming ``run_dir`` when the directory is missing or holds no model."""
    run = _run(run_dir)
    found = []
    for z in (run / "checkpoints").glob("ckpt_*_steps.zip"):
        m = _CKPT.fullmatch(z.name)
        if m:
            found.append((int(m.group(1)), 0, z))
    final = run / "model.zip"
    if final.is_file():
        found.append((_steps(final), 1, final))
    if not found:
        raise ConfigError(f"run_dir: {str(run)!r} has no checkpoints (checkpoints/"
                          "ckpt_<steps>_steps.zip) and no model.zip: not an lfdo-train run "
                          "directory, or one that saved nothing yet")
    return [(s, z) for s, _, z in sorted(found)]


def _steps(model: Path) -> int:
    """The follower-steps of a model: its config's ``follower_steps``."""
    cfg = _config(model)
    steps = cfg.get("follower_steps")
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise ConfigError(f"run_dir: {str(config_path(model))!r} records no follower_steps")
    return steps


def _config(model: Path) -> dict:
    """The checked config beside ``model`` (``use="training"``: a run may record its base
    controller's gains k, l, tau, which its validation env applies)."""
    cfg = config_path(model)
    if not cfg.is_file():
        raise ConfigError(f"run_dir: no config beside {str(model)!r} (expected {str(cfg)!r}, "
                          "written by lfdo-train)")
    return read_config(cfg, use="training")


def run_config(run_dir) -> dict:
    """The config of a run: ``config.json``, else the latest checkpoint's (a run still
    training)."""
    return _config(candidates(run_dir)[-1][1])


def load_candidate(path) -> LearnedPolicy:
    """The :class:`~lfdo_env.checkpoints.LearnedPolicy` of a checkpoint or ``model.zip``
    (loaded without unpickling, :func:`~lfdo_env.checkpoints.load_sb3`)."""
    path = Path(path)
    config = _config(path)
    return LearnedPolicy(load_sb3(path, config), config, path)


def families_of(run_dir_or_config, families=None) -> list:
    """The families to score: ``families`` (names, a comma-separated string; a mixture
    ``a+b`` counts as its members), else the run's training family's members. A
    ConfigError naming ``families`` for an unknown name or a run on a fixed scenario."""
    if families is None:
        cfg = run_dir_or_config if isinstance(run_dir_or_config, dict) \
            else run_config(run_dir_or_config)
        families = cfg["env_kwargs"].get("family")
        if families is None:
            raise ConfigError("families: the run trained on a fixed scenario (no family); "
                              "name the families to score")
    names = families.split(",") if isinstance(families, str) else list(families)
    out = []
    for name in names:
        try:
            fam = get_family(name.strip() if isinstance(name, str) else name)
        except ConfigError as exc:
            raise ConfigError(f"families: {str(exc).removeprefix('family: ')}") from None
        for f in getattr(fam, "members", (fam,)):
            if f.name not in out:
                out.append(f.name)
    if not out:
        raise ConfigError("families: expected at least one family name")
    return out


def validation_seeds(n_episodes: int = N_EPISODES, seeds=VALIDATION_SEEDS) -> list:
    """The reset seeds of the episodes: the first ``n_episodes`` of ``seeds``. A
    ConfigError naming ``n_episodes`` when there are fewer, naming ``seeds`` when one lies
    in the sealed test split."""
    n = check_int("n_episodes", n_episodes, 1)
    if len(seeds) < n:
        raise ConfigError(f"n_episodes: {n} episodes need {n} seeds; seeds has {len(seeds)}")
    used = seeds[:n]
    refuse_test_seeds("seeds", used)
    return [check_int("seeds", s, 0) for s in used]


def describe_seeds(seeds) -> str:
    """``"VALIDATION_SEEDS[a:b]"`` (or ``DEV_SEEDS``) for a contiguous run of those seeds,
    else the list."""
    s = [int(x) for x in seeds]
    for name, r in (("VALIDATION_SEEDS", VALIDATION_SEEDS), ("DEV_SEEDS", DEV_SEEDS)):
        if s and s == list(range(s[0], s[0] + len(s))) and s[0] in r and s[-1] in r:
            a = s[0] - r.start
            return f"{name}[{a}:{a + len(s)}]"
    return json.dumps(s)


def _check_training_seeds(config: dict, seeds: list) -> None:
    """Warn when the run's own environments were seeded with one of ``seeds`` (its VecEnv
    seeds environment ``e`` with ``seed + e * N``, N its family's followers): their first
    training episodes would be validation episodes."""
    args = config.get("args") or {}
    seed, envs = args.get("seed"), args.get("num_envs")
    family = config["env_kwargs"].get("family")
    if isinstance(seed, int) and isinstance(envs, int) and family is not None:
        n = get_family(family).n_followers
        trained = range(seed, seed + max(1, envs) * n)
        hit = [s for s in seeds if s in trained]
        if hit:
            warnings.warn(f"seeds: the run's environments were seeded from [{trained.start}, "
                          f"{trained.stop}), which holds validation seed {hit[0]}: its first "
                          "training episodes are validation episodes", stacklevel=3)


# -- the episodes ---------------------------------------------------------------------------
def env_options(config: dict, family: str, base: bool = False) -> dict:
    """The :class:`~lfdo_env.envs.batched.BatchedEnv` options of a run's validation env on
    ``family``: its training ``env_kwargs`` with ``family`` replaced. ``base``: the env of
    the zero residual (``control="residual"``, so that action 0 is the base controller
    alone also for a direct-mode run)."""
    kw = {**config["env_kwargs"], "family": family}
    if base:
        kw["control"] = "residual"
    return kw


class Episodes:
    """The validation episodes of one run: per (env options, family) a batched env that
    plays them, and the base's scores per family, rolled once and reused."""

    def __init__(self, seeds: list):
        self.seeds = list(seeds)
        self._envs: dict = {}
        self._base: dict = {}

    def env(self, kw: dict, size: int) -> BatchedEnv:
        key = (repr(sorted(kw.items())), size)
        if key not in self._envs:
            scenario = kw.get("scenario", "paper")
            rest = {k: v for k, v in kw.items() if k != "scenario"}
            try:
                self._envs[key] = BatchedEnv(scenario, num_envs=size, **rest)
            except ConfigError as exc:
                raise ConfigError(f"families: {kw['family']!r} on this run's env: {exc}") \
                    from None
        return self._envs[key]

    def scores(self, kw: dict, policy) -> tuple:
        """``(rms, diverged)`` per episode (arrays in seed order) of ``policy`` (None: the
        zero residual) in the env of options ``kw``."""
        rms, div = [], []
        for k0 in range(0, len(self.seeds), BATCH):
            seeds = self.seeds[k0:k0 + BATCH]
            r, d = roll(self.env(kw, len(seeds)), policy, seeds)
            rms.append(r)
            div.append(d)
        return np.concatenate(rms), np.concatenate(div)

    def base(self, config: dict, family: str) -> tuple:
        """The zero residual's :meth:`scores` on ``family`` (cached)."""
        kw = env_options(config, family, base=True)
        key = repr(sorted(kw.items()))
        if key not in self._base:
            self._base[key] = self.scores(kw, None)
        return self._base[key]


def roll(env: BatchedEnv, policy, seeds) -> tuple:
    """``(rms_error, diverged)`` per episode: environment ``e`` of ``env`` reset with
    ``seeds[e]`` (the episode of ``make_env(...).reset(seed=seeds[e])``) and stepped with
    ``policy``'s actions (None: zeros), one policy call per step for every environment,
    on float32 observations (what the PettingZoo env gives a policy). Recorded as
    lfdo-eval records a batch (its ``rollout`` recording), so an episode that diverges
    stops where lfdo-eval's does; ``rms_error`` is :data:`lfdo_env.metrics.METRICS`'."""
    obs = env.reset(seeds=[int(s) for s in seeds])
    b = env.batch
    E = env.E
    n_steps = int(env.n_steps.max())
    # lfdo-eval's recording of a batch's slots: the Trajectory its rows are computed from
    rec = rollout._Recording(b, n_steps + 1)
    alive = np.ones(E, bool)
    zero = np.zeros((E, env.n, env.dim))
    for k in range(n_steps):
        if policy is None:
            actions = zero
        else:
            o32 = obs.astype(np.float32)
            actions = np.asarray(policy(o32.reshape(-1, o32.shape[-1])),
                                 dtype=np.float64).reshape(E, env.n, env.dim)
            actions[~alive] = 0.0
        obs, _, terminated, _ = env.step(actions)
        rec.snap(k + 1)
        newly = terminated & alive
        if newly.any():
            rec.end(newly, k)
            alive &= ~newly
        if not alive.any():
            break
    rms = np.array([metric_values(rec.trajectory(e), (METRIC,))[METRIC] for e in range(E)],
                   dtype=float)
    return rms, rec.diverged.copy()


def compare(rms: np.ndarray, base: np.ndarray) -> dict:
    """The paired ratio of means ``mean(rms) / mean(base)`` over the episodes where the
    base's score is finite, with its 95% paired bootstrap interval (lfdo-eval's
    :func:`~lfdo_env.baselines.evaluation.stats.paired`: the same episodes drawn for both,
    fixed seed); ``inf`` when a policy's score is not finite."""
    ok = np.isfinite(base)
    a, b = rms[ok], base[ok]
    if not ok.any():
        return {"ratio": math.nan, "ci_low": math.nan, "ci_high": math.nan, "episodes": 0}
    if not np.isfinite(a).all():
        return {"ratio": math.inf, "ci_low": math.inf, "ci_high": math.inf,
                "episodes": int(ok.sum())}
    got = paired(a[None, :, None], b[None, :, None], BOOTSTRAP_REPS)[0]
    return {"ratio": got["ratio"], "ci_low": got["ci_low"], "ci_high": got["ci_high"],
            "episodes": int(got["n"])}


def _sha1(path: Path) -> str:
    return hashlib.sha1(path.read_bytes()).hexdigest()[:16]


def _progress(total: int, desc: str, enabled: bool):
    """A tqdm bar (the sb3 extra), else one line per update on stderr; None: silent."""
    if not enabled:
        return None
    try:
        from tqdm.auto import tqdm  # the sb3 extra's; a line per update without it
    except ImportError:
        class _Lines:
            def __init__(self):
                self.n = 0

            def update(self, k=1):
                self.n += k
                print(f"{desc}: {self.n}/{total}", file=sys.stderr, flush=True)

            def set_postfix_str(self, s):
                pass

            def close(self):
                pass

        return _Lines()
    return tqdm(total=total, desc=desc, unit="score", file=sys.stderr, leave=True)


def score_run(run_dir, families=None, n_episodes: int = N_EPISODES, seeds=VALIDATION_SEEDS,
              *, progress: bool = False) -> list:
    """Score every checkpoint of a run and its final ``model.zip`` on validation episodes.

    Per candidate and family (``families``: :func:`families_of`; default the run's
    training family, a mixture's members each), ``n_episodes`` episodes (reset seeds the
    first ``n_episodes`` of ``seeds``, default :data:`VALIDATION_SEEDS`; sealed test
    seeds are refused) of the candidate and of the zero residual (the base controller
    alone, rolled once per family) on the same episodes. Returns one row per candidate
    and family (:data:`COLUMNS`): ``steps`` (follower-steps), ``checkpoint`` (the zip's
    path relative to the run), ``family``, ``ratio`` = ``mean(rms_error) / mean(rms_error
    of the base)`` with its 95% paired bootstrap interval ``ci_low``/``ci_high``
    (:func:`compare`), ``episodes``, the two means, the diverged episode counts and the
    zip's ``sha1`` (its first 16 hex digits). ``progress``: a progress bar on stderr."""
    run = _run(run_dir)
    cands = candidates(run)
    config = run_config(run)
    fams = families_of(config, families)
    used = validation_seeds(n_episodes, seeds)
    _check_training_seeds(config, used)
    ep = Episodes(used)
    bar = _progress(len(cands) * len(fams), run.name or str(run), progress)
    rows = []
    try:
        for steps, path in cands:
            policy = load_candidate(path)
            rel = path.relative_to(run).as_posix()
            digest = _sha1(path)
            for fam in fams:
                base_rms, base_div = ep.base(policy.config, fam)
                rms, div = ep.scores(env_options(policy.config, fam), policy)
                row = {"steps": steps, "checkpoint": rel, "family": fam,
                       **compare(rms, base_rms),
                       "mean_rms": float(np.mean(rms)), "base_mean_rms": float(np.mean(base_rms)),
                       "diverged": int(div.sum()), "base_diverged": int(base_div.sum()),
                       "sha1": digest}
                rows.append({c: row[c] for c in COLUMNS})
                if bar is not None:
                    bar.set_postfix_str(f"{rel} {fam}: {row['ratio']:.3f}")
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return rows


# -- the selection --------------------------------------------------------------------------
def geomean(values) -> float:
    """The geometric mean of positive ratios (``inf`` if one is ``inf``; NaN if one is)."""
    v = np.asarray(list(values), dtype=float)
    if np.isnan(v).any():
        return math.nan
    if np.isinf(v).any():
        return math.inf
    return float(np.exp(np.mean(np.log(v))))


def pick(rows: list, families: list) -> dict:
    """The selected candidate of scored ``rows`` (:data:`RULE`): ``{"checkpoint" (None for
    the zero residual), "steps", "ratio": {family: ratio}, "ci": {family: [low, high]},
    "geomean"}``. A candidate lacking a family's row is not eligible."""
    by: dict = {}
    for r in rows:
        by.setdefault((int(r["steps"]), r["checkpoint"]), {})[r["family"]] = r
    best = {"checkpoint": None, "steps": 0, "ratio": {f: 1.0 for f in families},
            "ci": {f: [1.0, 1.0] for f in families}, "geomean": 1.0}
    key_best = (1.0, 0, 0)
    for order, ((steps, ckpt), fam_rows) in enumerate(sorted(by.items())):
        if any(f not in fam_rows for f in families):
            continue
        rs = [fam_rows[f] for f in families]
        if any(int(r["diverged"]) > int(r["base_diverged"]) for r in rs):
            continue
        g = geomean(float(r["ratio"]) for r in rs)
        if not math.isfinite(g):
            continue
        key = (g, steps, order + 1)
        if key < key_best:
            key_best = key
            best = {"checkpoint": ckpt, "steps": steps,
                    "ratio": {f: float(fam_rows[f]["ratio"]) for f in families},
                    "ci": {f: [float(fam_rows[f]["ci_low"]), float(fam_rows[f]["ci_high"])]
                           for f in families},
                    "geomean": g}
    return best


def write_csv(path, rows: list) -> None:
    """``validation.csv``: :data:`COLUMNS`, floats at full precision (atomic)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({c: (repr(float(r[c])) if isinstance(r[c], float) else r[c])
                    for c in COLUMNS})
    atomic_write_text(Path(path), buf.getvalue())


_INT = ("steps", "episodes", "diverged", "base_diverged")
_FLOAT = ("ratio", "ci_low", "ci_high", "mean_rms", "base_mean_rms")


def read_csv(path) -> list:
    """The rows of a ``validation.csv`` (:func:`write_csv`), typed as :func:`score_run`'s."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if rows and set(rows[0]) != set(COLUMNS):
        raise ConfigError(f"run_dir: {str(path)!r} does not have the columns {list(COLUMNS)}")
    for r in rows:
        for c in _INT:
            r[c] = int(r[c])
        for c in _FLOAT:
            r[c] = float(r[c])
    return rows


def _cached(run: Path, families: list, seeds: list, n_episodes: int) -> list | None:
    """The rows of the run's ``validation.csv`` when they score exactly what would be
    scored now (the same seeds, episodes and families, and every candidate with the same
    zip contents); else None."""
    try:
        meta = json.loads((run / JSON_NAME).read_text())
        rows = read_csv(run / CSV_NAME)
    except (OSError, ValueError, KeyError, ConfigError):
        return None
    if (meta.get("seeds"), meta.get("n_episodes"), meta.get("families")) != \
            (describe_seeds(seeds), n_episodes, families):
        return None
    want = {(p.relative_to(run).as_posix(), _sha1(p), f)
            for _, p in candidates(run) for f in families}
    have = {(r["checkpoint"], r["sha1"], r["family"]) for r in rows}
    return rows if have == want and len(rows) == len(want) else None


def select(run_dir, families=None, n_episodes: int = N_EPISODES, seeds=VALIDATION_SEEDS, *,
           rescore: bool = False, progress: bool = False) -> dict:
    """Select a run's model on validation episodes and write ``OUT/validation.csv`` (every
    row of :func:`score_run`) and ``OUT/validation.json`` (the returned dict).

    The scores come from the run's ``validation.csv`` when it scored exactly these
    candidates (same zip contents), seeds, episodes and families, else from
    :func:`score_run` (``rescore``: always). The pick is :func:`pick` (:data:`RULE`).
    Returns ``{"run", "metric", "base", "seeds" ("VALIDATION_SEEDS[a:b]"), "n_episodes",
    "families", "candidates", "best": {"checkpoint" (relative to the run; None for the
    zero residual), "steps", "ratio" and "ci" per family, "geomean"}, "better_than_base"
    (a checkpoint was picked: geomean below 1), "significant" (and every family's
    ``ci_high`` below 1.0), "rule"}``."""
    run = _run(run_dir)
    config = run_config(run)
    fams = families_of(config, families)
    used = validation_seeds(n_episodes, seeds)
    n = len(used)
    rows = None if rescore else _cached(run, fams, used, n)
    if rows is None:
        rows = score_run(run, fams, n, used, progress=progress)
    best = pick(rows, fams)
    better = best["checkpoint"] is not None and best["geomean"] < 1.0
    out = {"run": str(run), "metric": METRIC,
           "base": config["env_kwargs"].get("controller", "reference"),
           "seeds": describe_seeds(used), "n_episodes": n, "families": fams,
           "candidates": len({r["checkpoint"] for r in rows}), "best": best,
           "better_than_base": bool(better),
           "significant": bool(better and all(best["ci"][f][1] < 1.0 for f in fams)),
           "rule": RULE}
    write_csv(run / CSV_NAME, rows)
    atomic_write_text(run / JSON_NAME, json.dumps(out, indent=1) + "\n")
    return out


# -- the learning curves --------------------------------------------------------------------
def curve_table(run_dirs) -> list:
    """Per family and follower-steps, the paired ratio to the base over the runs
    (``validation.csv`` of each; runs are independent pipelines): ``{"family", "steps",
    "median", "low", "high", "q25", "q75", "runs"}``, with the zero residual's 1.0 at steps
    0. Where the runs' checkpoints differ, each run's curve is interpolated (in log ratio)
    at the others' steps inside its own range. Several rows of one run at one steps (the
    last checkpoint and the final model) count once (their geometric mean)."""
    per_run = []
    for d in run_dirs:
        path = Path(d) / CSV_NAME
        if not path.is_file():
            raise ConfigError(f"run_dirs: {str(path)!r} is missing; score the run first "
                              "(python -m lfdo_env.baselines.selection RUN_DIR)")
        curves: dict = {}
        for r in read_csv(path):
            curves.setdefault(r["family"], {}).setdefault(r["steps"], []).append(r["ratio"])
        per_run.append({f: {0: 1.0, **{s: geomean(v) for s, v in c.items()}}
                        for f, c in curves.items()})
    if not per_run:
        raise ConfigError("run_dirs: expected at least one run directory")
    families = []
    for c in per_run:
        families += [f for f in c if f not in families]
    out = []
    for fam in families:
        curves = [c[fam] for c in per_run if fam in c]
        grid = sorted({s for c in curves for s in c})
        vals = np.full((len(curves), len(grid)), np.nan)
        for i, c in enumerate(curves):
            xs = np.array(sorted(c), dtype=float)
            ys = np.log(np.array([c[s] for s in sorted(c)], dtype=float))
            inside = (np.array(grid) >= xs[0]) & (np.array(grid) <= xs[-1])
            vals[i, inside] = np.exp(np.interp(np.array(grid, dtype=float)[inside], xs, ys))
        for j, s in enumerate(grid):
            v = vals[:, j][np.isfinite(vals[:, j])]
            if not len(v):
                continue
            out.append({"family": fam, "steps": int(s), "median": float(np.median(v)),
                        "low": float(v.min()), "high": float(v.max()),
                        "q25": float(np.percentile(v, 25)), "q75": float(np.percentile(v, 75)),
                        "runs": int(len(v))})
    return out


def learning_curves_csv(run_dirs, path_csv) -> list:
    """Write :func:`curve_table` of ``run_dirs`` to ``path_csv``; returns its rows."""
    rows = curve_table(run_dirs)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=("family", "steps", "median", "low", "high", "q25",
                                        "q75", "runs"), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    Path(path_csv).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(Path(path_csv), buf.getvalue())
    return rows


def learning_curves(run_dirs, path_png, title: str | None = None, band: str = "range"):
    """The learning curves of ``run_dirs`` (their ``validation.csv``), written to
    ``path_png``; returns the :class:`matplotlib.figure.Figure` (no pyplot state).

    One panel per family: x follower-steps, y the paired ratio of mean RMS error to the
    base (the zero residual, dashed at 1.0; below it the policy tracks better), the
    median over the runs as a line and, shaded, their min-max (``band="range"``) or
    interquartile range (``band="iqr"``); a panel on log y when its values span more than
    10x. The legend sits below the panels."""
    if band not in ("range", "iqr"):
        raise ConfigError(f"band: expected 'range' or 'iqr', got {band!r}")
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # the plot extra
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    rows = curve_table(run_dirs)
    families = list(dict.fromkeys(r["family"] for r in rows))
    bases = set()
    for d in run_dirs:
        try:
            bases.add(json.loads((Path(d) / JSON_NAME).read_text())["base"])
        except (OSError, ValueError, KeyError):
            pass
    base = bases.pop() if len(bases) == 1 else "base"
    lo_key, hi_key = ("low", "high") if band == "range" else ("q25", "q75")

    def is_log(fr: list) -> bool:  # this panel's values span more than 10x
        finite = [v for v in [1.0] + [r[k] for r in fr for k in ("median", lo_key, hi_key)]
                  if math.isfinite(v) and v > 0]
        return max(finite) / min(finite) > 10.0

    ncols = min(len(families), 3)
    nrows = -(-len(families) // ncols)
    fig = Figure(figsize=(4.4 * ncols, 3.4 * nrows + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    n_runs = len(run_dirs)
    for k, fam in enumerate(families):
        ax = axes[k // ncols][k % ncols]
        fr = [r for r in rows if r["family"] == fam]
        x = [r["steps"] for r in fr]
        ax.axhline(1.0, color="0.3", ls="--", lw=1.2, zorder=2)
        ax.fill_between(x, [r[lo_key] for r in fr], [r[hi_key] for r in fr], color="C0",
                        alpha=0.25, lw=0, zorder=1)
        ax.plot(x, [r["median"] for r in fr], color="C0", lw=2.0, marker="o", ms=3.5,
                zorder=3)
        if is_log(fr):  # per panel, with plain tick labels (0.5, 1, 100)
            from matplotlib.ticker import FuncFormatter, NullFormatter

            ax.set_yscale("log")
            ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            ax.yaxis.set_minor_formatter(NullFormatter())
        ax.set_title(fam, fontsize=12)
        ax.set_xlabel("follower-steps", fontsize=11)
        if k % ncols == 0 and len(base) <= 16:
            ax.set_ylabel(f"RMS error / {base} (paired)", fontsize=11)
        elif k % ncols == 0:  # a long base name on a line of its own, so that it fits
            ax.set_ylabel(f"paired RMS error /\n{base}", fontsize=9)
        ax.tick_params(labelsize=10)
        ax.grid(True, alpha=0.3, lw=0.6)
    for k in range(len(families), nrows * ncols):
        fig.delaxes(axes[k // ncols][k % ncols])
    spread = "min-max" if band == "range" else "interquartile range"
    handles = [Line2D([], [], color="C0", lw=2.0, marker="o", ms=3.5,
                      label=f"median over {n_runs} run{'s' if n_runs != 1 else ''}"),
               Patch(color="C0", alpha=0.25, label=f"{spread} over the runs"),
               Line2D([], [], color="0.3", ls="--", lw=1.2, label=f"{base} alone (zero residual)")]
    fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize=10,
               frameon=False)
    if title:
        fig.suptitle(title, fontsize=13)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=150, facecolor="white")
    Path(path_png).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(Path(path_png), buf.getvalue())
    return fig


# -- the command line -----------------------------------------------------------------------
PROG = "python -m lfdo_env.baselines.selection"


def build_parser() -> argparse.ArgumentParser:
    """The command's arguments; every help text states the true default."""
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="lfdo-train run directories")
    p.add_argument("--episodes", type=int, default=N_EPISODES,
                   help=f"validation episodes per family (VALIDATION_SEEDS[:N]; default: "
                        f"{N_EPISODES})")
    p.add_argument("--families", default=None,
                   help="comma-separated families to score (a mixture a+b: each member); "
                        "default: each run's training family")
    p.add_argument("--curves", default=None, metavar="PNG",
                   help="also draw the runs' learning curves to PNG (and PNG's .csv)")
    p.add_argument("--title", default=None, help="the curves' title (default: none)")
    p.add_argument("--rescore", action="store_true",
                   help="score again even where validation.csv has these scores")
    p.add_argument("--no-progress-bar", dest="progress", action="store_false",
                   help="no progress bar")
    return p


def _line(res: dict) -> str:
    best = res["best"]
    what = "the zero residual" if best["checkpoint"] is None else \
        f"{best['checkpoint']} ({best['steps']} steps)"
    ratios = ", ".join(f"{f} {r:.4g} [{best['ci'][f][0]:.4g}, {best['ci'][f][1]:.4g}]"
                       for f, r in best["ratio"].items())
    verdict = ("better than the base" + (" (every family's interval below 1)"
                                         if res["significant"] else " (not significant)")
               if res["better_than_base"] else "no checkpoint beats the base")
    return f"{res['run']}: {what}: {ratios}; geomean {best['geomean']:.4g}: {verdict}"


def run(argv=None) -> list:
    """The command: :func:`select` each run, print its pick, optionally draw the curves."""
    args = build_parser().parse_args(argv)
    if args.episodes < 1:
        raise ConfigError(f"episodes: expected an integer >= 1, got {args.episodes}")
    for d in args.run_dirs:
        _run(d)
    out = []
    for d in args.run_dirs:
        res = select(d, args.families, args.episodes, rescore=args.rescore,
                     progress=args.progress)
        print(_line(res), flush=True)
        out.append(res)
    if args.curves:
        png = Path(args.curves)
        learning_curves(args.run_dirs, png, title=args.title)
        learning_curves_csv(args.run_dirs, png.with_suffix(".csv"))
        print(f"wrote {png} and {png.with_suffix('.csv')}")
    return out


def main(argv=None) -> None:
    try:
        run(argv)
    except ConfigError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()


__all__ = ["score_run", "select", "pick", "learning_curves", "learning_curves_csv",
           "curve_table", "candidates", "families_of", "validation_seeds", "roll", "compare",
           "Episodes", "load_candidate", "env_options", "COLUMNS", "RULE", "METRIC"]
