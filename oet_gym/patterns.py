"""Goal patterns, selectable in the config (``pattern=NAME`` or ``pattern="file.json"``).

A pattern is a :class:`Pattern`: a function ``(config, context, rng) -> goals`` plus the
bead counts it supports. ``goals`` is an ``(N, 2)`` array of goal cells ``(row, col)`` in
agent order (all beads of type 0, then type 1, …), or a :class:`Layout` that may also fix
the start cells (a pattern with ``provides_starts=True``, e.g. ``crossing``). The task
then uses the pattern's starts instead of random ones, unless the config gives
``starts_um``; ``goals_um`` likewise overrides the pattern's goals.

Named patterns (the paper's Sec. IV-D, Figs. 8–9) give every bead type a *role* by size:
the non-empty types sorted by bead radius, largest first (ties by index). Each pattern
checks its counts when the config is built (:meth:`Pattern.check_counts`) and raises a
``ValueError`` naming the allowed range; whether the pattern fits the workspace is checked
when it is laid out. Pattern files (JSON or PNG) are read by :mod:`oet_gym.pattern_io`.

Every layout is validated before an episode (:func:`validate_layout`): goals inside the
grid, clear of the wall margin of their type, pairwise at least the safe distance apart,
one per bead. Patterns ignore ``obstacle_cells``; the task rejects a goal on one.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from oet_gym.config import BeadType, OETConfig, default_bead_types, make_config
from oet_gym.safe_distance import conflict_pairs
from oet_gym.task.grid import cell_centres
from oet_gym.task.scenario import sample_layout

__all__ = [
    "PATTERNS",
    "Layout",
    "Pattern",
    "PatternContext",
    "check_pattern",
    "default_counts",
    "get_pattern",
    "is_pattern_file",
    "layout_problem",
    "pattern_config",
    "validate_layout",
]

#: File suffixes read as pattern files (:mod:`oet_gym.pattern_io`).
PATTERN_FILE_SUFFIXES = (".json", ".png")


@dataclass(frozen=True)
class PatternContext:
    """What a pattern needs to know besides the config."""

    safe_distances: np.ndarray
    allowed: np.ndarray
    offsets: list[list[np.ndarray]]


@dataclass(frozen=True)
class Layout:
    """Goal cells and, optionally, start cells, ``(N, 2)`` ``(row, col)`` in agent order."""

    goals: np.ndarray
    starts: np.ndarray | None = None


def _any_counts(counts: list[int]) -> str | None:
    """The counts check of patterns that take any counts."""
    del counts
    return None


PatternFn = Callable[[OETConfig, PatternContext, np.random.Generator], "np.ndarray | Layout"]


@dataclass(frozen=True)
class Pattern:
    """A named goal pattern.

    Attributes:
        name: Registry name (or the file path of a file pattern).
        fn: ``(config, context, rng) -> goals`` or a :class:`Layout`.
        summary: One line for listings.
        counts: The supported counts, in words (documented in ``docs/patterns.md``).
        default_counts: Counts per role (largest type first), or None for any counts.
        provides_starts: The pattern fixes the start cells too.
        check: ``check(role_counts)`` returns a problem with the counts, or None.
        is_file: The pattern was read from a file (``name`` is its path).
    """

    name: str
    fn: PatternFn
    summary: str
    counts: str = "any counts that fit the workspace"
    default_counts: tuple[int, ...] | None = None
    provides_starts: bool = False
    check: Callable[[list[int]], str | None] = field(default=_any_counts)
    is_file: bool = False

    @property
    def source(self) -> str:
        """How messages name the pattern: ``pattern 'NAME'`` or ``pattern file 'PATH'``."""
        return f"pattern file {self.name!r}" if self.is_file else f"pattern {self.name!r}"

    def __call__(self, config: OETConfig, ctx: PatternContext, rng: np.random.Generator) -> Layout:
        """Lay the pattern out; always returns a :class:`Layout` of int64 cells.

        Raises:
            ValueError: if the counts are unsupported, the pattern does not fit, or it
                returns arrays of the wrong shape.
        """
        self.check_counts(config)
        out = self.fn(config, ctx, rng)
        layout = out if isinstance(out, Layout) else Layout(np.asarray(out))
        goals = np.asarray(layout.goals, dtype=np.int64)
        starts = None if layout.starts is None else np.asarray(layout.starts, dtype=np.int64)
        for what, cells in (("goals", goals), ("starts", starts)):
            if cells is not None and cells.shape != (config.n_beads, 2):
                raise ValueError(
                    f"pattern {self.name!r} returned {what} of shape {cells.shape}, "
                    f"expected {(config.n_beads, 2)}"
                )
        return Layout(goals, starts)

    def check_counts(self, config: OETConfig) -> None:
        """Raise ValueError if the config's bead counts are outside the supported range."""
        roles = _roles(config)
        problem = self.check([config.bead_counts[t] for t in roles])
        if problem is not None:
            names = [config.type_names[t] for t in roles]
            raise ValueError(
                f"pattern={self.name!r} does not support bead_counts={config.bead_counts}: "
                f"{problem} (non-empty types by size: {names}); it supports {self.counts}"
            )


def _roles(config: OETConfig) -> list[int]:
    """Indices of the non-empty bead types, largest bead first (ties by index)."""
    types = [t for t in range(config.n_types) if config.bead_counts[t] > 0]
    return sorted(types, key=lambda t: (-config.bead_types[t].radius_um, t))


# ---------------------------------------------------------------------- validation
def layout_problem(
    cells: np.ndarray,
    config: OETConfig,
    table: np.ndarray,
    *,
    what: str = "goal",
    allowed: np.ndarray | None = None,
) -> str | None:
    """The first rule a layout breaks, in words, or None if it is feasible.

    Rules, in this order: every cell inside the grid; its centre at least the bead's
    radius from the wall; not on a cell that ``allowed`` (``(T, H, W)`` bool, optional)
    forbids for its type; every pair of centres at least ``r_s[i][j]`` apart.

    Args:
        cells: ``(N, 2)`` ``(row, col)`` in agent order.
        config: The config (grid, cell size, bead types and counts).
        table: The safe-distance table in µm.
        what: ``"goal"`` or ``"start"``, for the message.
        allowed: Optional per-type allowed cells (e.g. obstacles removed).
    """
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    types = np.asarray(config.agent_types, dtype=np.int64)
    names = config.type_names
    rows, cols = config.grid_shape
    cell = config.cell_um
    w, h = config.workspace_um
    for i, (r, c) in enumerate(cells.tolist()):
        t = int(types[i])
        at = f"{what} {i} ({names[t]}) at ({r}, {c})"
        if not (0 <= r < rows and 0 <= c < cols):
            return f"{at} is outside the {rows}x{cols} grid (rows 0-{rows - 1}, cols 0-{cols - 1})"
        x, y = (c + 0.5) * cell, (r + 0.5) * cell
        gap = min(x, y, w - x, h - y)
        radius = config.bead_types[t].radius_um
        if gap < radius:
            return (
                f"{at} is {gap:.1f} µm from the wall, {radius - gap:.1f} µm closer than the "
                f"bead's radius {radius:.1f} µm"
            )
        if allowed is not None and not allowed[t, r, c]:
            return f"{at} is on a cell blocked for its type (an obstacle)"
    pos = cell_centres(cells, cell)
    pairs = conflict_pairs(pos, types, table)
    if pairs:
        i, j = pairs[0]
        d = float(np.hypot(*(pos[i] - pos[j])))
        need = float(table[types[i], types[j]])
        (ri, ci), (rj, cj) = cells[i].tolist(), cells[j].tolist()
        return (
            f"{what} {i} ({names[types[i]]}) at ({ri}, {ci}) and {what} {j} "
            f"({names[types[j]]}) at ({rj}, {cj}) are {d:.1f} µm apart, {need - d:.1f} µm "
            f"closer than r_s = {need:.1f} µm"
        )
    return None


def validate_layout(
    cells: np.ndarray,
    config: OETConfig,
    table: np.ndarray,
    *,
    source: str,
    what: str = "goal",
    allowed: np.ndarray | None = None,
) -> None:
    """Raise ValueError ``"{source}: {problem}"`` if :func:`layout_problem` finds one.

    Also checks that there is one cell per bead (``(N, 2)`` with ``N = config.n_beads``).
    """
    cells = np.asarray(cells)
    if cells.shape != (config.n_beads, 2):
        raise ValueError(
            f"{source}: {cells.shape[0] if cells.ndim else 0} {what}s for {config.n_beads} beads"
        )
    problem = layout_problem(cells, config, table, what=what, allowed=allowed)
    if problem is not None:
        raise ValueError(f"{source}: {problem}")


# ---------------------------------------------------------------------- fitting
def _snap(xy: np.ndarray, cell_um: float) -> np.ndarray:
    """``(N, 2)`` (x, y) µm → the cells that contain them, ``(row, col)``."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return np.floor(xy[:, ::-1] / cell_um).astype(np.int64)


def _fit(
    name: str,
    config: OETConfig,
    table: np.ndarray,
    build: Callable[[float, float], np.ndarray],
    steps: Iterable[float],
    extent: Callable[[float, float], float],
) -> np.ndarray:
    """The first feasible snapped layout of ``build(grow, shift)`` over growing sizes.

    ``build`` returns ``(N, 2)`` positions in µm in agent order for a growth ``grow``
    (µm added to every spacing) and a sub-cell shift of the whole pattern;
    ``extent(grow, shift)`` is the radius it needs from the workspace centre. Spacings grow
    until the layout no longer fits.
    """
    cell = config.cell_um
    w, h = config.workspace_um
    room = min(w, h) / 2.0
    growths = list(steps)
    for grow in growths:
        for shift in (0.0, 0.25 * cell, 0.5 * cell):
            if extent(grow, shift) > room:
                continue
            cells = _snap(build(grow, shift), cell)
            if layout_problem(cells, config, table) is None:
                return cells
    need = extent(0.0, 0.0)
    why = (
        f"it needs a radius of at least {need:.0f} µm around the centre, the {w:g}×{h:g} µm "
        f"workspace has {room:.0f} µm"
        if need > room
        else f"no spacing up to {growths[-1]:g} µm above r_s puts it on cell centres inside "
        f"the {w:g}×{h:g} µm workspace"
    )
    raise ValueError(
        f"pattern {name!r} does not fit with bead_counts={config.bead_counts}: {why}; use "
        "fewer beads or a larger grid"
    )


def _growths(cell_um: float) -> np.ndarray:
    """Spacing growths tried by :func:`_fit`: 0 to 2.5 cells in steps of 1/10 cell."""
    return np.arange(26) * (cell_um / 10.0)


def _ring_radius(n: int, chord: float, inner: float = 0.0) -> float:
    """Radius at which ``n`` beads evenly spaced on a circle are ``chord`` apart (≥ inner)."""
    if n <= 1:
        return inner
    return max(inner, chord / (2.0 * math.sin(math.pi / n)))


def _spread(total: int, parts: int) -> list[int]:
    """``total`` split over ``parts`` as evenly as possible, the first parts larger."""
    return [total // parts + (k < total % parts) for k in range(parts)]


def _agent_slots(config: OETConfig) -> list[int]:
    """Index of the first bead of every type in agent order."""
    return [int(x) for x in np.cumsum([0, *config.bead_counts[:-1]])]


def _bead_extent(config: OETConfig) -> float:
    """Largest radius of a non-empty type plus half a cell diagonal (room for snapping)."""
    radius = max(config.bead_types[t].radius_um for t in _roles(config))
    return radius + config.cell_um / math.sqrt(2.0)


# ---------------------------------------------------------------------- patterns
def random_pattern(config: OETConfig, ctx: PatternContext, rng: np.random.Generator) -> np.ndarray:
    """Random feasible goals."""
    return sample_layout(
        np.asarray(config.agent_types),
        ctx.safe_distances,
        config.cell_um,
        ctx.allowed,
        ctx.offsets,
        rng,
        what="goal",
    )


def ring_pattern(config: OETConfig, ctx: PatternContext, rng: np.random.Generator) -> np.ndarray:
    """Concentric rings around the workspace centre, one ring per bead type (smallest inside).

    Ring radii are the smallest that keep neighbours on a ring and beads on adjacent rings
    at their safe distance plus one cell diagonal (room for snapping to cell centres).
    """
    del rng
    cell = config.cell_um
    margin = cell * math.sqrt(2.0)
    table = ctx.safe_distances
    types = [
        t for t in np.argsort([b.radius_um for b in config.bead_types]) if config.bead_counts[t] > 0
    ]
    radius = 0.0
    prev: int | None = None
    radii: dict[int, float] = {}
    for t in types:
        n = config.bead_counts[t]
        need_own = (table[t, t] + margin) / (2.0 * math.sin(math.pi / n)) if n > 1 else 0.0
        need_gap = radius + table[prev, t] + margin if prev is not None else 0.0
        radius = max(need_own, need_gap)
        radii[t] = radius
        prev = t
    w, h = config.workspace_um
    cx, cy = w / 2.0, h / 2.0
    widest = max(radii.values(), default=0.0)
    fit = min(cx, cy) - max(b.radius_um for b in config.bead_types) - cell
    if widest > fit:
        raise ValueError(
            f"pattern='ring' does not fit: its outer ring needs a radius of {widest:.0f} µm, "
            f"the {w:g}×{h:g} µm workspace allows {fit:.0f} µm; use fewer beads or a larger grid"
        )
    goals = np.zeros((config.n_beads, 2), dtype=np.int64)
    start = 0
    for t, n in enumerate(config.bead_counts):
        for j in range(n):
            ang = 2.0 * math.pi * j / n + (0.5 * math.pi / max(n, 1)) * t
            x = cx + radii.get(t, 0.0) * math.cos(ang)
            y = cy + radii.get(t, 0.0) * math.sin(ang)
            goals[start + j] = (int(y // cell), int(x // cell))
        start += n
    return goals


def _triangle(n: int, d: float) -> np.ndarray:
    """``(n, 2)`` (along, across) offsets of a triangle of beads ``d`` apart, apex at 0.

    Row ``i`` (``i + 1`` beads) lies ``i·d·√3/2`` behind the apex; the last row may be
    partial (centred).
    """
    out: list[tuple[float, float]] = []
    row = 0
    while len(out) < n:
        k = min(row + 1, n - len(out))
        out += [(row * d * math.sqrt(3.0) / 2.0, (j - (k - 1) / 2.0) * d) for j in range(k)]
        row += 1
    return np.asarray(out)


def crossing_pattern(config: OETConfig, ctx: PatternContext, rng: np.random.Generator) -> Layout:
    """The paper's Fig. 8 "checkers" test: clusters cross to the opposite side.

    Each type's beads start in a triangle, apex outwards as on a Chinese-checkers star,
    pushed as far out as the walls allow: the largest type in the upper left, the next on
    the right, the smallest at the bottom. Each must reach the triangle at the opposite
    point (lower right, left, top). Goals are the point reflection of the starts through
    the workspace centre, so all clusters meet in the middle.
    """
    del rng
    roles = _roles(config)
    table = ctx.safe_distances
    w, h = config.workspace_um
    centre = np.array([w / 2.0, h / 2.0])
    slots = _agent_slots(config)
    pad = _bead_extent(config)

    def extent(grow: float, shift: float) -> float:
        depth = max(
            float(_triangle(config.bead_counts[t], float(table[t, t]) + grow)[:, 0].max())
            for t in roles
        )
        return depth + pad + shift

    def build(grow: float, shift: float) -> np.ndarray:
        xy = np.zeros((config.n_beads, 2))
        for k, t in enumerate(roles):
            tri = _triangle(config.bead_counts[t], float(table[t, t]) + grow)
            # goal point of role k: opposite its start at 225° + 120°·k (y down)
            phi = math.radians(225.0 + 120.0 * k + 180.0)
            u = np.array([math.cos(phi), math.sin(phi)])
            v = np.array([-u[1], u[0]])
            with np.errstate(divide="ignore"):
                reach = np.min((centre - pad) / np.abs(u))
            pts = centre + (reach - shift - tri[:, :1]) * u + tri[:, 1:] * v
            xy[slots[t] : slots[t] + len(tri)] = pts
        return xy

    goals = _fit("crossing", config, table, build, _growths(config.cell_um), extent)
    rows, cols = config.grid_shape
    starts = np.stack([rows - 1 - goals[:, 0], cols - 1 - goals[:, 1]], axis=1)
    return Layout(goals, starts)


def _check_crossing(counts: list[int]) -> str | None:
    if len(counts) > 3:
        return f"{len(counts)} non-empty types, at most 3"
    if max(counts) > 10:
        return f"{max(counts)} beads of one type, at most 10"
    return None


def pinwheel_pattern(
    config: OETConfig, ctx: PatternContext, rng: np.random.Generator
) -> np.ndarray:
    """The paper's Fig. 9(a): two types alternating on the four curved blades of a pinwheel.

    The larger beads (L of them) and the smaller (S) are dealt to the blades as evenly as
    possible; along each blade, from the centre outwards, the types alternate, starting
    with the type that has more beads on that blade (the smaller on a tie). With the
    paper's 8 large and 12 small beads every blade reads small-large-small-large-small.
    """
    del rng
    big, small = _roles(config)
    table = ctx.safe_distances
    w, h = config.workspace_um
    cx, cy = w / 2.0, h / 2.0
    n_blades = 4
    per_big = _spread(config.bead_counts[big], n_blades)
    per_small = _spread(config.bead_counts[small], n_blades)
    blades: list[list[int]] = []
    for nb, ns in zip(per_big, per_small, strict=True):
        first, second = (big, small) if nb > ns else (small, big)
        blades.append([first if i % 2 == 0 else second for i in range(nb + ns)])
    longest = max(len(b) for b in blades)
    step = float(table[big, small])
    inner = max(float(table[t, u]) for t in (big, small) for u in (big, small)) / math.sqrt(2.0)
    twist = math.radians(25.0)  # angle between a blade and the radial direction
    slots = _agent_slots(config)
    pad = _bead_extent(config)

    def extent(grow: float, shift: float) -> float:
        return inner + grow + shift + (longest - 1) * (step + grow) * math.cos(twist) + pad

    def build(grow: float, shift: float) -> np.ndarray:
        xy = np.zeros((config.n_beads, 2))
        taken = {big: 0, small: 0}
        r0 = inner + grow + shift
        for b, blade in enumerate(blades):
            theta = 2.0 * math.pi * b / n_blades - math.pi / 2.0
            r = r0
            for t in blade:
                xy[slots[t] + taken[t]] = (cx + r * math.cos(theta), cy + r * math.sin(theta))
                taken[t] += 1
                # next bead one spacing on, at the twist angle to the radius
                s = step + grow
                dr = s * math.cos(twist)
                theta += s * math.sin(twist) / (r + dr / 2.0)
                r += dr
        return xy

    return _fit("pinwheel", config, table, build, _growths(config.cell_um), extent)


def _check_pinwheel(counts: list[int]) -> str | None:
    if len(counts) != 2:
        return f"{len(counts)} non-empty types, exactly 2"
    big, small = counts
    if big > 8:
        return f"{big} large beads, at most 8 (2 per blade)"
    if small > 12:
        return f"{small} small beads, at most 12 (3 per blade)"
    if abs(big - small) > 4:
        return f"the two counts differ by {abs(big - small)}, at most 4 (the types alternate)"
    return None


def lobule_pattern(config: OETConfig, ctx: PatternContext, rng: np.random.Generator) -> np.ndarray:
    """The paper's Fig. 9(b): a radial pattern mimicking a hepatic lobule.

    The largest type forms radial cords (hepatocyte plates) on ``K = min(6, C)`` spokes
    around an empty central vein; the smallest type sits on the bisectors between the
    cords (sinusoids); with three types, the middle one lines the central vein as a ring.
    """
    del rng
    roles = _roles(config)
    table = ctx.safe_distances
    w, h = config.workspace_um
    cx, cy = w / 2.0, h / 2.0
    cord = roles[0]
    between = roles[-1] if len(roles) > 1 else None
    vein = roles[1] if len(roles) == 3 else None
    n_spokes = min(6, config.bead_counts[cord])
    cords = _spread(config.bead_counts[cord], n_spokes)
    gaps = _spread(config.bead_counts[between], n_spokes) if between is not None else []
    slots = _agent_slots(config)
    pad = _bead_extent(config)
    lumen = 2.0 * config.cell_um  # radius of the empty central vein

    def radii(grow: float, shift: float) -> tuple[float, float, float]:
        r_vein = 0.0
        r_cord = _ring_radius(n_spokes, float(table[cord, cord]) + grow, lumen) + shift
        if vein is not None:
            n_v = config.bead_counts[vein]
            r_vein = _ring_radius(n_v, float(table[vein, vein]) + grow, lumen) + shift
            r_cord = max(r_cord, r_vein + float(table[vein, cord]) + grow)
        r_between = r_cord
        if between is not None:
            half = math.sin(math.pi / (2 * n_spokes)) if n_spokes > 1 else 1.0
            r_between = max(r_cord, (float(table[between, cord]) + grow) / (2.0 * half))
            if vein is not None:
                r_between = max(r_between, r_vein + float(table[vein, between]) + grow)
        return r_vein, r_cord, r_between

    def extent(grow: float, shift: float) -> float:
        _, r_cord, r_between = radii(grow, shift)
        far = r_cord + (max(cords) - 1) * (float(table[cord, cord]) + grow)
        if gaps:
            assert between is not None
            s = float(table[between, between]) + grow
            far = max(far, r_between + (max(gaps) - 1) * s)
        return far + pad

    def build(grow: float, shift: float) -> np.ndarray:
        xy = np.zeros((config.n_beads, 2))
        r_vein, r_cord, r_between = radii(grow, shift)
        lines = [(cord, cords, r_cord, 0.0)]
        if between is not None:
            lines.append((between, gaps, r_between, math.pi / n_spokes))
        for t, per, r0, offset in lines:
            k = slots[t]
            s = float(table[t, t]) + grow
            for spoke, m in enumerate(per):
                theta = 2.0 * math.pi * spoke / n_spokes - math.pi / 2.0 + offset
                for i in range(m):
                    r = r0 + i * s
                    xy[k] = (cx + r * math.cos(theta), cy + r * math.sin(theta))
                    k += 1
        if vein is not None:
            n_v = config.bead_counts[vein]
            for j in range(n_v):
                theta = 2.0 * math.pi * j / n_v - math.pi / 2.0 + math.pi / n_spokes
                xy[slots[vein] + j] = (cx + r_vein * math.cos(theta), cy + r_vein * math.sin(theta))
        return xy

    return _fit("lobule", config, table, build, _growths(config.cell_um), extent)


def _check_lobule(counts: list[int]) -> str | None:
    if len(counts) > 3:
        return f"{len(counts)} non-empty types, at most 3"
    if not 3 <= counts[0] <= 18:
        return f"{counts[0]} cord beads (largest type), 3 to 18"
    spokes = min(6, counts[0])
    if len(counts) > 1 and counts[-1] > min(12, 3 * spokes):
        return (
            f"{counts[-1]} beads between the cords (smallest type), at most 12 and 3 per "
            f"spoke ({3 * spokes} for {spokes} spokes)"
        )
    if len(counts) == 3 and counts[1] > 6:
        return f"{counts[1]} beads lining the central vein (middle type), at most 6"
    return None


def vascular_pattern(
    config: OETConfig, ctx: PatternContext, rng: np.random.Generator
) -> np.ndarray:
    """The paper's Fig. 9(c): nested rings mimicking a vessel wall around an empty lumen.

    One ring per type, smallest type innermost (intima, media, adventitia); neighbours on
    a ring and beads on adjacent rings at least their safe distance apart, and each ring
    turned half a step against the one inside.
    """
    del rng
    rings = _roles(config)[::-1]
    table = ctx.safe_distances
    w, h = config.workspace_um
    cx, cy = w / 2.0, h / 2.0
    slots = _agent_slots(config)
    pad = _bead_extent(config)
    lumen = 3.0 * config.cell_um

    def radii(grow: float, shift: float) -> list[float]:
        out: list[float] = []
        for k, t in enumerate(rings):
            n = config.bead_counts[t]
            r = _ring_radius(n, float(table[t, t]) + grow, lumen + shift)
            if k:
                r = max(r, out[-1] + float(table[rings[k - 1], t]) + grow)
            out.append(r)
        return out

    def build(grow: float, shift: float) -> np.ndarray:
        xy = np.zeros((config.n_beads, 2))
        for k, (t, r) in enumerate(zip(rings, radii(grow, shift), strict=True)):
            n = config.bead_counts[t]
            for j in range(n):
                theta = 2.0 * math.pi * (j + 0.5 * k) / n - math.pi / 2.0
                xy[slots[t] + j] = (cx + r * math.cos(theta), cy + r * math.sin(theta))
        return xy

    return _fit(
        "vascular",
        config,
        table,
        build,
        _growths(config.cell_um),
        lambda grow, shift: radii(grow, shift)[-1] + pad,
    )


def _check_vascular(counts: list[int]) -> str | None:
    if len(counts) > 3:
        return f"{len(counts)} non-empty types, at most 3"
    for n, label in zip(counts[::-1], ("inner", "middle", "outer"), strict=False):
        if not 3 <= n <= 12:
            return f"{n} beads on the {label} ring, 3 to 12"
    return None


PATTERNS: dict[str, Pattern] = {
    "random": Pattern("random", random_pattern, "random feasible goals"),
    "ring": Pattern("ring", ring_pattern, "one ring per type around the centre, smallest inside"),
    "crossing": Pattern(
        "crossing",
        crossing_pattern,
        "Fig. 8 checkers test: triangles of each type cross to the opposite side",
        counts="1 to 3 non-empty types, 1 to 10 beads each",
        default_counts=(5, 5, 5),
        provides_starts=True,
        check=_check_crossing,
    ),
    "pinwheel": Pattern(
        "pinwheel",
        pinwheel_pattern,
        "Fig. 9(a) pinwheel: two types alternating on four blades",
        counts=(
            "exactly 2 non-empty types: 1 to 8 large and 1 to 12 small beads, differing by "
            "at most 4"
        ),
        default_counts=(8, 12),
        check=_check_pinwheel,
    ),
    "lobule": Pattern(
        "lobule",
        lobule_pattern,
        "Fig. 9(b) hepatic lobule: radial cords, another type between, central vein",
        counts=(
            "1 to 3 non-empty types: 3 to 18 cord beads (largest type) on min(6, cords) "
            "spokes, 0 to 12 between the cords (smallest type; at most 3 per spoke), 1 to 6 "
            "lining the vein (middle type)"
        ),
        default_counts=(12, 6),
        check=_check_lobule,
    ),
    "vascular": Pattern(
        "vascular",
        vascular_pattern,
        "Fig. 9(c) vessel wall: nested rings around an empty lumen, smallest type inside",
        counts="1 to 3 non-empty types, 3 to 12 beads each",
        default_counts=(8, 6, 6),
        check=_check_vascular,
    ),
}


def is_pattern_file(pattern: str) -> bool:
    """Whether a ``pattern`` value names a file (it ends in ``.json`` or ``.png``)."""
    return isinstance(pattern, str) and pattern.lower().endswith(PATTERN_FILE_SUFFIXES)


def get_pattern(name: str | os.PathLike[str], config: OETConfig | None = None) -> Pattern:
    """The pattern registered under ``name``, or the pattern of a JSON/PNG file.

    Args:
        name: A registry name or a path ending in ``.json`` / ``.png``.
        config: Needed to read a file (type names, grid); ignored for names.

    Raises:
        ValueError: for an unknown name (the message lists the known ones) or a bad file.
    """
    name = os.fspath(name)
    if is_pattern_file(name):
        if config is None:
            raise ValueError(f"pattern file {name!r}: reading it needs the config")
        from oet_gym.pattern_io import file_pattern

        return file_pattern(name, config)
    try:
        return PATTERNS[name]
    except KeyError:
        raise ValueError(
            f"pattern={name!r} is unknown: allowed {sorted(PATTERNS)} or a .json/.png file"
        ) from None


def check_pattern(config: OETConfig) -> None:
    """The config-time check of ``config.pattern``: its counts, or the whole file.

    A named pattern checks the bead counts against its range; a file is read and its
    goals (and starts) validated with :func:`validate_layout`.

    Raises:
        ValueError: starting with ``pattern``, naming the problem.
    """
    pattern = get_pattern(config.pattern, config)
    pattern.check_counts(config)


def default_counts(name: str, bead_types: Iterable[BeadType] | None = None) -> tuple[int, ...]:
    """Bead counts for a named pattern's defaults, in the order of ``bead_types``.

    The pattern's default counts are per role (largest type first); they go to the
    largest, the smallest and then the middle bead types, so with the default types
    ``pinwheel`` gives ``(12, 0, 8)``: 12 × ps10 and 8 × ps20.

    Args:
        name: A registered pattern name.
        bead_types: :class:`~oet_gym.config.BeadType` s (default: the paper's three).

    Raises:
        ValueError: for an unknown name, a pattern without defaults, or too few types.
    """
    pattern = get_pattern(name)
    types = list(default_bead_types() if bead_types is None else bead_types)
    if pattern.default_counts is None:
        raise ValueError(f"pattern {name!r} has no default counts (it takes any)")
    roles = sorted(range(len(types)), key=lambda t: (-types[t].radius_um, t))
    if len(pattern.default_counts) > len(roles):
        raise ValueError(
            f"pattern {name!r} needs {len(pattern.default_counts)} bead types, got {len(roles)}"
        )
    # largest, smallest, then the middle ones
    order = [roles[0], *roles[1:][::-1]]
    counts = [0] * len(types)
    picked = order[: len(pattern.default_counts)]
    for t, n in zip(sorted(picked, key=roles.index), pattern.default_counts, strict=True):
        counts[t] = n
    return tuple(counts)


def pattern_config(
    name: str, config: OETConfig | Mapping[str, object] | None = None, **overrides: object
) -> OETConfig:
    """A config for a named pattern with its default counts (overrides win).

    >>> pattern_config("pinwheel").bead_counts
    (12, 0, 8)
    """
    base = make_config(config) if config is not None else OETConfig()
    counts = default_counts(name, base.bead_types)
    return make_config(base, **{"pattern": name, "bead_counts": counts, **overrides})
