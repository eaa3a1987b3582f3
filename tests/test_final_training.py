"""The final-training script: its commands are valid lfdo-train runs of the recipes it
documents, and its mixture is the robustness suite."""

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

from lfdo_env.baselines import final_training as ft
from lfdo_env.baselines.evaluation.jobs import ROBUSTNESS
from lfdo_env.baselines.selection import write_csv
from lfdo_env.baselines.train_residual import check_args, parse_args
from lfdo_env.checkpoints import config_path, resolve_model
from lfdo_env.errors import ConfigError
from lfdo_env.shipped import ship_aside


def test_robust_mixture_is_train_and_every_robustness_family():
    fams = ft.ROBUST_FAMILY.split("+")
    assert fams[0] == "train" and sorted(fams[1:]) == sorted(ROBUSTNESS)


def test_every_command_parses_and_checks_with_its_recipe(tmp_path):
    cmds = ft.commands(tmp_path)
    assert set(ft.ORDERS_OF) == set(ft.RECIPES)
    assert ft.ORDERS_OF["residual-ppo-ug"] == ft.ORDERS_OF["residual-ppo-directed"] == (2,)
    assert len(cmds) == sum(map(len, ft.ORDERS_OF.values())) * len(ft.SEEDS)
    assert {(n, o) for n, o, *_ in cmds} == {(n, o) for n, os in ft.ORDERS_OF.items() for o in os}
    for name, order, seed, out, argv in cmds:
        args = parse_args(argv[1:])
        assert args.residual_scale == "auto" and args.reward == "log-tracking"
        check_args(dataclasses.replace(args, residual_scale="5"))  # test seeds, gains, bases
        assert (args.order, args.seed, str(out)) == (order, seed, argv[argv.index("--out") + 1])
        assert (args.controller == "lqr-tuned") == name.endswith("-lqr")
        assert (args.controller == "reference-tuned-uncertain-gain") == name.endswith("-ug")
        assert (args.controller == "reference-tuned-directed") == name.endswith("-directed")
        assert (args.family == ft.ROBUST_FAMILY) == ("robust" in name)
        assert (args.family == "train+directed") == name.endswith("-directed")
        # selected on the members of the training mixture when it is one, else on train
        # and the two out-of-distribution families
        assert (ft.SELECT_FAMILIES[name] is None) == (args.family != "train")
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


SOURCE = resolve_model("residual-ppo", 2, 0)  # a real model and config: ship checks both


def _model(path, tag, **extra):
    """A copy of a shipped model at ``path`` told apart by its zip comment ``tag``
    (:func:`_tag`), with its config beside it (``extra`` added)."""
    path.write_bytes(SOURCE.read_bytes())
    with zipfile.ZipFile(path, "a") as z:
        z.comment = tag.encode()
    config_path(path).write_text(json.dumps({**json.loads(config_path(SOURCE).read_text()),
                                             **extra}))


def _tag(path) -> str:
    with zipfile.ZipFile(path) as z:
        return z.comment.decode()


def _fake_run(out, name, seed, best, ratios):
    """A finished, selected run: model.zip, config.json, two checkpoints, validation files."""
    (out / "checkpoints").mkdir(parents=True)
    _model(out / "model.zip", f"{name}{seed}final")
    rows = []
    for k, r in ratios.items():
        _model(out / "checkpoints" / f"ckpt_{k}_steps.zip", f"{name}{seed}@{k}", at=k)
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
    cmds = ft.commands(runs, orders=(2,))  # a retraining of order 2 only
    assert {c[1] for c in cmds} == {2} and {c[1] for c in ft.commands(runs)} == {1, 2}
    first = cmds[0]
    _fake_run(first[3], first[0], first[2], 400, {400: 0.9, 800: 0.95})
    with pytest.raises(SystemExit, match="unfinished runs"):
        ft.ship(runs, models, orders=(2,))
    assert (models / "residual-ppo-lqr-order2-seed9.zip").exists()
    for name, _order, seed, out, _argv in cmds[1:]:
        best = None if (name, seed) == ("residual-ppo-robust", 1) else 800
        _fake_run(out, name, seed, best, {400: 0.9, 800: 0.95} if best is None
                  else {400: 0.99, 800: 0.97})
    got = ft.ship(runs, models, orders=(2,))
    assert len(got) == len(ft.RECIPES) * len(ft.SEEDS)
    assert not (models / "residual-ppo-lqr-order2-seed9.zip").exists()
    assert (models / "residual-ppo-order1-seed0.zip").read_text() == "other order"
    assert not list(models.glob("*.tmp"))
    assert _tag(models / "residual-ppo-lqr-order2-seed0.zip") == "residual-ppo-lqr0@400"
    cfg = json.loads((models / "residual-ppo-lqr-order2-seed1.json").read_text())
    assert cfg["at"] == 800 and cfg["validation"]["better_than_base"] is True
    assert "--obs-integral" in cfg["command"]
    marked = json.loads((models / "residual-ppo-robust-order2-seed1.json").read_text())
    assert _tag(models / "residual-ppo-robust-order2-seed1.zip") == "residual-ppo-robust1@400"
    assert marked["validation"]["better_than_base"] is False
    assert marked["validation"]["shipped_despite"]


def test_a_retraining_of_some_policies_ships_theirs_and_keeps_the_others(tmp_path, capsys):
    """--policy limits list, run and ship: only the named policies' runs are listed or
    needed, and the other policies' files of the same order stay as they were."""
    robust = ("residual-ppo-robust", "residual-ppo-robust-lqr")
    assert ft.main(["list", "--order", "1", "--policy", *robust]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert len(listed) == len(robust) * len(ft.SEEDS)
    assert all("robust" in line and "--order 1" in line for line in listed)
    runs, models = tmp_path / "runs", tmp_path / "models"
    models.mkdir()
    (models / "residual-ppo-order1-seed0.zip").write_text("clean order 1: kept")
    (models / "residual-ppo-robust-order1-seed0.zip").write_text("old robust: replaced")
    for name, _order, seed, out, _argv in ft.commands(runs, (1,), robust):
        _fake_run(out, name, seed, 800, {400: 0.99, 800: 0.97})
    with pytest.raises(SystemExit, match="residual-ppo-lqr has unfinished runs"):
        ft.ship(runs, models, orders=(1,))  # without the filter every policy is needed
    got = ft.ship(runs, models, orders=(1,), policies=robust)
    assert got == sorted(f"{n}-order1-seed{s}" for n in robust for s in ft.SEEDS)
    assert (models / "residual-ppo-order1-seed0.zip").read_text() == "clean order 1: kept"
    assert _tag(models / "residual-ppo-robust-order1-seed0.zip") == "residual-ppo-robust0@800"
    with pytest.raises(SystemExit):
        ft.main(["list", "--policy", "residual-ppo-nope"])
    assert "invalid choice" in capsys.readouterr().err


def _snapshot(folder) -> dict:
    """Every file under ``folder``: relative path -> bytes."""
    folder = Path(folder)
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def ship_case(tmp_path):
    """Finished, selected runs of every command and an old ``models`` folder holding a
    previous set of those names (seeds 0-2 and a seed 9 the new set drops), another
    order's files, a tuned JSON and the ``.tmp`` leftover of an older ship."""
    runs, old = tmp_path / "runs", tmp_path / "old" / "models"
    for name, _order, seed, out, _argv in ft.commands(runs):
        _fake_run(out, name, seed, 800, {400: 0.99, 800: 0.97})
    old.mkdir(parents=True)
    for seed in (0, 1, 2, 9):
        for ext in ("zip", "json"):
            (old / f"residual-ppo-lqr-order2-seed{seed}.{ext}").write_text(f"old {seed}")
    (old / "residual-ppo-lqr-order2-seed1.zip.tmp").write_text("half a zip")
    (old / "residual-ppo-order1-seed0.zip").write_text("other order")
    (old / "classical-tuned.json").write_text("{}")
    return runs, old


def test_ship_refuses_a_corrupt_run_before_touching_the_old_set(ship_case, tmp_path):
    """A run's config that is not JSON, a truncated zip, a validation.json that is not JSON:
    one line naming the file, and the old set exactly as it was (nothing staged)."""
    runs, models = ship_case
    before = _snapshot(models)
    first, last = ft.commands(runs)[0][3], ft.commands(runs)[-1][3]
    cfg = first / "checkpoints" / "ckpt_800_steps.json"
    cfg.write_text(cfg.read_text()[:40])
    with pytest.raises(SystemExit, match=r"^ship: .*ckpt_800_steps\.json.* not JSON") as exc:
        ft.ship(runs, models)
    assert "\n" not in str(exc.value)
    _model(first / "checkpoints" / "ckpt_800_steps.zip", "again", at=800)
    zip_path = last / "checkpoints" / "ckpt_800_steps.zip"
    zip_path.write_bytes(zip_path.read_bytes()[:5000])
    with pytest.raises(SystemExit, match=r"^ship: .*ckpt_800_steps\.zip"):
        ft.ship(runs, models)
    _model(zip_path, "again", at=800)
    (last / "validation.json").write_text("{")
    with pytest.raises(SystemExit, match=r"^ship: .*validation\.json is unreadable or not JSON"):
        ft.ship(runs, models)
    assert _snapshot(models) == before
    assert sorted(p.name for p in models.parent.iterdir()) == ["models"]


class Killed(BaseException):
    """A kill, simulated: ship stops there and runs nothing after it (it catches no
    BaseException, nor does shutil, which handles OSError only)."""


OPS = ("rename", "replace", "link", "unlink", "rmdir", "mkdir")


def _kill_at(mp, n: int) -> list:
    """Make the ``n``-th file-system change (a rename, link, unlink, rmdir, mkdir or file
    copy) raise :class:`Killed` before it happens; returns the list of those seen."""
    seen = []

    def wrap(name, f):
        def op(*a, **kw):
            seen.append(name)
            if len(seen) == n:
                raise Killed
            return f(*a, **kw)
        return op

    for name in OPS:
        mp.setattr(os, name, wrap(name, getattr(os, name)))
    mp.setattr(shutil, "copyfile", wrap("copyfile", shutil.copyfile))
    return seen


def test_a_ship_interrupted_anywhere_leaves_the_old_set_or_the_new_one_whole(ship_case,
                                                                             tmp_path,
                                                                             monkeypatch):
    """Killed before each of its file-system changes in turn, ship leaves ``models`` the
    whole old set or the whole new one (between its two folder renames: missing, with both
    whole beside it), never seeds of both; the next ship finishes or cleans that up and
    ships the new set."""
    runs, template = ship_case
    plan = ft._plan(runs, ft.ORDERS)  # checked once here: the test is about the swap
    monkeypatch.setattr(ft, "_plan", lambda runs, orders, policies=None: plan)
    old = _snapshot(template)
    done = tmp_path / "done" / "models"
    shutil.copytree(template, done)
    ft.ship(runs, done)
    new = _snapshot(done)
    assert new != old and "residual-ppo-lqr-order2-seed9.zip" not in new
    assert not any(k.endswith(".tmp") for k in new) and new["classical-tuned.json"] == b"{}"
    n, seen = 0, []
    while True:
        n += 1
        models = tmp_path / f"kill{n}" / "models"
        shutil.copytree(template, models)
        with pytest.MonkeyPatch.context() as mp:
            seen = _kill_at(mp, n)
            try:
                ft.ship(runs, models)
                killed = False
            except Killed:
                killed = True
        staging, retired = ship_aside(models)
        where = f"killed at change {n} ({seen[-1]})"
        if models.exists():
            assert _snapshot(models) in (old, new), where
        else:
            assert _snapshot(staging) == new and _snapshot(retired) == old, where
        ft.ship(runs, models)  # the next ship
        assert _snapshot(models) == new and not staging.exists() and not retired.exists()
        shutil.rmtree(models.parent)
        if not killed:
            break
    assert n > 20 and {"rename", "copyfile", "unlink"} <= set(seen)


KILL = textwrap.dedent("""
    import os, shutil, signal, sys
    from pathlib import Path
    from lfdo_env.baselines import final_training as ft

    runs, models, what, k = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    seen = []
    def wrap(name, f):
        def op(*a, **kw):
            seen.append(name)
            if name == what and seen.count(name) == k:
                os.kill(os.getpid(), signal.SIGKILL)
            return f(*a, **kw)
        return op
    for name in ("rename", "link", "unlink", "rmdir", "mkdir"):
        setattr(os, name, wrap(name, getattr(os, name)))
    shutil.copyfile = wrap("copyfile", shutil.copyfile)
    ft.ship(Path(runs), Path(models))
""")


@pytest.mark.parametrize("what, k", [("copyfile", 5), ("rename", 2), ("unlink", 3)])
def test_a_ship_killed_with_sigkill_leaves_one_whole_set(ship_case, tmp_path, monkeypatch,
                                                         what, k):
    """A real SIGKILL while the new set is staged, between the two folder renames, and
    while the old set is removed: ``models`` is one whole set (or missing with both whole
    beside it, which the library's readers report), and the next ship finishes the job."""
    from lfdo_env import shipped

    runs, models = ship_case
    old = _snapshot(models)
    done = tmp_path / "done" / "models"
    shutil.copytree(models, done)
    ft.ship(runs, done)
    new = _snapshot(done)
    res = subprocess.run([sys.executable, "-c", KILL, str(runs), str(models), what, str(k)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == -9, res.stderr[-2000:]
    staging, retired = ship_aside(models)
    if what == "rename":  # killed before the second rename
        assert not models.exists()
        assert _snapshot(staging) == new and _snapshot(retired) == old
        monkeypatch.setattr(shipped, "_package_dir", lambda: models.parent)
        with pytest.raises(ConfigError, match=r"^models: .* was interrupted .*rerun it"):
            shipped.models_dir()
    else:
        assert _snapshot(models) == (old if what == "copyfile" else new)
        assert (staging if what == "copyfile" else retired).is_dir()
    ft.ship(runs, models)
    assert _snapshot(models) == new and not staging.exists() and not retired.exists()
