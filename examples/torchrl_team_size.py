"""Act with a policy shared by 5 followers on a team of 10 (``ood-large``) through TorchRL.

Each follower's observation is local (its own error signals and its neighbours'
estimates, see docs/envs.md), so its size does not depend on the team: a policy whose
parameters are shared by all followers applies to any number of them. Two ways:

- a plain module over the last dimension (``nn.Sequential`` of ``nn.Linear``): it maps
  ``[..., N, obs_dim]`` to ``[..., N, dim]`` for any N, nothing to change;
- TorchRL's ``MultiAgentMLP(share_params=True, centralised=False)``: its parameters do not
  depend on ``n_agents``, but it checks the agent dimension, so build a second one with
  ``n_agents=10`` and load the first one's ``state_dict`` (:func:`for_team`).

A centralised critic (``centralised=True``) or ``share_params=False`` has parameters per
agent or per team size and does not carry over; BenchMARL builds its policy from the
specs of one evaluation env, so it cannot evaluate one experiment on another team size
(the trained ``MultiAgentMLP`` can be moved as here).

    python examples/torchrl_team_size.py
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MultiAgentMLP

from lfdo_env import make_torchrl_env

OBS, ACT = ("followers", "observation"), ("followers", "action")


def shared_mlp(obs_dim: int, dim: int, n_agents: int) -> MultiAgentMLP:
    return MultiAgentMLP(obs_dim, dim, n_agents=n_agents, centralised=False, share_params=True,
                         depth=2, num_cells=64, activation_class=nn.Tanh)


def for_team(net: MultiAgentMLP, n_agents: int) -> MultiAgentMLP:
    """The same shared-parameter policy for a team of ``n_agents`` (parameters copied)."""
    new = MultiAgentMLP(net.n_agent_inputs, net.n_agent_outputs, n_agents=n_agents,
                        centralised=False, share_params=True, depth=net.depth,
                        num_cells=net.num_cells, activation_class=net.activation_class)
    new.load_state_dict(net.state_dict())
    return new


def policy(net: nn.Module) -> TensorDictModule:
    """The network's output as the followers' actions (the env clips them to its box)."""
    return TensorDictModule(net, in_keys=[OBS], out_keys=[ACT])


def main() -> dict:
    torch.manual_seed(0)
    small = make_torchrl_env("paper", num_envs=4, family="train", duration=2.0, seed=0)
    large = make_torchrl_env("paper", num_envs=4, family="ood-large", duration=2.0, seed=0)
    od, dim = small.observation_spec[OBS].shape[-1], small.dim
    assert large.observation_spec[OBS].shape[-1] == od  # local observations: same size
    net5 = shared_mlp(od, dim, small.n_agents)  # (train it on `small` as usual)
    net10 = for_team(net5, large.n_agents)
    plain = nn.Sequential(nn.Linear(od, 64), nn.Tanh(), nn.Linear(64, dim))
    out = {}
    for name, env, net in (("mlp5", small, net5), ("mlp10", large, net10),
                           ("plain5", small, plain), ("plain10", large, plain)):
        with torch.no_grad():
            td = env.rollout(40, policy(net), break_when_any_done=False)
        out[name] = float(td["next", "followers", "reward"].mean())
        print(f"{name}: {env.n_agents} followers, actions {tuple(td[ACT].shape)}, "
              f"mean reward {out[name]:.4f}")
    return out


if __name__ == "__main__":
    main()
