"""The final-training script: its commands are valid lfdo-train runs of the recipes it
documents, and its mixture is the robustness suite."""

import json

import pytest

from lfdo_env.baselines import final_training as ft
from lfdo_env.baselines.evaluation.jobs import ROBUSTNESS
from lfdo_env.baselines.train_residual import check_args, parse_args


def test_robust_mixture_is_train_and_every_robustness_family():
    fams = ft.ROBUST_FAMILY.split("+")
    assert fams[0] == "train" and sorted(fams[1:]) == sorted(ROBUSTNESS)


def test_every_command_parses_and_checks_with_its_recipe(tmp_path):
    cmds = ft.commands(tmp_path)
    assert len(cmds) == len(ft.RECIPES) * len(ft.SEEDS) * 2
    for name, order, seed, out, argv in cmds:
        args = parse_args(argv[1:])
        check_args(args)  # refuses test seeds, bad gains, unknown base controllers
        assert (args.order, args.seed, str(out)) == (order, seed, argv[argv.index("--out") + 1])
        assert (args.controller == "lqr-tuned") == name.endswith("-lqr")
        assert (args.family == ft.ROBUST_FAMILY) == ("robust" in name)
        assert args.obs_specs == ("robust" in name)


def test_shipped_final_models_record_the_command_that_trained_them():
    """Each shipped file of a final recipe holds the command ``list`` prints for it."""
    listed = {f"{n}-order{o}-seed{s}": " ".join(a) for n, o, s, _, a in ft.commands()}
    shipped = [p for p in ft.MODELS.glob("*.json") if p.stem in listed]
    if not shipped:
        pytest.skip("no final models shipped")
    assert len(shipped) == len(listed)
    for p in shipped:
        assert json.loads(p.read_text())["command"] == listed[p.stem]


def test_ship_copies_finished_runs_of_the_chosen_orders_with_their_commands(tmp_path):
    runs, models = tmp_path / "runs", tmp_path / "models"
    models.mkdir()
    (models / "residual-ppo-lqr-order2-seed9.zip").write_text("old")  # replaced
    (models / "residual-ppo-lqr-order1-seed0.zip").write_text("other order")  # kept
    (models / "residual-ppo-order2-seed0.zip").write_text("another policy")  # kept
    for name, order, seed, out, _argv in ft.commands(runs):
        if order == 2:
            out.mkdir(parents=True)
            (out / "model.zip").write_text(f"{name}{seed}")
            (out / "config.json").write_text(json.dumps({"args": {"seed": seed}}))
    with pytest.raises(SystemExit, match="unfinished runs"):
        ft.ship(runs, models)  # order 1 is missing
    got = ft.ship(runs, models, orders=(2,))
    assert len(got) == len(ft.RECIPES) * len(ft.SEEDS)
    assert not (models / "residual-ppo-lqr-order2-seed9.zip").exists()
    assert (models / "residual-ppo-lqr-order1-seed0.zip").read_text() == "other order"
    assert (models / "residual-ppo-order2-seed0.zip").exists()
    cfg = json.loads((models / "residual-ppo-robust-order2-seed1.json").read_text())
    assert cfg["args"]["seed"] == 1 and "--obs-specs" in cfg["command"]
    assert (models / "residual-ppo-robust-order2-seed1.zip").read_text() == "residual-ppo-robust1"
