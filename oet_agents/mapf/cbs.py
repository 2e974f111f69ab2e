"""Conflict-based search: CBS (optimal) and ECBS (bounded-suboptimal, focal search).

CBS (Sharon et al. 2015) with the improvements of ICBS (Boyarski et al. 2015): conflicts
are classified *cardinal* (both children cost more), *semi-cardinal* or *non-cardinal* by
planning the children ahead, and the most constraining is split first; a child path that
costs no more and removes conflicts is taken over by the parent (bypass) instead of
branching. The low level breaks ties with a conflict-avoidance table.

Agents with footprints (the OET task): for a conflict at the end of a step the children
forbid agent i its cell ``a`` and agent j the whole region within r_s[i][j] of ``a``; for a
conflict during a step, agent i its move and agent j every move that conflicts with it.
Every pair of positions (moves) across the two constraints conflicts, so any valid plan
obeys at least one child: the split is sound and CBS stays optimal (the argument of
Li et al., "Multi-agent path finding for large agents", AAAI 2019). For point agents this
is the usual vertex / edge split.

ECBS (Barer et al. 2014): the low level is a focal search with weight w, the high level
expands, among the nodes whose cost is within w of the lowest lower bound, the one with the
fewest conflicts. The cost of its plan is at most w times the optimum.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from dataclasses import dataclass

import numpy as np

from oet_agents.mapf._kernel import cat_kernel, warm_up
from oet_agents.mapf.geometry import (
    VERTEX,
    conflicting_moves,
    find_conflicts,
    mid_step_moves,
    pad_positions,
    region,
)
from oet_agents.mapf.lowlevel import (
    GridGraph,
    Layers,
    SearchTimeout,
    SingleResult,
    move_key,
    search,
)
from oet_agents.mapf.plan import Plan, PlanResult
from oet_agents.mapf.problem import MAPFProblem
from oet_gym.actions import delta_to_action

__all__ = ["SolverContext", "solve_cbs", "solve_ecbs"]

# A constraint: (time, is_edge, frozenset of cells or encoded moves, from time on for good).
Constraint = tuple[int, bool, frozenset[int], bool]
# A child of a split: (agent, its constraints, its new path or None).
_Child = tuple[int, tuple[Constraint, ...], "SingleResult | None"]


class SolverContext:
    """Per-problem data the solvers share: graphs per agent kind, start and goal indices."""

    def __init__(self, problem: MAPFProblem) -> None:
        """Precompute the graphs and the goal distance maps (and compile the kernel)."""
        warm_up()
        self.problem = problem
        h, w = problem.grid_shape
        self.shape = (h, w)
        self.n_cells = h * w
        self.graphs = [
            GridGraph(problem.free[k], problem.connectivity, problem.diagonal_cost)
            for k in range(len(problem.free))
        ]
        self.starts = [int(r * w + c) for r, c in problem.starts]
        self.goals = [int(r * w + c) for r, c in problem.goals]
        for k, graph in enumerate(self.graphs):
            graph.prefetch([g for g, kk in zip(self.goals, problem.kinds, strict=True) if kk == k])
        self.low_level_expanded = 0

    def graph(self, i: int) -> GridGraph:
        """The graph of agent ``i``'s kind."""
        return self.graphs[int(self.problem.kinds[i])]

    def positions(self, cells: list[int]) -> np.ndarray:
        """``(L, 2)`` float (row, col) of a list of cell indices."""
        arr = np.asarray(cells, dtype=np.int64)
        w = self.shape[1]
        return np.stack([arr // w, arr % w], axis=1).astype(np.float64)

    def plan_agent(
        self,
        i: int,
        constraints: tuple[Constraint, ...],
        others: list[int],
        pos: list[np.ndarray | None],
        w: float,
        deadline: float,
        reservations: Layers | None = None,
    ) -> SingleResult | None:
        """Low-level search for agent ``i`` under its constraints, avoiding ``others``' paths.

        ``reservations`` (prioritized planning) are hard; the CAT from ``others`` is soft.
        """
        problem = self.problem
        graph = self.graph(i)
        layers = (
            reservations
            if reservations is not None
            else layers_of(constraints, self.n_cells, graph.n_actions)
        )
        cat = None
        known = [j for j in others if pos[j] is not None]
        if known:
            length = max(len(pos[j]) for j in known)  # type: ignore[arg-type]
            cat = cat_kernel(
                pad_positions([pos[j] for j in known], length).astype(np.int64),  # type: ignore[misc]
                np.ascontiguousarray(problem.radius[i, known]),
                self.shape[0],
                self.shape[1],
            )
        res = search(
            graph,
            self.starts[i],
            self.goals[i],
            layers,
            wait_cost=problem.wait_cost,
            terminal_goal=problem.terminal_goals,
            cat=cat,
            w=w,
            deadline=deadline,
        )
        if res is not None:
            self.low_level_expanded += res.expanded
        return res


def layers_of(constraints: tuple[Constraint, ...], n_cells: int, n_actions: int) -> Layers:
    """The layers of a tuple of CBS constraints (plus an empty permanent layer)."""
    if not constraints:
        return Layers.empty(n_cells)
    vertex: dict[int, set[int]] = {}
    edge: dict[int, set[int]] = {}
    vertex_on: dict[int, set[int]] = {}
    edge_on: dict[int, set[int]] = {}
    for t, is_edge, items, forever in constraints:
        if forever:
            (edge_on if is_edge else vertex_on).setdefault(t, set()).update(items)
        else:
            (edge if is_edge else vertex).setdefault(t, set()).update(items)
    return Layers.from_sets(vertex, edge, n_cells, n_actions, vertex_on, edge_on)  # type: ignore[arg-type]


@dataclass
class _Node:
    paths: list[list[int]]
    pos: list[np.ndarray]
    costs: list[float]
    lbs: list[float]
    cons: list[tuple[Constraint, ...]]
    conflicts: dict[tuple[int, int], tuple[int, int, int]]
    depth: int = 0

    @property
    def cost(self) -> float:
        return round(sum(self.costs), 9)

    @property
    def lb(self) -> float:
        return round(sum(self.lbs), 9)

    @property
    def n_conflicts(self) -> int:
        return sum(c[2] for c in self.conflicts.values())

    def child(self) -> _Node:
        return _Node(
            list(self.paths),
            list(self.pos),
            list(self.costs),
            list(self.lbs),
            list(self.cons),
            dict(self.conflicts),
            self.depth + 1,
        )


class _ConflictSearch:
    """The high-level search shared by CBS and ECBS."""

    def __init__(
        self,
        problem: MAPFProblem,
        w: float,
        time_limit_s: float,
        node_limit: int,
        classify_limit: int,
        bypass: bool,
        context: SolverContext | None = None,
    ) -> None:
        self.problem = problem
        self.w = w
        self.t0 = time.monotonic()
        self.deadline = self.t0 + time_limit_s
        self.node_limit = node_limit
        self.classify_limit = classify_limit
        self.bypass = bypass
        self.ctx = context or SolverContext(problem)
        self.expanded = 0
        self.generated = 0
        self.name = "cbs" if w == 1.0 else "ecbs"

    # ------------------------------------------------------------------ helpers
    def _update_conflicts(self, node: _Node, i: int) -> None:
        """Recompute every conflict that involves agent ``i``."""
        for key in [k for k in node.conflicts if i in k]:
            del node.conflicts[key]
        n = self.problem.n_agents
        others = [j for j in range(n) if j != i]
        if not others:
            return
        length = max(len(p) for p in node.pos)
        padded = pad_positions(node.pos, length)
        found = find_conflicts(padded[i], padded[others], self.problem.radius[i, others])
        for k, t, kind, count in found:
            j = others[k]
            node.conflicts[(min(i, j), max(i, j))] = (t, kind, count)

    def _agent_conflicts(self, node: _Node, i: int, pos: np.ndarray) -> int:
        """Number of conflicting steps agent ``i`` would have with path ``pos``."""
        n = self.problem.n_agents
        others = [j for j in range(n) if j != i]
        if not others:
            return 0
        saved = node.pos[i]
        node.pos[i] = pos
        length = max(len(p) for p in node.pos)
        padded = pad_positions(node.pos, length)
        node.pos[i] = saved
        found = find_conflicts(padded[i], padded[others], self.problem.radius[i, others])
        return sum(f[3] for f in found)

    def _constraints(
        self, node: _Node, i: int, j: int, t: int, kind: int
    ) -> tuple[tuple[int, tuple[Constraint, ...]], tuple[int, tuple[Constraint, ...]]]:
        """The two children's constraints for a conflict of ``i`` and ``j``.

        Target reasoning (terminal goals): when one of the two already rests at its goal,
        one child makes it arrive later and the other keeps the moving agent away from
        that goal from then on, for good (Li et al., "New techniques for pairwise
        symmetry breaking in multi-agent path finding", ICAPS 2020, for point agents).
        """
        ctx = self.ctx
        problem = self.problem
        radius = float(problem.radius[i, j])
        pi, pj = node.paths[i], node.paths[j]
        if problem.terminal_goals:
            for mover, target in ((i, j), (j, i)):
                path = node.paths[target]
                if t >= len(path) - 1 and len(node.paths[mover]) - 1 > 0:
                    goal = path[-1]
                    away = (t, False, frozenset(region(goal, radius, ctx.shape)), True)
                    late = (t, False, frozenset((goal,)), False)
                    passing = frozenset(
                        mid_step_moves(goal, goal, radius, ctx.shape, problem.connectivity)
                    )
                    if passing:
                        return (mover, (away, (t, True, passing, True))), (target, (late,))
                    return (mover, (away,)), (target, (late,))
        if kind == VERTEX:
            a = pi[min(t, len(pi) - 1)]
            return (i, ((t, False, frozenset((a,)), False),)), (
                j,
                ((t, False, frozenset(region(a, radius, ctx.shape)), False),),
            )
        ui, vi = pi[min(t, len(pi) - 1)], pi[min(t + 1, len(pi) - 1)]
        uj, vj = pj[min(t, len(pj) - 1)], pj[min(t + 1, len(pj) - 1)]
        w = ctx.shape[1]
        ai = delta_to_action(vi // w - ui // w, vi % w - ui % w)
        aj = delta_to_action(vj // w - uj // w, vj % w - uj % w)
        moves_j = conflicting_moves(ui, vi, radius, ctx.shape, problem.connectivity)
        moves_j.add(move_key(uj, aj))
        return (i, ((t, True, frozenset((move_key(ui, ai),)), False),)), (
            j,
            ((t, True, frozenset(moves_j), False),),
        )

    def _replan(
        self, node: _Node, agent: int, added: tuple[Constraint, ...]
    ) -> tuple[tuple[Constraint, ...], SingleResult | None]:
        cons = (*node.cons[agent], *added)
        others = [k for k in range(self.problem.n_agents) if k != agent]
        res = self.ctx.plan_agent(agent, cons, others, node.pos, self.w, self.deadline)  # type: ignore[arg-type]
        return cons, res

    def _apply(
        self,
        node: _Node,
        agent: int,
        cons: tuple[Constraint, ...],
        res: SingleResult,
    ) -> None:
        node.cons[agent] = cons
        node.paths[agent] = res.cells
        node.pos[agent] = self.ctx.positions(res.cells)
        node.costs[agent] = res.cost
        node.lbs[agent] = res.lower_bound
        self._update_conflicts(node, agent)

    def _check_limits(self) -> str | None:
        if time.monotonic() > self.deadline:
            return "timeout"
        if self.generated >= self.node_limit:
            return "node_limit"
        return None

    # ------------------------------------------------------------------ search
    def root(self) -> _Node | None:
        n = self.problem.n_agents
        node = _Node([[] for _ in range(n)], [None] * n, [0.0] * n, [0.0] * n, [()] * n, {})  # type: ignore[list-item]
        order = sorted(
            range(n),
            key=lambda k: -self.ctx.graph(k).distances_to(self.ctx.goals[k])[self.ctx.starts[k]],
        )
        for i in order:
            others = [k for k in range(n) if k != i]
            res = self.ctx.plan_agent(i, (), others, node.pos, self.w, self.deadline)  # type: ignore[arg-type]
            if res is None:
                return None
            node.paths[i] = res.cells
            node.pos[i] = self.ctx.positions(res.cells)
            node.costs[i] = res.cost
            node.lbs[i] = res.lower_bound
        for i in range(n):
            length = max(len(p) for p in node.pos)
            padded = pad_positions(node.pos, length)
            others = list(range(i + 1, n))
            for k, t, kind, count in find_conflicts(
                padded[i], padded[others], self.problem.radius[i, others]
            ):
                node.conflicts[(i, others[k])] = (t, kind, count)
        return node

    def _choose(self, node: _Node) -> tuple[list[_Child], bool]:
        """Pick the conflict to split and return its children ``(agent, constraints, path)``.

        CBS: cardinal first among the earliest ``classify_limit`` conflicts, with bypass.
        ECBS: the earliest conflict. The bool is True if a bypass changed ``node``.
        """
        ranked = sorted(node.conflicts.items(), key=lambda kv: (kv[1][0], kv[0]))
        best: list[tuple[int, Constraint, SingleResult | None]] | None = None
        best_rank = -1
        limit = self.classify_limit if self.w == 1.0 else 1
        for (i, j), (t, kind, _) in ranked[: max(1, limit)]:
            children = []
            increases = 0
            for agent, con in self._constraints(node, i, j, t, kind):
                cons, res = self._replan(node, agent, con)
                children.append((agent, cons, res))
                if res is None or res.cost > node.costs[agent] + 1e-9:
                    increases += 1
                elif self.bypass and self.w == 1.0:
                    before = sum(v[2] for k, v in node.conflicts.items() if agent in k)
                    after = self._agent_conflicts(node, agent, self.ctx.positions(res.cells))
                    if after < before:
                        self._apply(node, agent, node.cons[agent], res)
                        return [], True
            if increases > best_rank:
                best, best_rank = children, increases  # type: ignore[assignment]
            if increases == 2:
                break
        assert best is not None
        return best, False  # type: ignore[return-value]

    def run(self) -> PlanResult:  # noqa: C901 - the high-level loop, kept in one piece
        problem = self.problem
        try:
            root = self.root()
        except SearchTimeout:
            return self._result("timeout", None, "timed out planning the root")
        if root is None:
            return self._result(
                "no_solution", None, "an agent has no path to its goal on the static grid"
            )
        tie = itertools.count()
        self.generated = 1
        open_heap: list[tuple[float, int, int]] = []  # (lb, tie, id) for ECBS; (cost, conf, id)
        nodes: dict[int, _Node] = {}
        focal_heap: list[tuple[int, float, int]] = []
        pending: list[tuple[float, int]] = []
        done: set[int] = set()

        def push(node: _Node) -> None:
            k = next(tie)
            nodes[k] = node
            if self.w == 1.0:
                heapq.heappush(open_heap, (node.cost, node.n_conflicts, k))
            else:
                heapq.heappush(open_heap, (node.lb, k, k))
                lb_min = open_heap[0][0]
                if node.cost <= self.w * lb_min + 1e-9:
                    heapq.heappush(focal_heap, (node.n_conflicts, node.cost, k))
                else:
                    heapq.heappush(pending, (node.cost, k))

        push(root)
        lb_min = root.lb
        while open_heap:
            stop = self._check_limits()
            if stop:
                return self._result(stop, None, f"{stop} after {self.expanded} expansions")
            if self.w == 1.0:
                _, _, k = heapq.heappop(open_heap)
            else:
                while open_heap and open_heap[0][2] in done:
                    heapq.heappop(open_heap)
                if not open_heap:
                    break
                new_lb = open_heap[0][0]
                if new_lb > lb_min:
                    lb_min = new_lb
                    while pending and pending[0][0] <= self.w * lb_min + 1e-9:
                        _, kk = heapq.heappop(pending)
                        if kk not in done:
                            nd = nodes[kk]
                            heapq.heappush(focal_heap, (nd.n_conflicts, nd.cost, kk))
                while focal_heap and focal_heap[0][2] in done:
                    heapq.heappop(focal_heap)
                if not focal_heap:
                    # every open node is above the bound: take the lowest lower bound
                    k = open_heap[0][2]
                else:
                    k = heapq.heappop(focal_heap)[2]
                done.add(k)
            node = nodes.pop(k)
            if not node.conflicts:
                return self._result("solved", node, "", lb_min if self.w != 1.0 else None)
            self.expanded += 1
            try:
                for _ in range(64):  # bypasses change the node; then choose again
                    children, bypassed = self._choose(node)
                    if not bypassed:
                        break
                    if not node.conflicts:
                        return self._result("solved", node, "", None)
                else:
                    children, _ = self._choose(node)
            except SearchTimeout:
                return self._result("timeout", None, f"timeout after {self.expanded} expansions")
            if bypassed:
                push(node)
                continue
            for agent, cons, res in children:
                if res is None:
                    continue
                child = node.child()
                self._apply(child, agent, cons, res)  # type: ignore[arg-type]
                self.generated += 1
                push(child)
        return self._result("no_solution", None, f"the search space was exhausted ({problem.name})")

    def _result(
        self, status: str, node: _Node | None, message: str, lb: float | None = None
    ) -> PlanResult:
        plan = None
        if node is not None:
            plan = Plan(
                paths=tuple(p.astype(np.int64) for p in node.pos),
                costs=tuple(float(c) for c in node.costs),
            )
        return PlanResult(
            status=status,  # type: ignore[arg-type]
            solver=self.name,
            plan=plan,
            runtime_s=time.monotonic() - self.t0,
            nodes_expanded=self.expanded,
            nodes_generated=self.generated,
            low_level_expanded=self.ctx.low_level_expanded,
            lower_bound=(node.cost if self.w == 1.0 else lb) if node is not None else None,
            suboptimality=self.w,
            message=message,
        )


def solve_cbs(
    problem: MAPFProblem,
    time_limit_s: float = 30.0,
    node_limit: int = 1_000_000,
    classify_limit: int = 8,
    bypass: bool = True,
    context: SolverContext | None = None,
) -> PlanResult:
    """Optimal CBS (see the module docstring); the result says if a limit was hit."""
    if (why := problem.infeasibility()) is not None:
        return PlanResult(status="unsolvable", solver="cbs", message=why)
    warm_up()
    return _ConflictSearch(
        problem, 1.0, time_limit_s, node_limit, classify_limit, bypass, context
    ).run()


def solve_ecbs(
    problem: MAPFProblem,
    w: float = 1.2,
    time_limit_s: float = 30.0,
    node_limit: int = 1_000_000,
    context: SolverContext | None = None,
) -> PlanResult:
    """ECBS with suboptimality weight ``w`` > 1 (cost ≤ w × optimal)."""
    if not (w > 1.0 and math.isfinite(w)):
        raise ValueError(f"w={w!r} is invalid: ECBS needs a finite weight > 1 (use CBS for 1)")
    if (why := problem.infeasibility()) is not None:
        return PlanResult(status="unsolvable", solver="ecbs", message=why)
    warm_up()
    return _ConflictSearch(problem, w, time_limit_s, node_limit, 1, False, context).run()
