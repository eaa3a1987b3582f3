"""Tianshou 2.0.1: PPO on the centralised Gymnasium view (one controller for all followers).

The plain single-agent route: gymnasium.make("lfdo_env/LeaderFollower-v1", ...) needs no
workaround (observation N*obs_dim, action N*dim, reward the followers' sum). The
multi-agent recipe, and why Tianshou's own multi-agent route fails, is tianshou_ma.py.
Seeded: torch and np.random (minibatch shuffling) and the envs' first resets.
"""
import sys

import gymnasium as gym
import numpy as np
import torch
from tianshou.algorithm import PPO
from tianshou.algorithm.modelfree.reinforce import ProbabilisticActorPolicy
from tianshou.algorithm.optim import AdamOptimizerFactory
from tianshou.data import Collector, VectorReplayBuffer
from tianshou.env import DummyVectorEnv
from tianshou.trainer import OnPolicyTrainerParams
from tianshou.utils.net.common import Net
from tianshou.utils.net.continuous import ContinuousActorProbabilistic, ContinuousCritic
from torch.distributions import Independent, Normal

import lfdo_env  # noqa: F401  (registers lfdo_env/LeaderFollower-v1)

seed = int(sys.argv[1]) if len(sys.argv) > 1 else 0
torch.manual_seed(seed), np.random.seed(seed)  # Tianshou shuffles minibatches with np.random
make = lambda: gym.make("lfdo_env/LeaderFollower-v1", scenario="paper", family="train",  # noqa
                        duration=1.0, residual_scale=20.0)  # 20 steps; obs 5*17, action 5*1
train_envs, test_envs = DummyVectorEnv([make, make]), DummyVectorEnv([make])
train_envs.seed(seed), test_envs.seed(seed + 100)
obs_space, act_space = train_envs.observation_space[0], train_envs.action_space[0]
net = lambda: Net(state_shape=obs_space.shape, hidden_sizes=[64])  # noqa: E731
actor = ContinuousActorProbabilistic(preprocess_net=net(), action_shape=act_space.shape,
                                     unbounded=True)
policy = ProbabilisticActorPolicy(actor=actor, dist_fn=lambda ls: Independent(Normal(*ls), 1),
                                  action_space=act_space, deterministic_eval=True,
                                  action_scaling=False)  # the box is already [-1, 1]
algo = PPO(policy=policy, critic=ContinuousCritic(preprocess_net=net()),
           optim=AdamOptimizerFactory(lr=3e-4))
train_col = Collector(algo, train_envs, VectorReplayBuffer(400, 2))
test_col = Collector(algo, test_envs)
stats = algo.run_training(OnPolicyTrainerParams(
    training_collector=train_col, test_collector=test_col, max_epochs=2, epoch_num_steps=400,
    collection_step_num_env_steps=200, update_step_num_repetitions=2, batch_size=100,
    test_step_num_episodes=1, verbose=False, show_progress=False))
final = test_col.collect(n_episode=2, reset_before_collect=True)
params = sum(p.double().sum().item() for p in algo.parameters())
print(f"tianshou_central seed={seed} train_steps={stats.train_step} "
      f"train_episodes={stats.train_episode} test_return_mean={final.returns.mean():.4f} "
      f"finite={bool(np.isfinite(final.returns).all())} param_sum={params:.10f}")
