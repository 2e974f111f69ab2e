"""Grid discretisation: cells ↔ µm.

DESIGN §3: cell (row, col) has its centre at ((col + 0.5)·cell_um, (row + 0.5)·cell_um);
positions are (x, y).
"""

from __future__ import annotations

import numpy as np


def cell_centres(cells: np.ndarray, cell_um: float) -> np.ndarray:
    """``(N, 2)`` (row, col) cells → ``(N, 2)`` (x, y) centres in µm."""
    return (np.asarray(cells)[..., ::-1] + 0.5) * cell_um


def positions_to_cells(
    positions: np.ndarray, cell_um: float, grid_shape: tuple[int, int]
) -> np.ndarray:
    """``(N, 2)`` (x, y) µm → ``(N, 2)`` (row, col) cells, clipped to the grid."""
    positions = np.asarray(positions, dtype=np.float64)
    rows = np.clip(np.floor(positions[..., 1] / cell_um), 0, grid_shape[0] - 1)
    cols = np.clip(np.floor(positions[..., 0] / cell_um), 0, grid_shape[1] - 1)
    return np.stack([rows, cols], axis=-1).astype(np.int64)


def inflated_disc_masks(
    centres_um: np.ndarray,
    radii_um: np.ndarray,
    inflation_um: np.ndarray,
    cell_um: float,
    grid_shape: tuple[int, int],
) -> np.ndarray:
    """``(T, H, W)`` bool: cells whose centre is inside a disc grown by ``inflation_um[t]``.

    Vectorised over discs and types (a small window around each disc).
    """
    rows, cols = grid_shape
    inflation_um = np.asarray(inflation_um, dtype=np.float64).reshape(-1)
    n_t = len(inflation_um)
    mask = np.zeros(n_t * rows * cols, dtype=bool)
    centres_um = np.asarray(centres_um, dtype=np.float64).reshape(-1, 2)
    radii_um = np.asarray(radii_um, dtype=np.float64).reshape(-1)
    if not len(radii_um):
        return mask.reshape(n_t, rows, cols)
    grown = radii_um[None, :] + inflation_um[:, None]  # (T, K)
    # Candidate cells: a square window around every disc, all discs and types at once.
    reach = int(np.ceil(grown.max() / cell_um)) + 1
    span = np.arange(-reach, reach + 1)
    rr = np.floor(centres_um[:, 1] / cell_um).astype(np.int64)[:, None, None] + span[None, :, None]
    cc = np.floor(centres_um[:, 0] / cell_um).astype(np.int64)[:, None, None] + span[None, None, :]
    dy = (rr + 0.5) * cell_um - centres_um[:, 1, None, None]
    dx = (cc + 0.5) * cell_um - centres_um[:, 0, None, None]
    d2 = dx * dx + dy * dy  # (K, S, S)
    ok = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
    inside = (d2[None] < (grown * grown)[:, :, None, None]) & ok[None]  # (T, K, S, S)
    flat = (rr * cols + cc)[None] + (np.arange(n_t) * rows * cols)[:, None, None, None]
    mask[np.broadcast_to(flat, inside.shape)[inside]] = True
    return mask.reshape(n_t, rows, cols)


def wall_margin_mask(
    bead_radius_um: float, cell_um: float, grid_shape: tuple[int, int]
) -> np.ndarray:
    """``(H, W)`` bool: cells whose centre is closer to the workspace edge than the bead radius.

    A trap there would push its bead into the chamber wall.
    """
    rows, cols = grid_shape
    yc = (np.arange(rows) + 0.5) * cell_um
    xc = (np.arange(cols) + 0.5) * cell_um
    h, w = rows * cell_um, cols * cell_um
    bad_r = (yc < bead_radius_um) | (h - yc < bead_radius_um)
    bad_c = (xc < bead_radius_um) | (w - xc < bead_radius_um)
    return bad_r[:, None] | bad_c[None, :]
