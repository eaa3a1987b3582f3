"""skrl 2.1.1: MAPPO over the PettingZoo env, one policy and one central critic shared by all.

Failure: MAPPO(..., cfg=MAPPO_CFG(...)) (or cfg={}) raises, before anything runs,
  ValueError: Specified keys (set()) do not match possible agents ({'follower_1', ...})
  in skrl/multi_agents/torch/base.py:89 (MultiAgentCfg.expand, called by MAPPO.__init__ via
  mappo_cfg.py:137): a dict field counts as per-agent, so the defaults `{}` of
  learning_rate_scheduler_kwargs and the *_preprocessor_kwargs "do not match" the agents.
Workaround: give those four fields one (empty) dict per agent, as below.
Sharing: the same models under every agent share parameters, but MAPPO keeps an optimizer
  per agent and updates the shared nets N times per rollout (once per agent's data).
Also: set_seed() before wrap_env (the wrapper seeds its first reset with it). Hand-written
  Models need compute(self, inputs, role=""): GaussianMixin.act (gaussian.py:80) passes role
  positionally, Model.compute declares it keyword-only (TypeError: ... 3 were given).
"""
import math
import sys

import torch
from skrl.envs.wrappers.torch import wrap_env
from skrl.memories.torch import RandomMemory
from skrl.multi_agents.torch import ExperimentCfg
from skrl.multi_agents.torch.mappo import MAPPO, MAPPO_CFG
from skrl.trainers.torch import SequentialTrainer
from skrl.utils import set_seed
from skrl.utils.model_instantiators.torch import deterministic_model, gaussian_model

from lfdo_env import make_env

seed = int(sys.argv[1]) if len(sys.argv) > 1 else 0
set_seed(seed)
env = wrap_env(make_env("paper", family="train", duration=1.0, residual_scale=20.0),
               wrapper="pettingzoo")
agents = env.possible_agents
spaces = dict(observation_space=env.observation_space(agents[0]), device=env.device,
              state_space=env.state_space(agents[0]), action_space=env.action_space(agents[0]))
mlp = lambda inp: [{"name": "net", "input": inp, "layers": [64], "activations": "tanh"}]  # noqa
shared = {"policy": gaussian_model(**spaces, clip_actions=True, network=mlp("OBSERVATIONS"),
                                   output="ACTIONS"),  # local observation -> residual action
          "value": deterministic_model(**spaces, network=mlp("STATES"), output="ONE")}  # state()
empty = {k: {u: {} for u in agents} for k in ("learning_rate_scheduler_kwargs",  # workaround
    "observation_preprocessor_kwargs", "state_preprocessor_kwargs", "value_preprocessor_kwargs")}
cfg = MAPPO_CFG(rollouts=40, learning_epochs=2, mini_batches=2, **empty,
                experiment=ExperimentCfg(write_interval=0, checkpoint_interval=0))  # no files
mappo = MAPPO(possible_agents=agents, models={u: shared for u in agents}, device=env.device,
              memories={u: RandomMemory(memory_size=40, device=env.device) for u in agents},
              observation_spaces=env.observation_spaces, state_spaces=env.state_spaces,
              action_spaces=env.action_spaces, cfg=cfg)
trainer = SequentialTrainer(env=env, agents=mappo, cfg={"timesteps": 200, "headless": True,
                            "disable_progressbar": True, "close_environment_at_exit": False})
trainer.train()  # 200 env steps = 10 episodes; an update every 40 steps
(obs, _), ret, steps = env.reset(), 0.0, 0  # one evaluation episode with the mean action
with torch.no_grad():
    while env.agents:
        act = {u: shared["policy"].act({"observations": obs[u]}, role="policy")[1]["mean_actions"]
               for u in agents}
        obs, rew, term, trunc, _ = env.step(act)
        ret, steps = ret + sum(float(r.sum()) for r in rew.values()) / len(agents), steps + 1
params = sum(p.double().sum().item() for p in shared["policy"].parameters())
print(f"skrl_mappo seed={seed} train_timesteps={trainer.cfg.timesteps} eval_steps={steps} "
      f"eval_return_mean={ret:.4f} finite={math.isfinite(ret)} policy_param_sum={params:.10f}")
