"""Reference numbers from pymapf's optimal CBS, for the planner benchmark.

pymapf 0.9.0 (``pip install pymapf==0.9.0``, pure Python, no dependencies) has a textbook
Conflict-Based Search (Sharon et al. 2015), ``pymapf.ConflictBasedSearch``, registered as
``"cbs"``. What it solves, read from its source:

- Grid: ``pymapf.GridMap(rows)`` with ``rows[r][c]`` truthy for a *blocked* cell, so it is
  given ``~free``; cells are ``(row, col)``. With ``allow_diagonals=False`` (the default of
  ``MAPFProblem``) moves are the 4 orthogonal neighbours plus wait, each costing 1.
- Agents: ``pymapf.Agent(name, start, goal)``; ``MAPFProblem`` rejects starts and goals
  that are blocked or out of bounds.
- Conflicts: vertex conflicts and swaps (edge conflicts); following is allowed. Agents
  stay on their goal after their path ends. That is MovingAI's classic setting.
- High level: best-first on sum of costs (ties: fewer conflicts), first conflict only,
  no bypass, no CBSH heuristics, no disjoint splitting. The first conflict-free node popped
  is returned, so the result is optimal whenever it finishes. It gives up after
  ``max_expansions`` constraint-tree nodes (default 10 000, raised here so only the time
  limit stops it) or ``time_limit`` seconds, checked between expansions (so one slow
  expansion can overrun it; the root is not checked).
- Low level: space-time A* with the Manhattan heuristic. A path ends at the first time
  ``t`` on the goal after the last vertex constraint on the goal, so ``len(path) - 1`` is
  the agent's final arrival time: waits before it, at the goal or elsewhere, count.
- ``Solution.sum_of_costs`` = ``sum(len(path) - 1)`` and ``Solution.makespan`` =
  ``max(len(path) - 1)``. That is the standard MAPF sum of costs (Stern et al. 2019: sum over
  agents of the time of their last arrival at the goal), so no conversion is needed;
  :func:`solve_with_pymapf` recomputes both from the paths (first time after which the agent
  never leaves its goal) and validates the plan independently anyway.

    python benchmarks/_pymapf_reference.py [--agents 20 30] [--time-limit 300] [--repeats 3]

The instances are the first k tasks of ``random-32-32-10-random-1.scen`` (Stern et al. 2019).
Each is solved ``--repeats`` times; ``seconds`` and ``cpu_seconds`` are the best
run's, ``seconds_all`` lists every run's wall clock.
"""

from __future__ import annotations

import argparse
import itertools
import json
import platform
import sys
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from oet_agents.mapf.movingai import load_map, load_scenario

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "movingai"
MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))


def solve_with_pymapf(
    free: np.ndarray,
    starts: Sequence[Sequence[int]] | np.ndarray,
    goals: Sequence[Sequence[int]] | np.ndarray,
    time_limit_s: float,
) -> dict[str, Any]:
    """Solve a 4-connected, unit-cost MAPF instance with pymapf's optimal CBS.

    Args:
        free: ``(H, W)`` bool, True where passable.
        starts: ``(k, 2)`` ``(row, col)`` start cells.
        goals: ``(k, 2)`` ``(row, col)`` goal cells.
        time_limit_s: Wall-clock budget handed to pymapf's CBS.

    Returns:
        ``sum_of_costs`` and ``makespan`` (standard definitions, None when unsolved),
        ``seconds`` (wall clock of ``ConflictBasedSearch.solve``), ``cpu_seconds`` (its
        process CPU time, steadier on a shared machine), ``solved``, ``expansions``
        (constraint-tree nodes, None when unsolved) and ``soc_lower_bound`` (sum of the
        individual shortest-path lengths, the CBS root's cost).
    """
    import pymapf

    free = np.asarray(free, dtype=bool)
    starts_list = [(int(r), int(c)) for r, c in np.asarray(starts).reshape(-1, 2)]
    goals_list = [(int(r), int(c)) for r, c in np.asarray(goals).reshape(-1, 2)]
    grid = pymapf.GridMap((~free).astype(np.int8).tolist())
    agents = [
        pymapf.Agent(f"a{i}", start=start, goal=goal)
        for i, (start, goal) in enumerate(zip(starts_list, goals_list, strict=True))
    ]
    problem = pymapf.MAPFProblem(grid, agents, allow_diagonals=False)
    solver = pymapf.ConflictBasedSearch(
        heuristic="manhattan", max_expansions=sys.maxsize, time_limit=time_limit_s
    )
    begin, begin_cpu = time.perf_counter(), time.process_time()
    solution = solver.solve(problem)
    seconds, cpu_seconds = time.perf_counter() - begin, time.process_time() - begin_cpu

    result: dict[str, Any] = {
        "solved": solution is not None,
        "sum_of_costs": None,
        "makespan": None,
        "seconds": seconds,
        "cpu_seconds": cpu_seconds,
        "expansions": None,
        "soc_lower_bound": sum(
            _bfs_distance(free, s, g) for s, g in zip(starts_list, goals_list, strict=True)
        ),
    }
    if solution is None:
        return result
    paths = [solution.paths[agent.name] for agent in agents]
    _validate(free, starts_list, goals_list, paths)
    arrivals = [_arrival_time(path, goal) for path, goal in zip(paths, goals_list, strict=True)]
    if (sum(arrivals), max(arrivals)) != (solution.sum_of_costs, solution.makespan):
        raise RuntimeError(
            f"pymapf reports soc {solution.sum_of_costs}, makespan {solution.makespan}; "
            f"the paths give {sum(arrivals)}, {max(arrivals)}"
        )
    result.update(
        sum_of_costs=sum(arrivals), makespan=max(arrivals), expansions=solution.expansions
    )
    return result


def _arrival_time(path: Sequence[tuple[int, int]], goal: tuple[int, int]) -> int:
    """First time from which the agent stays on its goal (it parks there after the path)."""
    t = len(path) - 1
    while t > 0 and path[t - 1] == goal:
        t -= 1
    return t


def _bfs_distance(free: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> int:
    height, width = free.shape
    dist = {start: 0}
    queue = deque([start])
    while queue:
        cell = queue.popleft()
        if cell == goal:
            return dist[cell]
        for dr, dc in MOVES:
            nxt = (cell[0] + dr, cell[1] + dc)
            if 0 <= nxt[0] < height and 0 <= nxt[1] < width and free[nxt] and nxt not in dist:
                dist[nxt] = dist[cell] + 1
                queue.append(nxt)
    raise ValueError(f"no path from {start} to {goal}")


def _validate(
    free: np.ndarray,
    starts: list[tuple[int, int]],
    goals: list[tuple[int, int]],
    paths: list[list[tuple[int, int]]],
) -> None:
    """Check the plan without pymapf: moves, cells, endpoints, vertex and swap conflicts."""
    horizon = max(len(path) for path in paths)
    padded = [list(path) + [path[-1]] * (horizon - len(path)) for path in paths]
    for i, path in enumerate(padded):
        if path[0] != starts[i] or path[-1] != goals[i]:
            raise RuntimeError(f"agent {i} does not go from its start to its goal")
        for a, b in itertools.pairwise(path):
            if abs(a[0] - b[0]) + abs(a[1] - b[1]) > 1 or not free[b]:
                raise RuntimeError(f"agent {i} makes an illegal move {a} -> {b}")
    for t in range(horizon):
        now = [path[t] for path in padded]
        if len(set(now)) != len(now):
            raise RuntimeError(f"vertex conflict at t={t}")
        if t + 1 < horizon:
            moves = {(path[t], path[t + 1]) for path in padded if path[t] != path[t + 1]}
            if any((b, a) in moves for a, b in moves):
                raise RuntimeError(f"swap conflict between t={t} and t={t + 1}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[20, 30])
    parser.add_argument("--time-limit", type=float, default=300.0)
    parser.add_argument("--repeats", type=int, default=3, help="runs per instance; best time")
    parser.add_argument("--map", type=Path, default=DATA / "random-32-32-10.map")
    parser.add_argument("--scen", type=Path, default=DATA / "random-32-32-10-random-1.scen")
    args = parser.parse_args()

    import pymapf

    grid_map = load_map(args.map)
    scenario = load_scenario(args.scen)
    scenario.check(grid_map)
    print(
        f"# pymapf {pymapf.__version__} CBS, {scenario.name}, time limit {args.time_limit:g}"
        f" s, Python {platform.python_version()} on {platform.machine()}"
    )
    for k in args.agents:
        starts, goals = scenario.instance(k)
        runs = [
            solve_with_pymapf(grid_map.free, starts, goals, args.time_limit)
            for _ in range(args.repeats)
        ]
        seconds = [run["seconds"] for run in runs]
        cpu_seconds = min(run["cpu_seconds"] for run in runs)
        result = {**runs[0], "seconds": min(seconds), "cpu_seconds": cpu_seconds}
        result["seconds_all"] = seconds
        print(json.dumps({"agents": k, **result}), flush=True)


if __name__ == "__main__":
    main()
