"""TorchRL's PettingZoo wrapper on the OET parallel env: a few REINFORCE iterations.

TorchRL groups the agents by their id prefix (``ps10_0``, ``ps10_1`` -> group ``ps10``), so
each bead type gets its own policy network here. ``use_mask=True`` because beads finish
early (arrival, escape, collision); ``done_on_any=False`` so an episode runs until every
bead is done; the action mask comes from the observation (``oet_gym.marl_env("torchrl")``)
and TorchRL puts it in ``(group, "action_mask")``.

    pip install "oet-gym[torchrl]"
    python examples/marl/torchrl_pettingzoo.py [--iterations 3]
"""

from __future__ import annotations

import argparse

import torch
from torch import nn

from oet_gym.marl import marl_env


def make_env(seed: int = 0):
    from torchrl.envs import PettingZooWrapper

    par = marl_env(
        "torchrl", bead_counts=(2, 0, 2), grid_shape=(16, 16), max_steps=40, backend="kinematic"
    )
    env = PettingZooWrapper(par, use_mask=True, done_on_any=False, categorical_actions=True)
    env.set_seed(seed)
    return env


def main(iterations: int = 3, seed: int = 0) -> list[float]:
    torch.manual_seed(seed)
    env = make_env(seed)
    groups = list(env.group_map)
    obs_dim = env.observation_spec[groups[0], "observation", "observation"].shape[-1]
    nets = nn.ModuleDict(
        {g: nn.Sequential(nn.Linear(obs_dim, 64), nn.Tanh(), nn.Linear(64, 9)) for g in groups}
    )
    optim = torch.optim.Adam(nets.parameters(), lr=1e-3)

    def logits_of(td, group):
        logits = nets[group](td[group, "observation", "observation"])
        return logits.masked_fill(~td[group, "action_mask"], -1e9)

    @torch.no_grad()
    def policy(td):
        for g in groups:
            td[g, "action"] = torch.distributions.Categorical(logits=logits_of(td, g)).sample()
        return td

    returns = []
    for it in range(iterations):
        rollout = env.rollout(200, policy=policy, auto_reset=True)
        loss = torch.zeros(())
        total = 0.0
        for g in groups:
            reward = rollout["next", g, "reward"].squeeze(-1)  # (T, n_agents)
            alive = rollout[g, "mask"].float()  # agents still in the episode
            ret = torch.zeros_like(reward)
            acc = torch.zeros(reward.shape[1])
            for t in reversed(range(reward.shape[0])):
                acc = reward[t] + 0.98 * acc
                ret[t] = acc
            adv = (ret - ret.mean()) * alive
            logp = torch.distributions.Categorical(logits=logits_of(rollout, g)).log_prob(
                rollout[g, "action"]
            )
            loss = loss - (logp * adv).sum() / alive.sum().clamp(min=1)
            total += float((reward * alive).sum())
        optim.zero_grad()
        loss.backward()
        optim.step()
        returns.append(total)
        print(f"iteration {it}: {rollout.shape[0]} steps, summed reward {total:+.2f}")
    env.close()
    return returns


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(args.iterations, args.seed)
