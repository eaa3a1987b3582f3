"""lfdo-eval after its split into lfdo_env.baselines.evaluation: the public per-episode
metrics (the very rows of results.csv), the --out / --overwrite rules, one compile notice
per run, help texts that state the true defaults, and a table whose columns never merge."""

import argparse
import ast
import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import lfdo_env as L

pytest.importorskip("rliable", reason="needs rliable (the eval extra)")
pytestmark = pytest.mark.integration
from lfdo_env import EpisodeRecorder  # noqa: E402  (the top-level name users import)
from lfdo_env.baselines import distill as ds  # noqa: E402
from lfdo_env.baselines import evaluate as ev  # noqa: E402
from lfdo_env.baselines import sweep as sw  # noqa: E402
from lfdo_env.baselines import train_residual as tr  # noqa: E402
from lfdo_env.envs.families import HELDOUT_SEEDS  # noqa: E402

QUICK = ["--workers", "1", "--no-progress", "--no-figure", "--no-pareto"]
PACKAGE = Path(ev.__file__).parent / "evaluation"


def _results(out: Path) -> list:
    return list(csv.DictReader(open(out / "results.csv", newline="")))


def _as_csv(row: dict) -> dict:
    """A row as results.csv writes it (6 significant digits), every value a string."""
    return {k: str(v) for k, v in ev._csv_row(row).items()}


# -- episode_metrics: the rows of lfdo-eval, from a user's own rollout -----------------------------
@pytest.mark.slow
def test_episode_metrics_recomputes_lfdo_evals_rows_from_a_user_rollout(tmp_path):
    out = tmp_path / "res"
    ev.evaluate(["--policies", "reference", "consensus", "residual-ppo", "--scenarios",
                 "paper-first-order", "heldout", "--n-seeds", "2", "--split", "dev",
                 "--out", str(out)] + QUICK)
    rows = {(r["policy"], r["scenario"], r["seed"], r["train_seed"]): r for r in _results(out)}
    seed = ev.train_seeds("residual-ppo", 2)[0]
    cases = [("reference", "paper-first-order", 0, None), ("consensus", "heldout", 1, None),
             ("residual-ppo", "heldout", 1, seed)]
    for policy, scenario, k, ts in cases:
        # the user's rollout: their env, their loop, their policy; the recorder records
        if policy == "residual-ppo":
            learned = L.load_policy("residual-ppo", order=2, train_seed=ts)
            env, act = learned.make_env("paper", family=scenario), learned
        else:
            kw = {"family": scenario} if scenario == "heldout" else {}
            env = L.make_env("paper" if kw else scenario, controller=policy, **kw)
            act = lambda obs: {a: np.zeros(1, np.float32) for a in obs}  # noqa: E731
        env = EpisodeRecorder(env)
        obs, _ = env.reset(seed=HELDOUT_SEEDS[k] if scenario == "heldout" else None)
        while env.agents:
            obs, _, term, trunc, _ = env.step(act(obs))
        got = L.episode_metrics(env, policy=policy, scenario=scenario, seed=k, train_seed=ts,
                                split="dev")
        assert list(got) == list(ev.COLUMNS)
        want = rows[(policy, scenario, str(k), "" if ts is None else str(ts))]
        assert _as_csv(got) == want, (policy, scenario)
    # a Trajectory of lfdo_env.simulate is an episode too: the paper-first-order row again
    got = L.episode_metrics(L.simulate("paper-first-order"), policy="reference",
                            scenario="paper-first-order", seed=0, split="dev")
    assert _as_csv(got) == rows[("reference", "paper-first-order", "0", "")]


def test_episode_metrics_is_the_code_lfdo_eval_rows_come_from(monkeypatch):
    from lfdo_env.baselines.evaluation import rollout

    calls = []
    real = rollout.episode_metrics
    monkeypatch.setattr(rollout, "episode_metrics",
                        lambda *a, **k: calls.append(a) or real(*a, **k))
    row = ev.run_episode(ev.Job("reference", "paper-first-order", 0))
    assert len(calls) == 1 and row["status"] == "ok"


def test_episode_metrics_explains_an_env_without_recorder():
    with pytest.raises(TypeError, match="EpisodeRecorder"):
        L.episode_metrics(L.make_env("paper"))
    with pytest.raises(RuntimeError, match="reset"):
        EpisodeRecorder(L.make_env("paper")).trajectory()


def test_episode_metrics_export_imports_no_torch():
    code = ("import sys, lfdo_env; f = lfdo_env.episode_metrics; "
            "print(f.__module__, 'torch' in sys.modules, 'stable_baselines3' in sys.modules)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.stdout.split() == ["lfdo_env.metrics", "False", "False"], \
        res.stderr


# -- --out, --resume, --overwrite ------------------------------------------------------------------
def _snapshot(d: Path) -> dict:
    return {str(p.relative_to(d)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(d.rglob("*"))}


def _earlier_run(d: Path) -> None:
    """A directory holding an earlier run's outputs and a file of the user's."""
    d.mkdir()
    (d / "results.csv").write_text(",".join(ev.COLUMNS) + "\nstale,paper,0\n")
    (d / "summary.json").write_text("{}")
    (d / "curves").mkdir()
    np.save(d / "curves" / "old-policy.npy", np.zeros((2, 3)))
    (d / "notes.txt").write_text("mine")


def _eval_exit(argv, capsys) -> tuple:
    with pytest.raises(SystemExit) as exc:
        ev.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    return exc.value.code, err


def test_a_non_empty_out_is_refused_and_left_as_it_was(tmp_path, capsys):
    out = tmp_path / "res"
    _earlier_run(out)
    before = _snapshot(out)
    code, err = _eval_exit(["--policies", "reference", "--scenarios", "paper-first-order",
                            "--out", str(out)] + QUICK, capsys)
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith("lfdo-eval: error: out:") and repr(str(out)) in err[0]
    assert "--resume" in err[0] and "--overwrite" in err[0]
    assert _snapshot(out) == before


def test_overwrite_replaces_the_earlier_outputs_and_keeps_other_files(tmp_path, capsys):
    out = tmp_path / "res"
    _earlier_run(out)
    ev.evaluate(["--policies", "reference", "--scenarios", "paper-first-order", "--overwrite",
                 "--out", str(out)] + QUICK)
    rows = _results(out)
    assert [(r["policy"], r["scenario"]) for r in rows] == [("reference", "paper-first-order")]
    assert (out / "notes.txt").read_text() == "mine"
    assert not (out / "curves").exists()  # only the stale curve was in it
    assert set(os.listdir(out)) - set(ev.OUTPUT_FILES) == {"notes.txt"}
    assert (out / "summary.json").read_text() != "{}"


def test_overwrite_removes_nothing_when_another_argument_is_bad(tmp_path, capsys):
    out = tmp_path / "res"
    _earlier_run(out)
    before = _snapshot(out)
    code, err = _eval_exit(["--policies", "reference", "--n-seeds", "0", "--overwrite",
                            "--out", str(out)] + QUICK, capsys)
    assert code == 2 and len(err) == 1 and "n_seeds" in err[0]
    assert _snapshot(out) == before


def test_resume_and_overwrite_together_are_refused(tmp_path, capsys):
    out = tmp_path / "res"
    _earlier_run(out)
    before = _snapshot(out)
    code, err = _eval_exit(["--resume", "--overwrite", "--out", str(out)] + QUICK, capsys)
    assert code == 2 and len(err) == 1 and "not both" in err[0]
    assert _snapshot(out) == before


def test_an_empty_out_is_an_error_naming_out(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, err = _eval_exit(["--policies", "reference", "--out", ""] + QUICK, capsys)
    assert code == 2 and len(err) == 1 and "--out" in err[0], err
    assert err[0].startswith("lfdo-eval: error: out:")
    assert os.listdir(tmp_path) == []


def test_an_empty_or_absent_out_is_fine_without_flags(tmp_path):
    (tmp_path / "empty").mkdir()
    for out in (tmp_path / "empty", tmp_path / "absent"):
        ev.evaluate(["--policies", "reference", "--scenarios", "paper-first-order",
                     "--out", str(out)] + QUICK)
        assert len(_results(out)) == 1


# -- the numba compile notice: once per run, before the progress bar -------------------------------
@pytest.mark.slow
def test_the_compile_notice_comes_once_before_the_progress_bar(tmp_path):
    """A cold numba cache (a fresh NUMBA_CACHE_DIR): every kernel compiles. The parent
    announces it, once per kernel set, before the bar; the two workers print nothing."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    res = subprocess.run([sys.executable, "-m", "lfdo_env.baselines.evaluate", "--policies",
                          "reference", "consensus", "--scenarios", "paper", "noisy", "--n-seeds",
                          "2", "--workers", "2", "--no-figure", "--no-pareto", "--out",
                          str(tmp_path / "res")], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    notices = [ln for ln in res.stderr.splitlines() if ln.startswith("lfdo_env: compiling")]
    assert notices, res.stderr[-3000:]  # the cache was cold: something compiled
    assert len(notices) == len(set(notices)), notices  # each notice once, not once per worker
    bar = res.stderr.find("episodes")
    assert bar > 0 and all(res.stderr.find(n) < bar for n in notices), res.stderr[-3000:]


# -- help texts ------------------------------------------------------------------------------------
PARSERS = {"lfdo-eval": ev.build_parser, "lfdo-train": tr.build_parser,
           "lfdo-distill": ds.build_parser, "lfdo-sweep": sw.build_parser}


def _helps(parser: argparse.ArgumentParser) -> list:
    """``(action, its help as printed)`` for every option but -h."""
    fmt = parser._get_formatter()
    return [(a, " ".join(fmt._expand_help(a).split())) for a in parser._actions
            if a.help and not isinstance(a, argparse._HelpAction)]


@pytest.mark.parametrize("prog", sorted(PARSERS))
def test_help_texts_state_true_defaults_without_markup(prog):
    parser = PARSERS[prog]()
    text = parser.format_help()
    assert "``" not in text and not re.search(r":[a-z]+:`", text), text
    assert "(default: )" not in text and "default: None" not in text
    for action, help in _helps(parser):
        name = action.option_strings[0]
        assert help.count("(default") <= 1, (name, help)  # one default, not two that differ
        d = action.default
        if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
            continue  # a switch: off unless given
        assert "default" in help, (name, help)
        if isinstance(action, argparse.BooleanOptionalAction):
            shown = action.option_strings[0 if d else 1]
            assert f"(default: {shown})" in help, (name, help)
        elif isinstance(d, (list, tuple)):
            assert all(str(v) in help for v in d), (name, help)
        elif d not in (None, ""):
            assert str(d) in help, (name, help)
        if d in (None, ""):  # what the absent value means, in words
            assert re.search(r"default: [a-z]", help), (name, help)


def test_workers_default_is_this_machines_cores():
    args = ev.parse_args([])
    assert args.workers == (os.cpu_count() or 1)
    assert ev.parse_args(["--ray"]).workers == 0  # with Ray: every CPU of the cluster
    assert f"this machine's cores, {os.cpu_count() or 1}" in dict(
        (a.dest, h) for a, h in _helps(ev.build_parser()))["workers"]


# -- the printed table -----------------------------------------------------------------------------
def _cell(iqm, ratio=None, diverged=0):
    c = {"rms_error": {"iqm": iqm, "ci_low": iqm * 0.9, "ci_high": iqm * 1.1, "mean": iqm},
         "diverged": diverged}
    if ratio is not None:
        c.update(rms_ratio_to_reference=ratio, effort_ratio_to_reference=ratio)
    return c


def test_wide_table_columns_never_merge_with_a_long_policy_name(capsys):
    import io

    long = "residual-ppo-distilled-with-a-very-long-user-given-name"
    summary = {"reference": {"paper": _cell(0.123456), "heldout": _cell(1.5)},
               long: {"paper": _cell(1234.5678, 10004.5, diverged=12345),
                      "heldout": _cell(0.0001, 0.001)},
               "x": {"heldout": _cell(2.0, 1.3)}}
    buf = io.StringIO()
    ev.print_table(summary, ["paper", "heldout", "ood-fast"], file=buf, wide=True)
    lines = buf.getvalue().strip().splitlines()
    lines = lines[[k for k, s in enumerate(lines) if s.startswith("policy")][0]:]
    head = lines[0].split()
    assert head == ["policy", "paper", "heldout"]
    ends = [m.end() for m in re.finditer(r"\S+", lines[0])][1:]  # right edges of the columns
    for line in lines[1:]:
        cells = re.split(r" {2,}", line.strip())
        assert len(cells) == 3, line  # never merged: at least two spaces between cells
        for c, end in zip(cells[1:], ends, strict=False):  # right-aligned under their headers
            assert line[:end].endswith(c), (line, c)
    assert lines[2].startswith(long + "  ")
    assert "!12345div" in lines[2] and "n/a" in lines[3]


# -- the layout ------------------------------------------------------------------------------------
def test_no_function_of_the_evaluation_is_over_80_lines_or_8_parameters():
    for path in sorted(PACKAGE.glob("*.py")) + [PACKAGE.parent / "evaluate.py"]:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = node.args
                n = len(a.posonlyargs + a.args + a.kwonlyargs) + bool(a.vararg) + bool(a.kwarg)
                lines = node.end_lineno - node.lineno + 1
                assert lines <= 80 and n <= 8, f"{path.name}:{node.lineno} {node.name}: " \
                                               f"{lines} lines, {n} parameters"


def test_the_old_module_keeps_its_names_and_entry_point():
    for name in ("main", "evaluate", "Job", "run_episode", "run_group", "run_jobs", "run_all",
                 "summarise", "pareto_sweep", "read_rows", "RowWriter", "rms_error", "effort",
                 "add_policy", "train_seeds", "tuned_gains", "read_tuned", "make_eval_env",
                 "iqm", "poi", "improvement", "parse_args", "validate", "COLUMNS", "_CACHE"):
        assert hasattr(ev, name), name
    from importlib.metadata import entry_points

    eps = {e.name: e.value for e in entry_points(group="console_scripts")}
    assert eps.get("lfdo-eval") == "lfdo_env.baselines.evaluate:main"
