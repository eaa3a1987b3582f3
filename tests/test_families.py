"""Family mixtures ("a+b") and the base controller's gains of a training run."""

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env.envs.families import FAMILIES, Mixture, get_family
from lfdo_env.errors import ConfigError


def test_mixture_draws_from_every_member_and_only_them():
    mix = get_family("train+ood-fast")
    assert isinstance(mix, Mixture) and mix.name == "train+ood-fast" and mix.n_followers == 5
    base = L.get_scenario("paper")
    rng = np.random.default_rng(0)
    names = [mix.sample(rng, base).name for _ in range(60)]
    assert set(names) == {"paper/train", "paper/ood-fast"}
    # a draw equals the member's own draw from the RNG state after the member pick
    rng = np.random.default_rng(7)
    pick = int(np.random.default_rng(7).integers(2))
    sc = mix.sample(rng, base)
    ref_rng = np.random.default_rng(7)
    ref_rng.integers(2)
    ref = mix.members[pick].sample(ref_rng, base)
    assert sc.name == ref.name
    np.testing.assert_array_equal(sc.x_init_arr, ref.x_init_arr)


def test_mixture_env_is_seeded_and_deterministic():
    a = L.make_env(family="train+ood-fast")
    b = L.make_env(family="train+ood-fast")
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    assert a.scenario.name == b.scenario.name
    for k in oa:
        np.testing.assert_array_equal(oa[k], ob[k])


@pytest.mark.parametrize("name, match", [
    ("train+nope", "unknown family 'nope'"),
    ("train+train", "names a family twice"),
    ("train+ood-large", "must share n_followers"),
])
def test_bad_mixture_names_the_family(name, match):
    with pytest.raises(ConfigError, match=match) as e:
        get_family(name)
    assert str(e.value).startswith("family:")


def test_train_run_records_base_gains():
    from baselines.train_residual import env_kwargs, parse_args

    kw = env_kwargs(parse_args(["--k", "12", "--tau", "2", "--residual-scale", "5"]))
    assert kw["k"] == 12.0 and kw["tau"] == 2.0 and "l" not in kw
    env = L.make_env(**kw)
    env.reset(seed=0)
    assert env.scenario.k == 12.0 and env.scenario.l == 1.0
    np.testing.assert_array_equal(env.scenario.tau_vec, 2.0)
    assert "k" not in env_kwargs(parse_args(["--residual-scale", "5"]))
    assert set(FAMILIES) >= {"train", "heldout"}
