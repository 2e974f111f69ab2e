"""Compiled (numba) loops of the task's hot path: occupancy canvas, observations, conflicts.

Each kernel is a plain loop over beads and cells; the array layout is documented in
:class:`oet_gym.task.occupancy.OccupancyModel`. The kernels are checked against brute-force
references in the tests (``tests/test_task.py``, ``tests/test_kernels.py``).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def add_footprints(
    canvas: np.ndarray,
    cells: np.ndarray,
    types: np.ndarray,
    present: np.ndarray,
    offsets: np.ndarray,
    n_offsets: np.ndarray,
    pad_r: int,
    pad_c: int,
) -> None:
    """Add 1 to ``canvas[t]`` on every cell of the type-t footprint of each present trap.

    Args:
        canvas: ``(T, Hc, Wc)`` int32, modified in place.
        cells: ``(N, 2)`` trap cells.
        types: ``(N,)`` type indices.
        present: ``(N,)`` bool.
        offsets: ``(T, T, K, 2)`` footprint offsets of a type-u trap for type t, padded.
        n_offsets: ``(T, T)`` number of valid offsets.
        pad_r: Row offset of the workspace in the canvas.
        pad_c: Column offset of the workspace in the canvas.
    """
    n_types = canvas.shape[0]
    for j in range(cells.shape[0]):
        if not present[j]:
            continue
        u = types[j]
        r0 = cells[j, 0] + pad_r
        c0 = cells[j, 1] + pad_c
        for t in range(n_types):
            for k in range(n_offsets[t, u]):
                canvas[t, r0 + offsets[t, u, k, 0], c0 + offsets[t, u, k, 1]] += 1


@numba.njit(cache=True)
def observe(
    canvas: np.ndarray,
    cells: np.ndarray,
    types: np.ndarray,
    goals: np.ndarray,
    counted: np.ndarray,
    own_mask: np.ndarray,
    pad_r: int,
    pad_c: int,
    deltas: np.ndarray,
    maps: np.ndarray,
    masks: np.ndarray,
) -> None:
    """Fill ``maps`` ``(N, 3, H, W)`` (zeroed) and ``masks`` ``(N, 9)`` for every bead.

    Channel 0: 1 at the patch centre (H // 2, W // 2). Channel 1: the goal, projected onto
    the patch edge along the line from the centre when it lies outside. Channel 2: occupied
    cells — canvas value > 0, or > 1 inside the bead's own footprint when its own trap is
    counted in the canvas (it contributes exactly 1 there). Mask: STOP always 1, a move 1
    when its target cell is free.
    """
    h, w = maps.shape[2], maps.shape[3]
    ch, cw = h // 2, w // 2
    for i in range(cells.shape[0]):
        t = types[i]
        top = cells[i, 0] + pad_r - ch
        left = cells[i, 1] + pad_c - cw
        own = counted[i]
        for r in range(h):
            for c in range(w):
                v = canvas[t, top + r, left + c]
                limit = 1 if (own and own_mask[t, r, c]) else 0
                if v > limit:
                    maps[i, 2, r, c] = 1.0
        maps[i, 0, ch, cw] = 1.0
        dr = goals[i, 0] - cells[i, 0]
        dc = goals[i, 1] - cells[i, 1]
        bound_r = (h - 1 - ch) if dr > 0 else ch
        bound_c = (w - 1 - cw) if dc > 0 else cw
        scale = 1.0 / max(1.0, abs(dr) / max(bound_r, 1e-12), abs(dc) / max(bound_c, 1e-12))
        pr = min(max(int(np.rint(dr * scale)), -ch), h - 1 - ch)
        pc = min(max(int(np.rint(dc * scale)), -cw), w - 1 - cw)
        maps[i, 1, ch + pr, cw + pc] = 1.0
        masks[i, 0] = 1
        for a in range(1, deltas.shape[0]):
            masks[i, a] = 0 if maps[i, 2, ch + deltas[a, 0], cw + deltas[a, 1]] > 0.0 else 1


@numba.njit(cache=True)
def swept_conflicts(
    start: np.ndarray, end: np.ndarray, limit: np.ndarray, mask: np.ndarray, present: np.ndarray
) -> np.ndarray:
    """Conflicting pairs of traps moving linearly from ``start`` to ``end`` (``(N, 2)`` µm).

    Pairs ``(i, j)``, i < j, of present traps, at least one masked, that come closer than
    ``limit[i, j]`` at some moment of the move: the predicate of
    :func:`oet_gym.safe_distance.conflict_pairs` with ``end``. Returns an ``(M, 2)`` int64
    array.
    """
    n = start.shape[0]
    out = np.empty((n * (n - 1) // 2, 2), dtype=np.int64)
    m = 0
    for i in range(n):
        if not present[i]:
            continue
        for j in range(i + 1, n):
            if not present[j] or not (mask[i] or mask[j]):
                continue
            rx = start[i, 0] - start[j, 0]
            ry = start[i, 1] - start[j, 1]
            vx = (end[i, 0] - start[i, 0]) - (end[j, 0] - start[j, 0])
            vy = (end[i, 1] - start[i, 1]) - (end[j, 1] - start[j, 1])
            vv = vx * vx + vy * vy
            s = 0.0
            if vv > 0.0:
                s = min(1.0, max(0.0, -(rx * vx + ry * vy) / vv))
            cx = rx + s * vx
            cy = ry + s * vy
            if cx * cx + cy * cy < limit[i, j] * limit[i, j]:
                out[m, 0] = i
                out[m, 1] = j
                m += 1
    return out[:m]
