"""How docs/attacks.md chose the attack budget and scale, on DEV seeds only: the defender's
mean RMS tracking error under each scripted attacker on the first 10 DEV episodes of
attack-links, for three budgets (output: budget_sweep.txt beside this file).

    NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 python docs/data/attacks/budget_sweep.py
"""

from pathlib import Path

import numpy as np

import lfdo_env as L
from lfdo_env.attacker import ATTACKERS, scripted_attacker
from lfdo_env.envs.families import DEV_SEEDS

lines = ["budget scale " + " ".join(ATTACKERS)]
for budget, scale in [(10, 1.0), (30, 1.0), (100, 2.0)]:
    env = L.AttackerEnv("lqr-tuned", attack_budget=budget, attack_scale=scale, record=True)
    means = []
    for mode in ATTACKERS:
        rms = []
        for s in DEV_SEEDS[:10]:
            obs, _ = env.reset(seed=s)
            att = scripted_attacker(mode, env, seed=s)
            done = False
            while not done:
                obs, _, term, trunc, _ = env.step(att(obs))
                done = term or trunc
            rms.append(env.episode_row()["rms_error"])
        means.append(f"{np.mean(rms):.3f}")
    lines.append(f"{budget} {scale:g} " + " ".join(means))
    print(lines[-1], flush=True)
Path(__file__).with_name("budget_sweep.txt").write_text("\n".join(lines) + "\n")
