"""Read-only views of a :class:`~oet_gym.task.snapshot.TaskSnapshot`: frames, text, a window.

Nothing here changes the state: the functions take a snapshot (and the config, for the ring
geometry) and return a new image. numpy only at import; the microscope blur imports
:mod:`scipy.ndimage` and the window :mod:`pygame` when first used.

Two picture styles:

* **schematic** (``render_mode="rgb_array"``, :func:`render_rgb`): light background with
  the cell grid; beads are discs coloured by type at their continuous positions, their ring
  electrodes translucent annuli in the same hue at the trap positions (radii from
  :meth:`~oet_gym.config.PhysicsConfig.ring_inner_radius` and
  :meth:`~oet_gym.config.PhysicsConfig.ring_outer_radius`), free goals outlined markers
  (square, diamond, circle, cross, … by type), impurities grey discs, static obstacles grey
  cells, failed beads dark red, arrived beads with a white centre, recent positions fading
  trails, a 100 µm scale bar at the bottom right.
* **microscope** (``render_mode="microscope"``, :func:`render_microscope`): what the rig's
  camera shows: grey background, dark beads with a bright halo, lit rings, impurities as
  faint dark specks, a mild Gaussian blur and vignetting. Goals are not drawn (the camera
  does not see them). Deterministic: noise only with ``noise_std > 0`` and an explicit
  generator.

Scale: ``px_per_um`` pixels per µm, default :data:`DEFAULT_PX_PER_UM` = 2: the default
32 × 32 workspace of 10 µm cells (320 µm) gives a 640 × 640 frame, the smallest bead (ps10,
10 µm) is 20 px across and its ring 12 px wide. Larger scales (4–8 px/µm) give finer
pictures but frames of 1280–2560 px a side, heavy for GIFs of whole episodes.
"""

from __future__ import annotations

import os
import sys
import warnings
from collections import deque
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np

from oet_gym.config import OETConfig
from oet_gym.plots import TrajectoryRecorder
from oet_gym.task.snapshot import ACTIVE, ARRIVED, TaskSnapshot

__all__ = [
    "DEFAULT_PX_PER_UM",
    "DEFAULT_TRAIL_STEPS",
    "TYPE_COLOURS",
    "Renderer",
    "TrajectoryRecorder",
    "render_ansi",
    "render_microscope",
    "render_rgb",
]

Style = Literal["schematic", "microscope"]

#: Pixels per µm of every frame unless told otherwise (see the module docstring).
DEFAULT_PX_PER_UM = 2.0
#: Steps of past positions a trail shows.
DEFAULT_TRAIL_STEPS = 10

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
#: Goal marker shape per bead type (cycled).
GOAL_MARKERS = ("square", "diamond", "circle", "cross")
_BACKGROUND = np.array((250, 250, 250), dtype=np.float32)
_GRID = np.array((232, 232, 232), dtype=np.float32)
_DEBRIS = np.array((120, 120, 120), dtype=np.float32)
_FAILED = np.array((140, 20, 20), dtype=np.float32)
_WHITE = np.array((255, 255, 255), dtype=np.float32)
_BLACK = np.array((30, 30, 30), dtype=np.float32)
_RING_ALPHA = 0.35
_TRAIL_ALPHA = 0.7
_SCALE_BAR_UM = 100.0

# Microscope grey levels (0 = black, 1 = white) and optics.
_MIC_BACKGROUND = 0.55
_MIC_RING = 0.30
_MIC_RING_TINT = np.array((0.92, 1.0, 0.95), dtype=np.float32)
_MIC_BEAD_RIM = 0.12
_MIC_BEAD_CENTRE = 0.30
_MIC_HALO = 0.30
_MIC_HALO_WIDTH = 0.3  # × bead radius
_MIC_DEBRIS = 0.32
_MIC_BLUR_UM = 0.6
_MIC_VIGNETTE = 0.2


# ---------------------------------------------------------------------------- primitives
def _window(
    shape: tuple[int, ...], cx: float, cy: float, reach: float
) -> tuple[slice, slice, np.ndarray, np.ndarray] | None:
    """The pixel box within ``reach`` of ``(cx, cy)`` and the offsets of its pixel centres."""
    h, w = shape[0], shape[1]
    x0, x1 = max(0, int(cx - reach - 1)), min(w, int(cx + reach + 2))
    y0, y1 = max(0, int(cy - reach - 1)), min(h, int(cy + reach + 2))
    if x0 >= x1 or y0 >= y1:
        return None
    dx = np.arange(x0, x1, dtype=np.float32) + 0.5 - cx
    dy = np.arange(y0, y1, dtype=np.float32)[:, None] + 0.5 - cy
    return slice(y0, y1), slice(x0, x1), dx, dy


def _annulus(d: np.ndarray, r_out: float, r_in: float = 0.0) -> np.ndarray:
    """Anti-aliased coverage in ``[0, 1]`` of ``r_in <= d <= r_out`` (pixel units)."""
    cov = np.clip(r_out - d + 0.5, 0.0, 1.0)
    if r_in > 0.0:
        cov *= np.clip(d - r_in + 0.5, 0.0, 1.0)
    return cov


def _blend(img: np.ndarray, rows: slice, cols: slice, cov: np.ndarray, colour: np.ndarray) -> None:
    """Paint ``colour`` over ``img[rows, cols]`` with per-pixel opacity ``cov``."""
    region = img[rows, cols]
    region += cov[..., None] * (colour - region)


def _disc(
    img: np.ndarray,
    cx: float,
    cy: float,
    r_out: float,
    r_in: float,
    colour: np.ndarray,
    alpha: float = 1.0,
) -> None:
    win = _window(img.shape, cx, cy, r_out)
    if win is None:
        return
    rows, cols, dx, dy = win
    _blend(img, rows, cols, alpha * _annulus(np.hypot(dx, dy), r_out, r_in), colour)


def _marker(
    img: np.ndarray, cx: float, cy: float, r: float, shape: str, colour: np.ndarray
) -> None:
    """An outlined marker of half-size ``r`` px, lines about 1.5 px wide."""
    win = _window(img.shape, cx, cy, r + 1.0)
    if win is None:
        return
    rows, cols, dx, dy = win
    ax, ay = np.abs(dx), np.abs(dy)
    half = 0.75
    if shape == "square":
        dist = np.abs(np.maximum(ax, ay) - r)
    elif shape == "diamond":
        dist = np.abs(ax + ay - r) / np.sqrt(2.0)
    elif shape == "circle":
        dist = np.abs(np.hypot(dx, dy) - r)
    else:  # cross: two diagonals inside the square of half-size r
        dist = np.minimum(np.abs(dx - dy), np.abs(dx + dy)) / np.sqrt(2.0)
        dist = np.where(np.maximum(ax, ay) <= r, dist, np.inf)
    _blend(img, rows, cols, np.clip(half - dist + 0.5, 0.0, 1.0), colour)


def _segment(
    img: np.ndarray,
    p: np.ndarray,
    q: np.ndarray,
    width: float,
    colour: np.ndarray,
    alpha: float,
) -> None:
    """An anti-aliased line from ``p`` to ``q`` (pixel coordinates), ``width`` px wide."""
    mid = (p + q) / 2.0
    reach = float(np.hypot(*(q - p))) / 2.0 + width
    win = _window(img.shape, float(mid[0]), float(mid[1]), reach)
    if win is None:
        return
    rows, cols, dx, dy = win
    # Pixel offsets from p, projected onto the segment and clamped to its ends.
    px, py = dx + (mid[0] - p[0]), dy + (mid[1] - p[1])
    vx, vy = float(q[0] - p[0]), float(q[1] - p[1])
    n2 = vx * vx + vy * vy
    t = np.clip((px * vx + py * vy) / n2, 0.0, 1.0) if n2 > 0 else np.zeros_like(px * py)
    dist = np.hypot(px - t * vx, py - t * vy)
    _blend(img, rows, cols, alpha * np.clip(width / 2.0 - dist + 0.5, 0.0, 1.0), colour)


def _scale_bar(img: np.ndarray, px_per_um: float, colour: np.ndarray) -> None:
    """A bar of :data:`_SCALE_BAR_UM` (or a quarter of the width if that is less)."""
    h, w, _ = img.shape
    length = min(_SCALE_BAR_UM * px_per_um, w / 4.0)
    thick = max(2, round(1.5 * px_per_um))
    margin = max(4, round(4 * px_per_um))
    x1, y1 = w - margin, h - margin
    img[max(0, y1 - thick) : y1, max(0, round(x1 - length)) : x1] = colour


def _frame_shape(snapshot: TaskSnapshot, s: float) -> tuple[int, int]:
    rows, cols = snapshot.grid_shape
    return round(rows * snapshot.cell_um * s), round(cols * snapshot.cell_um * s)


def _trail_alpha(age: int, n: int) -> float:
    """Opacity of the trail segment ``age`` steps old among ``n`` (newest most opaque)."""
    return _TRAIL_ALPHA * (1.0 - age / (n + 1))


# ---------------------------------------------------------------------------- schematic
def render_rgb(
    config: OETConfig,
    snapshot: TaskSnapshot,
    px_per_um: float = DEFAULT_PX_PER_UM,
    *,
    trail: Sequence[np.ndarray] = (),
    scale_bar: bool = True,
) -> np.ndarray:
    """A schematic ``(H, W, 3)`` uint8 frame of the workspace (see the module docstring).

    Args:
        config: The env's config (ring radii).
        snapshot: The state to draw.
        px_per_um: Pixels per µm.
        trail: Earlier ``(N, 2)`` bead positions in µm, oldest first (as
            :meth:`Renderer.observe` keeps them); drawn as fading lines ending at the
            current positions.
        scale_bar: Draw the 100 µm scale bar.
    """
    cell = snapshot.cell_um
    s = px_per_um
    img = np.empty((*_frame_shape(snapshot, s), 3), dtype=np.float32)
    img[:] = _BACKGROUND
    step = max(1, round(cell * s))
    img[::step, :] = _GRID
    img[:, ::step] = _GRID
    for r, c in snapshot.obstacle_cells:
        img[
            int(r * cell * s) : int((r + 1) * cell * s), int(c * cell * s) : int((c + 1) * cell * s)
        ] = _DEBRIS
    for t, goals in enumerate(snapshot.free_goals):
        colour = TYPE_COLOURS[t % len(TYPE_COLOURS)].astype(np.float32)
        shape = GOAL_MARKERS[t % len(GOAL_MARKERS)]
        for r, c in goals:
            _marker(img, (c + 0.5) * cell * s, (r + 0.5) * cell * s, 0.38 * cell * s, shape, colour)
    for x, y, rad in snapshot.debris:
        _disc(img, x * s, y * s, rad * s, 0.0, _DEBRIS)
    _draw_trails(img, snapshot, trail, s)
    ph = config.physics
    for i in range(snapshot.n_agents):
        t = int(snapshot.agent_types[i])
        bead = config.bead_types[t]
        colour = TYPE_COLOURS[t % len(TYPE_COLOURS)].astype(np.float32)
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
                _RING_ALPHA,
            )
        bx, by = snapshot.bead_positions_um[i]
        fill = colour if status in (ACTIVE, ARRIVED) else _FAILED
        _disc(img, bx * s, by * s, bead.radius_um * s, 0.0, fill)
        if status == ARRIVED:
            _disc(img, bx * s, by * s, bead.radius_um * s * 0.35, 0.0, _WHITE)
    if scale_bar:
        _scale_bar(img, s, _BLACK)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def _draw_trails(
    img: np.ndarray, snapshot: TaskSnapshot, trail: Sequence[np.ndarray], s: float
) -> None:
    if not len(trail):
        return
    points = [*trail, snapshot.bead_positions_um]
    n = len(points) - 1
    width = max(1.5, 0.6 * s)
    for i in range(snapshot.n_agents):
        t = int(snapshot.agent_types[i])
        colour = TYPE_COLOURS[t % len(TYPE_COLOURS)].astype(np.float32)
        for k in range(n):
            p, q = points[k][i] * s, points[k + 1][i] * s
            _segment(img, p, q, width, colour, _trail_alpha(n - 1 - k, n))


# ---------------------------------------------------------------------------- microscope
def render_microscope(
    config: OETConfig,
    snapshot: TaskSnapshot,
    px_per_um: float = DEFAULT_PX_PER_UM,
    *,
    noise_std: float = 0.0,
    rng: np.random.Generator | None = None,
    scale_bar: bool = True,
) -> np.ndarray:
    """A ``(H, W, 3)`` uint8 frame styled like the rig's camera image.

    Grey background (level :data:`_MIC_BACKGROUND` ≈ 140/255 before vignetting), the lit
    ring electrodes brighter, beads dark (darkest at the rim) with a bright halo just outside
    their edge, impurities faint dark specks, then a Gaussian blur of 0.6 µm and a radial
    vignette (20 % darker in the corners). Goals are not drawn.

    Args:
        config: The env's config (ring radii, bead radii).
        snapshot: The state to draw.
        px_per_um: Pixels per µm.
        noise_std: Standard deviation of additive Gaussian camera noise (grey levels in
            ``[0, 1]``); 0 for none.
        rng: The generator of the noise; required when ``noise_std > 0`` (no global RNG).
        scale_bar: Draw the 100 µm scale bar (white).

    Raises:
        ValueError: for ``noise_std < 0``, or ``noise_std > 0`` without ``rng``.
    """
    if noise_std < 0:
        raise ValueError(f"noise_std={noise_std} must be >= 0")
    if noise_std > 0 and rng is None:
        raise ValueError("noise_std > 0 needs rng= (a numpy Generator): frames stay reproducible")
    from scipy.ndimage import gaussian_filter

    s = px_per_um
    h, w = _frame_shape(snapshot, s)
    grey = np.full((h, w), _MIC_BACKGROUND, dtype=np.float32)
    light = np.zeros((h, w), dtype=np.float32)
    ph = config.physics
    for i in range(snapshot.n_agents):
        if int(snapshot.status[i]) in (ACTIVE, ARRIVED):
            bead = config.bead_types[int(snapshot.agent_types[i])]
            tx, ty = snapshot.trap_positions_um[i]
            win = _window(light.shape, tx * s, ty * s, ph.ring_outer_radius(bead) * s)
            if win is not None:
                rows, cols, dx, dy = win
                cov = _annulus(
                    np.hypot(dx, dy), ph.ring_outer_radius(bead) * s, ph.ring_inner_radius(bead) * s
                )
                light[rows, cols] = np.maximum(light[rows, cols], cov)
    grey += _MIC_RING * light
    for x, y, rad in snapshot.debris:
        _mic_particle(grey, x * s, y * s, rad * s, _MIC_DEBRIS, _MIC_DEBRIS, 0.5 * _MIC_HALO)
    for i in range(snapshot.n_agents):
        bx, by = snapshot.bead_positions_um[i]
        radius = config.bead_types[int(snapshot.agent_types[i])].radius_um * s
        _mic_particle(grey, bx * s, by * s, radius, _MIC_BEAD_RIM, _MIC_BEAD_CENTRE, _MIC_HALO)
    grey = gaussian_filter(grey, sigma=_MIC_BLUR_UM * s, mode="nearest")
    yy = (np.arange(h, dtype=np.float32)[:, None] + 0.5) / h - 0.5
    xx = (np.arange(w, dtype=np.float32) + 0.5) / w - 0.5
    grey *= 1.0 - _MIC_VIGNETTE * (xx * xx + yy * yy) / 0.5
    if noise_std > 0 and rng is not None:
        grey += rng.normal(0.0, noise_std, grey.shape).astype(np.float32)
    rgb = grey[..., None] * np.ones(3, dtype=np.float32)
    # The projector's light is slightly tinted; only the ring light carries the tint.
    rgb += (_MIC_RING * gaussian_filter(light, sigma=_MIC_BLUR_UM * s))[..., None] * (
        _MIC_RING_TINT - 1.0
    )
    rgb = rgb * 255.0
    if scale_bar:
        _scale_bar(rgb, s, _WHITE)
    return np.clip(rgb + 0.5, 0, 255).astype(np.uint8)


def _mic_particle(
    grey: np.ndarray, cx: float, cy: float, r: float, rim: float, centre: float, halo: float
) -> None:
    """A transparent sphere in bright field: dark rim, lighter core, bright halo outside."""
    halo_w = max(1.0, _MIC_HALO_WIDTH * r)
    win = _window(grey.shape, cx, cy, r + 3.0 * halo_w)
    if win is None:
        return
    rows, cols, dx, dy = win
    d = np.hypot(dx, dy)
    rho2 = np.minimum(1.0, (d / max(r, 1e-6)) ** 2)
    body = rim + (centre - rim) * (1.0 - rho2)
    outside = np.clip(d - r, 0.0, None)
    region = grey[rows, cols]
    region += halo * np.exp(-((outside - 0.5 * halo_w) ** 2) / (0.5 * halo_w * halo_w)) * (d > r)
    cov = _annulus(d, r)
    region += cov * (body - region)


# ---------------------------------------------------------------------------- text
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


# ---------------------------------------------------------------------------- env side
#: Every render mode the env adapters accept: ``rgb_array`` schematic frames, ``ansi`` text,
#: ``human`` a pygame window, ``microscope`` frames styled like the rig's camera image.
RENDER_MODES = ("rgb_array", "ansi", "human", "microscope")


class Renderer:
    """Draws snapshots in one render mode; keeps what drawing needs between steps.

    The env adapters hold one (``render_mode`` fixed at construction) and hand it every
    snapshot (:meth:`update`); it remembers the last ``trail_steps`` bead positions for the
    trails and, in ``"human"`` mode, owns the window. It never changes a snapshot.

    Modes: ``"rgb_array"`` (schematic frame), ``"microscope"`` (camera-style frame),
    ``"ansi"`` (text), ``"human"`` (a pygame window showing ``style``, default schematic;
    :meth:`render` returns None).

    **Human mode without a display.** On Linux with neither ``DISPLAY`` nor
    ``WAYLAND_DISPLAY`` set and no ``SDL_VIDEODRIVER`` chosen, the window falls back to an
    offscreen pygame surface with a one-time ``RuntimeWarning`` (nothing crashes; the last
    frame stays readable as :attr:`last_frame`). Set ``SDL_VIDEODRIVER=dummy`` for silent
    headless runs (CI). If a display is present but pygame cannot open it, ``RuntimeError``.
    Without pygame installed: :class:`gymnasium.error.DependencyNotInstalled` naming the
    ``render`` extra. The window is paced at ``fps`` frames per second, except headless.
    """

    def __init__(
        self,
        config: OETConfig,
        mode: str = "rgb_array",
        *,
        px_per_um: float = DEFAULT_PX_PER_UM,
        trail_steps: int = DEFAULT_TRAIL_STEPS,
        style: Style | None = None,
        fps: float = 4.0,
    ) -> None:
        """A renderer of ``config``'s workspace in ``mode``.

        Raises:
            ValueError: for an unknown mode or style, or a non-positive scale.
        """
        if mode not in RENDER_MODES:
            raise ValueError(f"render_mode={mode!r} is invalid: allowed {list(RENDER_MODES)}")
        if style is None:
            style = "microscope" if mode == "microscope" else "schematic"
        if style not in ("schematic", "microscope"):
            raise ValueError(f"style={style!r} is invalid: allowed 'schematic', 'microscope'")
        if not px_per_um > 0:
            raise ValueError(f"px_per_um={px_per_um} must be > 0")
        if trail_steps < 0:
            raise ValueError(f"trail_steps={trail_steps} must be >= 0")
        self.config = config
        self.mode = mode
        self.style: Style = style
        self.px_per_um = px_per_um
        self.fps = fps
        self._trail: deque[np.ndarray] = deque(maxlen=trail_steps)
        self._current: TaskSnapshot | None = None
        self._window: _Window | None = None
        #: The last frame drawn (RGB modes and the window), or None.
        self.last_frame: np.ndarray | None = None

    def observe(self, snapshot: TaskSnapshot) -> None:
        """Remember ``snapshot`` as the current state (a step 0 snapshot clears the trails)."""
        cur = self._current
        if cur is snapshot:
            return
        if (
            cur is None
            or snapshot.step <= cur.step
            or snapshot.n_agents != cur.n_agents
            or snapshot.step == 0
        ):
            self._trail.clear()
        elif self._trail.maxlen:
            self._trail.append(cur.bead_positions_um)
        self._current = snapshot

    def update(self, snapshot: TaskSnapshot) -> None:
        """:meth:`observe`, then in ``"human"`` mode show the frame (envs call this every step)."""
        self.observe(snapshot)
        if self.mode == "human":
            self.render(snapshot)

    def frame(self, snapshot: TaskSnapshot) -> np.ndarray:
        """The RGB frame of ``snapshot`` in this renderer's style, with the trails."""
        self.observe(snapshot)
        if self.style == "microscope":
            img = render_microscope(self.config, snapshot, self.px_per_um)
        else:
            img = render_rgb(self.config, snapshot, self.px_per_um, trail=tuple(self._trail))
        self.last_frame = img
        return img

    def render(self, snapshot: TaskSnapshot) -> np.ndarray | str | None:
        """What ``env.render()`` returns for ``snapshot`` in this mode."""
        if self.mode == "ansi":
            self.observe(snapshot)
            return render_ansi(snapshot)
        img = self.frame(snapshot)
        if self.mode != "human":
            return img
        if self._window is None:
            self._window = _Window(self.fps)
        self._window.show(img)
        return None

    def close(self) -> None:
        """Close the window, if one is open."""
        if self._window is not None:
            self._window.close()
            self._window = None


_warned_headless = False


def _import_pygame() -> Any:
    try:
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame
    except ImportError as err:
        from gymnasium.error import DependencyNotInstalled

        raise DependencyNotInstalled(
            'render_mode="human" needs pygame: pip install "oet-gym[render]" (or pygame)'
        ) from err
    return pygame


def _no_display() -> bool:
    """True on Linux/BSD without an X11 or Wayland display and no SDL video driver chosen."""
    if sys.platform in ("win32", "darwin") or os.environ.get("SDL_VIDEODRIVER"):
        return False
    return not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class _Window:
    """The pygame window of ``render_mode="human"`` (or its offscreen stand-in)."""

    def __init__(self, fps: float) -> None:
        self.pygame = _import_pygame()
        self.fps = fps
        self.screen: Any = None
        self.clock: Any = None
        self.headless = False

    def _open(self, size: tuple[int, int]) -> None:
        global _warned_headless
        pg = self.pygame
        if _no_display():
            if not _warned_headless:
                warnings.warn(
                    'render_mode="human": no display (DISPLAY/WAYLAND_DISPLAY unset); drawing '
                    "to an offscreen surface instead. Set SDL_VIDEODRIVER=dummy to silence "
                    'this, or use render_mode="rgb_array" for frames.',
                    RuntimeWarning,
                    stacklevel=4,
                )
                _warned_headless = True
            self.screen = pg.Surface(size)
            self.headless = True
            return
        try:
            pg.display.init()
            pg.display.set_caption("oet-gym")
            self.screen = pg.display.set_mode(size)
        except pg.error as err:
            raise RuntimeError(
                f'render_mode="human" could not open a window ({err}); set '
                'SDL_VIDEODRIVER=dummy to run headless or use render_mode="rgb_array"'
            ) from err
        self.headless = pg.display.get_driver() in ("dummy", "offscreen")
        self.clock = pg.time.Clock()

    def show(self, frame: np.ndarray) -> None:
        pg = self.pygame
        size = (frame.shape[1], frame.shape[0])
        if self.screen is None or self.screen.get_size() != size:
            self._open(size)
        pg.surfarray.blit_array(self.screen, np.ascontiguousarray(frame.swapaxes(0, 1)))
        if self.headless and self.clock is None:
            return
        pg.event.pump()
        pg.display.flip()
        if not self.headless and self.fps > 0:
            self.clock.tick(self.fps)

    def close(self) -> None:
        if self.clock is not None:
            self.pygame.display.quit()
        self.screen = None
        self.clock = None
