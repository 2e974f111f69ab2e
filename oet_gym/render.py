"""Read-only views of a :class:`~oet_gym.task.snapshot.TaskSnapshot`: RGB frames and text.

Pure numpy (works headless). Beads are filled discs coloured by type, their ring
electrodes thin annuli in the same hue, goals hollow squares, impurities grey discs, failed
beads dark red.
"""

from __future__ import annotations

import numpy as np

from oet_gym.config import OETConfig
from oet_gym.task.snapshot import ACTIVE, ARRIVED, TaskSnapshot

#: Colours per bead type (cycled), RGB.
TYPE_COLOURS = np.array(
    [
        (31, 119, 180),
        (44, 160, 44),
        (255, 127, 14),
        (148, 103, 189),
        (23, 190, 207),
        (188, 189, 34),
    ],
    dtype=np.uint8,
)
_BACKGROUND = np.array((250, 250, 250), dtype=np.uint8)
_GRID = np.array((232, 232, 232), dtype=np.uint8)
_DEBRIS = np.array((120, 120, 120), dtype=np.uint8)
_FAILED = np.array((140, 20, 20), dtype=np.uint8)


def _disc(
    img: np.ndarray,
    cx: float,
    cy: float,
    r_out: float,
    r_in: float,
    colour: np.ndarray,
    alpha: float = 1.0,
) -> None:
    h, w, _ = img.shape
    x0, x1 = max(0, int(cx - r_out - 1)), min(w, int(cx + r_out + 2))
    y0, y1 = max(0, int(cy - r_out - 1)), min(h, int(cy + r_out + 2))
    if x0 >= x1 or y0 >= y1:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1]
    d2 = (xx + 0.5 - cx) ** 2 + (yy + 0.5 - cy) ** 2
    mask = (d2 <= r_out * r_out) & (d2 >= r_in * r_in)
    region = img[y0:y1, x0:x1]
    region[mask] = (alpha * colour + (1.0 - alpha) * region[mask]).astype(np.uint8)


def render_rgb(config: OETConfig, snapshot: TaskSnapshot, px_per_um: float = 2.0) -> np.ndarray:
    """An ``(H, W, 3)`` uint8 frame of the workspace."""
    cell = snapshot.cell_um
    rows, cols = snapshot.grid_shape
    s = px_per_um
    img = np.empty((round(rows * cell * s), round(cols * cell * s), 3), dtype=np.uint8)
    img[:] = _BACKGROUND
    step = max(1, round(cell * s))
    img[::step, :] = _GRID
    img[:, ::step] = _GRID
    for r, c in snapshot.obstacle_cells:
        img[
            int(r * cell * s) : int((r + 1) * cell * s), int(c * cell * s) : int((c + 1) * cell * s)
        ] = _DEBRIS
    ph = config.physics
    for t in range(len(snapshot.type_names)):
        colour = TYPE_COLOURS[t % len(TYPE_COLOURS)]
        for r, c in snapshot.free_goals[t]:
            x0, y0 = int(c * cell * s), int(r * cell * s)
            x1, y1 = int((c + 1) * cell * s) - 1, int((r + 1) * cell * s) - 1
            img[y0 : y1 + 1, [x0, x1]] = colour
            img[[y0, y1], x0 : x1 + 1] = colour
    for x, y, rad in snapshot.debris:
        _disc(img, x * s, y * s, rad * s, 0.0, _DEBRIS)
    for i in range(snapshot.n_agents):
        t = int(snapshot.agent_types[i])
        bead = config.bead_types[t]
        colour = TYPE_COLOURS[t % len(TYPE_COLOURS)]
        status = int(snapshot.status[i])
        if status in (ACTIVE, ARRIVED):
            tx, ty = snapshot.trap_positions_um[i]
            _disc(
                img,
                tx * s,
                ty * s,
                ph.ring_outer_radius(bead) * s,
                ph.ring_inner_radius(bead) * s,
                colour,
                0.35,
            )
        bx, by = snapshot.bead_positions_um[i]
        fill = colour if status in (ACTIVE, ARRIVED) else _FAILED
        _disc(img, bx * s, by * s, bead.radius_um * s, 0.0, fill)
        if status == ARRIVED:
            _disc(
                img,
                bx * s,
                by * s,
                bead.radius_um * s * 0.35,
                0.0,
                np.array((255, 255, 255), np.uint8),
            )
    return img


def render_ansi(snapshot: TaskSnapshot) -> str:
    """A text grid of the workspace.

    A bead is the letter of its type (a, b, c, …), upper case when arrived; goals ``+``,
    obstacles ``#``, impurity cells ``*``, failed beads ``x``.
    """
    rows, cols = snapshot.grid_shape
    grid = [["." for _ in range(cols)] for _ in range(rows)]
    for r, c in snapshot.obstacle_cells:
        grid[r][c] = "#"
    for goals in snapshot.free_goals:
        for r, c in goals:
            grid[r][c] = "+"
    cell = snapshot.cell_um
    for x, y, _ in snapshot.debris:
        r, c = int(min(rows - 1, y // cell)), int(min(cols - 1, x // cell))
        grid[r][c] = "*"
    letters = "abcdefghij"
    for i in range(snapshot.n_agents):
        r, c = (int(v) for v in snapshot.cells[i])
        status = int(snapshot.status[i])
        t = int(snapshot.agent_types[i])
        if status == ACTIVE:
            grid[r][c] = letters[t % 10]
        elif status == ARRIVED:
            grid[r][c] = letters[t % 10].upper()
        else:
            grid[r][c] = "x"
    legend = "  ".join(f"{letters[t % 10]}={n}" for t, n in enumerate(snapshot.type_names))
    return f"step {snapshot.step}  {legend}\n" + "\n".join("".join(row) for row in grid) + "\n"
