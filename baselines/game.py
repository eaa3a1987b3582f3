"""``lfdo-game``: robustness as a game between a defender residual and learned attackers
(docs/attacks.md, "Robustness as a game").

``lfdo-game play --base lqr-tuned --rounds 3 --out runs/game`` alternates best responses
with fictitious play's population: round r trains an attacker (``lfdo-attack train``)
against the defender of round r - 1 (round 1: the base controller alone, a zero residual),
then the defender of round r (``lfdo-train --attackers``: a residual on ``--base``, from the
previous round's weights) against every attacker trained so far, each episode's attacker
drawn uniformly from them. Every run lands in ``OUT/round-R/{attacker,defender}``;
``OUT/game.json`` records the commands, steps and wall times.

``lfdo-game exploit --defenders lqr-tuned residual-ppo-robust-lqr runs/game/round-3/defender
--out runs/exploit`` measures each defender's **exploitability**: a fresh attacker is trained
against that defender alone (the same budget, steps and seed for every defender), then the
defender plays the ``--split`` episodes (default ``test``) with no attack and under its
attacker. ``OUT/exploit.json`` holds the mean RMS tracking errors and the ratios between
defenders on the same episodes, paired, with their 95% bootstrap intervals.

Training seeds lie in ``[0, 10**6)`` (the attackers' and the defenders' environments),
never in the sealed test split; only ``exploit``'s final evaluation plays test episodes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from lfdo_env.attacker import DEFAULT_BUDGET, DEFAULT_FAMILY, DEFAULT_SCALE, AttackerEnv, NoAttack
from lfdo_env.envs.families import refuse_test_seeds, split_seeds
from lfdo_env.errors import ConfigError, check_int, check_positive

from .evaluation.stats import paired
from .helpformat import HelpFormatter
from .rundir import require_extra
from .train_attacker import LearnedAttacker
from .train_attacker import main as attack_main
from .train_attacker import play as play_one
from .train_residual import train as defend_main


def _run(tool: str, argv: list, log) -> float:
    """Run ``lfdo-train`` / ``lfdo-attack`` in this process; returns its wall time."""
    t0 = time.time()
    log(f"lfdo-game: {tool} {' '.join(argv)}")
    (attack_main if tool == "lfdo-attack" else defend_main)(argv)
    return time.time() - t0


def _common(a) -> list:
    out = ["--family", a.family, "--attack-budget", str(a.attack_budget), "--attack-scale",
           str(a.attack_scale)]
    return out + ([] if a.duration is None else ["--duration", str(a.duration)])


def attack_argv(a, defender: str, seed: int, out: Path) -> list:
    return ["train", "--defender", str(defender), *_common(a), "--total-timesteps",
            str(a.attack_steps), "--seed", str(seed), "--out", str(out), "--no-progress-bar"]


def defend_argv(a, attackers: list, init: str | None, seed: int, out: Path) -> list:
    argv = ["--controller", a.base, *_common(a), "--attackers", ",".join(map(str, attackers)),
            "--total-timesteps", str(a.defend_steps), "--num-envs", str(a.num_envs),
            "--seed", str(seed), "--checkpoint-freq", "0", "--out", str(out),
            "--no-progress-bar", "--overwrite", *a.train_option]
    if init:
        argv += ["--init-from", str(init)]
    return argv


def play(a, log=print) -> dict:
    """The game of ``a`` (``lfdo-game play``); returns and writes ``OUT/game.json``."""
    check_int("rounds", a.rounds, 1, 100)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    record = {"tool": "lfdo-game play", "argv": sys.argv[1:] if a.argv is None else a.argv,
              "base": a.base, "family": a.family, "attack_budget": a.attack_budget,
              "attack_scale": a.attack_scale, "rounds": []}
    defender, attackers = a.base, []
    for r in range(1, a.rounds + 1):
        rd = out / f"round-{r}"
        att, dfn = rd / "attacker", rd / "defender"
        seed = a.seed * 1000 + r  # one seed per round, in the training range
        aw = attack_argv(a, defender, seed, att)
        t_att = _run("lfdo-attack", aw, log)
        attackers.append(att)
        dw = defend_argv(a, attackers, None if defender == a.base else defender, seed, dfn)
        t_def = _run("lfdo-train", dw, log)
        record["rounds"].append({"round": r, "attacker": str(att), "defender": str(dfn),
                                 "attack_command": "lfdo-attack " + " ".join(aw),
                                 "defend_command": "lfdo-train " + " ".join(dw),
                                 "attack_wall_s": t_att, "defend_wall_s": t_def})
        defender = str(dfn)
    (out / "game.json").write_text(json.dumps(record, indent=2) + "\n")
    log(f"lfdo-game: wrote {out / 'game.json'}; the final defender is {defender}")
    return record


def _episodes(defender: str, attacker, kw: dict, seeds) -> tuple:
    env = AttackerEnv(defender=defender, **kw, record=True)
    return np.array([play_one(env, attacker, s)["rms_error"] for s in seeds]), env


def exploit(a, log=print) -> dict:
    """Each defender's exploitability (``lfdo-game exploit``); returns and writes
    ``OUT/exploit.json``."""
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    check_int("episodes", a.episodes, 1)
    kw = dict(family=a.family, attack_budget=a.attack_budget, attack_scale=a.attack_scale)
    if a.duration is not None:
        kw["duration"] = a.duration
    seeds = list(split_seeds(a.split, a.family)[:a.episodes])
    res = {"tool": "lfdo-game exploit", "argv": sys.argv[1:] if a.argv is None else a.argv,
           "split": a.split, "episodes": len(seeds), "first_seed": seeds[0],
           "attack_steps": a.attack_steps, "seed": a.seed, "env": kw, "defenders": {}}
    rms = {}
    for d in a.defenders:
        label = f"{Path(d).parent.name}/{Path(d).name}" if Path(d).exists() else d
        att = out / label.replace("/", "-")
        t = _run("lfdo-attack", attack_argv(a, d, a.seed, att), log)
        clean, _ = _episodes(d, NoAttack(), kw, seeds)
        hit, _ = _episodes(d, LearnedAttacker(att), kw, seeds)
        rms[label] = hit
        res["defenders"][label] = {"defender": str(d), "attacker": str(att),
                                   "attack_wall_s": t, "rms_no_attack": float(clean.mean()),
                                   "rms_attacked": float(hit.mean()),
                                   "damage": paired(hit[None, :, None], clean[None, :, None])[0],
                                   "per_episode": hit.tolist()}
        log(f"lfdo-game: {label}: rms {clean.mean():.4g} clean, {hit.mean():.4g} under its "
            f"own attacker")
    names = list(rms)
    res["paired"] = {f"{x}/{y}": paired(rms[x][None, :, None], rms[y][None, :, None])[0]
                     for x in names for y in names if x != y}
    (out / "exploit.json").write_text(json.dumps(res, indent=2) + "\n")
    log(f"lfdo-game: wrote {out / 'exploit.json'}")
    return res


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lfdo-game", description=__doc__.split("\n\n")[0],
                                formatter_class=HelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    shared = argparse.ArgumentParser(add_help=False)
    shared.add_argument("--family", default=DEFAULT_FAMILY, help="an attacked family")
    shared.add_argument("--attack-budget", type=float, default=DEFAULT_BUDGET)
    shared.add_argument("--attack-scale", type=float, default=DEFAULT_SCALE)
    shared.add_argument("--attack-steps", type=int, default=200_000,
                        help="steps of each attacker's training")
    shared.add_argument("--duration", type=float, default=None,
                        help="episode length in seconds (default: the scenario's)")
    shared.add_argument("--seed", type=int, default=0, help="in [0, 1000)")
    shared.add_argument("--out", required=True)
    g = sub.add_parser("play", parents=[shared], help="alternate best responses")
    g.add_argument("--base", default="lqr-tuned", help="the defender residual's base")
    g.add_argument("--rounds", type=int, default=3)
    g.add_argument("--defend-steps", type=int, default=1_000_000,
                   help="follower-steps of each defender's training")
    g.add_argument("--num-envs", type=int, default=8, help="the defender's environments")
    g.add_argument("--train-option", action="append", default=[],
                   help="an extra lfdo-train argument (repeatable), e.g. "
                        "--train-option=--obs-integral")
    g.set_defaults(func=play)
    e = sub.add_parser("exploit", parents=[shared], help="each defender's exploitability")
    e.add_argument("--defenders", nargs="+", required=True,
                   help="policy names or lfdo-train runs")
    e.add_argument("--split", default="test", choices=("dev", "test"))
    e.add_argument("--episodes", type=int, default=50)
    e.set_defaults(func=exploit)
    return p


def main(argv=None) -> None:
    a = build_parser().parse_args(argv)
    a.argv = argv
    try:
        require_extra("lfdo-game", "sb3", ("stable_baselines3", "torch"))
        check_int("seed", a.seed, 0, 999)
        check_positive("attack_budget", a.attack_budget)
        check_int("attack_steps", a.attack_steps, 1)
        refuse_test_seeds("seed", [a.seed])
        a.func(a)
    except ConfigError as exc:
        print(f"lfdo-game: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
