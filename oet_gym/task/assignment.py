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

import numba
import numpy as np
from scipy.optimize import linear_sum_assignment


def detour_length(offset: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Extra path length around a disc of ``radius`` at perpendicular ``offset`` (0 if clear)."""
    offset = np.abs(offset)
    ratio = np.clip(np.divide(offset, radius, out=np.ones_like(offset), where=radius > 0), 0.0, 1.0)
    extra = 2.0 * (radius * np.arccos(ratio) - np.sqrt(np.maximum(radius**2 - offset**2, 0.0)))
    return np.where(offset < radius, np.maximum(extra, 0.0), 0.0)


@numba.njit(cache=True)
def _detour(offset: float, radius: float) -> float:
    if offset >= radius or radius <= 0.0:
        return 0.0
    return max(
        0.0,
        2.0 * (radius * np.arccos(offset / radius) - np.sqrt(radius * radius - offset * offset)),
    )


@numba.njit(cache=True)
def eq2_cost_kernel(
    beads: np.ndarray,
    goals: np.ndarray,
    points: np.ndarray,
    radii: np.ndarray,
    n_beads: int,
    discount: float,
    obstacle_weight: float,
    pairs: np.ndarray,
    skipped: float,
) -> np.ndarray:
    """Compiled core of :func:`assignment_cost` (same arguments, arrays already stacked).

    ``points`` are the other beads (the first ``n_beads``) then the obstacles, ``radii``
    their ``(m, K + L)`` detour radii per moving bead, all float64 in cells.
    """
    m, g, k = beads.shape[0], goals.shape[0], points.shape[0]
    cost = np.empty((m, g))
    along = np.empty(k)
    extra = np.empty(k)
    for i in range(m):
        for j in range(g):
            if not pairs[i, j]:
                cost[i, j] = skipped
                continue
            d0 = goals[j, 0] - beads[i, 0]
            d1 = goals[j, 1] - beads[i, 1]
            cost[i, j] = abs(d0) + abs(d1)
            length2 = d0 * d0 + d1 * d1
            if length2 == 0.0:
                continue
            inv = 1.0 / length2
            n_block = 0
            for q in range(k):
                r0 = points[q, 0] - beads[i, 0]
                r1 = points[q, 1] - beads[i, 1]
                s = (r0 * d0 + r1 * d1) * inv
                off = abs(r0 * d1 - r1 * d0) * np.sqrt(inv)
                if s <= 0.0 or s >= 1.0 or off >= radii[i, q]:
                    continue
                if q < n_beads:
                    # insertion sort by position along the segment (few blockers)
                    e = _detour(off, radii[i, q])
                    p = n_block
                    while p > 0 and along[p - 1] > s:
                        along[p] = along[p - 1]
                        extra[p] = extra[p - 1]
                        p -= 1
                    along[p] = s
                    extra[p] = e
                    n_block += 1
                else:
                    cost[i, j] += obstacle_weight * _detour(off, radii[i, q])
            # the w-th bead along the segment (w = 1, 2, ...) weighs γ^w
            weight = discount
            for w in range(n_block):
                cost[i, j] += weight * extra[w]
                weight *= discount
    return cost


def assignment_cost(
    bead_cells: np.ndarray,
    goal_cells: np.ndarray,
    other_cells: np.ndarray,
    other_radii: np.ndarray,
    obstacle_cells: np.ndarray,
    obstacle_radii: np.ndarray,
    discount: float,
    obstacle_weight: float,
    pairs: np.ndarray | None = None,
    skipped: float = np.inf,
) -> np.ndarray:
    """The ``(m, g)`` cost matrix of eq. (2) (our reading, see the module docstring).

    A disc counts for a segment when its centre projects strictly inside the segment
    (0 < s < 1) and lies closer to the line than its radius.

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
        pairs: Optional ``(m, g)`` bool: compute only these entries...
        skipped: ...and give the others this value (default +inf: forbidden).
    """
    beads = np.asarray(bead_cells, dtype=np.float64).reshape(-1, 2)
    goals = np.asarray(goal_cells, dtype=np.float64).reshape(-1, 2)
    others = np.asarray(other_cells, dtype=np.float64).reshape(-1, 2)
    obstacles = np.asarray(obstacle_cells, dtype=np.float64).reshape(-1, 2)
    m = len(beads)
    radii = np.concatenate(
        [
            np.broadcast_to(np.asarray(other_radii, dtype=np.float64), (m, len(others))),
            np.broadcast_to(np.asarray(obstacle_radii, dtype=np.float64), (m, len(obstacles))),
        ],
        axis=1,
    )
    points = np.concatenate([others, obstacles])
    if pairs is None:
        pairs = np.ones((m, len(goals)), dtype=bool)
    return eq2_cost_kernel(
        beads,
        goals,
        points,
        np.ascontiguousarray(radii),
        len(others),
        float(discount),
        float(obstacle_weight),
        np.ascontiguousarray(pairs, dtype=np.bool_),
        float(skipped),
    )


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
