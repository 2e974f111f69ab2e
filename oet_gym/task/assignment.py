"""Periodic Kuhn–Munkres goal assignment within each bead type (the paper's Sec. III-B).

The cost of sending bead i to goal j is our reading of the paper's eq. (2):

    E_ij = D_ij + Σ_w γ^w · detour(L_w, R_w) + λ · Σ_k detour(L_k, R_k)

with D_ij the Manhattan distance in cells, the first sum over the other beads whose disc of
radius R_w (the safe distance to the moving bead's type) cuts the straight segment from
bead i to goal j, ranked w = 1, 2, … by their position along the segment, and the second
over impurities, free beads and static obstacles (radius inflated by the bead's). The
printed eq. (2) adds an angle to lengths; we implement its geometric meaning: the extra
length of going around a disc of radius R whose centre is at perpendicular offset L < R
from the segment, along the minor arc instead of the chord,

    detour(L, R) = 2·(R·acos(L/R) − √(R² − L²)),

which is R(π − 2) for a disc centred on the line and 0 for a tangent one. All lengths are in
cells. The assignment itself is :func:`scipy.optimize.linear_sum_assignment` (the
Hungarian / Kuhn–Munkres method), which is permutation-equivariant up to ties.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment


def detour_length(offset: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Extra path length around a disc of ``radius`` at perpendicular ``offset`` (0 if clear)."""
    offset = np.abs(offset)
    ratio = np.clip(np.divide(offset, radius, out=np.ones_like(offset), where=radius > 0), 0.0, 1.0)
    extra = 2.0 * (radius * np.arccos(ratio) - np.sqrt(np.maximum(radius**2 - offset**2, 0.0)))
    return np.where(offset < radius, np.maximum(extra, 0.0), 0.0)


def _segment_offsets(
    starts: np.ndarray, ends: np.ndarray, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """For segments starts[i]→ends[j] and points k: (position along, perpendicular offset).

    Shapes: starts (m, 2), ends (g, 2), points (K, 2) → two (m, g, K) arrays; the position is
    the projection parameter s (0 at the start, 1 at the end). Degenerate segments (start =
    end) get s = 0, so nothing blocks them.
    """
    d0 = ends[None, :, 0] - starts[:, None, 0]  # (m, g)
    d1 = ends[None, :, 1] - starts[:, None, 1]
    r0 = (points[None, :, 0] - starts[:, None, 0])[:, None, :]  # (m, 1, K)
    r1 = (points[None, :, 1] - starts[:, None, 1])[:, None, :]
    length2 = d0 * d0 + d1 * d1
    inv_len2 = np.divide(1.0, length2, out=np.zeros_like(length2), where=length2 > 0)[:, :, None]
    s = (r0 * d0[:, :, None] + r1 * d1[:, :, None]) * inv_len2
    offset = np.abs(r0 * d1[:, :, None] - r1 * d0[:, :, None]) * np.sqrt(inv_len2)
    return s, offset


def assignment_cost(
    bead_cells: np.ndarray,
    goal_cells: np.ndarray,
    other_cells: np.ndarray,
    other_radii: np.ndarray,
    obstacle_cells: np.ndarray,
    obstacle_radii: np.ndarray,
    discount: float,
    obstacle_weight: float,
) -> np.ndarray:
    """The ``(m, g)`` cost matrix of eq. (2) (our reading, see the module docstring).

    Args:
        bead_cells: ``(m, 2)`` positions of the beads to assign, in cells (row, col; may be
            fractional).
        goal_cells: ``(g, 2)`` free goals of their type, in cells.
        other_cells: ``(K, 2)`` other beads (any type), in cells.
        other_radii: ``(K,)`` or per bead ``(m, K)`` detour radius R_sys of each other bead,
            in cells.
        obstacle_cells: ``(L, 2)`` impurities, free beads and obstacles, in cells.
        obstacle_radii: ``(L,)`` or ``(m, L)`` their detour radii, in cells.
        discount: γ, the weight of the w-th bead on the line is γ^w.
        obstacle_weight: λ.
    """
    bead_cells = np.asarray(bead_cells, dtype=np.float64).reshape(-1, 2)
    goal_cells = np.asarray(goal_cells, dtype=np.float64).reshape(-1, 2)
    m, g = len(bead_cells), len(goal_cells)
    cost = np.abs(bead_cells[:, None, :] - goal_cells[None, :, :]).sum(-1)
    other_cells = np.asarray(other_cells, dtype=np.float64).reshape(-1, 2)
    obstacle_cells = np.asarray(obstacle_cells, dtype=np.float64).reshape(-1, 2)
    n_beads = len(other_cells)
    if not m or not g or not (n_beads + len(obstacle_cells)):
        return cost
    points = np.concatenate([other_cells, obstacle_cells])
    radii = np.concatenate(
        [
            np.broadcast_to(np.asarray(other_radii, dtype=np.float64), (m, n_beads)),
            np.broadcast_to(np.asarray(obstacle_radii, dtype=np.float64), (m, len(obstacle_cells))),
        ],
        axis=1,
    )
    s, off = _segment_offsets(bead_cells, goal_cells, points)
    # Only the few (bead, goal, disc) triples whose disc cuts the segment cost anything.
    bi, gi, ki = np.nonzero((s > 0.0) & (s < 1.0) & (off < radii[:, None, :]))
    if not len(bi):
        return cost
    extra = detour_length(off[bi, gi, ki], radii[bi, ki])
    weight = np.full(len(bi), float(obstacle_weight))
    is_bead = ki < n_beads
    if is_bead.any():
        # rank w = 1, 2, ... of each blocking bead along its segment -> weight γ^w
        sel = np.flatnonzero(is_bead)
        order = sel[np.lexsort((s[bi[sel], gi[sel], ki[sel]], gi[sel], bi[sel]))]
        seg = bi[order] * g + gi[order]
        first = np.r_[True, seg[1:] != seg[:-1]]
        start = np.flatnonzero(first)
        rank = np.arange(len(order)) - np.repeat(start, np.diff(np.r_[start, len(order)])) + 1
        weight[order] = float(discount) ** rank
    np.add.at(cost, (bi, gi), weight * extra)
    return cost


def assign_goals(cost: np.ndarray) -> np.ndarray:
    """Optimal assignment for a ``(m, g)`` cost, ``m <= g``: goal index for each bead.

    Raises:
        ValueError: if there are fewer goals than beads.
    """
    m, g = cost.shape
    if m > g:
        raise ValueError(f"cannot assign {m} beads to {g} free goals of their type")
    if m == 0:
        return np.zeros(0, dtype=np.int64)
    rows, cols = linear_sum_assignment(cost)
    out = np.empty(m, dtype=np.int64)
    out[rows] = cols
    return out
