"""Backend-agnostic task logic: grid, constraints, observations, goal assignment, rewards."""

from oet_gym.task.core import OETTask, TaskStep
from oet_gym.task.snapshot import ACTIVE, ARRIVED, COLLIDED, ESCAPED, STATUS_NAMES, TaskSnapshot

__all__ = [
    "ACTIVE",
    "ARRIVED",
    "COLLIDED",
    "ESCAPED",
    "STATUS_NAMES",
    "OETTask",
    "TaskSnapshot",
    "TaskStep",
]
