"""oet_agents: policies behind one API, and their evaluation.

>>> from oet_agents import make_policy
>>> policy = make_policy("greedy")
"""

from oet_agents.baselines import GreedyPolicy, RandomPolicy
from oet_agents.evaluation import EvaluationResult, evaluate
from oet_agents.metrics import EpisodeMetrics, run_episode
from oet_agents.policy import BasePolicy, Policy, make_policy, register_policy
from oet_agents.shield import ShieldedPolicy

__all__ = [
    "BasePolicy",
    "EpisodeMetrics",
    "EvaluationResult",
    "GreedyPolicy",
    "Policy",
    "RandomPolicy",
    "ShieldedPolicy",
    "evaluate",
    "make_policy",
    "register_policy",
    "run_episode",
]
