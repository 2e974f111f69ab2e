"""Compiled (numba) loops of the task's hot path: occupancy canvas, observations, conflicts.

Each kernel is a plain loop over beads and cells; the array layout is documented in
:class:`oet_gym.task.occupancy.OccupancyModel`. The kernels are checked against brute-force
references in the tests (``tests/test_task.py``, ``tests/test_kernels.py``).
"""

from __future__ import annotations

import numba
import numpy as np

#: Canvas value of blocked cells (``oet_gym.task.occupancy.BLOCKED``).
BLOCKED = 1 << 20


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
def mark_goal_and_mask(
    maps: np.ndarray,
    masks: np.ndarray,
    i: int,
    cells: np.ndarray,
    goals: np.ndarray,
    deltas: np.ndarray,
) -> None:
    """Bead ``i``: position and goal marks on channels 0 and 1 (zero already) and its mask.

    The mask reads channel 2, which must be complete (see :func:`observe`).
    """
    h, w = maps.shape[2], maps.shape[3]
    ch, cw = h // 2, w // 2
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
    """Fill ``maps`` ``(N, 3, H, W)`` (every entry written) and ``masks`` ``(N, 9)``.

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
                maps[i, 0, r, c] = 0.0
                maps[i, 1, r, c] = 0.0
                maps[i, 2, r, c] = 1.0 if v > limit else 0.0
        mark_goal_and_mask(maps, masks, i, cells, goals, deltas)


@numba.njit(cache=True)
def add_discs(canvas: np.ndarray, discs: np.ndarray, pad_r: int, pad_c: int) -> None:
    """Add ``BLOCKED`` to ``canvas`` on the workspace cells of ``discs`` (``(T, H, W)`` bool)."""
    for t in range(discs.shape[0]):
        for r in range(discs.shape[1]):
            for c in range(discs.shape[2]):
                if discs[t, r, c]:
                    canvas[t, pad_r + r, pad_c + c] += BLOCKED


@numba.njit(cache=True)
def observe_all(
    static_canvas: np.ndarray,
    discs: np.ndarray,
    cells: np.ndarray,
    types: np.ndarray,
    goals: np.ndarray,
    status: np.ndarray,
    offsets: np.ndarray,
    n_offsets: np.ndarray,
    own_cells: np.ndarray,
    n_own: np.ndarray,
    pad_r: int,
    pad_c: int,
    deltas: np.ndarray,
    canvas: np.ndarray,
    maps: np.ndarray,
    masks: np.ndarray,
    mask_codes: np.ndarray,
) -> None:
    """The observation of every bead in one call, from the bead status.

    The same as :func:`add_footprints` of the active and arrived traps (``status`` 0 or 1)
    on the static canvas, then :func:`observe` with them counted, then the mask "STOP only"
    for beads that are done (``status`` != 0).

    Args:
        static_canvas: ``(T, Hc, Wc)`` int32 static canvas.
        discs: ``(T, H, W)`` bool workspace cells blocked by free discs, or ``(0, H, W)``.
        cells: ``(N, 2)`` trap cells.
        types: ``(N,)`` type indices.
        goals: ``(N, 2)`` assigned goal cells.
        status: ``(N,)`` bead status.
        offsets: Footprint offsets, as in :func:`add_footprints`.
        n_offsets: Their valid lengths.
        own_cells: ``(T, K, 2)`` patch cells of each type's own footprint, padded...
        n_own: ``(T,)`` ...with the valid lengths.
        pad_r: Row offset of the workspace in the canvas.
        pad_c: Column offset of the workspace in the canvas.
        deltas: ``(9, 2)`` action deltas.
        canvas: Scratch of the shape of ``static_canvas``, overwritten.
        maps: ``(N, 3, H, W)`` float32 output, every entry written.
        masks: ``(N, 9)`` int8 output.
        mask_codes: ``(N,)`` int64 output: each mask as bits (bit ``a`` = action ``a``).
    """
    n = cells.shape[0]
    flat, static_flat = canvas.reshape(-1), static_canvas.reshape(-1)  # both C-contiguous
    for k in range(flat.shape[0]):
        flat[k] = static_flat[k]
    h, w = maps.shape[2], maps.shape[3]
    ch, cw = h // 2, w // 2
    if discs.shape[0]:
        add_discs(canvas, discs, pad_r, pad_c)
    present = np.empty(n, dtype=np.bool_)
    for i in range(n):
        present[i] = status[i] <= 1
    add_footprints(canvas, cells, types, present, offsets, n_offsets, pad_r, pad_c)
    for i in range(n):
        t = types[i]
        top = cells[i, 0] + pad_r - ch
        left = cells[i, 1] + pad_c - cw
        # plain loops, one channel and row at a time (the compiler vectorises them)
        maps[i, :2] = 0.0
        for r in range(h):
            src = canvas[t, top + r]
            dst = maps[i, 2, r]
            for c in range(w):
                dst[c] = np.float32(src[left + c] > 0)
        if present[i]:  # inside its own footprint, its own trap counts 1
            for q in range(n_own[t]):
                r, c = own_cells[t, q, 0], own_cells[t, q, 1]
                maps[i, 2, r, c] = np.float32(canvas[t, top + r, left + c] > 1)
        mark_goal_and_mask(maps, masks, i, cells, goals, deltas)
        if status[i] != 0:
            masks[i, :] = 0
            masks[i, 0] = 1
        code = 0
        for a in range(masks.shape[1]):
            code += int(masks[i, a]) << a
        mask_codes[i] = code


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
            if closest_approach2(start, end, i, j, 1.0) < limit[i, j] * limit[i, j]:
                out[m, 0] = i
                out[m, 1] = j
                m += 1
    return out[:m]


@numba.njit(cache=True)
def closest_approach2(start: np.ndarray, end: np.ndarray, i: int, j: int, scale: float) -> float:
    """Squared smallest distance of traps i and j moving linearly from ``start`` to ``end``.

    Coordinates are multiplied by ``scale`` (1 for µm, ``cell_um`` for cells); the axis
    order does not matter.
    """
    rx = (start[i, 0] - start[j, 0]) * scale
    ry = (start[i, 1] - start[j, 1]) * scale
    vx = ((end[i, 0] - start[i, 0]) - (end[j, 0] - start[j, 0])) * scale
    vy = ((end[i, 1] - start[i, 1]) - (end[j, 1] - start[j, 1])) * scale
    vv = vx * vx + vy * vy
    s = 0.0
    if vv > 0.0:
        # closest approach of the relative motion r0 + s·v, s ∈ [0, 1]
        s = min(1.0, max(0.0, -(rx * vx + ry * vy) / vv))
    cx = rx + s * vx
    cy = ry + s * vy
    return cx * cx + cy * cy


#: Event codes of :func:`judge` (index into ``oet_gym.task.core.EVENT_NAMES``).
NONE, ARRIVED_EVENT, ESCAPE_EVENT, COLLISION_EVENT = 0, 1, 2, 3


@numba.njit(cache=True)
def judge(
    start: np.ndarray,
    cells: np.ndarray,
    types: np.ndarray,
    status: np.ndarray,
    codes: np.ndarray,
    on_block: np.ndarray,
    type_force: np.ndarray,
    limit: np.ndarray,
    goals: np.ndarray,
    bead_positions: np.ndarray,
    cell_um: float,
    arrival_tolerance_um: float,
    step_cost: float,
    progress: float,
    arrival: float,
    failure: float,
    rewards: np.ndarray,
) -> None:
    """Failures, arrivals and rewards of one step (steps 3–4 and 6 of ``OETTask.step``).

    Args:
        start: ``(N, 2)`` trap cells before the move.
        cells: ``(N, 2)`` trap cells after the move.
        types: ``(N,)`` type indices.
        status: ``(N,)`` bead status before the step; updated in place (active beads may
            become ESCAPED, COLLIDED or ARRIVED).
        codes: ``(N,)`` int8 event codes, pre-filled with the backend's physical events of
            active beads; completed in place. The first cause found wins.
        on_block: ``(N,)`` bool, the trap now sits on an obstacle or an inflated impurity.
        type_force: ``(T,)`` maximum trap force per type (the weaker bead escapes).
        limit: ``(N, N)`` safe distance of every pair in µm.
        goals: ``(N, 2)`` assigned goal cells.
        bead_positions: ``(N, 2)`` bead centres (x, y) in µm after the move.
        cell_um: Cell side in µm.
        arrival_tolerance_um: Bead–goal distance below which a bead on its goal cell arrives.
        step_cost: Reward weights (see ``RewardConfig``).
        progress: Reward per cell gained towards the goal.
        arrival: Arrival bonus.
        failure: Failure penalty.
        rewards: ``(N,)`` output, 0 for beads that were not active.
    """
    n = cells.shape[0]
    was_active = status == 0
    present = (status == 0) | (status == 1)
    # swept safe-distance conflicts: every active member fails, the weaker by escape
    for i in range(n):
        if not present[i]:
            continue
        for j in range(i + 1, n):
            if not present[j] or not (was_active[i] or was_active[j]):
                continue
            if closest_approach2(start, cells, i, j, cell_um) >= limit[i, j] * limit[i, j]:
                continue
            fi, fj = type_force[types[i]], type_force[types[j]]
            if was_active[i] and codes[i] == NONE:
                codes[i] = ESCAPE_EVENT if fi <= fj else COLLISION_EVENT
            if was_active[j] and codes[j] == NONE:
                codes[j] = ESCAPE_EVENT if fj <= fi else COLLISION_EVENT
    tol2 = arrival_tolerance_um * arrival_tolerance_um
    for i in range(n):
        if not was_active[i]:
            rewards[i] = 0.0
            continue
        if codes[i] == NONE and on_block[i]:
            codes[i] = COLLISION_EVENT
        d0r, d0c = start[i, 0] - goals[i, 0], start[i, 1] - goals[i, 1]
        d1r, d1c = cells[i, 0] - goals[i, 0], cells[i, 1] - goals[i, 1]
        gained = np.sqrt(d0r * d0r + d0c * d0c) - np.sqrt(d1r * d1r + d1c * d1c)
        r = -step_cost + progress * gained
        if codes[i] != NONE:
            status[i] = 2 if codes[i] == ESCAPE_EVENT else 3
            r += failure
        elif d1r == 0 and d1c == 0:
            ex = bead_positions[i, 0] - (goals[i, 1] + 0.5) * cell_um
            ey = bead_positions[i, 1] - (goals[i, 0] + 0.5) * cell_um
            if ex * ex + ey * ey < tol2:
                status[i] = 1
                codes[i] = ARRIVED_EVENT
                r += arrival
        rewards[i] = r


@numba.njit(cache=True)
def move(
    cells: np.ndarray,
    actions: np.ndarray,
    status: np.ndarray,
    types: np.ndarray,
    reachable: np.ndarray,
    deltas: np.ndarray,
    cell_um: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Target cells of one step (step 1 of ``OETTask.step``).

    An active bead's trap moves by its action's delta unless the target is not
    ``reachable`` for its type (``(T, H + 2, W + 2)``, padded by one cell: outside the grid
    or against the wall), in which case it holds and is flagged invalid. Beads that are done
    do not move. Returns ``(target (N, 2), invalid (N,), centres (N, 2))``, ``centres`` the
    (x, y) µm centres of the target cells (:func:`oet_gym.task.grid.cell_centres`).
    """
    n = cells.shape[0]
    target = cells.copy()
    invalid = np.zeros(n, dtype=np.bool_)
    centres = np.empty((n, 2))
    for i in range(n):
        if status[i] == 0:
            r = cells[i, 0] + deltas[actions[i], 0]
            c = cells[i, 1] + deltas[actions[i], 1]
            if reachable[types[i], r + 1, c + 1]:
                target[i, 0] = r
                target[i, 1] = c
            else:
                invalid[i] = True
        centres[i, 0] = (target[i, 1] + 0.5) * cell_um
        centres[i, 1] = (target[i, 0] + 0.5) * cell_um
    return target, invalid, centres
