"""lfdo_env.metrics: the one table of metrics, lfdo-eval's row computed from it, and the
classical tuner scoring with the same functions (issue 28, item 4): on the uncertain-gain
family the tuner's tracking effort is lfdo-eval's, ``|g_i u_i + f_i - u_0 - f_0|^2``."""

import json
import subprocess
import sys

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env import metrics as lm
from lfdo_env.baselines import sweep, tuning
from lfdo_env.baselines.evaluate import Job, run_episode
from lfdo_env.core.simulate import record
from lfdo_env.envs.families import FAMILIES, VALIDATION_SEEDS, split_seeds

GAIN_FAMILIES = tuple(n for n, f in FAMILIES.items() if f.gain_range is not None)
DOC = json.loads(sweep.SHIPPED_JSON.read_text())


def _old_tracking_effort(tr) -> float:
    """The tuner's tracking effort before issue 28: without the input gain g_i."""
    w = tr.u + tr.f - tr.u0[:, None, :] - tr.f0[:, None, :]
    return lm.effort((w ** 2).sum(axis=-1), tr.scenario.dt)


def test_results_columns_are_unchanged():
    """results.csv's header, in order: the table's metrics between the key and the status
    (a reordered or renamed entry changes every results.csv)."""
    assert lm.COLUMNS == (
        "policy", "scenario", "split", "horizon", "window", "seed", "train_seed", "order",
        "n_followers", "rms_error", "max_error", "final_rms_error", "vel_rms_error", "effort",
        "tracking_effort", "peak_u", "peak_u_transient", "u_total_variation", "u0_est_error",
        "f0_est_error", "f_est_error", "v0_est_error", "v_est_error", "bound", "bound_held",
        "diverged", "status", "lambda_min_re", "lambda_max_angle", "snr_position",
        "snr_relative", "snr_leader_input", "snr_min")
    assert len(set(lm.METRIC_COLUMNS)) == len(lm.METRICS)
    assert all(m.better == "lower" for m in lm.METRICS)


@pytest.mark.parametrize("scenario", ["paper", "paper-first-order"])
def test_episode_metrics_is_the_table(scenario):
    """Each entry's function gives the row's value; first order leaves the velocity
    metrics empty."""
    tr = L.simulate(scenario)
    row = L.episode_metrics(tr, policy="reference", scenario=scenario, seed=0)
    vals = lm.metric_values(tr)
    assert list(vals) == list(lm.METRIC_COLUMNS)
    for name, v in vals.items():
        assert row[name] == v, name
    second = scenario == "paper"
    for name in ("vel_rms_error", "v0_est_error", "v_est_error"):
        assert (row[name] != "") == second, name
    assert row["rms_error"] == pytest.approx(lm.rms_error(
        np.linalg.norm(tr.x - tr.x0[:, None], axis=2)), rel=1e-15)
    assert lm.metric_values(tr, ["effort"]) == {"effort": row["effort"]}
    with pytest.raises(KeyError, match="unknown 'rms'"):
        lm.get_metric("rms")


def test_the_library_does_not_import_the_baselines():
    code = ("import sys, lfdo_env, lfdo_env.metrics; "
            "print(any(m.startswith('lfdo_env.baselines') for m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.stdout.split() == ["False"], res.stderr


def test_the_tuner_scores_lfdo_evals_numbers_on_uncertain_gains():
    """The same dev episodes of ``uncertain-gain`` through the tuner (one batched core call)
    and through lfdo-eval (the PettingZoo env and its recorder): the same numbers, tracking
    effort included, which the pre-issue-28 tuner (no g_i) got wrong by far."""
    fam, pick = "uncertain-gain", "reference-tuned-uncertain-gain"  # the family's own gains
    o = DOC["policies"][pick]["orders"]["2"]
    seeds = list(split_seeds("dev", fam)[:3])  # lfdo-eval --split dev's episodes 0, 1, 2
    sc = tuning.score("reference", 2, o["params"], seeds, fam, substeps=o["substeps"])
    assert sc["diverged"] == 0
    names = {m.tuner: m.name for m in tuning.SCORE_METRICS}
    assert set(names) == {"rms", "total_effort", "tracking_effort", "peak_u", "peak_u_transient"}
    for j in range(len(seeds)):
        row = run_episode(Job(pick, fam, j))
        assert row["status"] == "ok"
        for key, col in names.items():
            assert sc["per_episode"][j][key] == pytest.approx(row[col], rel=1e-9), key
    batch, n = tuning.dev_batch(2, o["options"], seeds, fam)
    trs = record(batch, n)
    gains = np.concatenate([tr.scenario.input_gain_vec for tr in trs])
    assert gains.min() < 0.9 and gains.max() <= 1.0  # the family's g_i ~ U(0.3, 1)
    old = np.array([_old_tracking_effort(tr) for tr in trs])
    new = np.array([p["tracking_effort"] for p in sc["per_episode"]])
    assert np.all(np.abs(old - new) > 0.05 * new)


def test_elsewhere_the_tuner_keeps_its_numbers():
    """Without input gains (``train``) the tuner's tracking effort is the old one (up to
    the rounding of the sum's order), and the other scores are lfdo-eval's."""
    params = tuning.paper_params("reference", 1)
    seeds = list(VALIDATION_SEEDS[:2])
    batch, n = tuning.dev_batch(1, tuning.options("reference", 1, params), seeds, "train")
    for tr in record(batch, n):
        got = tuning.episode_scores(tr)
        assert got["tracking_effort"] == pytest.approx(_old_tracking_effort(tr), rel=1e-13)
        row = L.episode_metrics(tr)
        assert got["rms"] == row["rms_error"] and got["total_effort"] == row["effort"]
        assert got["peak_u_transient"] == row["peak_u_transient"]


def test_no_shipped_pick_used_a_tracking_budget_on_a_gain_family():
    """What docs/baselines.md says of the shipped picks: on a family with input gains the
    only pick is reference-tuned-uncertain-gain, under a total-effort budget (not the
    tracking effort whose definition changed); its recorded dev tracking effort is the old
    definition's, and the tuner now scores it far lower (the old one counted ``(1 - g_i)
    u_i``, the input the weak actuators lose, as tracking input)."""
    on_gains = {n: e for n, e in DOC["policies"].items() if e["family"] in GAIN_FAMILIES}
    assert set(on_gains) == {"reference-tuned-uncertain-gain"}
    e = on_gains["reference-tuned-uncertain-gain"]
    assert e["budget"]["metric"] == "total"
    o = e["orders"]["2"]
    seeds = list(VALIDATION_SEEDS[:DOC["dev_seeds"]["count"]])
    batch, n = tuning.dev_batch(2, o["options"], seeds, e["family"])
    trs = record(batch, n)
    old = float(np.mean([_old_tracking_effort(tr) for tr in trs]))
    assert old == pytest.approx(o["dev"]["tracking_effort"], rel=1e-9)
    new = tuning.score("reference", 2, o["params"], seeds, e["family"],
                       substeps=o["substeps"])
    assert new["tracking_effort"] < 0.5 * old  # measured: 6.46e5 against 1.64e6
    assert new["total_effort"] == pytest.approx(o["dev"]["total_effort"], rel=1e-9)
