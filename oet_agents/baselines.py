"""Simple baseline policies: random (masked) and greedy (distance-descending, conflict-aware)."""

from __future__ import annotations

import numpy as np

from oet_agents.policy import BasePolicy, register_policy
from oet_gym.actions import ACTION_DELTAS
from oet_gym.safe_distance import min_distance_during_moves
from oet_gym.task.snapshot import ACTIVE, ARRIVED, TaskSnapshot
from oet_gym.types import AgentID

__all__ = ["GreedyPolicy", "RandomPolicy"]


class RandomPolicy(BasePolicy):
    """Uniform over the moves the action mask allows."""

    def _act(
        self, snapshot: TaskSnapshot, agents: list[AgentID], masks: dict[AgentID, np.ndarray]
    ) -> dict[AgentID, int]:
        return {a: int(self.rng.choice(np.flatnonzero(masks[a]))) for a in agents}


class GreedyPolicy(BasePolicy):
    """Each bead takes the allowed move that brings its trap closest to its goal.

    Beads decide one after another, closest to its goal first; a move is rejected if the
    trap would come closer than the safe distance to a trap already decided this step or
    to a trap that has not decided yet (at its current cell), at any moment of the moves
    (crossings included). Ties are broken at random from the policy's generator, and a
    bead that is blocked away from its goal takes a random safe move with probability
    ``jitter`` (to break some deadlocks). It is no planner — the baseline the expert issue
    replaces.
    """

    def __init__(self, seed: int | None = None, jitter: float = 0.3) -> None:
        """Create the policy; ``jitter`` is the probability of a random unblocking move."""
        super().__init__(seed)
        if not 0.0 <= jitter <= 1.0:
            raise ValueError(f"jitter={jitter!r} is invalid: allowed a probability in [0, 1]")
        self.jitter = jitter

    def _act(
        self, snapshot: TaskSnapshot, agents: list[AgentID], masks: dict[AgentID, np.ndarray]
    ) -> dict[AgentID, int]:
        cell = snapshot.cell_um
        idx = np.array([snapshot.index(a) for a in agents], dtype=np.int64)
        types = snapshot.agent_types
        present = (snapshot.status == ACTIVE) | (snapshot.status == ARRIVED)
        planned = snapshot.cells.astype(np.float64).copy()
        dist = np.hypot(*(snapshot.cells[idx] - snapshot.goals[idx]).T)
        out: dict[AgentID, int] = {}
        for k in np.argsort(dist, kind="stable"):
            i = int(idx[k])
            agent = agents[k]
            allowed = np.flatnonzero(masks[agent])
            others = np.flatnonzero(present & (np.arange(len(present)) != i))
            limit = snapshot.safe_distances[types[i], types[others]] / cell
            best, best_cost = 0, np.inf
            safe = []
            for a in self.rng.permutation(allowed):
                target = snapshot.cells[i] + ACTION_DELTAS[a]
                if (
                    len(others)
                    and (
                        min_distance_during_moves(
                            snapshot.cells[i], target, snapshot.cells[others], planned[others]
                        )
                        < limit
                    ).any()
                ):
                    continue
                safe.append(int(a))
                cost = float(np.hypot(*(target - snapshot.goals[i])))
                if cost < best_cost - 1e-9:
                    best, best_cost = int(a), cost
            stuck = best == 0 and dist[k] > 0
            if stuck and len(safe) > 1 and self.rng.random() < self.jitter:
                best = int(self.rng.choice([a for a in safe if a != 0]))
            planned[i] = snapshot.cells[i] + ACTION_DELTAS[best]
            out[agent] = best
        return out


register_policy("random", RandomPolicy)
register_policy("greedy", GreedyPolicy)
