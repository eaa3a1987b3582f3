"""The env options are declared once (lfdo_env/envs/options.py) and everything else is
derived from that table: the constructors, ENV_OPTIONS, the checkpoint keys, lfdo-train's
Args, the features; the reward terms are compiled once and read by reference_costs."""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest

import lfdo_env
from lfdo_env import checkpoints as ck
from lfdo_env.core.simulate import record
from lfdo_env.core.system import Batch
from lfdo_env.envs import features as ft
from lfdo_env.envs.options import (
    DEFAULTS,
    ENV_OPTIONS,
    OPTIONS,
    EnvOptions,
    option_names,
)
from lfdo_env.envs.parallel import LeaderFollowerParallelEnv, make_env
from lfdo_env.envs.reward import REWARDS, trajectory_reward_terms, trajectory_terms
from lfdo_env.errors import ConfigError

SHORT = 1.0


def test_constructor_signature_is_the_table():
    sig = inspect.signature(LeaderFollowerParallelEnv)
    params = [p for p in sig.parameters.values() if p.kind is not p.VAR_KEYWORD]
    assert [p.name for p in params] == list(ENV_OPTIONS)
    assert {p.name: p.default for p in params} == {o.name: o.default for o in OPTIONS.values()}
    # the defaults that used to be typed in each signature
    assert DEFAULTS.w_u == 0.01 and DEFAULTS.residual_scale == 20.0 and DEFAULTS.u_max == 100.0
    assert inspect.signature(make_env).parameters["control"].default == "residual"


def test_env_holds_frozen_validated_options():
    env = make_env("paper", duration=SHORT, w_u=np.float32(0.5), shared_reward=np.bool_(True))
    assert isinstance(env.options, EnvOptions)
    assert env.options.w_u == 0.5 and type(env.options.w_u) is float
    assert env.options.shared_reward is True and env.feats.shared_reward is True
    assert env.options.residual_scale == env.residual_scale == 20.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        env.options.w_u = 1.0
    assert env.options.replace(w_u=2.0).w_u == 2.0
    with pytest.raises(ConfigError, match="^w_u: expected a non-negative"):
        env.options.replace(w_u=-1.0)


def test_positional_options_keep_the_old_order():
    env = LeaderFollowerParallelEnv("paper", "direct", None, 7.0, 50.0, duration=SHORT)
    assert (env.control, env.residual_scale, env.u_max) == ("direct", 7.0, 50.0)
    with pytest.raises(TypeError, match="multiple values for argument 'family'"):
        LeaderFollowerParallelEnv("paper", "residual", None, family="train")


def test_unknown_keyword_points_to_the_table():
    with pytest.raises(ConfigError, match=r"^nope: got an unexpected keyword argument 'nope'; "
                                          r"the valid names are lfdo_env\.envs\.options\."
                                          r"ENV_OPTIONS \(env options\)"):
        make_env("paper", nope=1)


@pytest.mark.parametrize("name, bad", [("u_max", 1e39), ("divergence_bound", 1e16),
                                       ("render_mode", "x"), ("attack_budget", 0.0),
                                       ("control", "mixed"), ("obs_specs", 1)])
def test_table_validators_name_the_option(name, bad):
    with pytest.raises(ConfigError, match=f"^{name}: "):
        EnvOptions(**{name: bad})
    with pytest.raises(ConfigError, match=f"^{name}: "):
        make_env("paper", duration=SHORT, **{name: bad})


def test_checkpoint_keys_are_the_roles():
    assert ck.POLICY_KEYS == option_names("policy")
    assert set(ck.POLICY_KEYS) == {"control", "controller", "residual_scale", "u_max",
                                   "obs_specs", "obs_scale", "obs_integral"}
    assert set(ck.TRAINING_KEYS) == {"scenario", "family", "order", "dim", "duration",
                                     "w_pos", "w_vel", "w_u", "shared_reward", "reward"}
    assert set(option_names("training")) <= set(ck.TRAINING_KEYS)
    assert ck.SCENARIO_KEYS == ck.TRAINING_KEYS + ck.TRAINING_GAINS
    # every option has exactly one role
    assert sorted(sum((option_names(r) for r in ("policy", "training", "env")), ())) == \
        sorted(ENV_OPTIONS)


def test_train_args_take_env_option_defaults_and_help():
    from lfdo_env.baselines import train_residual as tr

    derived = [f for f in dataclasses.fields(tr.Args) if f.metadata.get("env_option")]
    assert {f.name for f in derived} >= {"control", "u_max", "w_pos", "w_vel", "w_u",
                                         "obs_specs", "controller", "reward", "obs_integral"}
    for f in derived:
        assert f.default == OPTIONS[f.name].default, f.name
    for name in ("u_max", "w_pos", "w_vel", "w_u", "obs_specs", "reward", "obs_integral"):
        assert str(tr.Args.__dataclass_fields__[name].type) == OPTIONS[name].type
    helps = {a.dest: a.help for a in tr.build_parser()._actions}
    assert helps["w_u"] == OPTIONS["w_u"].help + " (default: 0.01)"
    # lfdo-train's own default: the scale rule (the env's default stays 20)
    assert helps["residual_scale"].startswith("residual mode: the action a in [-1, 1]")
    assert tr.Args().residual_scale == "auto" and OPTIONS["residual_scale"].default == 20.0
    assert helps["obs_specs"].startswith("append the scenario's noise levels")
    assert helps["controller"].startswith("the base controller under the residual")
    assert tr.parse_args([]).w_u == 0.01
    with pytest.raises(ConfigError, match="^u_max: must fit the float32 action space"):
        tr.check_hyperparameters(tr.parse_args(["--u-max", "1e39"]))


def test_features_from_options_is_the_positional_call():
    env = make_env("paper", duration=SHORT, w_pos=2.0, obs_scale=0.5, obs_specs=True)
    env.reset(seed=3)
    b = env.batch
    a = ft.Features.from_options(b, env.options, env.scenario.duration)
    o = env.options
    c = ft.Features(b, env.scenario.duration, o.obs_scale, o.w_pos, o.w_vel, o.w_u,
                    o.shared_reward, o.divergence_bound, o.obs_specs)
    for f in (a, c):
        f.compute()
    np.testing.assert_array_equal(a.obs, c.obs)
    np.testing.assert_array_equal(a.terms, c.terms)
    assert a.obs_dim == c.obs_dim == env.feats.obs_dim


@pytest.mark.parametrize("reward", REWARDS)
@pytest.mark.parametrize("scenario", ["paper", "paper-first-order"])
def test_trajectory_terms_are_the_env_rewards(scenario, reward):
    """The compiled terms read from a recorded trajectory are bitwise the env's own step
    rewards (one formula, reward.py), for the zero residual, under every reward."""
    env = make_env(scenario, duration=2.0, w_pos=1.5, w_vel=0.3, w_u=0.02, reward=reward)
    env.reset(seed=5)
    inst = env.batch.instances[0]
    steps = []
    for _ in range(env.scenario.n_steps):
        _, _, _, _, infos = env.step({a: np.zeros(env.dim) for a in env.agents})
        steps.append([[infos[a][k] for a in env.followers]
                      for k in ("reward_pos", "reward_vel", "reward_u")])
    (tr,) = record(Batch([inst], controller=env.controller, alpha=env.alpha),
                   env.scenario.n_steps)
    terms = trajectory_reward_terms(tr, w_pos=1.5, w_vel=0.3, w_u=0.02, dt=env.batch.dt,
                                    reward=reward)
    if reward == "input":  # the states and inputs alone suffice
        np.testing.assert_array_equal(terms, trajectory_terms(
            tr.x0, tr.x, tr.u, tr.v0, tr.v, w_pos=1.5, w_vel=0.3, w_u=0.02, dt=env.batch.dt))
    np.testing.assert_array_equal(terms[1:], np.array(steps))
    if tr.v is None:
        assert not terms[:, 1].any()


def _old_reference_cost(vec, e):
    """The NumPy formula reference_costs used before (one episode)."""
    inst = vec.batch.instances[e]
    n_steps = int(inst.scenario.n_steps)
    (tr,) = record(Batch([inst]), n_steps)
    rows = slice(1, min(n_steps, len(tr.t) - 1) + 1)
    f = vec.feats
    cost = f.w_pos * ((tr.x[rows] - tr.x0[rows, None]) ** 2).sum(-1)
    if tr.v is not None:
        cost = cost + f.w_vel * ((tr.v[rows] - tr.v0[rows, None]) ** 2).sum(-1)
    cost = cost + f.w_u * (tr.u[rows] ** 2).sum(-1)
    return float(cost.mean()) * vec.batch.dt


@pytest.mark.parametrize("order", [1, 2])
def test_reference_costs_match_the_old_numpy_formula(order):
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3 (the sb3 extra)")
    from lfdo_env.baselines.train_residual import reference_costs

    vec = lfdo_env.make_vec_env("paper", num_envs=2, seed=11, family="train+noisy", order=order,
                                duration=3.0, w_pos=1.3, w_vel=0.2, w_u=0.05, reward="input")
    vec.reset()
    new = reference_costs(vec, range(2))
    old = np.array([_old_reference_cost(vec, e) for e in range(2)])
    np.testing.assert_allclose(new, old, rtol=1e-13)
    assert new[0] != new[1]


@pytest.mark.parametrize("key, value", [("u_max", 1e39), ("u_max", 0.0), ("obs_specs", 1),
                                        ("control", "both"), ("w_u", -0.01),
                                        ("residual_scale", True), ("obs_scale", [0.1])])
def test_a_model_config_takes_an_option_exactly_where_the_env_does(key, value):
    """The config beside a model checks its env options with the table's own checks: what
    make_env refuses, a config refuses too (u_max above float32 included)."""
    with pytest.raises(ConfigError, match=rf"^{key}"):
        make_env("paper", **{key: value})
    with pytest.raises(ConfigError, match=rf"^env_kwargs: {key}: value"):
        ck.check_env_kwargs({key: value})
    ck.check_env_kwargs({key: DEFAULTS_KW[key]})  # the default passes both


DEFAULTS_KW = {name: getattr(lfdo_env.envs.options.DEFAULTS, name)
               for name in ("u_max", "obs_specs", "control", "w_u", "residual_scale",
                            "obs_scale")}
