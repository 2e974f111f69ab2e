"""The safety shield of the paper's Algorithm 1, around any policy.

Before the actions of a step are executed, the joint move is checked against the task's
constraints, read from the snapshot alone:

* a trap may not leave the workspace or end on a cell its bead may not occupy (the wall
  margin, static obstacles, debris inflated by the bead radius, the footprint of a bead
  that has arrived);
* no two traps may come closer than their safe distance r_s at any moment of the move
  (the env's own predicate, :func:`oet_gym.safe_distance.conflict_pairs` with the move's
  end points; arrived beads take part as fixed traps); between two active beads r_s is
  widened by the expert's planning margin, by the expert's rule (:func:`violations`);
* two active beads already inside the widened r_s (they keep the bare one) may not step
  side by side, one of them diagonally, and stay inside it: the bead behind waits
  (:func:`band_moves`; on the physics backend such a pair of 20 µm beads can lose one).

The repair ("update actions A_t via expert algorithm" in Algorithm 1): the actions of the
beads involved in a violation are replaced by the expert's actions for those beads; if the
mixed joint move still breaks a constraint, every bead takes the expert's action (the
expert's joint move is conflict-free whenever it has a plan); if even that fails (the
expert found no plan in its time budget), the offending beads stop, and so does every bead
whose move a stopped bead would then block, until the move keeps the constraints. The
shield counts the steps it changed and the actions it replaced.

Algorithm 1 loops until every bead has arrived; an env episode has a step limit, and a
learned policy can also fail by wandering (two beads that keep giving way to each other).
So the shield also watches progress (``patience``, our addition): a bead whose distance
to its assigned goal has not fallen below its best for ``patience`` steps is handed to the
expert for the rest of the episode (its actions are the expert's, checked like the rest);
``stats()["beads_handed_over"]`` counts them. ``patience=None`` switches this off.

A bead that arrives becomes a fixed obstacle (its footprint) for the rest of the episode,
so an arrival can wall off a bead, or a goal that a bead still to come needs, for good.
Before the move the shield therefore checks that the beads of each type can still all
reach distinct free goals of their type (:func:`sealing_arrivals`: no 8-connected
component of the cells the type may occupy holds more of its beads than of its free
goals) once this step's arrivals are in place; if an arrival breaks that, the arriving
beads and the beads left short are handed to the expert, whose joint plan orders them.
The check runs on the repaired move (a repair can itself bring a bead onto its goal).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from oet_agents.policy import Policy, make_policy, register_policy
from oet_gym.actions import ACTION_DELTAS
from oet_gym.safe_distance import conflict_pairs
from oet_gym.task.grid import cell_centres
from oet_gym.task.snapshot import ACTIVE, ARRIVED, TaskSnapshot
from oet_gym.types import AgentID

__all__ = [
    "ShieldedPolicy",
    "band_moves",
    "goal_cuts_off",
    "pair_limits",
    "sealing_arrivals",
    "violations",
]


def _joint_move(
    snapshot: TaskSnapshot, actions: Mapping[AgentID, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per bead: the action (0 for inactive or missing beads), the active mask, the end cell."""
    act = np.zeros(snapshot.n_agents, dtype=np.int64)
    for agent, a in actions.items():
        act[snapshot.index(agent)] = int(a)
    active = snapshot.status == ACTIVE
    act[~active] = 0
    return act, active, snapshot.cells + ACTION_DELTAS[act]


def violations(
    snapshot: TaskSnapshot,
    actions: Mapping[AgentID, int],
    free: np.ndarray | None = None,
    margin_um: float = 0.0,
) -> set[AgentID]:
    """The agents whose action, in this joint move, breaks a constraint (see module doc).

    Args:
        snapshot: The state before the move.
        actions: An action (0–8) for every active agent (missing agents stop).
        free: Optional ``(T, H, W)`` cells each bead type may occupy (computed if None).
        margin_um: Added to r_s between two active beads, as the expert plans
            (:class:`oet_agents.expert.ExpertPolicy`'s ``safety_margin_um``, by the same
            rule: a pair whose cells or goals are already closer than r_s + margin keeps
            the bare r_s).
    """
    if free is None:
        from oet_agents.mapf import MAPFProblem

        free = _free_by_type(snapshot, MAPFProblem)
    h, w = snapshot.grid_shape
    act, active, end = _joint_move(snapshot, actions)
    bad: set[int] = set()
    for i in np.flatnonzero(active & (act != 0)).tolist():
        r, c = int(end[i, 0]), int(end[i, 1])
        if not (0 <= r < h and 0 <= c < w) or not free[snapshot.agent_types[i], r, c]:
            bad.add(i)
    present = active | (snapshot.status == ARRIVED)
    cell = snapshot.cell_um
    t = snapshot.agent_types
    limit = pair_limits(snapshot, margin_um)
    pairs = conflict_pairs(
        cell_centres(snapshot.cells, cell),
        t,
        snapshot.safe_distances,
        mask=active,
        end=cell_centres(np.clip(end, 0, [h - 1, w - 1]), cell),
        present=present,
        limit=limit,
    )
    for i, j in pairs:
        bad.update(k for k in (i, j) if active[k])
    return {snapshot.agent_ids[i] for i in bad}


def band_moves(
    snapshot: TaskSnapshot, actions: Mapping[AgentID, int], margin_um: float
) -> set[AgentID]:
    """One bead of each pair that would move side by side inside r_s + ``margin_um``.

    A pair of active beads closer than r_s + ``margin_um`` before the move keeps the bare
    r_s (:func:`pair_limits`), but on the physics backend two such beads that both step,
    one of them diagonally, and stay that close can lose one (two 20 µm beads 31.6 µm
    apart, r_s 31.0 µm: in 1-2 of 10 noise seeds over four diagonal steps,
    ``docs/ihvin_gat.md``, *Behind the shield*). For each such pair one bead is returned,
    the one whose waiting leaves the other's move farther from it (the bead behind): it
    waits, the other moves on. Empty for ``margin_um`` 0.
    """
    if margin_um <= 0:
        return set()
    act, active, end = _joint_move(snapshot, actions)
    moving = np.flatnonzero(active & (act != 0))
    if moving.size < 2:
        return set()
    wide = pair_limits(snapshot) + margin_um  # r_s + margin for every pair
    diagonal = (ACTION_DELTAS[act] != 0).all(axis=1)
    out: set[int] = set()
    for x, i in enumerate(moving.tolist()):
        for j in moving[x + 1 :].tolist():
            if not (diagonal[i] or diagonal[j]):
                continue
            near = wide[i, j] / snapshot.cell_um
            if (
                np.hypot(*(snapshot.cells[i] - snapshot.cells[j])) < near
                and np.hypot(*(end[i] - end[j])) < near
            ):  # the one waits whose waiting leaves the other farther from it
                j_moves_off = np.hypot(*(end[j] - snapshot.cells[i]))
                out.add(i if j_moves_off >= np.hypot(*(end[i] - snapshot.cells[j])) else j)
    return {snapshot.agent_ids[k] for k in out}


def pair_limits(snapshot: TaskSnapshot, margin_um: float = 0.0) -> np.ndarray:
    """``(N, N)`` distance each pair of beads must keep: r_s, or r_s + ``margin_um``.

    As the expert's :class:`~oet_agents.mapf.MAPFProblem`: the margin widens r_s between
    two active beads only, and not for a pair whose cells or goals already sit inside it.
    """
    t = snapshot.agent_types
    limit = snapshot.safe_distances[t[:, None], t[None, :]].astype(np.float64)
    if margin_um <= 0:
        return limit
    active = snapshot.status == ACTIVE
    wide = limit + margin_um
    both = active[:, None] & active[None, :]
    for cells in (snapshot.cells, snapshot.goals):
        d = (cells[:, None, :] - cells[None, :, :]).astype(np.float64) * snapshot.cell_um
        both &= np.hypot(d[..., 0], d[..., 1]) >= wide
    return np.where(both, wide, limit)


def sealing_arrivals(
    snapshot: TaskSnapshot, actions: Mapping[AgentID, int], free: np.ndarray | None = None
) -> set[AgentID]:
    """Arrivals of this move that would wall an active bead off from all its free goals.

    Returns the arriving beads and the beads they cut off (empty if none). Reachability is
    8-connected on the cells a type may occupy (the move graph of the planners'
    :class:`GridGraph`); the beads of a type can all still reach distinct free goals of
    their type exactly when no connected component holds more of them than of those goals.
    A move seals if that holds now and fails once the beads that end the move on their
    goals have become fixed obstacles (the others at the cells the move leaves them on);
    the beads cut off are those in the components left short of goals. This also catches
    an arrival that walls off a *goal* (from every bead still to come), not only a bead.
    ``free``, if given, must be this snapshot's (``MAPFProblem.from_snapshot(snapshot,
    agents=[]).free``); the cells after the move are it less the arrivals' footprints.
    """
    arriving, cut = _sealing(snapshot, actions, free)
    return arriving | cut if cut else set()


def _sealing(
    snapshot: TaskSnapshot, actions: Mapping[AgentID, int], free: np.ndarray | None = None
) -> tuple[set[AgentID], set[AgentID]]:
    """:func:`sealing_arrivals` split into (the arriving beads, the beads they cut off)."""
    from oet_agents.mapf import MAPFProblem

    _, active, end = _joint_move(snapshot, actions)
    arriving = active & np.all(end == snapshot.goals, axis=1)
    if not arriving.any() or arriving.sum() == active.sum():
        return set(), set()
    if free is None:
        free = _free_by_type(snapshot, MAPFProblem)
    return _cut_off(snapshot, active, arriving, end, free)


def goal_cuts_off(
    snapshot: TaskSnapshot, agent: AgentID, free: np.ndarray | None = None
) -> set[AgentID]:
    """The active beads that ``agent`` would wall off from their goals if it stood on its goal.

    :func:`sealing_arrivals`'s test for a bead that is not next to its goal: ``agent`` as if
    fixed on its goal now, every other bead where it stands. Empty when the beads are
    already short of goals without it. ``free`` as in :func:`sealing_arrivals`.
    """
    from oet_agents.mapf import MAPFProblem

    active = snapshot.status == ACTIVE
    i = snapshot.index(agent)
    if not active[i] or active.sum() < 2:
        return set()
    if free is None:
        free = _free_by_type(snapshot, MAPFProblem)
    end = np.array(snapshot.cells)
    end[i] = snapshot.goals[i]
    arriving = np.zeros(snapshot.n_agents, dtype=bool)
    arriving[i] = True
    return _cut_off(snapshot, active, arriving, end, free)[1]


def _cut_off(
    snapshot: TaskSnapshot,
    active: np.ndarray,
    arriving: np.ndarray,
    end: np.ndarray,
    free: np.ndarray,
) -> tuple[set[AgentID], set[AgentID]]:
    """(the arriving beads, the active ones they cut off) with the beads at ``end``."""
    from scipy.ndimage import label

    from oet_agents.mapf.problem import arrived_footprint

    h, w = snapshot.grid_shape
    # the free cells once the arriving beads are fixed: the ones now less their footprints
    # (what MAPFProblem.from_snapshot of the state after the move gives, without the walls,
    # obstacles, debris and earlier arrivals done again)
    after = np.array(free, dtype=bool)
    for i in np.flatnonzero(arriving).tolist():
        after &= ~arrived_footprint(snapshot, end[i], int(snapshot.agent_types[i]))
    taken = {(int(r), int(c)) for r, c in snapshot.goals[arriving]}
    eight = np.ones((3, 3), dtype=bool)
    cut: set[int] = set()
    for t in np.unique(snapshot.agent_types[active & ~arriving]).tolist():
        goals = [(int(r), int(c)) for r, c in snapshot.free_goals[t]]
        of_t = active & (snapshot.agent_types == t)
        before_lab = _free_labels(free, t)
        after_lab, _ = label(after[t], structure=eight)
        if _short_components(before_lab, snapshot.cells[of_t], goals):
            continue  # already short of goals somewhere: not this move's doing
        stay = np.flatnonzero(of_t & ~arriving)
        left = [g for g in goals if g not in taken]
        short = _short_components(after_lab, end[stay], left)
        for i in stay.tolist():
            r, c = (int(x) for x in end[i])
            if 0 <= r < h and 0 <= c < w and int(after_lab[r, c]) in short:
                cut.add(i)
    ids = snapshot.agent_ids
    return {ids[i] for i in np.flatnonzero(arriving).tolist()}, {ids[i] for i in cut}


def _free_labels(free: np.ndarray, t: int) -> np.ndarray:
    """``scipy.ndimage.label`` of ``free[t]``, 8-connected, kept for the last ``free`` seen.

    The free cells change only when a bead arrives, and the sealing check labels them at
    every step (several times when it tries the arrivals one by one).
    """
    from scipy.ndimage import label

    key = (free.shape, free.tobytes())
    last = _FREE_LABELS.get("last")
    if last is None or last[0] != key:  # replaced whole: a thread keeps the entry it read
        last = (key, {})
        _FREE_LABELS["last"] = last
    lab = last[1].get(t)
    if lab is None:
        lab, _ = label(free[t], structure=np.ones((3, 3), dtype=bool))
        lab.flags.writeable = False
        last[1][t] = lab
    return lab


#: :func:`_free_labels`' last free cells and their labels per type.
_FREE_LABELS: dict[str, tuple[tuple, dict[int, np.ndarray]]] = {}


def _short_components(lab: np.ndarray, cells: Any, goals: Any) -> set[int]:
    """Labels of the components of ``lab`` that hold more of ``cells`` than of ``goals``.

    Every bead of a type needs a free goal of its type in its own connected component
    (beads and goals of one component can be matched in any order), so a component with
    more beads than goals leaves one of them without a goal. Cells off the grid or on a
    blocked cell (label 0) do not count.
    """
    h, w = lab.shape

    def labels(points: Any) -> np.ndarray:  # points per label (0: off the grid or blocked)
        p = np.asarray(points, dtype=np.int64).reshape(-1, 2)
        on = (p[:, 0] >= 0) & (p[:, 0] < h) & (p[:, 1] >= 0) & (p[:, 1] < w)
        return np.bincount(lab[p[on, 0], p[on, 1]].ravel(), minlength=int(lab.max()) + 1)

    beads, have = labels(cells), labels(goals)
    return set((np.flatnonzero(beads[1:] > have[1:]) + 1).tolist())


def steps_without_progress(
    best: dict[AgentID, tuple[float, int, tuple[int, int]]],
    snapshot: TaskSnapshot,
    agent: AgentID,
    dist: float,
) -> int:
    """Steps since ``agent``'s distance to its goal last reached a new best (0: now).

    ``best`` holds, per agent, (best distance, step it was reached, goal cell) and is
    updated in place; a new goal (reassignment) starts a new record. ``dist`` is the
    agent's distance to its goal now, in whatever metric the caller watches.
    """
    i = snapshot.index(agent)
    goal = (int(snapshot.goals[i][0]), int(snapshot.goals[i][1]))
    record = best.get(agent)
    if record is None or record[2] != goal or dist < record[0]:
        best[agent] = (dist, snapshot.step, goal)  # new goal or progress
        return 0
    return snapshot.step - record[1]


def _free_by_type(snapshot: TaskSnapshot, problem_cls: Any) -> np.ndarray:
    """Cells each bead type may occupy (wall, obstacles, debris; arrived beads by pairs)."""
    return problem_cls.from_snapshot(snapshot, agents=[]).free


class ShieldedPolicy:
    """A policy whose unsafe actions are repaired by an expert before execution.

    Attributes:
        steps: Steps acted on.
        steps_shielded: Steps where at least one action was replaced.
        actions_total: Actions proposed.
        actions_replaced: Actions replaced by the repair.
    """

    def __init__(
        self,
        policy: Policy | str,
        expert: Policy | str = "cbs",
        patience: int | None = 10,
        margin_um: float | None = None,
        **expert_kwargs: Any,
    ) -> None:
        """Wrap ``policy`` (an object or a registered name) with ``expert`` as the repair.

        Args:
            policy: The policy to shield.
            expert: The repair (and the hand-over policy of stalled beads).
            patience: Steps without a new best distance to the goal after which a bead
                is handed to the expert (None: never).
            margin_um: Added to r_s between active beads in the check (see
                :func:`violations`); None: the expert's ``safety_margin_um`` (1 µm for
                the planning experts; 0 for an expert without one).
            **expert_kwargs: Passed to ``make_policy(expert)``.
        """
        if patience is not None and (not isinstance(patience, int) or patience < 1):
            raise ValueError(f"ShieldedPolicy: patience must be a positive int or None, "
                             f"got {patience!r}")  # fmt: skip
        self.policy = make_policy(policy) if isinstance(policy, str) else policy
        self.expert = make_policy(expert, **expert_kwargs) if isinstance(expert, str) else expert
        self.patience = patience
        if margin_um is None:
            margin_um = float(getattr(self.expert, "safety_margin_um", 0.0))
        if not margin_um >= 0:
            raise ValueError(f"ShieldedPolicy: margin_um must be >= 0, got {margin_um!r}")
        self.margin_um = float(margin_um)
        self._reset_counters()

    def _reset_counters(self) -> None:
        self.steps = self.steps_shielded = self.actions_total = self.actions_replaced = 0
        self._best: dict[AgentID, tuple[float, int, tuple[int, int]]] = {}
        self.handed_over: set[AgentID] = set()

    def reset(self, seed: int | None = None) -> None:
        """Reset both policies and the counters."""
        self.policy.reset(seed)
        self.expert.reset(seed)
        self._reset_counters()

    def _watch(self, snapshot: TaskSnapshot, agents: list[AgentID]) -> None:
        """Hand beads that made no progress for ``patience`` steps to the expert."""
        if self.patience is None:
            return
        for a in agents:
            if a in self.handed_over:
                continue
            i = snapshot.index(a)
            if int(snapshot.status[i]) != ACTIVE:
                continue
            dist = float(np.hypot(*(snapshot.cells[i] - snapshot.goals[i])))
            if steps_without_progress(self._best, snapshot, a, dist) >= self.patience:
                self.handed_over.add(a)

    @property
    def shield_rate(self) -> float:
        """Share of the proposed actions the shield replaced."""
        return self.actions_replaced / self.actions_total if self.actions_total else 0.0

    def stats(self) -> dict[str, float]:
        """The counters as a dict (for reports)."""
        return {
            "steps": self.steps,
            "steps_shielded": self.steps_shielded,
            "actions_total": self.actions_total,
            "actions_replaced": self.actions_replaced,
            "shield_rate": self.shield_rate,
            "beads_handed_over": len(self.handed_over),
        }

    def act(
        self, observations: Mapping[AgentID, Any], infos: Mapping[AgentID, Mapping[str, Any]]
    ) -> dict[AgentID, int]:
        """The wrapped policy's actions, repaired where they break a constraint.

        In order: the beads handed over (stalled, or part of a sealing arrival) take the
        expert's actions; the joint move is repaired (:meth:`_repair`); then the arrivals
        of the *repaired* move are checked (:func:`sealing_arrivals`: a repair can itself
        bring a bead onto its goal), the beads of a sealing arrival are handed over and the
        move is rebuilt, up to :attr:`handover_rounds` times. If the sealing move is the
        expert's own, its arriving beads wait this step, when that is violation-free.
        """
        proposed = {a: int(v) for a, v in self.policy.act(observations, infos).items()}
        if not proposed:
            return proposed
        snapshot: TaskSnapshot = infos[next(iter(proposed))]["snapshot"]
        from oet_agents.mapf import MAPFProblem

        free = _free_by_type(snapshot, MAPFProblem)
        self.steps += 1
        self.actions_total += len(proposed)
        self._watch(snapshot, list(proposed))
        cache: dict[AgentID, int] = {}

        def expert() -> dict[AgentID, int]:
            if not cache:
                cache.update({a: int(v) for a, v in self.expert.act(observations, infos).items()})
            return cache

        def rebuilt() -> dict[AgentID, int]:
            out = dict(proposed)
            if any(a in self.handed_over for a in proposed):
                out = {a: (expert().get(a, 0) if a in self.handed_over else v)
                       for a, v in proposed.items()}  # fmt: skip
            return self._repair(snapshot, out, free, expert, self.margin_um)

        out = rebuilt()
        for _ in range(self.handover_rounds):
            arriving, cut = _sealing(snapshot, out, free)
            if not cut:
                break
            new = (arriving | cut) - self.handed_over
            self.handed_over |= arriving | cut
            if new:
                out = rebuilt()
                continue
            # Already the expert's moves: hold the arrivals back one step if that is safe.
            held = {a: (0 if a in arriving else v) for a, v in out.items()}
            if not _unsafe(snapshot, held, free, self.margin_um):
                out = held
            break
        changed = sum(out[a] != proposed[a] for a in proposed)
        self.actions_replaced += changed
        self.steps_shielded += changed > 0
        return out

    #: How often one step may hand the beads of a sealing arrival over and rebuild.
    handover_rounds = 3

    @staticmethod
    def _repair(
        snapshot: TaskSnapshot,
        actions: dict[AgentID, int],
        free: np.ndarray,
        expert: Any,
        margin_um: float = 0.0,
    ) -> dict[AgentID, int]:
        """The joint move with its violations repaired (module doc: mixed, all-expert, stop).

        The checks use r_s + ``margin_um``; the expert's own joint move is also accepted
        if it keeps the bare r_s (it may follow a plan whose margin exemptions were
        decided at an earlier step).
        """
        bad = _unsafe(snapshot, actions, free, margin_um)
        if not bad:
            return actions
        ex = expert()
        mixed = {a: (ex.get(a, 0) if a in bad else v) for a, v in actions.items()}
        if not _unsafe(snapshot, mixed, free, margin_um):
            return mixed
        everyone = {a: ex.get(a, 0) for a in actions}
        if not _unsafe(snapshot, everyone, free, margin_um):
            return everyone
        if (
            margin_um > 0
            and not violations(snapshot, everyone, free)
            and not band_moves(snapshot, everyone, margin_um)
        ):
            return everyone
        # Stop the offending beads, then any bead whose move a stopped bead now blocks,
        # until the move keeps the constraints (a bead that stands breaks none that the
        # state before the move did not already break).
        stopped = set(bad)
        while True:
            out = {a: (0 if a in stopped else v) for a, v in actions.items()}
            more = _unsafe(snapshot, out, free, margin_um) - stopped
            if not more:
                return out
            stopped |= more


def _unsafe(
    snapshot: TaskSnapshot, actions: Mapping[AgentID, int], free: np.ndarray, margin_um: float
) -> set[AgentID]:
    """The shield's check: :func:`violations` and :func:`band_moves`."""
    return violations(snapshot, actions, free, margin_um) | band_moves(snapshot, actions, margin_um)


register_policy("shielded", ShieldedPolicy)
