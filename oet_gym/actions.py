"""The one action table of the package and its dihedral symmetries.

``Discrete(9)``: ``0 STOP, 1 UP, 2 DOWN, 3 LEFT, 4 RIGHT, 5 UP_LEFT, 6 UP_RIGHT,
7 DOWN_LEFT, 8 DOWN_RIGHT``, where UP is ``row - 1``. An action moves a bead's trap
(its ring-shaped virtual electrode) by one cell over one control period. The env, the
planners, the models and the data augmentation all read this module.
"""

from __future__ import annotations

from enum import IntEnum
from functools import cache

import numpy as np

from oet_gym.types import Cell


class Action(IntEnum):
    """The nine moves of a trap, one cell per control period."""

    STOP = 0
    UP = 1
    DOWN = 2
    LEFT = 3
    RIGHT = 4
    UP_LEFT = 5
    UP_RIGHT = 6
    DOWN_LEFT = 7
    DOWN_RIGHT = 8


N_ACTIONS = len(Action)

#: ``ACTION_DELTAS[a] = (d_row, d_col)`` for action ``a``.
ACTION_DELTAS: np.ndarray = np.array(
    [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)],
    dtype=np.int64,
)
ACTION_DELTAS.setflags(write=False)

#: Length of each move in cells (0, 1 or √2).
ACTION_LENGTHS: np.ndarray = np.linalg.norm(ACTION_DELTAS, axis=1)
ACTION_LENGTHS.setflags(write=False)

_DELTA_TO_ACTION = {tuple(int(v) for v in d): a for a, d in enumerate(ACTION_DELTAS)}


def delta_to_action(d_row: int, d_col: int) -> int:
    """Return the action that moves a trap by ``(d_row, d_col)``.

    Raises:
        ValueError: if the displacement is not one of the nine moves.
    """
    try:
        return _DELTA_TO_ACTION[(int(d_row), int(d_col))]
    except KeyError:
        raise ValueError(
            f"displacement ({d_row}, {d_col}) is not a single-cell move; "
            "each component must be -1, 0 or 1"
        ) from None


def apply_action(cell: Cell, action: int) -> Cell:
    """Return the cell reached from ``cell`` by ``action`` (no bounds check)."""
    d_row, d_col = ACTION_DELTAS[action]
    return (cell[0] + int(d_row), cell[1] + int(d_col))


def _dihedral_matrices() -> list[np.ndarray]:
    """The 8 elements of the dihedral group D4 as 2×2 integer matrices on (row, col).

    Order: rotations by 0, 90, 180, 270 degrees, then the same followed by a flip of the
    columns (mirror left-right).
    """
    rot = np.array([[0, -1], [1, 0]], dtype=np.int64)  # 90° on (row, col)
    flip = np.array([[1, 0], [0, -1]], dtype=np.int64)  # mirror columns
    mats = []
    m = np.eye(2, dtype=np.int64)
    for _ in range(4):
        mats.append(m)
        m = rot @ m
    mats += [flip @ r for r in mats[:4]]
    return mats


DIHEDRAL_MATRICES: tuple[np.ndarray, ...] = tuple(_dihedral_matrices())


@cache
def _permutations() -> np.ndarray:
    perms = np.empty((8, N_ACTIONS), dtype=np.int64)
    for g, mat in enumerate(DIHEDRAL_MATRICES):
        for a, delta in enumerate(ACTION_DELTAS):
            d = mat @ delta
            perms[g, a] = delta_to_action(int(d[0]), int(d[1]))
    perms.setflags(write=False)
    return perms


def dihedral_action_permutations() -> np.ndarray:
    """Return an ``(8, 9)`` table: ``perm[g, a]`` is action ``a`` after symmetry ``g``.

    Symmetry ``g`` acts on displacements ``(d_row, d_col)`` as ``DIHEDRAL_MATRICES[g]``.
    To augment a grid sample with symmetry ``g``, transform the maps with
    :func:`transform_grid` and the expert action with this table.
    """
    return _permutations()


def transform_grid(grid: np.ndarray, g: int, fill: float = 0.0) -> np.ndarray:
    """Apply dihedral symmetry ``g`` to the last two (row, col) axes of a square ``grid``.

    The rotation centre is the cell ``(H // 2, W // 2)`` — where observations put the agent —
    so a cell at offset ``delta`` from it ends up at offset ``DIHEDRAL_MATRICES[g] @ delta``,
    consistent with :func:`dihedral_action_permutations`. For even sizes that centre is not
    the geometric one: the row and column that rotate in from outside the grid get ``fill``
    (use 1 for occupancy maps, whose outside is occupied) and the ones that rotate out are
    lost.

    Raises:
        ValueError: for ``g`` outside 0..7 or a grid that is not square.
    """
    if not 0 <= g < 8:
        raise ValueError(f"symmetry index g={g} is outside 0..7")
    h, w = grid.shape[-2:]
    if h != w:
        raise ValueError(f"transform_grid needs a square grid, got {h}x{w}")
    if h % 2 == 0:
        # Grow to odd size (one row/col after the end) so (h//2, w//2) is the exact centre.
        pad = [(0, 0)] * (grid.ndim - 2) + [(0, 1), (0, 1)]
        grown = np.pad(grid, pad, constant_values=fill)
        return transform_grid(grown, g, fill)[..., :h, :w]
    out = grid
    # np.rot90 with k=1 sends (row, col) to (W-1-col, row): delta -> (-dc, dr), our `rot`.
    out = np.rot90(out, k=g % 4, axes=(-2, -1))
    if g >= 4:
        out = np.flip(out, axis=-1)
    return np.ascontiguousarray(out)
