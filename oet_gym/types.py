"""Domain type aliases shared by every layer.

Every grid coordinate in this package is ``(row, col)``; every continuous coordinate is
``(x, y)`` in µm with the origin at the workspace's top-left corner, x to the right and
y down (image convention). A cell ``(row, col)`` has its centre at
``((col + 0.5) * cell_um, (row + 0.5) * cell_um)``.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
import numpy.typing as npt

AgentID: TypeAlias = str
"""Agent id ``f"{type_name}_{j}"``, e.g. ``"ps20_3"``."""

Cell: TypeAlias = tuple[int, int]
"""A grid cell as ``(row, col)``."""

Path: TypeAlias = list[Cell]
"""A sequence of cells, one per time step."""

FloatArray: TypeAlias = npt.NDArray[np.float64]
IntArray: TypeAlias = npt.NDArray[np.int64]
BoolArray: TypeAlias = npt.NDArray[np.bool_]
