"""examples/residual_diagnosis.py: where the residuals on the paper's controller lose, by
actuator gain; its table in docs/pilots.md is rendered from its data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import load_script
from lfdo_env.envs.families import FAMILIES


def _diagnosis():
    return load_script("examples/residual_diagnosis.py")


def test_the_table_is_rendered_from_its_dev_data_and_a_hand_edit_is_caught(tmp_path,
                                                                            monkeypatch):
    mod = _diagnosis()
    res = json.loads(mod.DATA.read_text())
    assert res["seeds"].startswith("DEV_SEEDS[:") and "--split dev" in res["command"]
    assert list(res["families"]) == list(mod.FAMILIES)
    for per in res["families"].values():
        for s in per.values():  # every episode in exactly one bin
            assert sum(b["episodes"] for b in s["bins"]) == s["episodes"]
    assert mod.render(check=True) == 0
    page = tmp_path / "pilots.md"
    page.write_text(mod.PAGE.read_text().replace("| 0.7-0.8 |", "| 0.7-0.9 |", 1))
    monkeypatch.setattr(mod, "PAGE", page)
    assert mod.render(check=True) == 1


def test_summarise_bins_by_gain_and_pairs_by_episode():
    mod = _diagnosis()
    gain = [0.35, 0.55, 0.58, 0.75, 1.0]
    base = [1.0, 2.0, 4.0, 1.0, 2.0]
    res = [3.0, 2.0, 2.0, 0.5, 1.0]  # worse, equal, better, better, better
    s = mod.summarise(gain, base, res)
    by = {tuple(b["gain"]): b for b in s["bins"]}
    assert by[(0.3, 0.5)] == {"gain": [0.3, 0.5], "episodes": 1, "median_ratio": 3.0,
                              "worse": 1.0, "ratio_of_means": 3.0}
    assert by[(0.5, 0.6)]["episodes"] == 2 and by[(0.5, 0.6)]["median_ratio"] == 0.75
    assert by[(0.5, 0.6)]["ratio_of_means"] == pytest.approx(4.0 / 6.0)
    assert by[(0.6, 0.7)]["episodes"] == 0 and by[(0.6, 0.7)]["median_ratio"] is None
    assert by[(0.8, 1.0)]["episodes"] == 1  # the top edge is inside the last bin
    assert s["ratio_of_means"] == pytest.approx(8.5 / 10.0)
    assert s["corr_log_ratio_gain"] < -0.5  # the loss falls as the gain rises


@pytest.mark.parametrize("family", ["uncertain-gain", "compound"])
def test_the_gains_are_the_episodes_lfdo_eval_plays(family):
    mod = _diagnosis()
    got = mod.episode_gains(family, 3)
    lo, hi = FAMILIES[family].gain_range
    assert all(lo <= g <= hi for g in got) and len(set(got)) == 3
    from lfdo_env.baselines.evaluation.jobs import episode_seed, make_eval_env

    env = make_eval_env(family)
    env.reset(seed=episode_seed(family, 2, "dev"))
    assert got[2] == float(np.mean(env.scenario.input_gain_vec))
