"""Bead detection and tracking in camera frames (the paper's Sec. III-E pipeline).

1. grayscale → denoise (Gaussian blur);
2. Hough circle detection (``cv2.HoughCircles``, ``HOUGH_GRADIENT``) over the radius range
   of all bead types;
3. sub-pixel refinement: along rays from each candidate centre the first strong
   dark → bright step (the bead's edge against its halo) is located to a fraction of a
   pixel, and a circle is fitted to those edge points by least squares with outlier rays
   rejected (:func:`refine_circles`);
4. bead type from the refined radius (nearest type within a tolerance);
5. identity tracking frame to frame: Kuhn–Munkres assignment
   (``scipy.optimize.linear_sum_assignment``) of detections to tracks of the same type,
   gated by distance from the predicted positions (:class:`BeadTracker`);
6. impurities: dark blobs that are not beads, as discs for the occupancy map
   (:func:`detect_impurities`).

Positions come out in chip µm through the :class:`~oet_gym.rig.optics.RigCalibration`.
Pixel convention: pixel ``(row i, col j)`` covers ``[j, j+1] × [i, i+1]``; its centre is
``(j + 0.5, i + 0.5)`` (OpenCV's integer coordinates are pixel centres: shifted by 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import linear_sum_assignment

from oet_gym.rig.devices import check_frame

if TYPE_CHECKING:
    from oet_gym.rig.optics import RigCalibration

__all__ = [
    "BeadTracker",
    "Detections",
    "TrackUpdate",
    "VisionConfig",
    "detect_beads",
    "detect_impurities",
    "refine_circles",
    "to_gray",
]


@dataclass(frozen=True)
class VisionConfig:
    """Parameters of detection and tracking.

    Attributes:
        blur_sigma_px: Denoising Gaussian, px.
        hough_param1: Upper Canny threshold of ``cv2.HoughCircles``.
        hough_param2: Accumulator threshold of ``cv2.HoughCircles`` (lower: more candidates).
        min_dist_factor: Minimum distance between Hough candidates, × the smallest bead
            radius (small: overlapping candidates are resolved after refinement).
        radius_tolerance: A detection is of a type when its radius is within this fraction
            of the type's radius (also the Hough search range).
        n_rays: Rays per circle in the sub-pixel refinement.
        core_darkness: A bead's core is darker than this × the local mean brightness (an
            empty ring, seen by the camera, is not).
        gate_um: Largest distance from a track's predicted position to its detection.
        impurity_contrast: A pixel is dark when below ``1 − this`` of the local background.
        impurity_min_radius_um: Smaller dark blobs are ignored (noise).
    """

    blur_sigma_px: float = 1.0
    hough_param1: float = 60.0
    hough_param2: float = 14.0
    min_dist_factor: float = 0.5
    radius_tolerance: float = 0.2
    n_rays: int = 36
    core_darkness: float = 0.7
    gate_um: float = 6.0
    impurity_contrast: float = 0.15
    impurity_min_radius_um: float = 0.8

    def __post_init__(self) -> None:
        checks = {
            "blur_sigma_px": (0.0, 10.0),
            "hough_param1": (1.0, 1000.0),
            "hough_param2": (1.0, 1000.0),
            "min_dist_factor": (0.1, 5.0),
            "radius_tolerance": (0.01, 0.5),
            "core_darkness": (0.05, 1.0),
            "gate_um": (0.1, 1000.0),
            "impurity_contrast": (0.01, 0.9),
            "impurity_min_radius_um": (0.0, 100.0),
        }
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            if not (isinstance(v, int | float) and lo <= v <= hi):
                raise ValueError(f"VisionConfig.{name} must lie in [{lo}, {hi}], got {v!r}")
        if not (isinstance(self.n_rays, int) and 8 <= self.n_rays <= 360):
            raise ValueError(f"VisionConfig.n_rays must be an int in [8, 360], got {self.n_rays}")


@dataclass(frozen=True)
class Detections:
    """Beads found in one frame.

    Attributes:
        centres_px: ``(M, 2)`` camera pixels.
        radii_px: ``(M,)`` camera pixels.
        positions_um: ``(M, 2)`` chip µm.
        radii_um: ``(M,)`` µm.
        types: ``(M,)`` bead type index.
    """

    centres_px: np.ndarray
    radii_px: np.ndarray
    positions_um: np.ndarray
    radii_um: np.ndarray
    types: np.ndarray

    def __len__(self) -> int:
        return len(self.types)


def to_gray(image: np.ndarray) -> np.ndarray:
    """A valid camera frame (:func:`~oet_gym.rig.devices.check_frame`) as uint8 grayscale."""
    import cv2

    img = check_frame(image)
    if img.ndim == 3:
        img = img[..., 0] if img.shape[2] == 1 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    return np.ascontiguousarray(img)


def refine_circles(
    image: np.ndarray,
    centres: np.ndarray,
    r_lo: np.ndarray,
    r_hi: np.ndarray,
    *,
    n_rays: int = 36,
    samples: int = 48,
    min_rays: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sub-pixel circles from the first strong dark → bright step along rays.

    Along ``n_rays`` rays from each centre, between radii ``r_lo`` and ``r_hi``, the
    profile's first local gradient maximum above half the ray's largest is the edge
    (refined by a parabola through its neighbours); a circle is fitted to the edge points
    by linear least squares (Kåsa), rays farther than ``max(1 px, 3 × median residual)``
    from it dropped and the circle refitted.

    Args:
        image: ``(H, W)`` float32 image.
        centres: ``(M, 2)`` initial centres, px.
        r_lo: ``(M,)`` smallest edge radius to search, px.
        r_hi: ``(M,)`` largest.
        n_rays: Rays per circle.
        samples: Profile samples per ray.
        min_rays: Fraction of rays that must agree for the circle to count.

    Returns:
        Refined ``(M, 2)`` centres, ``(M,)`` radii, ``(M,)`` bool: the fit is valid, and
        ``(M,)`` scores: the fraction of agreeing rays / (1 + their mean residual in px).
    """
    import cv2

    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    m = len(c)
    if m == 0:
        return c.copy(), np.zeros(0), np.zeros(0, dtype=bool), np.zeros(0)
    theta = np.linspace(0.0, 2.0 * np.pi, n_rays, endpoint=False)
    t = np.linspace(0.0, 1.0, samples)
    lo = np.asarray(r_lo, dtype=np.float64).reshape(m, 1, 1)
    hi = np.asarray(r_hi, dtype=np.float64).reshape(m, 1, 1)
    rad = lo + (hi - lo) * t[None, None, :]  # (M, 1, S)
    cos, sin = np.cos(theta)[None, :, None], np.sin(theta)[None, :, None]
    xs = c[:, 0, None, None] + rad * cos
    ys = c[:, 1, None, None] + rad * sin
    prof = cv2.remap(
        image,
        (xs - 0.5).astype(np.float32).reshape(m * n_rays, samples),
        (ys - 0.5).astype(np.float32).reshape(m * n_rays, samples),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    ).reshape(m, n_rays, samples)
    g = np.diff(prof, axis=2)  # gradient between samples s and s + 1
    gmax = g.max(axis=2, keepdims=True)
    pad = np.pad(g, ((0, 0), (0, 0), (1, 1)), mode="edge")
    peak = (g >= 0.5 * gmax) & (g >= pad[..., :-2]) & (g >= pad[..., 2:]) & (gmax > 0)
    first = np.argmax(peak, axis=2)  # (M, K)
    has = peak.any(axis=2)
    k0 = np.clip(first - 1, 0, g.shape[2] - 1)
    k2 = np.clip(first + 1, 0, g.shape[2] - 1)
    take = lambda k: np.take_along_axis(g, k[..., None], axis=2)[..., 0]  # noqa: E731
    y0, y1, y2 = take(k0), take(first), take(k2)
    den = y0 - 2 * y1 + y2
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(np.abs(den) > 1e-9, 0.5 * (y0 - y2) / den, 0.0)
    off = np.clip(off, -0.5, 0.5)
    # g[s] lies between samples s and s + 1: its position is s + 0.5 (+ sub-sample offset)
    step = (hi - lo)[..., 0] / (samples - 1)  # (M, 1)
    r_edge = lo[..., 0] + (first + 0.5 + off) * step  # (M, K)
    ex = c[:, 0, None] + r_edge * np.cos(theta)[None, :]
    ey = c[:, 1, None] + r_edge * np.sin(theta)[None, :]
    w = has.astype(np.float64)
    # also drop rays whose step is much weaker than the circle's typical step
    strength = gmax[..., 0]
    med = np.median(np.where(has, strength, np.nan), axis=1, keepdims=True)
    w *= strength >= 0.35 * np.nan_to_num(med, nan=0.0)
    out_c, out_r = c.copy(), np.zeros(m)
    for _ in range(3):
        cx, cy, r = _kasa(ex, ey, w)
        res = np.abs(np.hypot(ex - cx[:, None], ey - cy[:, None]) - r[:, None])
        masked = np.where(w > 0, res, np.nan)
        with np.errstate(all="ignore"):
            mres = np.nan_to_num(
                np.sort(masked, axis=1)[np.arange(m), (w > 0).sum(1) // 2], nan=np.inf
            )
        w = w * (res <= np.maximum(1.0, 3.0 * mres)[:, None])
        out_c, out_r = np.column_stack([cx, cy]), r
    inliers = w.sum(axis=1)
    ok = (inliers >= min_rays * n_rays) & np.isfinite(out_r)
    ok &= np.hypot(*(out_c - c).T) < np.asarray(r_hi).reshape(-1)
    with np.errstate(all="ignore"):
        mean_res = (res * w).sum(axis=1) / np.maximum(inliers, 1)
    score = inliers / n_rays / (1.0 + mean_res)
    return out_c, out_r, ok, score


def _kasa(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, ...]:
    """Weighted algebraic circle fit x² + y² = a·x + b·y + c per row."""
    ox, oy = x.mean(axis=1, keepdims=True), y.mean(axis=1, keepdims=True)
    u, v = x - ox, y - oy
    a = np.stack([u, v, np.ones_like(u)], axis=2) * w[..., None]  # (M, K, 3)
    b = (u * u + v * v) * w
    ata = np.einsum("mki,mkj->mij", a, a) + 1e-9 * np.eye(3)
    atb = np.einsum("mki,mk->mi", a, b)
    sol = np.linalg.solve(ata, atb[..., None])[..., 0]
    cx, cy = sol[:, 0] / 2, sol[:, 1] / 2
    r = np.sqrt(np.maximum(sol[:, 2] + cx * cx + cy * cy, 0.0))
    return cx + ox[:, 0], cy + oy[:, 0], r


def detect_beads(
    image: np.ndarray,
    calibration: RigCalibration,
    type_radii_um: np.ndarray,
    config: VisionConfig | None = None,
) -> Detections:
    """Detect the beads in a camera frame (the pipeline of the module docstring).

    Args:
        image: A camera frame (``(H, W)`` or ``(H, W, 3)``, uint8 or uint16).
        calibration: Camera ↔ chip mapping (its ``camera_size`` must match the frame).
        type_radii_um: ``(T,)`` radius of each bead type, µm.
        config: Detection parameters.

    Raises:
        ValueError: on a frame of the wrong type, dtype or size.
    """
    import cv2

    cfg = VisionConfig() if config is None else config
    gray = to_gray(image)
    w, h = calibration.camera_size
    if gray.shape != (h, w):
        raise ValueError(
            f"camera frame is {gray.shape[1]}×{gray.shape[0]} px but the calibration is for "
            f"{w}×{h} px"
        )
    radii = np.asarray(type_radii_um, dtype=np.float64)
    scale = calibration.camera_um_per_px()  # µm per px
    tol = cfg.radius_tolerance
    r_min = radii.min() * (1 - tol) / scale
    r_max = radii.max() * (1 + tol) / scale
    blurred = cv2.GaussianBlur(gray, (0, 0), cfg.blur_sigma_px) if cfg.blur_sigma_px else gray
    found = cv2.HoughCircles(
        blurred,
        cv2.HOUGH_GRADIENT,
        dp=1,
        minDist=max(2.0, cfg.min_dist_factor * radii.min() / scale),
        param1=cfg.hough_param1,
        param2=cfg.hough_param2,
        minRadius=max(1, int(np.floor(r_min))),
        maxRadius=int(np.ceil(r_max)),
    )
    empty = Detections(
        np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=np.int64)
    )
    if found is None:
        return empty
    cand = found[0, :, :2].astype(np.float64) + 0.5  # OpenCV pixel centres → our convention
    fimg = blurred.astype(np.float32)
    n = len(cand)
    # two passes: the second starts from the first's centres (Hough's may be off-centre)
    centres = cand
    for _ in range(2):
        centres, rad_px, ok, score = refine_circles(
            fimg,
            centres,
            np.full(n, 0.55 * r_min),
            np.full(n, 1.25 * r_max),
            n_rays=cfg.n_rays,
            min_rays=0.7,
        )
        centres = np.where(ok[:, None], centres, cand)
    # a bead is dark inside (an empty ring or a halo is not): its core against the local mean
    local = cv2.blur(fimg, (61, 61))
    hh, ww = fimg.shape
    core = np.zeros(n)
    for dx, dy in ((0.0, 0.0), (0.3, 0.0), (-0.3, 0.0), (0.0, 0.3), (0.0, -0.3)):
        ix = np.clip((centres[:, 0] + dx * rad_px).astype(int), 0, ww - 1)
        iy = np.clip((centres[:, 1] + dy * rad_px).astype(int), 0, hh - 1)
        core += fimg[iy, ix] / 5.0
    cx = np.clip(centres[:, 0].astype(int), 0, ww - 1)
    cy = np.clip(centres[:, 1].astype(int), 0, hh - 1)
    ok &= core < cfg.core_darkness * local[cy, cx]
    if not ok.any():
        return empty
    # beads do not overlap: of overlapping circles keep the best fitted
    order = np.flatnonzero(ok)[np.argsort(-score[ok], kind="stable")]
    kept: list[int] = []
    for i in order.tolist():
        if all(np.hypot(*(centres[i] - centres[j])) >= 0.9 * (rad_px[i] + rad_px[j]) for j in kept):
            kept.append(i)
    kept.sort()
    centres, rad_px = centres[kept], rad_px[kept]
    pos = calibration.camera_to_chip_points(centres)
    rad_um = rad_px * np.array([calibration.camera_um_per_px(p) for p in pos])
    rel = np.abs(rad_um[:, None] - radii[None, :]) / radii[None, :]
    types = np.argmin(rel, axis=1)
    keep = rel[np.arange(len(types)), types] <= tol
    return Detections(centres[keep], rad_px[keep], pos[keep], rad_um[keep], types[keep])


def detect_impurities(
    image: np.ndarray,
    calibration: RigCalibration,
    beads_um: np.ndarray,
    bead_radii_um: np.ndarray,
    config: VisionConfig | None = None,
) -> np.ndarray:
    """Dark blobs that are not beads, as ``(K, 3)`` discs ``(x, y, radius)`` in chip µm.

    The frame is divided by its local background (a wide median), pixels darker than
    ``1 − impurity_contrast`` of it are dark, the discs of the known beads (1.6 × their
    radius, with their halo) are removed, and each remaining connected blob becomes a disc
    of its area's equivalent radius at its centroid.
    """
    import cv2

    cfg = VisionConfig() if config is None else config
    gray = to_gray(image)
    scale = calibration.camera_um_per_px()
    k = max(3, round(30.0 / scale) | 1)
    bg = cv2.medianBlur(gray, min(k, 255)).astype(np.float32)
    blurred = cv2.GaussianBlur(gray, (0, 0), cfg.blur_sigma_px).astype(np.float32)
    dark = (blurred < (1.0 - cfg.impurity_contrast) * np.maximum(bg, 1.0)).astype(np.uint8)
    centres = calibration.chip_to_camera_points(np.asarray(beads_um, dtype=np.float64))
    radii = np.asarray(bead_radii_um, dtype=np.float64).reshape(-1)
    for (x, y), r in zip(centres.reshape(-1, 2), radii, strict=True):
        cv2.circle(dark, (round(x - 0.5), round(y - 0.5)), int(1.6 * r / scale + 2), 0, -1)
    n, _, stats, cents = cv2.connectedComponentsWithStats(dark, connectivity=8)
    if n <= 1:
        return np.zeros((0, 3))
    area = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
    r_um = np.sqrt(area / np.pi) * scale
    keep = r_um >= cfg.impurity_min_radius_um
    if not keep.any():
        return np.zeros((0, 3))
    pos = calibration.camera_to_chip_points(cents[1:][keep] + 0.5)
    return np.column_stack([pos, r_um[keep]])


@dataclass(frozen=True)
class TrackUpdate:
    """What one :meth:`BeadTracker.update` saw.

    Attributes:
        positions_um: ``(N, 2)`` track positions after the update (held where missed).
        detected: ``(N,)`` bool, the track was matched to a detection this frame.
        missed_frames: ``(N,)`` consecutive frames without a match.
        spurious: Indices (into the detections) that matched no track.
    """

    positions_um: np.ndarray
    detected: np.ndarray
    missed_frames: np.ndarray
    spurious: np.ndarray


class BeadTracker:
    """Identity tracking of ``N`` beads of known types from frame to frame.

    Each frame, detections are assigned to tracks of the same type by Kuhn–Munkres on the
    distance from each track's predicted position (its last position plus the motion of
    its trap since then, when given, else its last velocity), pairs farther than
    ``gate_um`` forbidden. Unmatched tracks keep their prediction and count missed frames;
    unmatched detections are reported as spurious.

    Args:
        positions_um: ``(N, 2)`` initial positions.
        types: ``(N,)`` type indices.
        gate_um: The gate.
    """

    def __init__(self, positions_um: np.ndarray, types: np.ndarray, gate_um: float = 6.0) -> None:
        self.positions = np.array(positions_um, dtype=np.float64).reshape(-1, 2)
        self.types = np.asarray(types, dtype=np.int64).reshape(-1)
        if len(self.types) != len(self.positions):
            raise ValueError(
                f"{len(self.positions)} positions but {len(self.types)} types for the tracker"
            )
        self.gate_um = float(gate_um)
        self.velocity = np.zeros_like(self.positions)
        self.missed = np.zeros(len(self.types), dtype=np.int64)
        self.active = np.ones(len(self.types), dtype=bool)

    def predict(self, motion_um: np.ndarray | None = None) -> np.ndarray:
        """Predicted positions: last + ``motion_um`` (e.g. the traps' motion) or + velocity."""
        step = self.velocity if motion_um is None else np.asarray(motion_um, dtype=np.float64)
        return self.positions + step

    def update(self, detections: Detections, motion_um: np.ndarray | None = None) -> TrackUpdate:
        """Assign ``detections`` to the tracks; see the class docstring."""
        pred = self.predict(motion_um)
        n, m = len(self.types), len(detections)
        detected = np.zeros(n, dtype=bool)
        used = np.zeros(m, dtype=bool)
        new = pred.copy()
        if n and m:
            d = np.hypot(
                *(pred[:, None, :] - detections.positions_um[None, :, :]).transpose(2, 0, 1)
            )
            allowed = (
                (self.types[:, None] == detections.types[None, :])
                & (d <= self.gate_um)
                & self.active[:, None]
            )
            big = 1e6
            cost = np.where(allowed, d, big)
            rows, cols = linear_sum_assignment(cost)
            good = allowed[rows, cols]
            rows, cols = rows[good], cols[good]
            new[rows] = detections.positions_um[cols]
            detected[rows] = True
            used[cols] = True
        self.velocity = np.where(detected[:, None], new - self.positions, self.velocity)
        self.positions = new
        self.missed = np.where(detected, 0, self.missed + 1)
        self.missed[~self.active] = 0
        return TrackUpdate(
            positions_um=new.copy(),
            detected=detected,
            missed_frames=self.missed.copy(),
            spurious=np.flatnonzero(~used),
        )
