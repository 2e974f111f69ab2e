"""Worlds behind one protocol: physics simulator, kinematic model, rig."""

from __future__ import annotations

from oet_gym.backends.base import Backend, BackendState, PhysicalEvent
from oet_gym.backends.kinematic import KinematicBackend
from oet_gym.config import OETConfig

__all__ = ["Backend", "BackendState", "KinematicBackend", "PhysicalEvent", "make_backend"]


def make_backend(config: OETConfig) -> Backend:
    """The backend named by ``config.backend`` (the physics backend is imported lazily)."""
    if config.backend == "kinematic":
        return KinematicBackend(config)
    if config.backend == "physics":
        from oet_gym.backends.sim import SimBackend

        return SimBackend(config)
    raise ValueError(f"backend={config.backend!r} is unknown: allowed 'physics' or 'kinematic'")
