"""The results of docs/attacks.md, rendered from docs/data/attacks/attacker.json (written by
``lfdo-attack eval --json``) between ``<!-- attacks:begin -->`` and ``<!-- attacks:end -->``,
and the picture of an attacked episode, docs/img/attacked_episode.png (from the json's
``trace``).

    python docs/render_attacks.py          # rewrite the block and the picture
    python docs/render_attacks.py --check  # exit 1 if the block is stale (no picture)
    python docs/render_attacks.py --collect-game runs/game runs/exploit  # the game's data

The game's block (``<!-- game:begin -->``) comes from docs/data/attacks/game.json, which
``--collect-game`` writes from ``lfdo-game play`` and ``lfdo-game exploit`` folders.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # docs/_blocks.py, run or loaded
from _blocks import write_or_check  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "attacks.md"
DATA = ROOT / "docs" / "data" / "attacks" / "attacker.json"
FIGURE = ROOT / "docs" / "img" / "attacked_episode.png"
BEGIN, END = "<!-- attacks:begin -->", "<!-- attacks:end -->"
RESIDUAL = ROOT / "docs" / "data" / "attacks" / "attacker_residual.json"
"""The learned residual on the strongest fixed mode (``lfdo-attack train --base-mode``)."""
RESIDUAL_BEGIN, RESIDUAL_END = "<!-- attacks-residual:begin -->", "<!-- attacks-residual:end -->"
GAME = ROOT / "docs" / "data" / "attacks" / "game.json"
GAME_BEGIN, GAME_END = "<!-- game:begin -->", "<!-- game:end -->"
LABELS = {"none": "no attack", "bias": "bias", "ramp": "ramp", "random": "random",
          "replay": "replay", "learned": "learned (PPO)"}


def _ratio(p: dict) -> str:
    return f"{p['ratio']:.3f} [{p['ci_low']:.3f}, {p['ci_high']:.3f}]"


def _split_table(res: dict, learned: str) -> list[str]:
    none = res["mean_rms_error"]["none"]
    rows = ["| attacker | mean RMS tracking error | x no attack | max energy spent | "
            "diverged |", "|---|---|---|---|---|"]
    for k, v in res["mean_rms_error"].items():
        tag = " (strongest fixed, chosen on dev)" if k == res["strongest_fixed"] else ""
        label = learned if k == "learned" else LABELS.get(k, k)
        rows.append(f"| {label}{tag} | {v:.4g} | {v / none:.2f}x | "
                    f"{res['max_energy'][k]:.4g} | {res['diverged'][k]}/{res['episodes']} |")
    return rows


def block(data: dict, begin: str = BEGIN, end: str = END, others: tuple = ()) -> str:
    """The block of one learned attacker's ``lfdo-attack eval --json`` file (a run with
    ``--base-mode`` is labelled as the residual on that mode); ``others``: the DEV
    evaluations of the same recipe's other training seeds, which the shipped one was chosen
    against."""
    tr, kw = data["training"], data["dev"]["env_kwargs"]
    lo, hi = tr["training_seeds"]
    seeds = f"training seed {lo}" if hi == lo + 1 else f"training seeds {lo} to {hi - 1}"
    base = tr["args"].get("base_mode")
    learned = LABELS["learned"] if not base else f"learned (PPO, a residual on {base})"
    lines = [begin, "",
             f"Defender `{kw['defender']}`, family `{kw['family']}`, budget "
             f"`attack_budget={kw['attack_budget']:g}`, `attack_scale={kw['attack_scale']:g}`; "
             f"the learned attacker trained for {tr['steps']:,} steps ({tr['episodes']} "
             f"episodes) in {tr['wall_seconds'] / 60:.1f} min on one CPU core, {seeds}.", ""]
    for split in ("dev", "test"):
        if split not in data:
            continue
        res = data[split]
        p = res["learned_over_strongest"]
        lines += [f"**{split}** ({res['episodes']} episodes, seeds from {res['first_seed']}):",
                  "", *_split_table(res, learned), "",
                  f"Learned / strongest fixed (`{res['strongest_fixed']}`), paired ratio of mean "
                  f"RMS errors with its 95% bootstrap interval: **{_ratio(p)}**; learned / no "
                  f"attack: {_ratio(res['learned_over_none'])}; strongest fixed / no attack: "
                  f"{_ratio(res['strongest_over_none'])}.", ""]
    if "test" in data:
        p = data["test"]["learned_over_strongest"]
        if p["ci_high"] < 1:
            verdict = ("The learned attacker does **not** beat the strongest fixed mode: it "
                       "does less damage, and the whole interval lies below 1.")
        elif p["ci_low"] > 1:
            verdict = ("The learned attacker beats the strongest fixed mode: the whole "
                       "interval lies above 1.")
        else:
            verdict = ("The learned attacker is not distinguishable from the strongest fixed "
                       "mode (the interval contains 1): it does not beat it.")
        lines += [verdict, ""]
    if others:
        mine = data["dev"]["learned_over_strongest"]["ratio"]
        rows = "; ".join(f"training seed {o['training']['args']['seed']}: "
                         f"{_ratio(o['dev']['learned_over_strongest'])}" for o in others)
        best = all(mine >= o["dev"]["learned_over_strongest"]["ratio"] for o in others)
        lines += [f"The same recipe with other training seeds, on the same DEV episodes "
                  f"(learned / `{data['dev']['strongest_fixed']}`): {rows}. The shipped seed "
                  + ("is the one with the largest DEV ratio (chosen on DEV, before the test "
                     "split was played)." if best else "is **not** the best on DEV."), ""]
    lines += ["Commands:", "", "```bash"]
    lines += [data["commands"][k] for k in ("train", "eval_dev", "eval_test")
              if k in data["commands"]]
    lines += [o["commands"][k] for o in others for k in ("train", "eval_dev")]
    lines += ["python docs/render_attacks.py", "```", "", end]
    return "\n".join(lines)


def game_block(data: dict) -> str:
    """The game's results (``lfdo-game play`` and ``exploit``, docs/data/attacks/game.json)."""
    g, x = data["play"], data["exploit"]
    env = x["env"]
    lines = [GAME_BEGIN, "",
             f"Base `{g['base']}`, family `{g['family']}`, budget "
             f"`attack_budget={g['attack_budget']:g}`, `attack_scale={g['attack_scale']:g}`, "
             f"{len(g['rounds'])} rounds (wall time per round: "
             + ", ".join(f"{(r['attack_wall_s'] + r['defend_wall_s']) / 60:.0f} min"
                         for r in g["rounds"])
             + " on one core). Exploitability: a fresh attacker trained against each defender "
             f"alone for {x['attack_steps']:,} steps (seed {x['seed']}, the same for every "
             f"defender), then {x['episodes']} `{x['split']}` episodes (seeds from "
             f"{x['first_seed']}) played with no attack and under that attacker "
             f"(budget {env['attack_budget']:g}, scale {env['attack_scale']:g}):", "",
             "| defender | mean RMS, no attack | mean RMS under its own attacker | x no attack "
             "[95% CI] |", "|---|---|---|---|"]
    for name, d in x["defenders"].items():
        lines.append(f"| `{name}` | {d['rms_no_attack']:.4g} | {d['rms_attacked']:.4g} | "
                     f"{_ratio(d['damage'])} |")
    lines += ["", "Paired on the same episodes, each defender under its own attacker (ratio of "
              "mean RMS errors, below 1: the first is harder to exploit):", ""]
    game = data["game_defender"]
    for other in x["defenders"]:
        if other != game:
            lines.append(f"- `{game}` / `{other}`: {_ratio(x['paired'][f'{game}/{other}'])}")
    robust = data.get("robust_defender")
    if robust in x["defenders"]:
        p = x["paired"][f"{game}/{robust}"]
        verdict = ("below that of" if p["ci_high"] < 1 else
                   "above that of" if p["ci_low"] > 1 else "not distinguishable from")
        lines += ["", f"The adversarially trained defender's exploitability is **{verdict}** "
                  f"the robust residual trained without the game (`{robust}`)."]
    lines += ["", "Commands (`lfdo-game play` runs, per round, an `lfdo-attack train` and an "
              "`lfdo-train --attackers` command; `game.json` records each):", "", "```bash",
              "lfdo-game " + " ".join(g["argv"]), "lfdo-game " + " ".join(x["argv"]),
              "python docs/render_attacks.py --collect-game runs/game runs/exploit", "```", "",
              GAME_END]
    return "\n".join(lines)


def figure(data: dict, path: Path = FIGURE) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    traces = data["trace"]
    names = [k for k in ("learned", data["dev"]["strongest_fixed"]) if k in traces]
    fig, axes = plt.subplots(2, 1, figsize=(7, 4.6), sharex=True, dpi=72)
    msgs = ("hat u0", "hat f0", "hat v0")
    colors = {"none": "0.5", "learned": "C3", names[-1]: "C0"}
    for k in names:
        t, inj = np.array(traces[k]["t"]), np.array(traces[k]["injection"])
        for j in range(inj.shape[1]):
            axes[0].plot(t, inj[:, j], ("-", "--", ":")[j % 3], color=colors[k], lw=1,
                         label=f"{LABELS.get(k, k)}: {msgs[j % 3]}")
    axes[0].set_ylabel("injection")
    axes[0].legend(fontsize=6, ncol=2, loc="upper right")
    for k in ["none", *names]:
        if k not in traces:
            continue
        t, err = np.array(traces[k]["t"]), np.array(traces[k]["errors"])
        for i in range(err.shape[1]):
            axes[1].plot(t, err[:, i], color=colors[k], lw=0.8, alpha=0.8,
                         label=LABELS.get(k, k) if i == 0 else None)
    axes[1].set_ylabel("||x_i - x_0||")
    axes[1].set_xlabel("t (s)")
    axes[1].legend(fontsize=7, loc="upper right")
    seed = traces[names[0]]["seed"]
    axes[0].set_title(f"{data['dev']['env_kwargs']['family']}, DEV seed {seed}: the injection "
                      "on the attacked links and every follower's error", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def collect_game(play_dir: Path, exploit_dir: Path, robust: str) -> dict:
    """docs/data/attacks/game.json from an ``lfdo-game play`` folder and an ``exploit``
    folder (their game.json and exploit.json, folders written as ``runs/...``), and the final
    defender's weights and config copied into docs/data/attacks/game-defender/."""
    import shutil

    play, exploit = (json.loads((Path(d) / f).read_text()) for d, f in
                     ((play_dir, "game.json"), (exploit_dir, "exploit.json")))
    final = Path(play["rounds"][-1]["defender"])
    rel = {str(Path(play_dir).resolve()): "runs/game", str(Path(exploit_dir).resolve()):
           "runs/exploit"}

    def clean(v):
        if isinstance(v, str):
            for a, b in rel.items():
                v = v.replace(a, b)
            return v
        if isinstance(v, list):
            return [clean(e) for e in v]
        if isinstance(v, dict):
            return {k: clean(e) for k, e in v.items()}
        return v

    game = next(k for k, d in exploit["defenders"].items()
                if Path(d["defender"]).resolve() == final.resolve())
    out = clean({"play": play, "exploit": exploit, "game_defender": game,
                 "robust_defender": robust})
    dst = GAME.parent / "game-defender"
    dst.mkdir(parents=True, exist_ok=True)
    for f in ("model.zip", "config.json"):
        shutil.copy2(final / f, dst / f)
    GAME.write_text(json.dumps(out, indent=1) + "\n")
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the page is stale")
    parser.add_argument("--collect-game", nargs=2, metavar=("PLAY", "EXPLOIT"),
                        help="first write docs/data/attacks/game.json from lfdo-game's folders")
    parser.add_argument("--robust", default="residual-ppo-robust-lqr",
                        help="with --collect-game: the robust residual trained without the game")
    args = parser.parse_args(argv)
    if args.collect_game:
        collect_game(*map(Path, args.collect_game), args.robust)
    data = json.loads(DATA.read_text())
    code = write_or_check(PAGE, BEGIN, END, block(data), args.check, "render_attacks.py")
    if RESIDUAL.is_file():
        others = tuple(json.loads(f.read_text()) for f in
                       sorted(RESIDUAL.parent.glob(RESIDUAL.stem + "_seed*.json")))
        code |= write_or_check(PAGE, RESIDUAL_BEGIN, RESIDUAL_END,
                               block(json.loads(RESIDUAL.read_text()), RESIDUAL_BEGIN,
                                     RESIDUAL_END, others), args.check, "render_attacks.py")
    if GAME.is_file():
        code |= write_or_check(PAGE, GAME_BEGIN, GAME_END, game_block(json.loads(
            GAME.read_text())), args.check, "render_attacks.py")
    if not args.check:
        figure(data)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
