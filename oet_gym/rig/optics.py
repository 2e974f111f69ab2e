"""Optics calibration of the rig: camera pixels ↔ chip µm ↔ projector pixels.

Two planar homographies (3 × 3, ``cv2.findHomography``) and their inverses:

* **camera ↔ chip**, from an image of a calibration slide (a grid of dark dots at known
  chip positions, :class:`SlideTarget`) or, without one, from the nominal µm per camera
  pixel;
* **chip ↔ projector**, from a calibration pattern that the projector shows and the camera
  sees: a grid of bright dots, identified by a binary code over a few frames (frame ``b``
  shows the dots whose index has bit ``b`` set), fitted projector ↔ camera and chained
  through camera ↔ chip.

:class:`RigCalibration` holds both, maps points each way, reports its reprojection errors
(RMS, pixels) and is saved to / loaded from JSON. (Safe-distance calibration is a different
thing: :mod:`oet_gym.calibration`.)

Chip frame = the env's world frame: µm, origin at the workspace's top-left corner, y down.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from oet_gym.rig.devices import check_frame

if TYPE_CHECKING:
    from oet_gym.rig.devices import Camera, Projector

__all__ = [
    "CalibrationError",
    "RigCalibration",
    "SlideTarget",
    "apply_homography",
    "calibrate_rig",
    "decode_dot_pattern",
    "detect_spots",
    "dot_pattern_images",
    "fit_homography",
    "projector_dot_grid",
]

FORMAT = "oet-gym-rig-calibration"
VERSION = 1


class CalibrationError(ValueError):
    """A calibration that cannot be fitted, read or used (the message says why)."""


def apply_homography(h: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map ``(..., 2)`` points through the 3 × 3 homography ``h``."""
    p = np.asarray(points, dtype=np.float64)
    flat = p.reshape(-1, 2)
    q = flat @ h[:, :2].T + h[:, 2]
    out = q[:, :2] / q[:, 2:3]
    return out.reshape(p.shape)


def fit_homography(
    src: np.ndarray, dst: np.ndarray, *, ransac_px: float | None = None
) -> tuple[np.ndarray, float]:
    """The homography ``dst ≈ H(src)`` and its RMS reprojection error in ``dst`` units.

    Args:
        src: ``(K, 2)`` source points, ``K >= 4``.
        dst: ``(K, 2)`` destination points.
        ransac_px: Reject outliers farther than this (``cv2.RANSAC``); None: least squares
            over all points.

    Raises:
        CalibrationError: on too few or degenerate points.
    """
    import cv2

    s = np.asarray(src, dtype=np.float64).reshape(-1, 2)
    d = np.asarray(dst, dtype=np.float64).reshape(-1, 2)
    if len(s) != len(d) or len(s) < 4:
        raise CalibrationError(
            f"a homography needs >= 4 point pairs, got {len(s)} source and {len(d)} destination"
        )
    if ransac_px is None:
        h, _ = cv2.findHomography(s, d, 0)
    else:
        h, _ = cv2.findHomography(s, d, cv2.RANSAC, ransac_px)
    if h is None or not np.isfinite(h).all() or abs(np.linalg.det(h)) < 1e-15:
        raise CalibrationError("homography fit failed (points collinear or degenerate)")
    h = h / h[2, 2]
    err = np.linalg.norm(apply_homography(h, s) - d, axis=1)
    return h, float(np.sqrt(np.mean(err**2)))


def _matrix(value: Any, name: str, where: str) -> np.ndarray:
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise CalibrationError(f"{where}: {name} must be a 3×3 matrix of numbers") from err
    if m.shape != (3, 3):
        raise CalibrationError(f"{where}: {name} must be a 3×3 matrix, got shape {m.shape}")
    if not np.isfinite(m).all():
        raise CalibrationError(f"{where}: {name} has non-finite entries")
    if abs(np.linalg.det(m)) < 1e-15:
        raise CalibrationError(f"{where}: {name} is singular (not invertible)")
    return m / m[2, 2] if m[2, 2] != 0 else m


def _size(value: Any, name: str, where: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in value)
    except (TypeError, ValueError) as err:
        raise CalibrationError(f"{where}: {name} must be [width, height] in pixels") from err
    if w < 16 or h < 16:
        raise CalibrationError(f"{where}: {name} must be at least 16×16 px, got {w}×{h}")
    return w, h


@dataclass(frozen=True, eq=False)
class RigCalibration:
    """Camera ↔ chip ↔ projector mapping.

    Attributes:
        camera_to_chip: 3 × 3 homography, camera px → chip µm.
        chip_to_projector: 3 × 3 homography, chip µm → projector px.
        camera_size: ``(width, height)`` of the camera frames, px.
        projector_size: ``(width, height)`` of the projector, px.
        camera_error_px: RMS reprojection error of the camera ↔ chip fit (camera px).
        projector_error_px: RMS reprojection error of the projector fit (projector px).

    Raises:
        CalibrationError: on matrices that are not finite invertible 3 × 3 or bad sizes.
    """

    camera_to_chip: np.ndarray
    chip_to_projector: np.ndarray
    camera_size: tuple[int, int]
    projector_size: tuple[int, int]
    camera_error_px: float = 0.0
    projector_error_px: float = 0.0

    def __post_init__(self) -> None:
        where = "RigCalibration"
        for name in ("camera_to_chip", "chip_to_projector"):
            m = _matrix(getattr(self, name), name, where)
            m.setflags(write=False)
            object.__setattr__(self, name, m)
        object.__setattr__(self, "camera_size", _size(self.camera_size, "camera_size", where))
        object.__setattr__(
            self, "projector_size", _size(self.projector_size, "projector_size", where)
        )
        for name in ("camera_error_px", "projector_error_px"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise CalibrationError(f"{where}: {name} must be a finite number >= 0, got {v}")
            object.__setattr__(self, name, v)
        c2, p2 = np.linalg.inv(self.camera_to_chip), np.linalg.inv(self.chip_to_projector)
        object.__setattr__(self, "_chip_to_camera", c2 / c2[2, 2])
        object.__setattr__(self, "_projector_to_chip", p2 / p2[2, 2])

    # ------------------------------------------------------------------ mapping
    @property
    def chip_to_camera(self) -> np.ndarray:
        """3 × 3 homography chip µm → camera px (the inverse of ``camera_to_chip``)."""
        return self._chip_to_camera  # type: ignore[attr-defined,no-any-return]

    @property
    def projector_to_chip(self) -> np.ndarray:
        """3 × 3 homography projector px → chip µm."""
        return self._projector_to_chip  # type: ignore[attr-defined,no-any-return]

    def camera_to_chip_points(self, points_px: np.ndarray) -> np.ndarray:
        """Camera pixels → chip µm, ``(..., 2)``."""
        return apply_homography(self.camera_to_chip, points_px)

    def chip_to_camera_points(self, points_um: np.ndarray) -> np.ndarray:
        """Chip µm → camera pixels."""
        return apply_homography(self.chip_to_camera, points_um)

    def chip_to_projector_points(self, points_um: np.ndarray) -> np.ndarray:
        """Chip µm → projector pixels."""
        return apply_homography(self.chip_to_projector, points_um)

    def projector_to_chip_points(self, points_px: np.ndarray) -> np.ndarray:
        """Projector pixels → chip µm."""
        return apply_homography(self.projector_to_chip, points_px)

    def camera_um_per_px(self, at_um: np.ndarray | None = None) -> float:
        """Mean µm per camera pixel near ``at_um`` (default: the camera's centre)."""
        if at_um is None:
            w, h = self.camera_size
            centre_px = np.array([w / 2, h / 2])
        else:
            centre_px = self.chip_to_camera_points(np.asarray(at_um, dtype=np.float64))
        return _local_scale(self.camera_to_chip, centre_px)

    def projector_px_per_um(self, at_um: np.ndarray) -> float:
        """Mean projector pixels per µm near ``at_um``."""
        return _local_scale(self.chip_to_projector, np.asarray(at_um, dtype=np.float64))

    @property
    def reprojection_error_px(self) -> dict[str, float]:
        """RMS reprojection errors: ``{"camera": …, "projector": …}`` (pixels)."""
        return {"camera": self.camera_error_px, "projector": self.projector_error_px}

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (the file format of :meth:`save`)."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "camera_to_chip": self.camera_to_chip.tolist(),
            "chip_to_projector": self.chip_to_projector.tolist(),
            "camera_size": list(self.camera_size),
            "projector_size": list(self.projector_size),
            "reprojection_error_px": self.reprojection_error_px,
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the calibration as JSON; returns the path."""
        out = Path(path)
        out.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return out

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> RigCalibration:
        """Read a calibration written by :meth:`save`.

        Raises:
            CalibrationError: naming the file and what is wrong (not JSON, another format
                or version, a missing or malformed field).
        """
        p = Path(path)
        try:
            data = json.loads(p.read_text())
        except FileNotFoundError as err:
            raise CalibrationError(f"{p}: no such calibration file") from err
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise CalibrationError(f"{p}: not a JSON calibration file ({err})") from err
        return cls.from_dict(data, where=str(p))

    @classmethod
    def from_dict(cls, data: Any, *, where: str = "calibration") -> RigCalibration:
        """Build from the dict of :meth:`to_dict`.

        Raises:
            CalibrationError: naming what is wrong.
        """
        if not isinstance(data, dict):
            raise CalibrationError(f"{where}: expected a JSON object, got {type(data).__name__}")
        if data.get("format") != FORMAT:
            raise CalibrationError(
                f"{where}: format must be {FORMAT!r}, got {data.get('format')!r}"
            )
        if data.get("version") != VERSION:
            raise CalibrationError(
                f"{where}: version {data.get('version')!r} is not supported (only {VERSION})"
            )
        missing = [
            k
            for k in ("camera_to_chip", "chip_to_projector", "camera_size", "projector_size")
            if k not in data
        ]
        if missing:
            raise CalibrationError(f"{where}: missing field(s) {missing}")
        errors = data.get("reprojection_error_px", {})
        if not isinstance(errors, dict):
            raise CalibrationError(f"{where}: reprojection_error_px must be an object")
        try:
            return cls(
                camera_to_chip=_matrix(data["camera_to_chip"], "camera_to_chip", where),
                chip_to_projector=_matrix(data["chip_to_projector"], "chip_to_projector", where),
                camera_size=_size(data["camera_size"], "camera_size", where),
                projector_size=_size(data["projector_size"], "projector_size", where),
                camera_error_px=float(errors.get("camera", 0.0)),
                projector_error_px=float(errors.get("projector", 0.0)),
            )
        except (TypeError, ValueError) as err:
            if isinstance(err, CalibrationError):
                raise
            raise CalibrationError(f"{where}: {err}") from err

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_scale(
        cls,
        camera_size: tuple[int, int],
        projector_size: tuple[int, int],
        *,
        camera_um_per_px: float,
        projector_um_per_px: float,
        chip_centre_um: tuple[float, float],
    ) -> RigCalibration:
        """An axis-aligned calibration from nominal scales, both centred on ``chip_centre_um``.

        A starting point before a fitted calibration (no reprojection error known).

        Raises:
            CalibrationError: for non-positive scales.
        """
        if not (camera_um_per_px > 0 and projector_um_per_px > 0):
            raise CalibrationError("camera_um_per_px and projector_um_per_px must be > 0")
        cx, cy = chip_centre_um
        cw, ch = camera_size
        pw, ph = projector_size
        c = camera_um_per_px
        cam = np.array([[c, 0, cx - c * cw / 2], [0, c, cy - c * ch / 2], [0, 0, 1.0]])
        p = 1.0 / projector_um_per_px
        proj = np.array([[p, 0, pw / 2 - p * cx], [0, p, ph / 2 - p * cy], [0, 0, 1.0]])
        return cls(cam, proj, camera_size, projector_size)


def _local_scale(h: np.ndarray, at: np.ndarray) -> float:
    """sqrt(|det J|) of the homography ``h`` at the point ``at``: its mean linear scale."""
    eps = 0.5
    p = np.asarray(at, dtype=np.float64) + np.array([[0.0, 0.0], [eps, 0.0], [0.0, eps]])
    q = apply_homography(h, p)
    jac = np.column_stack([(q[1] - q[0]) / eps, (q[2] - q[0]) / eps])
    return float(np.sqrt(abs(np.linalg.det(jac))))


# ---------------------------------------------------------------------------- patterns
@dataclass(frozen=True)
class SlideTarget:
    """A calibration slide: ``rows × cols`` dark dots at known chip positions.

    Attributes:
        rows: Dot rows.
        cols: Dot columns.
        pitch_um: Distance between neighbouring dots, µm.
        origin_um: Chip position of the first dot (row 0, col 0), µm.
        dot_radius_um: Radius of a dot, µm.
    """

    rows: int = 5
    cols: int = 7
    pitch_um: float = 40.0
    origin_um: tuple[float, float] = (40.0, 80.0)
    dot_radius_um: float = 4.0

    def __post_init__(self) -> None:
        if self.rows < 2 or self.cols < 2 or self.rows * self.cols < 4:
            raise CalibrationError(f"SlideTarget needs >= 2×2 dots, got {self.rows}×{self.cols}")
        if not (self.pitch_um > 2 * self.dot_radius_um > 0):
            raise CalibrationError("SlideTarget: need pitch_um > 2·dot_radius_um > 0")

    @property
    def points_um(self) -> np.ndarray:
        """``(rows·cols, 2)`` dot centres, row-major."""
        r, c = np.mgrid[0 : self.rows, 0 : self.cols]
        ox, oy = self.origin_um
        return np.column_stack(
            [ox + c.ravel() * self.pitch_um, oy + r.ravel() * self.pitch_um]
        ).astype(np.float64)


def projector_dot_grid(resolution: tuple[int, int], pitch_px: float = 40.0) -> np.ndarray:
    """``(K, 2)`` projector pixel centres of a dot grid over the whole image (row-major).

    Dense enough that the camera sees many dots wherever its view falls: every dot is
    identified by its code (:func:`dot_pattern_images`), so the ones out of view are
    simply not used.
    """
    w, h = resolution
    xs = np.arange(pitch_px / 2, w - pitch_px / 4, pitch_px)
    ys = np.arange(pitch_px / 2, h - pitch_px / 4, pitch_px)
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel()])


def _code_bits(n: int) -> int:
    return max(1, math.ceil(math.log2(max(n, 2))))


def dot_pattern_images(
    resolution: tuple[int, int], points_px: np.ndarray, radius_px: float
) -> list[np.ndarray]:
    """The projected sequence: all dots, then one frame per code bit.

    Frame ``1 + b`` shows the dots whose index has bit ``b`` set, so every dot's index is
    read back from the frames it is lit in (:func:`decode_dot_pattern`).
    """
    import cv2

    w, h = resolution
    n = len(points_px)
    shift = 4
    scale = 1 << shift
    frames = []
    for b in range(-1, _code_bits(n)):
        img = np.zeros((h, w), dtype=np.uint8)
        for i, (x, y) in enumerate(np.asarray(points_px, dtype=np.float64)):
            if b < 0 or (i >> b) & 1:
                cv2.circle(
                    img,
                    (
                        round((x - 0.5) * scale),
                        round((y - 0.5) * scale),
                    ),  # OpenCV: centres at integers
                    round(radius_px * scale),
                    255,
                    -1,
                    cv2.LINE_AA,
                    shift,
                )
        frames.append(img)
    return frames


def _gray(image: np.ndarray) -> np.ndarray:
    import cv2

    img = check_frame(image)
    if img.ndim == 3:
        img = img[..., 0] if img.shape[2] == 1 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return img.astype(np.float32)


def detect_spots(
    image: np.ndarray,
    *,
    dark: bool = False,
    min_area_px: int = 6,
    flat: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Centres (contrast-weighted, sub-pixel) and areas of bright (or dark) spots.

    The contrast is the image against its own large-scale background (a 61-px median
    blur; with ``flat`` the image itself is the contrast), smoothed by a 1-px Gaussian;
    spots are the connected regions above half its 99.5th percentile that do not touch
    the border, their centres the contrast-weighted centroids.

    Returns:
        ``(K, 2)`` centres in px and ``(K,)`` areas in px².
    """
    import cv2

    g = image.astype(np.float32) if image.dtype == np.float32 else _gray(image)
    if flat:
        contrast = g
    else:
        ref = np.clip(g if g.max() <= 255 else g * (255.0 / g.max()), 0, 255)
        bg = cv2.medianBlur(ref.astype(np.uint8), 61).astype(np.float32)
        contrast = (bg - ref) if dark else (ref - bg)
    contrast = cv2.GaussianBlur(np.clip(contrast, 0, None), (0, 0), 1.0)
    level = 0.5 * float(np.percentile(contrast, 99.5))
    if level <= 0:
        return np.zeros((0, 2)), np.zeros(0)
    mask = (contrast > level).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    hh, ww = mask.shape
    centres, areas = [], []
    for k in range(1, n):
        area = int(stats[k, cv2.CC_STAT_AREA])
        x0, y0 = int(stats[k, cv2.CC_STAT_LEFT]), int(stats[k, cv2.CC_STAT_TOP])
        bw, bh = int(stats[k, cv2.CC_STAT_WIDTH]), int(stats[k, cv2.CC_STAT_HEIGHT])
        if area < min_area_px or x0 == 0 or y0 == 0 or x0 + bw >= ww or y0 + bh >= hh:
            continue
        sub = labels[y0 : y0 + bh, x0 : x0 + bw] == k
        wgt = (contrast[y0 : y0 + bh, x0 : x0 + bw] - level) * sub
        total = float(wgt.sum())
        yy, xx = np.mgrid[0:bh, 0:bw]
        cx = x0 + float((wgt * (xx + 0.5)).sum()) / total
        cy = y0 + float((wgt * (yy + 0.5)).sum()) / total
        centres.append((cx, cy))
        areas.append(area)
    return np.array(centres, dtype=np.float64).reshape(-1, 2), np.array(areas, dtype=np.float64)


def decode_dot_pattern(
    frames: list[np.ndarray], background: np.ndarray, n_dots: int, *, min_dots: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres of the projected dots that the camera sees, and their indices.

    Args:
        frames: Camera images of the sequence of :func:`dot_pattern_images`.
        background: Camera image with the projector blank.
        n_dots: Number of projected dots.
        min_dots: Fewest dots to accept.

    Returns:
        ``(K, 2)`` camera px and ``(K,)`` dot indices (unique).

    Raises:
        CalibrationError: if too few dots are seen or their codes repeat.
    """
    import cv2

    bg = _gray(background)
    diff_all = np.clip(_gray(frames[0]) - bg, 0, None)
    centres, _ = detect_spots(diff_all, flat=True)
    if len(centres) < min_dots:
        raise CalibrationError(
            f"the camera sees {len(centres)} projected calibration dots, fewer than {min_dots}: "
            "check focus, exposure and that the projector lights the camera's view"
        )
    smooth = cv2.GaussianBlur(diff_all, (0, 0), 1.0)
    ix = np.clip(np.floor(centres[:, 0]).astype(int), 0, bg.shape[1] - 1)
    iy = np.clip(np.floor(centres[:, 1]).astype(int), 0, bg.shape[0] - 1)
    ref = smooth[iy, ix]
    codes = np.zeros(len(centres), dtype=np.int64)
    for b, frame in enumerate(frames[1:]):
        lit = cv2.GaussianBlur(np.clip(_gray(frame) - bg, 0, None), (0, 0), 1.0)[iy, ix]
        codes |= (lit > 0.5 * ref).astype(np.int64) << b
    if len(np.unique(codes)) != len(codes) or codes.max() >= n_dots:
        raise CalibrationError(
            "calibration dots decode to repeated or out-of-range indices: the projector "
            "frames and camera frames are out of step (raise settle_frames)"
        )
    return centres, codes


def _order_grid(points: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Row-major order of a mildly rotated ``rows × cols`` grid of points."""
    by_y = points[np.argsort(points[:, 1], kind="stable")]
    out = []
    for r in range(rows):
        row = by_y[r * cols : (r + 1) * cols]
        out.append(row[np.argsort(row[:, 0], kind="stable")])
    return np.concatenate(out)


def _grab_image(camera: Camera, settle_frames: int) -> np.ndarray:
    frame = None
    for _ in range(settle_frames + 1):
        frame = camera.grab()
    assert frame is not None
    return frame.image


def calibrate_rig(
    camera: Camera,
    projector: Projector,
    *,
    slide: SlideTarget | None = None,
    slide_image: np.ndarray | None = None,
    camera_um_per_px: float | None = None,
    chip_centre_um: tuple[float, float] | None = None,
    pitch_px: float = 40.0,
    dot_radius_px: float = 6.0,
    settle_frames: int = 1,
) -> RigCalibration:
    """Fit the calibration: camera ↔ chip from the slide, chip ↔ projector from dots.

    Camera ↔ chip comes from ``slide_image`` (a camera image of ``slide``) when given,
    else from the nominal ``camera_um_per_px`` with the camera centred on
    ``chip_centre_um``. The projector shows the coded dot sequence
    (:func:`dot_pattern_images`), the camera's view of each frame is decoded and
    projector ↔ camera is fitted; the chain gives chip ↔ projector. The projector is blank
    afterwards.

    Raises:
        CalibrationError: when a pattern is not seen completely or a fit fails.
        ValueError: on a missing chip reference.
    """
    background = _grab_image(camera, settle_frames)
    ch, cw = background.shape[:2]
    if slide is not None and slide_image is not None:
        found, _ = detect_spots(slide_image, dark=True)
        if len(found) != slide.rows * slide.cols:
            raise CalibrationError(
                f"the slide image shows {len(found)} dots, the slide has "
                f"{slide.rows}×{slide.cols} = {slide.rows * slide.cols}"
            )
        cam_pts = _order_grid(found, slide.rows, slide.cols)
        chip_to_cam, cam_err = fit_homography(slide.points_um, cam_pts)
        camera_to_chip = np.linalg.inv(chip_to_cam)
    elif camera_um_per_px is not None and chip_centre_um is not None:
        c = float(camera_um_per_px)
        cx, cy = chip_centre_um
        camera_to_chip = np.array([[c, 0, cx - c * cw / 2], [0, c, cy - c * ch / 2], [0, 0, 1.0]])
        cam_err = 0.0
    else:
        raise ValueError(
            "calibrate_rig needs a chip reference: slide= and slide_image=, or "
            "camera_um_per_px= and chip_centre_um="
        )
    proj_pts = projector_dot_grid(projector.resolution, pitch_px)
    try:
        seen = []
        for img in dot_pattern_images(projector.resolution, proj_pts, dot_radius_px):
            projector.show(img)
            seen.append(_grab_image(camera, settle_frames))
    finally:
        projector.blank()
    cam_dots, index = decode_dot_pattern(seen, background, len(proj_pts))
    cam_to_proj, proj_err = fit_homography(cam_dots, proj_pts[index])
    chip_to_projector = cam_to_proj @ np.linalg.inv(camera_to_chip)
    return RigCalibration(
        camera_to_chip=camera_to_chip,
        chip_to_projector=chip_to_projector,
        camera_size=(cw, ch),
        projector_size=projector.resolution,
        camera_error_px=cam_err,
        projector_error_px=proj_err,
    )
