"""A simulated rig: the physics world seen by a camera and driven by projector images.

The full optics loop, without shortcuts:

* :class:`SimulatedProjector` takes the rig's projector images and turns them back into
  ring electrodes on the chip by *detecting the rings in the image*
  (:func:`oet_gym.rig.projection.detect_rings`) through the rig's true projector optics; a
  ring that is not lit any more is switched off in the world.
* :class:`SimulatedCamera` advances the :class:`~oet_gym.sim.world.World` by one frame
  period with the rings where the projector put them, then renders a microscope frame
  through the true camera optics: bright-field beads (dark rim, lighter core, bright halo),
  impurities, the projector's light, a Gaussian point-spread function, uneven illumination
  (vignetting and a tilt), shot noise and read noise, 8-bit quantisation.

The true optics (:class:`OpticsModel`: scale, rotation and a little perspective of camera
and projector) are unknown to the rig: it sees them only through a fitted
:class:`~oet_gym.rig.optics.RigCalibration` (:meth:`SimulatedRig.calibrate`, which renders
a calibration slide and lets the projector's dot pattern be seen by the camera).

Faults for tests (:meth:`SimulatedRig.hide_bead`, :meth:`~SimulatedRig.add_spurious`,
:meth:`~SimulatedRig.kick_bead`) act in the scene; camera faults are in
:mod:`oet_gym.rig.faults`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from oet_gym.backends.debris import spawn_impurities
from oet_gym.config import OETConfig, make_config
from oet_gym.rig.devices import Frame, NullStage, _Closing
from oet_gym.rig.optics import RigCalibration, SlideTarget, calibrate_rig
from oet_gym.rig.projection import _pixel_chip_maps, detect_rings
from oet_gym.sim.world import World

__all__ = ["OpticsModel", "SimulatedCamera", "SimulatedProjector", "SimulatedRig"]


@dataclass(frozen=True)
class OpticsModel:
    """The simulated rig's true optics and camera model.

    Attributes:
        fps: Camera frame rate.
        camera_um_per_px: Chip µm per camera pixel (≈ 0.65 at 10×).
        camera_margin_um: Field of view beyond the workspace on every side, µm.
        camera_rotation_deg: Rotation of the camera against the chip axes.
        camera_perspective: Perspective coefficient of the camera homography (1/µm).
        projector_size: ``(width, height)`` of the DMD, px.
        projector_um_per_px: Chip µm per projector pixel.
        projector_rotation_deg: Rotation of the projector against the chip axes.
        projector_offset_um: Where the projector's centre falls from the workspace centre.
        blur_um: Standard deviation of the Gaussian point-spread function, µm.
        full_well: Photo-electrons at background level 1 (shot noise; 0 for none).
        read_noise: Standard deviation of read noise (grey levels in [0, 1]).
        vignetting: Brightness lost in the corners (uneven illumination).
        tilt: Brightness gradient from left to right (uneven illumination).
        ring_gain: Grey level the projector's full light adds in the camera image.
        halo: Strength of the bright halo around beads.
    """

    fps: float = 30.0
    camera_um_per_px: float = 0.65
    camera_margin_um: float = 15.0
    camera_rotation_deg: float = 0.7
    camera_perspective: float = 1e-5
    projector_size: tuple[int, int] = (1024, 768)
    projector_um_per_px: float = 1.4
    projector_rotation_deg: float = -1.2
    projector_offset_um: tuple[float, float] = (6.0, -4.0)
    blur_um: float = 0.6
    full_well: float = 1500.0
    read_noise: float = 0.005
    vignetting: float = 0.25
    tilt: float = 0.1
    ring_gain: float = 0.12
    halo: float = 0.3

    def __post_init__(self) -> None:
        for name in ("fps", "camera_um_per_px", "projector_um_per_px"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"OpticsModel.{name} must be > 0, got {v!r}")
        for name in ("blur_um", "full_well", "read_noise", "vignetting", "ring_gain", "halo"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"OpticsModel.{name} must be >= 0, got {v!r}")


def _similarity(
    scale: float, rotation_deg: float, src_centre: np.ndarray, dst_centre: np.ndarray
) -> np.ndarray:
    a = math.radians(rotation_deg)
    rot = scale * np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    h = np.eye(3)
    h[:2, :2] = rot
    h[:2, 2] = dst_centre - rot @ src_centre
    return h


# Grey levels of the bright-field picture (0 black, 1 white), as the env's microscope view.
_BACKGROUND = 0.55
_BEAD_RIM = 0.12
_BEAD_CENTRE = 0.30
_DEBRIS = 0.32


@dataclass
class _Scheduled:
    hidden: dict[int, set[int]] = field(default_factory=dict)  # frame -> beads
    spurious: dict[int, list[tuple[float, float, float]]] = field(default_factory=dict)
    kicks: dict[int, list[tuple[int, np.ndarray]]] = field(default_factory=dict)


class SimulatedRig:
    """The chip, its optics, a camera and a projector, simulated (module docstring).

    Args:
        config: Task config (workspace, bead types, physics), or None for the default;
            ``overrides`` are applied as by :func:`oet_gym.make_config`.
        optics: The true optics and camera model.
        seed: Seed of the rig's own generator (physics noise, camera noise).

    Attributes:
        camera: The :class:`SimulatedCamera`.
        projector: The :class:`SimulatedProjector`.
        stage: A :class:`~oet_gym.rig.devices.NullStage`.
        world: The physics world after :meth:`prepare` (else None).
    """

    def __init__(
        self,
        config: OETConfig | dict[str, Any] | None = None,
        *,
        optics: OpticsModel | None = None,
        seed: int | None = None,
        **overrides: Any,
    ) -> None:
        self.config = make_config(config, **overrides)
        self.optics = OpticsModel() if optics is None else optics
        self.rng = np.random.default_rng(seed)
        o = self.optics
        w_um, h_um = self.config.workspace_um
        cw = math.ceil((w_um + 2 * o.camera_margin_um) / o.camera_um_per_px)
        ch = math.ceil((h_um + 2 * o.camera_margin_um) / o.camera_um_per_px)
        self.camera_size = (cw, ch)
        centre = np.array([w_um / 2, h_um / 2])
        chip_to_cam = _similarity(
            1.0 / o.camera_um_per_px, o.camera_rotation_deg, centre, np.array([cw / 2, ch / 2])
        )
        chip_to_cam[2, :2] = [o.camera_perspective, 0.5 * o.camera_perspective]
        chip_to_cam[2, 2] = 1.0 - chip_to_cam[2, :2] @ centre  # the centre maps unchanged
        chip_to_cam /= chip_to_cam[2, 2]
        pw, ph = o.projector_size
        chip_to_proj = _similarity(
            1.0 / o.projector_um_per_px,
            o.projector_rotation_deg,
            centre + np.asarray(o.projector_offset_um),
            np.array([pw / 2, ph / 2]),
        )
        #: The true mapping (what a perfect calibration would find).
        self.true_calibration = RigCalibration(
            np.linalg.inv(chip_to_cam), chip_to_proj, self.camera_size, o.projector_size
        )
        self.frame_period_s = 1.0 / o.fps
        ph_cfg = self.config.physics
        self.substeps_per_frame = max(
            1,
            math.ceil(self.frame_period_s / (self.config.control_period_s / self.config.substeps)),
        )
        self._radii = np.array([b.radius_um for b in self.config.bead_types])
        self._inner = np.array([ph_cfg.ring_inner_radius(b) for b in self.config.bead_types])
        self.world: World | None = None
        self.time_s = 0.0
        self.frame_index = 0
        self.slide: SlideTarget | None = None
        self._schedule = _Scheduled()
        self._ring_targets = np.zeros((0, 2))
        self._projected = np.zeros((ph, pw), dtype=np.uint8)
        self._cx, self._cy = _pixel_chip_maps(
            self.true_calibration.camera_to_chip, self.camera_size
        )
        cam_chip = np.stack([self._cx, self._cy], axis=-1).reshape(-1, 2).astype(np.float64)
        proj = self.true_calibration.chip_to_projector_points(cam_chip).reshape(ch, cw, 2)
        self._map_x = (proj[..., 0] - 0.5).astype(np.float32)
        self._map_y = (proj[..., 1] - 0.5).astype(np.float32)
        yy = (np.arange(ch, dtype=np.float32)[:, None] + 0.5) / ch - 0.5
        xx = (np.arange(cw, dtype=np.float32)[None, :] + 0.5) / cw - 0.5
        self._illumination = (
            (1.0 - o.vignetting * (xx * xx + yy * yy) / 0.5) * (1.0 + o.tilt * xx)
        ).astype(np.float32)
        self.camera = SimulatedCamera(self)
        self.projector = SimulatedProjector(self)
        self.stage = NullStage()

    # ------------------------------------------------------------------ scene
    def prepare(
        self,
        bead_positions: np.ndarray,
        bead_types: np.ndarray,
        rng: np.random.Generator | None = None,
    ) -> None:
        """Put beads at ``bead_positions`` (in rings centred on them) and spawn impurities.

        What an operator does before an experiment. Impurities follow
        ``config.disturbances`` and are drawn from ``rng`` (default the rig's generator).
        """
        cfg = self.config
        pos = np.asarray(bead_positions, dtype=np.float64).reshape(-1, 2)
        types = np.asarray(bead_types, dtype=np.int64).reshape(-1)
        imp = spawn_impurities(cfg, pos, types, self.rng if rng is None else rng)
        self.world = World(
            cfg.physics,
            cfg.bead_types,
            cfg.workspace_um,
            pos,
            types,
            debris_positions=imp.positions,
            debris_radii=imp.radii,
            debris_velocities=imp.velocities,
            brownian=cfg.disturbances.brownian,
            substep_s=self.frame_period_s / self.substeps_per_frame,
        )
        self._ring_targets = pos.copy()
        self._schedule = _Scheduled()
        self.frame_index = 0

    def hide_bead(self, bead: int, frames: range) -> None:
        """Leave ``bead`` out of the camera frames ``frames`` (missed detections)."""
        for f in frames:
            self._schedule.hidden.setdefault(f, set()).add(int(bead))

    def add_spurious(
        self, position_um: tuple[float, float], radius_um: float, frames: range
    ) -> None:
        """Draw a bead-like particle that is not a bead in ``frames`` (spurious detections)."""
        for f in frames:
            self._schedule.spurious.setdefault(f, []).append(
                (float(position_um[0]), float(position_um[1]), float(radius_um))
            )

    def kick_bead(
        self, bead: int, at_frame: int, force_pn: tuple[float, float] = (400.0, 0.0)
    ) -> None:
        """Push ``bead`` with ``force_pn`` during frame ``at_frame`` (knocks it out of its trap)."""
        self._schedule.kicks.setdefault(at_frame, []).append((int(bead), np.asarray(force_pn)))

    def show_slide(self, slide: SlideTarget | None) -> None:
        """Put a calibration slide under the camera (None: take it away)."""
        self.slide = slide

    def calibrate(self, slide: SlideTarget | None = None) -> RigCalibration:
        """Fit a :class:`RigCalibration` through the simulated optics (slide + dot pattern).

        Runs :func:`oet_gym.rig.optics.calibrate_rig` with this rig's camera and projector,
        the slide (default: a 5 × 7 grid spanning the workspace) rendered for the camera.
        """
        if slide is None:
            w, h = self.config.workspace_um
            pitch = min(w / 7, h / 5)
            slide = SlideTarget(
                rows=5,
                cols=7,
                pitch_um=pitch,
                origin_um=(w / 2 - 3 * pitch, h / 2 - 2 * pitch),
                dot_radius_um=min(4.0, pitch / 4),
            )
        world, self.world = self.world, None
        try:
            self.show_slide(slide)
            slide_image = self.camera.grab().image
            self.show_slide(None)
            return calibrate_rig(
                self.camera,
                self.projector,
                slide=slide,
                slide_image=slide_image,
                dot_radius_px=max(3.0, 4.0 / self.optics.projector_um_per_px),
            )
        finally:
            self.show_slide(None)
            self.world = world

    def devices(self) -> dict[str, Any]:
        """``camera``, ``projector``, ``stage`` and a fitted ``calibration`` for ``rig_env``."""
        return {
            "camera": self.camera,
            "projector": self.projector,
            "stage": self.stage,
            "calibration": self.calibrate(),
        }

    # ------------------------------------------------------------------ loop
    def _advance(self) -> None:
        """One frame period of physics with the rings where the projector put them."""
        w = self.world
        f = self.frame_index
        if w is not None and w.n_rings:
            path = np.repeat(self._ring_targets[None], self.substeps_per_frame, axis=0)
            ext = None
            kicks = self._schedule.kicks.get(f)
            if kicks:
                ext = np.zeros((w.n_beads, 2))
                for b, force in kicks:
                    ext[b] = force
            w.run(path, self.rng, external_force=ext)
        self.time_s += self.frame_period_s
        self.frame_index += 1

    def render_beads(
        self, positions_um: np.ndarray, types: np.ndarray, *, rings: bool = True
    ) -> np.ndarray:
        """A camera frame of beads at ``positions_um`` (no physics, no world needed).

        With ``rings`` the projector's current image is in it too. Noise from the rig's
        generator. For vision tests and benchmarks.
        """
        pos = np.asarray(positions_um, dtype=np.float64).reshape(-1, 2)
        radii = self._radii[np.asarray(types, dtype=np.int64).reshape(-1)]
        o = self.optics
        bodies = [
            (float(x), float(y), float(r), _BEAD_RIM, _BEAD_CENTRE, o.halo)
            for (x, y), r in zip(pos, radii, strict=True)
        ]
        return self._draw(bodies, rings)

    def _render(self, frame: int) -> np.ndarray:
        o = self.optics
        bodies: list[tuple[float, float, float, float, float, float]] = []
        w = self.world
        if w is not None:
            hidden = self._schedule.hidden.get(frame, set())
            for i, ((x, y), r) in enumerate(zip(w.bead_positions, w.bead_radii, strict=True)):
                if i not in hidden:
                    bodies.append((x, y, r, _BEAD_RIM, _BEAD_CENTRE, o.halo))
            for (x, y), r in zip(w.debris_positions, w.debris_radii, strict=True):
                bodies.append((x, y, r, _DEBRIS, _DEBRIS, 0.5 * o.halo))
        for x, y, r in self._schedule.spurious.get(frame, []):
            bodies.append((x, y, r, _BEAD_RIM, _BEAD_CENTRE, o.halo))
        if self.slide is not None:
            for x, y in self.slide.points_um:
                bodies.append((x, y, self.slide.dot_radius_um, 0.1, 0.1, 0.0))
        return self._draw(bodies, True)

    def _draw(
        self, bodies: list[tuple[float, float, float, float, float, float]], rings: bool
    ) -> np.ndarray:
        """Background, projector light, particles, PSF, illumination, noise → uint8."""
        import cv2

        o = self.optics
        cam = self.true_calibration
        ch, cw = self._cx.shape
        grey: np.ndarray = np.full((ch, cw), _BACKGROUND, dtype=np.float32)
        if rings and o.ring_gain > 0 and self._projected.any():
            light = cv2.remap(
                self._projected,
                self._map_x,
                self._map_y,
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=0,
            )
            grey += light.astype(np.float32) * (o.ring_gain / 255.0)
        if bodies:
            centres = cam.chip_to_camera_points(np.array([b[:2] for b in bodies]))
            aa = o.camera_um_per_px
            for (x, y, r, rim, core, halo), (u, v) in zip(bodies, centres, strict=True):
                self._particle(grey, x, y, u, v, r, rim, core, halo, aa)
        if o.blur_um > 0:
            grey = cv2.GaussianBlur(grey, (0, 0), o.blur_um / o.camera_um_per_px)
        grey *= self._illumination
        if o.full_well > 0 or o.read_noise > 0:
            # shot noise (Poisson, variance ∝ signal, as a Gaussian) and read noise
            var = np.maximum(grey, 0.0) * np.float32(1.0 / o.full_well if o.full_well else 0.0)
            var += np.float32(o.read_noise**2)
            grey += cv2.sqrt(var) * self.rng.standard_normal(grey.shape, dtype=np.float32)
        return cv2.convertScaleAbs(grey, alpha=255.0)

    def _particle(
        self,
        grey: np.ndarray,
        x: float,
        y: float,
        u: float,
        v: float,
        r: float,
        rim: float,
        core: float,
        halo: float,
        aa: float,
    ) -> None:
        """A transparent sphere in bright field (chip units): dark rim, lighter core, halo."""
        halo_w = max(aa, 0.3 * r)
        reach = (r + 3.0 * halo_w) / self.optics.camera_um_per_px + 2.0
        h, w = grey.shape
        x0, x1 = max(0, int(u - reach)), min(w, int(u + reach) + 1)
        y0, y1 = max(0, int(v - reach)), min(h, int(v + reach) + 1)
        if x0 >= x1 or y0 >= y1:
            return
        d = np.hypot(self._cx[y0:y1, x0:x1] - x, self._cy[y0:y1, x0:x1] - y)
        region = grey[y0:y1, x0:x1]
        if halo > 0:
            out = np.clip(d - r, 0.0, None)
            region += halo * np.exp(-((out - 0.5 * halo_w) ** 2) / (0.5 * halo_w**2)) * (d > r)
        rho2 = np.minimum(1.0, (d / r) ** 2)
        body = rim + (core - rim) * (1.0 - rho2)
        cov = np.clip((r - d) / aa + 0.5, 0.0, 1.0)
        region += cov * (body - region)

    def _projector_shows(self, image: np.ndarray) -> None:
        """The chip's response to a projector image: rings where the image has them."""
        self._projected = image
        w = self.world
        if w is None or not w.n_rings:
            return
        on = w.ring_on
        if not image.any():
            if on.any():
                w.switch_off(np.flatnonzero(on))
            return
        found, _ = detect_rings(image, self.true_calibration, self._inner)
        idx = np.flatnonzero(on)
        old = self._ring_targets[idx]
        matched = np.zeros(len(idx), dtype=bool)
        if len(found) and len(idx):
            d = np.hypot(*(old[:, None, :] - found[None, :, :]).transpose(2, 0, 1))
            rows, cols = linear_sum_assignment(np.where(d < 15.0, d, 1e6))
            good = d[rows, cols] < 15.0
            self._ring_targets[idx[rows[good]]] = found[cols[good]]
            matched[rows[good]] = True
        off = []
        for k in np.flatnonzero(~matched):
            # not found: still lit where it was (a detection miss) or switched off?
            if not self._lit_at(image, old[k], int(w._ring_types[idx[k]])):
                off.append(idx[k])
        if off:
            w.switch_off(np.array(off))

    def _lit_at(self, image: np.ndarray, centre_um: np.ndarray, ring_type: int) -> bool:
        ph = self.config.physics
        bead = self.config.bead_types[ring_type]
        mid = 0.5 * (ph.ring_inner_radius(bead) + ph.ring_outer_radius(bead))
        a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        pts = centre_um + mid * np.column_stack([np.cos(a), np.sin(a)])
        px = self.true_calibration.chip_to_projector_points(pts)
        hh, ww = image.shape
        ix = np.clip(px[:, 0].astype(int), 0, ww - 1)
        iy = np.clip(px[:, 1].astype(int), 0, hh - 1)
        return bool(image[iy, ix].mean() > 64)


class SimulatedCamera(_Closing):
    """The simulated rig's camera: each :meth:`grab` advances the world one frame period."""

    def __init__(self, rig: SimulatedRig) -> None:
        self.rig = rig
        self.size = rig.camera_size
        self.fps = rig.optics.fps
        self._closed = False

    def grab(self) -> Frame:
        """Advance the physics by one frame period and render the frame (grayscale uint8)."""
        from oet_gym.rig.devices import CameraError

        if self._closed:
            raise CameraError("SimulatedCamera: grab() after close()")
        rig = self.rig
        f = rig.frame_index
        rig._advance()
        return Frame(rig._render(f), rig.time_s, f)

    def close(self) -> None:
        """Stop the camera."""
        self._closed = True


class SimulatedProjector(_Closing):
    """The simulated rig's projector: images become ring electrodes on the chip."""

    def __init__(self, rig: SimulatedRig) -> None:
        self.rig = rig
        self.resolution = rig.optics.projector_size
        self.shown = 0
        self._closed = False

    @property
    def image(self) -> np.ndarray:
        """The image on the chip now."""
        return self.rig._projected

    def show(self, image: np.ndarray) -> None:
        """Project ``image`` (``(height, width)`` uint8).

        Raises:
            ValueError: on a wrong shape or dtype.
        """
        w, h = self.resolution
        if not isinstance(image, np.ndarray) or image.shape != (h, w) or image.dtype != np.uint8:
            got = image.shape if isinstance(image, np.ndarray) else type(image).__name__
            raise ValueError(f"projector image must be ({h}, {w}) uint8, got {got}")
        self.rig._projector_shows(image.copy())
        self.shown += 1

    def blank(self) -> None:
        """All light off (every ring in the world switches off)."""
        w, h = self.resolution
        self.rig._projector_shows(np.zeros((h, w), dtype=np.uint8))

    @property
    def is_blank(self) -> bool:
        """True when no light is projected."""
        return not self.rig._projected.any()

    def close(self) -> None:
        """Blank and stop."""
        self.blank()
        self._closed = True
