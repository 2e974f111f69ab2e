"""Physics of the simulated OET chip: the force model and the world that integrates it.

``oet_gym.sim`` imports neither gymnasium nor pettingzoo; the backend
(:class:`oet_gym.backends.sim.SimBackend`) and the calibration
(:mod:`oet_gym.calibration`) are built on it.
"""

from oet_gym.sim.forces import (
    TypeConstants,
    effective_escape_speed,
    escape_offset_um,
    steady_lag_um,
    type_constants,
)
from oet_gym.sim.world import EscapeRecord, RunResult, Trajectory, World

__all__ = [
    "EscapeRecord",
    "RunResult",
    "Trajectory",
    "TypeConstants",
    "World",
    "effective_escape_speed",
    "escape_offset_um",
    "steady_lag_um",
    "type_constants",
]
