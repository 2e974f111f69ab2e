"""oet-gym: optoelectronic-tweezers micromanipulation environments.

>>> import gymnasium, oet_gym
>>> env = gymnasium.make("OET-v0", backend="kinematic")
>>> par = oet_gym.parallel_env(bead_counts=(2, 2, 2))
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from oet_gym.actions import Action
from oet_gym.config import (
    BeadType,
    DisturbanceConfig,
    OETConfig,
    PhysicsConfig,
    RewardConfig,
    make_config,
)
from oet_gym.envs import OETEnv, OETParallelEnv, OETSingleEnv, env, parallel_env
from oet_gym.marl import marl_env
from oet_gym.registration import ENV_IDS, register_envs
from oet_gym.task.snapshot import TaskSnapshot

if TYPE_CHECKING:
    from oet_gym.calibration import SafeDistanceCalibration

__version__ = "0.1.0"

register_envs()


def calibrate_safe_distances(
    config: OETConfig | None = None, **kwargs: Any
) -> SafeDistanceCalibration:
    """Run the paper's Fig. 2 experiment in simulation (see :mod:`oet_gym.calibration`)."""
    from oet_gym.calibration import calibrate_safe_distances as _calibrate

    return _calibrate(config, **kwargs)


def rig_env(*args: Any, **kwargs: Any) -> Any:
    """The PettingZoo env on a real or simulated rig (:func:`oet_gym.rig.env.rig_env`).

    Imports :mod:`oet_gym.rig` (OpenCV) on first use.

    Raises:
        ImportError: without OpenCV, naming ``pip install 'oet-gym[rig]'``.
    """
    try:
        from oet_gym.rig.env import rig_env as _rig_env
    except ImportError as err:
        raise ImportError(
            f"oet_gym.rig_env needs the [rig] extra: pip install 'oet-gym[rig]' ({err})"
        ) from err
    return _rig_env(*args, **kwargs)


__all__ = [
    "ENV_IDS",
    "Action",
    "BeadType",
    "DisturbanceConfig",
    "OETConfig",
    "OETEnv",
    "OETParallelEnv",
    "OETSingleEnv",
    "PhysicsConfig",
    "RewardConfig",
    "TaskSnapshot",
    "calibrate_safe_distances",
    "env",
    "make_config",
    "marl_env",
    "parallel_env",
    "rig_env",
]
