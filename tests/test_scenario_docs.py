"""get_scenario's docstring lists every override with its format, and the formats it
states are the ones the validation accepts."""

import dataclasses
import doctest
import re

import numpy as np
import pytest

import lfdo_env as L
from lfdo_env.core import scenario as scm


def test_every_scenario_field_is_named_in_get_scenarios_docstring():
    doc = L.get_scenario.__doc__
    named = set(re.findall(r"``(\w+)``", doc))
    fields = [f.name for f in dataclasses.fields(L.Scenario)]
    assert fields == list(scm.OVERRIDES)
    missing = [f for f in fields if f not in named]
    assert not missing, f"get_scenario's docstring does not name {missing}"
    for f in fields:  # each one as a list entry of its own ("- ``f``" or "``g``, ``f``:")
        assert re.search(rf"^\s*- (``\w+``, )*``{f}``(, ``\w+``)*:", doc, re.M), f


def test_get_scenarios_examples_run():
    tests = doctest.DocTestFinder().find(L.get_scenario, "get_scenario")
    runner = doctest.DocTestRunner()
    for t in tests:
        runner.run(t)
    assert tests[0].examples and runner.summarize(verbose=False).failed == 0


def test_the_documented_formats_are_the_validated_ones():
    g = L.get_scenario
    assert g("paper", leader_links=[1, 0, 0, 0, 1]).graph_obj.leader_links.tolist() == \
        [1, 0, 0, 0, 1]
    with pytest.raises(L.GraphError, match="^leader_links: at least one follower"):
        g("paper", leader_links=[0] * 5)
    with pytest.raises(L.ConfigError, match="^leader_links: expected shape"):
        g("paper", leader_links=[1, 0])
    with pytest.raises(L.ConfigError, match="^leader_links: every entry must be non-negative"):
        g("paper", leader_links=[1, -1, 0, 0, 0])
    sc = g("paper", dim=2, x_init=np.arange(12.0).reshape(6, 2))
    assert sc.x_init_arr.shape == (6, 2)
    assert g("paper", dim=3).x_init_arr.shape == (6, 3)  # (N + 1,) on every axis
    with pytest.raises(L.ConfigError, match=r"^x_init: expected shape \(6,\) or \(6, 1\)"):
        g("paper", x_init=[0.0] * 5)
    assert not g("paper", x_init=None).x_init_arr.any()
    with pytest.raises(L.ConfigError, match="^v_init: expected shape"):  # checked in order 1
        g("paper", order=1, graph="ring", n_followers=3, x_init=[0, 1, 2, 3],
          follower_disturbances=0.1)
    assert g("paper", order=1, graph="ring", n_followers=3, x_init=[0, 1, 2, 3], v_init=None,
             follower_disturbances=0.1).n == 3
    with pytest.raises(L.ConfigError, match="^follower_disturbances: expected one signal"):
        g("paper", graph="ring", n_followers=3, x_init=[0, 1, 2, 3], v_init=None)
    assert g("paper", order=2.0, n_followers=5.0).order == 2
    assert g("paper", noise_std={"position": 1.0}).noise_vec.tolist() == [1.0, 0.0, 0.0]
    assert g("paper", tau=[1, 2, 3, 4, 5]).tau_vec.tolist() == [1, 2, 3, 4, 5]
    assert g("paper", dim=2, leader_input=[1.0, 2.0]).dim == 2
    with pytest.raises(L.ConfigError, match="^switching_dwell: given without switching"):
        g("paper", switching_dwell=1.0)
    with pytest.raises(L.ConfigError, match="^packet_loss: a probability in"):
        g("paper", packet_loss=1.0)
    with pytest.raises(L.ConfigError, match="^delay: .* not a whole number of control steps"):
        g("paper", delay=0.07)
    with pytest.raises(L.ConfigError, match="^nope: .*valid scenario overrides are"):
        g("paper", nope=1)
    assert g("paper") is g("paper")  # no overrides: the scenario itself
