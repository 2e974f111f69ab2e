"""Thin API adapters over the task: PettingZoo (parallel, AEC) and Gymnasium."""

from oet_gym.envs.aec import env
from oet_gym.envs.gym_envs import OETEnv, OETSingleEnv
from oet_gym.envs.parallel import OETParallelEnv, parallel_env

__all__ = ["OETEnv", "OETParallelEnv", "OETSingleEnv", "env", "parallel_env"]
