r"""Reading and writing the MovingAI MAPF benchmark files (``.map`` and ``.scen``).

The standard MAPF benchmark (Stern et al., "Multi-Agent Pathfinding: Definitions, Variants,
and Benchmarks", SoCS 2019; movingai.com/benchmarks/mapf) ships each map as a ``.map`` file
and its instances as ``.scen`` files:

- ``.map``: ``type octile``, ``height H``, ``width W``, ``map``, then ``H`` rows of ``W``
  characters. ``.``, ``G`` and ``S`` are passable; ``@``, ``O``, ``T`` and ``W`` are blocked.
- ``.scen``: ``version 1``, then one task per line, nine tab-separated fields: bucket, map
  file name, map width, map height, start x, start y, goal x, goal y, optimal length. ``x``
  is the column and ``y`` the row, both 0-based; the length is the 8-connected octile
  distance. An instance with ``k`` agents is the first ``k`` tasks.

Everything here speaks (row, col): a :class:`ScenarioTask` stores ``start = (y, x)``.

>>> grid_map = parse_map("type octile\nheight 2\nwidth 3\nmap\n..@\n...\n")
>>> grid_map.shape
(2, 3)
>>> scenario = parse_scenario("version 1\n0\tm.map\t3\t2\t0\t1\t2\t1\t2.0\n")
>>> scenario.tasks[0].start, scenario.tasks[0].goal
((1, 0), (1, 2))
>>> scenario.check(grid_map)
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "GridMap",
    "MovingAIFormatError",
    "Scenario",
    "ScenarioTask",
    "dump_map",
    "dump_scenario",
    "load_map",
    "load_scenario",
    "parse_map",
    "parse_scenario",
]

PASSABLE = ".GS"
"""Map characters an agent may stand on."""
BLOCKED = "@OTW"
"""Map characters that are obstacles (out of bounds, trees, swamp, water)."""

_MAP_HEADER_LINES = 4
_SCEN_FIELDS = (
    "bucket",
    "map name",
    "map width",
    "map height",
    "start x",
    "start y",
    "goal x",
    "goal y",
    "optimal length",
)
_SCEN_VERSIONS = ("1", "1.0")
_INT_RE = re.compile(r"[+-]?[0-9]+")

Cell = tuple[int, int]  # (row, col)
StrPath = str | os.PathLike[str]


class MovingAIFormatError(ValueError):
    """A ``.map`` or ``.scen`` file does not follow the MovingAI format.

    Attributes:
        path: The file (or the name given to ``parse_*``) the problem is in.
        line: 1-based line number of the problem, or None when it concerns the whole file.
        expected: What the reader expected to find.
        found: What it found instead.
    """

    def __init__(self, path: str, line: int | None, expected: str, found: str) -> None:
        self.path = path
        self.line = line
        self.expected = expected
        self.found = found
        where = path if line is None else f"{path}, line {line}"
        super().__init__(f"{where}: expected {expected}, found {found}")

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.path, self.line, self.expected, self.found))


@dataclass(frozen=True, eq=False)
class GridMap:
    """A MovingAI map as a passability grid.

    Attributes:
        name: The map's name; :func:`load_map` uses the file name (``random-32-32-10.map``),
            which is what a ``.scen`` file's map-name field refers to.
        free: ``(H, W)`` bool array indexed ``[row, col]``, True where passable. Stored as a
            read-only copy.
    """

    name: str
    free: npt.NDArray[np.bool_]

    def __post_init__(self) -> None:
        free = np.asarray(self.free)
        if free.ndim != 2 or free.dtype != np.bool_ or 0 in free.shape:
            raise ValueError(
                f"GridMap.free must be a non-empty 2-D bool array, got dtype {free.dtype} "
                f"and shape {free.shape}"
            )
        free = free.copy()
        free.flags.writeable = False
        object.__setattr__(self, "free", free)

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``: the number of rows and columns."""
        height, width = self.free.shape
        return int(height), int(width)

    @property
    def height(self) -> int:
        """Number of rows."""
        return self.shape[0]

    @property
    def width(self) -> int:
        """Number of columns."""
        return self.shape[1]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GridMap):
            return NotImplemented
        return self.name == other.name and np.array_equal(self.free, other.free)

    def __repr__(self) -> str:
        blocked = int(self.free.size - np.count_nonzero(self.free))
        return f"GridMap(name={self.name!r}, shape={self.shape}, blocked={blocked})"


@dataclass(frozen=True)
class ScenarioTask:
    """One line of a ``.scen`` file, in (row, col) terms.

    Attributes:
        bucket: The benchmark's difficulty bucket (``optimal_length // 4`` in the originals).
        map_name: The map file the task was made for, as written in the file.
        map_shape: ``(H, W)`` of that map (the file stores width first).
        start: ``(row, col)`` start cell, i.e. ``(start_y, start_x)``.
        goal: ``(row, col)`` goal cell.
        optimal_length: 8-connected octile distance from start to goal (√2 per diagonal).
    """

    bucket: int
    map_name: str
    map_shape: tuple[int, int]
    start: Cell
    goal: Cell
    optimal_length: float


@dataclass(frozen=True)
class Scenario:
    """A ``.scen`` file: an ordered list of tasks; ``k`` agents means the first ``k``.

    Line numbers in errors follow the file layout: ``tasks[i]`` is on line ``i + 2``.

    Attributes:
        name: The scenario's name; :func:`load_scenario` uses the file name.
        tasks: The tasks in file order.
    """

    name: str
    tasks: tuple[ScenarioTask, ...]

    def __len__(self) -> int:
        return len(self.tasks)

    def instance(self, k: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """The ``k``-agent instance: the first ``k`` tasks.

        Args:
            k: Number of agents, ``1 <= k <= len(self)``.

        Returns:
            ``(starts, goals)``, each a new ``(k, 2)`` int64 array of ``(row, col)`` cells;
            agent ``i`` goes from ``starts[i]`` to ``goals[i]``.

        Raises:
            ValueError: If ``k`` is outside ``[1, len(self)]``.
        """
        if isinstance(k, bool) or not isinstance(k, int | np.integer):
            raise ValueError(f"k must be an int, got {k!r}")
        if not 1 <= k <= len(self.tasks):
            raise ValueError(
                f"k must be between 1 and {len(self.tasks)} (the tasks in {self.name}), got {k}"
            )
        tasks = self.tasks[:k]
        starts = np.array([task.start for task in tasks], dtype=np.int64).reshape(k, 2)
        goals = np.array([task.goal for task in tasks], dtype=np.int64).reshape(k, 2)
        return starts, goals

    def check(self, grid_map: GridMap) -> None:
        """Check that every task is valid on ``grid_map``.

        A task is valid when the map size it names equals ``grid_map.shape``, its start and
        goal lie inside the map on passable cells, and no earlier task has the same start or
        the same goal (so every prefix is a MAPF instance). The map *name* is not compared.

        Args:
            grid_map: The map the scenario is meant for.

        Raises:
            MovingAIFormatError: On the first invalid task, with its line number.
        """
        starts: dict[Cell, int] = {}
        goals: dict[Cell, int] = {}
        for index, task in enumerate(self.tasks):
            line = index + 2
            if task.map_shape != grid_map.shape:
                raise MovingAIFormatError(
                    self.name,
                    line,
                    f"the size of map {grid_map.name!r}: height {grid_map.height}, "
                    f"width {grid_map.width}",
                    f"height {task.map_shape[0]}, width {task.map_shape[1]}",
                )
            for role, cell, seen in (("start", task.start, starts), ("goal", task.goal, goals)):
                _check_cell(self.name, line, role, cell, grid_map)
                if cell in seen:
                    raise MovingAIFormatError(
                        self.name,
                        line,
                        f"a {role} no earlier task uses",
                        f"{_describe(cell)}, the {role} of line {seen[cell]}",
                    )
                seen[cell] = line


def _describe(cell: Cell) -> str:
    row, col = cell
    return f"(row {row}, col {col}) (x={col}, y={row})"


def _check_cell(name: str, line: int, role: str, cell: Cell, grid_map: GridMap) -> None:
    row, col = cell
    height, width = grid_map.shape
    if not (0 <= row < height and 0 <= col < width):
        raise MovingAIFormatError(
            name, line, f"a {role} inside the {height}x{width} map", _describe(cell)
        )
    if not grid_map.free[row, col]:
        raise MovingAIFormatError(
            name,
            line,
            f"a {role} on a passable cell",
            f"{_describe(cell)}, which is blocked in {grid_map.name!r}",
        )


# ----------------------------------------------------------------------------------------
# .map


def load_map(path: StrPath) -> GridMap:
    """Read a MovingAI ``.map`` file.

    Args:
        path: The file.

    Returns:
        The map, named after the file (``Path(path).name``).

    Raises:
        MovingAIFormatError: If the file does not follow the format.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    grid_map = parse_map(text, name=str(path))
    return GridMap(name=path.name, free=grid_map.free)


def parse_map(text: str, name: str = "<string>") -> GridMap:
    """Parse the text of a MovingAI ``.map`` file.

    Trailing blank lines are allowed; anything else after the ``H`` rows is an error.

    Args:
        text: The file's contents.
        name: Name for the map and for error messages.

    Returns:
        The map.

    Raises:
        MovingAIFormatError: If the text does not follow the format.
    """
    lines = text.splitlines()
    _expect_keyword_line(lines, 1, name, "type", "octile")
    height = _expect_size_line(lines, 2, name, "height")
    width = _expect_size_line(lines, 3, name, "width")
    _expect_keyword_line(lines, 4, name, "map", None)

    rows = lines[_MAP_HEADER_LINES:]
    while rows and not rows[-1].strip():
        rows.pop()
    if len(rows) < height:
        raise MovingAIFormatError(
            name,
            _MAP_HEADER_LINES + len(rows) + 1,
            f"{height} map rows (the header's height)",
            f"only {len(rows)} before the end of the file",
        )
    if len(rows) > height:
        raise MovingAIFormatError(
            name,
            _MAP_HEADER_LINES + height + 1,
            f"the end of the map after {height} rows (the header's height)",
            f"another row {_excerpt(rows[height])}",
        )
    allowed = set(PASSABLE + BLOCKED)
    for index, row in enumerate(rows):
        line = _MAP_HEADER_LINES + index + 1
        if len(row) != width:
            raise MovingAIFormatError(
                name,
                line,
                f"a row of {width} characters (the header's width)",
                f"{len(row)} characters {_excerpt(row)}",
            )
        for col, char in enumerate(row):
            if char not in allowed:
                raise MovingAIFormatError(
                    name,
                    line,
                    f"one of {PASSABLE!r} (passable) or {BLOCKED!r} (blocked)",
                    f"{char!r} at column {col + 1} (col {col})",
                )
    chars = np.array([list(row) for row in rows], dtype="<U1").reshape(height, width)
    return GridMap(name=name, free=np.isin(chars, list(PASSABLE)))


def dump_map(grid_map: GridMap) -> str:
    """Write a map in the MovingAI ``.map`` format, ``.`` for passable and ``@`` for blocked.

    Args:
        grid_map: The map.

    Returns:
        The file's text, ending in a newline; :func:`parse_map` reads it back equal.
    """
    height, width = grid_map.shape
    rows = ["".join("." if free else "@" for free in row) for row in grid_map.free.tolist()]
    return "\n".join(["type octile", f"height {height}", f"width {width}", "map", *rows, ""])


def _excerpt(text: str, limit: int = 40) -> str:
    return repr(text) if len(text) <= limit else repr(text[:limit]) + "..."


def _header_words(lines: list[str], line: int, name: str, expected: str) -> list[str]:
    if len(lines) < line:
        raise MovingAIFormatError(name, line, expected, "the end of the file")
    return lines[line - 1].split()


def _expect_keyword_line(
    lines: list[str], line: int, name: str, keyword: str, value: str | None
) -> None:
    expected = f"{keyword!r}" if value is None else f"{keyword + ' ' + value!r}"
    words = _header_words(lines, line, name, expected)
    if words != ([keyword] if value is None else [keyword, value]):
        raise MovingAIFormatError(name, line, expected, _excerpt(lines[line - 1]))


def _expect_size_line(lines: list[str], line: int, name: str, keyword: str) -> int:
    expected = f"'{keyword} N' with N a positive integer"
    words = _header_words(lines, line, name, expected)
    if len(words) != 2 or words[0] != keyword or not _INT_RE.fullmatch(words[1]):
        raise MovingAIFormatError(name, line, expected, _excerpt(lines[line - 1]))
    size = int(words[1])
    if size < 1:
        raise MovingAIFormatError(name, line, expected, _excerpt(lines[line - 1]))
    return size


# ----------------------------------------------------------------------------------------
# .scen


def load_scenario(path: StrPath) -> Scenario:
    """Read a MovingAI ``.scen`` file.

    Args:
        path: The file.

    Returns:
        The scenario, named after the file (``Path(path).name``). It is not checked against
        its map; call :meth:`Scenario.check` for that.

    Raises:
        MovingAIFormatError: If the file does not follow the format.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    scenario = parse_scenario(text, name=str(path))
    return Scenario(name=path.name, tasks=scenario.tasks)


def parse_scenario(text: str, name: str = "<string>") -> Scenario:
    """Parse the text of a MovingAI ``.scen`` file (``version 1``).

    Each task line must have the nine tab-separated fields; sizes must be positive, the
    start and goal inside the size the line names, and the optimal length finite and
    non-negative. Trailing blank lines are allowed; a blank line between tasks is an error.

    Args:
        text: The file's contents.
        name: Name for the scenario and for error messages.

    Returns:
        The scenario.

    Raises:
        MovingAIFormatError: If the text does not follow the format.
    """
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    expected_header = "'version 1' as the first line"
    if not lines:
        raise MovingAIFormatError(name, 1, expected_header, "an empty file")
    words = lines[0].split()
    if len(words) != 2 or words[0] != "version" or words[1] not in _SCEN_VERSIONS:
        raise MovingAIFormatError(name, 1, expected_header, _excerpt(lines[0]))
    tasks = tuple(_parse_task(raw, line, name) for line, raw in enumerate(lines[1:], start=2))
    return Scenario(name=name, tasks=tasks)


def _parse_task(raw: str, line: int, name: str) -> ScenarioTask:
    if not raw.strip():
        raise MovingAIFormatError(name, line, "a task line", "a blank line")
    fields = raw.split("\t")
    if len(fields) != len(_SCEN_FIELDS):
        raise MovingAIFormatError(
            name,
            line,
            f"{len(_SCEN_FIELDS)} tab-separated fields ({', '.join(_SCEN_FIELDS)})",
            f"{len(fields)} field{'s' if len(fields) != 1 else ''} in {_excerpt(raw)}",
        )
    bucket = _parse_int(fields[0], "bucket", line, name)
    map_name = fields[1]
    width, height, start_x, start_y, goal_x, goal_y = (
        _parse_int(fields[i], _SCEN_FIELDS[i], line, name) for i in range(2, 8)
    )
    optimal_length = _parse_length(fields[8], line, name)
    if not map_name.strip():
        raise MovingAIFormatError(name, line, "a map name", repr(map_name))
    for index, value in ((2, width), (3, height)):
        if value < 1:
            raise MovingAIFormatError(
                name, line, f"a positive integer as the {_SCEN_FIELDS[index]}", repr(fields[index])
            )
    for role, x, y in (("start", start_x, start_y), ("goal", goal_x, goal_y)):
        if not (0 <= x < width and 0 <= y < height):
            raise MovingAIFormatError(
                name,
                line,
                f"{role} x in [0, {width}) and y in [0, {height}) (the size on this line)",
                f"x={x}, y={y}",
            )
    return ScenarioTask(
        bucket=bucket,
        map_name=map_name,
        map_shape=(height, width),
        start=(start_y, start_x),
        goal=(goal_y, goal_x),
        optimal_length=optimal_length,
    )


def _parse_int(text: str, field: str, line: int, name: str) -> int:
    if not _INT_RE.fullmatch(text.strip()):
        raise MovingAIFormatError(name, line, f"an integer as the {field}", repr(text))
    return int(text)


def _parse_length(text: str, line: int, name: str) -> float:
    expected = "a finite non-negative number as the optimal length"
    try:
        value = float(text)
    except ValueError:
        raise MovingAIFormatError(name, line, expected, repr(text)) from None
    if not math.isfinite(value) or value < 0:
        raise MovingAIFormatError(name, line, expected, repr(text))
    return value


def dump_scenario(scenario: Scenario) -> str:
    """Write a scenario in the MovingAI ``.scen`` format (``version 1``).

    Optimal lengths are written with 8 decimals as in the benchmark files, or with Python's
    shortest round-tripping repr where 8 decimals would change the value.

    Args:
        scenario: The scenario.

    Returns:
        The file's text, ending in a newline; :func:`parse_scenario` reads it back equal
        (up to the name).
    """
    lines = ["version 1"]
    for task in scenario.tasks:
        height, width = task.map_shape
        (start_y, start_x), (goal_y, goal_x) = task.start, task.goal
        fields = [task.bucket, task.map_name, width, height, start_x, start_y, goal_x, goal_y]
        lines.append("\t".join([*map(str, fields), _format_length(task.optimal_length)]))
    return "\n".join([*lines, ""])


def _format_length(value: float) -> str:
    text = f"{value:.8f}"
    return text if float(text) == value else repr(float(value))
