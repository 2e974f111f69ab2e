"""Gymnasium registration of the OET env ids (string entry points, imported lazily)."""

from __future__ import annotations

import gymnasium

ENV_IDS = ("OET-v0", "OETSingle-v0")


def register_envs() -> None:
    """Register ``OET-v0`` and ``OETSingle-v0`` (idempotent)."""
    registry = gymnasium.envs.registration.registry
    if "OET-v0" not in registry:
        gymnasium.register(
            id="OET-v0", entry_point="oet_gym.envs.gym_envs:OETEnv", disable_env_checker=False
        )
    if "OETSingle-v0" not in registry:
        gymnasium.register(id="OETSingle-v0", entry_point="oet_gym.envs.gym_envs:OETSingleEnv")
