"""Prioritized planning (PA; Silver 2005, the paper's other comparison method).

Agents are planned one after another, each by space-time A* around the reservations of
those planned before it (their footprints at every step, the moves that would cross them
during a step, and their rest at the goal for good). The order: agents farther from their
goal first; on failure the failed agent moves to the front and planning restarts, up to
``restarts`` times (a common remedy, e.g. Bennewitz et al. 2002). PA is fast and
incomplete, with no bound on suboptimality.
"""

from __future__ import annotations

import time

import numpy as np

from oet_agents.mapf._kernel import warm_up
from oet_agents.mapf.cbs import SolverContext
from oet_agents.mapf.geometry import footprint, mid_step_moves
from oet_agents.mapf.lowlevel import N_MOVES, Layers, SearchTimeout
from oet_agents.mapf.plan import Plan, PlanResult
from oet_agents.mapf.problem import MAPFProblem

__all__ = ["solve_pa"]


class _Reservations:
    """Reservation layers of the committed agents as seen by one group of agents.

    Agents with the same row of conflict radii share one set of layers; each committed
    agent is stamped with its radius to that group.
    """

    def __init__(self, radii: np.ndarray, ctx: SolverContext, n_actions: int) -> None:
        self.radii = radii
        self.ctx = ctx
        self.layers = Layers(
            np.zeros((1, ctx.n_cells), dtype=bool),
            np.zeros((1, ctx.n_cells, n_actions), dtype=bool),
        )

    def _extend(self, length: int) -> None:
        v, e = self.layers.vertex, self.layers.edge
        assert e is not None
        if len(v) < length:
            extra = length - len(v)
            v = np.concatenate([v, np.repeat(v[-1:], extra, axis=0)])
            e = np.concatenate([e, np.repeat(e[-1:], extra, axis=0)])
            self.layers = Layers(v, e)

    def add(self, j: int, cells: list[int]) -> None:
        """Reserve agent ``j``'s path (and its rest at the last cell for good)."""
        ctx = self.ctx
        h, w = ctx.shape
        radius = float(self.radii[j])
        off = footprint(radius)
        self._extend(len(cells))
        v, e = self.layers.vertex, self.layers.edge
        assert e is not None
        n_actions = e.shape[2]
        arr = np.asarray(cells, dtype=np.int64)
        rr = (arr // w)[:, None] + off[None, :, 0]
        cc = (arr % w)[:, None] + off[None, :, 1]
        ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        flat = rr * w + cc
        last = len(cells) - 1
        tt = np.broadcast_to(np.arange(len(cells))[:, None], flat.shape)
        v[tt[:last][ok[:last]], flat[:last][ok[:last]]] = True
        v[last:, flat[last][ok[last]]] = True  # the rest, in every later layer
        conn = ctx.problem.connectivity
        for t in range(len(cells)):
            u = cells[t]
            keys = mid_step_moves(u, cells[t + 1] if t < last else u, radius, ctx.shape, conn)
            if not keys:
                continue
            k = np.asarray(keys, dtype=np.int64)
            x, b = k // N_MOVES, k % N_MOVES
            keep = b < n_actions
            if t < last:
                e[t, x[keep], b[keep]] = True
            else:
                e[t:, x[keep], b[keep]] = True


def solve_pa(
    problem: MAPFProblem,
    time_limit_s: float = 10.0,
    restarts: int = 10,
    order: list[int] | None = None,
    context: SolverContext | None = None,
) -> PlanResult:
    """Prioritized planning; see the module docstring."""
    warm_up()
    t0 = time.monotonic()
    if (why := problem.infeasibility()) is not None:
        return PlanResult(status="unsolvable", solver="pa", message=why)
    deadline = t0 + time_limit_s
    ctx = context or SolverContext(problem)
    n = problem.n_agents
    if order is None:
        order = sorted(
            range(n), key=lambda k: -ctx.graph(k).distances_to(ctx.goals[k])[ctx.starts[k]]
        )
    order = list(order)
    # agents with equal rows of radii see the same reservations
    group_of: dict[bytes, int] = {}
    groups = [group_of.setdefault(problem.radius[i].tobytes(), len(group_of)) for i in range(n)]
    rows = {g: problem.radius[i] for i, g in enumerate(groups)}
    planned = 0
    message = ""
    for attempt in range(restarts + 1):
        reservations = {g: _Reservations(rows[g], ctx, ctx.graphs[0].n_actions) for g in rows}
        paths: list[list[int] | None] = [None] * n
        costs = [0.0] * n
        failed = None
        try:
            for i in order:
                layers = reservations[groups[i]].layers
                res = ctx.plan_agent(i, (), [], [None] * n, 1.0, deadline, reservations=layers)
                planned += 1
                if res is None:
                    failed = i
                    break
                paths[i] = res.cells
                costs[i] = res.cost
                for r in reservations.values():
                    r.add(i, res.cells)
        except SearchTimeout:
            return _result("timeout", None, t0, planned, ctx, "timeout", attempt)
        if failed is None:
            plan = Plan(
                paths=tuple(ctx.positions(p).astype(np.int64) for p in paths),  # type: ignore[arg-type]
                costs=tuple(costs),
            )
            return _result("solved", plan, t0, planned, ctx, "", attempt)
        message = f"agent {problem.label(failed)} found no path around the agents before it"
        order.remove(failed)
        order.insert(0, failed)
    return _result("no_solution", None, t0, planned, ctx, message, restarts)


def _result(
    status: str,
    plan: Plan | None,
    t0: float,
    planned: int,
    ctx: SolverContext,
    message: str,
    restarts: int,
) -> PlanResult:
    return PlanResult(
        status=status,  # type: ignore[arg-type]
        solver="pa",
        plan=plan,
        runtime_s=time.monotonic() - t0,
        nodes_expanded=planned,
        nodes_generated=planned,
        low_level_expanded=ctx.low_level_expanded,
        suboptimality=None,
        message=message + (f" (after {restarts} restarts)" if restarts else ""),
    )
