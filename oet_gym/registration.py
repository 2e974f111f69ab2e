"""Gymnasium registration of the OET env ids (string entry points, imported lazily)."""

from __future__ import annotations

import gymnasium

ENV_IDS = ("OET-v0", "OETSingle-v0")
#: The rig's id (kept out of ``ENV_IDS``, the simulator ids that tests run everywhere).
RIG_ENV_ID = "OETRig-v0"


def register_envs() -> None:
    """Register ``OET-v0``, ``OETSingle-v0`` and ``OETRig-v0`` (idempotent).

    ``OETRig-v0`` (the rig, :class:`oet_gym.rig.env.OETRigEnv`; needs the ``[rig]`` extra
    when made) is nondeterministic: camera noise and real time, not the seed, decide.
    """
    registry = gymnasium.envs.registration.registry
    if "OET-v0" not in registry:
        gymnasium.register(
            id="OET-v0",
            entry_point="oet_gym.envs.gym_envs:OETEnv",
            vector_entry_point="oet_gym.envs.vector:OETVectorEnv",
            disable_env_checker=False,
        )
    if "OETSingle-v0" not in registry:
        gymnasium.register(
            id="OETSingle-v0",
            entry_point="oet_gym.envs.gym_envs:OETSingleEnv",
            vector_entry_point="oet_gym.envs.vector:OETSingleVectorEnv",
        )
    if "OETRig-v0" not in registry:
        gymnasium.register(
            id="OETRig-v0", entry_point="oet_gym.rig.env:OETRigEnv", nondeterministic=True
        )
