"""Grid discretisation: cells ↔ µm (DESIGN §3: cell (row, col) has its centre at
((col + 0.5)·cell_um, (row + 0.5)·cell_um); positions are (x, y))."""

from __future__ import annotations

import numpy as np


def cell_centres(cells: np.ndarray, cell_um: float) -> np.ndarray:
    """``(N, 2)`` (row, col) cells → ``(N, 2)`` (x, y) centres in µm."""
    cells = np.asarray(cells)
    return np.stack([(cells[..., 1] + 0.5) * cell_um, (cells[..., 0] + 0.5) * cell_um], axis=-1)


def positions_to_cells(positions: np.ndarray, cell_um: float, grid_shape: tuple[int, int]) -> np.ndarray:
    """``(N, 2)`` (x, y) µm → ``(N, 2)`` (row, col) cells, clipped to the grid."""
    positions = np.asarray(positions, dtype=np.float64)
    rows = np.clip(np.floor(positions[..., 1] / cell_um), 0, grid_shape[0] - 1)
    cols = np.clip(np.floor(positions[..., 0] / cell_um), 0, grid_shape[1] - 1)
    return np.stack([rows, cols], axis=-1).astype(np.int64)


def in_bounds(cells: np.ndarray, grid_shape: tuple[int, int]) -> np.ndarray:
    """Bool mask of cells inside the grid."""
    cells = np.asarray(cells)
    return (
        (cells[..., 0] >= 0)
        & (cells[..., 0] < grid_shape[0])
        & (cells[..., 1] >= 0)
        & (cells[..., 1] < grid_shape[1])
    )


def disc_cells_mask(
    centres_um: np.ndarray, radii_um: np.ndarray, cell_um: float, grid_shape: tuple[int, int]
) -> np.ndarray:
    """``(H, W)`` bool: cells whose centre lies strictly inside any of the given discs."""
    rows, cols = grid_shape
    mask = np.zeros(grid_shape, dtype=bool)
    centres_um = np.asarray(centres_um, dtype=np.float64).reshape(-1, 2)
    radii_um = np.asarray(radii_um, dtype=np.float64).reshape(-1)
    for (x, y), r in zip(centres_um, radii_um, strict=True):
        c0 = max(0, int(np.floor((x - r) / cell_um)))
        c1 = min(cols, int(np.ceil((x + r) / cell_um)) + 1)
        r0 = max(0, int(np.floor((y - r) / cell_um)))
        r1 = min(rows, int(np.ceil((y + r) / cell_um)) + 1)
        if c0 >= c1 or r0 >= r1:
            continue
        yy = (np.arange(r0, r1) + 0.5) * cell_um
        xx = (np.arange(c0, c1) + 0.5) * cell_um
        inside = (yy[:, None] - y) ** 2 + (xx[None, :] - x) ** 2 < r * r
        mask[r0:r1, c0:c1] |= inside
    return mask


def wall_margin_mask(bead_radius_um: float, cell_um: float, grid_shape: tuple[int, int]) -> np.ndarray:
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
