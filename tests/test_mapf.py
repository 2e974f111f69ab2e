"""MAPF solvers: crafted worlds, the validator, bad input, the low level, MovingAI, the env.

Optimality against a brute force and the ECBS / PA bounds are in test_mapf_cbs.py.
"""

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from mapf_helpers import bfs_lengths, brute_force, own_path_cost, world

import oet_gym
from oet_agents.mapf import (
    MAPFProblem,
    Plan,
    PlanResult,
    PlanValidationError,
    load_map,
    load_scenario,
    solve,
    solve_cbs,
    solve_ecbs,
    solve_pa,
    validate_plan,
)
from oet_agents.mapf.lowlevel import GridGraph, Layers, search, search_reference
from oet_gym.actions import ACTION_DELTAS, delta_to_action
from oet_gym.task.snapshot import ARRIVED

SQRT2 = math.sqrt(2.0)
DATA = Path(__file__).resolve().parent / "data" / "movingai"


def footprint_problem(free, starts, goals, radius, kinds=None, diagonal_cost=SQRT2, **kw):
    """Agents with footprints (general constructor), one kind unless ``kinds`` is given."""
    n = len(starts)
    kinds = np.zeros(n, dtype=np.int64) if kinds is None else np.asarray(kinds)
    free = np.asarray(free, bool)
    if free.ndim == 2:
        free = np.repeat(free[None], int(kinds.max()) + 1, axis=0)
    radius = np.full((n, n), radius) if np.ndim(radius) == 0 else np.asarray(radius, float)
    return MAPFProblem(
        free=free,
        kinds=kinds,
        starts=starts,
        goals=goals,
        radius=radius,
        connectivity=kw.pop("connectivity", 8),
        diagonal_cost=diagonal_cost,
        **kw,
    )


def make_plan(problem, paths):
    """A plan of hand-written paths with the costs of the documented cost model."""
    arrays = tuple(np.array(p, dtype=np.int64).reshape(-1, 2) for p in paths)
    costs = tuple(own_path_cost(p, problem.goals[i], problem) for i, p in enumerate(arrays))
    return Plan(paths=arrays, costs=costs)


def solved_and_valid(problem, result):
    assert isinstance(result, PlanResult)
    assert result.status == "solved", result.summary()
    validate_plan(problem, result.plan)
    assert result.plan.sum_of_costs == pytest.approx(result.sum_of_costs)
    return result.plan


# ============================================================================ crafted worlds
def test_world_parser():
    free, starts, goals = world(
        """
        @.b
        a.@
        B.A
        """
    )
    assert free.tolist() == [[False, True, True], [True, True, False], [True, True, True]]
    assert starts.tolist() == [[1, 0], [0, 2]]
    assert goals.tolist() == [[2, 2], [2, 0]]
    with pytest.raises(AssertionError):
        world("a.", "@A")  # the drawings disagree on the obstacles


CORRIDOR = ("@@@@@@@\n@a...b@\n@@@@@@@", "@@@@@@@\n@B...A@\n@@@@@@@")
POCKET = ("@@@@@@@\n@a...b@\n@@@.@@@", "@@@@@@@\n@B...A@\n@@@.@@@")


def test_corridor_swap_without_pocket_has_no_solution():
    problem = MAPFProblem.classic(*world(*CORRIDOR))
    assert brute_force(problem) is None
    result = solve(problem, "cbs", node_limit=200, time_limit_s=10)
    # CBS cannot prove it (its tree is infinite), ECBS neither: both stop on the node limit;
    # the fallback chain ends in prioritized planning, which runs out of options
    assert result.status == "no_solution", result.summary()
    assert result.plan is None and result.sum_of_costs == math.inf
    assert [a["solver"] for a in result.attempts] == ["cbs", "ecbs", "pa"]
    assert [a["status"] for a in result.attempts] == ["node_limit", "node_limit", "no_solution"]
    assert result.solver == "pa"
    assert not solve_cbs(problem, node_limit=100).solved


def test_corridor_swap_with_pocket_is_solved_optimally():
    problem = MAPFProblem.classic(*world(*POCKET))
    for result in (solve(problem, "cbs", debug=True), solve_cbs(problem)):
        plan = solved_and_valid(problem, result)
        assert result.solver == "cbs"
        assert plan.sum_of_costs == pytest.approx(11.0)  # = the brute force optimum
        visits = [tuple(c) for p in plan.paths for c in p]
        assert (2, 3) in visits  # somebody stepped into the pocket
    ecbs = solve_ecbs(problem, w=1.5)
    solved_and_valid(problem, ecbs)
    assert 11.0 <= ecbs.sum_of_costs <= 1.5 * 11.0


def test_bottleneck_between_two_rooms():
    problem = MAPFProblem.classic(
        *world(
            """
            @@@@@@@@@
            @a..@..c@
            @b.....d@
            @...@...@
            @@@@@@@@@
            """,
            """
            @@@@@@@@@
            @D..@..B@
            @C.....A@
            @...@...@
            @@@@@@@@@
            """,
        )
    )
    result = solve(problem, "cbs", debug=True)
    plan = solved_and_valid(problem, result)
    # everybody goes through the door (2, 4), one at a time
    for path in plan.paths:
        assert (2, 4) in {tuple(c) for c in path}
    for t in range(plan.makespan + 1):
        assert sum(tuple(plan.position(i, t)) == (2, 4) for i in range(4)) <= 1
    # the door costs waiting: more than the agents' independent shortest paths (7 each)
    assert plan.sum_of_costs > 4 * 7
    for method in ("ecbs", "pa"):
        other = solve(problem, method, debug=True)
        solved_and_valid(problem, other)
        assert other.sum_of_costs >= plan.sum_of_costs - 1e-9


def _crossing_diagonals(plan):
    """Steps at which two agents swap along the two diagonals of one 2×2 block."""
    out = []
    for t in range(plan.makespan):
        for i in range(len(plan.paths)):
            for j in range(i):
                a0, a1 = plan.position(i, t), plan.position(i, t + 1)
                b0, b1 = plan.position(j, t), plan.position(j, t + 1)
                da, db = a1 - a0, b1 - b0
                diagonal = abs(da[0]) == abs(da[1]) == 1 and abs(db[0]) == abs(db[1]) == 1
                if diagonal and (a0 + a1 == b0 + b1).all():
                    out.append((t, i, j))
    return out


def test_diagonal_crossing_is_avoided():
    # straight diagonal paths: a (1,1)→(2,2) while b (1,2)→(2,1) at the same moment
    problem = MAPFProblem.classic(
        *world(
            """
            a..b
            ....
            ....
            B..A
            """
        ),
        connectivity=8,
    )
    straight = make_plan(
        problem, [[(0, 0), (1, 1), (2, 2), (3, 3)], [(0, 3), (1, 2), (2, 1), (3, 0)]]
    )
    assert _crossing_diagonals(straight) == [(1, 1, 0)]
    with pytest.raises(PlanValidationError, match="closer than"):
        validate_plan(problem, straight)
    optimum, _ = brute_force(problem)
    assert optimum == pytest.approx(7.0)  # one of them waits or side-steps once
    for result in (solve_cbs(problem), solve_ecbs(problem, w=1.2)):
        plan = solved_and_valid(problem, result)
        assert _crossing_diagonals(plan) == []
        assert result.sum_of_costs <= result.suboptimality * optimum + 1e-9
    assert solve_cbs(problem).sum_of_costs == pytest.approx(optimum)


TWO_WIDE = """
@@@@@@@@@@
a........A
B........b
@@@@@@@@@@
"""
TWO_WIDE_BAY = """
@@@@.@@@@@
a........A
B........b
@@@@@@@@@@
"""


@pytest.mark.parametrize("diagonal_cost", [1.0, SQRT2])
def test_footprints_forbid_passing_side_by_side(diagonal_cost):
    # a (type 0) and b (type 1) go opposite ways along a 2-wide corridor; side by side they
    # are 1 cell apart, diagonally √2: both closer than their 1.5-cell conflict radius
    radius = [[1.2, 1.5], [1.5, 1.8]]
    free, starts, goals = world(TWO_WIDE)
    big = footprint_problem(free, starts, goals, radius, kinds=[0, 1], diagonal_cost=diagonal_cost)
    assert big.infeasibility() is None
    assert brute_force(big) is None
    assert not solve_cbs(big, node_limit=200, time_limit_s=5).solved
    assert not solve_pa(big).solved
    # point agents pass each other in the same corridor
    small = footprint_problem(free, starts, goals, 0.5, kinds=[0, 1], diagonal_cost=diagonal_cost)
    plan = solved_and_valid(small, solve_cbs(small))
    assert plan.sum_of_costs == pytest.approx(18.0)  # no interaction at all
    # a one-cell bay makes room: one of them steps in, 2 cells from the other's row
    free, starts, goals = world(TWO_WIDE_BAY)
    bay = footprint_problem(free, starts, goals, radius, kinds=[0, 1], diagonal_cost=diagonal_cost)
    optimum, _ = brute_force(bay)
    result = solve(bay, "cbs", debug=True)
    plan = solved_and_valid(bay, result)
    assert result.sum_of_costs == pytest.approx(optimum)
    assert (0, 4) in {tuple(c) for p in plan.paths for c in p}
    # closest approach over the whole plan is at least the radius (the validator's rule,
    # recomputed here on the two paths)
    for t in range(plan.makespan):
        a0, a1 = plan.position(0, t), plan.position(0, t + 1)
        b0, b1 = plan.position(1, t), plan.position(1, t + 1)
        for s in np.linspace(0, 1, 11):
            pa, pb = a0 + s * (a1 - a0), b0 + s * (b1 - b0)
            assert np.hypot(*(pa - pb)) >= 1.5 - 1e-9


def test_kinds_see_their_own_obstacles():
    # kind 1 may not enter the middle column; the corridor is open for kind 0
    free0, starts, goals = world("a.A\n...\n...")
    free1 = free0.copy()
    free1[:2, 1] = False
    problem = MAPFProblem(
        free=np.stack([free0, free1]),
        kinds=[1],
        starts=starts,
        goals=goals,
        radius=np.full((1, 1), 1.5),
        connectivity=4,
        diagonal_cost=1.0,
    )
    plan = solved_and_valid(problem, solve_cbs(problem))
    assert plan.sum_of_costs == pytest.approx(6.0)  # around the wall: down, across, up
    kind0 = MAPFProblem(
        free=problem.free,
        kinds=[0],
        starts=starts,
        goals=goals,
        radius=problem.radius,
        connectivity=4,
        diagonal_cost=1.0,
    )
    assert solved_and_valid(kind0, solve_cbs(kind0)).sum_of_costs == pytest.approx(2.0)


# ============================================================================ validator
@pytest.fixture
def room():
    """A 3×4 room, point agents, 4-connected; obstacle at (1, 1)."""
    free, starts, goals = world(
        """
        a..A
        .@..
        b..B
        """
    )
    return MAPFProblem.classic(free, starts, goals, connectivity=4)


VALID = [[(0, 0), (0, 1), (0, 2), (0, 3)], [(2, 0), (2, 1), (2, 2), (2, 3)]]


def test_validator_accepts_valid_plans(room):
    validate_plan(room, make_plan(room, VALID))
    # waiting, unequal lengths, and following one cell behind another are fine
    validate_plan(room, make_plan(room, [VALID[0], [(2, 0), (2, 0), (2, 1), (2, 2), (2, 3)]]))
    line = MAPFProblem.classic(np.ones((1, 4), bool), [(0, 1), (0, 0)], [(0, 3), (0, 2)])
    validate_plan(line, make_plan(line, [[(0, 1), (0, 2), (0, 3)], [(0, 0), (0, 1), (0, 2)]]))
    # classic goals are not terminal: pass over the goal and come back
    one = MAPFProblem.classic(np.ones((1, 3), bool), [(0, 0)], [(0, 1)])
    plan = make_plan(one, [[(0, 0), (0, 1), (0, 2), (0, 1)]])
    assert plan.costs == (3.0,)
    validate_plan(one, plan)
    # a distance exactly equal to the radius is not a conflict
    far = footprint_problem(np.ones((1, 5), bool), [(0, 0), (0, 2)], [(0, 1), (0, 3)], 1.0)
    validate_plan(far, make_plan(far, [[(0, 0), (0, 1)], [(0, 2), (0, 3)]]))
    # agents already at their goals: zero cost
    home = MAPFProblem.classic(np.ones((2, 2), bool), [(0, 0), (1, 1)], [(0, 0), (1, 1)])
    plan = make_plan(home, [[(0, 0)], [(1, 1)]])
    assert plan.costs == (0.0, 0.0)
    validate_plan(home, plan)


def _bad(problem, paths, match, costs=None):
    plan = make_plan(problem, paths)
    if costs is not None:
        plan = Plan(paths=plan.paths, costs=costs)
    with pytest.raises(PlanValidationError, match=match):
        validate_plan(problem, plan)


def test_validator_rejects_wrong_start_and_end(room):
    _bad(room, [[(0, 1), (0, 2), (0, 3)], VALID[1]], "not at its start")
    _bad(room, [[(0, 0), (0, 1), (0, 2)], VALID[1]], "not at its goal")
    _bad(room, [VALID[0]], "2 agents")


def test_validator_rejects_illegal_moves(room):
    _bad(room, [[(0, 0), (0, 2), (0, 3)], VALID[1]], "not a 4-connected move")  # a jump
    _bad(room, [[(0, 0), (1, 1), (0, 2), (0, 3)], VALID[1]], "not a 4-connected move")
    _bad(room, [[(0, 0), (0, 1), (1, 1), (1, 2), (0, 2), (0, 3)], VALID[1]], "blocked cell")
    diag = MAPFProblem.classic(np.ones((3, 3), bool), [(0, 0)], [(2, 2)], connectivity=4)
    _bad(diag, [[(0, 0), (1, 1), (2, 2)]], "not a 4-connected move")
    # the same path is fine 8-connected
    diag8 = MAPFProblem.classic(np.ones((3, 3), bool), [(0, 0)], [(2, 2)], connectivity=8)
    validate_plan(diag8, make_plan(diag8, [[(0, 0), (1, 1), (2, 2)]]))
    _bad(diag8, [[(0, 0), (2, 2)]], "not a 8-connected move")


def test_validator_rejects_conflicts(room):
    # a swap of two neighbours
    line = MAPFProblem.classic(np.ones((1, 2), bool), [(0, 0), (0, 1)], [(0, 1), (0, 0)])
    _bad(line, [[(0, 0), (0, 1)], [(0, 1), (0, 0)]], "closer than")
    # the same cell at the same time
    a = [(0, 0), (1, 0), (2, 0), (2, 1), (2, 2), (1, 2), (0, 2), (0, 3)]
    _bad(room, [a, [(2, 0), (2, 0), *VALID[1]]], "closer than")  # both on (2, 0) at t=2
    meet = MAPFProblem.classic(np.ones((3, 3), bool), [(0, 1), (1, 0)], [(2, 1), (1, 2)])
    _bad(meet, [[(0, 1), (1, 1), (2, 1)], [(1, 0), (1, 1), (1, 2)]], "closer than")
    # crossing diagonals in one 2×2 block
    cross = MAPFProblem.classic(np.ones((2, 2), bool), [(0, 0), (0, 1)], [(1, 1), (1, 0)], 8)
    _bad(cross, [[(0, 0), (1, 1)], [(0, 1), (1, 0)]], "closer than")
    # footprints: side by side is 1 cell apart, closer than a radius of 1.5
    fp = footprint_problem(np.ones((2, 3), bool), [(0, 0), (1, 0)], [(0, 2), (1, 2)], 1.5)
    _bad(fp, [[(0, 0), (0, 1), (0, 2)], [(1, 0), (1, 1), (1, 2)]], "closer than 1.500")


def test_validator_rejects_hitting_an_agent_at_rest():
    # a arrives at (0, 1) at t=1 and rests there; b runs through (0, 1) at t=2
    line = MAPFProblem.classic(np.ones((1, 4), bool), [(0, 0), (0, 3)], [(0, 1), (0, 0)])
    _bad(line, [[(0, 0), (0, 1)], [(0, 3), (0, 2), (0, 1), (0, 0)]], "closer than")


def test_validator_rejects_a_wrong_cost(room):
    _bad(room, VALID, "stated cost", costs=(3.0, 4.0))
    _bad(room, VALID, "stated cost", costs=(3.0, 3.0 + 1e-3))
    # waits count before the final arrival, not after
    plan = make_plan(room, [[(0, 0), (0, 0), (0, 1), (0, 2), (0, 3), (0, 3)], VALID[1]])
    assert plan.costs == (4.0, 3.0)
    validate_plan(room, plan)
    _bad(room, plan.paths, "stated cost", costs=(5.0, 3.0))
    # diagonal cost √2
    fp = footprint_problem(np.ones((2, 2), bool), [(0, 0)], [(1, 1)], 1.5)
    _bad(fp, [[(0, 0), (1, 1)]], "stated cost", costs=(1.0,))
    validate_plan(fp, make_plan(fp, [[(0, 0), (1, 1)]]))


def test_validator_rejects_an_early_goal_visit_in_terminal_mode():
    free = np.ones((1, 3), bool)
    terminal = footprint_problem(free, [(0, 0)], [(0, 1)], 0.5, connectivity=4)
    path = [[(0, 0), (0, 1), (0, 2), (0, 1)]]
    _bad(terminal, path, "goals are terminal")
    classic = MAPFProblem.classic(free, [(0, 0)], [(0, 1)])
    validate_plan(classic, make_plan(classic, path))


def test_solvers_plans_fail_validation_once_broken(room):
    plan = solved_and_valid(room, solve_cbs(room))
    broken = Plan(paths=(plan.paths[0][::-1], plan.paths[1]), costs=plan.costs)
    with pytest.raises(PlanValidationError):
        validate_plan(room, broken)


# ============================================================================ bad input
def test_goal_on_an_obstacle_is_unsolvable():
    free = np.ones((3, 3), bool)
    free[2, 2] = False
    problem = footprint_problem(
        free, [(0, 0), (0, 2)], [(2, 0), (2, 2)], 1.5, agent_ids=("ps10_0", "ps15_3")
    )
    for method in ("cbs", "ecbs", "pa"):
        result = solve(problem, method)
        assert result.status == "unsolvable" and result.plan is None
        assert "'ps15_3'" in result.message and "(2, 2)" in result.message, result.message
        assert result.attempts[0]["status"] == "unsolvable"
    assert solve_cbs(problem).status == "unsolvable"
    assert solve_pa(problem).status == "unsolvable"
    assert solve_ecbs(problem).status == "unsolvable"


def test_goals_closer_than_the_radius_are_unsolvable():
    free = np.ones((4, 4), bool)
    problem = footprint_problem(
        free, [(0, 0), (0, 3)], [(3, 1), (2, 2)], 1.5, agent_ids=("ps10_0", "ps20_1")
    )
    for method in ("cbs", "ecbs", "pa"):
        result = solve(problem, method)
        assert result.status == "unsolvable", result.summary()
        assert "'ps10_0'" in result.message and "'ps20_1'" in result.message
        assert "goals" in result.message
    starts_close = footprint_problem(free, [(0, 0), (1, 1)], [(3, 0), (3, 3)], 1.5)
    result = solve(starts_close, "cbs")
    assert result.status == "unsolvable" and "#0" in result.message and "#1" in result.message
    # point agents on one goal
    same = MAPFProblem.classic(free, [(0, 0), (0, 3)], [(3, 3), (3, 3)])
    assert solve(same).status == "unsolvable"


def test_bad_arguments_raise(room):
    with pytest.raises(ValueError, match="nope"):
        solve(room, method="nope")
    for limit in (0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="time_limit_s"):
            solve(room, time_limit_s=limit)
    for nodes in (0, -5):
        with pytest.raises(ValueError, match="node_limit"):
            solve(room, node_limit=nodes)
    for w in (1.0, 0.5, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="w="):
            solve(room, "ecbs", w=w)
        with pytest.raises(ValueError, match="w="):
            solve_ecbs(room, w=w)


def test_bad_problems_raise():
    free = np.ones((3, 3), bool)
    with pytest.raises(ValueError, match="outside"):
        MAPFProblem.classic(free, [(0, 0)], [(3, 0)])
    with pytest.raises(ValueError, match="outside"):
        MAPFProblem.classic(free, [(-1, 0)], [(0, 0)])
    with pytest.raises(ValueError, match="connectivity"):
        MAPFProblem.classic(free, [(0, 0)], [(1, 0)], connectivity=6)
    with pytest.raises(ValueError, match="free"):
        MAPFProblem(free=free, kinds=[0], starts=[(0, 0)], goals=[(1, 1)], radius=[[1.0]])
    with pytest.raises(ValueError, match="radius"):
        footprint_problem(free, [(0, 0), (2, 2)], [(1, 1), (0, 2)], [[1.0]])
    with pytest.raises(ValueError, match="kinds"):
        footprint_problem(free[None], [(0, 0)], [(1, 1)], 1.0, kinds=[1])
    with pytest.raises(ValueError, match="costs"):
        footprint_problem(free, [(0, 0)], [(1, 1)], 1.0, diagonal_cost=0.0)


def test_unreachable_goal_is_no_solution():
    free, starts, goals = world(
        """
        a.@..
        b.@.B
        ..@.A
        """
    )
    problem = MAPFProblem.classic(free, starts, goals)
    for method in ("cbs", "ecbs", "pa"):
        result = solve(problem, method)
        assert result.status == "no_solution", result.summary()
        assert result.plan is None
        assert len(result.attempts) == 1  # not a limit: no fallback
    assert solve_cbs(problem).status == "no_solution"


def _crowded(seed=3, n=40):
    rng = np.random.default_rng(seed)
    free = rng.random((12, 12)) > 0.15
    cells = np.argwhere(free)
    pick = rng.choice(len(cells), 2 * n, replace=False)
    return MAPFProblem.classic(free, cells[pick[:n]], cells[pick[n:]], connectivity=4)


def test_time_limit_gives_timeout():
    problem = MAPFProblem.classic(*world(*CORRIDOR))  # CBS never finishes this one
    result = solve(problem, "cbs", time_limit_s=0.05, fallback=False)
    assert result.status == "timeout", result.summary()
    assert result.plan is None
    assert result.runtime_s < 2.0
    assert result.attempts == [
        {"solver": "cbs", "status": "timeout", "runtime_s": result.attempts[0]["runtime_s"]}
    ]
    assert solve_ecbs(problem, time_limit_s=0.05).status == "timeout"


def test_fallback_chain_names_the_solver_that_planned():
    problem = _crowded()
    result = solve(problem, "cbs", node_limit=2, time_limit_s=20, debug=True)
    assert result.attempts[0]["solver"] == "cbs"
    assert result.attempts[0]["status"] == "node_limit"
    assert result.solved, result.summary()
    assert result.solver == result.attempts[-1]["solver"] != "cbs"
    assert result.attempts[-1]["status"] == "solved"
    assert [a["solver"] for a in result.attempts] == ["cbs", "ecbs", "pa"][: len(result.attempts)]
    validate_plan(problem, result.plan)
    if result.solver == "ecbs":
        assert result.suboptimality == pytest.approx(1.2)
    else:
        assert result.suboptimality is None
    # without fallback the node limit is the answer
    alone = solve(problem, "cbs", node_limit=2, fallback=False)
    assert alone.status == "node_limit" and alone.plan is None and len(alone.attempts) == 1


# ============================================================================ low level
def _random_search_case(rng):
    """A random single-agent problem: grid, start, goal, constraint layers, CAT."""
    h, w = (int(v) for v in rng.integers(3, 7, 2))
    free = rng.random((h, w)) > 0.2
    connectivity = int(rng.choice([4, 8]))
    graph = GridGraph(free, connectivity, float(rng.choice([1.0, SQRT2])))
    nc = h * w
    cells = np.flatnonzero(free.reshape(-1))
    if len(cells) < 2:
        return None
    start, goal = (int(x) for x in rng.choice(cells, 2))
    horizon = int(rng.integers(1, 10))

    def moves(k):
        keys = set()
        for _ in range(k):
            u, a = int(rng.integers(nc)), int(rng.integers(graph.n_actions))
            if graph.nbr[u, a] >= 0:  # a move that exists (see the xfail test below)
                keys.add(u * 9 + a)
        return keys

    vertex = {
        t: set(rng.choice(nc, rng.integers(0, nc // 3 + 1)).tolist()) for t in range(1, horizon)
    }
    edge = {t: moves(int(rng.integers(0, nc))) for t in range(horizon)}
    vertex_on = edge_on = None
    if rng.random() < 0.3:
        vertex_on = {int(rng.integers(1, horizon + 2)): set(rng.choice(nc, 2).tolist())}
    if rng.random() < 0.3:
        edge_on = {int(rng.integers(0, horizon + 2)): moves(3)}
    layers = Layers.from_sets(vertex, edge, nc, graph.n_actions, vertex_on, edge_on)
    cat = rng.integers(0, 3, (int(rng.integers(1, 12)), nc)) if rng.random() < 0.7 else None
    options = dict(wait_cost=float(rng.choice([1.0, 0.5])), terminal_goal=bool(rng.random() < 0.5))
    return graph, start, goal, layers, cat, options


def _space_time_optimum(graph, start, goal, layers, *, wait_cost, terminal_goal):
    """Independent space-time Dijkstra over (t, cell), far enough in time (costs > 0)."""
    import heapq

    vertex = layers.vertex
    edge = layers.edge
    nc = graph.n_cells
    t_last = max(len(vertex), 1 if edge is None else len(edge))
    horizon = t_last + nc + 2

    def v_forbidden(t, v):
        return vertex[min(t, len(vertex) - 1), v]

    def e_forbidden(t, u, a):
        return edge is not None and edge[min(t, len(edge) - 1), u, a]

    def can_rest(t):
        return not any(
            v_forbidden(k, goal) or e_forbidden(k, goal, 0) for k in range(t, max(t, t_last) + 1)
        )

    costs = graph.move_costs(wait_cost)
    best = {(0, start): 0.0}
    heap = [(0.0, 0, start)]
    while heap:
        g, t, u = heapq.heappop(heap)
        if g > best[(t, u)]:
            continue
        if u == goal and can_rest(t):
            return g
        if t >= horizon:
            continue
        for a in range(graph.n_actions):
            v = int(graph.nbr[u, a])
            if v < 0 or v_forbidden(t + 1, v) or e_forbidden(t, u, a):
                continue
            if terminal_goal and v == goal and not can_rest(t + 1):
                continue  # touching the goal ends the path: only when it may rest there
            g1 = g + costs[a]
            if g1 < best.get((t + 1, v), math.inf) - 1e-12:
                best[(t + 1, v)] = g1
                heapq.heappush(heap, (g1, t + 1, v))
    return None


def _check_path(graph, start, goal, layers, path, cost, wait_cost):
    assert path[0] == start and path[-1] == goal
    total = 0.0
    costs = graph.move_costs(wait_cost)
    for t, (u, v) in enumerate(itertools.pairwise(path)):
        a = [b for b in range(graph.n_actions) if graph.nbr[u, b] == v]
        assert a, f"{u}→{v} is not a move"
        assert not layers.vertex[min(t + 1, len(layers.vertex) - 1), v]
        if layers.edge is not None:
            assert not layers.edge[min(t, len(layers.edge) - 1), u, a[0]]
        total += costs[a[0]]
    assert total == pytest.approx(cost)


def test_compiled_low_level_agrees_with_the_reference():
    rng = np.random.default_rng(2024)
    found = 0
    for _ in range(400):
        case = _random_search_case(rng)
        if case is None:
            continue
        graph, start, goal, layers, cat, options = case
        fast = search(graph, start, goal, layers, cat=cat, **options)
        slow = search_reference(graph, start, goal, layers, cat=cat, **options)
        optimum = _space_time_optimum(graph, start, goal, layers, **options)
        if optimum is None:
            assert fast is None and slow is None
            continue
        found += 1
        assert fast is not None and slow is not None
        assert fast.cost == pytest.approx(optimum) and slow.cost == pytest.approx(optimum)
        assert fast.lower_bound == pytest.approx(slow.lower_bound)
        assert fast.lower_bound <= fast.cost + 1e-9
        for res in (fast, slow):
            _check_path(graph, start, goal, layers, res.cells, res.cost, options["wait_cost"])
        # focal search: within w of the optimum, both of them
        for w in (1.5,):
            f_fast = search(graph, start, goal, layers, cat=cat, w=w, **options)
            f_slow = search_reference(graph, start, goal, layers, cat=cat, w=w, **options)
            for res in (f_fast, f_slow):
                assert res is not None
                assert optimum - 1e-9 <= res.cost <= w * optimum + 1e-9
                assert res.lower_bound <= optimum + 1e-9
                _check_path(graph, start, goal, layers, res.cells, res.cost, options["wait_cost"])
    assert found > 300


def test_reference_ignores_forbidden_moves_that_do_not_exist():
    graph = GridGraph(np.ones((1, 2), bool), 4, 1.0)
    # forbid RIGHT (action 4) out of cell 1 at t=0: there is no such move (off the grid)
    layers = Layers.from_sets({}, {0: {1 * 9 + 4}}, 2, graph.n_actions)
    fast = search(graph, 0, 1, layers, wait_cost=1.0, terminal_goal=False)
    slow = search_reference(graph, 0, 1, layers, wait_cost=1.0, terminal_goal=False)
    assert fast.cost == 1.0
    assert slow.cost == 1.0  # the reference waits once: cost 2


# ============================================================================ MovingAI
def test_movingai_ten_agents_four_connected():
    grid_map = load_map(DATA / "random-32-32-10.map")
    scenario = load_scenario(DATA / "random-32-32-10-random-1.scen")
    starts, goals = scenario.instance(10)
    problem = MAPFProblem.classic(grid_map.free, starts, goals, connectivity=4)
    result = solve(problem, "cbs", debug=True, time_limit_s=30)
    plan = solved_and_valid(problem, result)
    assert result.solver == "cbs" and result.suboptimality == 1.0
    lengths = [
        bfs_lengths(grid_map.free, tuple(s))[tuple(g)] for s, g in zip(starts, goals, strict=True)
    ]
    assert min(lengths) > 0
    assert plan.sum_of_costs >= sum(lengths)
    for i, length in enumerate(lengths):
        assert plan.costs[i] >= length
        assert len(plan.paths[i]) - 1 >= length
    # 8-connected unit cost: ECBS (CBS alone stalls here, see test_fallback_on_timeout)
    eight = MAPFProblem.classic(grid_map.free, starts, goals, connectivity=8)
    ecbs = solve(eight, "ecbs", w=1.2, debug=True, fallback=False)
    solved_and_valid(eight, ecbs)
    assert ecbs.lower_bound <= ecbs.sum_of_costs <= 1.2 * ecbs.lower_bound + 1e-9
    assert ecbs.lower_bound >= sum(
        bfs_lengths(grid_map.free, tuple(s), 8)[tuple(g)]
        for s, g in zip(starts, goals, strict=True)
    )


def test_fallback_on_timeout():
    # two agents of the MovingAI scenario that walk down one row per step (their 8-connected
    # distance is their row difference) and must cross: no plan at the independent cost,
    # and CBS drowns in the equal-cost alternatives; the fallback gets the rest of the time
    grid_map = load_map(DATA / "random-32-32-10.map")
    starts, goals = load_scenario(DATA / "random-32-32-10-random-1.scen").instance(8)
    problem = MAPFProblem.classic(grid_map.free, starts[[2, 7]], goals[[2, 7]], connectivity=8)
    result = solve(problem, "cbs", time_limit_s=2.0, debug=True)
    assert result.attempts[0]["solver"] == "cbs"
    assert result.attempts[0]["status"] == "timeout"
    # CBS's share of the budget (1.2 s), with slack for a loaded machine (a clean-clone CI
    # run on 2 cores once saw 0.98 s against a 0.6 s share), still short of the 2 s budget
    assert result.attempts[0]["runtime_s"] <= 0.6 * 2.0 + 0.5
    assert result.solved and result.solver == result.attempts[-1]["solver"] in ("ecbs", "pa")
    assert result.runtime_s < 2.5
    # 21 + 29 is impossible (they would meet or cross diagonals), one wait suffices
    assert 51.0 <= result.sum_of_costs <= 1.2 * 50.0


# ============================================================================ the env
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_plan_from_snapshot_replays_in_the_env(seed):
    env = oet_gym.parallel_env(
        bead_counts=(2, 2, 0),
        grid_shape=(16, 16),
        max_steps=80,
        backend="kinematic",
        goal_assignment="once",
    )
    _, infos = env.reset(seed=seed)
    snap = infos[env.agents[0]]["snapshot"]
    problem = MAPFProblem.from_snapshot(snap)
    assert problem.agent_ids == tuple(snap.agent_ids)
    assert problem.terminal_goals and problem.connectivity == 8
    result = solve(problem, "cbs", debug=True)
    plan = solved_and_valid(problem, result)
    arrived_at = {}
    for t in range(plan.makespan):
        actions = {}
        for i, agent in enumerate(problem.agent_ids):
            if agent in env.agents:
                d = plan.position(i, t + 1) - plan.position(i, t)
                actions[agent] = delta_to_action(int(d[0]), int(d[1]))
                assert tuple(ACTION_DELTAS[actions[agent]]) == tuple(d)
        _, _, _, _, infos = env.step(actions)
        for agent, info in infos.items():
            assert not info["invalid_action"], (agent, t)
            assert info["event"] in ("none", "arrived"), (agent, t, info["event"])
            if info["event"] == "arrived":
                arrived_at[agent] = t + 1
                last = info["snapshot"]
    assert env.agents == []
    # each bead arrived exactly when its path ends
    assert arrived_at == {a: len(plan.paths[i]) - 1 for i, a in enumerate(problem.agent_ids)}
    assert (last.status == ARRIVED).all()
    assert (last.cells == problem.goals).all()
