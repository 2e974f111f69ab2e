"""Start and goal layouts: feasible random placement and checks.

A layout is feasible when every cell is allowed for its bead's type (inside the grid, not
an obstacle, not too close to the wall) and no two traps conflict (the safe-distance
predicate of :mod:`oet_gym.safe_distance`).
"""

from __future__ import annotations

import numpy as np

from oet_gym.safe_distance import conflict_pairs
from oet_gym.task.grid import cell_centres

_MAX_TRIES = 50


def sample_layout(
    types: np.ndarray,
    table: np.ndarray,
    cell_um: float,
    allowed: np.ndarray,
    offsets: list[list[np.ndarray]],
    rng: np.random.Generator,
    *,
    what: str = "start",
) -> np.ndarray:
    """Random feasible cells for beads of the given types.

    Args:
        types: ``(N,)`` type index per bead.
        table: Safe-distance table (µm).
        cell_um: Cell side.
        allowed: ``(T, H, W)`` bool, cells a bead of each type may occupy.
        offsets: ``offsets[t][u]`` footprint of a type-u trap for type t (see
            :class:`oet_gym.task.occupancy.OccupancyModel`).
        rng: Random generator.
        what: Word used in the error message ("start" or "goal").

    Raises:
        ValueError: if no feasible layout was found in repeated attempts.
    """
    types = np.asarray(types, dtype=np.int64)
    n_types, h, w = allowed.shape
    order = np.argsort(-table[types, types], kind="stable")
    for _ in range(_MAX_TRIES):
        free = allowed.copy()
        cells = np.zeros((len(types), 2), dtype=np.int64)
        ok = True
        for i in order:
            t = types[i]
            flat = np.flatnonzero(free[t])
            if not len(flat):
                ok = False
                break
            k = int(flat[rng.integers(len(flat))])
            r, c = divmod(k, w)
            cells[i] = (r, c)
            for u in range(n_types):
                off = offsets[u][t]
                rr, cc = off[:, 0] + r, off[:, 1] + c
                inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
                free[u, rr[inside], cc[inside]] = False
        if ok:
            return cells
    counts = np.bincount(types, minlength=n_types).tolist()
    raise ValueError(
        f"could not place {len(types)} beads (counts per type {counts}) at their safe "
        f"distances as random {what} positions in {_MAX_TRIES} attempts: the workspace is too "
        "crowded; use fewer beads, a larger grid or smaller safe distances"
    )


def check_layout(
    cells: np.ndarray,
    types: np.ndarray,
    table: np.ndarray,
    cell_um: float,
    allowed: np.ndarray,
    agent_ids: tuple[str, ...],
    *,
    what: str,
) -> None:
    """Raise ValueError naming the bead, the rule and by how much if a layout is infeasible."""
    cells = np.asarray(cells, dtype=np.int64)
    _, h, w = allowed.shape
    for i, (r, c) in enumerate(cells):
        if not (0 <= r < h and 0 <= c < w):
            raise ValueError(
                f"{what} of {agent_ids[i]} at cell ({r}, {c}) is outside the {h}x{w} grid"
            )
        if not allowed[types[i], r, c]:
            raise ValueError(
                f"{what} of {agent_ids[i]} at cell ({r}, {c}) is blocked for its type "
                "(an obstacle, or closer to the wall than the bead's radius)"
            )
    pos = cell_centres(cells, cell_um)
    pairs = conflict_pairs(pos, types, table)
    if pairs:
        i, j = pairs[0]
        d = float(np.hypot(*(pos[i] - pos[j])))
        need = float(table[types[i], types[j]])
        raise ValueError(
            f"{what}s of {agent_ids[i]} and {agent_ids[j]} are {d:.1f} µm apart, "
            f"{need - d:.1f} µm closer than their safe distance {need:.1f} µm"
        )
