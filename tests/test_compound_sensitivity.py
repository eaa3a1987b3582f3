"""examples/compound_sensitivity.py: why no residual meets the robustness target on
``compound``; its probes, its variants of ``compound`` and its table in docs/pilots.md,
rendered from its dev data."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from conftest import load_script
from lfdo_env import list_families
from lfdo_env.checkpoints.check import ENV_OPTION_KEYS, check_policy
from lfdo_env.envs.families import FAMILIES
from lfdo_env.registry import policy_names


@pytest.fixture
def probe(monkeypatch):
    monkeypatch.delenv("LFDO_COMPOUND_PROBE", raising=False)
    return load_script("examples/compound_sensitivity.py")


def test_the_table_is_rendered_from_its_dev_data_and_a_hand_edit_is_caught(probe, tmp_path,
                                                                            monkeypatch):
    res = json.loads(probe.DATA.read_text())
    assert res["seeds"].startswith("DEV_SEEDS[:") and "--split dev" in res["eval"]
    assert res["command"].startswith("python examples/compound_sensitivity.py measure")
    assert list(res["families"]) == list(probe.VARIANTS)
    want = [probe.probe_name(e) for e in probe.EPSILONS] + [probe.SHIPPED]
    for f in res["families"].values():
        assert list(f["residuals"]) == want
        for c in f["residuals"].values():
            assert c["ci"][0] <= c["ratio"] <= c["ci"][1] and c["min"] <= c["max"]
            assert c["above"] + c["below"] <= f["episodes"]
    assert probe.render(check=True) == 0
    page = tmp_path / "pilots.md"
    page.write_text(probe.PAGE.read_text().replace("| `compound-no-switch` | no switching |",
                                                   "| `compound-no-switch` | none |", 1))
    monkeypatch.setattr(probe, "PAGE", page)
    assert probe.render(check=True) == 1


def test_importing_the_script_registers_no_family_and_no_policy(probe):
    """The variants and probes exist only where measure sets LFDO_COMPOUND_PROBE."""
    assert not set(probe.VARIANTS) - {"compound"} & set(list_families())
    assert not {probe.probe_name(e) for e in probe.EPSILONS} & set(policy_names())


def test_each_variant_is_compound_with_only_its_named_fields_changed(probe):
    base = dataclasses.asdict(FAMILIES["compound"])
    got = probe.variants()
    assert list(got) == list(probe.VARIANTS) and got["compound"] is FAMILIES["compound"]
    for name, (change, _) in probe.VARIANTS.items():
        fam = dataclasses.asdict(got[name])
        diff = {k for k in base if fam[k] != base[k]}
        assert diff == (set(change) | {"name"} if change else set()), name
        assert all(fam[k] == v for k, v in change.items()) and fam["name"] == name
    assert got["compound-random-switch"].switching == FAMILIES["compound"].switching > 0


def test_the_constant_probe_acts_in_the_shipped_models_options(probe):
    opts = probe.residual_options()
    cfg = json.loads(probe.MODEL_CONFIG.read_text())["env_kwargs"]
    assert set(opts) <= set(ENV_OPTION_KEYS) and opts["controller"] == probe.BASE
    assert opts["residual_scale"] == cfg["residual_scale"] and opts["control"] == "residual"
    pol = probe.Constant(0.01, opts)
    check_policy(pol, "constant-0.01", scenario="paper")
    out = pol(np.zeros((7, 19), np.float32))
    assert out.shape == (7, 1) and out.dtype == np.float32 and np.all(out == np.float32(0.01))


def test_spread_pairs_by_episode_and_counts_the_moved_ones(probe):
    base = {0: 1.0, 1: 2.0, 2: 4.0, 3: 1.0}
    other = {3: 1.1, 0: 1.3, 1: 2.0, 2: 1.0}  # worse, equal, better, slightly worse
    assert probe.spread(base, other) == {"min": 0.25, "max": 1.3, "above": 1, "below": 1}
