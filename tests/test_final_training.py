"""The final-training script: its commands are valid lfdo-train runs of the recipes it
documents, and its mixture is the robustness suite."""

import dataclasses
import json

import pytest

from lfdo_env.baselines import final_training as ft
from lfdo_env.baselines.evaluation.jobs import ROBUSTNESS
from lfdo_env.baselines.selection import write_csv
from lfdo_env.baselines.train_residual import check_args, parse_args


def test_robust_mixture_is_train_and_every_robustness_family():
    fams = ft.ROBUST_FAMILY.split("+")
    assert fams[0] == "train" and sorted(fams[1:]) == sorted(ROBUSTNESS)


def test_every_command_parses_and_checks_with_its_recipe(tmp_path):
    cmds = ft.commands(tmp_path)
    assert len(cmds) == sum(map(len, ft.ORDERS_OF.values())) * len(ft.SEEDS)
    assert {(n, o) for n, o, *_ in cmds} == {(n, o) for n, os in ft.ORDERS_OF.items() for o in os}
    for name, order, seed, out, argv in cmds:
        args = parse_args(argv[1:])
        assert args.residual_scale == "auto" and args.reward == "log-tracking"
        check_args(dataclasses.replace(args, residual_scale="5"))  # test seeds, gains, bases
        assert (args.order, args.seed, str(out)) == (order, seed, argv[argv.index("--out") + 1])
        assert (args.controller == "lqr-tuned") == name.endswith("-lqr")
        assert (args.family == ft.ROBUST_FAMILY) == ("robust" in name)
        assert args.obs_specs == ("robust" in name)
        assert args.obs_integral and args.zero_init and args.warmup_steps > 0
        assert args.total_timesteps == ft.STEPS and args.checkpoint_freq == ft.CHECKPOINT_EVERY


def test_shipped_final_models_record_the_command_and_validation_that_chose_them():
    """Each shipped file of a final recipe holds the command ``list`` prints for it and the
    validation that selected it (on validation seeds only)."""
    listed = {f"{n}-order{o}-seed{s}": " ".join(a) for n, o, s, _, a in ft.commands()}
    shipped = [p for p in ft.MODELS.glob("*.json") if p.stem in listed]
    if not shipped:
        pytest.skip("no final models shipped")
    assert len(shipped) == len(listed)
    for p in shipped:
        cfg = json.loads(p.read_text())
        assert cfg["command"] == listed[p.stem]
        assert cfg["validation"]["seeds"].startswith("VALIDATION_SEEDS[")


def _fake_run(out, name, seed, best, ratios):
    """A finished, selected run: model.zip, config.json, two checkpoints, validation files."""
    (out / "checkpoints").mkdir(parents=True)
    (out / "model.zip").write_text(f"{name}{seed}final")
    (out / "config.json").write_text(json.dumps({"args": {"seed": seed}}))
    rows = []
    for k, r in ratios.items():
        stem = out / "checkpoints" / f"ckpt_{k}_steps"
        stem.with_suffix(".zip").write_text(f"{name}{seed}@{k}")
        stem.with_suffix(".json").write_text(json.dumps({"args": {"seed": seed}, "at": k}))
        rows.append({"steps": k, "checkpoint": f"checkpoints/ckpt_{k}_steps.zip",
                     "family": "train", "ratio": r, "ci_low": r, "ci_high": r, "episodes": 4,
                     "mean_rms": r, "base_mean_rms": 1.0, "diverged": 0, "base_diverged": 0,
                     "sha1": "x"})
    write_csv(out / "validation.csv", rows)
    (out / "validation.json").write_text(json.dumps(
        {"seeds": "VALIDATION_SEEDS[0:4]", "better_than_base": best is not None,
         "best": {"checkpoint": None if best is None else f"checkpoints/ckpt_{best}_steps.zip"}}))


def test_ship_copies_the_selected_checkpoints_with_their_commands(tmp_path):
    """ship copies each run's selected checkpoint (its zip and json, with the command and
    the validation added); a run whose best is the zero residual ships its lowest
    checkpoint, marked; other policies' and other orders' files stay; a run missing or
    unselected refuses before anything is written."""
    runs, models = tmp_path / "runs", tmp_path / "models"
    models.mkdir()
    (models / "residual-ppo-lqr-order2-seed9.zip").write_text("old")  # replaced
    (models / "residual-ppo-order1-seed0.zip").write_text("other order")  # not retrained: kept
    cmds = ft.commands(runs)
    first = cmds[0]
    _fake_run(first[3], first[0], first[2], 400, {400: 0.9, 800: 0.95})
    with pytest.raises(SystemExit, match="unfinished runs"):
        ft.ship(runs, models)
    assert (models / "residual-ppo-lqr-order2-seed9.zip").exists()
    for name, _order, seed, out, _argv in cmds[1:]:
        best = None if (name, seed) == ("residual-ppo-robust", 1) else 800
        _fake_run(out, name, seed, best, {400: 0.9, 800: 0.95} if best is None
                  else {400: 0.99, 800: 0.97})
    got = ft.ship(runs, models)
    assert len(got) == sum(map(len, ft.ORDERS_OF.values())) * len(ft.SEEDS)
    assert not (models / "residual-ppo-lqr-order2-seed9.zip").exists()
    assert (models / "residual-ppo-order1-seed0.zip").read_text() == "other order"
    assert not list(models.glob("*.tmp"))
    assert (models / "residual-ppo-lqr-order2-seed0.zip").read_text() == "residual-ppo-lqr0@400"
    cfg = json.loads((models / "residual-ppo-lqr-order2-seed1.json").read_text())
    assert cfg["at"] == 800 and cfg["validation"]["better_than_base"] is True
    assert "--obs-integral" in cfg["command"]
    marked = json.loads((models / "residual-ppo-robust-order2-seed1.json").read_text())
    assert (models / "residual-ppo-robust-order2-seed1.zip").read_text() == \
        "residual-ppo-robust1@400"
    assert marked["validation"]["better_than_base"] is False
    assert marked["validation"]["shipped_despite"]
