"""What lfdo-eval prints at the end of a run: the tables of its ``summary.json``.

By default every line fits :data:`WIDTH` (100) columns: a header that says what ran (the
split, the scenarios with their episode seeds), then per scenario one table of the RMS
tracking error (policies down; the IQM, its interval, the ratios to ``reference`` where
``reference`` ran, the episodes and divergences across, under plain column names with a
legend), the tails per family (the values; their intervals are in summary.json and in the
wide layout), the paired comparison of the headline policy per scenario whenever
summary.json holds one of its pairs, and the learned policies' spread. A table wider than
the width (a long policy name) is split into groups of columns, each repeating the first.
``wide=True`` (``lfdo-eval --wide``) prints the earlier layout instead: one row per policy
and a column per scenario (cells ``IQM [CI] xRATIO[EFFORT RATIO]``), lines as long as they
need.

    python -m lfdo_env.baselines.evaluation.table results/summary.json [--wide]

prints the tables of a finished run again, without running an episode.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import textwrap
from pathlib import Path

from lfdo_env.errors import ConfigError

from ..helpformat import HelpFormatter
from .jobs import FIXED, is_learned, summary_key
from .stats import policies_of

WIDTH = 100
"""The longest line of the default layout, in characters."""
GAP = "  "
"""Between two columns of a table."""
INDENT = "  "
"""Before a table under its scenario's heading."""


def fmt_iqm(m: dict) -> str:
    """``IQM [ci_low, ci_high]`` of a summary metric, 3 significant digits."""
    return f"{m['iqm']:.3g} [{m['ci_low']:.3g}, {m['ci_high']:.3g}]"


def fmt_stat(m: dict, stat: str) -> str:
    """``VALUE [low, high]`` of one statistic of a summary metric (``mean``, ``median``,
    ``p90``, ``max``; ``iqm`` as :func:`fmt_iqm`), 3 significant digits."""
    if stat == "iqm":
        return fmt_iqm(m)
    lo, hi = m[f"{stat}_ci"]
    return f"{m[stat]:.3g} [{lo:.3g}, {hi:.3g}]"


def _ci(lo: float, hi: float, spec: str = ".3g") -> str:
    return f"[{lo:{spec}}, {hi:{spec}}]"


def _say(text: str, file, width: int | None) -> None:
    """A paragraph after an empty line, wrapped at spaces only (a name is never broken)
    to ``width`` (None: one line)."""
    print(file=file)
    if width is None:
        print(text, file=file)
        return
    for line in textwrap.wrap(text, width, break_on_hyphens=False, break_long_words=False):
        print(line, file=file)


def fitted(text: str, width: int = WIDTH) -> str:
    """``text`` wrapped to ``width`` at spaces only (a name or path is never broken), the
    lines after the first indented by two spaces."""
    return textwrap.fill(text, width, subsequent_indent="  ", break_on_hyphens=False,
                         break_long_words=False)


def _column_groups(widths: list, width: int | None, indent: int) -> list:
    """The columns of each printed part of a table: all of them, or where the table would
    be wider than ``width``, as many as fit after the first column (at least one each)."""
    rest = list(range(1, len(widths)))
    if width is None:
        return [rest]
    groups, cur, used = [], [], indent + widths[0]
    for k in rest:
        if cur and used + len(GAP) + widths[k] > width:
            groups.append(cur)
            cur, used = [], indent + widths[0]
        cur.append(k)
        used += len(GAP) + widths[k]
    return groups + [cur] if cur else groups or [[]]


def print_grid(head: list, body: list, file=None, width: int | None = WIDTH,
               indent: str = "") -> None:
    """A table: the first column left-aligned, the others right-aligned, each as wide as
    its widest cell (header included) with two spaces between, so that cells never run
    into each other, however long a policy name or a cell; split into groups of columns
    (the first repeated) where it would be wider than ``width`` (None: never)."""
    file = sys.stdout if file is None else file
    rows = [head] + body
    widths = [max(len(r[k]) for r in rows) for k in range(len(head))]
    for n, group in enumerate(_column_groups(widths, width, len(indent))):
        if n:
            print(file=file)
        for r in rows:
            line = r[0].ljust(widths[0]) + "".join(GAP + r[k].rjust(widths[k]) for k in group)
            print(indent + line.rstrip(), file=file)


def _columns(pols: dict, scenarios) -> list:
    """The summary's scenario keys in ``scenarios``' order (each followed by its late
    window, ``SCENARIO@T-2T``), or in the summary's own order without ``scenarios``."""
    if scenarios is None:
        keys = [c for pol in pols.values() for c in pol]
    else:
        keys = [k for s in scenarios for k in (s, summary_key(s, "T-2T"))]
    return [c for c in dict.fromkeys(keys) if any(c in p for p in pols.values())]


def _seeds(pols: dict, col: str) -> int:
    return max((p[col].get("seeds", 0) for p in pols.values() if col in p), default=0)


def _episodes_note(pols: dict, col: str, split: str | None = None) -> str:
    """``one deterministic episode`` for ``paper`` and ``paper-first-order``, else the
    number of episode seeds (of ``split``, where given)."""
    n = _seeds(pols, col)
    if col.split("@")[0] in FIXED and n == 1:
        return "one deterministic episode"
    return f"{n} episode seed{'s' if n != 1 else ''}" + (f" of split {split}" if split else "")


def _has_reference(pols: dict, cols: list) -> bool:
    """Whether the ratios to ``reference`` are in the summary (``reference`` ran)."""
    return any("rms_ratio_to_reference" in p.get(c, {}) for p in pols.values() for c in cols)


def print_header(summary: dict, cols: list, file, width: int | None) -> None:
    """What ran: the split, the policies, each scenario's episodes, the training seeds."""
    pols = policies_of(summary)
    split = ", ".join(summary.get("meta", {}).get("split", [])) or "?"
    by: dict = {}
    for c in cols:
        by.setdefault(_episodes_note(pols, c), []).append(c)
    parts = "; ".join(f"{', '.join(cs)}: {note}" for note, cs in by.items())
    learned = [p for p in pols if is_learned(p)]
    runs = sorted({cell.get("runs", 1) for p in learned for c, cell in pols[p].items()
                   if c in cols})
    seeds = ""
    if runs:
        n = str(runs[0]) if len(runs) == 1 else f"{runs[0]} to {runs[-1]}"
        seeds = f"; a learned policy runs every episode once per training seed ({n})"
    _say(f"lfdo-eval on split {split}: {len(pols)} {'policies' if len(pols) != 1 else 'policy'}"
         f"; {parts}{seeds}.", file, width)


def _main_row(name: str, cell, ratios: bool) -> list:
    if cell is None or "rms_error" not in cell:
        return [name, "n/a", ""] + (["", ""] if ratios else []) + ["", ""]
    m = cell["rms_error"]
    row = [name, f"{m['iqm']:.3g}", _ci(m["ci_low"], m["ci_high"])]
    if ratios:
        row += [f"{cell[k]:.3g}" if k in cell else "n/a"
                for k in ("rms_ratio_to_reference", "effort_ratio_to_reference")]
    return row + [str(cell.get("episodes", "")), str(cell.get("diverged", ""))]


def print_main(summary: dict, cols: list, file, width: int | None) -> None:
    """The RMS error per scenario: one table each, a row per policy."""
    pols = policies_of(summary)
    split = ", ".join(summary.get("meta", {}).get("split", [])) or "?"
    ratios = _has_reference(pols, cols)
    over = "training seeds x episodes" if any(map(is_learned, pols)) else "the episodes"
    _say(f"RMS position tracking error on split {split}: IQM (interquartile mean over {over}) "
         "with its 95% CI (stratified bootstrap)"
         + ("; error/ref and effort/ref: the mean RMS error and the mean effort as multiples "
            "of reference's (the paper's controller at its gains)" if ratios else "")
         + ("; episodes: training seeds x episode seeds" if over != "the episodes" else "")
         + "; diverged: how many episodes diverged.", file, width)
    head = ["policy", "IQM", "95% CI"] + (["error/ref", "effort/ref"] if ratios else []) \
        + ["episodes", "diverged"]
    for c in cols:
        print(f"\n{c}: {_episodes_note(pols, c, split)}", file=file)
        body = [_main_row(name, pol.get(c), ratios) for name, pol in pols.items() if c in pol]
        print_grid(head, body, file, width, INDENT)


def _families(pols: dict, cols: list) -> list:
    return [c for c in cols if any(pols[p].get(c, {}).get("seeds", 0) > 1 for p in pols)]


def print_tails(summary: dict, cols: list, file, width: int | None) -> None:
    """The tails of the RMS error per family (more than one episode seed)."""
    pols = policies_of(summary)
    fams = _families(pols, cols)
    if not fams:
        return
    _say("Tails of the RMS error per family: mean, median, p90 and max over training seeds "
         "x episodes (their 95% CIs are in summary.json; lfdo-eval --wide prints them); "
         "diverged: the divergence rate [95% CI].", file, width)
    for c in fams:
        print(f"\n{c}:", file=file)
        rows = []
        for name, pol in pols.items():
            m = pol.get(c, {}).get("rms_error", {})
            if "median" not in m:
                continue
            d = pol[c]["divergence_rate"]
            rows.append([name] + [f"{m[k]:.3g}" for k in ("mean", "median", "p90", "max")]
                        + [f"{d['value']:.2f} {_ci(d['ci_low'], d['ci_high'], '.2f')}"])
        print_grid(["policy", "mean", "median", "p90", "max", "diverged"], rows, file, width,
                   INDENT)


def paired_subject(summary: dict) -> str | None:
    """The policy whose pairs are printed: the headline learned policy where summary.json
    holds a pair of it, else the first policy it holds a pair of (e.g. a tuned policy
    against the others when no learned policy ran); None without pairs."""
    firsts = [pair.partition("/")[0] for pair in summary.get("paired", {})]
    learned = (summary.get("headline") or {}).get("learned")
    return learned if learned in firsts else (firsts[0] if firsts else None)


def _pairs_of(summary: dict, subject: str) -> list:
    """``(opponent, {scenario: pair})`` of ``subject``, in summary.json's order."""
    return [(pair.partition("/")[2], by) for pair, by in summary.get("paired", {}).items()
            if pair.partition("/")[0] == subject]


def _paired_heading(summary: dict, subject: str, opponents: list) -> str:
    rival = (summary.get("headline") or {}).get("classical")
    named = f" (headline opponent: {rival})" if rival in opponents else ""
    return f"Paired, {subject} against each classical policy on the same episodes{named}"


def print_paired(summary: dict, cols: list, file, width: int | None) -> None:
    """The paired comparison of :func:`paired_subject` with each opponent, per scenario."""
    subject = paired_subject(summary)
    if subject is None:
        return
    pairs = _pairs_of(summary, subject)
    pols = policies_of(summary)
    split = ", ".join(summary.get("meta", {}).get("split", [])) or "?"
    _say(_paired_heading(summary, subject, [b for b, _ in pairs])
         + ". ratio: its mean RMS error over the opponent's, with the paired 95% CI; "
         "P(better): the probability that its episode has the lower RMS error, with its 95% "
         "CI.", file, width)
    for c in cols:
        rows = []
        for b, by in pairs:
            p = by.get(c, {}).get("rms_error")
            if p is not None:
                rows.append([b, f"{p['ratio']:.3g}", _ci(p["ci_low"], p["ci_high"]),
                             f"{p['poi']:.2f}", _ci(p["poi_ci_low"], p["poi_ci_high"], ".2f")])
        if rows:
            print(f"\n{c}: {_episodes_note(pols, c, split)}", file=file)
            print_grid(["opponent", "ratio", "95% CI", "P(better)", "95% CI"], rows, file,
                       width, INDENT)


def print_spread(summary: dict, cols: list, file, width: int | None) -> None:
    """The within- and between-pipeline spread of the learned policies."""
    pols = policies_of(summary)
    spread = [(name, c, pol[c]["pipeline"]) for name, pol in pols.items() for c in cols
              if "pipeline" in pol.get(c, {}) and pol[c]["pipeline"]["runs"] > 1]
    if not spread:
        return
    _say("RMS error spread of the learned policies: within a pipeline (std over episodes of "
         "one training seed, mean over seeds) and between pipelines (std of the training "
         "seeds' means; their range).", file, width)
    rows = [[name, c, f"{s['within_std']:.3g}", f"{s['between_std']:.3g}",
             f"{s['between_range'][0]:.3g}-{s['between_range'][1]:.3g}", str(s["runs"])]
            for name, c, s in spread]
    print_grid(["policy", "scenario", "within", "between", "range", "seeds"], rows, file, width)


# -- the wide layout (lfdo-eval --wide): a column per scenario ---------------------------------
def _table_cell(name: str, cell) -> str:
    """One cell of the wide main table: ``IQM [CI]``, the ratios and a divergence count."""
    if cell is None or "rms_error" not in cell:
        return "n/a"
    txt = fmt_iqm(cell["rms_error"])
    if "rms_ratio_to_reference" in cell and name != "reference":
        txt += f" x{cell['rms_ratio_to_reference']:.2f}[{cell['effort_ratio_to_reference']:.2f}]"
    if cell.get("diverged"):
        txt += f" !{cell['diverged']}div"
    return txt


def print_main_wide(summary: dict, cols: list, file) -> None:
    pols = policies_of(summary)
    split = ", ".join(summary.get("meta", {}).get("split", [])) or "?"
    ratios = " (x mean ratio to reference; effort ratio in brackets)" \
        if _has_reference(pols, cols) else ""
    print(f"\nRMS position tracking error on split {split}, IQM [95% CI] over training seeds "
          f"x episodes{ratios}; !Ndiv: N episodes diverged", file=file)
    body = [[name] + [_table_cell(name, pol.get(c)) for c in cols] for name, pol in pols.items()]
    print_grid(["policy"] + cols, body, file, None)


def print_tails_wide(summary: dict, cols: list, file) -> None:
    pols = policies_of(summary)
    fams = _families(pols, cols)
    if not fams:
        return
    print("\nTails of the RMS error per family: mean / median / p90 / max [95% CI], "
          "divergence rate", file=file)
    for c in fams:
        print(f"  {c}:", file=file)
        rows = []
        for name, pol in pols.items():
            cell = pol.get(c)
            if cell is None or "median" not in cell.get("rms_error", {}):
                continue
            m, d = cell["rms_error"], cell["divergence_rate"]
            rows.append([f"    {name}"] + [fmt_stat(m, k) for k in ("mean", "median", "p90",
                                                                      "max")]
                        + [f"{d['value']:.2f} {_ci(d['ci_low'], d['ci_high'], '.2f')}"])
        print_grid(["    policy", "mean", "median", "p90", "max", "diverged"], rows, file, None)


def print_paired_wide(summary: dict, cols: list, file) -> None:
    subject = paired_subject(summary)
    if subject is None:
        return
    pairs = _pairs_of(summary, subject)
    print("\n" + _paired_heading(summary, subject, [b for b, _ in pairs])
          + ": ratio of mean RMS error [95% CI], P(episode better) [95% CI]", file=file)
    rows = []
    for b, by in pairs:
        cells = []
        for c in cols:
            p = by.get(c, {}).get("rms_error")
            cells.append("n/a" if p is None else
                         f"{p['ratio']:.2f} {_ci(p['ci_low'], p['ci_high'], '.2f')} "
                         f"P={p['poi']:.2f} {_ci(p['poi_ci_low'], p['poi_ci_high'], '.2f')}")
        rows.append([f"vs {b}"] + cells)
    print_grid(["opponent"] + cols, rows, file, None)


def print_table(summary: dict, scenarios: list | None = None, file=None, wide: bool = False,
                width: int = WIDTH) -> None:
    """Print the tables of ``summary`` (a summary.json's content) for ``scenarios`` (in
    that order; None: every scenario of the summary, in its order): the header of what
    ran, the RMS tracking error (IQM [95% CI] over training seeds x episodes, the ratios of
    the means to ``reference`` where it ran), the tails of the families (mean, median, p90,
    max, divergence rate), the paired comparison of the headline policy with each
    classical policy (whenever the summary holds one of its pairs) and the learned
    policies' within- and between-pipeline spread. Every line fits ``width`` columns
    unless ``wide`` (the layout with a column per scenario) or a single cell and policy
    name are longer than it."""
    file = sys.stdout if file is None else file
    cols = _columns(policies_of(summary), scenarios)
    print_header(summary, cols, file, None if wide else width)
    if wide:
        print_main_wide(summary, cols, file)
        print_tails_wide(summary, cols, file)
        print_paired_wide(summary, cols, file)
    else:
        print_main(summary, cols, file, width)
        print_tails(summary, cols, file, width)
        print_paired(summary, cols, file, width)
    print_spread(summary, cols, file, None if wide else width)


def main(argv=None) -> None:
    """``python -m lfdo_env.baselines.evaluation.table SUMMARY [--wide]``."""
    p = argparse.ArgumentParser(prog="python -m lfdo_env.baselines.evaluation.table",
                                description="Print the tables of an lfdo-eval run from its "
                                            "summary.json.", formatter_class=HelpFormatter)
    p.add_argument("summary", help="an lfdo-eval run's summary.json (e.g. results/summary.json)")
    p.add_argument("--wide", action="store_true",
                   help="one row per policy and a column per scenario, lines as long as they "
                        "need (lfdo-eval --wide)")
    args = p.parse_args(argv)
    try:
        print_table(read_summary(args.summary), wide=args.wide)
    except ConfigError as exc:
        print(f"{p.prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    except BrokenPipeError:  # e.g. piped into head: stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        raise SystemExit(1) from None


def read_summary(path) -> dict:
    """A summary.json's content; ConfigError naming ``summary`` if it is not one."""
    try:
        summary = json.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"summary: cannot read {str(path)!r} ({exc.strerror or exc})") \
            from None
    except ValueError as exc:
        raise ConfigError(f"summary: {str(path)!r} is not JSON ({exc})") from None
    if not isinstance(summary, dict) or not isinstance(summary.get("meta"), dict):
        raise ConfigError(f"summary: {str(path)!r} is not an lfdo-eval summary.json "
                          "(no 'meta')")
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
