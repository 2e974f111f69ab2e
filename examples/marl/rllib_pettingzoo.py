"""RLlib's ``ParallelPettingZooEnv`` on the OET env: a few PPO iterations, one shared policy.

``oet_gym.marl_env("rllib")`` gives observations ``{"observations": vector,
"action_mask": 0/1}`` (what RLlib's ``ActionMaskingTorchRLModule`` reads) and a fixed agent
set: a bead that finishes early stays in the dicts with a STOP-only mask until the episode
ends, so that ``ParallelPettingZooEnv``'s ``"__all__"`` flags (``all()`` over the agents of
the step) mark the episode's end correctly.

    pip install "oet-gym[rllib]"
    python examples/marl/rllib_pettingzoo.py [--iterations 2]
"""

from __future__ import annotations

import argparse

ENV_CONFIG = {
    "bead_counts": (2, 0, 2),
    "grid_shape": (16, 16),
    "max_steps": 40,
    "backend": "kinematic",
}


def env_creator(config: dict | None = None):
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from oet_gym.marl import marl_env

    return ParallelPettingZooEnv(marl_env("rllib", **ENV_CONFIG))


def build_config(seed: int = 0):
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.rllib.examples.rl_modules.classes.action_masking_rlm import (
        ActionMaskingTorchRLModule,
    )
    from ray.tune.registry import register_env

    register_env("oet_rllib", env_creator)
    return (
        PPOConfig()
        .environment("oet_rllib")
        .framework("torch")
        .env_runners(num_env_runners=0, rollout_fragment_length=80)
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, *a, **k: "shared")
        .rl_module(
            rl_module_spec=RLModuleSpec(
                module_class=ActionMaskingTorchRLModule,
                model_config={"fcnet_hiddens": [64, 64]},
            )
        )
        .training(train_batch_size_per_learner=320, minibatch_size=80, num_epochs=1)
        .debugging(seed=seed)
    )


def main(iterations: int = 2, seed: int = 0) -> list[float]:
    import ray

    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        algo = build_config(seed).build_algo()
        out = []
        for it in range(iterations):
            result = algo.train()
            env_stats = result.get("env_runners", {})
            ret = float(env_stats.get("episode_return_mean", float("nan")))
            out.append(ret)
            print(
                f"iteration {it}: {env_stats.get('num_env_steps_sampled_lifetime', '?')} env "
                f"steps, episode return mean {ret:+.2f}"
            )
        algo.stop()
        return out
    finally:
        ray.shutdown()


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(args.iterations, args.seed)
