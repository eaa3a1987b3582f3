"""Every tagged Python block of the README and of the docs pages (``docs/*.md``) runs
(``<!-- snippet: NAME; needs: MODULES -->`` before a ```python block). A block whose
framework is not installed here is skipped with the reason; CI runs this file again in
each extra's environment. The generated pages (results, model cards) must equal what
``docs/render_results.py`` renders from the committed data."""

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
PAGES = [README] + sorted(DOCS.glob("*.md"))
_SNIPPET = re.compile(r"<!-- snippet: ([\w-]+); needs: ([^>]*?) -->\s*```python\n(.*?)```", re.S)


def snippets(path: Path = None):
    """(page, name, needed modules, code) of every tagged block of ``path`` (all pages when
    None)."""
    out = []
    for page in [path] if path else PAGES:
        for m in _SNIPPET.finditer(page.read_text()):
            out.append((page.relative_to(ROOT).as_posix(), m.group(1),
                        [x.strip() for x in m.group(2).split(",") if x.strip()], m.group(3)))
    return out


def _installed(module: str) -> bool:
    """``module`` is importable here: present, and its own dependencies too (``ray.rllib``
    is present wherever ``ray[tune]`` is, but imports only with the ``rllib`` extra's
    packages), checked in a child process so that nothing heavy loads into this one."""
    try:
        if importlib.util.find_spec(module) is None:
            return False
    except ModuleNotFoundError:
        return False
    if module.split(".")[0] in CORE:
        return True
    res = subprocess.run([sys.executable, "-c", f"import {module}"], capture_output=True,
                         timeout=300)
    return res.returncode == 0


def test_the_readme_has_its_snippets():
    assert [s[1] for s in snippets(README)] == ["quickstart", "load_policy", "evaluate-policy",
                                                "import-module", "plain-sb3"]


def test_the_docs_have_their_snippets():
    names = [s[1] for s in snippets()]
    assert len(names) == len(set(names)), "snippet names must be unique across pages"
    integrations = [s[1] for s in snippets(DOCS / "integrations.md")]
    assert integrations == ["sb3", "load_policy_scenario", "supersuit", "rllib", "torchrl",
                            "torchrl-video",
                            "tianshou", "skrl"]
    assert {"robustness", "envs-tour", "index-quickstart"} <= set(names)


def test_every_python_block_is_tagged():
    """An untagged ```python block would silently escape the test."""
    for page in PAGES:
        text = page.read_text()
        blocks = len(re.findall(r"^```python$", text, re.M))
        assert blocks == len(snippets(page)), f"{page.name}: a python block lacks its tag"


CORE = {"numpy", "numba", "scipy", "gymnasium", "pettingzoo"}
"""Modules of lfdo_env's own dependencies: a block that needs another one is integration."""


@pytest.mark.parametrize("page, name, needs, code", [
    pytest.param(*s, id=f"{s[0]}:{s[1]}",
                 marks=[pytest.mark.integration] if set(s[2]) - CORE else [])
    for s in snippets()])
def test_snippet_runs(page, name, needs, code, tmp_path):
    missing = [m for m in needs if not _installed(m)]
    if missing:
        pytest.skip(f"{page}:{name} needs {missing}, not installed here (CI runs it in the "
                    "environment of its extra)")
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, f"{page}:{name}:\n{res.stderr[-3000:]}"


def _renderer():
    spec = importlib.util.spec_from_file_location("render_results", DOCS / "render_results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_generated_pages_match_their_data():
    """docs/results.md, docs/model-cards.md and README.md's generated blocks are rendered
    from docs/data/ (lfdo-eval output) and baselines/models/*.json: a page edited by hand,
    or data changed without rerunning ``python docs/render_results.py``, fails here."""
    pages = _renderer().render()
    assert "../README.md" in pages
    for fname, text in pages.items():
        assert (DOCS / fname).read_text() == text, \
            f"docs/{fname} is stale: run python docs/render_results.py"


def test_the_readme_leads_with_the_paired_test_comparison():
    """The README's results come from the test split and lead with the headline pair."""
    import json

    summary = json.loads((DOCS / "data" / "default" / "summary.json").read_text())
    assert summary["meta"]["split"] == ["test"]
    head = summary["headline"]
    text = README.read_text()
    block = text[text.index("<!-- results:headline -->"):text.index("<!-- /results:headline -->")]
    assert f"`{head['learned']}`" in block and f"`{head['classical']}`" in block
    p = summary["paired"][f"{head['learned']}/{head['classical']}"]["heldout"]["rms_error"]
    assert f"{p['ratio']:.2f} [{p['ci_low']:.2f}, {p['ci_high']:.2f}], P = {p['poi']:.2f}" in block
    # every measured number of the README's results part is inside a generated block
    part = text[text.index("## The main job"):text.index("## Tests")]
    prose = re.sub(r"```.*?```", "", part, flags=re.S)
    prose = re.sub(r"<!-- results:(\w+) -->.*?<!-- /results:\1 -->", "", prose, flags=re.S)
    prose = re.sub(r"`[^`]*`|\[[^\]]*\]\([^)]*\)|<[^>]*>", "", prose)
    typed = [t for t in re.findall(r"\b\d+(?:\.\d+)? ?(?:s\b|min\b|minutes\b|x\b|%)", prose)
             if t.replace(" ", "") != "95%"]  # the intervals' level is a definition
    assert not typed, f"README: measured numbers typed by hand: {typed}"


@pytest.mark.slow(minutes=6)  # the longest test: scheduled first (conftest.py)
def test_a_fresh_lfdo_eval_reproduces_the_committed_summary(tmp_path):
    """The committed docs/data/default/summary.json is what the main job gives now (several
    minutes: the whole default lfdo-eval)."""
    import json

    pytest.importorskip("rliable")
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "eval"
    res = subprocess.run([sys.executable, "-m", "lfdo_env.baselines.evaluate", "--out", str(out),
                          "--no-progress", "--no-figure"], capture_output=True, text=True,
                         timeout=3600)
    assert res.returncode == 0, res.stderr[-3000:]
    fresh = json.loads((out / "summary.json").read_text())
    committed = json.loads((DOCS / "data" / "default" / "summary.json").read_text())
    _assert_same_summary(fresh, committed)


LEARNED_REL = 5e-3
"""How far a number that a learned policy's network computed may move from the committed
one: torch's CPU kernels may round differently on another CPU (their code paths follow
the instruction set), and a closed loop carries that on. Measured on an AMD EPYC without
AVX-512 against the committed data (made on another machine): 18 numbers moved, all
learned, the largest by 5.4e-4 (besides the spread of equal seeds, ~1e-16, which
``LEARNED_ABS`` covers). Everything else, classical
policies and their pairs included, must match exactly."""
LEARNED_ABS = 1e-12


def _assert_same_summary(fresh, committed, path=(), learned=False):
    """``fresh == committed``, except that floats under a learned policy's entry (its own
    key, or a ``paired`` key naming it) may differ by :data:`LEARNED_REL`."""
    from lfdo_env.registry import policy_names

    names = set(policy_names(("learned",)))
    where = "/".join(map(str, path)) or "summary"
    if isinstance(committed, dict):
        assert isinstance(fresh, dict) and fresh.keys() == committed.keys(), where
        for k, v in committed.items():
            mine = learned or k in names or (path[-1:] == ("paired",)
                                             and bool(set(str(k).split("/")) & names))
            _assert_same_summary(fresh[k], v, path + (k,), mine)
    elif isinstance(committed, list):
        assert isinstance(fresh, list) and len(fresh) == len(committed), where
        for i, (a, b) in enumerate(zip(fresh, committed, strict=True)):
            _assert_same_summary(a, b, path + (i,), learned)
    elif learned and isinstance(committed, float) and isinstance(fresh, float):
        assert fresh == pytest.approx(committed, rel=LEARNED_REL, abs=LEARNED_ABS), where
    else:
        assert fresh == committed, where


def test_summary_comparison_is_exact_for_classical_and_tolerant_for_learned():
    committed = json.loads((DOCS / "data" / "default" / "summary.json").read_text())
    _assert_same_summary(committed, committed)
    bumped = json.loads(json.dumps(committed))
    bumped["residual-ppo"]["heldout"]["rms_error"]["mean"] *= 1 + 1e-4
    _assert_same_summary(bumped, committed)  # a learned number, within LEARNED_REL
    bumped["residual-ppo"]["heldout"]["rms_error"]["mean"] *= 1.1
    with pytest.raises(AssertionError, match="residual-ppo/heldout/rms_error/mean"):
        _assert_same_summary(bumped, committed)
    bumped = json.loads(json.dumps(committed))
    bumped["lqr-tuned"]["heldout"]["rms_error"]["mean"] *= 1 + 1e-15
    with pytest.raises(AssertionError, match="lqr-tuned/heldout"):
        _assert_same_summary(bumped, committed)  # classical: exact


def test_committed_data_is_small():
    for p in (DOCS / "data").rglob("*"):
        if p.is_file():
            # summary.json grows with policies x scenarios (16 x 5 in the main job)
            assert p.stat().st_size < 300_000, p


def test_readme_is_short_and_pages_cite_no_tracker():
    assert len(README.read_text().splitlines()) <= 300
    for page in PAGES:
        hit = re.search(r"\b(?:issue|ticket|PR) ?#?\d+", page.read_text(), re.I)
        assert hit is None, f"{page.name}: {hit.group(0)!r}"


def test_the_strongest_classical_policy_of_a_family_never_diverged_there():
    """The per-family opponent of the results page: the classical policy with the lowest
    mean RMS error among those with no diverged episode (a learned policy is never one,
    nor a policy no learned one is paired with), and each learned policy's verdict on
    the family is read from its pair with that opponent."""
    r = _renderer()

    def cell(mean, div=0):
        return {"rms_error": {"mean": mean, "iqm": mean, "ci_low": mean, "ci_high": mean},
                "diverged": div, "episodes": 10}

    pair = {"ratio": 1.5, "ci_low": 1.2, "ci_high": 1.9, "poi": 0.1, "poi_ci_low": 0.0,
            "poi_ci_high": 0.2, "n": 10}
    summary = {"reference": {"f": cell(5.0)}, "lqr-tuned": {"f": cell(0.1, div=3)},
               "adrc-tuned": {"f": cell(0.3)}, "unpaired": {"f": cell(0.01)},
               "residual-ppo-lqr": {"f": cell(0.2)},
               "paired": {f"residual-ppo-lqr/{b}": {"f": {"rms_error": pair}}
                          for b in ("reference", "lqr-tuned", "adrc-tuned")},
               "meta": {}}
    assert r.strongest_on(summary, "f") == "adrc-tuned"
    table = r.family_table(summary, ("residual-ppo-lqr",))
    assert "`adrc-tuned` 0.3" in table and "0.1 (3/10 diverged)" in table
    assert "loses on `f`" in r.family_verdicts(summary, ("residual-ppo-lqr",))
    # against its own base (the model config's controller, lqr-tuned): worse on f
    assert r.base_of("residual-ppo-lqr") == "lqr-tuned" and r.base_of("residual-ppo") == \
        "reference" and r.base_of("residual-ppo-ug") == "reference-tuned-uncertain-gain" \
        and r.base_of("residual-ppo-directed") == "reference-tuned-directed"
    assert r.own_base_verdicts(summary, ("residual-ppo-lqr",)) == (
        "- `residual-ppo-lqr` against its base `lqr-tuned`: worse on `f`; the largest upper "
        "end 1.90 (`f`), the smallest ratio 1.50 (`f`).")
    # a ratio at or below 0.80 is named (the robustness target's depth); 0.81 is not
    for ratio, tail in ((0.8, "; at or below 0.80x its base on `f`."), (0.81, ".")):
        deep = {**summary, "paired": {"residual-ppo-lqr/lqr-tuned": {"f": {"rms_error": {
            **pair, "ratio": ratio, "ci_low": ratio - 0.05, "ci_high": ratio + 0.05}}}}}
        assert r.own_base_verdicts(deep, ("residual-ppo-lqr",)).endswith(
            f"the smallest ratio {ratio:.2f} (`f`){tail}")
        assert r.deep_bases(deep, ("residual-ppo-lqr",)) == (["lqr-tuned"] if ratio <= 0.8
                                                             else [])


def test_the_robustness_target_is_met_only_below_the_bar_everywhere_and_deep_on_three():
    """target_verdict: met when no upper end against the base exceeds 1.01 and the ratio
    is at or below 0.80 on three of the six target families; otherwise it says which
    half is missed, naming the families above 1.01."""
    r = _renderer()

    def summary(cells):
        return {"residual-ppo-lqr": {f: {} for f in cells}, "lqr-tuned": {},
                "paired": {"residual-ppo-lqr/lqr-tuned": {f: {"rms_error": {
                    "ratio": a, "ci_low": a - 0.05, "ci_high": b}} for f, (a, b) in
                    cells.items()}}, "meta": {}}

    deep3 = {"attack-links": (0.7, 0.75), "attack-ramp": (0.8, 0.85), "byzantine": (0.6, 0.7)}
    ok = summary({**deep3, "heldout": (0.9, 1.01)})
    assert r.target_verdict(ok, ("residual-ppo-lqr",)).endswith("Met by `residual-ppo-lqr`.")
    assert r.target_met(ok, ("residual-ppo-lqr",)) == ["residual-ppo-lqr"]
    # an upper end of 1.011 on one family is a miss, named
    above = summary({**deep3, "compound": (0.96, 1.011)})
    text = r.target_verdict(above, ("residual-ppo-lqr",))
    assert "No shipped residual meets it." in text
    assert text.endswith("- `residual-ppo-lqr`: an upper end above 1.01 on `compound`.")
    assert r.target_met(above, ("residual-ppo-lqr",)) == []
    # deep on two of the six (heldout does not count), never above 1.01
    two = summary({"attack-links": (0.7, 0.75), "byzantine": (0.6, 0.7),
                   "heldout": (0.5, 0.6), "attack-ramp": (0.81, 0.9)})
    assert r.target_verdict(two, ("residual-ppo-lqr",)).endswith(
        "- `residual-ppo-lqr`: at or below 0.80x on 2 of the six.")


def test_the_trimmed_robustness_summary_renders_like_the_full_one():
    """docs/data/robustness/summary.json is trim_summary of lfdo-eval's file: the results
    page's robustness section reads the same from the trimmed copy as from a full summary
    (the main job's, which has the same structure)."""
    import json

    r = _renderer()
    full = json.loads((DOCS / "data" / "default" / "summary.json").read_text())
    trimmed = r.trim_summary(full)
    assert r.robustness_section(trimmed) == r.robustness_section(full)
    assert len(json.dumps(trimmed)) < len(json.dumps(full)) / 2
