"""User patterns from files: a versioned JSON schema and PNG images (``docs/patterns.md``).

JSON (schema ``"oet-gym-pattern"``, version 1), cells ``[row, col]`` per bead type name::

    {
      "format": "oet-gym-pattern",
      "version": 1,
      "grid_shape": [32, 32],
      "description": "optional free text",
      "goals": {"ps10": [[10, 12], [10, 20]], "ps20": [[20, 16]]},
      "starts": {"ps10": [[2, 2], [2, 29]], "ps20": [[29, 16]]}
    }

``format``, ``version`` and ``goals`` are required; ``grid_shape`` (checked against the
config), ``description`` and ``starts`` are optional; other keys are errors. Goals of a type
are listed in agent order (goal j of ``ps10`` is ``ps10_j``'s before the first
assignment).

PNG: one pixel per cell (``pixel (x, y)`` is cell ``(row=y, col=x)``), or an integer
multiple ``k`` of the grid in both directions with every ``k × k`` block one colour. Bead
type ``t`` of the config (in ``bead_types`` order) is the colour :data:`TYPE_COLOURS[t]
<TYPE_COLOURS>` (red, green, blue, …: ps10 red, ps15 green, ps20 blue by default); white,
black and fully transparent pixels are background. Goals of a type are read in row-major
order. A PNG gives goals only (starts stay random).

Every loaded pattern is validated against the config (bead counts, grid, walls, safe
distances) with :func:`oet_gym.patterns.validate_layout`; every error names the file.
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from oet_gym.config import OETConfig
from oet_gym.patterns import Layout, Pattern, get_pattern, validate_layout
from oet_gym.safe_distance import resolve_safe_distances

__all__ = [
    "BACKGROUND_COLOURS",
    "SCHEMA",
    "SCHEMA_VERSION",
    "TYPE_COLOURS",
    "file_pattern",
    "load_pattern",
    "pattern_image",
    "preview",
    "save_pattern_json",
    "save_pattern_png",
]

#: Value of the ``format`` key of a pattern JSON file.
SCHEMA = "oet-gym-pattern"
#: The schema version this package reads and writes.
SCHEMA_VERSION = 1
_KEYS = {"format", "version", "grid_shape", "description", "goals", "starts"}
#: PNG colour of bead type t (index in the config's ``bead_types``).
TYPE_COLOURS: tuple[tuple[int, int, int], ...] = (
    (255, 0, 0),
    (0, 255, 0),
    (0, 0, 255),
    (255, 255, 0),
    (255, 0, 255),
    (0, 255, 255),
    (255, 128, 0),
    (128, 0, 255),
)
#: PNG colours read as empty cells (fully transparent pixels are empty too).
BACKGROUND_COLOURS: tuple[tuple[int, int, int], ...] = ((255, 255, 255), (0, 0, 0))


def _hex(rgb: tuple[int, ...]) -> str:
    return "#" + "".join(f"{v:02x}" for v in rgb[:3])


def _source(path: str | os.PathLike[str]) -> str:
    return f"pattern file {os.fspath(path)!r}"


def _error(path: str | os.PathLike[str], problem: str) -> ValueError:
    return ValueError(f"{_source(path)}: {problem}")


# ---------------------------------------------------------------------- reading
def load_pattern(path: str | os.PathLike[str], config: OETConfig) -> Layout:
    """Read and validate a JSON or PNG pattern for ``config``.

    Returns:
        The goals (and, from JSON, the starts if given) in agent order.

    Raises:
        ValueError: naming the file and the problem (missing, unreadable, malformed,
            wrong schema or version, unknown type name or colour, counts, grid size,
            walls, safe distances).
    """
    path = os.fspath(path)
    suffix = Path(path).suffix.lower()
    if suffix not in (".json", ".png"):
        raise _error(path, "is neither .json nor .png")
    if not os.path.isfile(path):
        raise _error(path, "no such file")
    per_type = _read_json(path, config) if suffix == ".json" else _read_png(path, config)
    table = resolve_safe_distances(config)
    layout = Layout(
        _agent_order(path, per_type[0], config, "goals"),
        None if per_type[1] is None else _agent_order(path, per_type[1], config, "starts"),
    )
    validate_layout(layout.goals, config, table, source=_source(path), what="goal")
    if layout.starts is not None:
        validate_layout(layout.starts, config, table, source=_source(path), what="start")
    return layout


def file_pattern(path: str | os.PathLike[str], config: OETConfig) -> Pattern:
    """The :class:`~oet_gym.patterns.Pattern` of a file, read and validated once."""
    layout = load_pattern(path, config)
    return Pattern(
        os.fspath(path),
        functools.partial(_fixed_layout, layout),
        "pattern read from a file",
        counts="exactly the counts in the file",
        provides_starts=layout.starts is not None,
        is_file=True,
    )


def _fixed_layout(layout: Layout, config: OETConfig, ctx: object, rng: object) -> Layout:
    del config, ctx, rng
    return layout


PerType = dict[str, list[tuple[int, int]]]


def _read_json(path: str, config: OETConfig) -> tuple[PerType, PerType | None]:
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except json.JSONDecodeError as exc:
        raise _error(
            path, f"is not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise _error(path, f"cannot be read ({exc})") from None
    if not isinstance(data, dict):
        raise _error(path, f"must hold a JSON object, not {type(data).__name__}")
    if data.get("format") != SCHEMA:
        raise _error(path, f"'format' must be {SCHEMA!r}, got {data.get('format')!r}")
    if data.get("version") != SCHEMA_VERSION:
        raise _error(
            path,
            f"schema version {data.get('version')!r} is not supported (this oet-gym reads "
            f"version {SCHEMA_VERSION})",
        )
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise _error(path, f"unknown key(s) {unknown}: allowed {sorted(_KEYS)}")
    if "grid_shape" in data:
        shape = data["grid_shape"]
        if shape != list(config.grid_shape):
            raise _error(
                path,
                f"'grid_shape' is {shape!r}, the config's grid_shape is {list(config.grid_shape)}",
            )
    if "description" in data and not isinstance(data["description"], str):
        raise _error(path, "'description' must be a string")
    if "goals" not in data:
        raise _error(path, "the required key 'goals' is missing")
    goals = _cells_per_type(path, data["goals"], "goals", config)
    starts = _cells_per_type(path, data["starts"], "starts", config) if "starts" in data else None
    return goals, starts


def _cells_per_type(path: str, value: Any, key: str, config: OETConfig) -> PerType:
    if not isinstance(value, dict):
        raise _error(path, f"{key!r} must map bead type names to lists of [row, col]")
    out: PerType = {}
    for name, cells in value.items():
        if name not in config.type_names:
            raise _error(
                path,
                f"unknown bead type {name!r} in {key!r}: the config's types are "
                f"{list(config.type_names)}",
            )
        if not isinstance(cells, list):
            raise _error(path, f"{key}[{name!r}] must be a list of [row, col]")
        out[name] = []
        for j, cell in enumerate(cells):
            if (
                not isinstance(cell, list)
                or len(cell) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) for v in cell)
            ):
                raise _error(
                    path, f"{key}[{name!r}][{j}] = {cell!r} is not a [row, col] pair of integers"
                )
            out[name].append((cell[0], cell[1]))
    return out


def _read_png(path: str, config: OETConfig) -> tuple[PerType, None]:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            rgba = np.asarray(img.convert("RGBA"))
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise _error(path, f"is not a readable PNG image ({exc})") from None
    rows, cols = config.grid_shape
    height, width = rgba.shape[:2]
    k = width // cols
    if k < 1 or width != k * cols or height != k * rows:
        raise _error(
            path,
            f"is {width}x{height} pixels; the {rows}x{cols} grid needs {cols}x{rows} (one "
            f"pixel per cell) or an integer multiple",
        )
    blocks = rgba.reshape(rows, k, cols, k, 4).transpose(0, 2, 1, 3, 4).reshape(rows, cols, -1, 4)
    uniform = (blocks == blocks[:, :, :1]).all(axis=(2, 3))
    if not uniform.all():
        r, c = map(int, np.argwhere(~uniform)[0])
        raise _error(path, f"the {k}x{k} pixel block of cell ({r}, {c}) is not one colour")
    colours = blocks[:, :, 0]  # (rows, cols, 4)
    out: PerType = {name: [] for name in config.type_names}
    palette = {c: t for t, c in enumerate(TYPE_COLOURS[: config.n_types])}
    for r in range(rows):
        for c in range(cols):
            px = colours[r, c]
            rgb = (int(px[0]), int(px[1]), int(px[2]))
            if px[3] == 0 or rgb in BACKGROUND_COLOURS:
                continue
            if rgb not in palette:
                legend = ", ".join(
                    f"{n} {_hex(col)}"
                    for n, col in zip(config.type_names, TYPE_COLOURS, strict=False)
                )
                raise _error(
                    path,
                    f"pixel (x={c * k}, y={r * k}) has colour {_hex(rgb)}, which is no bead "
                    f"colour ({legend}) and no background (white, black or transparent)",
                )
            out[config.type_names[palette[rgb]]].append((r, c))
    return out, None


def _agent_order(path: str, per_type: PerType, config: OETConfig, key: str) -> np.ndarray:
    cells: list[tuple[int, int]] = []
    for name, n in zip(config.type_names, config.bead_counts, strict=True):
        got = per_type.get(name, [])
        if len(got) != n:
            raise _error(
                path,
                f"has {len(got)} {key} of type {name}, the config has bead_counts[{name}] = {n}",
            )
        cells += got
    return np.asarray(cells, dtype=np.int64).reshape(-1, 2)


# ---------------------------------------------------------------------- writing
def _per_type(config: OETConfig, cells: np.ndarray) -> dict[str, list[list[int]]]:
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    if len(cells) != config.n_beads:
        raise ValueError(f"{len(cells)} cells for {config.n_beads} beads")
    types = config.agent_types
    return {
        name: [cells[i].tolist() for i in range(len(cells)) if types[i] == t]
        for t, name in enumerate(config.type_names)
        if config.bead_counts[t]
    }


def save_pattern_json(
    path: str | os.PathLike[str],
    config: OETConfig,
    goals: np.ndarray,
    starts: np.ndarray | None = None,
    *,
    description: str | None = None,
) -> None:
    """Write goal (and start) cells in agent order as a version-1 pattern JSON file."""
    data: dict[str, Any] = {
        "format": SCHEMA,
        "version": SCHEMA_VERSION,
        "grid_shape": list(config.grid_shape),
    }
    if description is not None:
        data["description"] = description
    data["goals"] = _per_type(config, goals)
    if starts is not None:
        data["starts"] = _per_type(config, starts)
    Path(path).write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")


def pattern_image(config: OETConfig, goals: np.ndarray, *, scale: int = 1) -> np.ndarray:
    """``uint8 (H·scale, W·scale, 3)``: white background, goal cells in :data:`TYPE_COLOURS`.

    Raises:
        ValueError: if the config has more bead types than colours, or ``scale < 1``.
    """
    if config.n_types > len(TYPE_COLOURS):
        raise ValueError(f"PNG patterns have colours for {len(TYPE_COLOURS)} bead types")
    if not isinstance(scale, int) or scale < 1:
        raise ValueError(f"scale={scale!r} is invalid: allowed an integer >= 1")
    rows, cols = config.grid_shape
    img = np.full((rows, cols, 3), 255, dtype=np.uint8)
    cells = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    for (r, c), t in zip(cells.tolist(), config.agent_types, strict=True):
        img[r, c] = TYPE_COLOURS[t]
    return np.repeat(np.repeat(img, scale, axis=0), scale, axis=1)


def save_pattern_png(
    path: str | os.PathLike[str], config: OETConfig, goals: np.ndarray, *, scale: int = 1
) -> None:
    """Write goal cells as a PNG pattern (``scale`` pixels per cell side)."""
    from PIL import Image

    Image.fromarray(pattern_image(config, goals, scale=scale)).save(os.fspath(path), "PNG")


def preview(
    pattern: str | os.PathLike[str],
    config: OETConfig | None = None,
    *,
    scale: int = 8,
    seed: int = 0,
) -> np.ndarray:
    """The goals of a pattern as an image (see :func:`pattern_image`).

    Args:
        pattern: A pattern name or file.
        config: The config; default: the pattern's default counts
            (:func:`oet_gym.patterns.pattern_config`), or the default config.
        scale: Pixels per cell side.
        seed: Seed for patterns that draw random goals.
    """
    from oet_gym.config import make_config
    from oet_gym.patterns import PATTERNS, PatternContext, pattern_config
    from oet_gym.task.occupancy import OccupancyModel

    name = os.fspath(pattern)
    if config is None:
        named = PATTERNS.get(name)
        if named is not None and named.default_counts is not None:
            config = pattern_config(name)
        else:
            config = make_config(pattern=name)
    elif config.pattern != name:
        config = make_config(config, pattern=name)
    table = resolve_safe_distances(config)
    radii = np.array([b.radius_um for b in config.bead_types])
    occupancy = OccupancyModel(
        config.grid_shape,
        config.cell_um,
        table,
        radii,
        np.asarray(config.obstacle_cells, dtype=np.int64).reshape(-1, 2),
    )
    ctx = PatternContext(table, ~occupancy.static, occupancy.offsets)
    layout = get_pattern(name, config)(config, ctx, np.random.default_rng(seed))
    return pattern_image(config, layout.goals, scale=scale)
