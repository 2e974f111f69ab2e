"""The low level: space-time A* (and its focal variant) for one agent.

The search runs over states (cell, t). What is forbidden comes as *layers*: ``vertex[t]``
the cells the agent may not occupy at time ``t``, ``edge[t]`` the moves ``u → v`` (encoded
``u * n_cells + v``) it may not make from ``t`` to ``t + 1``; the last layer holds for every
later time too. CBS gives layers built from its constraints (with an empty last layer);
prioritized planning gives reservations of the agents planned before (whose last layer is
where they rest for good). A conflict-avoidance table (CAT, same layering, counts per cell)
breaks ties towards paths with fewer conflicts with the other agents' current paths; the
focal variant (``w > 1``, ECBS) expands, among the nodes with ``f ≤ w · f_min``, the one
with the fewest such conflicts.

Beyond the last layer nothing depends on time, so states later than that collapse onto
it: the search space is finite and an unreachable goal ends the search.

:func:`search` runs the compiled kernel (:mod:`oet_agents.mapf._kernel`);
:func:`search_reference` is the same algorithm in plain Python, kept as the readable
definition the tests compare the kernel with.

Moves are indices into the action table (:mod:`oet_gym.actions`; 0 is the wait, 1–4 the
side moves, 5–8 the diagonals); a move ``u → v`` by action ``a`` is encoded ``u * 9 + a``.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from oet_agents.mapf._kernel import search_kernel
from oet_gym.actions import ACTION_DELTAS

__all__ = [
    "GridGraph",
    "Layers",
    "SearchTimeout",
    "SingleResult",
    "move_key",
    "search",
    "search_reference",
]

N_MOVES = 9
_LENGTHS = np.array([0.0, 1.0, 1.0, 1.0, 1.0] + [math.sqrt(2.0)] * 4)


def move_key(cell: int, action: int) -> int:
    """Encoding of the move ``action`` out of ``cell``."""
    return cell * N_MOVES + action


_CHECK_EVERY = 512


class SearchTimeout(Exception):
    """The solver's monotonic-clock deadline passed during a search."""


class GridGraph:
    """The moves of one agent kind on a static grid, and distances to goals.

    A move ``u → v`` exists when ``v`` is inside the grid and free (the env's rule: a trap
    may not be put on a blocked cell); moves out of a blocked cell are allowed (a start
    that debris drifted onto). Waits are added by the search.
    """

    def __init__(self, free: np.ndarray, connectivity: int, diagonal_cost: float) -> None:
        """Build the move lists of a ``(H, W)`` free mask."""
        self.shape = (int(free.shape[0]), int(free.shape[1]))
        h, w = self.shape
        self.n_cells = h * w
        self.free_flat = free.reshape(-1).copy()
        self.n_actions = 5 if connectivity == 4 else 9
        self.diagonal_cost = diagonal_cost
        #: nbr[u, a]: the cell action a leads to from u, or -1 (a = 0: the wait).
        self.nbr = np.full((self.n_cells, self.n_actions), -1, dtype=np.int64)
        self.nbr[:, 0] = np.arange(self.n_cells)
        rr, cc = np.divmod(np.arange(self.n_cells), w)
        free_flat = free.reshape(-1)
        for a in range(1, self.n_actions):
            dr, dc = (int(v) for v in ACTION_DELTAS[a])
            rn, cn = rr + dr, cc + dc
            ok = (rn >= 0) & (rn < h) & (cn >= 0) & (cn < w)
            v = np.where(ok, rn * w + cn, 0)
            ok &= free_flat[v]
            self.nbr[ok, a] = v[ok]
        src, a0 = np.nonzero(self.nbr[:, 1:] >= 0)
        act = a0 + 1
        costs = self.move_costs(0.0)[act]
        # reversed graph: distances *to* a goal are distances *from* it on the transpose
        self._reverse = csr_matrix(
            (costs, (self.nbr[src, act], src)), shape=(self.n_cells, self.n_cells)
        )
        self._dist: dict[int, np.ndarray] = {}
        self._octile: dict[int, np.ndarray] = {}
        self._rows, self._cols = rr.astype(np.float64), cc.astype(np.float64)

    @property
    def succ(self) -> list[tuple[tuple[int, float, int], ...]]:
        """Per cell its moves ``(next cell, cost, action)`` (for the readable reference)."""
        costs = self.move_costs(0.0)
        return [
            tuple(
                (int(self.nbr[u, a]), float(costs[a]), a)
                for a in range(1, self.n_actions)
                if self.nbr[u, a] >= 0
            )
            for u in range(self.n_cells)
        ]

    def move_costs(self, wait_cost: float) -> np.ndarray:
        """Cost of each action index (0 = the wait)."""
        out = np.array([wait_cost, 1.0, 1.0, 1.0, 1.0] + [self.diagonal_cost] * 4)
        return out[: self.n_actions]

    def move_lengths(self) -> np.ndarray:
        """Euclidean length of each action index, in cells (the last tie-break)."""
        return _LENGTHS[: self.n_actions]

    def octile_to(self, goal: int) -> np.ndarray:
        """Octile distance (√2 per diagonal) from every cell to ``goal``, obstacles ignored."""
        d = self._octile.get(goal)
        if d is None:
            gr, gc = divmod(goal, self.shape[1])
            dr = np.abs(self._rows - gr)
            dc = np.abs(self._cols - gc)
            d = np.maximum(dr, dc) + (math.sqrt(2.0) - 1.0) * np.minimum(dr, dc)
            self._octile[goal] = d
        return d

    def distances_to(self, goal: int) -> np.ndarray:
        """Cost of the cheapest static path from every cell to ``goal`` (inf if none)."""
        d = self._dist.get(goal)
        if d is None:
            d = dijkstra(self._reverse, directed=True, indices=goal)
            self._dist[goal] = d
        return d

    def prefetch(self, goals: list[int]) -> None:
        """Compute the distance maps of several goals in one call."""
        todo = sorted({g for g in goals if g not in self._dist})
        if todo:
            table = dijkstra(self._reverse, directed=True, indices=todo)
            for g, row in zip(todo, table, strict=True):
                self._dist[g] = row


@dataclass
class Layers:
    """Time-layered forbidden cells and moves (see the module docstring).

    Attributes:
        vertex: ``(T_v + 1, n_cells)`` bool, ``vertex[t, v]``: ``v`` forbidden at ``t``; the
            last layer holds for ever after.
        edge: ``(T_e + 1, n_cells, n_actions)`` bool, ``edge[t, u, a]``: action ``a`` out of
            ``u`` forbidden from ``t`` to ``t + 1``; the last layer holds for ever after.
            None when no move is forbidden.
    """

    vertex: np.ndarray
    edge: np.ndarray | None = None

    @staticmethod
    def empty(n_cells: int) -> Layers:
        """No constraint at all."""
        return Layers(np.zeros((1, n_cells), dtype=bool))

    @staticmethod
    def from_sets(
        vertex: dict[int, set[int]],
        edge: dict[int, set[int]],
        n_cells: int,
        n_actions: int,
        vertex_on: dict[int, set[int]] | None = None,
        edge_on: dict[int, set[int]] | None = None,
    ) -> Layers:
        """Layers from ``{t: cells}`` and ``{t: move keys}``.

        ``vertex_on`` / ``edge_on`` forbid from ``t`` on, for good; without them the
        permanent layer is empty.
        """
        vertex_on = vertex_on or {}
        edge_on = edge_on or {}
        horizon = max([*vertex, *edge, *vertex_on, *edge_on, -1]) + 1
        v = np.zeros((horizon + 1, n_cells), dtype=bool)
        for t, cells in vertex.items():
            v[t, list(cells)] = True
        for t, cells in vertex_on.items():
            v[t:, list(cells)] = True
        e = None
        if any(edge.values()) or any(edge_on.values()):
            e = np.zeros((horizon + 1, n_cells, n_actions), dtype=bool)
            for on, table in ((False, edge), (True, edge_on)):
                for t, keys in table.items():
                    if keys:
                        k = np.fromiter(keys, dtype=np.int64)
                        x, b = k // N_MOVES, k % N_MOVES
                        keep = b < n_actions
                        if on:
                            e[t:, x[keep], b[keep]] = True
                        else:
                            e[t, x[keep], b[keep]] = True
        return Layers(v, e)

    def goal_last(self, goal: int) -> int:
        """Latest time before the permanent layer at which resting on ``goal`` is forbidden.

        Returns -1 if never; a huge number if the permanent layer forbids it.
        """
        if self.vertex[-1, goal] or (self.edge is not None and self.edge[-1, goal, 0]):
            return 1 << 60
        last = -1
        hits = np.flatnonzero(self.vertex[:-1, goal])
        if len(hits):
            last = int(hits[-1])
        if self.edge is not None:
            hits = np.flatnonzero(self.edge[:-1, goal, 0])
            if len(hits):
                last = max(last, int(hits[-1]))
        return last


@dataclass
class SingleResult:
    """A path found by :func:`search`.

    Attributes:
        cells: Cell index per time step, from the start to the arrival.
        cost: Cost of the path (moves plus waits before the arrival).
        lower_bound: f_min when the search stopped (≤ the optimal cost).
        conflicts: CAT conflicts along the path.
        expanded: Nodes expanded.
    """

    cells: list[int]
    cost: float
    lower_bound: float
    conflicts: int
    expanded: int


def search(
    graph: GridGraph,
    start: int,
    goal: int,
    layers: Layers,
    *,
    wait_cost: float,
    terminal_goal: bool,
    cat: np.ndarray | None = None,
    w: float = 1.0,
    deadline: float = math.inf,
    node_limit: int = 2_000_000,
) -> SingleResult | None:
    """Space-time A* (``w == 1``) or focal search (``w > 1``) from ``start`` to ``goal``.

    Optimal for the cost model when ``w == 1`` (ties broken by fewer CAT conflicts, then
    by the shorter Euclidean estimate — length so far plus octile distance to the goal —
    then deeper nodes); cost within ``w`` of optimal otherwise. The compiled search checks no
    clock: the deadline is checked before it starts, and ``node_limit`` bounds one call.

    Args:
        graph: The agent kind's moves.
        start: Start cell index.
        goal: Goal cell index.
        layers: What is forbidden when.
        wait_cost: Cost of one wait.
        terminal_goal: The agent may not touch its goal before its final arrival.
        cat: Optional ``(T + 1, n_cells)`` conflict counts (last layer permanent).
        w: Focal weight (1 = optimal A*).
        deadline: ``time.monotonic()`` value after which to give up.
        node_limit: Expansions after which to give up.

    Returns:
        The path, or None if no path exists under the layers (or ``node_limit`` was hit).

    Raises:
        SearchTimeout: when ``time.monotonic()`` has passed ``deadline``.
    """
    if time.monotonic() > deadline:
        raise SearchTimeout
    hv = graph.distances_to(goal)
    if hv[start] == math.inf:
        return None
    goal_last = layers.goal_last(goal)
    if goal_last >= 1 << 60:
        return None
    edge = layers.edge
    use_edge = edge is not None
    if edge is None:
        edge = _NO_EDGE
    use_cat = cat is not None
    if cat is None:
        cat = _NO_CAT
    status, cells, cost, lb, conflicts, expanded = search_kernel(
        graph.nbr,
        graph.move_costs(wait_cost),
        graph.move_lengths(),
        hv,
        graph.octile_to(goal),
        start,
        goal,
        layers.vertex,
        edge,
        use_edge,
        cat,
        use_cat,
        goal_last,
        goal_last if terminal_goal else -1,
        float(w),
        node_limit,
    )
    if status != 0:
        return None
    return SingleResult(cells.tolist(), cost, lb, conflicts, expanded)


_NO_EDGE = np.zeros((1, 1, 1), dtype=bool)
_NO_CAT = np.zeros((1, 1), dtype=np.int64)


def search_reference(  # noqa: C901 - one loop, the readable definition
    graph: GridGraph,
    start: int,
    goal: int,
    layers: Layers,
    *,
    wait_cost: float,
    terminal_goal: bool,
    cat: np.ndarray | None = None,
    w: float = 1.0,
    deadline: float = math.inf,
    node_limit: int = 1_000_000,
) -> SingleResult | None:
    """The plain-Python definition of :func:`search` (same arguments and result)."""
    nc = graph.n_cells
    hv = graph.distances_to(goal).tolist()
    if hv[start] == math.inf:
        return None
    goal_last = layers.goal_last(goal)
    if goal_last >= 1 << 60:
        return None
    vertex = [set(np.flatnonzero(row).tolist()) for row in layers.vertex]
    edge = [
        {
            u * nc + int(graph.nbr[u, a])
            for u, a in zip(*np.nonzero(lay), strict=True)
            if graph.nbr[u, a] >= 0  # a forbidden move that does not exist forbids nothing
        }
        for lay in (layers.edge if layers.edge is not None else np.zeros((1, 1, 1), bool))
    ]
    pv, pe = len(vertex) - 1, len(edge) - 1
    use_edge = any(edge)
    use_vertex = any(vertex)
    cat_rows = cat.tolist() if cat is not None else None
    pc = len(cat_rows) - 1 if cat_rows else -1
    collapse = max(pv, pe, pc, goal_last + 1, 0)
    costs = graph.move_costs(wait_cost)
    lengths = graph.move_lengths()
    succ = [
        ((u, float(costs[0]), 0.0), *((v, c, float(lengths[a])) for v, c, a in s))
        for u, s in enumerate(graph.succ)
    ]
    he = graph.octile_to(goal).tolist()
    goal_block = goal_last if terminal_goal else -1
    inf = math.inf
    # nodes: (cell, t, g, conflicts, parent, euclidean length)
    nodes: list[tuple[int, int, float, int, int, float]] = [(start, 0, 0.0, 0, -1, 0.0)]
    # key t * nc + cell (t collapsed) -> (g, conflicts, length)
    best: dict[int, tuple[float, int, float]] = {start: (0.0, 0, 0.0)}
    h0 = hv[start]
    focal = w > 1.0
    expanded = 0
    push, pop = heapq.heappush, heapq.heappop
    # plain A*: heap of (f, conflicts, e, -t, id); focal: (conflicts, f, e, -t, id), where e
    # is the Euclidean length so far plus the octile distance to the goal; plus the heap of
    # every open f (for f_min) and the heap of nodes above the focal bound
    e0 = he[start]
    heap: list[tuple[float, float, float, int, int]] = [
        (0, h0, e0, 0, 0) if focal else (h0, 0, e0, 0, 0)
    ]
    fheap: list[tuple[float, int]] = [(h0, 0)]
    wait_heap: list[tuple[float, int]] = []
    closed = [False]
    f_min = h0
    bound = w * f_min + 1e-9
    while True:
        if focal:
            while fheap and closed[fheap[0][1]]:
                pop(fheap)
            if not fheap:
                break  # nothing open
            if fheap[0][0] > f_min:
                f_min = fheap[0][0]
                bound = w * f_min + 1e-9
                while wait_heap and wait_heap[0][0] <= bound:
                    f, k = pop(wait_heap)
                    if not closed[k]:
                        nd = nodes[k]
                        push(heap, (nd[3], f, nd[5] + he[nd[0]], -nd[1], k))
            if not heap:
                break
            _, f, _, _, node = pop(heap)
            if closed[node]:
                continue
            closed[node] = True
        else:
            if not heap:
                break
            f, _, _, _, node = pop(heap)
        cell, t, g, c0, _, l0 = nodes[node]
        if cell == goal and t > goal_last:
            cells = []
            k = node
            while k >= 0:
                nd = nodes[k]
                cells.append(nd[0])
                k = nd[4]
            cells.reverse()
            lb = f_min if focal else f
            return SingleResult(cells, g, min(lb, g), c0, expanded)
        bg = best.get((t if t < collapse else collapse) * nc + cell)
        if bg is not None and (
            bg[0] < g - 1e-9
            or (bg[0] <= g + 1e-9 and (bg[1] < c0 or (bg[1] == c0 and bg[2] < l0 - 1e-9)))
        ):
            continue  # a better copy of this state was expanded
        expanded += 1
        if expanded % _CHECK_EVERY == 0:
            if time.monotonic() > deadline:
                raise SearchTimeout
            if expanded > node_limit:
                return None
        t1 = t + 1
        kbase = (t1 if t1 < collapse else collapse) * nc
        vlay = vertex[t1 if t1 < pv else pv] if use_vertex else None
        elay = edge[t if t < pe else pe] if use_edge else None
        clay = cat_rows[t1 if t1 < pc else pc] if cat_rows else None
        base = cell * nc
        for v, cost, length in succ[cell]:
            if vlay is not None and v in vlay:
                continue
            if elay is not None and base + v in elay:
                continue
            if v == goal and t1 <= goal_block:
                continue
            hv1 = hv[v]
            if hv1 == inf:
                continue
            g1 = g + cost
            c1 = c0 + clay[v] if clay is not None else c0
            k1 = kbase + v
            l1 = l0 + length
            prev = best.get(k1)
            if prev is not None and (
                prev[0] < g1 - 1e-9
                or (
                    prev[0] <= g1 + 1e-9
                    and (prev[1] < c1 or (prev[1] == c1 and prev[2] <= l1 + 1e-9))
                )
            ):
                continue
            best[k1] = (g1, c1, l1)
            idx = len(nodes)
            nodes.append((v, t1, g1, c1, node, l1))
            e1 = l1 + he[v]
            f1 = g1 + hv1
            if focal:
                closed.append(False)
                push(fheap, (f1, idx))
                if f1 <= bound:
                    push(heap, (c1, f1, e1, -t1, idx))
                else:
                    push(wait_heap, (f1, idx))
            else:
                push(heap, (f1, c1, e1, -t1, idx))
    return None
