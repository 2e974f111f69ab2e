"""The read-only ``TaskSnapshot`` every ``infos[agent]["snapshot"]`` carries (DESIGN §3).

Planners, shields and evaluation read this object, never the env, so the same policy runs
on the simulator and on the rig. One snapshot object is shared by all agents of a step; its
arrays are read-only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from oet_gym.types import AgentID

#: Bead status codes (``TaskSnapshot.status``).
ACTIVE, ARRIVED, ESCAPED, COLLIDED = 0, 1, 2, 3
STATUS_NAMES = ("active", "arrived", "escape", "collision")


@dataclass(frozen=True, eq=False)
class TaskSnapshot:
    """The state of the task at one step.

    Attributes:
        step: Step index (0 after reset).
        grid_shape: ``(rows, cols)``.
        cell_um: Cell side in µm.
        type_names: Bead type names; ``agent_types`` index into it.
        agent_ids: Every bead's agent id, in agent order (``possible_agents``).
        agent_types: ``(N,)`` type index per bead.
        cells: ``(N, 2)`` trap cell (row, col) per bead.
        trap_positions_um: ``(N, 2)`` trap centres (x, y) in µm.
        bead_positions_um: ``(N, 2)`` bead centres (x, y) in µm.
        goals: ``(N, 2)`` assigned goal cell per bead (its arrival cell once arrived).
        status: ``(N,)`` ``ACTIVE``, ``ARRIVED``, ``ESCAPED`` or ``COLLIDED``.
        goal_cells: Per type, ``(G_t, 2)`` all goal cells of the type.
        free_goals: Per type, ``(F_t, 2)`` goal cells not yet taken by an arrived bead.
        obstacle_cells: ``(M, 2)`` static blocked cells.
        debris: ``(K, 3)`` free discs ``(x, y, radius)`` µm: impurities and failed beads.
        safe_distances: ``(T, T)`` interaction-safe distances r_s in µm.
        bead_radii: ``(T,)`` bead radius per type in µm.
        assigned_this_step: True if goal assignment ran at this step.
    """

    step: int
    grid_shape: tuple[int, int]
    cell_um: float
    type_names: tuple[str, ...]
    agent_ids: tuple[AgentID, ...]
    agent_types: np.ndarray
    cells: np.ndarray
    trap_positions_um: np.ndarray
    bead_positions_um: np.ndarray
    goals: np.ndarray
    status: np.ndarray
    goal_cells: tuple[np.ndarray, ...]
    free_goals: tuple[np.ndarray, ...]
    obstacle_cells: np.ndarray
    debris: np.ndarray
    safe_distances: np.ndarray
    bead_radii: np.ndarray
    assigned_this_step: bool = False

    def __post_init__(self) -> None:
        # Freeze every array (copying those still writeable, so the owner may reuse them).
        for name in _ARRAY_FIELDS:
            arr = getattr(self, name)
            if not isinstance(arr, np.ndarray) or arr.flags.writeable:
                arr = np.array(arr)
                arr.setflags(write=False)
                object.__setattr__(self, name, arr)
        for name in ("goal_cells", "free_goals"):
            parts = []
            for arr in getattr(self, name):
                if not isinstance(arr, np.ndarray) or arr.flags.writeable:
                    arr = np.array(arr)
                    arr.setflags(write=False)
                parts.append(arr)
            object.__setattr__(self, name, tuple(parts))

    @classmethod
    def _from_frozen(cls, **fields: object) -> TaskSnapshot:
        """Build without the freezing pass; every array given must already be read-only.

        For the task's hot path, which hands over arrays it never writes again.
        """
        obj = object.__new__(cls)
        obj.__dict__.update(fields)
        return obj

    @classmethod
    def _from_frozen_dict(cls, fields: dict[str, object]) -> TaskSnapshot:
        """:meth:`_from_frozen` taking over the dict ``fields`` (every field, in order)."""
        obj = object.__new__(cls)
        object.__setattr__(obj, "__dict__", fields)
        return obj

    def __eq__(self, other: object) -> bool:
        """Field-by-field equality (arrays compared by value)."""
        if not isinstance(other, TaskSnapshot):
            return NotImplemented
        for name in self.__dataclass_fields__:
            a, b = getattr(self, name), getattr(other, name)
            if isinstance(a, tuple) and a and isinstance(a[0], np.ndarray):
                if len(a) != len(b) or not all(
                    np.array_equal(x, y) for x, y in zip(a, b, strict=True)
                ):
                    return False
            elif isinstance(a, np.ndarray):
                if not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]

    @property
    def done(self) -> np.ndarray:
        """``(N,)`` True for beads that are no longer active."""
        return self.status != ACTIVE

    @property
    def n_agents(self) -> int:
        """Number of beads."""
        return len(self.agent_ids)

    def index(self, agent: AgentID) -> int:
        """Position of ``agent`` in the arrays.

        Raises:
            KeyError: for an unknown agent id.
        """
        try:
            return self.agent_ids.index(agent)
        except ValueError:
            raise KeyError(
                f"unknown agent id {agent!r}; agents are {list(self.agent_ids)}"
            ) from None

    def safe_distance(self, i: int, j: int) -> float:
        """r_s between beads ``i`` and ``j`` in µm."""
        return float(self.safe_distances[self.agent_types[i], self.agent_types[j]])


_ARRAY_FIELDS = (
    "agent_types",
    "cells",
    "trap_positions_um",
    "bead_positions_um",
    "goals",
    "status",
    "obstacle_cells",
    "debris",
    "safe_distances",
    "bead_radii",
)
