"""lfdo-distill: one student that acts like each family's teacher, saved like an lfdo-train
run, reproducible, and clear errors for bad arguments."""

import csv
import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
pytestmark = pytest.mark.integration

import lfdo_env as L  # noqa: E402
from lfdo_env.baselines.distill import DEFAULT_TEACHERS, distill, main  # noqa: E402
from lfdo_env.checkpoints import has_pickles  # noqa: E402
from lfdo_env.envs.families import HELDOUT_SEEDS  # noqa: E402
from lfdo_env.errors import ConfigError  # noqa: E402

SMALL = ["--teachers", "train=residual-ppo", "noisy=residual-ppo-robust", "--rounds", "2",
         "--num-envs", "2", "--duration", "5", "--epochs", "20", "--final-epochs", "20",
         "--batch-size", "256", "--learning-rate", "1e-3", "--no-progress-bar"]


@pytest.fixture(scope="module")
def student(tmp_path_factory):
    out = tmp_path_factory.mktemp("distill") / "run"
    return distill(SMALL + ["--out", str(out)])


def _episode_obs(policy, family, seed, steps=60):
    """Observations of a held-out episode of ``family``, rolled out by ``policy``."""
    base = "paper" if policy.order == 2 else "paper-first-order"
    env = policy.make_env(base, family=family, duration=steps * 0.05)
    obs, _ = env.reset(seed=seed)
    rows = []
    while env.agents:
        o = np.stack([obs[a] for a in env.agents])
        rows.append(o)
        obs, *_ = env.step(dict(zip(env.agents, policy(o), strict=False)))
    return np.concatenate(rows)


def test_student_acts_like_each_familys_teacher(student):
    """On held-out episodes the student is much closer to the train-only teacher on a clean
    episode than its start (the robust residual) was, and stays close to the robust teacher
    on a noisy one (far closer than the train-only residual is). Measured with the final
    shipped residuals: 0.49x its start's error on the clean episode."""
    stu = L.load_policy(student)
    clean, robust = L.load_policy("residual-ppo"), L.load_policy("residual-ppo-robust")
    x = _episode_obs(stu, "train", HELDOUT_SEEDS[0])
    to_clean = np.mean((stu(x) - clean(x[:, :-5])) ** 2)
    start = np.mean((robust(x) - clean(x[:, :-5])) ** 2)
    assert to_clean < 0.6 * start, (to_clean, start)
    x = _episode_obs(stu, "noisy", HELDOUT_SEEDS[1])
    to_robust = np.mean((stu(x) - robust(x)) ** 2)
    other = np.mean((clean(x[:, :-5]) - robust(x)) ** 2)
    assert to_robust < 0.3 * other, (to_robust, other)


def test_run_files_config_and_curve(student):
    out = student.parent
    cfg = json.loads((out / "config.json").read_text())
    d = cfg["distill"]
    assert d["teachers"] == {"train": ["residual-ppo-order2-seed0.zip"],
                             "noisy": ["residual-ppo-robust-order2-seed0.zip"]}
    assert cfg["command"].startswith("lfdo-distill --teachers train=residual-ppo")
    assert cfg["init_command"].startswith("lfdo-train --order 2 --seed 0")  # the init's
    assert d["rounds"] == 2 and d["labelled_observations"] == 2 * 2 * 2 * 5 * 100
    assert cfg["env_kwargs"]["obs_specs"] is True and cfg["env_kwargs"]["family"] == "train+noisy"
    robust = L.load_policy("residual-ppo-robust")
    assert cfg["obs_norm"] == robust.config["obs_norm"]  # the init's statistics, unchanged
    rows = list(csv.DictReader(open(out / "distill_curve.csv")))
    assert [(r["round"], r["family"]) for r in rows] == [
        ("0", "train"), ("0", "noisy"), ("1", "train"), ("1", "noisy")]
    # round 0's fresh error is the init's own error against each teacher: none against
    # itself (the robust residual teaches noisy), some against the train-only residual
    assert float(rows[1]["fresh_mse"]) < 1e-12 and float(rows[0]["fresh_mse"]) > 1e-3
    assert not has_pickles(student)


def test_same_seed_same_student(student, tmp_path):
    again = distill(SMALL + ["--out", str(tmp_path / "again")])
    a, b = L.load_policy(student), L.load_policy(again)
    for (k, v), w in zip(a.model.policy.state_dict().items(),
                         b.model.policy.state_dict().values(), strict=False):
        assert np.array_equal(v.numpy(), w.numpy()), k


@pytest.mark.parametrize("extra, msg", [
    (["--teachers", "train"], "teachers: expected FAMILY=POLICY, got 'train'"),
    (["--teachers", "nope=residual-ppo"], "teachers: family: unknown family 'nope'"),
    (["--teachers", "train=residual-ppo", "train=residual-ppo-robust"], "given twice"),
    (["--teachers", "train=no-such-model"], "teachers: model: no model file"),
    (["--init-from", "residual-ppo", "--teachers", "noisy=residual-ppo-robust"],
     "teachers: 'residual-ppo-robust-order2-seed0.zip' (noisy) observes the obs-specs"),
    (["--rounds", "0"], "rounds: expected an integer >= 1"),
    (["--duration", "-1"], "duration: expected a positive number"),
    (["--learning-rate", "nan"], "learning_rate: expected a positive number"),
    (["--order", "3"], "order: expected 1 or 2"),
    (["--rounds", "5000", "--num-envs", "64"], "rounds:"),
])
def test_bad_arguments_are_named(extra, msg, tmp_path):
    with pytest.raises(ConfigError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        distill(SMALL + ["--out", str(tmp_path / "x")] + extra)


def test_non_empty_out_needs_overwrite(student, capsys):
    with pytest.raises(SystemExit) as exc:
        main(SMALL + ["--out", str(student.parent)])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "lfdo-distill: error: out:" in err and "--overwrite" in err


def test_default_teachers_cover_every_new_family():
    from lfdo_env.baselines.evaluation.jobs import ROBUSTNESS
    from lfdo_env.envs.families import FAMILIES

    assert set(ROBUSTNESS) | {"train"} == set(DEFAULT_TEACHERS) and set(ROBUSTNESS) <= set(FAMILIES)
    noisy = {f for f, t in DEFAULT_TEACHERS.items() if t == "residual-ppo-robust@all"}
    # measurement noise, and the families only the robust residual trains on
    assert noisy == {"noisy", "compound", "attack-links", "attack-ramp", "byzantine", "nonlinear"}
    assert {t for f, t in DEFAULT_TEACHERS.items() if f not in noisy} == {"residual-ppo@all"}


def test_ensemble_teacher_averages_the_clipped_actions_of_its_members():
    from lfdo_env.baselines.distill import Teacher, load_teacher
    from lfdo_env.checkpoints import shipped_models

    members = load_teacher("residual-ppo-robust@all", 2, seed=0)
    assert [m.path.name for m in members] == [
        p.name for p in shipped_models("residual-ppo-robust", 2).values()]
    mixed = load_teacher("residual-ppo@1,residual-ppo-robust", 2, seed=2)
    assert [m.path.name for m in mixed] == ["residual-ppo-order2-seed1.zip",
                                            "residual-ppo-robust-order2-seed2.zip"]
    x = _episode_obs(members[0], "noisy", HELDOUT_SEEDS[2], steps=20)
    base = x.shape[1] - 5
    want = np.mean([np.clip(members[i](x), -1, 1) for i in range(len(members))], axis=0)
    np.testing.assert_allclose(Teacher(members, "").act(x, base), want, rtol=1e-6, atol=1e-7)
    # a member without the spec entries sees the observation without them
    want = (np.clip(mixed[0](x[:, :base]), -1, 1) + np.clip(mixed[1](x), -1, 1)) / 2
    np.testing.assert_allclose(Teacher(mixed, "").act(x, base), want, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("spec, msg", [
    ("residual-ppo@9", "teachers: train_seed: no shipped 'residual-ppo' model"),
    ("residual-ppo@x", "teachers: 'residual-ppo@x': expected residual-ppo@all"),
    ("some/run@all", "'@' selects training seeds of a shipped name"),
])
def test_bad_teacher_specs_are_named(spec, msg):
    from lfdo_env.baselines.distill import load_teacher

    with pytest.raises(ConfigError, match=msg):
        load_teacher(spec, 2, seed=0)


def test_add_policy_rolls_an_in_process_policy_like_a_shipped_one():
    """examples/ensemble_teachers.py scores ensembles through lfdo-eval's episode code via
    add_policy: a one-member ensemble's row equals the shipped seed's own row."""
    from lfdo_env.baselines import evaluate as ev
    from lfdo_env.baselines.distill import Teacher

    member = L.load_policy("residual-ppo-robust", 2, train_seed=1)

    class One:
        env_options, obs_dim = member.env_options, member.obs_dim

        def __call__(self, obs):
            return Teacher([member], "").act(np.asarray(obs), member.obs_dim - 5)

    ev.add_policy("one-member", 2, One())
    mine = ev.run_group([ev.Job("one-member", "noisy", 0, 0)])[0]
    ship = ev.run_group([ev.Job("residual-ppo-robust", "noisy", 0, 1)])[0]
    assert mine["status"] == "ok" and mine["rms_error"] == pytest.approx(ship["rms_error"],
                                                                         rel=1e-6)
    with pytest.raises(ValueError, match="name: 'reference' is a built-in policy"):
        ev.add_policy("reference", 2, One())
