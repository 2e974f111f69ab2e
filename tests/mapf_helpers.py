"""Helpers of the MAPF tests: ASCII worlds, an independent brute-force optimum, random instances.

Nothing here imports the solvers' internals: the brute force re-derives the cost model from
the documentation (``oet_agents/mapf/problem.py``) and uses the env's conflict predicate
(:func:`oet_gym.safe_distance.min_distance_during_moves`) on cell coordinates.
"""

from __future__ import annotations

import heapq
import itertools
import math

import numpy as np

from oet_agents.mapf import MAPFProblem, Plan
from oet_gym.safe_distance import min_distance_during_moves

# (d_row, d_col): the wait, the side moves, the diagonals
WAIT = (0, 0)
SIDE = ((-1, 0), (1, 0), (0, -1), (0, 1))
DIAG = ((-1, -1), (-1, 1), (1, -1), (1, 1))


def deltas(connectivity: int) -> tuple[tuple[int, int], ...]:
    return (WAIT, *SIDE) if connectivity == 4 else (WAIT, *SIDE, *DIAG)


# ---------------------------------------------------------------------------- ASCII worlds
def world(*drawings: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parse ASCII drawings: ``@`` obstacle, ``.`` free, ``a b c`` starts, ``A B C`` goals.

    Several drawings of the same world (same obstacles) may be given, for a start and a
    goal on the same cell. Agents are ordered by letter. Returns ``(free, starts, goals)``.
    """
    layers = [[line.strip() for line in d.strip().splitlines()] for d in drawings]
    h, w = len(layers[0]), len(layers[0][0])
    free = None
    starts: dict[str, tuple[int, int]] = {}
    goals: dict[str, tuple[int, int]] = {}
    for rows in layers:
        assert len(rows) == h and all(len(r) == w for r in rows), "ragged drawing"
        mask = np.array([[ch != "@" for ch in r] for r in rows])
        assert free is None or (mask == free).all(), "drawings disagree on the obstacles"
        free = mask
        for r, row in enumerate(rows):
            for c, ch in enumerate(row):
                if ch.islower():
                    assert ch not in starts, f"two starts {ch}"
                    starts[ch] = (r, c)
                elif ch.isupper():
                    assert ch.lower() not in goals, f"two goals {ch}"
                    goals[ch.lower()] = (r, c)
                else:
                    assert ch in "@.", f"unknown character {ch!r}"
    assert sorted(starts) == sorted(goals), "every agent needs a start and a goal"
    keys = sorted(starts)
    assert free is not None
    return (
        free,
        np.array([starts[k] for k in keys], dtype=np.int64).reshape(-1, 2),
        np.array([goals[k] for k in keys], dtype=np.int64).reshape(-1, 2),
    )


# ---------------------------------------------------------------------------- single agent
def static_distances(
    free: np.ndarray, goal: tuple[int, int], connectivity: int, diagonal_cost: float
) -> np.ndarray:
    """Dijkstra distance from every cell to ``goal`` (moves into free cells), inf if none."""
    h, w = free.shape
    dist = np.full((h, w), math.inf)
    dist[goal] = 0.0
    heap = [(0.0, goal)]
    while heap:
        d, (r, c) = heapq.heappop(heap)
        if d > dist[r, c]:
            continue
        if not free[r, c]:
            continue  # nobody may enter (r, c), so nothing reaches the goal through it
        for dr, dc in deltas(connectivity)[1:]:
            pr, pc = r - dr, c - dc  # predecessor moving by (dr, dc) into (r, c)
            if 0 <= pr < h and 0 <= pc < w:
                nd = d + (diagonal_cost if dr and dc else 1.0)
                if nd < dist[pr, pc] - 1e-12:
                    dist[pr, pc] = nd
                    heapq.heappush(heap, (nd, (pr, pc)))
    return dist


def bfs_lengths(free: np.ndarray, start: tuple[int, int], connectivity: int = 4) -> np.ndarray:
    """Breadth-first number of moves from ``start`` to every cell (-1 if unreachable)."""
    h, w = free.shape
    out = np.full((h, w), -1, dtype=np.int64)
    out[start] = 0
    frontier = [start]
    while frontier:
        nxt = []
        for r, c in frontier:
            for dr, dc in deltas(connectivity)[1:]:
                rr, cc = r + dr, c + dc
                if 0 <= rr < h and 0 <= cc < w and free[rr, cc] and out[rr, cc] < 0:
                    out[rr, cc] = out[r, c] + 1
                    nxt.append((rr, cc))
        frontier = nxt
    return out


# ---------------------------------------------------------------------------- brute force
class _Conflicts:
    """Memoised env predicate: do two one-step moves of cells come closer than ``radius``?"""

    def __init__(self) -> None:
        self.memo: dict[tuple[int, ...], bool] = {}

    def __call__(self, a0, a1, b0, b1, radius: float) -> bool:  # type: ignore[no-untyped-def]
        # the predicate is translation invariant: key on the relative offsets
        key = (
            b0[0] - a0[0],
            b0[1] - a0[1],
            a1[0] - a0[0],
            a1[1] - a0[1],
            b1[0] - b0[0],
            b1[1] - b0[1],
            round(radius * 1e6),
        )
        hit = self.memo.get(key)
        if hit is None:
            d = min_distance_during_moves(
                np.array(a0, float), np.array(a1, float), np.array(b0, float), np.array(b1, float)
            )
            hit = bool(d < radius - 1e-12)
            self.memo[key] = hit
        return hit


_CONFLICT = _Conflicts()


def _agent_options(problem: MAPFProblem, i: int, cell, done: bool):  # type: ignore[no-untyped-def]
    """Per agent the ``(next cell, cost, done)`` choices of one step."""
    if done:
        return [(cell, 0.0, True)]
    h, w = problem.grid_shape
    free = problem.free[problem.kinds[i]]
    goal = tuple(int(v) for v in problem.goals[i])
    out = []
    if cell == goal:
        # the final arrival: rest here for good, for free (in terminal mode this state is
        # only the start, when it is the goal: the agent may also leave and come back,
        # as the solvers and the validator allow)
        out.append((cell, 0.0, True))
    for dr, dc in deltas(problem.connectivity):
        r, c = cell[0] + dr, cell[1] + dc
        if not (0 <= r < h and 0 <= c < w):
            continue
        if (dr or dc) and not free[r, c]:
            continue
        cost = (
            problem.wait_cost if not (dr or dc) else (problem.diagonal_cost if dr and dc else 1.0)
        )
        arrived = problem.terminal_goals and (r, c) == goal
        out.append(((r, c), cost, arrived))
    return out


def _joint_steps(problem: MAPFProblem, cells, done):  # type: ignore[no-untyped-def]
    """Every conflict-free joint step: ``(next cells, next done, cost)``."""
    n = problem.n_agents
    options = [_agent_options(problem, i, cells[i], done[i]) for i in range(n)]
    chosen: list[tuple] = []

    def rec(i: int):  # type: ignore[no-untyped-def]
        if i == n:
            yield (
                tuple(o[0] for o in chosen),
                tuple(o[2] for o in chosen),
                sum(o[1] for o in chosen),
            )
            return
        for opt in options[i]:
            if any(
                _CONFLICT(cells[j], chosen[j][0], cells[i], opt[0], float(problem.radius[i, j]))
                for j in range(i)
            ):
                continue
            chosen.append(opt)
            yield from rec(i + 1)
            chosen.pop()

    yield from rec(0)


def brute_force(problem: MAPFProblem, max_states: int = 2_000_000) -> tuple[float, Plan] | None:
    """Optimal sum of costs and a plan, by A* over joint states (cells, who has finished).

    ``None`` if no plan exists (the finite joint state space is exhausted). Agents that
    finished rest at their goal for good; an unfinished agent pays for every move and wait.
    In terminal-goal mode an agent finishes the moment it reaches its goal; in classic mode
    it may finish at any time it stands on its goal (or pass it and come back later). An
    agent that starts on its goal may stay (cost 0) or leave and come back, in both modes.
    """
    n = problem.n_agents
    dist = [
        static_distances(
            problem.free[problem.kinds[i]],
            tuple(int(v) for v in problem.goals[i]),
            problem.connectivity,
            problem.diagonal_cost,
        )
        for i in range(n)
    ]
    cells0 = tuple(tuple(int(v) for v in problem.starts[i]) for i in range(n))
    done0 = (False,) * n

    def h(cells, done) -> float:  # type: ignore[no-untyped-def]
        return sum(0.0 if done[i] else dist[i][cells[i]] for i in range(n))

    if math.isinf(h(cells0, done0)):
        return None
    start = (cells0, done0)
    best = {start: 0.0}
    parent: dict[tuple, tuple | None] = {start: None}
    tie = itertools.count()
    heap = [(h(cells0, done0), next(tie), 0.0, start)]
    while heap:
        _, _, g, key = heapq.heappop(heap)
        if g > best[key] + 1e-12:
            continue
        if all(key[1]):
            return g, _plan_of(problem, key, parent)
        for cells1, done1, cost in _joint_steps(problem, *key):
            g1 = g + cost
            key1 = (cells1, done1)
            if g1 < best.get(key1, math.inf) - 1e-12:
                hh = h(cells1, done1)
                if math.isinf(hh):
                    continue
                best[key1] = g1
                parent[key1] = key
                heapq.heappush(heap, (g1 + hh, next(tie), g1, key1))
        assert len(best) < max_states, "brute force too big"
    return None


def own_path_cost(path: np.ndarray, goal, problem: MAPFProblem) -> float:  # type: ignore[no-untyped-def]
    """The documented cost model, written out again: moves and waits up to the final arrival."""
    path = [tuple(int(v) for v in p) for p in path]
    goal = tuple(int(v) for v in goal)
    end = len(path) - 1
    while end > 0 and path[end - 1] == goal and path[end] == goal:
        end -= 1
    cost = 0.0
    for (r0, c0), (r1, c1) in itertools.pairwise(path[: end + 1]):
        if (r0, c0) == (r1, c1):
            cost += problem.wait_cost
        elif r0 != r1 and c0 != c1:
            cost += problem.diagonal_cost
        else:
            cost += 1.0
    return cost


def _plan_of(problem: MAPFProblem, key: tuple, parent: dict) -> Plan:  # type: ignore[type-arg]
    states = []
    k: tuple | None = key
    while k is not None:
        states.append(k[0])
        k = parent[k]
    states.reverse()
    paths = []
    for i in range(problem.n_agents):
        p = [s[i] for s in states]
        while len(p) > 1 and p[-1] == p[-2]:
            p.pop()  # the rest after the final arrival
        paths.append(np.array(p, dtype=np.int64).reshape(-1, 2))
    costs = tuple(own_path_cost(p, problem.goals[i], problem) for i, p in enumerate(paths))
    return Plan(paths=tuple(paths), costs=costs)


# ---------------------------------------------------------------------------- random instances
def independently_feasible(problem: MAPFProblem) -> bool:
    """No goal blocked, no two starts or two goals closer than their radius (own check)."""
    n = problem.n_agents
    for i in range(n):
        if not problem.free[problem.kinds[i]][tuple(problem.goals[i])]:
            return False
        for j in range(i):
            for cells in (problem.starts, problem.goals):
                if np.hypot(*(cells[i] - cells[j])) < problem.radius[i, j]:
                    return False
    return True


def random_classic(
    rng: np.random.Generator, shape: tuple[int, int], n: int, connectivity: int, p_block: float
) -> MAPFProblem:
    """Point agents on a random grid: distinct starts, distinct goals, all on free cells."""
    while True:
        free = rng.random(shape) >= p_block
        cells = np.argwhere(free)
        if len(cells) >= n + 1:
            break
    starts = cells[rng.choice(len(cells), n, replace=False)]
    goals = cells[rng.choice(len(cells), n, replace=False)]
    return MAPFProblem.classic(free, starts, goals, connectivity=connectivity)


def random_footprint(
    rng: np.random.Generator,
    shape: tuple[int, int],
    n: int,
    table: np.ndarray,
    diagonal_cost: float,
    p_block: float = 0.1,
    tries: int = 1000,
) -> MAPFProblem:
    """Agents of two kinds (kind 1 sees extra obstacles), radii from ``table[kind, kind]``.

    Rejection-samples instances whose starts and goals are far enough apart.
    """
    for _ in range(tries):
        free0 = rng.random(shape) >= p_block
        free1 = free0 & (rng.random(shape) >= p_block)
        free = np.stack([free0, free1])
        kinds = rng.integers(0, 2, n)
        starts = np.array([np.argwhere(free[k])[rng.integers(free[k].sum())] for k in kinds])
        goals = np.array([np.argwhere(free[k])[rng.integers(free[k].sum())] for k in kinds])
        problem = MAPFProblem(
            free=free,
            kinds=kinds,
            starts=starts.reshape(n, 2),
            goals=goals.reshape(n, 2),
            radius=table[kinds[:, None], kinds[None, :]],
            connectivity=8,
            diagonal_cost=diagonal_cost,
            wait_cost=1.0,
            terminal_goals=True,
        )
        if independently_feasible(problem):
            return problem
    raise AssertionError("no feasible random instance")
