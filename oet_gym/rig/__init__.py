"""The real rig: camera, projector and stage behind the env interface.

Needs OpenCV: ``pip install 'oet-gym[rig]'``.

>>> import oet_gym
>>> from oet_gym.rig import SimulatedRig
>>> sim = SimulatedRig(bead_counts=(2, 2, 2), grid_shape=(16, 16), seed=0)
>>> env = oet_gym.rig_env(**sim.devices(), bead_counts=(2, 2, 2), grid_shape=(16, 16))

Modules: :mod:`~oet_gym.rig.devices` (protocols and drivers), :mod:`~oet_gym.rig.optics`
(calibration), :mod:`~oet_gym.rig.vision` (detection, tracking), :mod:`~oet_gym.rig.projection`
(ring images), :mod:`~oet_gym.rig.psmc` (trap control), :mod:`~oet_gym.rig.backend`
(``RigBackend``), :mod:`~oet_gym.rig.faults`, :mod:`~oet_gym.rig.simulated` (the simulated
rig), :mod:`~oet_gym.rig.env` (``rig_env``, ``OETRig-v0``). See ``docs/rig.md``.
"""

from __future__ import annotations

try:
    import cv2  # noqa: F401
except ImportError as _err:  # pragma: no cover - depends on the install
    raise ImportError(
        "oet_gym.rig needs OpenCV: pip install 'oet-gym[rig]' (opencv-python-headless)"
    ) from _err

from oet_gym.rig.backend import RigBackend, RigConfig, RigReport
from oet_gym.rig.devices import (
    Camera,
    CameraError,
    Frame,
    NullStage,
    OpenCVCamera,
    Projector,
    PygameProjector,
    ReplayCamera,
    Stage,
    save_frames,
)
from oet_gym.rig.env import OETRigEnv, RigParallelEnv, rig_env
from oet_gym.rig.faults import FAULT_KINDS, Fault, FaultyCamera
from oet_gym.rig.optics import CalibrationError, RigCalibration, SlideTarget, calibrate_rig
from oet_gym.rig.projection import RingRenderer, detect_rings
from oet_gym.rig.psmc import PSMC, PSMCGains
from oet_gym.rig.simulated import OpticsModel, SimulatedRig
from oet_gym.rig.vision import BeadTracker, VisionConfig, detect_beads, detect_impurities

__all__ = [
    "FAULT_KINDS",
    "PSMC",
    "BeadTracker",
    "CalibrationError",
    "Camera",
    "CameraError",
    "Fault",
    "FaultyCamera",
    "Frame",
    "NullStage",
    "OETRigEnv",
    "OpenCVCamera",
    "OpticsModel",
    "PSMCGains",
    "Projector",
    "PygameProjector",
    "ReplayCamera",
    "RigBackend",
    "RigCalibration",
    "RigConfig",
    "RigParallelEnv",
    "RigReport",
    "RingRenderer",
    "SimulatedRig",
    "SlideTarget",
    "Stage",
    "VisionConfig",
    "calibrate_rig",
    "detect_beads",
    "detect_impurities",
    "detect_rings",
    "rig_env",
    "save_frames",
]
