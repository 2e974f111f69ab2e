"""Goal patterns, selectable by name in the config (``pattern=...``).

A pattern is a function ``(config, context, rng) -> (N, 2) goal cells`` in agent order
(all beads of type 0, then type 1, …). Every layout is checked by the task before an
episode starts (inside the grid, allowed for the bead's type, pairwise at least the safe
distance apart).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from oet_gym.config import OETConfig
from oet_gym.task.scenario import sample_layout


@dataclass(frozen=True)
class PatternContext:
    """What a pattern needs to know besides the config."""

    safe_distances: np.ndarray
    allowed: np.ndarray
    offsets: list[list[np.ndarray]]


PatternFn = Callable[[OETConfig, PatternContext, np.random.Generator], np.ndarray]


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


PATTERNS: dict[str, PatternFn] = {"random": random_pattern, "ring": ring_pattern}


def get_pattern(name: str) -> PatternFn:
    """The pattern function registered under ``name``.

    Raises:
        ValueError: for an unknown name (the message lists the known ones).
    """
    try:
        return PATTERNS[name]
    except KeyError:
        raise ValueError(f"pattern={name!r} is unknown: allowed {sorted(PATTERNS)}") from None
