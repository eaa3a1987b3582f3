"""What lfdo-eval writes: ``results.csv`` as episodes finish (:class:`RowWriter`) and read
back for ``--resume`` (:func:`read_rows`), the paper-scenario curves, ``summary.json``,
the figures, and ``--overwrite``'s clean-up (:func:`clear_outputs`); the printed tables are
:mod:`~.table`'s (:func:`print_table`, imported here)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from lfdo_env.checkpoints import atomic_write_text
from lfdo_env.core.scenario import MAX_DIM
from lfdo_env.envs.options import MAX_DIVERGENCE_BOUND
from lfdo_env.errors import ConfigError
from lfdo_env.metrics import METRIC_COLUMNS

from ..rundir import bounded_name
from .jobs import COLUMNS, FIXED, SPLIT_NAMES, WINDOWS, scenario_order
from .pareto import write_pareto
from .stats import policies_of
from .table import fmt_iqm, fmt_stat, print_table  # noqa: F401  (the printed tables: their module)

OUTPUT_FILES = ("results.csv", "summary.json", "gains.json", "pareto.csv", "pareto.png",
                "iqm_ci.png", "performance_profile.png", "tracking_error_paper.png",
                "paper_figure_reference.png", "summary.png")
OUTPUT_DIRS = ("curves",)
"""What lfdo-eval writes in ``--out`` (``--overwrite`` removes exactly these; in
``curves/`` its ``.npy`` files, and the folder if that empties it)."""


def clear_outputs(out: Path) -> list:
    """Remove an earlier lfdo-eval run's outputs from ``out`` (:data:`OUTPUT_FILES`, and the
    ``.npy`` files of :data:`OUTPUT_DIRS`); other files stay. Returns what it removed."""
    gone = []
    for name in OUTPUT_FILES:
        f = out / name
        if f.is_file() or f.is_symlink():
            f.unlink()
            gone.append(f)
    for name in OUTPUT_DIRS:
        d = out / name
        if not d.is_dir() or d.is_symlink():
            continue
        for f in sorted(d.glob("*.npy")):
            f.unlink()
            gone.append(f)
        if not any(d.iterdir()):
            d.rmdir()
            gone.append(d)
    return gone


class RowWriter:
    """``results.csv`` written as episodes finish (one flushed line each), so an interrupted
    or crashed evaluation keeps every finished row; :meth:`finish` rewrites it in job order."""

    def __init__(self, out: Path, previous: list):
        self.path = out / "results.csv"
        self.curves = out / "curves"
        self.fh = open(self.path, "w", newline="")
        self.wr = csv.DictWriter(self.fh, fieldnames=COLUMNS, extrasaction="ignore")
        self.wr.writeheader()
        for r in previous:
            self.write(r)

    def write(self, row: dict) -> None:
        self.wr.writerow(_csv_row(row))
        self.fh.flush()
        if "_curve" in row and row["scenario"] == "paper":
            self.curves.mkdir(exist_ok=True)
            np.save(self.curves / f"{_curve_name(row)}.npy",
                    np.stack([np.arange(len(row["_curve"])) * row["_dt"], row["_curve"]]))

    def finish(self, rows: list) -> None:
        import io

        self.fh.close()
        buf = io.StringIO()
        wr = csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore")
        wr.writeheader()
        for r in rows:
            wr.writerow(_csv_row(r))
        atomic_write_text(self.path, buf.getvalue())


def _csv_row(r: dict) -> dict:
    return {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items() if k in COLUMNS}


def _curve_name(row: dict) -> str:
    """The stem of a paper-scenario curve file: the policy (a model path can be long:
    bounded, see :func:`~lfdo_env.baselines.rundir.bounded_name`) and training seed."""
    ts = row.get("train_seed", "")
    return bounded_name(_slug(row["policy"]) + ("" if ts in ("", None) else f"-seed{int(ts)}"))


def _slug(policy: str) -> str:
    import re

    return re.sub(r"[^A-Za-z0-9_.-]+", "_", policy).strip("_") or "policy"


_BOOL_COLUMNS = ("diverged", "bound_held")
_TEXT_COLUMNS = ("policy", "scenario", "split", "window", "status")
_INT_COLUMNS = ("seed", "train_seed", "horizon", "order", "n_followers")
_SKIP_STATUSES = ("no tuned gains for order ", "no shipped model for order ",
                  "observation layout mismatch")
"""Statuses of episodes that did not run for a known reason (their metrics are empty)."""
ERROR_CAP = MAX_DIVERGENCE_BOUND * math.sqrt(MAX_DIM)
"""The largest tracking error (``rms_error``, ``max_error``, ``final_rms_error``,
``vel_rms_error``) of an episode that ran to its end (status ``ok``): each axis of every
error stayed within the divergence bound, at most ``MAX_DIVERGENCE_BOUND``, over at most
``MAX_DIM`` axes."""
_TRACKING = ("rms_error", "max_error", "final_rms_error", "vel_rms_error")
_AT_MOST = (("rms_error", "max_error"), ("final_rms_error", "max_error"),
            ("peak_u_transient", "peak_u"))
"""Pairs ``(a, b)`` with ``a <= b`` in every episode (an RMS or a part of a maximum),
compared where both are finite (a diverged episode's squares may overflow)."""


def _valid_row(row: dict) -> bool:
    """Whether a row read back from results.csv is one :class:`RowWriter` could have
    written: a key of known split, horizon and window (``T-2T`` only with horizon 2), a
    non-negative seed and training seed; a known status (``ok``/``diverged``, an ``error:
    ...`` or a skip); for ``ok``/``diverged`` the scenario's order, ``diverged`` True
    exactly with status ``diverged``, booleans spelled True/False and every metric empty
    or non-negative (NaN or inf only if diverged; an ``ok`` episode's tracking errors at
    most :data:`ERROR_CAP`), no RMS above its maximum (:data:`_AT_MOST`)."""
    status = row["status"]
    if not row["policy"] or not row["scenario"]:
        return False
    if row["split"] not in SPLIT_NAMES or row["horizon"] not in (1, 2) \
            or row["window"] not in WINDOWS[:row["horizon"]]:
        return False
    if not isinstance(row["seed"], int) or row["seed"] < 0 \
            or not (row["train_seed"] == "" or row["train_seed"] >= 0):
        return False
    if status not in ("ok", "diverged"):
        return status.startswith("error: ") or status.startswith(_SKIP_STATUSES)
    if row["order"] != scenario_order(row["scenario"]) or row["n_followers"] == "" \
            or row["n_followers"] < 1 or row["rms_error"] == "":
        return False
    if not all(row[k] in (True, False, "") for k in _BOOL_COLUMNS) \
            or row["diverged"] is not (status == "diverged"):
        return False
    values = {k: row[k] for k in METRIC_COLUMNS if row[k] != ""}
    if any(v < 0 for v in values.values()):
        return False
    if status == "ok" and not all(math.isfinite(v) and (k not in _TRACKING or v <= ERROR_CAP)
                                  for k, v in values.items()):
        return False
    pairs = [(values[a], values[b]) for a, b in _AT_MOST if a in values and b in values]
    return all(x <= y * (1 + 1e-5) for x, y in pairs if math.isfinite(x) and math.isfinite(y))


def read_rows(path: Path) -> list:
    """Rows of an earlier ``results.csv`` with their types back (floats, ints, bools, "").

    Only whole, well-formed rows are kept (:func:`_valid_row`): a last line without its
    line end (cut by a crash or a full disk, even where the cut falls on a field
    boundary, e.g. status ``o``), a line with missing or extra fields, a value that does
    not parse and values no episode has (a negative error, an ``ok`` row with an error
    beyond the divergence bound or NaN, an RMS above its maximum) are dropped, so that
    ``--resume`` runs those episodes again."""
    import io

    try:
        text = Path(path).read_bytes().decode("utf-8", "replace")
    except OSError as exc:
        raise ConfigError(f"resume: cannot read {str(path)!r} ({exc.strerror or exc})") from None
    if text and not text.endswith("\n"):  # RowWriter writes a row's line end last
        text = text[:text.rfind("\n") + 1]
    try:
        rd = csv.DictReader(io.StringIO(text, newline=""))
        if rd.fieldnames is None or list(rd.fieldnames) != list(COLUMNS):
            raise ConfigError(f"resume: {str(path)!r} does not have this version's columns")
        raw = list(rd)
    except csv.Error as exc:
        raise ConfigError(f"resume: {str(path)!r} is not a results.csv ({exc})") from None
    rows = []
    for r in raw:
        if None in r.values() or None in r:  # missing or extra fields
            continue
        row = {}
        try:
            for k, v in r.items():
                if k in _TEXT_COLUMNS or v == "":
                    row[k] = v
                elif k in _BOOL_COLUMNS:
                    if v not in ("True", "False"):
                        raise ValueError(v)
                    row[k] = v == "True"
                elif k in _INT_COLUMNS:
                    row[k] = int(v)
                else:
                    row[k] = float(v)
        except ValueError:  # a malformed line: run that episode again
            continue
        if _valid_row(row):
            rows.append(row)
    return rows


def _load_curves(out: Path, rows: list) -> None:
    """Attach the paper-scenario curves of resumed rows (saved by :class:`RowWriter`)."""
    for r in rows:
        f = out / "curves" / f"{_curve_name(r)}.npy"
        if r["scenario"] == "paper" and "_curve" not in r and f.is_file():
            t, c = np.load(f)
            r["_curve"], r["_dt"] = c, (t[1] - t[0] if len(t) > 1 else 0.05)


def write_outputs(rows: list, summary: dict, out: Path, scenarios: list,
                  pareto: list | None = None) -> None:
    """``summary.json`` (atomic), ``pareto.csv`` and the plots (``pareto.png``,
    ``iqm_ci.png``, ``performance_profile.png`` with rliable); ``results.csv`` is
    :class:`RowWriter`'s."""
    atomic_write_text(out / "summary.json", json.dumps(summary, separators=(",", ":")) + "\n")
    summary = policies_of(summary)
    if pareto:
        write_pareto(pareto, out / "pareto.csv")
    try:  # the figures are optional: without matplotlib (the plot extra) there are none
        import matplotlib  # noqa: F401

        from lfdo_env import plotting  # beside the matplotlib check, as before
    except ImportError:
        return
    curves = {}
    for r in rows:  # one curve per policy: its lowest training seed
        if r["scenario"] == "paper" and "_curve" in r and r["policy"] not in curves:
            curves[r["policy"]] = (np.arange(len(r["_curve"])) * r["_dt"], r["_curve"])
    if curves:
        plotting.plot_tracking_errors(curves, out / "tracking_error_paper.png",
                                      title="paper scenario: RMS tracking error over followers")
    plotting.summary_figure(summary, scenarios, out / "summary.png")
    if pareto:
        points = {sc: {p: summary[p][sc] for p in summary if sc in summary[p]}
                  for sc in dict.fromkeys(r["scenario"] for r in pareto)}
        plotting.pareto_figure(pareto, points, out / "pareto.png")
    try:
        import rliable  # noqa: F401
    except ImportError:
        return
    if summary:
        plotting.interval_figure(summary, scenarios, out / "iqm_ci.png")
    scores = profile_scores(rows, [sc for sc in scenarios if sc not in FIXED])
    if scores:
        plotting.performance_profile_figure(scores, out / "performance_profile.png")


def profile_scores(rows: list, scenarios: list) -> dict:
    """Per policy (reference excluded), a (runs x tasks) matrix of reference RMS error /
    policy RMS error on the same episode (higher is better), tasks = every episode of
    ``scenarios`` the reference ran: the input of the performance profile."""
    ok = [r for r in rows if r["status"] in ("ok", "diverged") and r["scenario"] in scenarios
          and r["rms_error"] != ""]
    ref = {(r["scenario"], int(r["seed"])): float(r["rms_error"]) for r in ok
           if r["policy"] == "reference"}
    out = {}
    for pol in dict.fromkeys(r["policy"] for r in ok):
        if pol == "reference":
            continue
        by: dict = {}
        for r in ok:
            if r["policy"] == pol and (r["scenario"], int(r["seed"])) in ref:
                by.setdefault(r.get("train_seed", ""), {})[(r["scenario"], int(r["seed"]))] = \
                    ref[(r["scenario"], int(r["seed"]))] / max(float(r["rms_error"]), 1e-12)
        if not by:
            continue
        tasks = sorted(set.intersection(*(set(v) for v in by.values())))
        m = np.array([[v[t] for t in tasks] for v in by.values()])
        if m.size and np.all(np.isfinite(m)):
            out[pol] = m
    return out
