"""The env card, rendered from the code into docs/env-card.md (between ``<!-- env-card:begin
-->`` and ``<!-- env-card:end -->``): which view for which framework, then one table per
view (spaces with their named entries, action meaning, reward terms and weights, episode
end, seeding), every space, name, default and weight read from the environments
themselves (built here on the core alone: the SB3 and TorchRL views are described from the
batched env they wrap, and ``tests/test_env_card.py`` checks them against the real views
where their extras are installed).

    python docs/render_env_card.py          # rewrite the block
    python docs/render_env_card.py --check  # exit 1 if the block is stale
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # docs/_blocks.py, run or loaded
from _blocks import write_or_check  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "env-card.md"
BEGIN, END = "<!-- env-card:begin -->", "<!-- env-card:end -->"
TORCHRL_GROUP = "followers"
"""The TorchRL env's agent group (``lfdo_env.envs.torchrl_env.GROUP``; the test compares)."""
E = "E"
"""How the card writes the number of environments of a batched view."""


def g(x) -> str:
    """A number as the card writes it: ``1e4`` for 10000.0 is left to ``:g`` (``10000``),
    exponents lose their ``+`` and leading zeros (``1e15``, ``1e-6``)."""
    return re.sub(r"e([+-])0*(\d)", lambda m: "e" + m[1].replace("+", "") + m[2], f"{x:g}")


def code(x) -> str:
    return f"`{x}`"


def names(seq, limit: int | None = None) -> str:
    """``a``, ``b``, ... as Markdown code, all of them or the first and last ``limit``."""
    seq = list(seq)
    if limit is not None and len(seq) > 2 * limit + 1:
        return ", ".join(map(code, seq[:limit])) + ", ..., " + ", ".join(map(code, seq[-limit:]))
    return ", ".join(map(code, seq))


def table(rows) -> list[str]:
    """A two-column table (what, value) without a header row's words."""
    out = ["| | |", "|---|---|"]
    out += [f"| {k} | {v} |" for k, v in rows]
    return out + [""]


def facts() -> dict:
    """Everything the card states, read from the code."""
    import gymnasium as gym

    import lfdo_env as L
    from lfdo_env.envs import families as fam
    from lfdo_env.envs import reward as rw
    from lfdo_env.envs.batched import BatchedEnv
    from lfdo_env.envs.features import Features
    from lfdo_env.envs.gym_env import ENV_ID, ENV_IDS
    from lfdo_env.envs.observation import INTEGRAL_TAU, OBS_ENTRIES, SCALARS, SPEC_NAMES
    from lfdo_env.envs.options import DEFAULTS, MAX_DIVERGENCE_BOUND, OPTIONS
    from lfdo_env.errors import FLOAT32_SAFE

    env = L.make_env()
    direct = L.make_env(control="direct")
    attacked = L.make_env(attacker=True, attack_fraction=0.5)
    first = L.make_env("paper-first-order")
    genv = gym.make(ENV_ID)
    benv = BatchedEnv(num_envs=2)
    a0 = env.possible_agents[0]
    return dict(
        L=L, fam=fam, rw=rw, env=env, direct=direct, attacked=attacked, first=first,
        genv=genv, benv=benv, a0=a0, sc=env.scenario, ENV_ID=ENV_ID, ENV_IDS=ENV_IDS,
        OBS_ENTRIES=OBS_ENTRIES, SCALARS=SCALARS, SPEC_NAMES=SPEC_NAMES,
        INTEGRAL_TAU=INTEGRAL_TAU, D=DEFAULTS, OPTIONS=OPTIONS, TERMS=Features.TERMS,
        MAX_DIVERGENCE_BOUND=MAX_DIVERGENCE_BOUND, FLOAT32_SAFE=FLOAT32_SAFE)


def which_view(f) -> list[str]:
    env_id = f["ENV_ID"]
    return [
        "## Which view for which framework", "",
        "| you use | take | entry point |", "|---|---|---|",
        "| PettingZoo, or a multi-agent library that reads it (RLlib, Tianshou, SuperSuit, "
        "skrl) | the PettingZoo `ParallelEnv`, one agent per follower | "
        "`lfdo_env.make_env(...)` |",
        "| a single-agent Gymnasium algorithm: one controller for every follower | the "
        f"Gymnasium env | `gymnasium.make(\"{env_id}\", ...)` |",
        "| stable-baselines3 with one policy shared by every follower (parameter sharing) "
        "| the SB3 `VecEnv` | `lfdo_env.make_vec_env(..., num_envs=E)` |",
        "| TorchRL or BenchMARL | the TorchRL env | `lfdo_env.make_torchrl_env(..., "
        "num_envs=E)` |",
        "| your own loop over NumPy arrays, many environments per step | the batched env | "
        "`lfdo_env.envs.BatchedEnv(..., num_envs=E)` |", "",
        "Every view runs the same compiled core with the same options (each takes every "
        "argument of `make_env`) and gives the same observations and rewards for the same "
        "seed ([Environments](envs.md)).", ""]


def common(f) -> list[str]:
    env, sc, D, rw = f["env"], f["sc"], f["D"], f["rw"]
    v0, v1 = rw.REWARD_V0, rw.REWARD_V1
    ids = {r: i for i, r in f["ENV_IDS"].items()}
    floor2 = g(rw.LOG_FLOOR ** 2)
    w = f"`w_pos` = {g(D.w_pos)}, `w_vel` = {g(D.w_vel)}, `w_u` = {g(D.w_u)}"
    n_agents = f"`{env.followers[0]}` ... `{env.followers[-1]}`"
    return [
        "## Every view, at the defaults", "",
        *table([
            ("version", f"`leader_follower_v1` (`{ids[v1]}`, `reward=\"{v1}\"`); "
                        f"`leader_follower_v0` (`{ids[v0]}`) differs in its reward only "
                        f"(`reward=\"{v0}\"`)"),
            ("scenario", f"`{sc.name}`: order {sc.order}, dim {sc.dim}, {sc.n} followers "
                         f"(graph `{sc.graph}`), control step dt = {g(sc.dt)} s, "
                         f"{g(sc.duration)} s = {sc.n_steps} steps; `paper-first-order`: "
                         f"order 1"),
            ("agents", f"{n_agents} (N = {env.n})"),
            ("control", f"`control=\"residual\"` (default): the action `a_i` in [-1, 1] "
                        "is added to the base controller's input, `u_i = u_ref_i + "
                        f"residual_scale * a_i` (`residual_scale` = {g(D.residual_scale)}; a "
                        f"zero action is the base controller `controller=\"{D.controller}\"`, "
                        "the paper's); `control=\"direct\"`: the action is the input `u_i` in "
                        f"[-u_max, u_max] (`u_max` = {g(D.u_max)}), held over the step. "
                        "Actions outside the box are clipped"),
            ("observation", f"per follower, {env.feats.obs_dim} entries in order 2 "
                            f"({f['first'].feats.obs_dim} in order 1), local information "
                            "only; `env.obs_names` names them (table below)"),
            ("reward (v1)", f"`reward=\"{v1}\"`: `r_i = -(w_pos l(e_pos) + w_vel l(e_vel) + "
                            f"w_u l(e_u)) dt`, `l(e) = log(1 + e / {floor2})`, `e_pos = "
                            "‖x_i - x_0‖²`, `e_vel = ‖v_i - v_0‖²` (second order), `e_u = "
                            "‖g_i u_i + f_i - u_0 - f_0‖²` (the tracking effort; true "
                            "signals and gain, `f_i` plus the nonlinear term with "
                            f"nonlinear followers); {w} ([The reward](reward.md))"),
            ("reward (v0)", f"`reward=\"{v0}\"`: `r_i = -(w_pos e_pos + w_vel e_vel + w_u "
                            f"‖u_i‖²) dt`, the same weights; `\"tracking\"`: v1's terms "
                            "squared, no logarithm"),
            ("reward terms", f"{names(f['TERMS'])} (each `<= 0`, their sum is the reward); "
                             "`shared_reward=True`: every follower gets the team mean"),
            ("termination", "divergence only: a non-finite value, a tracking or estimation "
                            "error (the `f_i` estimate against `f_i` plus the nonlinear "
                            "term with nonlinear followers) beyond `divergence_bound` "
                            "(default "
                            f"{g(D.divergence_bound)}, at most {g(f['MAX_DIVERGENCE_BOUND'])}),"
                            f" or an observation, reward or state entry beyond "
                            f"{g(f['FLOAT32_SAFE'])}; `diverged` is then True"),
            ("truncation", f"at the scenario's duration ({sc.n_steps} steps of `paper`)"),
            ("starting state", "the scenario's initial state, every estimate zero; with "
                               "`family=...` a new scenario is drawn at every reset"),
            ("evaluation seeds", seeds(f)),
        ])]


def seeds(f) -> str:
    fam = f["fam"]

    def r(s: range) -> str:
        return f"[{s.start:_}, {s.stop:_})".replace("_", " ")

    return (f"training seeds are in [0, {fam.DEV_SEEDS.start:_}) by convention".replace("_", " ")
            + f"; model selection uses `VALIDATION_SEEDS` {r(fam.VALIDATION_SEEDS)} (which "
            f"training never draws); `lfdo-eval` plays every family on its split's seeds, "
            f"`TEST_SEEDS` {r(fam.TEST_SEEDS)} (the default, sealed: nothing trains or "
            f"tunes on them) or `DEV_SEEDS` {r(fam.DEV_SEEDS)} (`--split dev`; "
            "`HELDOUT_SEEDS` is its old name)")


def entries(f) -> list[str]:
    env = f["env"]
    order2 = set(env.obs_names)
    order1 = set(f["first"].obs_names)
    lines = ["## Observation entries (`env.obs_names`)", "",
             f"One follower's observation in order, at `dim=1` (index as in order 2; "
             "`name[a]` per axis when `dim > 1`). `obs_scale` "
             f"(default {g(f['D'].obs_scale)}) multiplies the entries marked so.", "",
             "| # | name | orders | meaning | scaled |", "|---|---|---|---|---|"]
    extra = []
    for name, only, scaled, meaning in f["OBS_ENTRIES"]:
        orders = "2" if only == 2 else "1, 2"
        row = (f"| {code(name)} | {orders} | {meaning} | {'yes' if scaled else 'no'} |")
        if name in order2:
            assert name in order1 or only == 2, name
            lines.append(f"| {env.obs_names.index(name)} " + row)
        else:
            extra.append(row)
    specs = names(f["SPEC_NAMES"])
    lines += [f"| +{len(extra)} " + row for row in extra]
    lines += ["",
              f"`obs_integral=True` appends `err_integral` (time constant "
              f"{g(f['INTEGRAL_TAU'])} s, layout `lfdo-obs/2`); `obs_specs=True` then "
              f"appends the datasheet entries {specs} (noise standard deviations times "
              "`obs_scale`, the delay in seconds, the loss probability). Never observed: the "
              "true `f_i`, `f_0`, `v_0`, the velocities `v_i` and non-neighbours.", ""]
    return lines


def parallel(f) -> list[str]:
    env, direct, att, a0 = f["env"], f["direct"], f["attacked"], f["a0"]
    A = "attacker_0"
    return [
        "## PettingZoo `ParallelEnv`", "",
        "`lfdo_env.make_env(...)`, `lfdo_env.leader_follower_v1.parallel_env(...)` (AEC: "
        "`leader_follower_v1.env(...)`).", "",
        *table([
            ("agents", f"`env.possible_agents`: {names(env.possible_agents)}; with "
                       f"`attacker=True` also `{A}`"),
            ("observation", f"`env.observation_space(agent)`: "
                            f"`{env.observation_space(a0)}`, entries `env.obs_names`: "
                            f"{names(env.obs_names)}"),
            ("action", f"`env.action_space(agent)`: `{env.action_space(a0)}` (residual), "
                       f"`{direct.action_space(a0)}` (direct); `env.step({{agent: action}})` "
                       "takes every live agent's"),
            ("reward", "`rewards[agent]`, the follower's own; `infos[agent]` holds "
                       f"{names(f['TERMS'])}, `diverged` and `t`"),
            ("state", f"`env.state()`: `{env.state_space}` (privileged: positions, "
                      "velocities, true signals, estimates), entries `env.state_names`: "
                      f"{names(env.state_names, 3)}"),
            ("episode end", "`terminations[agent]` on divergence, `truncations[agent]` at "
                            "the duration, for every agent at once; then `env.agents` is "
                            "empty and stepping raises: call `reset()`"),
            ("seeding", "`env.reset(seed=s)` reseeds the env's RNG "
                        "(`np.random.default_rng(s)`), which draws each episode's scenario "
                        "from the family; `reset(options={\"scenario\": sc})` plays `sc` for "
                        "one episode"),
            (f"`{A}`", f"`attacker=True` (PettingZoo only): observation "
                       f"`{att.observation_space(A)}` "
                       f"(`env.attacker_obs_names`: {names(att.attacker_obs_names, 2)}), "
                       f"action `{att.action_space(A)}` times `attack_scale` (default "
                       f"{g(f['D'].attack_scale)}) added to the messages on the attacked "
                       "links, energy budget `attack_budget` (default "
                       f"{g(f['D'].attack_budget)}) per episode; reward: the followers' mean "
                       "tracking cost"),
        ])]


def gymnasium_view(f) -> list[str]:
    genv = f["genv"]
    u = genv.unwrapped
    return [
        "## Gymnasium env", "",
        f"`gymnasium.make(\"{f['ENV_ID']}\", ...)` (`lfdo_env.envs.LeaderFollowerGymEnv`): "
        "one centralised agent acts for every follower.", "",
        *table([
            ("observation", f"`{genv.observation_space}`: the followers' observations "
                            "concatenated in follower order; entries `env.unwrapped.obs_names`"
                            f": {names(u.obs_names, 2)}"),
            ("action", f"`{genv.action_space}`: follower 1's action, then follower 2's, ... "
                       f"(residual; direct: `[-u_max, u_max]`)"),
            ("reward", "the sum of the followers' rewards (`reward_reduction=\"mean\"`: the "
                       f"mean); `info` holds {names(f['TERMS'])} reduced the same way, "
                       "`diverged` and `t`"),
            ("state", "`info[\"state\"]` with `state_in_info=True` "
                      f"({len(u.state_names)} entries at `paper`, `env.unwrapped.state_names`)"),
            ("episode end", "`terminated` on divergence, `truncated` at the duration; "
                            "stepping after the end raises"),
            ("seeding", "`env.reset(seed=s)`, as the parallel env"),
        ])]


def vec_env(f) -> list[str]:
    benv, env, a0 = f["benv"], f["env"], f["a0"]
    n, od = benv.n, benv.obs_dim
    return [
        "## stable-baselines3 `VecEnv` (extra `sb3`)", "",
        f"`lfdo_env.make_vec_env(..., num_envs={E})`: {E} environments x N followers as "
        f"`{E} * N` slots of one shared policy; slot `e * N + i` is follower `i + 1` of "
        "environment `e`.", "",
        *table([
            ("observation", f"`venv.observation_space`: `{env.observation_space(a0)}` per "
                            f"slot, `obs` of shape `({E} * {n}, {od})` at `paper`; entries "
                            "`venv.obs_names` (the parallel env's)"),
            ("action", f"`venv.action_space`: `{env.action_space(a0)}` per slot (residual), "
                       f"`actions` of shape `({E} * {n}, {benv.dim})`"),
            ("reward", "each slot's follower's own reward (`shared_reward=True`: the team "
                       "mean), float32"),
            ("episode end", "all N slots of an environment are `done` together; its infos "
                            "carry `terminal_observation`, `TimeLimit.truncated` (the time "
                            "limit, not divergence), `diverged` and `episode` (`r`, `l`, "
                            "`t`, as `VecMonitor`); the environment is reset at once"),
            ("seeding", "`make_vec_env(seed=s)` or `venv.seed(s)`: environment `e` gets "
                        "`s + e * N` at the next reset (the episode of `make_env(...)."
                        "reset(seed=s + e * N)`)"),
        ])]


def torchrl_view(f) -> list[str]:
    benv = f["benv"]
    n, od, G = benv.n, benv.obs_dim, TORCHRL_GROUP
    terms = ", ".join(f"`(\"{G}\", \"info\", \"{t}\")`" for t in f["TERMS"])
    return [
        "## TorchRL env (extra `torchrl`)", "",
        f"`lfdo_env.make_torchrl_env(..., num_envs={E})`: one batched `EnvBase`, "
        f"`batch_size` `[{E}]`, one agent group `\"{G}\"` (BenchMARL's tasks wrap it).", "",
        *table([
            ("observation", f"`(\"{G}\", \"observation\")`: `[{E}, {n}, {od}]` float32 at "
                            "`paper`; last axis `env.obs_names` (the parallel env's)"),
            ("action", f"`(\"{G}\", \"action\")`: `[{E}, {n}, {benv.dim}]` float32 in the "
                       "env's action box"),
            ("reward", f"`(\"{G}\", \"reward\")`: `[{E}, {n}, 1]`; the terms {terms}"),
            ("state", f"`\"state\"`: `[{E}, {benv.state_dim}]` float32, `env.state_names`"),
            ("episode end", f"`(\"{G}\", \"done\")`, `terminated`, `truncated` `[{E}, {n}, "
                            f"1]` and `\"done\"`, ... `[{E}, 1]` (every follower of an env "
                            "ends together); finished environments are reset by TorchRL's "
                            "partial reset (`\"_reset\"`)"),
            ("seeding", "`env.set_seed(s)`: environment `e` gets `s + seed_offset + e * N`; "
                        "`device` only places the output tensors (the simulation runs on "
                        "the CPU)"),
        ])]


def batched_view(f) -> list[str]:
    benv = f["benv"]
    n, od = benv.n, benv.obs_dim
    return [
        "## Batched env (NumPy)", "",
        f"`lfdo_env.envs.BatchedEnv(..., num_envs={E})`: what the SB3 and TorchRL views "
        "wrap, framework-neutral.", "",
        *table([
            ("observation", f"`benv.reset(seeds)` and `benv.step(actions)` return `obs` of "
                            f"shape `({E}, {n}, {od})` at `paper`, float64 (a reused buffer: "
                            "copy it to keep it); last axis `benv.obs_names`"),
            ("action", f"`actions` of shape `({E}, {n}, {benv.dim})`, the parallel env's "
                       "meaning and box"),
            ("reward", f"`rew` of shape `({E}, {n})`, float64; the terms in "
                       f"`benv.feats.terms` `({E}, 3, {n})`"),
            ("episode end", f"`terminated`, `truncated` of shape `({E},)`; no automatic "
                            "reset: `benv.reset_envs(np.flatnonzero(terminated + "
                            "truncated))`"),
            ("seeding", "`benv.reset(seeds=s)`: environment `e` gets `s + e * N` (or one "
                        "seed per environment)"),
        ])]


def render() -> str:
    f = facts()
    lines = [BEGIN, "<!-- Generated by docs/render_env_card.py from lfdo_env's code; do not "
             "edit by hand. -->", ""]
    for part in (which_view, common, entries, parallel, gymnasium_view, vec_env, torchrl_view,
                 batched_view):
        lines += part(f)
    return "\n".join(lines).rstrip("\n") + "\n" + END


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="exit 1 if docs/env-card.md is stale")
    a = p.parse_args(argv)
    return write_or_check(PAGE, BEGIN, END, render(), a.check, "render_env_card.py")


if __name__ == "__main__":
    raise SystemExit(main())
