"""Statistics of the rows: rliable's score matrices (training seeds x episodes), the
descriptive statistics (mean, IQM, median, p90, max, divergence rate) with their
stratified-bootstrap intervals, the paired comparisons of two policies on the same
episodes (ratio of means and probability of improvement, :func:`paired`), the spread
within and between training pipelines, and ``summary.json`` (:func:`summarise`).

Every interval is a 95% percentile bootstrap with a fixed seed (:data:`BOOTSTRAP_SEED`), so
``summary.json`` is the same on every run. The resampling is stratified as rliable's
(``StratifiedBootstrap`` with ``task_bootstrap=True``): the episodes (tasks) are drawn
with replacement, and within each drawn episode its training-seed rows (runs) are drawn
with replacement. A deterministic controller has one run: its interval comes from the
episodes only; a single episode (``paper``) has its interval from the training seeds only.
For a pair of policies the same episodes are drawn for both (paired), each episode with
all its training-seed rows (:func:`paired`)."""

from __future__ import annotations

import numpy as np

from lfdo_env import metrics as lm
from lfdo_env.registry import get_policy

from .jobs import CORE_POLICIES, TUNED, is_learned, summary_key

METRICS = tuple(m.name for m in lm.METRICS if m.summary)
"""The metrics of ``summary.json`` (:data:`lfdo_env.metrics.METRICS` marked ``summary``)."""
PAIRED_METRICS = tuple(m.name for m in lm.METRICS if m.summary and m.paired)
"""The metrics of ``summary["paired"]`` (marked ``paired``; lower is better for all)."""
BRIEF_METRICS = tuple(m.name for m in lm.METRICS if m.summary and m.brief)
"""Metrics whose summary cells keep only ``mean``, ``std``, ``iqm``, ``ci_low``, ``ci_high``
(marked ``brief``: the tails are for the tracking and input metrics, over more than one
episode)."""
DIGITS = 4
"""Significant digits of summary.json's floats."""
BOOTSTRAP_REPS = 2000
BOOTSTRAP_SEED = 0
POI_BASELINES = ("reference", TUNED)
RESERVED = ("paired", "headline", "pipelines", "meta")
"""``summary.json``'s keys that are not policies (:func:`policies_of`)."""
HEADLINE_LEARNED = "residual-ppo-lqr"
"""The learned policy the README leads with (when it is in the run): the residual on the
strongest classical controller of the dev ranking (``lqr-tuned``), trained on ``train``,
whose test family is ``heldout``. Fixed before its models were trained: residual
learning's claim is to improve the best controller one has, and this is its plainest test."""
HEADLINE_CLASSICAL_FALLBACK = (TUNED, "reference")
"""The classical opponent of the headline when no policy in the run has a recorded
development score (:func:`strongest_classical`)."""
QUANTILES = {"median": 0.5, "p90": 0.9}


def rounded(obj, digits: int = DIGITS):
    """``obj`` with every float rounded to ``digits`` significant digits, as summary.json
    stores it (its intervals carry no more)."""
    if isinstance(obj, float):
        return float(f"{obj:.{digits}g}")
    if isinstance(obj, dict):
        return {k: rounded(v, digits) for k, v in obj.items()}
    if isinstance(obj, list):
        return [rounded(v, digits) for v in obj]
    return obj


def policies_of(summary: dict) -> dict:
    """The per-policy part of ``summary.json``: every key but :data:`RESERVED`."""
    return {k: v for k, v in summary.items() if k not in RESERVED}


def score_matrix(rows: list, metric: str, tasks=None) -> tuple:
    """``(scores, tasks)``: the metric of one (policy, scenario) cell as rliable's matrix,
    shape ``(n_runs, n_tasks)``, runs = training seeds and tasks = evaluation episodes
    (their seeds, sorted). A deterministic controller has one run (train_seed empty): all
    its episodes are tasks of that run. Only episodes with a finite value in every run are
    kept (and, with ``tasks`` given, only those)."""
    by = {}
    for r in rows:
        v = r.get(metric, "")
        by.setdefault(r.get("train_seed", ""), {})[int(r["seed"])] = \
            float(v) if v != "" else float("nan")
    runs = sorted(by, key=lambda t: -1 if t == "" else int(t))
    common = set.intersection(*(set(by[t]) for t in runs)) if runs else set()
    if tasks is not None:
        common &= set(tasks)
    keep = sorted(e for e in common if all(np.isfinite(by[t][e]) for t in runs))
    return np.array([[by[t][e] for e in keep] for t in runs]).reshape(len(runs), len(keep)), keep


def cell_matrix(rows: list, metrics=METRICS) -> tuple:
    """``(array, tasks)``: every metric of one (policy, scenario) cell at once, shape
    ``(n_runs, n_tasks, len(metrics))`` (runs = training seeds, sorted as
    :func:`score_matrix`; tasks = every episode seed any run has, sorted; NaN where a run
    lacks the episode or the value is empty). :func:`score_matrix` of one metric is its
    slice at the tasks that are finite in every run."""
    runs = sorted({r.get("train_seed", "") for r in rows}, key=lambda t: -1 if t == "" else int(t))
    tasks = sorted({int(r["seed"]) for r in rows})
    ri = {t: k for k, t in enumerate(runs)}
    ti = {t: k for k, t in enumerate(tasks)}
    arr = np.full((len(runs), len(tasks), len(metrics)), np.nan)
    for r in rows:
        arr[ri[r.get("train_seed", "")], ti[int(r["seed"])]] = [
            float(r[m]) if r.get(m, "") != "" else np.nan for m in metrics]
    return arr, tasks


def _slice(arr: np.ndarray, tasks: list, m: int, keep=None) -> tuple:
    """:func:`score_matrix` of metric ``m`` from a :func:`cell_matrix` (only the tasks in
    ``keep``, when given)."""
    ok = np.isfinite(arr[:, :, m]).all(axis=0)
    if keep is not None:
        ok &= np.isin(tasks, list(keep))
    return arr[:, ok, m], [t for t, k in zip(tasks, ok, strict=True) if k]


def _rng():
    return np.random.RandomState(BOOTSTRAP_SEED)  # a fresh, fixed stream per estimate


def iqm(scores: np.ndarray) -> np.ndarray:
    """rliable's ``aggregate_iqm`` (the 25%-trimmed mean of every score, as
    ``scipy.stats.trim_mean(scores, 0.25, axis=None)``), vectorised over a trailing metric
    axis: ``(runs, tasks)`` -> ``(1,)``, ``(runs, tasks, M)`` -> ``(M,)``. Equal to rliable's
    (tested); rliable's own goes through scipy's per-call machinery, ~100x slower, and the
    bootstrap calls it thousands of times."""
    a = np.sort(scores.reshape(-1, scores.shape[2]) if scores.ndim == 3 else scores.reshape(-1, 1),
                axis=0)
    n = a.shape[0]
    cut = int(0.25 * n)
    return a[cut:n - cut].mean(axis=0)


def poi(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """rliable's ``probability_of_improvement(x, y)``, P(X > Y) averaged over tasks (per
    task the Mann-Whitney U statistic / (n_x n_y): pairs with x > y plus half the ties),
    vectorised; equal to rliable's (tested). ``(1,)``."""
    gt = (x[:, None, :] > y[None, :, :]).sum(axis=(0, 1))
    eq = (x[:, None, :] == y[None, :, :]).sum(axis=(0, 1))
    p = (gt + 0.5 * eq) / (x.shape[0] * y.shape[0])
    if x.shape == y.shape:  # rliable: a task whose columns are identical counts 0.5
        p = np.where(np.all(x == y, axis=0), 0.5, p)
    return np.array([p.mean()])


def _bootstrap(scores, func, task_bootstrap=False):
    """rliable's percentile interval (95%) of ``func`` with the fixed bootstrap seed."""
    import warnings

    from rliable import library as rly

    # rliable 1.2's StratifiedBootstrap draws its indices from numpy's global stream, not
    # from random_state: seed that too (and put it back) so that summary.json is the same
    # on every run
    saved = np.random.get_state()
    np.random.seed(BOOTSTRAP_SEED)
    try:
        with warnings.catch_warnings():  # arch's notice that random_state is deprecated
            warnings.simplefilter("ignore", FutureWarning)
            _, cis = rly.get_interval_estimates({"p": scores}, func, reps=BOOTSTRAP_REPS,
                                                task_bootstrap=task_bootstrap,
                                                random_state=_rng())
    finally:
        np.random.set_state(saved)
    return cis["p"]  # (2, M)


def _resample(R: int, T: int, reps: int, rng) -> tuple:
    """Bootstrap indices: episodes ``(reps, T)`` and, within each drawn episode, runs
    ``(reps, R, T)`` (the stratified scheme of the module docstring)."""
    return rng.integers(0, T, (reps, T)), rng.integers(0, R, (reps, R, T))


def _stats(sorted_: np.ndarray) -> dict:
    """mean, iqm, median, p90, max over axis -2 of sorted scores ``(..., n, M)``
    (quantiles linearly interpolated, as ``np.quantile``; the IQM trims ``int(n / 4)``
    scores at each end, as rliable's)."""
    n = sorted_.shape[-2]
    cut = int(0.25 * n)
    out = {"mean": sorted_.mean(axis=-2), "iqm": sorted_[..., cut:n - cut, :].mean(axis=-2),
           "max": sorted_[..., -1, :]}
    for name, q in QUANTILES.items():
        pos = q * (n - 1)
        lo, frac = int(np.floor(pos)), pos - np.floor(pos)
        hi = min(lo + 1, n - 1)
        out[name] = sorted_[..., lo, :] * (1 - frac) + sorted_[..., hi, :] * frac
    return out


def intervals(scores: np.ndarray, reps: int = BOOTSTRAP_REPS) -> list:
    """Per metric of a score array ``(runs, tasks, M)`` (one bootstrap for all M metrics,
    so they share resamples): ``mean``, ``std`` (over every score), ``iqm``, ``median``,
    ``p90``, ``max``, and the 95% interval of each: ``ci_low``/``ci_high`` (the IQM's,
    as before) and ``<stat>_ci = [low, high]`` for the others (the stratified bootstrap of
    the module docstring; zero width for a single score)."""
    R, T, M = scores.shape
    flat = np.sort(scores.reshape(-1, M), axis=0)
    centre = _stats(flat)
    names = ("mean", "iqm", "median", "p90", "max")
    if R * T == 1:
        lo = hi = {k: centre[k] for k in names}
    else:
        rng = np.random.default_rng(BOOTSTRAP_SEED)
        boot = {k: [] for k in names}
        chunk = max(1, int(2e6 // max(1, R * T * M)))
        for k0 in range(0, reps, chunk):
            it, ir = _resample(R, T, min(chunk, reps - k0), rng)
            if T == 1:
                it = np.zeros_like(it)
            s = scores[ir, it[:, None, :]]  # (reps, R, T, M)
            s = np.sort(s.reshape(len(it), R * T, M), axis=1)
            for k, v in _stats(s).items():
                boot[k].append(v)
        boot = {k: np.concatenate(v) for k, v in boot.items()}
        lo = {k: np.percentile(v, 2.5, axis=0) for k, v in boot.items()}
        hi = {k: np.percentile(v, 97.5, axis=0) for k, v in boot.items()}
    out = []
    for m in range(M):
        cell = {"mean": float(centre["mean"][m]), "std": float(flat[:, m].std()),
                "iqm": float(centre["iqm"][m]),
                "ci_low": float(min(lo["iqm"][m], centre["iqm"][m])),
                "ci_high": float(max(hi["iqm"][m], centre["iqm"][m]))}
        for k in ("mean", "median", "p90", "max"):
            if k != "mean":
                cell[k] = float(centre[k][m])
            cell[f"{k}_ci"] = [float(min(lo[k][m], centre[k][m])),
                               float(max(hi[k][m], centre[k][m]))]
        out.append(cell)
    return out


def rate(flags: np.ndarray, reps: int = BOOTSTRAP_REPS) -> dict:
    """The mean of 0/1 ``flags`` ``(runs, tasks)`` (the divergence rate) with its 95%
    interval (same resampling as :func:`intervals`)."""
    R, T = flags.shape
    value = float(flags.mean()) if flags.size else 0.0
    if R * T <= 1:
        return {"value": value, "ci_low": value, "ci_high": value}
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    it, ir = _resample(R, T, reps, rng)
    if T == 1:
        it = np.zeros_like(it)
    b = flags[ir, it[:, None, :]].mean(axis=(1, 2))
    return {"value": value, "ci_low": float(min(np.percentile(b, 2.5), value)),
            "ci_high": float(max(np.percentile(b, 97.5), value))}


def paired(a: np.ndarray, b: np.ndarray, reps: int = BOOTSTRAP_REPS) -> list:
    """A against B on the same episodes, per metric: ``a`` ``(runs_A, T, M)`` and ``b``
    ``(runs_B, T, M)`` hold their scores on the same T episodes (column t is one episode
    for both). Per metric ``ratio`` (mean of A / mean of B, lower: A better), ``poi`` (the
    probability that an A row of an episode is below the B row of the same episode, ties
    half: per episode over every pair of A's and B's runs, then the mean over episodes),
    their 95% intervals (``ci_low``/``ci_high``, ``poi_ci_low``/``poi_ci_high``) and ``n``
    (episodes).

    The paired bootstrap draws the episodes with replacement, the same for A and B, and
    keeps each drawn episode's training-seed rows together (a cluster bootstrap over
    episodes: the rows of one episode are not independent draws); with a single episode
    (``paper``) it draws A's and B's training seeds instead, the only spread there is."""
    Ra, T, M = a.shape
    Rb = b.shape[0]
    lt = (a[:, None] < b[None, :]).mean(axis=(0, 1))  # (T, M): per episode, over run pairs
    eq = (a[:, None] == b[None, :]).mean(axis=(0, 1))
    p_ep = lt + 0.5 * eq
    ma, mb = a.mean(axis=0), b.mean(axis=0)  # (T, M) per-episode means over runs
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio, poi_ = ma.mean(axis=0) / mb.mean(axis=0), p_ep.mean(axis=0)
        rng = np.random.default_rng(BOOTSTRAP_SEED)
        if T > 1:
            w = _weights(T, reps)  # (reps, T): how often each episode is drawn
            # (einsum: BLAS's threads cost more than they save on these small products)
            rs = np.einsum("rt,tm->rm", w, ma) / np.einsum("rt,tm->rm", w, mb)
            ps = np.einsum("rt,tm->rm", w, p_ep) / T
        elif Ra * Rb > 1:
            ia, ib = rng.integers(0, Ra, (reps, Ra)), rng.integers(0, Rb, (reps, Rb))
            xa, xb = a[ia, 0], b[ib, 0]  # (reps, R, M)
            rs = xa.mean(axis=1) / xb.mean(axis=1)
            ps = ((xa[:, :, None] < xb[:, None]).mean(axis=(1, 2))
                  + 0.5 * (xa[:, :, None] == xb[:, None]).mean(axis=(1, 2)))
        else:
            rs, ps = ratio[None], poi_[None]
        rlo, rhi = np.percentile(rs, 2.5, axis=0), np.percentile(rs, 97.5, axis=0)
        plo, phi = np.percentile(ps, 2.5, axis=0), np.percentile(ps, 97.5, axis=0)
    return [{"ratio": float(ratio[m]), "ci_low": float(min(rlo[m], ratio[m])),
             "ci_high": float(max(rhi[m], ratio[m])), "poi": float(poi_[m]),
             "poi_ci_low": float(min(plo[m], poi_[m])), "poi_ci_high": float(max(phi[m], poi_[m])),
             "n": int(T)} for m in range(M)]


_WEIGHTS: dict = {}


def _weights(T: int, reps: int) -> np.ndarray:
    """``(reps, T)`` counts of each episode in ``reps`` bootstrap draws of T episodes with
    replacement (fixed seed; the same for every pair of one size)."""
    if (T, reps) not in _WEIGHTS:
        idx = np.random.default_rng(BOOTSTRAP_SEED).integers(0, T, (reps, T))
        w = np.zeros((reps, T))
        np.add.at(w, (np.repeat(np.arange(reps), T), idx.ravel()), 1.0)
        _WEIGHTS[(T, reps)] = w
    return _WEIGHTS[(T, reps)]


def pipeline_spread(scores: np.ndarray) -> dict:
    """Within- and between-pipeline spread of one metric's ``(runs, tasks)`` matrix of a
    learned policy (runs = training seeds): ``within_std``, the mean over runs of the
    standard deviation over episodes of one run; ``between_std``, the standard deviation
    over runs of each run's mean over the episodes; ``run_means`` and their range."""
    means = scores.mean(axis=1)
    return {"runs": int(scores.shape[0]), "within_std": float(scores.std(axis=1).mean()),
            "between_std": float(means.std()), "run_means": [float(x) for x in means],
            "between_range": [float(means.min()), float(means.max())]}


def _is_opponent(name: str) -> bool:
    """Whether ``summary["paired"]`` compares against ``name``: the paper's controller at its
    gains (``reference``) and every tuned classical policy (the registry's kind ``tuned``:
    each budget point and design of the fronts), not the ablations, ``consensus`` or the
    untuned designs (their rows and tails are in the summary; pairing every policy with
    them would multiply the file for comparisons no claim rests on)."""
    if name == "reference":
        return True
    try:
        return get_policy(name).kind == "tuned"
    except Exception:  # a name the registry does not know (e.g. --model PATH): not classical
        return False


def strongest_classical(policies: list, dev_scores: dict) -> str | None:
    """The classical opponent the README leads with, chosen without reading test seeds:
    among the non-learned ``policies`` of the run, the one with the lowest development
    score in ``dev_scores`` (policy -> a score recorded in shipped data from seeds outside
    the test split, e.g. ``reference-tuned.json``'s validation RMS); with none recorded,
    the first of :data:`HEADLINE_CLASSICAL_FALLBACK` in the run."""
    classical = [p for p in policies if not is_learned(p)]
    scored = [(dev_scores[p], p) for p in classical if p in dev_scores]
    if scored:
        return min(scored)[1]
    return next((p for p in HEADLINE_CLASSICAL_FALLBACK if p in classical), None)


def interval(scores: np.ndarray) -> dict:
    """:func:`intervals` of one metric's ``(runs, tasks)`` matrix."""
    return intervals(scores[:, :, None])[0]


def improvement(x: np.ndarray, y: np.ndarray) -> dict:
    """rliable's probability of improvement P(X < Y) of an error metric (lower is better:
    both matrices are negated, since rliable counts P(X > Y)), over the tasks both share,
    with its 95% bootstrap interval (runs resampled within each task, independently for X
    and Y). Two deterministic controllers (one run each) have nothing to resample."""
    value = float(poi(-x, -y)[0])
    if x.shape[0] == 1 and y.shape[0] == 1:
        return {"value": value, "ci_low": value, "ci_high": value}
    cis = _bootstrap((-x, -y), poi)
    return {"value": value, "ci_low": float(min(cis[0, 0], value)),
            "ci_high": float(max(cis[1, 0], value))}


def summarise(rows: list, dev_scores: dict | None = None, pipelines: dict | None = None,
              reps: int = BOOTSTRAP_REPS) -> dict:
    """``summary.json``: per policy and scenario (``SCENARIO@T-2T`` for the late window of a
    doubled horizon) counts, ``divergence_rate`` with its interval and per metric the
    statistics of :func:`intervals` (over training seeds x evaluation episodes); a learned
    policy's ``pipeline`` spread of the RMS error (:func:`pipeline_spread`); ratios of the
    mean RMS error and effort to ``reference``; ``poi_over_<baseline>`` (the paired
    probability of improvement over ``reference`` and ``reference-tuned``). Besides the
    policies: ``paired`` (``"A/B"`` -> scenario -> metric -> :func:`paired`, for every
    learned or tuned policy A against ``reference`` and every tuned policy B of the run),
    ``headline`` (``{"learned", "classical"}``: :data:`HEADLINE_LEARNED` or the first
    learned policy, and :func:`strongest_classical` of ``dev_scores``), ``pipelines``
    (what the training seeds of each learned policy share, from ``pipelines``) and
    ``meta`` (the split and the bootstrap). Deterministic: fixed bootstrap seed; floats
    rounded to
    :data:`DIGITS` significant digits (:func:`rounded`)."""
    groups: dict = {}
    splits = set()
    for r in rows:
        if r["status"] not in ("ok", "diverged"):
            continue
        splits.add(r.get("split") or "dev")
        key = summary_key(r["scenario"], r.get("window"))
        groups.setdefault(r["policy"], {}).setdefault(key, []).append(r)
    out: dict = {}
    cells_of: dict = {}
    for pol, scens in groups.items():
        for scen, rs in scens.items():
            out.setdefault(pol, {})[scen], cells_of[(pol, scen)] = _cell(pol, rs, reps)
    pairs: dict = {}
    opponents = [p for p in groups if not is_learned(p) and _is_opponent(p)]
    for a in [p for p in groups if p not in CORE_POLICIES]:  # learned and tuned policies
        for b in opponents:
            if a == b:
                continue
            for scen in groups[a]:
                if scen not in groups[b]:
                    continue
                got = _pair(cells_of[(a, scen)], cells_of[(b, scen)], reps)
                if got:
                    pairs.setdefault(f"{a}/{b}", {})[scen] = got
    for name, pol in out.items():
        for scen, cell in pol.items():
            ref = out.get("reference", {}).get(scen)
            if ref and "rms_error" in cell and "rms_error" in ref:
                cell["rms_ratio_to_reference"] = (cell["rms_error"]["mean"]
                                                  / ref["rms_error"]["mean"])
                cell["effort_ratio_to_reference"] = cell["effort"]["mean"] / ref["effort"]["mean"]
            for base in POI_BASELINES:
                p = pairs.get(f"{name}/{base}", {}).get(scen, {}).get("rms_error")
                if p is not None:
                    cell[f"poi_over_{base}"] = {"value": p["poi"], "ci_low": p["poi_ci_low"],
                                                "ci_high": p["poi_ci_high"]}
    learned = [p for p in groups if is_learned(p)]
    summary = dict(out)
    summary["paired"] = pairs
    summary["headline"] = {
        "learned": HEADLINE_LEARNED if HEADLINE_LEARNED in learned else
        (learned[0] if learned else None),
        "classical": strongest_classical(list(groups), dev_scores or {})}
    if pipelines:
        summary["pipelines"] = {p: v for p, v in pipelines.items() if p in groups}
    summary["meta"] = {"split": sorted(splits), "bootstrap_reps": reps,
                       "bootstrap_seed": BOOTSTRAP_SEED, "interval": 0.95}
    return rounded(summary)


def _cell(pol: str, rs: list, reps: int) -> tuple:
    """``(summary cell, cell_matrix)`` of one policy's rows of one scenario."""
    cell = {"seeds": len({int(r["seed"]) for r in rs}),
            "runs": len({r.get("train_seed", "") for r in rs}), "episodes": len(rs),
            "diverged": sum(int(bool(r["diverged"])) for r in rs)}
    arr, tasks = cell_matrix([{**r, "d": float(bool(r["diverged"]))} for r in rs],
                             METRICS + ("d",))
    cell["divergence_rate"] = rate(_slice(arr, tasks, len(METRICS))[0], reps)
    mats = {m: _slice(arr, tasks, k) for k, m in enumerate(METRICS)}
    mats = {m: v for m, v in mats.items() if v[0].size}
    full = max((v[1] for v in mats.values()), key=len, default=[])
    joint = [m for m, v in mats.items() if v[1] == full]  # one bootstrap for these
    if joint:
        stack = np.stack([mats[m][0] for m in joint], axis=2)
        cell.update(zip(joint, intervals(stack, reps), strict=False))
    for m, (scores, _) in mats.items():  # metrics missing on some episodes
        if m not in joint:
            cell[m] = intervals(scores[:, :, None], reps)[0]
    base = ["seeds", "runs", "episodes", "diverged", "divergence_rate"]
    cell = {k: cell[k] for k in base + [m for m in METRICS if m in cell]}
    for m in METRICS if cell["seeds"] == 1 else BRIEF_METRICS:  # one episode: no tails
        if m in cell:
            cell[m] = {k: cell[m][k] for k in ("mean", "std", "iqm", "ci_low", "ci_high")}
    if is_learned(pol) and "rms_error" in mats:
        cell["pipeline"] = pipeline_spread(mats["rms_error"][0])
    held = [bool(r["bound_held"]) for r in rs if r["bound_held"] != ""]
    if held:
        cell["bound_held"] = all(held)
    return cell, (arr, tasks)


def _pair(cell_a: tuple, cell_b: tuple, reps: int) -> dict:
    """``{metric: paired(...)}`` of two policies' :func:`cell_matrix` of one scenario, on
    the episodes both have with finite values."""
    out = {}
    for m in PAIRED_METRICS:
        k = METRICS.index(m)
        _, tb = _slice(*cell_b, k)
        x, tasks = _slice(*cell_a, k, tb)
        if not tasks:
            continue
        y, _ = _slice(*cell_b, k, tasks)
        out[m] = (x, y)
    if not out:
        return {}
    size = max(v[0].shape[1] for v in out.values())
    ms = [m for m in out if out[m][0].shape[1] == size]
    res = {}
    joint = paired(np.stack([out[m][0] for m in ms], axis=2),
                   np.stack([out[m][1] for m in ms], axis=2), reps)
    res.update(zip(ms, joint, strict=True))
    for m in out:
        if m not in res:
            res[m] = paired(out[m][0][:, :, None], out[m][1][:, :, None], reps)[0]
    return {m: res[m] for m in PAIRED_METRICS if m in res}
