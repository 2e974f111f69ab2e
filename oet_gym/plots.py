"""Episode plots of the paper's Fig. 8: full trajectories (b) and distance to goal (c).

Collect the snapshots of an episode with :class:`TrajectoryRecorder` (it is the
``on_step`` callback of :func:`oet_agents.run_episode`), then draw them::

    recorder = TrajectoryRecorder(control_period_s=env.config.control_period_s)
    run_episode(env, policy, seed=0, on_step=recorder)
    plot_trajectories(recorder, "trajectories.png")
    plot_distance_to_goal(recorder, "distance.png")

The numbers (:func:`distance_to_goal`, eq. 11) need numpy only; the plots need matplotlib
(the ``plot`` extra), imported when a plot is drawn. Figures are built with
:class:`matplotlib.figure.Figure` directly (no pyplot state, works headless).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from oet_gym.task.snapshot import ACTIVE, ARRIVED, TaskSnapshot

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "TrajectoryRecorder",
    "distance_to_goal",
    "plot_distance_to_goal",
    "plot_trajectories",
]

#: Matplotlib colours per bead type (cycled), the hues of :data:`oet_gym.render.TYPE_COLOURS`.
TYPE_COLOURS_MPL = ("#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#17becf", "#bcbd22")
_GOAL_MARKERS_MPL = ("s", "D", "o", "X")


class TrajectoryRecorder:
    """Collects the snapshots of one episode; call it with each snapshot.

    A snapshot of step 0 starts a new episode (the earlier ones are dropped), so one
    recorder can be reused across episodes and always holds the latest. Snapshots are
    immutable, so keeping them copies nothing.

    Args:
        control_period_s: Seconds per step, for time axes in seconds (None: steps).
    """

    def __init__(self, control_period_s: float | None = None) -> None:
        """An empty recorder."""
        self.control_period_s = control_period_s
        self.snapshots: list[TaskSnapshot] = []

    def __call__(self, snapshot: TaskSnapshot) -> None:
        """Record ``snapshot``."""
        if snapshot.step == 0:
            self.snapshots.clear()
        self.snapshots.append(snapshot)

    def __len__(self) -> int:
        """Number of snapshots recorded."""
        return len(self.snapshots)

    def __iter__(self) -> Iterator[TaskSnapshot]:
        """The snapshots, in order."""
        return iter(self.snapshots)

    def __getitem__(self, k: int) -> TaskSnapshot:
        """The ``k``-th snapshot."""
        return self.snapshots[k]

    def bead_positions(self) -> np.ndarray:
        """``(T, N, 2)`` bead centres (x, y) in µm."""
        return np.stack([s.bead_positions_um for s in self.snapshots])

    def status(self) -> np.ndarray:
        """``(T, N)`` bead status codes."""
        return np.stack([s.status for s in self.snapshots])


History = TrajectoryRecorder | Sequence[TaskSnapshot]


def _snapshots(history: History) -> list[TaskSnapshot]:
    snaps = list(history)
    if not snaps:
        raise ValueError("history is empty: record at least one snapshot")
    return snaps


def _period(history: History, control_period_s: float | None) -> float | None:
    if control_period_s is None and isinstance(history, TrajectoryRecorder):
        return history.control_period_s
    return control_period_s


def goal_positions_um(snapshot: TaskSnapshot) -> np.ndarray:
    """``(N, 2)`` centres (x, y) in µm of the beads' assigned goal cells."""
    goals = snapshot.goals.astype(np.float64)
    return np.stack([goals[:, 1] + 0.5, goals[:, 0] + 0.5], axis=1) * snapshot.cell_um


def distance_to_goal(history: History) -> np.ndarray:
    """``(T, n_types)`` the paper's eq. (11): ϑ_i^t = Σ_j ‖x_ij − g_ij‖₂ in µm.

    For each step t and bead type i, the sum over every bead j of the type of the distance
    from its centre to the centre of its goal cell, with the goal assigned at that step (so
    the sum drops when a re-assignment finds a better matching, as in Fig. 8c). Failed beads
    stay in the sum with the distance where they failed.
    """
    snaps = _snapshots(history)
    n_types = len(snaps[0].type_names)
    out = np.zeros((len(snaps), n_types))
    for k, s in enumerate(snaps):
        d = np.hypot(*(s.bead_positions_um - goal_positions_um(s)).T)
        out[k] = np.bincount(s.agent_types, weights=d, minlength=n_types)
    return out


def _save(fig: Figure, path: str | Path | None) -> None:
    if path is not None:
        fig.savefig(Path(path), dpi=fig.dpi)


def _new_figure(size: tuple[float, float]) -> Figure:
    try:
        from matplotlib.figure import Figure
    except ImportError as err:
        raise ImportError(
            'plots need matplotlib: pip install "oet-gym[plot]" (or matplotlib)'
        ) from err
    return Figure(figsize=size, dpi=120, layout="constrained")


def plot_trajectories(
    history: History, path: str | Path | None = None, *, title: str | None = None
) -> Figure:
    """The full trajectory of every bead over the episode (the paper's Fig. 8b).

    Lines in the colour of the bead's type from its start (hollow circle) to its last
    position (a disc of the bead's size); failed beads end in a red cross; the type's goal
    cells are outlined markers (square, diamond, circle, … by type); impurities grey discs and
    static obstacles grey cells. Axes in µm, y down (image convention).

    Args:
        history: A :class:`TrajectoryRecorder` or a sequence of snapshots of one episode.
        path: Where to save the figure (format from the suffix, e.g. ``.png``); None: don't.
        title: Axes title (default: step count).

    Returns:
        The matplotlib figure.

    Raises:
        ValueError: for an empty history.
        ImportError: without matplotlib.
    """
    snaps = _snapshots(history)
    last = snaps[-1]
    rows, cols = last.grid_shape
    cell = last.cell_um
    width_um, height_um = cols * cell, rows * cell
    fig = _new_figure((6.0, 6.0 * height_um / width_um + 0.4))
    from matplotlib.patches import Circle, Rectangle

    ax = fig.subplots()
    ax.set_xlim(0, width_um)
    ax.set_ylim(height_um, 0)
    ax.set_aspect("equal")
    for r, c in last.obstacle_cells:
        ax.add_patch(Rectangle((c * cell, r * cell), cell, cell, color="0.55", lw=0))
    for x, y, rad in last.debris:
        ax.add_patch(Circle((x, y), rad, color="0.6", lw=0))
    for t, goals in enumerate(last.goal_cells):
        if len(goals):
            ax.scatter(
                (goals[:, 1] + 0.5) * cell,
                (goals[:, 0] + 0.5) * cell,
                s=60,
                marker=_GOAL_MARKERS_MPL[t % len(_GOAL_MARKERS_MPL)],
                facecolors="none",
                edgecolors=TYPE_COLOURS_MPL[t % len(TYPE_COLOURS_MPL)],
                linewidths=1.2,
                zorder=2,
            )
    xy = np.stack([s.bead_positions_um for s in snaps])
    for i in range(last.n_agents):
        t = int(last.agent_types[i])
        colour = TYPE_COLOURS_MPL[t % len(TYPE_COLOURS_MPL)]
        ax.plot(xy[:, i, 0], xy[:, i, 1], color=colour, lw=1.2, alpha=0.9, zorder=3)
        ax.plot(*xy[0, i], "o", mfc="white", mec=colour, ms=4, zorder=4)
        end = xy[-1, i]
        if int(last.status[i]) in (ACTIVE, ARRIVED):
            ax.add_patch(Circle(tuple(end), float(last.bead_radii[t]), color=colour, zorder=4))
        else:
            ax.plot(*end, "x", color="#8c1414", ms=8, mew=2, zorder=5)
    present = set(last.agent_types.tolist())
    for t, name in enumerate(last.type_names):
        if t in present:  # types without beads get no legend entry
            ax.plot([], [], color=TYPE_COLOURS_MPL[t % len(TYPE_COLOURS_MPL)], label=name)
    ax.legend(loc="upper right", fontsize=8, framealpha=0.8)
    ax.set_xlabel("x (µm)")
    ax.set_ylabel("y (µm)")
    ax.set_title(title if title is not None else f"trajectories, {last.step} steps")
    _save(fig, path)
    return fig


def plot_distance_to_goal(
    history: History,
    path: str | Path | None = None,
    *,
    control_period_s: float | None = None,
    title: str | None = None,
) -> Figure:
    """Per-type sum of distances to goal over time (the paper's Fig. 8c, eq. 11).

    One line per bead type (:func:`distance_to_goal`); dotted vertical lines at the steps
    where goal assignment ran (``snapshot.assigned_this_step``; step 0 excluded).

    Args:
        history: A :class:`TrajectoryRecorder` or a sequence of snapshots of one episode.
        path: Where to save the figure; None: don't.
        control_period_s: Seconds per step for a time axis in s (default: the recorder's;
            None there too: the axis counts steps).
        title: Axes title.

    Returns:
        The matplotlib figure.

    Raises:
        ValueError: for an empty history.
        ImportError: without matplotlib.
    """
    snaps = _snapshots(history)
    dist = distance_to_goal(snaps)
    period = _period(history, control_period_s)
    steps = np.array([s.step for s in snaps], dtype=np.float64)
    x = steps * period if period else steps
    fig = _new_figure((6.0, 3.6))
    ax = fig.subplots()
    assigned = [xv for xv, s in zip(x, snaps, strict=True) if s.assigned_this_step and s.step > 0]
    for k, xv in enumerate(assigned):
        ax.axvline(xv, color="0.6", ls=":", lw=1, label="goal assignment" if k == 0 else None)
    present = set(snaps[0].agent_types.tolist())
    for t, name in enumerate(snaps[0].type_names):
        if t not in present:  # a type without beads has no curve
            continue
        ax.plot(
            x, dist[:, t], color=TYPE_COLOURS_MPL[t % len(TYPE_COLOURS_MPL)], lw=1.6, label=name
        )
    ax.set_xlabel("time (s)" if period else "step")
    ax.set_ylabel("Σ distance to goal (µm)")
    ax.set_xlim(x[0], max(x[-1], x[0] + 1e-9))
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    ax.set_title(title if title is not None else "sum of distances to goal per type (eq. 11)")
    _save(fig, path)
    return fig
