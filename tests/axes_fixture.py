"""Digests of trajectories with every robustness axis off (tests/test_axes.py).

``python tests/axes_fixture.py > tests/data/axes_off.json`` was run on the commit before
the axes were added (e318de9); with the axes off the system must stay bitwise that one.
Each case is a short run: simulate() for both orders and every integrator and controller
family, and env rollouts (PettingZoo env and the batched env on the train family) with a
fixed action sequence. The digest is the SHA-256 of the float64 bytes.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np


def _digest(arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(np.asarray(a, dtype=np.float64)).tobytes())
    return h.hexdigest()


def cases() -> dict:
    import lfdo_env as L
    from lfdo_env.envs.batched import BatchedEnv  # noqa: F401  (import check)

    out = {}
    for order in (1, 2):
        name = "paper" if order == 2 else "paper-first-order"
        for integ in ("semi-implicit", "rk4", "euler"):
            for ctrl in ("reference", "consensus", "no-u0-observer"):
                tr = L.simulate(name, controller=ctrl, integrator=integ, duration=10.0, seed=3)
                arr = [tr.x0, tr.x, tr.u] + [tr.estimates[k] for k in sorted(tr.estimates)]
                if tr.v is not None:
                    arr += [tr.v0, tr.v]
                out[f"simulate/{name}/{integ}/{ctrl}"] = _digest(arr)
        tr = L.simulate(name, duration=20.0, seed=1, dim=2, substeps=2, graph="ring",
                        n_followers=5, leader_links=(1.0, 0.0, 1.0, 0.0, 0.0))
        out[f"simulate/{name}/dim2-ring"] = _digest([tr.x, tr.u, tr.estimates["gain"]])
        for control in ("residual", "direct"):
            env = L.make_env(name, control=control, family="train", duration=5.0,
                             reward="input")  # the digests are leader_follower_v0's rewards
            obs, _ = env.reset(seed=11)
            rng = np.random.default_rng(0)
            rec = [np.stack([obs[a] for a in env.agents])]
            for _ in range(100):
                act = {a: rng.uniform(-1, 1, size=env.action_space(a).shape) for a in env.agents}
                obs, rew, term, trunc, _ = env.step(act)
                if not env.agents:
                    break
                rec.append(np.stack([obs[a] for a in env.agents]))
                rec.append(np.array([rew[a] for a in env.agents]))
            out[f"env/{name}/{control}"] = _digest(rec)
        venv = L.make_vec_env(name, num_envs=4, family="train", seed=5, duration=5.0,
                              reward="input")
        obs = venv.reset()
        rng = np.random.default_rng(1)
        rec = [obs]
        for _ in range(60):
            obs, rew, done, _ = venv.step(rng.uniform(-1, 1, size=(venv.num_envs,) +
                                                      venv.action_space.shape))
            rec += [obs, rew]
        out[f"vec/{name}"] = _digest(rec)
        # a batch large enough for the threaded kernel
        from lfdo_env.core.system import Batch, instantiate
        from lfdo_env.envs.families import get_family

        base = L.get_scenario(name, duration=2.0)
        rng = np.random.default_rng(7)
        insts = [instantiate(get_family("train").sample(rng, base), rng) for _ in range(40)]
        batch = Batch(insts)
        rec = []
        for _ in range(40):
            rec.append(batch.step().copy())
        rec.append(batch.y)
        out[f"batch40/{name}"] = _digest(rec)
    return out


if __name__ == "__main__":
    print(json.dumps(cases(), indent=1, sort_keys=True))
