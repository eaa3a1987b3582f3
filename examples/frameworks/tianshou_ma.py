"""Tianshou 2.0.1: PPO with one policy shared by every follower (parameter sharing).

Tianshou's own route, PettingZooEnv(parallel_to_aec(make_env(...))) + MultiAgentOnPolicyAlgorithm
of continuous PPO (one per follower, or one shared), fails: (1) at the first collect,
AttributeError: 'dict' object has no attribute 'obs_next' (tianshou/algorithm/multiagent/
marl.py:157: MultiAgentPolicy.forward strips `obs_next.obs` when obs has no "mask", i.e. for
Box actions; the collector's action batch has no obs_next). With that patched (set
`batch.obs_next = Batch()` if missing) it runs, but (2) followers 1..N-1 train on reward 0
(a transition takes the agent's env.rewards entry right after its AEC turn; parallel_to_aec
steps the env after the last turn only) and (3) obs_next is the NEXT follower's observation.
tests/test_frameworks.py pins all three. Working route, below: each follower is one env of a
Tianshou vector env (slot e*N+i: follower i+1 of env e; an env's followers step together).
"""
import sys

import numpy as np
import torch
from tianshou.algorithm import PPO
from tianshou.algorithm.modelfree.reinforce import ProbabilisticActorPolicy
from tianshou.algorithm.optim import AdamOptimizerFactory
from tianshou.data import Collector, VectorReplayBuffer
from tianshou.trainer import OnPolicyTrainerParams
from tianshou.utils.net.common import Net
from tianshou.utils.net.continuous import ContinuousActorProbabilistic, ContinuousCritic
from torch.distributions import Independent, Normal

from lfdo_env import make_env
from lfdo_env.integrations.tianshou import FollowerVectorEnv

if __name__ == "__main__":
    seed = int(sys.argv[1]) if len(sys.argv) > 1 else 0
    torch.manual_seed(seed), np.random.seed(seed)  # Tianshou shuffles minibatches with np.random
    make = lambda k, s: FollowerVectorEnv([make_env("paper", family="train", duration=1.0,  # noqa
                                                    residual_scale=20.0) for _ in range(k)], s)
    train_envs, test_envs = make(2, seed), make(1, seed + 100)  # 10 and 5 slots, 20-step episodes
    obs_space, act_space = train_envs.observation_space[0], train_envs.action_space[0]
    net = lambda: Net(state_shape=obs_space.shape, hidden_sizes=[64])  # noqa: E731
    actor = ContinuousActorProbabilistic(preprocess_net=net(), action_shape=act_space.shape,
                                         unbounded=True)
    policy = ProbabilisticActorPolicy(actor=actor, dist_fn=lambda ls: Independent(Normal(*ls), 1),
                                      action_space=act_space, deterministic_eval=True,
                                      action_scaling=False)  # the box is already [-1, 1]
    algo = PPO(policy=policy, critic=ContinuousCritic(preprocess_net=net()),
               optim=AdamOptimizerFactory(lr=3e-4))
    train_col = Collector(algo, train_envs, VectorReplayBuffer(800, len(train_envs)))
    test_col = Collector(algo, test_envs)
    stats = algo.run_training(OnPolicyTrainerParams(
        training_collector=train_col, test_collector=test_col, max_epochs=2, epoch_num_steps=800,
        collection_step_num_env_steps=400, update_step_num_repetitions=2, batch_size=200,
        test_step_num_episodes=5, verbose=False, show_progress=False))
    final = test_col.collect(n_episode=5, reset_before_collect=True)  # one episode, every follower
    params = sum(p.double().sum().item() for p in algo.parameters())
    print(f"tianshou_ma seed={seed} train_steps={stats.train_step} "
          f"train_episodes={stats.train_episode} test_return_mean={final.returns.mean():.4f} "
          f"finite={bool(np.isfinite(final.returns).all())} param_sum={params:.10f}")
