"""Plans, solver results and the independent plan validator.

The validator shares no code with the solvers: it re-derives every rule from the problem
and checks conflicts with the env's own predicate,
:func:`oet_gym.safe_distance.min_distance_during_moves`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from oet_agents.mapf.problem import MAPFProblem
from oet_gym.safe_distance import min_distance_during_moves

__all__ = ["Plan", "PlanResult", "PlanValidationError", "path_cost", "validate_plan"]

Status = Literal["solved", "timeout", "node_limit", "unsolvable", "no_solution"]


class PlanValidationError(AssertionError):
    """A plan breaks a rule of its problem (raised by :func:`validate_plan`)."""


def path_cost(path: np.ndarray, goal: np.ndarray, problem: MAPFProblem) -> float:
    """Cost of one path under the problem's cost model.

    Moves cost 1 (side) or ``diagonal_cost``; each wait before the final arrival costs
    ``wait_cost``; the rest at the goal after the final arrival is free.
    """
    path = np.asarray(path)
    at_goal = (path == np.asarray(goal)).all(1)
    # final arrival: first index from which the path stays on the goal
    end = len(path) - 1
    while end > 0 and at_goal[end - 1]:
        end -= 1
    if not at_goal[-1]:
        end = len(path) - 1
    steps = np.abs(np.diff(path[: end + 1], axis=0))
    cost = 0.0
    for dr, dc in steps.tolist():
        if dr and dc:
            cost += problem.diagonal_cost
        elif dr or dc:
            cost += 1.0
        else:
            cost += problem.wait_cost
    return cost


@dataclass(frozen=True)
class Plan:
    """One path per agent.

    Attributes:
        paths: Per agent an ``(L_i, 2)`` int array of cells (row, col) at t = 0 … L_i − 1;
            the agent stays at its last cell afterwards.
        costs: Per agent its cost under the problem's cost model.
    """

    paths: tuple[np.ndarray, ...]
    costs: tuple[float, ...]

    @property
    def sum_of_costs(self) -> float:
        """Sum of the agents' costs."""
        return float(sum(self.costs))

    @property
    def makespan(self) -> int:
        """Time of the last arrival (the longest path, in steps)."""
        return max((len(p) - 1 for p in self.paths), default=0)

    def position(self, agent: int, t: int) -> np.ndarray:
        """Cell of ``agent`` at time ``t`` (its last cell once the path has ended)."""
        p = self.paths[agent]
        return p[min(t, len(p) - 1)]


@dataclass
class PlanResult:
    """What a solver call produced.

    Attributes:
        status: ``"solved"``; ``"timeout"`` or ``"node_limit"`` (a limit was hit);
            ``"unsolvable"`` (shown without search, see ``message``); ``"no_solution"``
            (the search space was exhausted).
        solver: The solver that produced ``plan`` (``"cbs"``, ``"ecbs"``, ``"pa"``).
        plan: The plan when solved, else None.
        runtime_s: Wall time of the whole call (monotonic clock).
        nodes_expanded: High-level nodes expanded (CBS/ECBS) or agents planned (PA).
        nodes_generated: High-level nodes generated.
        low_level_expanded: Low-level nodes expanded in total.
        lower_bound: A lower bound on the optimal sum of costs, when known.
        suboptimality: Proven bound on cost / optimal cost (1 for CBS, w for ECBS, None
            for PA).
        message: Human-readable explanation of the status.
        attempts: For a call with fallbacks, each solver tried with its status and time.
    """

    status: Status
    solver: str
    plan: Plan | None = None
    runtime_s: float = 0.0
    nodes_expanded: int = 0
    nodes_generated: int = 0
    low_level_expanded: int = 0
    lower_bound: float | None = None
    suboptimality: float | None = None
    message: str = ""
    attempts: list[dict[str, Any]] = field(default_factory=list)

    @property
    def solved(self) -> bool:
        """True if the plan is there."""
        return self.status == "solved"

    @property
    def sum_of_costs(self) -> float:
        """The plan's sum of costs (inf when unsolved)."""
        return self.plan.sum_of_costs if self.plan is not None else math.inf

    @property
    def makespan(self) -> int | None:
        """The plan's makespan (None when unsolved)."""
        return self.plan.makespan if self.plan is not None else None

    def summary(self) -> str:
        """One line for logs and tables."""
        if self.plan is None:
            return f"{self.solver}: {self.status} after {self.runtime_s:.3f} s: {self.message}"
        return (
            f"{self.solver}: {self.status} in {self.runtime_s:.3f} s, sum of costs "
            f"{self.sum_of_costs:.3f}, makespan {self.makespan}, "
            f"{self.nodes_expanded} nodes expanded"
        )


def validate_plan(problem: MAPFProblem, plan: Plan, tol: float = 1e-6) -> None:
    """Check every rule of the problem; raise :class:`PlanValidationError` on the first break.

    Rules: one path per agent, starting at its start and ending at its goal; each step a
    wait or a move of the problem's connectivity into a cell the agent may enter; in
    terminal-goal mode no visit of the goal before the end; no pair of agents closer than
    their conflict radius at any moment of any step, with agents resting at their goals
    after their paths end; and the stated costs match the cost model.
    """
    n = problem.n_agents
    if len(plan.paths) != n or len(plan.costs) != n:
        raise PlanValidationError(
            f"the plan has {len(plan.paths)} paths and {len(plan.costs)} costs for {n} agents"
        )
    h, w = problem.grid_shape
    for i, path in enumerate(plan.paths):
        who = f"agent {problem.label(i)}"
        p = np.asarray(path)
        if p.ndim != 2 or p.shape[1] != 2 or len(p) == 0:
            raise PlanValidationError(f"{who}: path must be a non-empty (L, 2) array")
        if tuple(p[0]) != tuple(problem.starts[i]):
            raise PlanValidationError(
                f"{who}: starts at {tuple(p[0])}, not at its start {tuple(problem.starts[i])}"
            )
        if tuple(p[-1]) != tuple(problem.goals[i]):
            raise PlanValidationError(
                f"{who}: ends at {tuple(p[-1])}, not at its goal {tuple(problem.goals[i])}"
            )
        free = problem.free[problem.kinds[i]]
        for t in range(1, len(p)):
            dr, dc = int(p[t][0] - p[t - 1][0]), int(p[t][1] - p[t - 1][1])
            if max(abs(dr), abs(dc)) > 1 or (problem.connectivity == 4 and dr and dc):
                raise PlanValidationError(
                    f"{who}: step {t - 1}→{t} from {tuple(p[t - 1])} to {tuple(p[t])} is not a "
                    f"{problem.connectivity}-connected move"
                )
            r, c = int(p[t][0]), int(p[t][1])
            if not (0 <= r < h and 0 <= c < w):
                raise PlanValidationError(f"{who}: at t={t} leaves the grid at {(r, c)}")
            if (dr or dc) and not free[r, c]:
                raise PlanValidationError(f"{who}: at t={t} enters the blocked cell {(r, c)}")
            if problem.terminal_goals and t < len(p) - 1 and (r, c) == tuple(problem.goals[i]):
                raise PlanValidationError(
                    f"{who}: reaches its goal at t={t} but the path goes on (goals are terminal)"
                )
        expected = path_cost(p, problem.goals[i], problem)
        if abs(expected - plan.costs[i]) > tol:
            raise PlanValidationError(
                f"{who}: stated cost {plan.costs[i]:.6f} but the path costs {expected:.6f}"
            )
    length = plan.makespan + 1
    upper = np.triu(np.ones((n, n), dtype=bool), k=1)
    for t in range(length):
        here = np.array([plan.position(i, t) for i in range(n)], dtype=np.float64)
        nxt = np.array([plan.position(i, t + 1) for i in range(n)], dtype=np.float64)
        d = min_distance_during_moves(here[:, None], nxt[:, None], here[None], nxt[None])
        bad = (d < problem.radius - 1e-12) & upper
        if bad.any():
            i, j = (int(v) for v in np.argwhere(bad)[0])
            raise PlanValidationError(
                f"agents {problem.label(i)} and {problem.label(j)} come {d[i, j]:.3f} cells "
                f"apart during step {t}→{t + 1} ({tuple(here[i].astype(int))}→"
                f"{tuple(nxt[i].astype(int))} and {tuple(here[j].astype(int))}→"
                f"{tuple(nxt[j].astype(int))}), closer than {problem.radius[i, j]:.3f}"
            )
