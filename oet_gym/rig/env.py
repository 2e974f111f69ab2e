"""The rig envs: the simulated env's classes over a :class:`~oet_gym.rig.backend.RigBackend`.

:func:`rig_env` returns an :class:`RigParallelEnv`, the PettingZoo env of the simulator
(:class:`~oet_gym.envs.parallel.OETParallelEnv`) with its task driving the rig instead of
the physics: same spaces, same observations, same snapshot, the same infos plus
``infos[agent]["rig"]`` (faults of the step). ``gymnasium.make("OETRig-v0", ...)`` is the
centralised Gymnasium env (:class:`~oet_gym.envs.gym_envs.OETEnv`) on the rig, registered
as nondeterministic; without devices it runs on a :class:`~oet_gym.rig.simulated.SimulatedRig`.
"""

from __future__ import annotations

import os
from typing import Any

from oet_gym.config import OETConfig, make_config
from oet_gym.envs.gym_envs import OETEnv
from oet_gym.envs.parallel import OETParallelEnv
from oet_gym.rig.backend import RigBackend, RigConfig
from oet_gym.rig.devices import Camera, Projector, Stage
from oet_gym.rig.optics import RigCalibration
from oet_gym.rig.simulated import SimulatedRig
from oet_gym.task.core import OETTask

__all__ = ["OETRigEnv", "RigParallelEnv", "make_rig_backend", "rig_env"]


def make_rig_backend(
    config: OETConfig,
    camera: Camera,
    projector: Projector,
    *,
    stage: Stage | None = None,
    calibration: RigCalibration | str | os.PathLike[str] | None = None,
    rig: RigConfig | dict[str, Any] | None = None,
) -> RigBackend:
    """The :class:`RigBackend` for devices, with the calibration loaded or fitted.

    ``calibration`` may be a :class:`RigCalibration`, the path of a saved one, or None
    for a simulated camera (its rig is calibrated through its optics).

    Raises:
        ValueError: without a calibration for real devices, or on bad rig settings.
    """
    if isinstance(rig, dict):
        rig = RigConfig(**rig)
    # a simulated rig's camera (also behind a FaultyCamera) lays out its chip at reset
    scene = getattr(camera, "rig", None)
    if not isinstance(scene, SimulatedRig):
        scene = None
    if calibration is None:
        if scene is None:
            raise ValueError(
                "rig_env needs calibration= (a RigCalibration or the path of one saved by "
                "RigCalibration.save; fit it with oet_gym.rig.calibrate_rig)"
            )
        calibration = scene.calibrate()
    elif not isinstance(calibration, RigCalibration):
        calibration = RigCalibration.load(calibration)
    return RigBackend(config, camera, projector, calibration, stage=stage, rig=rig, scene=scene)


class RigParallelEnv(OETParallelEnv):
    """:class:`~oet_gym.envs.parallel.OETParallelEnv` on the rig (see :func:`rig_env`).

    Everything of the parent holds, with two additions: ``infos[agent]["rig"]`` is a dict
    ``{"faults": tuple of fault kinds of the step that concern the agent or the whole rig,
    "held_frames": frames its trap was held still, "camera_ok": bool}``
    (:mod:`oet_gym.rig.faults`), and :attr:`rig_report` is the full
    :class:`~oet_gym.rig.backend.RigReport`.

    ## Version History
    * v0: initial release.
    """

    metadata = {**OETParallelEnv.metadata, "name": "oet_rig_v0"}  # noqa: RUF012

    def __init__(
        self,
        backend: RigBackend,
        config: OETConfig | dict[str, Any] | None = None,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        """Build the env over ``backend`` (its config must be the env's)."""
        super().__init__(config, render_mode, **overrides)
        _use_backend(self, backend)

    @property
    def rig_report(self):
        """The :class:`~oet_gym.rig.backend.RigReport` of the last reset or step."""
        return self.backend.report

    def _pack(self, result, agents):  # type: ignore[no-untyped-def]
        obs, infos = super()._pack(result, agents)
        report = self.backend.report
        index = self._index
        for a in agents:
            i = index[a]
            infos[a]["rig"] = {
                "faults": report.for_bead(i),
                "held_frames": int(report.held_frames[i]) if len(report.held_frames) else 0,
                "camera_ok": report.camera_ok,
            }
        return obs, infos


def _use_backend(env: Any, backend: RigBackend) -> None:
    """Put the env's task on ``backend`` (the backend it was built with is dropped)."""
    if backend.config != env.config:
        raise ValueError("the rig backend was built for another config than the env's")
    env.backend.close()
    env.task = OETTask(env.config, backend)
    env.backend = backend


def rig_env(
    camera: Camera,
    projector: Projector,
    stage: Stage | None = None,
    calibration: RigCalibration | str | os.PathLike[str] | None = None,
    *,
    rig: RigConfig | dict[str, Any] | None = None,
    config: OETConfig | dict[str, Any] | None = None,
    render_mode: str | None = None,
    **overrides: Any,
) -> RigParallelEnv:
    """The PettingZoo env on a rig.

    Same spaces, observations, infos (plus ``"rig"``) and snapshot as
    :func:`oet_gym.parallel_env` with the same config.

    Args:
        camera: A :class:`~oet_gym.rig.devices.Camera` (``OpenCVCamera``,
            ``ReplayCamera``, a simulated rig's camera).
        projector: A :class:`~oet_gym.rig.devices.Projector`.
        stage: Optional :class:`~oet_gym.rig.devices.Stage`.
        calibration: A :class:`~oet_gym.rig.optics.RigCalibration` or the path of a saved
            one; may be None for a simulated rig (fitted through its optics).
        rig: Loop settings (:class:`~oet_gym.rig.backend.RigConfig` or its fields).
        config: Task config (as for ``parallel_env``); ``overrides`` are its fields.
        render_mode: As for ``parallel_env``.
        **overrides: Config fields (``bead_counts=…``, ``grid_shape=…``).

    Raises:
        ValueError: on a bad config, missing calibration or mismatched devices.
    """
    cfg = make_config(config, **overrides)
    backend = make_rig_backend(
        cfg, camera, projector, stage=stage, calibration=calibration, rig=rig
    )
    return RigParallelEnv(backend, cfg, render_mode=render_mode)


class OETRigEnv(OETEnv):
    """``OETRig-v0``: :class:`~oet_gym.envs.gym_envs.OETEnv` (all beads, centralised) on a rig.

    ``gymnasium.make("OETRig-v0", camera=..., projector=..., calibration=..., **config)``;
    without ``camera`` and ``projector`` a :class:`~oet_gym.rig.simulated.SimulatedRig`
    of the config is used (seeded by ``rig_seed``). ``info["rig"]`` holds the
    :class:`~oet_gym.rig.backend.RigReport` of the step. Registered as nondeterministic.

    ## Version History
    * v0: initial release.
    """

    def __init__(
        self,
        config: OETConfig | dict[str, Any] | None = None,
        render_mode: str | None = None,
        *,
        camera: Camera | None = None,
        projector: Projector | None = None,
        stage: Stage | None = None,
        calibration: RigCalibration | str | os.PathLike[str] | None = None,
        rig: RigConfig | dict[str, Any] | None = None,
        rig_seed: int | None = None,
        **overrides: Any,
    ) -> None:
        """Build the env (see the class docstring)."""
        super().__init__(config, render_mode, **overrides)
        if camera is None and projector is None:
            sim = SimulatedRig(self.config, seed=rig_seed)
            camera, projector, stage = sim.camera, sim.projector, sim.stage
        if camera is None or projector is None:
            raise ValueError("OETRig-v0 needs both camera= and projector= (or neither)")
        _use_backend(
            self,
            make_rig_backend(
                self.config, camera, projector, stage=stage, calibration=calibration, rig=rig
            ),
        )

    def _info(self, r):  # type: ignore[no-untyped-def]
        info = super()._info(r)
        info["rig"] = self.backend.report
        return info
