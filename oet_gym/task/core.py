"""The OET task over any :class:`~oet_gym.backends.base.Backend` (the paper's Algorithm 1).

Backend-agnostic and API-agnostic: it takes an array of actions, drives the backend one
control period and returns arrays (observations, masks, rewards, terminations, events) and
a :class:`~oet_gym.task.snapshot.TaskSnapshot`. The PettingZoo and Gymnasium envs are thin
adapters around it.

Order of one step:
1. every active bead's trap moves one cell by its action (a move that would leave the grid
   or put the bead against the wall holds the trap and is flagged ``invalid_action``);
2. the backend advances one control period;
3. failures: physical escapes and contacts reported by the backend; pairs of traps that
   come closer than their safe distance at any moment of the move (the one predicate,
   :func:`oet_gym.safe_distance.conflict_pairs` with the move's end points; crossings of
   diagonal moves included) fail every active member, the weaker bead (smaller trap
   force; ties both) by ``"escape"``, the stronger by ``"collision"``; a trap on an
   obstacle cell or an impurity's inflated disc fails by ``"collision"``; failed beads'
   traps are switched off;
4. arrivals: an active bead whose trap is on its assigned goal cell and whose bead is within
   ``arrival_tolerance_um`` of the goal arrives; it stays there as a fixed obstacle and its
   goal is taken;
5. every ``assignment_period`` steps, goals are re-assigned within each type;
6. rewards, observations and the snapshot.

Steps 1, 3–4, the rewards and the observations run in compiled loops
(:mod:`oet_gym.task._kernels`: ``move``, ``judge`` and ``observe_all``), checked against
the readable definitions and hand-worked worlds in the tests. Snapshot fields that change
rarely (status, assigned and free goals) and the index sets of the goal assignment are
kept between steps and rebuilt when their inputs change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from oet_gym.actions import ACTION_DELTAS, N_ACTIONS
from oet_gym.backends.base import Backend, BackendState
from oet_gym.config import OETConfig
from oet_gym.patterns import PatternContext, get_pattern, validate_layout
from oet_gym.safe_distance import resolve_safe_distances
from oet_gym.task import _kernels
from oet_gym.task.assignment import assign_goals, eq2_cost_kernel
from oet_gym.task.grid import cell_centres, positions_to_cells, wall_margin_mask
from oet_gym.task.occupancy import OccupancyModel
from oet_gym.task.scenario import check_layout, sample_layout
from oet_gym.task.snapshot import ACTIVE, ARRIVED, ESCAPED, TaskSnapshot

EVENT_NONE = "none"
EVENT_ARRIVED = "arrived"
EVENT_ESCAPE = "escape"
EVENT_COLLISION = "collision"
#: Event names by the codes of :func:`oet_gym.task._kernels.judge`.
EVENT_NAMES = (EVENT_NONE, EVENT_ARRIVED, EVENT_ESCAPE, EVENT_COLLISION)


@dataclass(frozen=True)
class TaskStep:
    """Everything one reset or step produced, as arrays in agent order.

    Attributes:
        maps: ``(N, 3, H, W)`` float32 target-centred maps.
        action_mask: ``(N, 9)`` int8, 1 where a move is allowed.
        rewards: ``(N,)`` float reward of this step (0 for beads already done).
        terminated: ``(N,)`` bool, True for beads that became done at this step.
        truncated: True when the step limit was reached.
        events: Event name per bead for this step.
        invalid_action: ``(N,)`` bool, the bead's action was held (left the grid).
        snapshot: The shared read-only snapshot.
        mask_codes: ``(N,)`` int64, ``action_mask`` as bits (bit ``a`` set when action ``a``
            is allowed).
    """

    maps: np.ndarray
    action_mask: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: bool
    events: tuple[str, ...]
    invalid_action: np.ndarray
    snapshot: TaskSnapshot
    mask_codes: np.ndarray


class OETTask:
    """Stateful task logic: grid, constraints, goals, rewards over one backend."""

    def __init__(self, config: OETConfig, backend: Backend) -> None:
        """Build the task.

        Args:
            config: The validated config.
            backend: The world to drive.
        """
        self.config = config
        self.backend = backend
        self.safe_distances = resolve_safe_distances(config)
        self.pattern = get_pattern(config.pattern, config)
        self.types = np.asarray(config.agent_types, dtype=np.int64)
        self.types.setflags(write=False)
        self.agent_ids = config.agent_ids
        self.n = len(self.types)
        self.type_radii = np.array([b.radius_um for b in config.bead_types])
        self.type_radii.setflags(write=False)
        self.type_force = np.array([config.physics.trap_force(b) for b in config.bead_types])
        self.occupancy = OccupancyModel(
            grid_shape=config.grid_shape,
            cell_um=config.cell_um,
            safe_distances=self.safe_distances,
            bead_radii=self.type_radii,
            obstacle_cells=np.asarray(config.obstacle_cells, dtype=np.int64).reshape(-1, 2),
        )
        self._deltas = ACTION_DELTAS
        # Per type, padded by one cell: True where a trap may go (inside, clear of the wall).
        self._reachable = np.zeros(
            (config.n_types, config.grid_shape[0] + 2, config.grid_shape[1] + 2), bool
        )
        self._reachable[:, 1:-1, 1:-1] = ~np.stack(
            [wall_margin_mask(float(r), config.cell_um, config.grid_shape) for r in self.type_radii]
        )
        self._no_discs = np.zeros((0, 3))
        self._no_discs.setflags(write=False)
        self._quiet = (EVENT_NONE,) * self.n
        self._nowhere = np.zeros(self.n, dtype=bool)
        self._limit = self.safe_distances[self.types][:, self.types]
        self._type_names = config.type_names
        self._safe_cells = self.safe_distances / config.cell_um
        self._obstacle_cells = np.asarray(config.obstacle_cells, dtype=np.int64).reshape(-1, 2)
        self._obstacle_cells.setflags(write=False)
        self._goal_cells_by_type: tuple[np.ndarray, ...] = ()
        self._free_goals: tuple[np.ndarray, ...] | None = None  # None: to recompute
        # per-step snapshot fields that change rarely, frozen copies (None: to recompute)
        self._frozen_status: np.ndarray | None = None
        self._goals = np.zeros((self.n, 2), dtype=np.int64)  # goal_cells[assigned], frozen
        self._any_free = False  # some bead escaped or collided (it floats free as debris)
        self._assign_cache: tuple[bytes, tuple[np.ndarray, ...]] = (b"", ())
        self._snapshot_base: dict[str, object] = {}
        self._obstacle_xy = np.asarray(config.obstacle_cells, dtype=np.float64).reshape(-1, 2)
        self.step_index = 0
        self.status = np.zeros(self.n, dtype=np.int64)
        self.cells = np.zeros((self.n, 2), dtype=np.int64)
        self.goal_cells = np.zeros((self.n, 2), dtype=np.int64)  # all goals, agent order
        self.assigned = np.arange(self.n)  # goal index (into goal_cells) per bead
        self.goal_taken = np.zeros(self.n, dtype=bool)
        self.world: BackendState | None = None

    # ------------------------------------------------------------------ layout
    def _layout(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        allowed = ~self.occupancy.static
        ids = self.agent_ids
        pattern = self.pattern
        ctx = PatternContext(self.safe_distances, allowed, self.occupancy.offsets)
        layout = None
        if cfg.starts_um is not None:
            starts = positions_to_cells(np.asarray(cfg.starts_um), cfg.cell_um, cfg.grid_shape)
        elif pattern.provides_starts:
            layout = pattern(cfg, ctx, rng)
            assert layout.starts is not None
            starts = layout.starts
            self._validate(starts, allowed, "start")
        else:
            starts = sample_layout(
                self.types, self.safe_distances, cfg.cell_um, allowed, self.occupancy.offsets, rng
            )
        check_layout(
            starts, self.types, self.safe_distances, cfg.cell_um, allowed, ids, what="start"
        )
        if cfg.goals_um is not None:
            goals = positions_to_cells(np.asarray(cfg.goals_um), cfg.cell_um, cfg.grid_shape)
        else:
            if layout is None:
                layout = pattern(cfg, ctx, rng)
            goals = layout.goals
            self._validate(goals, allowed, "goal")
        check_layout(goals, self.types, self.safe_distances, cfg.cell_um, allowed, ids, what="goal")
        return starts, goals

    def _validate(self, cells: np.ndarray, allowed: np.ndarray, what: str) -> None:
        """Raise the pattern's own message (index, type, cell, rule, by how much)."""
        validate_layout(
            cells,
            self.config,
            self.safe_distances,
            source=self.pattern.source,
            what=what,
            allowed=allowed,
        )

    # ------------------------------------------------------------------ API
    def reset(self, rng: np.random.Generator) -> TaskStep:
        """Sample a layout, reset the backend, assign goals; return the first observation."""
        starts, goals = self._layout(rng)
        self.step_index = 0
        self.status[:] = ACTIVE
        self.cells = starts.copy()
        self.cells.setflags(write=False)
        self.goal_cells = goals.copy()
        self.assigned = np.arange(self.n)
        self.goal_taken[:] = False
        self._goal_cells_by_type = _frozen_tuple(
            goals[self.types == t] for t in range(self.config.n_types)
        )
        self._free_goals = None
        self._frozen_status = None
        self._any_free = False
        self._assign_cache = (b"", ())
        self._snapshot_base = self._snapshot_constants()
        self.world = self.backend.reset(cell_centres(starts, self.config.cell_um), self.types, rng)
        self._update_goals()
        assigned = False
        if self.config.goal_assignment != "off":
            self._assign()
            assigned = True
        zeros = np.zeros(self.n)
        debris = self._debris()
        discs = self.occupancy.disc_masks(debris) if len(debris) else None
        return self._result(
            zeros,
            np.zeros(self.n, bool),
            self._quiet,
            np.zeros(self.n, bool),
            assigned,
            debris,
            discs,
        )

    def step(self, actions: np.ndarray, rng: np.random.Generator) -> TaskStep:
        """Advance one control period.

        Args:
            actions: ``(N,)`` ints in ``[0, 9)``; entries of beads that are done are ignored.
            rng: The env's generator.
        """
        cfg = self.config
        active = self.status == ACTIVE
        target, invalid, centres = _kernels.move(
            self.cells,
            np.asarray(actions, dtype=np.int64),
            self.status,
            self.types,
            self._reachable,
            self._deltas,
            cfg.cell_um,
        )
        target.setflags(write=False)  # a new array every step, shared with the snapshot
        start_cells = self.cells
        self.cells = target
        goals = self._goals
        self.world = self.backend.step(centres, rng)

        codes = np.zeros(self.n, dtype=np.int8)
        for ev in self.world.events:
            kind = _kernels.ESCAPE_EVENT if ev.kind == "escape" else _kernels.COLLISION_EVENT
            for b in (ev.bead, ev.other if ev.kind == "collision" else None):
                if b is not None and b >= 0 and active[b] and codes[b] == _kernels.NONE:
                    codes[b] = kind
        debris = self._debris()
        discs = self.occupancy.disc_masks(debris) if len(debris) else None
        if discs is not None or len(self._obstacle_cells):
            canvas = self.occupancy.canvas(self.cells, self.types, np.zeros(self.n, bool), discs)
            on_block = self.occupancy.blocked_at(canvas, self.cells, self.types)
        else:
            on_block = self._nowhere
        # arrived beads that the world knocked out of their trap free their goal again
        lost = False
        if self.world.trapped.sum() < self.n:
            knocked = (self.status == ARRIVED) & ~self.world.trapped
            if knocked.any():
                lost = True
                self.goal_taken[self.assigned[knocked]] = False
                self._free_goals_changed()
                self.status[knocked] = ESCAPED
                self.backend.release(np.flatnonzero(knocked))
        rw = cfg.rewards
        rewards = np.empty(self.n)
        # steps 3-4: conflicts (the compiled twin of safe_distance.conflict_pairs with the
        # move's end points), obstacles, arrivals; step 6: rewards
        _kernels.judge(
            start_cells,
            self.cells,
            self.types,
            self.status,
            codes,
            on_block,
            self.type_force,
            self._limit,
            goals,
            self.world.bead_positions,
            cfg.cell_um,
            cfg.arrival_tolerance_um,
            rw.step_cost,
            rw.progress,
            rw.arrival,
            rw.failure,
            rewards,
        )
        code_list = codes.tolist()
        events = self._quiet
        failed = False
        if any(code_list):  # the judgement changed the status of some beads
            events = tuple(EVENT_NAMES[c] for c in code_list)
            arrived = codes == _kernels.ARRIVED_EVENT
            if arrived.any():
                self.goal_taken[self.assigned[arrived]] = True
                self._free_goals_changed()
            failed_beads = codes >= _kernels.ESCAPE_EVENT
            if failed_beads.any():
                failed = True
                self.backend.release(np.flatnonzero(failed_beads))
        if failed or lost:  # these beads now float free as discs
            self._any_free = True
            debris = self._debris()
            discs = self.occupancy.disc_masks(debris)
        if lost or any(code_list):
            self._frozen_status = None
            terminated = active & (self.status != ACTIVE)
        else:
            terminated = np.zeros(self.n, dtype=bool)
        self.step_index += 1
        assigned = False
        if cfg.goal_assignment == "periodic" and self.step_index % cfg.assignment_period == 0:
            self._assign(debris)
            assigned = True
        return self._result(rewards, terminated, events, invalid, assigned, debris, discs)

    # ------------------------------------------------------------------ parts
    def _free_goals_changed(self) -> None:
        """``goal_taken`` changed: the free goals of the snapshot are to recompute."""
        self._free_goals = None

    def _update_goals(self) -> None:
        """The assigned goal cell of every bead, frozen (shared with the snapshots)."""
        goals = self.goal_cells[self.assigned]
        goals.setflags(write=False)
        self._goals = goals

    def _debris(self) -> np.ndarray:
        """``(K, 3)`` free discs: impurities, and beads that float free after failing."""
        assert self.world is not None
        if not self._any_free and not len(self.world.debris_radii):
            return self._no_discs
        free = self.status >= ESCAPED  # escaped or collided
        parts = [
            np.column_stack(
                [self.world.debris_positions.reshape(-1, 2), self.world.debris_radii.reshape(-1)]
            )
        ]
        if free.any():
            parts.append(
                np.column_stack(
                    [self.world.bead_positions[free], self.type_radii[self.types[free]]]
                )
            )
        debris = np.concatenate(parts, axis=0)
        debris.setflags(write=False)
        return debris

    def _assignment_sets(self) -> tuple[np.ndarray, ...]:
        """Index sets of the assignment; they change only with the status and taken goals."""
        key = self.status.tobytes() + self.goal_taken.tobytes()
        if self._assign_cache[0] != key:
            beads = np.flatnonzero(self.status == ACTIVE)
            goals = np.flatnonzero(~self.goal_taken)
            others = np.flatnonzero(self.status <= ARRIVED)  # active and arrived beads
            bead_types = self.types[beads]
            radii = np.ascontiguousarray(self._safe_cells[bead_types][:, self.types[others]])
            pairs = bead_types[:, None] == self.types[goals][None, :]
            goal_xy = self.goal_cells[goals].astype(np.float64)
            self._assign_cache = (key, (beads, goals, others, bead_types, radii, pairs, goal_xy))
        return self._assign_cache[1]

    def _assign(self, debris: np.ndarray | None = None) -> None:
        """Kuhn–Munkres within each type over the free goals (eq. 2 costs).

        Args:
            debris: The output of :meth:`_debris` for the current state, if known.
        """
        cfg = self.config
        beads, goals, others, bead_types, radii, pairs, goal_xy = self._assignment_sets()
        if not len(beads):
            return
        points = self.cells[others].astype(np.float64)
        if debris is None:
            debris = self._debris()
        if len(debris) or len(self._obstacle_xy):
            # impurities and free beads (centres in cells) and static obstacle cells, each
            # inflated by the moving bead's radius
            bead_r = self.type_radii[bead_types][:, None] / cfg.cell_um
            points = np.concatenate(
                [points, debris[:, [1, 0]] / cfg.cell_um - 0.5, self._obstacle_xy]
            )
            radii = np.concatenate(
                [
                    radii,
                    debris[:, 2][None, :] / cfg.cell_um + bead_r,
                    np.broadcast_to(0.5 + bead_r, (len(beads), len(self._obstacle_xy))),
                ],
                axis=1,
            )
        # One matrix for all (bead, goal) pairs; pairs across types are forbidden (infinite
        # cost), so this one Kuhn–Munkres solve is the separate per-type solves together
        # (every type has at least as many free goals as active beads). A bead sits at the
        # start of its own segments, where it never counts as blocking.
        cost = eq2_cost_kernel(
            self.cells[beads].astype(np.float64),
            goal_xy,
            points,
            np.ascontiguousarray(radii),
            len(others),
            float(cfg.detour_discount),
            float(cfg.obstacle_weight),
            pairs,
            np.inf,
        )
        self.assigned[beads] = goals[assign_goals(cost)]
        self._update_goals()

    def _snapshot_constants(self) -> dict[str, object]:
        """Snapshot fields fixed for the episode, in field order (the others are placeholders)."""
        cfg = self.config
        return {
            "step": 0,
            "grid_shape": cfg.grid_shape,
            "cell_um": cfg.cell_um,
            "type_names": self._type_names,
            "agent_ids": self.agent_ids,
            "agent_types": self.types,
            "cells": None,
            "trap_positions_um": None,
            "bead_positions_um": None,
            "goals": None,
            "status": None,
            "goal_cells": self._goal_cells_by_type,
            "free_goals": None,
            "obstacle_cells": self._obstacle_cells,
            "debris": None,
            "safe_distances": self.safe_distances,
            "bead_radii": self.type_radii,
            "assigned_this_step": False,
        }

    def _snapshot(self, assigned: bool, debris: np.ndarray) -> TaskSnapshot:
        assert self.world is not None
        if self._free_goals is None:
            self._free_goals = _frozen_tuple(
                self.goal_cells[(self.types == t) & ~self.goal_taken]
                for t in range(self.config.n_types)
            )
        if self._frozen_status is None:
            status = self.status.copy()
            status.setflags(write=False)
            self._frozen_status = status
        fields = self._snapshot_base.copy()
        fields["step"] = self.step_index
        fields["cells"] = self.cells
        fields["trap_positions_um"] = self.world.trap_positions
        fields["bead_positions_um"] = self.world.bead_positions
        fields["goals"] = self._goals
        fields["status"] = self._frozen_status
        fields["free_goals"] = self._free_goals
        fields["debris"] = debris
        fields["assigned_this_step"] = assigned
        return TaskSnapshot._from_frozen_dict(fields)

    def _result(
        self,
        rewards: np.ndarray,
        terminated: np.ndarray,
        events: tuple[str, ...],
        invalid: np.ndarray,
        assigned: bool,
        debris: np.ndarray,
        discs: np.ndarray | None,
    ) -> TaskStep:
        maps, masks, codes = self.occupancy.observe_all(
            self.cells, self.types, self._goals, self.status, discs
        )
        return TaskStep(
            maps=maps,
            action_mask=masks,
            rewards=rewards,
            terminated=terminated,
            truncated=self.step_index >= self.config.max_steps,
            events=events,
            invalid_action=invalid,
            snapshot=self._snapshot(assigned, debris),
            mask_codes=codes,
        )


def _frozen_tuple(arrays: object) -> tuple[np.ndarray, ...]:
    out = []
    for a in arrays:  # type: ignore[attr-defined]
        a = np.array(a)
        a.setflags(write=False)
        out.append(a)
    return tuple(out)


__all__ = [
    "EVENT_ARRIVED",
    "EVENT_COLLISION",
    "EVENT_ESCAPE",
    "EVENT_NONE",
    "N_ACTIONS",
    "OETTask",
    "TaskStep",
]
