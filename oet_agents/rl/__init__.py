"""Reinforcement-learning baselines (Stable-Baselines3) behind the Policy API.

Needs the ``rl`` extra (``pip install "oet-gym[rl]"``: stable-baselines3, sb3-contrib,
supersuit). ``oet train-rl`` trains (:func:`~oet_agents.rl.train.train_rl`);
``make_policy("ppo" | "maskable-ppo" | "dqn", path="runs/rl/policy.pt")`` loads the
result as a :class:`~oet_agents.rl.policy.SB3Policy`. See ``docs/rl.md``.
"""

from oet_agents.rl.config import CurriculumStage, RLTrainConfig
from oet_agents.rl.policy import SB3Policy, is_sb3_policy_file, make_sb3_policy

__all__ = ["CurriculumStage", "RLTrainConfig", "SB3Policy", "is_sb3_policy_file", "make_sb3_policy"]
