"""Faults of the rig: their names, the record of one, and a camera that injects them.

The :class:`~oet_gym.rig.backend.RigBackend` never lets a fault crash its loop: it holds
the affected traps still, records a :class:`Fault` (reported in ``infos[agent]["rig"]``)
and either recovers by itself or ends the affected agents with an ``"escape"`` event.

=====================  ==================================================================
``dropped_frame``      the camera gave no frame: all traps hold; recovers with the next
                       frame, or ``camera_dead`` after ``max_dropped_frames`` in a row
``late_frame``         a frame came more than ``late_factor`` periods after the last: all
                       traps hold for that frame
``missed_detection``   a bead was not found in a frame: its trap holds; recovers when it
                       is found again, else ``lost_bead`` after ``max_missed_frames``
``spurious_detection`` a detection that matches no bead: ignored for tracking, reported as
                       an impurity disc
``lost_bead``          a bead left its trap (too far from it, or unseen too long): the agent
                       ends with ``"escape"``, its trap is switched off
``camera_dead``        the camera stopped answering: traps hold, every active agent ends
                       with ``"escape"``
=====================  ==================================================================
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from oet_gym.rig.devices import Camera, CameraError, Frame, _Closing

__all__ = ["FAULT_KINDS", "Fault", "FaultyCamera"]

FAULT_KINDS = (
    "dropped_frame",
    "late_frame",
    "missed_detection",
    "spurious_detection",
    "lost_bead",
    "camera_dead",
)


@dataclass(frozen=True)
class Fault:
    """One fault of a control period.

    Attributes:
        kind: One of :data:`FAULT_KINDS`.
        frame: Frame counter of the rig when it happened.
        bead: The bead concerned, or None for the whole rig.
        detail: Human-readable detail.
    """

    kind: str
    frame: int
    bead: int | None = None
    detail: str = ""


class FaultyCamera(_Closing):
    """Wraps a camera and injects camera faults at given grab counts.

    Args:
        camera: The camera to wrap.
        drop: Grab counts (0-based, counted over this wrapper's grabs) that raise
            :class:`~oet_gym.rig.devices.CameraError` (the frame is lost).
        late: Grab counts whose frame is replaced by the next one (it arrives a frame
            period late).
        dead_from: From this grab count on, every grab raises ``CameraError``.
    """

    def __init__(
        self,
        camera: Camera,
        *,
        drop: Iterable[int] = (),
        late: Iterable[int] = (),
        dead_from: int | None = None,
    ) -> None:
        self.camera = camera
        self.drop = set(drop)
        self.late = set(late)
        self.dead_from = dead_from
        self.grabs = 0

    def __getattr__(self, name: str) -> object:
        return getattr(self.camera, name)

    def grab(self) -> Frame:
        """The wrapped camera's frame, or a fault."""
        k = self.grabs
        self.grabs += 1
        if self.dead_from is not None and k >= self.dead_from:
            raise CameraError(f"FaultyCamera: camera dead since grab {self.dead_from}")
        frame = self.camera.grab()
        if k in self.drop:
            raise CameraError(f"FaultyCamera: frame {k} dropped")
        if k in self.late:
            frame = self.camera.grab()
        return frame

    def close(self) -> None:
        """Close the wrapped camera."""
        self.camera.close()
