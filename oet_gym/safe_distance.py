"""Interaction-safe distances r_s[i][j] and the one conflict predicate.

Two traps (ring electrodes) of bead types i and j conflict when their centres are closer
than ``r_s[i][j]`` (the paper's V-V distance at the boundary moment of escape, Sec. II-B).
The env, the planners and the shields all call :func:`traps_conflict` /
:func:`conflict_pairs`; nothing else in the package decides a conflict.

The table comes from :func:`oet_gym.calibrate_safe_distances` (the paper's Fig. 2
experiment, in simulation). The package ships the table it produced, with the exact
command, in ``oet_gym/data/safe_distances.json``.
"""

from __future__ import annotations

import json
import math
from functools import cache
from importlib import resources
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from oet_gym.config import OETConfig

__all__ = [
    "conflict_pairs",
    "footprint_offsets",
    "geometric_safe_distances",
    "load_shipped_table",
    "min_distance_during_moves",
    "resolve_safe_distances",
    "traps_conflict",
]

#: Extra margin of the geometric estimate, µm.
GEOMETRIC_EDGE_MARGIN_UM = 2.0


@cache
def load_shipped_table() -> dict[str, Any]:
    """The shipped calibration record (``oet_gym/data/safe_distances.json``), or {} if absent."""
    try:
        text = resources.files("oet_gym").joinpath("data/safe_distances.json").read_text("utf-8")
    except FileNotFoundError:
        return {}
    return json.loads(text)


def pair_key(a: str, b: str) -> str:
    """Order-independent key of a pair of type names, e.g. ``"ps10-ps20"``."""
    return "-".join(sorted((a, b)))


def geometric_safe_distances(config: OETConfig) -> np.ndarray:
    """Ring-geometry estimate d(i, j) = max(r_out,j + r_i, r_out,i + r_j) + margin, µm.

    The distance at which one bead's edge would touch the other's lit outer edge.
    """
    ph = config.physics
    n = config.n_types
    table = np.zeros((n, n))
    for i, a in enumerate(config.bead_types):
        for j, b in enumerate(config.bead_types):
            table[i, j] = (
                max(ph.ring_outer_radius(b) + a.radius_um, ph.ring_outer_radius(a) + b.radius_um)
                + GEOMETRIC_EDGE_MARGIN_UM
            )
    return table


def resolve_safe_distances(config: OETConfig) -> np.ndarray:
    """The ``(n_types, n_types)`` safe-distance table of a config, in µm (read-only).

    Raises:
        ValueError: if ``"calibrated"`` is asked for a bead type pair that the shipped
            table does not cover (run ``oet calibrate`` or give the table explicitly).
    """
    spec = config.safe_distances
    if spec == "geometric":
        table = geometric_safe_distances(config)
    elif spec == "calibrated":
        record = load_shipped_table()
        pairs = record.get("safe_distances_um", {})
        n = config.n_types
        table = np.zeros((n, n))
        for i, a in enumerate(config.bead_types):
            for j, b in enumerate(config.bead_types):
                key = pair_key(a.name, b.name)
                if key not in pairs:
                    raise ValueError(
                        f"safe_distances='calibrated' has no entry for the type pair {key!r} "
                        f"(shipped pairs: {sorted(pairs)}); run `oet calibrate` for these bead "
                        "types, pass an explicit table, or use safe_distances='geometric'"
                    )
                table[i, j] = float(pairs[key])
    else:
        table = np.asarray(spec, dtype=np.float64)
    table.setflags(write=False)
    return table


def traps_conflict(p: np.ndarray, q: np.ndarray, safe_distance: float) -> bool:
    """The conflict predicate: traps at ``p`` and ``q`` (µm) closer than ``safe_distance``."""
    d = np.asarray(p, dtype=np.float64) - np.asarray(q, dtype=np.float64)
    return bool(math.hypot(float(d[0]), float(d[1])) < safe_distance)


def min_distance_during_moves(
    start_a: np.ndarray, end_a: np.ndarray, start_b: np.ndarray, end_b: np.ndarray
) -> np.ndarray:
    """Smallest distance between traps moving linearly over the same period.

    Trap a goes from ``start_a`` to ``end_a`` while trap b goes from ``start_b`` to
    ``end_b``, both at constant speed over one control period (as every backend moves
    them). Arrays broadcast against each other; the last axis is (x, y).
    """
    r0 = np.asarray(start_a, dtype=np.float64) - np.asarray(start_b, dtype=np.float64)
    v = (np.asarray(end_a, dtype=np.float64) - start_a) - (
        np.asarray(end_b, dtype=np.float64) - start_b
    )
    vv = (v * v).sum(-1)
    t = np.clip(-(r0 * v).sum(-1) / np.where(vv > 0, vv, 1.0), 0.0, 1.0)
    closest = r0 + t[..., None] * v
    return np.sqrt((closest * closest).sum(-1))


def conflict_pairs(
    positions: np.ndarray,
    types: np.ndarray,
    table: np.ndarray,
    mask: np.ndarray | None = None,
    *,
    end: np.ndarray | None = None,
    present: np.ndarray | None = None,
    limit: np.ndarray | None = None,
) -> list[tuple[int, int]]:
    """All pairs ``(i, j)``, ``i < j``, of traps that conflict (the vectorised predicate).

    Without ``end`` the traps stand at ``positions``; with ``end`` they move linearly from
    ``positions`` to ``end`` over one period and conflict if they come closer than the safe
    distance at any moment of the move (a crossing of two diagonal moves included).

    Args:
        positions: ``(N, 2)`` trap positions in µm (any frame, same units as the table).
        types: ``(N,)`` type index of every trap.
        table: The safe-distance table.
        mask: Optional ``(N,)`` bool: only pairs with at least one True member count.
        end: Optional ``(N, 2)`` positions at the end of the move.
        present: Optional ``(N,)`` bool: only traps marked True take part.
        limit: Optional precomputed ``table[types][:, types]`` (an ``(N, N)`` array).
    """
    positions = np.asarray(positions, dtype=np.float64)
    if len(positions) < 2:
        return []
    if limit is None:
        limit = table[types[:, None], types[None, :]]
    x, y = positions[:, 0], positions[:, 1]
    rx, ry = x[:, None] - x[None, :], y[:, None] - y[None, :]
    if end is None:
        dist2 = rx * rx + ry * ry
    else:
        end = np.asarray(end, dtype=np.float64)
        mx, my = end[:, 0] - x, end[:, 1] - y
        vx, vy = mx[:, None] - mx[None, :], my[:, None] - my[None, :]
        vv = vx * vx + vy * vy
        # closest approach of the relative motion r0 + t·v, t ∈ [0, 1]
        t = np.clip(-(rx * vx + ry * vy) / np.where(vv > 0, vv, 1.0), 0.0, 1.0)
        cx, cy = rx + t * vx, ry + t * vy
        dist2 = cx * cx + cy * cy
    bad = dist2 < limit * limit
    bad = np.triu(bad, k=1)
    if mask is not None:
        bad &= mask[:, None] | mask[None, :]
    if present is not None:
        bad &= present[:, None] & present[None, :]
    i, j = np.nonzero(bad)
    return list(zip(i.tolist(), j.tolist(), strict=True))


def footprint_offsets(
    safe_distance_um: float, cell_um: float, max_reach: int | None = None
) -> np.ndarray:
    """Cell offsets ``(d_row, d_col)`` whose centres are closer than r_s to a trap's cell centre.

    This is the paper's Fig. 3 footprint: the cells another bead may not enter. It applies
    the same strict ``<`` as :func:`traps_conflict`, so a cell is free in the occupancy map
    exactly when moving a trap there (at a cell centre) does not conflict.
    """
    reach = math.ceil(safe_distance_um / cell_um)
    rr, cc = np.mgrid[-reach : reach + 1, -reach : reach + 1]
    inside = np.hypot(rr, cc) * cell_um < safe_distance_um
    return np.stack([rr[inside], cc[inside]], axis=1).astype(np.int64)
