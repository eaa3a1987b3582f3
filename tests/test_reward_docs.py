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
