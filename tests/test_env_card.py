"""The names of the observation and state entries (``env.obs_names``, ``env.state_names``)
are those of the entries themselves, on every view; docs/env-card.md is rendered from the
code; docs/baselines.md says what the code does."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import lfdo_env as L
from lfdo_env.core import layout as lo
from lfdo_env.envs.batched import BatchedEnv
from lfdo_env.envs.observation import OBS_ENTRIES, obs_dim
from lfdo_env.envs.parallel import ATTACKER

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
EST = {"u_ref": lo.OUT_UREF, "u0hat": lo.OUT_U0, "f0hat": lo.OUT_F0, "fhat": lo.OUT_F,
       "gain": lo.OUT_GAIN, "v0hat": lo.OUT_V0, "vhat": lo.OUT_V}
"""Observation entry -> the output row of the follower's observers and controller."""


def _step(env, n=7, seed=1):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        obs, *_ = env.step({a: rng.uniform(-1, 1, env.action_space(a).shape)
                            for a in env.agents})
    return obs


def _named(env, obs, i, a=None):
    """Follower i's observation as {entry name (axis a's when dim > 1): value}."""
    names = [n if a is None else n.replace(f"[{a}]", "") for n in env.obs_names]
    return dict(zip(names, obs[f"follower_{i + 1}"].astype(float), strict=True))


@pytest.mark.parametrize("kw", [dict(scenario="paper"), dict(scenario="paper-first-order"),
                                dict(scenario="paper", dim=2, family="train"),
                                dict(scenario="paper", family="delayed", obs_specs=True,
                                     obs_integral=True)])
def test_each_named_entry_is_that_quantity(kw):
    """The entry named ``u0hat`` is the follower's leader-input estimate (what its observer
    holds), ``x`` its position, ``rel_leader_x`` ``b_i (x_i - x_0)``, ``time_fraction``
    ``t / duration``, the spec entries the scenario's delay and loss, ..."""
    env = L.make_env(duration=2.0, **kw)
    obs, _ = env.reset(seed=3)
    assert len(env.obs_names) == len(set(env.obs_names)) == env.feats.obs_dim
    assert env.observation_space("follower_1").shape == (len(env.obs_names),)
    if kw.get("obs_integral"):
        assert all(_named(env, obs, i)["err_integral"] == 0.0 for i in range(env.n))
    obs = _step(env)
    b, s, D = env.batch, env.feats.obs_scale, env.dim
    x0, x = b.block("x0")[0], b.block("x")[0]
    t = float(b.step_idx[0] * b.dt)
    for i in range(env.n):
        for a in range(D):
            e = _named(env, obs, i, a if D > 1 else None)
            want = {"x": s * x[i, a], "rel_leader_x": s * b.b[0, i] * (x[i, a] - x0[a]),
                    "leader_x0": s * (b.b[0, i] > 0) * x0[a]}
            want.update({k: s * b.out[0, row, i, a] for k, row in EST.items()
                         if env.order == 2 or k not in ("v0hat", "vhat")})
            for k, v in want.items():
                assert e[k] == pytest.approx(v, rel=1e-6, abs=1e-30), (kw, i, a, k)
            if env.order == 1:
                assert not {"v0hat", "vhat", "rel_nbr_v0hat"} & set(e)
        e = _named(env, obs, i, 0 if D > 1 else None)
        assert e["leader_linked"] == float(b.b[0, i] > 0)
        assert e["time_fraction"] == pytest.approx(t / env.scenario.duration, rel=1e-6)
        if kw.get("obs_specs"):
            assert env.scenario.delay > 0
            assert e["delay_s"] == pytest.approx(env.scenario.delay, rel=1e-6)
            assert e["packet_loss"] == pytest.approx(env.scenario.packet_loss, rel=1e-6)
            assert e["noise_std_position"] == 0.0


def test_the_entries_table_gives_the_layouts_length():
    """OBS_ENTRIES (what the env card renders) and obs_dim agree: 12 D + 2 / 15 D + 2."""
    for order in (1, 2):
        for dim in (1, 3):
            comps = sum(1 if n in ("leader_linked", "time_fraction") else dim
                        for n, only, _, _ in OBS_ENTRIES
                        if only in (0, order) and n != "err_integral")
            assert comps == obs_dim(order, dim)


@pytest.mark.parametrize("scenario", ["paper", "paper-first-order"])
def test_the_state_names_name_the_state(scenario):
    env = L.make_env(scenario, duration=2.0)
    env.reset(seed=0)
    _step(env, 5)
    st = dict(zip(env.state_names, env.state().astype(float), strict=True))
    assert len(env.state_names) == env.state_space.shape[0]
    b, s = env.batch, env.feats.obs_scale
    assert st["x0"] == pytest.approx(s * b.block("x0")[0, 0], rel=1e-6)
    assert st["x_3"] == pytest.approx(s * b.block("x")[0, 2, 0], rel=1e-6)
    assert st["u0hat_2"] == pytest.approx(s * b.out[0, lo.OUT_U0, 1, 0], rel=1e-6)
    assert st["gain_5"] == pytest.approx(s * b.out[0, lo.OUT_GAIN, 4, 0], rel=1e-6)
    assert st["time_fraction"] == pytest.approx(float(b.t[0]) / env.scenario.duration)
    if env.order == 2:
        assert st["vhat_1"] == pytest.approx(s * b.out[0, lo.OUT_V, 0, 0], rel=1e-6)
    else:
        assert not any(n.startswith(("v", "vhat", "v0hat")) for n in env.state_names)


def test_the_attackers_entries_are_named():
    env = L.make_env("paper", attacker=True, attack_fraction=0.4, duration=2.0)
    obs, _ = env.reset(seed=2)
    names = env.attacker_obs_names
    assert len(names) == env.observation_space(ATTACKER).shape[0]
    e = dict(zip(names, obs[ATTACKER].astype(float), strict=True))
    assert e["budget_left"] == 1.0 and e["time_fraction"] == 0.0
    sends = [e[f"sends_{j + 1}"] for j in range(env.n)]
    assert sends == env._att_from.tolist() and 0 < sum(sends) < env.n
    obs = _step(env, 3)
    e = dict(zip(names, obs[ATTACKER].astype(float), strict=True))
    assert 0 < env._spent and e["budget_left"] == pytest.approx(
        (env.attack_budget - env._spent) / env.attack_budget, rel=1e-6)
    for j in range(env.n):  # a message is seen only from the senders on attacked links
        seen = [e[f"msg_{j + 1}.{m}"] for m in ("u0hat", "f0hat", "v0hat")]
        assert (any(seen) if sends[j] else not any(seen)), j
    assert L.make_env("paper").attacker_obs_names == ()


def test_the_gymnasium_view_names_its_flat_observation():
    genv = gym.make("lfdo_env/LeaderFollower-v1", duration=2.0, state_in_info=True)
    obs, info = genv.reset(seed=0)
    u = genv.unwrapped
    for _ in range(3):
        obs, _, _, _, info = genv.step(np.zeros(genv.action_space.shape, np.float32))
    p = u.par_env
    assert len(u.obs_names) == genv.observation_space.shape[0] == p.n * len(p.obs_names)
    assert u.obs_names[:len(p.obs_names)] == tuple(f"follower_1.{n}" for n in p.obs_names)
    e = dict(zip(u.obs_names, obs.astype(float), strict=True))
    s = p.feats.obs_scale
    assert e["follower_4.u0hat"] == pytest.approx(s * p.batch.out[0, lo.OUT_U0, 3, 0], rel=1e-6)
    assert e["follower_2.time_fraction"] == pytest.approx(3 * p.batch.dt / 2.0, rel=1e-6)
    assert len(u.state_names) == len(info["state"])


def test_the_batched_views_share_the_parallel_envs_names():
    ref = L.make_env("paper", obs_integral=True).obs_names
    benv = BatchedEnv("paper", num_envs=3, family="train", obs_integral=True, seed=0)
    assert benv.obs_names == ref and benv.state_names == L.make_env("paper").state_names
    obs = benv.reset(seeds=0)
    benv.step(np.zeros((3, benv.n, benv.dim)))
    obs = benv.feats.obs
    k = ref.index("u0hat")
    assert np.allclose(obs[..., k], benv.feats.obs_scale * benv.batch.out[:, lo.OUT_U0, :, 0])
    assert obs.shape[-1] == len(ref)


def test_the_sb3_vecenv_names_its_slots_observation():
    pytest.importorskip("stable_baselines3")
    venv = L.make_vec_env("paper", num_envs=2, obs_specs=True)
    assert venv.obs_names == L.make_env("paper", obs_specs=True).obs_names
    assert venv.observation_space.shape == (len(venv.obs_names),)
    assert venv.get_attr("obs_names", 7) == [venv.obs_names]  # as SB3 code reads a slot's


def test_the_torchrl_env_names_its_observations_last_axis():
    pytest.importorskip("torchrl")
    from lfdo_env.envs.torchrl_env import GROUP

    assert GROUP == _card().TORCHRL_GROUP  # what the card names the group
    tenv = L.make_torchrl_env("paper", num_envs=2)
    assert tenv.obs_names == L.make_env("paper").obs_names
    spec = tenv.observation_spec["followers", "observation"]
    assert spec.shape[-1] == len(tenv.obs_names)
    assert tenv.state_names == L.make_env("paper").state_names
    assert tenv.observation_spec["state"].shape[-1] == len(tenv.state_names)


def _card():
    spec = importlib.util.spec_from_file_location("render_env_card",
                                                  DOCS / "render_env_card.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_env_card_is_fresh_and_plain_markdown():
    """docs/env-card.md is what docs/render_env_card.py renders from the code now, reads on
    GitHub (no mkdocstrings directive, no pipe breaking a table row) and is linked from
    the README's Documentation list, docs/index.md and the site's nav."""
    mod = _card()
    assert mod.main(["--check"]) == 0, "stale: python docs/render_env_card.py"
    page = mod.PAGE.read_text()
    assert ":::" not in page
    for line in page.splitlines():
        if line.startswith("|"):
            cells = re.sub(r"`[^`]*`", "C", line).count("|")  # pipes outside code spans
            assert "|" not in "".join(re.findall(r"`[^`]*`", line)), line
            assert cells in (3, 4, 6), line
    card = L.make_env().obs_names
    assert all(f"| `{name}` |" in page for name in card)
    docs = (ROOT / "README.md").read_text().split("## Documentation", 1)[1].split("\n## ")[0]
    assert "(docs/env-card.md)" in docs
    assert "(env-card.md)" in (DOCS / "index.md").read_text()
    assert re.search(r"^  - [^:]+: env-card\.md$", (ROOT / "mkdocs.yml").read_text(), re.M)
    assert "render_env_card.py" in (ROOT / "mkdocs.yml").read_text()  # not a page


def _section(page: str, start: str) -> str:
    """The paragraph of ``page`` that starts with ``start``."""
    return page[page.index(start):].split("\n\n", 1)[0]


def test_baselines_md_says_what_the_code_runs():
    """The robustness suite and the per-family tuning name the families the code runs
    (no deprecated ``hard``); the splits say what ``heldout`` plays."""
    from lfdo_env.baselines import tuning
    from lfdo_env.baselines.evaluation.jobs import SUITES
    from lfdo_env.envs import families as fam

    page = (DOCS / "baselines.md").read_text()
    suite = _section(page, "`lfdo-eval --suite robustness` runs").split("; `--suite")[0]
    assert set(re.findall(r"`([\w-]+)`", suite)) - {"lfdo-eval"} == set(SUITES["robustness"])
    per_family = _section(page, "**Per robustness family**")
    assert re.findall(r"`([\w-]+)`", per_family.split(")", 1)[0]) == list(tuning.ROBUSTNESS)
    assert "`hard`" not in page
    # heldout plays its split's seeds; HELDOUT_SEEDS is DEV_SEEDS' old name (docs and code)
    assert fam.HELDOUT_SEEDS is fam.DEV_SEEDS
    assert fam.split_seeds("test", "heldout") == fam.TEST_SEEDS
    assert fam.split_seeds("dev", "heldout") == fam.DEV_SEEDS
    assert "`HELDOUT_SEEDS` is its old name" in _section(page, "**Splits.**")
    assert "``HELDOUT_SEEDS`` is the old name of ``DEV_SEEDS``" in \
        " ".join(L.envs.LeaderFollowerParallelEnv.__doc__.split())


def test_baselines_md_puts_your_own_policy_before_the_tables():
    page = (DOCS / "baselines.md").read_text()
    heads = re.findall(r"^## (.+)$", page, re.M)
    assert heads[0].startswith("Evaluate your own policy"), heads
    tables = page.index("<!-- classical-tuned:begin -->")
    assert heads[-2].startswith("The tuned classical baselines"), heads  # tables last
    assert page.index("## Train and evaluate your own residual") < tables
    assert page.index("## The main job") < tables
    assert page.count("<!-- classical-tuned:end -->") == 1
