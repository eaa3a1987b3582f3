"""What lfdo-eval prints (lfdo_env.baselines.evaluation.table): every line of the default
layout within 100 columns on the default run's summary (the committed docs/data one), the
wide layout as before with --wide, headers that say what ran, the paired block whenever
summary.json holds a pair, and help texts that never break a name across lines."""

import io
import json
import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rliable", reason="needs rliable (the eval extra)")
pytestmark = pytest.mark.integration
from lfdo_env.baselines import distill as ds  # noqa: E402
from lfdo_env.baselines import evaluate as ev  # noqa: E402
from lfdo_env.baselines import sweep as sw  # noqa: E402
from lfdo_env.baselines import train_residual as tr  # noqa: E402
from lfdo_env.baselines.evaluation import table  # noqa: E402
from lfdo_env.baselines.evaluation.stats import policies_of, summarise  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "docs" / "data"
DEFAULT = DATA / "default" / "summary.json"
"""The default run's summary.json behind the docs (``lfdo-eval``, docs/data/provenance.json)."""
ROBUSTNESS = DATA / "robustness" / "summary.json"


def _printed(summary: dict, scenarios=None, **kw) -> list:
    buf = io.StringIO()
    table.print_table(summary, scenarios, file=buf, **kw)
    return buf.getvalue().splitlines()


def _section(lines: list, title: str) -> list:
    """The lines of the section whose paragraph starts with ``title``, to the next one."""
    start = next(k for k, s in enumerate(lines) if s.startswith(title))
    ends = [k for k in range(start + 1, len(lines))
            if lines[k - 1] == "" and re.match(r"(RMS|Tails|Paired)", lines[k])]
    return lines[start:ends[0] if ends else len(lines)]


def _rows(policies: dict, scenarios: list, n_seeds: int = 6, split: str = "dev") -> list:
    """results.csv rows of made-up episodes: ``policies`` maps a name to its scale (its
    RMS error's) and its training seeds (None: a deterministic controller)."""
    rng = np.random.default_rng(3)
    rows = []
    for pol, (scale, train) in policies.items():
        for scen in scenarios:
            for seed in range(1 if scen.startswith("paper") else n_seeds):
                for ts in train or [""]:
                    row = ev.empty_row(ev.Job(pol, scen, seed, None if ts == "" else ts,
                                              split=split))
                    rms = scale * (1 + 0.1 * seed) * rng.uniform(0.9, 1.1)
                    row.update(rms_error=rms, max_error=2 * rms, final_rms_error=rms / 2,
                               vel_rms_error=rms, effort=10 + scale, tracking_effort=5.0,
                               peak_u=3.0, peak_u_transient=2.0, u_total_variation=1.0,
                               status="ok", diverged=False, bound_held="",
                               order=ev.scenario_order(scen), n_followers=6)
                    rows.append(row)
    return rows


# -- 100 columns ---------------------------------------------------------------------------------
@pytest.mark.parametrize("path", [DEFAULT, ROBUSTNESS], ids=["default", "robustness"])
def test_every_line_of_the_default_layout_fits_100_columns(path):
    summary = json.loads(path.read_text())
    lines = _printed(summary)
    long = [s for s in lines if len(s) > table.WIDTH]
    assert not long, long[:3]
    wide = _printed(summary, wide=True)
    assert max(map(len, wide)) > 140  # the wide layout does not fit: this test can fail
    pols = policies_of(summary)
    main = _section(lines, "RMS position tracking error")
    for scen in dict.fromkeys(c for p in pols.values() for c in p):
        assert any(s.startswith(f"{scen}: ") for s in main), scen
        for name, pol in pols.items():  # every cell whole: the IQM and its interval
            if scen in pol:
                m = pol[scen]["rms_error"]
                assert any(s.split()[:2] == [name, f"{m['iqm']:.3g}"]
                           and f"[{m['ci_low']:.3g}, {m['ci_high']:.3g}]" in s
                           for s in main), (scen, name)


def test_the_default_runs_tables_say_what_each_column_is():
    summary = json.loads(DEFAULT.read_text())
    lines = _printed(summary, list(ev.DEFAULT_SCENARIOS))
    text = "\n".join(lines)
    assert not re.search(r"x\d+\.\d+\[|!\d+div", text)  # no cryptic cells (x0.01[1.24])
    heads = [s.split() for s in lines if s.strip().startswith("policy")]
    assert ["policy", "IQM", "95%", "CI", "error/ref", "effort/ref", "episodes",
            "diverged"] in heads
    assert ["policy", "mean", "median", "p90", "max", "diverged"] in heads
    assert "error/ref and effort/ref: the mean RMS error and the mean effort as multiples of " \
           "reference's" in " ".join(lines)
    main = _section(lines, "RMS position tracking error")
    lqr = next(s.split() for s in main if s.split()[:1] == ["lqr-tuned"])  # under paper
    cell = summary["lqr-tuned"]["paper"]
    assert lqr[4:] == [f"{cell['rms_ratio_to_reference']:.3g}",
                       f"{cell['effort_ratio_to_reference']:.3g}", "1", "0"]


def test_a_long_policy_name_splits_the_table_and_cells_stay_whole():
    long = "my-own-policy-" + "x" * 56  # 70 characters: no room for every column beside it
    summary = json.loads(DEFAULT.read_text())
    summary = {long: summary["residual-ppo-lqr"], "reference": summary["reference"],
               "meta": summary["meta"]}
    lines = _printed(summary, ["paper", "heldout"])
    assert max(map(len, lines)) <= table.WIDTH
    assert sum(s.strip().startswith("policy ") for s in lines) > 2 * 2  # parts of each table
    cell = summary[long]["heldout"]
    for value in (f"{cell['rms_error']['iqm']:.3g}", f"{cell['rms_ratio_to_reference']:.3g}",
                  str(cell["episodes"]), f"{cell['rms_error']['p90']:.3g}"):
        assert any(s.split()[0] == long and value in s.split()[1:] for s in lines if s), value
    ci = f"[{cell['rms_error']['ci_low']:.3g}, {cell['rms_error']['ci_high']:.3g}]"
    assert any(s.startswith(f"  {long}") and s.endswith(ci) for s in lines)


def test_print_grid_splits_columns_and_repeats_the_first():
    buf = io.StringIO()
    table.print_grid(["name", "a", "b", "c"], [["x" * 10, "1" * 8, "2" * 8, "3" * 8]], buf,
                     width=30)
    parts = buf.getvalue().split("\n\n")
    assert [p.splitlines()[0].split() for p in parts] == [["name", "a", "b"], ["name", "c"]]
    assert parts[0].splitlines()[1] == "x" * 10 + "  " + "1" * 8 + "  " + "2" * 8
    buf = io.StringIO()
    table.print_grid(["name", "a", "b", "c"], [["x", "1", "2", "3"]], buf, width=None)
    assert buf.getvalue().splitlines() == ["name  a  b  c", "x     1  2  3"]


# -- --wide ----------------------------------------------------------------------------------------
def test_wide_keeps_the_column_per_scenario_layout():
    summary = json.loads(DEFAULT.read_text())
    scens = list(ev.DEFAULT_SCENARIOS)
    lines = _printed(summary, scens, wide=True)
    head = next(s for s in lines if s.startswith("policy "))
    assert head.split() == ["policy"] + scens
    row = next(s for s in lines if s.startswith("lqr-tuned "))
    cells = re.split(r" {2,}", row.strip())[1:]
    for scen, got in zip(scens, cells, strict=True):
        c = summary["lqr-tuned"][scen]
        assert got == f"{ev.fmt_iqm(c['rms_error'])} x{c['rms_ratio_to_reference']:.2f}" \
                      f"[{c['effort_ratio_to_reference']:.2f}]"
    assert any(s.startswith("vs lqr-tuned ") and "P=" in s for s in lines)
    assert "--wide" in ev.build_parser().format_help()
    assert ev.parse_args(["--wide"]).wide and not ev.parse_args([]).wide


@pytest.mark.slow
def test_lfdo_eval_prints_the_layout_it_is_asked_for(tmp_path, capsys):
    quick = ["--policies", "reference", "lqr-tuned", "--scenarios", "paper", "--workers", "1",
             "--no-progress", "--no-figure", "--no-pareto"]
    ev.evaluate(quick + ["--out", str(tmp_path / "a")])
    narrow = capsys.readouterr().out.splitlines()
    assert max(map(len, narrow)) <= table.WIDTH
    assert any(s.split()[:2] == ["policy", "IQM"] for s in narrow)
    ev.evaluate(quick + ["--wide", "--out", str(tmp_path / "b")])
    wide = capsys.readouterr().out.splitlines()
    assert any(s.split() == ["policy", "paper"] for s in wide)


# -- headers that say what ran; the paired block ------------------------------------------------
def test_without_reference_no_ratio_column_and_the_paired_block_prints():
    rows = _rows({"residual-ppo-lqr": (0.9, [0, 1, 2]), "lqr-tuned": (1.0, None)},
                 ["paper", "heldout"])
    summary = summarise(rows, reps=200)
    assert "residual-ppo-lqr/lqr-tuned" in summary["paired"]
    for wide in (False, True):
        lines = _printed(summary, ["paper", "heldout"], wide=wide)
        text = "\n".join(lines)
        assert "reference" not in text and "ratio to" not in text, text
        assert "Paired, residual-ppo-lqr against each classical policy" in text
        paired = _section(lines, "Paired")
        pair = summary["paired"]["residual-ppo-lqr/lqr-tuned"]
        rows_ = [s.split() for s in paired if s.split()[:1] in (["lqr-tuned"], ["vs"])]
        if wide:
            assert rows_[0][:3] == ["vs", "lqr-tuned", f"{pair['paper']['rms_error']['ratio']:.2f}"]
        else:
            assert [r[:2] for r in rows_] == [
                ["lqr-tuned", f"{pair[s]['rms_error']['ratio']:.3g}"] for s in ("paper", "heldout")]


def test_the_header_names_the_split_the_seeds_and_the_training_seeds():
    rows = _rows({"reference": (5.0, None), "residual-ppo": (1.0, [0, 1, 2]),
                  "consensus": (20.0, None)}, ["paper", "heldout"], n_seeds=7)
    summary = summarise(rows, reps=200)
    lines = _printed(summary, ["paper", "heldout"])
    head = " ".join(lines[:4])
    assert "lfdo-eval on split dev: 3 policies; paper: one deterministic episode; heldout: 7 " \
           "episode seeds; a learned policy runs every episode once per training seed (3)." \
           in head
    assert "heldout: 7 episode seeds of split dev" in lines
    main = _section(lines, "RMS position tracking error on split dev")
    assert "error/ref" in " ".join(main)  # reference ran: its ratios
    heldout = main[main.index("heldout: 7 episode seeds of split dev"):]
    ppo = next(s.split() for s in heldout if s.startswith("  residual-ppo "))
    assert ppo[-2:] == ["21", "0"]  # 3 training seeds x 7 episodes, none diverged
    # no pair of a learned or tuned policy (consensus is no opponent): no paired heading
    assert "Paired" in " ".join(lines)  # residual-ppo against reference
    summary["paired"] = {}
    assert not any(s.startswith("Paired") for s in _printed(summary, ["paper", "heldout"]))


def test_without_a_learned_policy_the_paired_block_is_of_a_tuned_one():
    rows = _rows({"reference": (5.0, None), "reference-tuned": (1.0, None),
                  "lqr-tuned": (1.2, None)}, ["heldout"])
    summary = summarise(rows, reps=200)
    assert summary["headline"]["learned"] is None
    assert list(summary["paired"]) == ["reference-tuned/reference", "reference-tuned/lqr-tuned"]
    paired = _section(_printed(summary, ["heldout"]), "Paired, reference-tuned against")
    assert [s.split()[0] for s in paired if s.startswith("  ")][1:] == ["reference", "lqr-tuned"]


def test_the_tables_print_again_from_a_summary_file(tmp_path, capsys):
    f = tmp_path / "summary.json"
    f.write_text(DEFAULT.read_text())
    table.main([str(f)])
    assert capsys.readouterr().out.splitlines() == _printed(json.loads(DEFAULT.read_text()))
    for bad, why in (("nope.json", "cannot read"), (__file__, "is not JSON")):
        with pytest.raises(SystemExit) as exc:
            table.main([bad])
        err = capsys.readouterr().err.strip()
        assert exc.value.code == 2 and len(err.splitlines()) == 1
        assert "error: summary: " in err and why in err, err


# -- help that never breaks a name -----------------------------------------------------------------
PARSERS = {"lfdo-eval": ev.build_parser, "lfdo-train": tr.build_parser,
           "lfdo-distill": ds.build_parser, "lfdo-sweep": sw.build_parser}


@pytest.mark.parametrize("prog", sorted(PARSERS))
def test_help_never_breaks_a_name_across_lines(prog, monkeypatch):
    monkeypatch.setenv("COLUMNS", "60")  # argparse reads the terminal's width from it
    parser = PARSERS[prog]()
    words = set(parser.format_help().split())
    fmt = parser._get_formatter()
    texts = [fmt._expand_help(a) for a in parser._actions if a.help] + [parser.description]
    for text in texts:
        for w in text.split():
            if "-" in w.strip("-"):  # a hyphenated name (or option, or file): on one line
                assert w in words, w
    if prog == "lfdo-eval":
        assert set(ev.DEFAULT_POLICIES) <= {w.strip("(),") for w in words}
