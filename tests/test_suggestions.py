"""Errors that say what to do: a refused name suggests the names it may have meant first
(``lfdo_env.errors.close_matches``: the same name up to case, ``-`` and ``_``, a known
other name such as ``n_agents``, then difflib), then a short list or where all are listed;
never a line of every name."""

import re

import pytest

import lfdo_env as L
from lfdo_env.errors import (
    ConfigError,
    GraphError,
    UnknownOptionError,
    close_matches,
    did_you_mean,
    name_list,
    unknown_name,
)

SHORT = 0.5  # seconds of episode: the envs below are only built


# ----------------------------------------------------------------- the shared helper
@pytest.mark.parametrize("value, choices, expected", [
    ("held-out", ["train", "heldout", "ood-fast"], ["heldout"]),
    ("held_out", ["train", "heldout"], ["heldout"]),
    ("HELDOUT", ["train", "heldout"], ["heldout"]),
    ("ood_fast", ["ood-large", "ood-fast"], ["ood-fast"]),
    ("n_agents", ["graph", "n_followers", "dim"], ["n_followers"]),
    ("num_agents", ["graph", "n_followers"], ["n_followers"]),
    ("n_envs", ["num_envs", "seed"], ["num_envs"]),
    ("refrence", ["consensus", "reference"], ["reference"]),
    ("zzz", ["consensus", "reference"], []),
    ("n_agents", ["graph", "dim"], []),  # an alias is suggested only where it is valid
    (3, ["a"], []),
])
def test_close_matches(value, choices, expected):
    assert close_matches(value, choices) == expected


def test_did_you_mean_quotes_the_matches_or_nothing():
    assert did_you_mean("refrence", ["reference"]) == " (did you mean 'reference'?)"
    assert did_you_mean("residual-ppo-lq", ["residual-ppo", "residual-ppo-lqr"]) == \
        " (did you mean 'residual-ppo-lqr' or 'residual-ppo'?)"  # the closer first
    assert did_you_mean("zzz", ["reference"]) == ""


def test_a_long_list_of_names_becomes_a_pointer():
    few = ["a", "b"]
    many = [f"name-{i}" for i in range(60)]
    assert name_list(few, "somewhere") == "expected one of ['a', 'b']"
    assert name_list(many, "lfdo-eval --list") == "expected one of 60 names (see lfdo-eval --list)"
    msg = unknown_name("policies", "name-7x", many, "policy", "lfdo-eval --list")
    assert msg.startswith("policies: unknown policy 'name-7x' (did you mean 'name-7'")
    assert len(msg) < 200


# ----------------------------------------------------------------- the env's options
def test_n_agents_names_n_followers():
    with pytest.raises(UnknownOptionError, match=r"^n_agents: got an unexpected keyword "
                                                 r"argument 'n_agents' \(did you mean "
                                                 r"'n_followers'\?\)") as exc:
        L.make_env("paper", n_agents=3)
    assert isinstance(exc.value, TypeError) and len(str(exc.value)) < 250
    with pytest.raises(UnknownOptionError, match=r"^num_agents: .*did you mean 'n_followers'"):
        L.get_scenario("paper", num_agents=3)


def test_an_unknown_keyword_points_to_the_tables_instead_of_listing_sixty_names():
    with pytest.raises(UnknownOptionError) as exc:
        L.make_env("paper", nope=1)
    msg = str(exc.value)
    assert "did you mean" not in msg and len(msg) < 250
    assert "lfdo_env.envs.options.ENV_OPTIONS" in msg and "lfdo_env.core.scenario.OVERRIDES" in msg


def test_n_envs_names_num_envs():
    pytest.importorskip("stable_baselines3", reason="make_vec_env needs the sb3 extra")
    with pytest.raises(UnknownOptionError, match=r"^n_envs: .*\(did you mean 'num_envs'\?\)"):
        L.make_vec_env("paper", n_envs=4)
    # make_env has no num_envs: it is not suggested there
    with pytest.raises(UnknownOptionError) as exc:
        L.make_env("paper", n_envs=4)
    assert "num_envs" not in str(exc.value)


def test_the_batched_and_gymnasium_views_suggest_their_own_arguments():
    from lfdo_env.envs import BatchedEnv, LeaderFollowerGymEnv
    with pytest.raises(UnknownOptionError, match=r"^n_envs: .*did you mean 'num_envs'"):
        BatchedEnv("paper", n_envs=2)
    with pytest.raises(UnknownOptionError, match=r"^reward_reduce: .*did you mean "
                                                 r"'reward_reduction'"):
        LeaderFollowerGymEnv("paper", reward_reduce="mean")


def test_n_followers_on_the_paper_graph_says_graph_ring_and_the_call_it_gives_works():
    with pytest.raises(GraphError, match=r'^n_followers: .*graph="ring"') as exc:
        L.make_env("paper", n_followers=3)
    msg = str(exc.value)
    assert len(msg) < 250
    call = msg.split("e.g. ", 1)[1]
    env = L.make_env("paper", duration=SHORT, **eval(f"dict({call})"))  # as it says
    assert len(env.possible_agents) == 3 and env.scenario.graph_obj.name == "ring"
    assert L.make_graph("ring", 3).adjacency.shape == (3, 3)  # a bare graph needs no more


# ----------------------------------------------------------------- families, scenarios, ...
def test_held_out_names_heldout():
    with pytest.raises(ConfigError, match=r"^family: unknown family 'held-out' \(did you mean "
                                          r"'heldout'\?\); .*lfdo_env\.list_families\(\)"):
        L.make_env("paper", family="held-out")


def test_a_mixture_with_a_typo_names_the_member():
    with pytest.raises(ConfigError, match=r"^family: unknown family 'ood_fast' \(did you mean "
                                          r"'ood-fast'\?\)"):
        L.make_env("paper", family="train+ood_fast")


@pytest.mark.parametrize("call, pattern", [
    (lambda: L.get_scenario("papr"), r"^scenario: unknown scenario 'papr' \(did you mean "
                                     r"'paper'\?\); expected one of \['paper', "),
    (lambda: L.make_graph("rign"), r"^graph: unknown preset 'rign' \(did you mean 'ring'\?\)"),
    (lambda: L.make_env("paper", controller="refrence"),
     r"^controller: unknown controller 'refrence' \(did you mean 'reference'"),
    (lambda: L.make_env("paper", controller="lqr_tuned"),
     r"^controller: unknown controller 'lqr_tuned' \(did you mean 'lqr-tuned'\?\)"),
    (lambda: L.make_env("paper", integrator="rk5"), r"^integrator: unknown value 'rk5' "
                                                    r"\(did you mean 'rk4'\?\)"),
    (lambda: L.make_env("paper", follower_dynamics="pendulm"),
     r"^follower_dynamics: unknown term 'pendulm' \(did you mean 'pendulum'\?\)"),
    (lambda: L.get_scenario("paper", leader_input="sinus"),
     r"^leader_input: .*got 'sinus' \(a name; did you mean lfdo_env\.signals\.sinusoid"),
    (lambda: L.get_policy("residual_ppo"), r"^policy: unknown name 'residual_ppo' \(did you "
                                           r"mean 'residual-ppo'\?\); .*policy_names\(\)"),
    (lambda: L.load_policy("residual_ppo"), r"'residual_ppo' is not a policy name \(did you "
                                            r"mean 'residual-ppo'\?\)"),
])
def test_typos_name_the_close_match(call, pattern):
    with pytest.raises(ConfigError, match=pattern) as exc:
        call()
    assert len(str(exc.value)) < 300


def test_valid_names_still_work():
    env = L.make_env("paper", family="heldout", controller="reference", duration=SHORT)
    assert env.family.name == "heldout"
    assert L.get_scenario("paper", n_followers=5).n == 5
    assert L.get_policy("residual-ppo").kind == "learned"
    assert L.make_graph("ring", 4).adjacency.shape == (4, 4)


# ----------------------------------------------------------------- the command lines
@pytest.fixture
def ev():
    pytest.importorskip("rliable", reason="lfdo-eval needs rliable (the eval extra)")
    from lfdo_env.baselines import evaluate
    return evaluate


def _eval_error(ev, argv, capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        ev.evaluate(argv)
    assert exc.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1
    return lines[0]


def test_a_policy_typo_in_lfdo_eval_is_one_short_line_naming_the_match(ev, tmp_path, capsys):
    line = _eval_error(ev, ["--policies", "reference", "residual-ppo-lq",
                            "--out", str(tmp_path / "o")], capsys)
    assert line.startswith("lfdo-eval: error: policies: unknown policy 'residual-ppo-lq' "
                           "(did you mean 'residual-ppo-lqr'")
    assert len(line) < 200 and "lfdo-eval --list" in line
    assert not (tmp_path / "o").exists()


def test_a_scenario_typo_in_lfdo_eval_names_the_match(ev, tmp_path, capsys):
    line = _eval_error(ev, ["--policies", "reference", "--scenarios", "held-out",
                            "--out", str(tmp_path / "o")], capsys)
    assert line.startswith("lfdo-eval: error: scenarios: unknown scenario 'held-out' "
                           "(did you mean 'heldout'?)")
    assert len(line) < 200


def test_lfdo_eval_list_prints_every_name_within_100_columns(ev, capsys):
    with pytest.raises(SystemExit) as exc:
        ev.evaluate(["--list"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert max(len(line) for line in out.splitlines()) <= 100
    listed = {m.group(1) for m in re.finditer(r"^  (\S+) ", out, re.M)}
    assert set(L.policy_names()) | set(L.list_families()) | {"paper", "paper-first-order"} \
        == listed


def test_lfdo_eval_list_into_a_closed_pipe_ends_quietly(ev, capsys, monkeypatch):
    """``lfdo-eval --list | head``: the reader closes the pipe; the printing stops with no
    traceback and no 'cannot write the output directory' (what main said before)."""
    class ClosedPipe:
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            pass

    monkeypatch.setattr("sys.stdout", ClosedPipe())
    with pytest.raises(SystemExit) as exc:
        ev.main(["--list"])
    assert exc.value.code == 1
    assert capsys.readouterr().err == ""


def test_lfdo_train_names_the_close_base_controller():
    from lfdo_env.baselines.train_residual import check_base_controller
    with pytest.raises(ConfigError, match=r"^controller: expected a base controller, got "
                                          r"'lqr_tuned' \(did you mean 'lqr-tuned'\?\)") as exc:
        check_base_controller("lqr_tuned", "residual")
    assert len(str(exc.value)) < 200
    with pytest.raises(ConfigError, match=r"'residual-ppo' \(a learned policy\)"):
        check_base_controller("residual-ppo", "residual")
    assert check_base_controller("lqr-tuned", "residual") == "lqr-tuned"
