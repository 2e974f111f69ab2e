"""The ``Backend`` protocol: what the task logic needs from a world (simulated or real).

A backend owns the continuous world: bead positions, trap (ring electrode) positions,
free debris. Each control period the task hands it the trap target of every bead; the
backend moves the traps there over one control period (physics substeps in the simulator,
PSMC-tracked trap motion and camera frames on the rig) and reports what it observed. It
knows nothing about grids, goals, rewards or agents.

Units: µm and s; positions are ``(x, y)`` in the world frame (origin top-left, y down).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np

__all__ = ["Backend", "BackendState", "PhysicalEvent", "frozen_state"]

EventKind = Literal["escape", "collision"]


@dataclass(frozen=True)
class PhysicalEvent:
    """Something the world did by itself during the last control period.

    Attributes:
        kind: ``"escape"`` (the bead left its trap) or ``"collision"`` (hard contact).
        bead: Index of the bead concerned.
        other: For a collision, the other bead's index, ``-(k + 1)`` for debris ``k``,
            or None for a wall.
        detail: Human-readable cause (e.g. ``"vertical DEP 12.3 pN > 10 pN"``).
    """

    kind: EventKind
    bead: int
    other: int | None = None
    detail: str = ""


@dataclass(frozen=True)
class BackendState:
    """What a backend reports after ``reset`` or ``step`` (arrays are read-only copies).

    Attributes:
        bead_positions: ``(N, 2)`` bead centres in µm.
        trap_positions: ``(N, 2)`` trap (ring) centres in µm; meaningful while ``trap_on``.
        trapped: ``(N,)`` True while the bead is held by its own trap.
        trap_on: ``(N,)`` True while the bead's ring is projected.
        debris_positions: ``(K, 2)`` impurity centres in µm.
        debris_radii: ``(K,)`` impurity radii in µm.
        time_s: World time.
        events: Physical events of the last control period.
    """

    bead_positions: np.ndarray
    trap_positions: np.ndarray
    trapped: np.ndarray
    trap_on: np.ndarray
    debris_positions: np.ndarray
    debris_radii: np.ndarray
    time_s: float = 0.0
    events: tuple[PhysicalEvent, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        for name in (
            "bead_positions",
            "trap_positions",
            "trapped",
            "trap_on",
            "debris_positions",
            "debris_radii",
        ):
            arr = getattr(self, name)
            # an owned read-only array cannot change under us; anything else is copied
            if not isinstance(arr, np.ndarray) or arr.flags.writeable or arr.base is not None:
                arr = np.array(arr, copy=True)
                arr.setflags(write=False)
            object.__setattr__(self, name, arr)


def frozen_state(**fields: object) -> BackendState:
    """A :class:`BackendState` from arrays that are owned and read-only already (no checks).

    For a backend's hot path; anything else goes through the normal constructor.
    """
    state = object.__new__(BackendState)
    state.__dict__.update(fields)
    return state


@runtime_checkable
class Backend(Protocol):
    """A world the task can drive: the simulator, the kinematic model or the rig.

    Implementations: :class:`oet_gym.backends.kinematic.KinematicBackend`,
    :class:`oet_gym.backends.sim.SimBackend` and the rig's ``RigBackend``.
    """

    #: True when the same seed and actions give the same trajectory.
    deterministic: bool

    def reset(
        self, bead_positions: np.ndarray, bead_types: np.ndarray, rng: np.random.Generator
    ) -> BackendState:
        """Start a new episode with beads (and their traps) at ``bead_positions``.

        Args:
            bead_positions: ``(N, 2)`` requested bead centres in µm (a rig reports where
                the beads really are instead).
            bead_types: ``(N,)`` type index of every bead (into the config's bead types).
            rng: The env's generator; the only source of randomness.
        """
        ...

    def step(self, trap_targets: np.ndarray, rng: np.random.Generator) -> BackendState:
        """Move every switched-on trap to ``trap_targets`` (``(N, 2)`` µm) over one period."""
        ...

    def release(self, beads: np.ndarray) -> None:
        """Switch off the traps of the given bead indices (failed beads float free)."""
        ...

    def close(self) -> None:
        """Release resources (windows, hardware)."""
        ...
