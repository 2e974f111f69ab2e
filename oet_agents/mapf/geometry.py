"""Conflicts between paths, footprints, conflict-avoidance tables and reservations.

The conflict predicate is the env's (:mod:`oet_gym.safe_distance`): two agents moving
linearly between cell centres over one step conflict when they come closer than their
conflict radius at any moment of it. Here it is evaluated in cell units, vectorised over
all other agents and all steps of a path.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np

from oet_gym.actions import ACTION_DELTAS, delta_to_action

__all__ = [
    "EDGE",
    "VERTEX",
    "cat_layers",
    "conflicting_moves",
    "find_conflicts",
    "footprint",
    "mid_step_moves",
    "pad_positions",
    "region",
]

#: Conflict kinds: at the end of a step (``VERTEX``, time = the step's end) or only during
#: it (``EDGE``, time = the step's start).
VERTEX, EDGE = 0, 1


@cache
def footprint(radius: float) -> np.ndarray:
    """``(F, 2)`` offsets of the cells whose centres are closer than ``radius`` cells."""
    reach = math.ceil(radius)
    rr, cc = np.mgrid[-reach : reach + 1, -reach : reach + 1]
    inside = rr * rr + cc * cc < radius * radius
    out = np.stack([rr[inside], cc[inside]], axis=1).astype(np.int64)
    out.setflags(write=False)
    return out


def region(cell: int, radius: float, shape: tuple[int, int]) -> set[int]:
    """Cell indices closer than ``radius`` cells to ``cell`` (inside the grid)."""
    h, w = shape
    r, c = divmod(cell, w)
    off = footprint(radius)
    rr, cc = off[:, 0] + r, off[:, 1] + c
    ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
    return set((rr[ok] * w + cc[ok]).tolist())


def _swept_d2(r0x, r0y, vx, vy):  # type: ignore[no-untyped-def]
    vv = vx * vx + vy * vy
    tt = np.clip(-(r0x * vx + r0y * vy) / np.where(vv > 0, vv, 1.0), 0.0, 1.0)
    cx, cy = r0x + tt * vx, r0y + tt * vy
    return cx * cx + cy * cy


@cache
def _move_table(radius: float, connectivity: int) -> dict[int, tuple[tuple[int, int, int], ...]]:
    """Moves that conflict with a move ``a``: per ``a``, the triples ``(d_row, d_col, b)``.

    An agent starting at offset ``(d_row, d_col)`` from the other and making move ``b``
    comes closer than ``radius`` to it at some moment of the step.
    """
    reach = math.ceil(radius) + 2
    actions = np.arange(5 if connectivity == 4 else 9)
    span = np.arange(-reach, reach + 1, dtype=np.float64)
    grid = np.meshgrid(span, span, actions, indexing="ij")
    dr, dc, b = (g.reshape(-1) for g in grid)
    db = ACTION_DELTAS[b].astype(np.float64)
    out: dict[int, tuple[tuple[int, int, int], ...]] = {}
    for a in actions.tolist():
        da = ACTION_DELTAS[a].astype(np.float64)
        d2 = _swept_d2(dc, dr, db[:, 1] - da[1], db[:, 0] - da[0])
        hit = np.flatnonzero(d2 < radius * radius)
        out[a] = tuple(
            zip(
                dr[hit].astype(int).tolist(),
                dc[hit].astype(int).tolist(),
                b[hit].tolist(),
                strict=True,
            )
        )
    return out


def conflicting_moves(
    u: int, v: int, radius: float, shape: tuple[int, int], connectivity: int
) -> set[int]:
    """Every move (encoded ``x * 9 + b``, cell x, action b) that conflicts with ``u → v``.

    Conflict means the two agents come closer than ``radius`` at some moment of the step;
    the set includes moves that end in, or start from, the other's footprint.
    """
    h, w = shape
    ur, uc = divmod(u, w)
    vr, vc = divmod(v, w)
    a = delta_to_action(vr - ur, vc - uc)
    out = set()
    for dr, dc, b in _move_table(radius, connectivity)[a]:
        xr, xc = ur + dr, uc + dc
        if not (0 <= xr < h and 0 <= xc < w):
            continue
        yr, yc = xr + int(ACTION_DELTAS[b][0]), xc + int(ACTION_DELTAS[b][1])
        if 0 <= yr < h and 0 <= yc < w:
            out.add((xr * w + xc) * 9 + b)
    return out


def pad_positions(paths: list[np.ndarray], length: int) -> np.ndarray:
    """``(N, length, 2)`` float positions, each path held at its last cell."""
    out = np.empty((len(paths), length, 2))
    for k, p in enumerate(paths):
        n = len(p)
        out[k, :n] = p
        out[k, n:] = p[-1]
    return out


def find_conflicts(
    path: np.ndarray, others: np.ndarray, radius: np.ndarray
) -> list[tuple[int, int, int, int]]:
    """Conflicts of one path with each of several others.

    Args:
        path: ``(L, 2)`` positions (row, col) of the agent, padded to ``L``.
        others: ``(M, L, 2)`` positions of the other agents, padded to ``L``.
        radius: ``(M,)`` conflict radius with each of them, in cells.

    Returns:
        ``(k, time, kind, count)`` for every other agent ``k`` in conflict: the first
        conflict (``VERTEX`` at ``time``, or ``EDGE`` during the step from ``time``) and
        the number of conflicting steps.
    """
    if not len(others):
        return []
    r2 = (radius * radius)[:, None]
    d = path[None] - others  # (M, L, 2)
    vert = (d[..., 0] ** 2 + d[..., 1] ** 2) < r2  # (M, L)
    if path.shape[0] > 1:
        mv = (path[1:] - path[:-1])[None] - (others[:, 1:] - others[:, :-1])
        swept = _swept_d2(d[:, :-1, 1], d[:, :-1, 0], mv[..., 1], mv[..., 0]) < r2
        mid = swept & ~vert[:, 1:] & ~vert[:, :-1]
    else:
        mid = np.zeros((len(others), 0), bool)
    any_v = vert.any(1)
    any_m = mid.any(1)
    out = []
    for k in np.flatnonzero(any_v | any_m).tolist():
        tv = int(np.argmax(vert[k])) if any_v[k] else 1 << 30
        tm = int(np.argmax(mid[k])) if any_m[k] else 1 << 30
        count = int(vert[k].sum() + mid[k].sum())
        if tv <= tm:
            out.append((k, tv, VERTEX, count))
        else:
            out.append((k, tm, EDGE, count))
    return out


def cat_layers(positions: np.ndarray, radii: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Conflict-avoidance table: per time, per cell, how many agents' footprints cover it.

    Args:
        positions: ``(M, L, 2)`` padded int positions of the other agents (their last
            layer is their rest for good).
        radii: ``(M,)`` conflict radius with each of them.
        shape: Grid shape.
    """
    h, w = shape
    m, length = positions.shape[:2]
    nc = h * w
    if m == 0:
        return np.zeros((1, nc), dtype=np.int64)
    flats = []
    tbase = (np.arange(length) * nc)[None, :, None]
    pos = positions.astype(np.int64)
    for radius in np.unique(radii).tolist():
        off = footprint(float(radius))
        sel = pos[radii == radius]  # (M_r, L, 2)
        rr = sel[:, :, 0, None] + off[None, None, :, 0]
        cc = sel[:, :, 1, None] + off[None, None, :, 1]
        ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        flats.append((tbase + rr * w + cc)[ok])
    counts = np.bincount(np.concatenate(flats), minlength=length * nc)
    return counts.reshape(length, nc)


@cache
def _mid_table(radius: float, connectivity: int) -> dict[int, tuple[tuple[int, int, int], ...]]:
    """The part of the move table that conflicts only *during* the step.

    Neither the start offsets nor the end offsets are closer than ``radius``; the vertex
    footprints at both ends catch every other conflict.
    """
    r2 = radius * radius
    out = {}
    for a, rows in _move_table(radius, connectivity).items():
        da = ACTION_DELTAS[a]
        keep = []
        for dr, dc, b in rows:
            db = ACTION_DELTAS[b]
            er, ec = dr + db[0] - da[0], dc + db[1] - da[1]
            if dr * dr + dc * dc >= r2 and er * er + ec * ec >= r2:
                keep.append((dr, dc, b))
        out[a] = tuple(keep)
    return out


def mid_step_moves(
    u: int, v: int, radius: float, shape: tuple[int, int], connectivity: int
) -> list[int]:
    """Moves (``x * 9 + b``) that conflict with ``u → v`` only during the step."""
    h, w = shape
    ur, uc = divmod(u, w)
    vr, vc = divmod(v, w)
    out = []
    for dr, dc, b in _mid_table(radius, connectivity)[delta_to_action(vr - ur, vc - uc)]:
        xr, xc = ur + dr, uc + dc
        yr, yc = xr + int(ACTION_DELTAS[b][0]), xc + int(ACTION_DELTAS[b][1])
        if 0 <= xr < h and 0 <= xc < w and 0 <= yr < h and 0 <= yc < w:
            out.append((xr * w + xc) * 9 + b)
    return out
