"""Tianshou's PettingZoo wrapper on the OET env: a few DQN iterations, one shared network.

Tianshou wraps the turn-based (AEC) API and reads the action mask from
``observation["action_mask"]`` next to ``observation["observation"]`` — the shape
``oet_gym.marl_env("tianshou")`` gives; ``pettingzoo.utils.parallel_to_aec`` turns the
parallel env into the AEC env. Beads that finish early leave the turn order. Every bead is
served by the same ``DQNPolicy`` object (parameter sharing) through
``MultiAgentPolicyManager``.

    pip install "oet-gym[tianshou]"
    python examples/marl/tianshou_pettingzoo.py [--iterations 3]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

ENV_CONFIG = {
    "bead_counts": (2, 0, 2),
    "grid_shape": (16, 16),
    "max_steps": 40,
    "backend": "kinematic",
}


def make_env():
    from pettingzoo.utils.conversions import parallel_to_aec
    from tianshou.env import PettingZooEnv

    from oet_gym.marl import marl_env

    return PettingZooEnv(parallel_to_aec(marl_env("tianshou", **ENV_CONFIG)))


def main(iterations: int = 3, seed: int = 0) -> list[float]:
    from tianshou.data import Collector, VectorReplayBuffer
    from tianshou.env import DummyVectorEnv
    from tianshou.policy import DQNPolicy, MultiAgentPolicyManager
    from tianshou.utils.net.common import Net

    torch.manual_seed(seed)
    env = make_env()
    obs_dim = int(np.prod(env.observation_space["observation"].shape))
    net = Net(obs_dim, env.action_space.n, hidden_sizes=[64, 64])
    optim = torch.optim.Adam(net.parameters(), lr=1e-3)
    shared = DQNPolicy(net, optim, discount_factor=0.98, target_update_freq=100)
    shared.set_eps(0.2)
    manager = MultiAgentPolicyManager([shared] * len(env.agents), env)
    train_envs = DummyVectorEnv([make_env, make_env])
    train_envs.seed(seed)
    buffer = VectorReplayBuffer(5000, len(train_envs))
    collector = Collector(manager, train_envs, buffer, exploration_noise=True)
    returns = []
    for it in range(iterations):
        stats = collector.collect(n_step=200)
        losses = manager.update(64, buffer)
        mean = float(np.mean(stats["rews"])) if len(stats["rews"]) else float("nan")
        returns.append(mean)
        loss = np.mean([v for k, v in losses.items() if k.endswith("loss")])
        print(f"iteration {it}: {stats['n/ep']} episodes, mean return {mean:+.2f}, loss {loss:.4f}")
    train_envs.close()
    return returns


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(args.iterations, args.seed)
