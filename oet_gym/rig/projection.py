"""Ring electrodes as projector images, and rings read back from such images.

:class:`RingRenderer` draws every switched-on trap as a lit annulus of its bead type's ring
geometry (``PhysicsConfig.ring_inner_radius`` / ``ring_outer_radius``) at projector
resolution through the calibration: each projector pixel is mapped to the chip once, so
rings are true circles on the chip whatever the projector's distortion, anti-aliased over
one projector pixel.

:func:`detect_rings` is the inverse (used by the simulated rig's chip, and to check a
projector image): the dark holes of the rings are found as connected components, and each
hole's edge is refined to a sub-pixel circle (:func:`oet_gym.rig.vision.refine_circles`).
"""

from __future__ import annotations

import numpy as np

from oet_gym.config import OETConfig
from oet_gym.rig.optics import RigCalibration
from oet_gym.rig.vision import refine_circles

__all__ = ["RingRenderer", "detect_rings"]


def _pixel_chip_maps(h_to_chip: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, ...]:
    """Chip µm ``(X, Y)`` of every pixel centre of an image of ``size = (W, H)``."""
    w, h = size
    xs = np.arange(w, dtype=np.float64) + 0.5
    ys = np.arange(h, dtype=np.float64) + 0.5
    den = h_to_chip[2, 0] * xs[None, :] + h_to_chip[2, 1] * ys[:, None] + h_to_chip[2, 2]
    x = (h_to_chip[0, 0] * xs[None, :] + h_to_chip[0, 1] * ys[:, None] + h_to_chip[0, 2]) / den
    y = (h_to_chip[1, 0] * xs[None, :] + h_to_chip[1, 1] * ys[:, None] + h_to_chip[1, 2]) / den
    return x.astype(np.float32), y.astype(np.float32)


class RingRenderer:
    """Projector images of ring electrodes.

    Args:
        config: The task config (bead types and ring geometry).
        calibration: Chip ↔ projector mapping (its ``projector_size`` is the image size).
    """

    def __init__(self, config: OETConfig, calibration: RigCalibration) -> None:
        self.calibration = calibration
        ph = config.physics
        self.inner_um = np.array([ph.ring_inner_radius(b) for b in config.bead_types])
        self.outer_um = np.array([ph.ring_outer_radius(b) for b in config.bead_types])
        self.size = calibration.projector_size
        self._x, self._y = _pixel_chip_maps(calibration.projector_to_chip, self.size)
        w, h = self.size
        self._coverage = np.zeros((h, w), dtype=np.float32)

    def render(
        self, positions_um: np.ndarray, types: np.ndarray, on: np.ndarray | None = None
    ) -> np.ndarray:
        """A ``(H, W)`` uint8 image with the rings of the switched-on traps lit (255).

        Args:
            positions_um: ``(N, 2)`` ring centres, chip µm.
            types: ``(N,)`` bead type of each ring.
            on: ``(N,)`` bool, rings to draw (default all).

        Raises:
            ValueError: on mismatched shapes or non-finite positions.
        """
        pos = np.asarray(positions_um, dtype=np.float64).reshape(-1, 2)
        types = np.asarray(types, dtype=np.int64).reshape(-1)
        if len(types) != len(pos) or not np.isfinite(pos).all():
            raise ValueError(
                f"ring positions must be finite (N, 2) with N = {len(types)} types, got {pos.shape}"
            )
        on = np.ones(len(pos), dtype=bool) if on is None else np.asarray(on, dtype=bool)
        cov = self._coverage
        cov[:] = 0.0
        cal = self.calibration
        h, w = cov.shape
        centres = cal.chip_to_projector_points(pos) if len(pos) else pos
        for i in np.flatnonzero(on):
            r_in, r_out = self.inner_um[types[i]], self.outer_um[types[i]]
            px_um = cal.projector_px_per_um(pos[i])
            reach = r_out * px_um * 1.05 + 2.0
            cx, cy = centres[i]
            x0, x1 = max(0, int(cx - reach)), min(w, int(cx + reach) + 1)
            y0, y1 = max(0, int(cy - reach)), min(h, int(cy + reach) + 1)
            if x0 >= x1 or y0 >= y1:
                continue
            d = np.hypot(self._x[y0:y1, x0:x1] - pos[i, 0], self._y[y0:y1, x0:x1] - pos[i, 1])
            aa = 1.0 / px_um  # one projector pixel, in µm
            ring = np.clip((r_out - d) / aa + 0.5, 0.0, 1.0) * np.clip(
                (d - r_in) / aa + 0.5, 0.0, 1.0
            )
            np.maximum(cov[y0:y1, x0:x1], ring, out=cov[y0:y1, x0:x1])
        return (cov * 255.0 + 0.5).astype(np.uint8)


def detect_rings(
    image: np.ndarray, calibration: RigCalibration, inner_radii_um: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Centres (chip µm) and inner radii (µm) of the rings in a projector image.

    A ring's hole is a dark (< 128) connected region enclosed by light that does not touch
    the image border, of a size between half the smallest and 1.4 × the largest inner
    radius; its inner edge is refined along rays to a sub-pixel circle.

    Raises:
        ValueError: on an image that is not ``(H, W)`` uint8 of the projector's size.
    """
    import cv2

    w, h = calibration.projector_size
    if not isinstance(image, np.ndarray) or image.shape != (h, w) or image.dtype != np.uint8:
        got = image.shape if isinstance(image, np.ndarray) else type(image).__name__
        raise ValueError(f"projector image must be ({h}, {w}) uint8, got {got}")
    radii = np.asarray(inner_radii_um, dtype=np.float64)
    bx, by, bw_lit, bh_lit = cv2.boundingRect((image >= 128).astype(np.uint8))
    if bw_lit == 0 or bh_lit == 0:
        return np.zeros((0, 2)), np.zeros(0)
    # only the lit part matters: crop it with a dark margin (the background touches it)
    ox, oy = max(0, bx - 2), max(0, by - 2)
    crop = image[oy : min(h, by + bh_lit + 2), ox : min(w, bx + bw_lit + 2)]
    dark = (crop < 128).astype(np.uint8)
    n, _labels, stats, cents = cv2.connectedComponentsWithStats(dark, connectivity=4)
    if n <= 1:
        return np.zeros((0, 2)), np.zeros(0)
    h, w = crop.shape
    x0, y0 = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
    bw, bh = stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]
    inner = (x0 > 0) & (y0 > 0) & (x0 + bw < w) & (y0 + bh < h)
    offset = np.array([ox, oy], dtype=np.float64)
    centre_um = calibration.projector_to_chip_points(cents + 0.5 + offset)
    px_um = np.array([calibration.projector_px_per_um(c) for c in centre_um])
    r_eq = np.sqrt(stats[:, cv2.CC_STAT_AREA] / np.pi) / px_um  # µm
    ok = inner & (r_eq >= 0.5 * radii.min()) & (r_eq <= 1.4 * radii.max())
    ok[0] = False
    idx = np.flatnonzero(ok)
    if not len(idx):
        return np.zeros((0, 2)), np.zeros(0)
    guess = cents[idx] + 0.5
    r_px = r_eq[idx] * px_um[idx]
    hi = np.maximum(1.4 * r_px, r_px + 3.0)
    c_px, rad_px, good, _ = refine_circles(
        crop.astype(np.float32), guess, np.full(len(idx), 0.3) * r_px, hi, n_rays=48
    )
    c_um = calibration.projector_to_chip_points(c_px[good] + offset)
    return c_um, rad_px[good] / px_um[idx][good]
