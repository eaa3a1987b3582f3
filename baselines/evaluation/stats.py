"""Statistics of the rows: rliable's score matrices (training seeds x episodes), the IQM
with its stratified-bootstrap interval, the probability of improvement, and
``summary.json``'s cells (:func:`summarise`)."""

from __future__ import annotations

import numpy as np

from .jobs import TUNED

METRICS = ("rms_error", "max_error", "final_rms_error", "vel_rms_error", "effort", "peak_u",
           "u0_est_error", "f0_est_error", "f_est_error")
BOOTSTRAP_REPS = 2000
BOOTSTRAP_SEED = 0
POI_BASELINES = ("reference", TUNED)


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


def intervals(scores: np.ndarray) -> list:
    """``mean``, ``std``, ``iqm``, ``ci_low``, ``ci_high`` per metric of a score array
    ``(runs, tasks, M)`` (one bootstrap for all M metrics, so they share resamples).

    The 95% interval of the IQM is rliable's percentile bootstrap, stratified over tasks
    (episodes: runs resampled within each) and, with ``task_bootstrap=True``, over the
    tasks themselves as well: the episodes are draws of a family, not fixed tasks, so the
    interval must count their spread. For a deterministic controller (one run) the
    interval therefore comes from the episodes only; for one episode (``paper``) from the
    training seeds only (a single value has a zero-width interval). ``mean``/``std`` are
    over every score of the metric."""
    R, T, M = scores.shape
    flat = scores.reshape(-1, M)
    centre = iqm(scores)
    if R * T == 1:
        cis = np.stack([centre, centre])
    else:
        cis = _bootstrap(scores, iqm, task_bootstrap=T > 1)
    return [{"mean": float(flat[:, m].mean()), "std": float(flat[:, m].std()),
             "iqm": float(centre[m]), "ci_low": float(min(cis[0, m], centre[m])),
             "ci_high": float(max(cis[1, m], centre[m]))} for m in range(M)]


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


def summarise(rows: list) -> dict:
    """Per policy and scenario: counts, and per metric ``mean``, ``std``, ``iqm``,
    ``ci_low``, ``ci_high`` (:func:`interval`, over training seeds x evaluation episodes);
    ratios of the mean RMS error and effort to ``reference``; the probability that the
    policy's RMS error is lower than ``reference``'s and ``reference-tuned``'s
    (``poi_over_<baseline>``, :func:`improvement`). Deterministic: fixed bootstrap seed."""
    groups: dict = {}
    for r in rows:
        if r["status"] not in ("ok", "diverged"):
            continue
        groups.setdefault(r["policy"], {}).setdefault(r["scenario"], []).append(r)
    out: dict = {}
    for pol, scens in groups.items():
        for scen, rs in scens.items():
            cell = {"seeds": len({int(r["seed"]) for r in rs}),
                    "runs": len({r.get("train_seed", "") for r in rs}), "episodes": len(rs),
                    "diverged": sum(int(bool(r["diverged"])) for r in rs)}
            mats = {m: score_matrix(rs, m) for m in METRICS}
            mats = {m: v for m, v in mats.items() if v[0].size}
            full = max((v[1] for v in mats.values()), key=len, default=[])
            joint = [m for m, v in mats.items() if v[1] == full]  # one bootstrap for these
            if joint:
                stack = np.stack([mats[m][0] for m in joint], axis=2)
                cell.update(zip(joint, intervals(stack), strict=False))
            for m, (scores, _) in mats.items():  # metrics missing on some episodes
                if m not in joint:
                    cell[m] = interval(scores)
            cell = {k: cell[k] for k in ["seeds", "runs", "episodes", "diverged"]
                    + [m for m in METRICS if m in cell]}
            held = [bool(r["bound_held"]) for r in rs if r["bound_held"] != ""]
            if held:
                cell["bound_held"] = all(held)
            out.setdefault(pol, {})[scen] = cell
    for name, pol in out.items():
        for scen, cell in pol.items():
            ref = out.get("reference", {}).get(scen)
            if ref and "rms_error" in cell and "rms_error" in ref:
                cell["rms_ratio_to_reference"] = (cell["rms_error"]["mean"]
                                                  / ref["rms_error"]["mean"])
                cell["effort_ratio_to_reference"] = cell["effort"]["mean"] / ref["effort"]["mean"]
            for base in POI_BASELINES:
                if base == name or scen not in groups.get(base, {}) or "rms_error" not in cell:
                    continue
                y, tasks = score_matrix(groups[base][scen], "rms_error")
                x, tasks = score_matrix(groups[name][scen], "rms_error", tasks)
                if x.size and tasks:
                    y, _ = score_matrix(groups[base][scen], "rms_error", tasks)
                    cell[f"poi_over_{base}"] = improvement(x, y)
    return out
