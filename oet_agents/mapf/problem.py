"""The MAPF problem the solvers read: a grid per agent kind, starts, goals, conflict radii.

Two ways to build one:

* :meth:`MAPFProblem.from_snapshot` — the OET task (DESIGN §3, §6): one agent per active
  bead; per bead type the cells a trap may occupy (inside the workspace, clear of the wall,
  of static obstacles, of debris discs inflated by the bead radius, and of the footprints
  of beads that have already arrived); two traps conflict when their centres come closer
  than r_s[i][j] at any moment of a step (crossings included); an agent's goal is terminal
  (it arrives the first time its trap reaches it and then stays as an obstacle).
* :meth:`MAPFProblem.classic` — the standard MAPF benchmark (Stern et al. 2019): point
  agents on a 4- or 8-connected grid with unit-cost moves; agents conflict only by meeting
  (same cell, swapped cells, or crossing diagonals), which in the same predicate is a
  conflict radius of half a cell.

The cost model (documented in ``docs/planners.md``): an agent's cost is the sum of its
move lengths (1 for a side move, ``diagonal_cost`` for a diagonal) plus ``wait_cost`` for
every step it waits before its final arrival; the plan's cost is the sum of costs (SOC),
and its makespan the last arrival time. Every grid coordinate is (row, col).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from oet_gym.task.grid import inflated_disc_masks, wall_margin_mask

if TYPE_CHECKING:
    from oet_gym.task.snapshot import TaskSnapshot

__all__ = ["CLASSIC_RADIUS", "MAPFProblem"]

#: Conflict radius of point agents, in cells: they conflict only when they meet.
CLASSIC_RADIUS = 0.5


def arrived_footprint(snapshot: TaskSnapshot, cell: np.ndarray, kind: int) -> np.ndarray:
    """``(T, H, W)``: the cells a bead of type ``kind`` arrived at ``cell`` blocks, per type.

    A bead of type t may not stand closer than r_s[t][kind] (in cells) to it.
    """
    h, w = snapshot.grid_shape
    rr, cc = np.mgrid[0:h, 0:w]
    d2 = (rr - int(cell[0])) ** 2 + (cc - int(cell[1])) ** 2
    limit = np.asarray(snapshot.safe_distances)[:, kind] / snapshot.cell_um  # per type
    return d2[None] < (limit * limit)[:, None, None]


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class MAPFProblem:
    """One MAPF instance.

    Attributes:
        free: ``(K, H, W)`` bool, per agent kind the cells a trap may enter.
        kinds: ``(N,)`` kind (index into ``free``) of every agent.
        starts: ``(N, 2)`` start cells (row, col).
        goals: ``(N, 2)`` goal cells (row, col).
        radius: ``(N, N)`` conflict radius in cells: agents i and j conflict when their
            centres come closer than ``radius[i, j]`` at any moment.
        connectivity: 4 or 8.
        diagonal_cost: Cost of a diagonal move (√2 for Euclidean, 1 for unit cost).
        wait_cost: Cost of one step of waiting before the final arrival.
        terminal_goals: True if an agent stops for good the first time it reaches its goal
            (the OET task); False for classic MAPF, where agents may pass their goal.
        agent_ids: Optional names of the agents (env agent ids).
        name: A label for reports.
    """

    free: np.ndarray
    kinds: np.ndarray
    starts: np.ndarray
    goals: np.ndarray
    radius: np.ndarray
    connectivity: int = 8
    diagonal_cost: float = math.sqrt(2.0)
    wait_cost: float = 1.0
    terminal_goals: bool = True
    agent_ids: tuple[str, ...] = ()
    name: str = ""
    _cache: dict[str, object] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name, dtype in (
            ("free", bool),
            ("kinds", np.int64),
            ("starts", np.int64),
            ("goals", np.int64),
            ("radius", np.float64),
        ):
            object.__setattr__(self, name, _frozen(np.asarray(getattr(self, name), dtype=dtype)))
        n = len(self.kinds)
        if self.free.ndim != 3:
            raise ValueError(f"free must be (K, H, W), got shape {self.free.shape}")
        if self.starts.shape != (n, 2) or self.goals.shape != (n, 2):
            raise ValueError(
                f"starts and goals must be ({n}, 2) for {n} agents, got "
                f"{self.starts.shape} and {self.goals.shape}"
            )
        if self.radius.shape != (n, n):
            raise ValueError(f"radius must be ({n}, {n}), got {self.radius.shape}")
        if n and (self.kinds.min() < 0 or self.kinds.max() >= len(self.free)):
            raise ValueError(f"kinds must index free (0..{len(self.free) - 1}), got {self.kinds}")
        if self.connectivity not in (4, 8):
            raise ValueError(f"connectivity={self.connectivity!r} is invalid: allowed 4 or 8")
        if not (self.diagonal_cost > 0 and self.wait_cost >= 0):
            raise ValueError(
                f"costs must be positive (diagonal_cost={self.diagonal_cost}, "
                f"wait_cost={self.wait_cost} >= 0)"
            )
        h, w = self.grid_shape
        for label, cells in (("start", self.starts), ("goal", self.goals)):
            bad = (cells[:, 0] < 0) | (cells[:, 0] >= h) | (cells[:, 1] < 0) | (cells[:, 1] >= w)
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                raise ValueError(
                    f"{label} of agent {self.label(k)} is {tuple(cells[k])}, outside the "
                    f"{h}×{w} grid"
                )
        if self.agent_ids and len(self.agent_ids) != n:
            raise ValueError(f"agent_ids has {len(self.agent_ids)} names for {n} agents")

    # ------------------------------------------------------------------ builders
    @classmethod
    def classic(
        cls,
        free: np.ndarray,
        starts: np.ndarray,
        goals: np.ndarray,
        connectivity: int = 4,
        name: str = "",
    ) -> MAPFProblem:
        """A classic MAPF instance: point agents, unit-cost moves and waits."""
        free = np.asarray(free, dtype=bool)
        n = len(np.asarray(starts).reshape(-1, 2))
        return cls(
            free=free[None],
            kinds=np.zeros(n, dtype=np.int64),
            starts=np.asarray(starts).reshape(-1, 2),
            goals=np.asarray(goals).reshape(-1, 2),
            radius=np.full((n, n), CLASSIC_RADIUS),
            connectivity=connectivity,
            diagonal_cost=1.0,
            wait_cost=1.0,
            terminal_goals=False,
            name=name,
        )

    @classmethod
    def from_snapshot(
        cls,
        snapshot: TaskSnapshot,
        agents: list[int] | None = None,
        debris_margin_um: float = 0.0,
        diagonal_cost: float = 1.0,
        safety_margin_um: float = 0.0,
    ) -> MAPFProblem:
        """The OET planning problem of a :class:`~oet_gym.task.snapshot.TaskSnapshot`.

        Args:
            snapshot: The env's snapshot.
            agents: Indices of the beads to plan for (default: every active bead). Beads
                that have arrived are static obstacles; failed beads are debris discs.
            debris_margin_um: Extra inflation of debris discs (impurities drift).
            diagonal_cost: 1 (default): every step, move or wait, costs one control period,
                so the sum of costs is the sum of the beads' arrival times; √2 for
                Euclidean path length (optimal CBS is much slower on it: the costs of
                the alternatives spread over many close values).
            safety_margin_um: Added to r_s between the planned beads (not to the
                footprints of arrived beads): moving traps keep this much more than the
                calibrated distance apart; a pair whose starts or goals are already
                closer keeps the bare r_s.
        """
        from oet_gym.task.snapshot import ACTIVE, ARRIVED

        status = snapshot.status
        if agents is None:
            agents = [int(i) for i in np.flatnonzero(status == ACTIVE)]
        idx = np.asarray(agents, dtype=np.int64)
        h, w = snapshot.grid_shape
        n_types = len(snapshot.type_names)
        cell = snapshot.cell_um
        blocked = np.zeros((n_types, h, w), dtype=bool)
        for t in range(n_types):
            blocked[t] |= wall_margin_mask(float(snapshot.bead_radii[t]), cell, (h, w))
        if len(snapshot.obstacle_cells):
            oc = snapshot.obstacle_cells
            blocked[:, oc[:, 0], oc[:, 1]] = True
        if len(snapshot.debris):
            d = snapshot.debris
            blocked |= inflated_disc_masks(
                d[:, :2], d[:, 2] + debris_margin_um, snapshot.bead_radii, cell, (h, w)
            )
        for b in np.flatnonzero(status == ARRIVED):
            blocked |= arrived_footprint(snapshot, snapshot.cells[b], int(snapshot.agent_types[b]))
        types = snapshot.agent_types[idx]
        base = snapshot.safe_distances[types[:, None], types[None, :]] / cell
        radius = base + safety_margin_um / cell
        if safety_margin_um > 0 and len(idx) > 1:
            # a pair whose starts or goals already sit inside the margin keeps the bare r_s
            for cells in (snapshot.cells[idx], snapshot.goals[idx]):
                d = cells[:, None, :] - cells[None, :, :]
                d2 = (d * d).sum(-1)
                tight = d2 < radius * radius
                radius = np.where(tight, base, radius)
        return cls(
            free=~blocked,
            kinds=types,
            starts=snapshot.cells[idx],
            goals=snapshot.goals[idx],
            radius=radius,
            connectivity=8,
            diagonal_cost=diagonal_cost,
            wait_cost=1.0,
            terminal_goals=True,
            agent_ids=tuple(snapshot.agent_ids[i] for i in idx),
            name=f"snapshot step {snapshot.step}",
        )

    # ------------------------------------------------------------------ properties
    @property
    def n_agents(self) -> int:
        """Number of agents."""
        return len(self.kinds)

    @property
    def grid_shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return (int(self.free.shape[1]), int(self.free.shape[2]))

    def label(self, i: int) -> str:
        """Agent ``i``'s name for messages."""
        return f"{self.agent_ids[i]!r}" if self.agent_ids else f"#{i}"

    def subset(self, agents: list[int]) -> MAPFProblem:
        """The problem restricted to some agents (the others vanish)."""
        idx = np.asarray(agents, dtype=np.int64)
        return MAPFProblem(
            free=self.free,
            kinds=self.kinds[idx],
            starts=self.starts[idx],
            goals=self.goals[idx],
            radius=self.radius[idx][:, idx],
            connectivity=self.connectivity,
            diagonal_cost=self.diagonal_cost,
            wait_cost=self.wait_cost,
            terminal_goals=self.terminal_goals,
            agent_ids=tuple(self.agent_ids[i] for i in idx) if self.agent_ids else (),
            name=self.name,
        )

    def infeasibility(self) -> str | None:
        """Why the instance cannot be solved, found without search (or None).

        Checks: a goal on a cell its agent may not enter, two goals closer than the
        agents' conflict radius (their final rest would conflict), two starts already in
        conflict, and duplicate goals.
        """
        n = self.n_agents
        for i in range(n):
            r, c = self.goals[i]
            if not self.free[self.kinds[i], r, c]:
                return (
                    f"the goal {(int(r), int(c))} of agent {self.label(i)} is on a blocked cell "
                    "(obstacle, wall margin, debris or an arrived bead's footprint)"
                )
        if n < 2:
            return None
        for label, cells in (("goals", self.goals), ("starts", self.starts)):
            d = cells[:, None, :] - cells[None, :, :]
            d2 = (d * d).sum(-1).astype(np.float64)
            bad = np.triu(d2 < self.radius**2, k=1)
            if bad.any():
                i, j = (int(v) for v in np.argwhere(bad)[0])
                dist = math.sqrt(d2[i, j])
                return (
                    f"the {label} of agents {self.label(i)} {tuple(cells[i])} and "
                    f"{self.label(j)} {tuple(cells[j])} are {dist:.3g} cells apart, closer than "
                    f"their conflict radius {self.radius[i, j]:.3g} cells"
                )
        return None
