"""SB3 PPO (one policy shared by every follower) over SuperSuit's vector env, seeded.

Failure (SuperSuit 3.11.0, SB3 2.9): PPO("MlpPolicy", venv, seed=0), venv = ss.concat_vec_envs_v1(
  ss.pettingzoo_env_to_vec_env_v1(make_env(...)), 2, num_cpus=0, base_class="stable_baselines3")
  -> AttributeError: 'ConcatVecEnv' object has no attribute 'seed'
  PPO.__init__ -> set_random_seed -> stable_baselines3/common/vec_env/base_vec_env.py:396
  (VecEnvWrapper.seed: `return self.venv.seed(seed)`); ConcatVecEnv (a gymnasium VectorEnv,
  supersuit/vector/concat_vec_env.py) has no seed(). SB3VecEnvWrapper.reset(seed=s) calls it
  too. Its step_wait ORs truncation into `done`, no info["TimeLimit.truncated"]: no bootstrap.
Workaround: wrap the plain gymnasium ConcatVecEnv (base_class="gymnasium") in the subclass
  below: seed() stores the seed for the next reset (SB3's VecEnv.seed contract), reset()
  passes it on (env k gets seed + k), step_wait() marks time-limit truncations.
Caveat: MarkovVectorEnv.step merges the reset infos into the last step's, so there
  info["diverged"] and info["t"] are the new episode's (False, 0.0); `done` is still right.
Fast path: lfdo_env.make_vec_env("paper", num_envs=E, seed=0, ...) has all this built in.
"""
import hashlib
import sys

import numpy as np
import supersuit as ss
from stable_baselines3 import PPO

from lfdo_env import make_env
from lfdo_env.integrations.supersuit import SeededSB3VecEnv

if __name__ == "__main__":
    seed = int(sys.argv[1]) if len(sys.argv) > 1 else 0
    par = make_env("paper", family="train", duration=1.0, residual_scale=20.0)  # 20 steps
    venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(par), 2, num_cpus=0)
    venv = SeededSB3VecEnv(venv)  # 2 envs x 5 followers = 10 slots, one shared policy
    model = PPO("MlpPolicy", venv, n_steps=40, batch_size=100, n_epochs=2, seed=seed, device="cpu")
    model.learn(total_timesteps=800)  # 2 rollouts of 40 steps x 10 slots
    buf = model.rollout_buffer  # the last rollout: steps 40..79, two whole episodes per slot
    blob = [buf.observations, buf.rewards] + [p.detach().numpy() for p in model.policy.parameters()]
    digest = hashlib.sha256(b"".join(a.tobytes() for a in blob)).hexdigest()[:16]
    ep = buf.rewards[:20].sum(axis=0)  # steps 40..59: one episode per slot
    print(f"supersuit_sb3 seed={seed} slots={venv.num_envs} timesteps={model.num_timesteps} "
          f"episode_return_mean={ep.mean():.4f} finite={bool(np.isfinite(buf.rewards).all())} "
          f"digest={digest}")
