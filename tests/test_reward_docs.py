"""docs/reward.md and docs/pilots.md are rendered from their committed data, and the reward
shares reproduce from the episodes they were measured on."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, DOCS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("name", ["render_reward", "render_pilots"])
def test_rendered_blocks_are_fresh(name):
    assert _load(name).main(["--check"]) == 0, f"stale: python docs/{name}.py"


def test_collecting_a_pilot_adds_it_and_keeps_the_others(tmp_path, monkeypatch):
    """--collect adds the folder's pilot (flags, steps, its dev pairs) to the committed
    ones, replacing only a pilot of the same name; a test-split summary is refused."""
    mod = _load("render_pilots")
    data, page = tmp_path / "pilots.json", tmp_path / "pilots.md"
    data.write_text(mod.DATA.read_text())
    page.write_text(mod.PAGE.read_text())
    monkeypatch.setattr(mod, "DATA", data)
    monkeypatch.setattr(mod, "PAGE", page)
    monkeypatch.setattr(mod, "BENCHMARL", tmp_path / "none.json")
    old = json.loads(data.read_text())["pilots"]
    folder = tmp_path / "runs"
    (folder / "pilot-new").mkdir(parents=True)
    args = {"controller": "lqr-tuned", "seed": 3, "family": "train+attack-links"}
    (folder / "pilot-new" / "config.json").write_text(json.dumps(
        {"args": args, "follower_steps": 2_000_000, "env_kwargs": {"residual_scale": 5.0}}))
    cell = {"rms_error": {"ratio": 0.9, "ci_low": 0.8, "ci_high": 0.95}}
    summary = {"meta": {"split": ["dev"]},
               "paired": {"pilot-new/lqr-tuned": {"attack-links": cell},
                          "runs/pilot-new/model.zip/reference": {"heldout": cell},
                          "lqr-tuned/reference": {"attack-links": cell}}}
    (folder / "eval").mkdir()
    (folder / "eval" / "summary.json").write_text(json.dumps(summary))
    assert mod.main(["--collect", str(folder)]) == 0
    got = json.loads(data.read_text())["pilots"]
    assert {k: got[k] for k in old} == old and set(got) == set(old) | {"pilot-new"}
    assert got["pilot-new"]["dev"] == {
        "attack-links": {"ratio": 0.9, "ci": [0.8, 0.95], "base": "lqr-tuned"},
        "heldout": {"ratio": 0.9, "ci": [0.8, 0.95], "base": "reference"}}
    assert "--family train+attack-links" in got["pilot-new"]["flags"]
    assert "| pilot-new |" in page.read_text() and mod.main(["--check"]) == 0
    summary["meta"]["split"] = ["test"]
    (folder / "eval" / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(SystemExit, match="dev split only"):
        mod.main(["--collect", str(folder)])


@pytest.mark.parametrize("base,reward", [("lqr-tuned", "input"), ("reference", "log-tracking")])
def test_reward_shares_reproduce(base, reward):
    """One cell of docs/data/reward/shares.json, measured again on the same validation
    episodes, gives the same shares and returns (v0's 98% effort under lqr-tuned among
    them)."""
    mod = _load("render_reward")
    committed = json.loads(mod.DATA.read_text())
    want = next(c for c in committed["cells"]
                if (c["base"], c["reward"], c["family"]) == (base, reward, "train"))
    got = mod.measure(committed["episodes"], families=("train",), bases=(base,),
                      rewards=(reward,), quiet=True)["cells"][0]
    assert got["share"] == pytest.approx(want["share"], rel=1e-9)
    assert got["return_min"] == pytest.approx(want["return_min"], rel=1e-9)
    if (base, reward) == ("lqr-tuned", "input"):
        assert got["share"][2] > 0.95  # the input term: what no residual can change
    else:
        assert got["share"][0] > 0.85  # v1: the position error dominates


def test_the_dev_ranking_ranks_finite_bases_first_and_reproduces(tmp_path):
    """The bases' dev ranking (docs/pilots.md): per family, the policies that never
    diverged come first by mean RMS error (then the others); a test-split summary is
    refused; and one committed cell, the strongest base on ``attack-links``, is what its
    30 dev episodes give again."""
    import numpy as np

    from lfdo_env.baselines.evaluate import Job, run_episode

    mod = _load("render_pilots")
    cells = {"a": {"mean": 0.5, "diverged": 0, "episodes": 3},
             "b": {"mean": 0.1, "diverged": 1, "episodes": 3},
             "c": {"mean": 0.3, "diverged": 0, "episodes": 3}}
    assert mod.strongest(cells) == ["c", "a", "b"]
    summary = {"meta": {"split": ["test"]}, "paired": {},
               "x": {"heldout": {"rms_error": {"mean": 1.0}, "diverged": 0, "episodes": 1}}}
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(SystemExit, match="dev split only"):
        mod.collect_ranking(tmp_path, "cmd")
    summary["meta"]["split"] = ["dev"]
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    assert mod.collect_ranking(tmp_path, "cmd")["families"] == {
        "heldout": {"x": {"mean": 1.0, "diverged": 0, "episodes": 1}}}
    fam = json.loads(mod.RANKING.read_text())["families"]["attack-links"]
    best = mod.strongest(fam)[0]
    rms = [run_episode(Job(best, "attack-links", j, split="dev"))["rms_error"]
           for j in range(fam[best]["episodes"])]
    assert np.mean(rms) == pytest.approx(fam[best]["mean"], rel=1e-3)  # summary: 4 digits
