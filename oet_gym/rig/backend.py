"""``RigBackend``: the rig behind the :class:`~oet_gym.backends.base.Backend` protocol.

One control period (``config.control_period_s``) is ``round(period · fps)`` camera frames.
Every frame:

1. grab a frame (a :class:`~oet_gym.rig.devices.CameraError` is a dropped frame);
2. detect the beads (:func:`~oet_gym.rig.vision.detect_beads`) and track their identities
   (:class:`~oet_gym.rig.vision.BeadTracker`), the traps' motion as the prediction;
3. check faults (:mod:`oet_gym.rig.faults`): missed, spurious, lost beads, late frames;
4. PSMC (:class:`~oet_gym.rig.psmc.PSMC`) moves every healthy trap towards the reference,
   which ramps from the last target to the new one over ``ramp_fraction`` of the period and
   then holds, with each trap's speed bounded by ``speed_fraction`` × the escape speed of its
   bead (:meth:`~oet_gym.config.PhysicsConfig.escape_speed`);
5. draw the rings (:class:`~oet_gym.rig.projection.RingRenderer`) and show them.

Faults hold traps still and are recorded in :attr:`RigBackend.report`; beads that are lost
(and, when the camera dies, every active bead) are reported as ``"escape"`` events so the
task ends those agents cleanly. :meth:`RigBackend.close` always blanks the projector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
from scipy.optimize import linear_sum_assignment

from oet_gym.backends.base import BackendState, PhysicalEvent
from oet_gym.config import OETConfig
from oet_gym.rig.devices import Camera, CameraError, Frame, Projector, Stage, check_frame
from oet_gym.rig.faults import Fault
from oet_gym.rig.optics import RigCalibration
from oet_gym.rig.projection import RingRenderer
from oet_gym.rig.psmc import PSMC, PSMCGains
from oet_gym.rig.vision import (
    BeadTracker,
    Detections,
    VisionConfig,
    detect_beads,
    detect_impurities,
)

__all__ = ["RigBackend", "RigConfig", "RigReport", "Scene"]


@dataclass(frozen=True)
class RigConfig:
    """Settings of the rig's control loop.

    Attributes:
        fps: Camera frame rate (the control rate).
        speed_fraction: Trap speed bound as a fraction of the bead's escape speed.
        psmc: PSMC gains.
        feedback: What PSMC measures: ``"trap"`` (the commanded ring position) or
            ``"bead"`` (the tracked bead, the trap's position when it is not seen).
        ramp_fraction: Fraction of the control period over which the reference moves.
        vision: Detection and tracking parameters.
        max_missed_frames: A bead unseen for this many frames in a row is lost.
        lost_offset_factor: A bead farther than this × its ring's mid-radius from its trap
            for two frames in a row is lost.
        max_dropped_frames: This many dropped frames in a row: the camera is dead.
        late_factor: A frame later than this × the frame period after the last is late.
        gather_tolerance_um: At reset, traps are driven to the requested starts until
            within this distance.
        gather_timeout_s: Longest time of that drive.
    """

    fps: float = 30.0
    speed_fraction: float = 0.7
    psmc: PSMCGains = field(default_factory=PSMCGains)
    feedback: Literal["trap", "bead"] = "trap"
    ramp_fraction: float = 0.8
    vision: VisionConfig = field(default_factory=VisionConfig)
    max_missed_frames: int = 6
    lost_offset_factor: float = 1.0
    max_dropped_frames: int = 10
    late_factor: float = 1.6
    gather_tolerance_um: float = 0.5
    gather_timeout_s: float = 30.0

    def __post_init__(self) -> None:
        def check(name: str, lo: float, hi: float) -> None:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"RigConfig.{name} must lie in [{lo}, {hi}], got {v!r}")

        check("fps", 1.0, 1000.0)
        check("speed_fraction", 0.01, 1.0)
        check("ramp_fraction", 0.05, 1.0)
        check("max_missed_frames", 1, 10_000)
        check("lost_offset_factor", 0.1, 10.0)
        check("max_dropped_frames", 1, 10_000)
        check("late_factor", 1.0, 100.0)
        check("gather_tolerance_um", 0.01, 100.0)
        check("gather_timeout_s", 0.0, 3600.0)
        if self.feedback not in ("trap", "bead"):
            raise ValueError(f"RigConfig.feedback must be 'trap' or 'bead', got {self.feedback!r}")
        if not isinstance(self.psmc, PSMCGains) or not isinstance(self.vision, VisionConfig):
            raise ValueError("RigConfig.psmc must be PSMCGains and vision VisionConfig")


@dataclass
class RigReport:
    """What the rig saw during the last reset or step.

    Attributes:
        frames: Camera frames processed (dropped ones included).
        faults: Faults in the order they happened.
        held_frames: ``(N,)`` frames during which each trap was held still.
        camera_ok: False once the camera is dead.
    """

    frames: int = 0
    faults: list[Fault] = field(default_factory=list)
    held_frames: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    camera_ok: bool = True

    def for_bead(self, bead: int) -> tuple[str, ...]:
        """Kinds of the faults that concern ``bead`` or the whole rig, in order, unique."""
        seen: dict[str, None] = {}
        for f in self.faults:
            if f.bead is None or f.bead == bead:
                seen[f.kind] = None
        return tuple(seen)


class Scene(Protocol):
    """Something that can lay out the chip before an episode (the simulated rig)."""

    def prepare(
        self, bead_positions: np.ndarray, bead_types: np.ndarray, rng: np.random.Generator
    ) -> None:
        """Put beads at ``bead_positions``."""
        ...


class RigBackend:
    """Camera, projector and (optional) stage as a :class:`~oet_gym.backends.base.Backend`.

    Args:
        config: The task config (bead types, ring geometry, control period, workspace).
        camera: Frames of the chip.
        projector: Shows the ring electrodes.
        calibration: Camera ↔ chip ↔ projector mapping.
        stage: Optional stage (held still; closed with the rest).
        rig: Loop settings (:class:`RigConfig`).
        scene: Lays out the chip at reset (the simulated rig); None on hardware, where the
            beads are found where they are and the traps carry them to the starts.
        close_devices: :meth:`close` also closes camera, projector and stage.

    Raises:
        ValueError: on a calibration whose sizes do not match the devices.
    """

    deterministic = False

    def __init__(
        self,
        config: OETConfig,
        camera: Camera,
        projector: Projector,
        calibration: RigCalibration,
        *,
        stage: Stage | None = None,
        rig: RigConfig | None = None,
        scene: Scene | None = None,
        close_devices: bool = True,
    ) -> None:
        if not isinstance(config, OETConfig):
            raise ValueError(f"config must be an OETConfig, got {type(config).__name__}")
        if not isinstance(calibration, RigCalibration):
            raise ValueError(
                f"calibration must be a RigCalibration, got {type(calibration).__name__}"
            )
        if tuple(projector.resolution) != tuple(calibration.projector_size):
            raise ValueError(
                f"the projector is {projector.resolution} px but the calibration is for "
                f"{calibration.projector_size} px"
            )
        self.config = config
        self.camera = camera
        self.projector = projector
        self.stage = stage
        self.calibration = calibration
        self.rig = RigConfig() if rig is None else rig
        self.scene = scene
        self.close_devices = close_devices
        self.renderer = RingRenderer(config, calibration)
        ph = config.physics
        self.type_radii = np.array([b.radius_um for b in config.bead_types])
        self.type_speed = np.array(
            [self.rig.speed_fraction * ph.escape_speed(b) for b in config.bead_types]
        )
        self.type_ring_mid = np.array(
            [0.5 * (ph.ring_inner_radius(b) + ph.ring_outer_radius(b)) for b in config.bead_types]
        )
        self.frame_period_s = 1.0 / self.rig.fps
        self.frames_per_period = max(1, round(config.control_period_s * self.rig.fps))
        self.report = RigReport()
        self.frame_count = 0
        self._types = np.zeros(0, dtype=np.int64)
        self._traps = np.zeros((0, 2))
        self._targets = np.zeros((0, 2))
        self._on = np.zeros(0, dtype=bool)
        self._lost = np.zeros(0, dtype=bool)
        self._far = np.zeros(0, dtype=np.int64)
        self._tracker: BeadTracker | None = None
        self._psmc: PSMC | None = None
        self._debris = np.zeros((0, 3))
        self._last_stamp: float | None = None
        self._t0 = 0.0
        self._time = 0.0
        self._dropped = 0
        self._camera_dead = False
        self._events: list[PhysicalEvent] = []
        self._last_frame: Frame | None = None
        self._last_detections: Detections | None = None
        self._prev_traps = np.zeros((0, 2))
        self._spurious: tuple[np.ndarray, np.ndarray] = (np.zeros((0, 2)), np.zeros(0))
        self._closed = False

    @property
    def last_frame(self) -> Frame | None:
        """The latest camera frame the loop used (None before the first)."""
        return self._last_frame

    @property
    def last_detections(self) -> Detections | None:
        """The beads detected in :attr:`last_frame`."""
        return self._last_detections

    # ------------------------------------------------------------------ protocol
    def reset(
        self, bead_positions: np.ndarray, bead_types: np.ndarray, rng: np.random.Generator
    ) -> BackendState:
        """Find the beads, catch each in a ring and carry it to its requested start.

        Raises:
            RuntimeError: if the camera gives no frame, or fewer beads of a type are seen
                than requested (the message names the type and the counts).
            ValueError: on badly shaped positions or types, or a bad camera frame.
        """
        pos = np.asarray(bead_positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 2 or not np.isfinite(pos).all():
            raise ValueError(f"bead_positions must be a finite (N, 2) array, got {pos.shape}")
        types = np.asarray(bead_types, dtype=np.int64).reshape(-1)
        if len(types) != len(pos):
            raise ValueError(f"{len(pos)} bead positions but {len(types)} bead types")
        n = len(types)
        self._types = types
        self.report = RigReport(held_frames=np.zeros(n, dtype=np.int64))
        self._camera_dead = False
        self._dropped = 0
        self._events = []
        if self.scene is not None:
            self.scene.prepare(pos, types, rng)
        frame = None
        for _ in range(self.rig.max_dropped_frames):
            try:
                frame = self.camera.grab()
                break
            except CameraError:
                continue
        if frame is None:
            raise RuntimeError(
                f"rig reset: the camera gave no frame in {self.rig.max_dropped_frames} tries"
            )
        image = check_frame(frame.image, self.calibration.camera_size[::-1])
        det = detect_beads(image, self.calibration, self.type_radii, self.rig.vision)
        found = self._match_starts(pos, types, det)
        self._traps = found.copy()
        self._prev_traps = found.copy()
        self._spurious = (np.zeros((0, 2)), np.zeros(0))
        self._targets = pos.copy()
        self._on = np.ones(n, dtype=bool)
        self._lost = np.zeros(n, dtype=bool)
        self._far = np.zeros(n, dtype=np.int64)
        self._tracker = BeadTracker(found, types, self.rig.vision.gate_um)
        self._psmc = PSMC(self.frame_period_s, self.type_speed[types], self.rig.psmc)
        self._psmc.reset(self._traps, pos)
        self._t0 = frame.timestamp_s
        self._last_stamp = frame.timestamp_s
        self._time = 0.0
        self._last_frame = frame
        self._last_detections = det
        self._show()
        frames = 0
        limit = int(self.rig.gather_timeout_s * self.rig.fps)
        while (
            frames < limit
            and not self._camera_dead
            and np.hypot(*(self._traps - pos).T).max(initial=0.0) > self.rig.gather_tolerance_um
        ):
            self._frame(pos)
            frames += 1
        self._debris = self._impurities()
        return self._state()

    def step(self, trap_targets: np.ndarray, rng: np.random.Generator) -> BackendState:
        """Move the traps to ``trap_targets`` over one control period (module docstring).

        Raises:
            ValueError: on a badly shaped target array or a bad camera frame.
        """
        targets = np.asarray(trap_targets, dtype=np.float64)
        if targets.shape != self._traps.shape or not np.isfinite(targets).all():
            raise ValueError(
                f"trap_targets must be a finite {self._traps.shape} array, got {targets.shape}"
            )
        self.report = RigReport(held_frames=np.zeros(len(self._types), dtype=np.int64))
        self.report.camera_ok = not self._camera_dead
        self._events = []
        start = self._targets
        end = np.where(self._on[:, None], targets, start)
        self._targets = end
        ramp = max(1, math.ceil(self.rig.ramp_fraction * self.frames_per_period))
        for k in range(1, self.frames_per_period + 1):
            if self._camera_dead:
                break
            frac = min(1.0, k / ramp)
            self._frame(start + frac * (end - start))
        self._debris = self._impurities()
        return self._state()

    def release(self, beads: np.ndarray) -> None:
        """Switch off the traps of ``beads`` (the ring disappears from the projector).

        Raises:
            ValueError: on an index out of range.
        """
        idx = np.asarray(beads, dtype=np.int64).reshape(-1)
        n = len(self._types)
        if idx.size and (idx.min() < 0 or idx.max() >= n):
            raise ValueError(f"release: bead indices must lie in [0, {n}), got {idx.tolist()}")
        self._on[idx] = False
        if not self._camera_dead and not self._closed:
            self._show()

    def close(self) -> None:
        """Blank the projector (always), then close the devices if they are ours."""
        try:
            self.projector.blank()
        finally:
            if self.close_devices and not self._closed:
                self._closed = True
                for dev in (self.camera, self.projector, self.stage):
                    if dev is not None:
                        dev.close()

    # ------------------------------------------------------------------ parts
    def _match_starts(self, pos: np.ndarray, types: np.ndarray, det: Detections) -> np.ndarray:
        """Detected bead for every requested start (Kuhn–Munkres per type)."""
        found = np.zeros_like(pos)
        names = self.config.type_names
        for t in np.unique(types):
            want = np.flatnonzero(types == t)
            have = np.flatnonzero(det.types == t)
            if len(have) < len(want):
                raise RuntimeError(
                    f"rig reset: {len(want)} {names[t]} bead(s) requested but "
                    f"{len(have)} seen by the camera"
                )
            cost = np.hypot(
                *(pos[want][:, None, :] - det.positions_um[have][None, :, :]).transpose(2, 0, 1)
            )
            rows, cols = linear_sum_assignment(cost)
            found[want[rows]] = det.positions_um[have[cols]]
        return found

    def _fault(self, kind: str, bead: int | None = None, detail: str = "") -> None:
        self.report.faults.append(Fault(kind, self.frame_count, bead, detail))

    def _end(self, bead: int, detail: str) -> None:
        """The bead's agent ends: an escape event; the trap holds until released."""
        self._lost[bead] = True
        self._events.append(PhysicalEvent("escape", bead, detail=detail))

    def _grab(self) -> Frame | None:
        """The next frame, or None for a dropped one (the camera dies after too many)."""
        self.report.frames += 1
        self.frame_count += 1
        try:
            frame = self.camera.grab()
        except CameraError as err:
            self._dropped += 1
            if self._last_stamp is not None:  # the lost frame's slot: the next is not late
                self._last_stamp += self.frame_period_s
            self._fault("dropped_frame", None, str(err))
            if self._dropped >= self.rig.max_dropped_frames:
                self._camera_dead = True
                self.report.camera_ok = False
                self._fault("camera_dead", None, f"{self._dropped} frames in a row dropped")
                for b in np.flatnonzero(self._on & ~self._lost):
                    self._end(int(b), "rig: the camera stopped answering; traps held")
            return None
        self._dropped = 0
        return frame

    def _frame(self, desired: np.ndarray) -> None:
        """One camera frame of the loop (module docstring)."""
        assert self._tracker is not None and self._psmc is not None
        frame = self._grab()
        held = np.zeros(len(self._types), dtype=bool)
        if frame is None:
            held[:] = True
        else:
            image = check_frame(frame.image, self.calibration.camera_size[::-1])
            assert self._last_stamp is not None
            gap = frame.timestamp_s - self._last_stamp
            self._last_stamp = frame.timestamp_s
            self._time = frame.timestamp_s - self._t0
            if gap > self.rig.late_factor * self.frame_period_s:
                self._fault("late_frame", None, f"{gap * 1e3:.0f} ms after the last frame")
                held[:] = True
            det = detect_beads(image, self.calibration, self.type_radii, self.rig.vision)
            self._last_frame, self._last_detections = frame, det
            # trapped beads move with their trap; free ones by their last velocity
            motion = np.where(
                (self._on & ~self._lost)[:, None],
                self._traps - self._prev_traps,
                self._tracker.velocity,
            )
            self._prev_traps = self._traps.copy()
            upd = self._tracker.update(det, motion)
            known = self._debris.reshape(-1, 3)
            for j in upd.spurious.tolist():
                if len(known) and _near_disc(det.positions_um[j], known):
                    continue  # an impurity seen before: not a fault
                self._fault(
                    "spurious_detection", None, f"at {det.positions_um[j].round(1).tolist()} µm"
                )
            self._spurious = det.positions_um[upd.spurious], det.radii_um[upd.spurious]
            held |= self._check_beads(upd.detected, upd.missed_frames)
        active = self._on & ~self._lost
        held &= active
        self.report.held_frames += held
        move = active & ~held
        measured = self._traps
        if self.rig.feedback == "bead":
            seen = self._tracker.missed == 0
            measured = np.where(seen[:, None], self._tracker.positions, self._traps)
        hold_at = np.where(move[:, None], desired, self._traps)
        if held.any():
            self._psmc.hold(~move, measured, hold_at)
        if move.any():
            v = self._psmc.update(hold_at, measured)
            self._traps = np.where(
                move[:, None], self._traps + self.frame_period_s * v, self._traps
            )
        if not self._camera_dead:
            self._show()

    def _check_beads(self, detected: np.ndarray, missed: np.ndarray) -> np.ndarray:
        """Missed and lost beads; returns the traps to hold this frame."""
        assert self._tracker is not None
        held = np.zeros(len(self._types), dtype=bool)
        names = self.config.agent_ids
        active = self._on & ~self._lost
        for b in np.flatnonzero(active & ~detected).tolist():
            if missed[b] >= self.rig.max_missed_frames:
                self._fault("lost_bead", b, f"{names[b]} not seen for {missed[b]} frames")
                self._end(b, f"rig: {names[b]} not seen for {missed[b]} frames")
            else:
                self._fault("missed_detection", b, f"{names[b]} not found")
                held[b] = True
        offset = np.hypot(*(self._tracker.positions - self._traps).T)
        limit = self.rig.lost_offset_factor * self.type_ring_mid[self._types]
        far = active & detected & (offset > limit)
        self._far = np.where(far, self._far + 1, 0)
        for b in np.flatnonzero(self._far >= 2).tolist():
            if not self._lost[b]:
                self._fault("lost_bead", b, f"{names[b]} {offset[b]:.1f} µm from its trap")
                self._end(b, f"rig: {names[b]} left its trap ({offset[b]:.1f} µm from it)")
        return held

    def _show(self) -> None:
        self.projector.show(self.renderer.render(self._traps, self._types, self._on))

    def _impurities(self) -> np.ndarray:
        """Impurity discs from the last frame, with the spurious detections of it."""
        if self._last_frame is None or self._tracker is None:
            return np.zeros((0, 3))
        discs = detect_impurities(
            self._last_frame.image,
            self.calibration,
            self._tracker.positions,
            self.type_radii[self._types],
            self.rig.vision,
        )
        spur = self._spurious
        if len(spur[0]):
            extra = np.column_stack([spur[0], spur[1]])
            if len(discs):
                extra = extra[[not _near_disc(p, discs) for p in spur[0]]]
            discs = np.concatenate([discs, extra])
        return discs

    def _state(self) -> BackendState:
        assert self._tracker is not None
        d = self._debris.reshape(-1, 3)
        return BackendState(
            bead_positions=self._tracker.positions.copy(),
            trap_positions=self._traps.copy(),
            trapped=self._on & ~self._lost,
            trap_on=self._on.copy(),
            debris_positions=d[:, :2].copy(),
            debris_radii=d[:, 2].copy(),
            time_s=self._time,
            events=tuple(self._events),
        )

    def __repr__(self) -> str:
        return f"RigBackend(camera={self.camera!r}, projector={self.projector!r})"

    def __getstate__(self) -> dict[str, Any]:  # devices cannot be pickled
        raise TypeError("RigBackend holds hardware handles and cannot be pickled")


def _near_disc(point: np.ndarray, discs: np.ndarray, margin_um: float = 2.0) -> bool:
    """True when ``point`` lies within a disc ``(x, y, r)`` of ``discs`` (plus a margin)."""
    d = np.hypot(discs[:, 0] - point[0], discs[:, 1] - point[1])
    return bool((d <= discs[:, 2] + margin_um).any())
