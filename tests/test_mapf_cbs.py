"""Optimality and bounds of the MAPF solvers against an independent brute force.

CBS must equal the optimum of a joint-state A* (tests/mapf_helpers.py, which re-derives
the cost model and uses the env's conflict predicate) on instances small enough to
enumerate; ECBS must stay within its weight of CBS; PA may never beat CBS.
"""

import math

import numpy as np
import pytest
from mapf_helpers import (
    brute_force,
    independently_feasible,
    random_classic,
    random_footprint,
    static_distances,
    world,
)

from oet_agents.mapf import MAPFProblem, solve, solve_cbs, solve_ecbs, solve_pa, validate_plan

SQRT2 = math.sqrt(2.0)
ONE_AND_HALF = np.full((2, 2), 1.5)
MIXED = np.array([[1.5, 2.1], [2.1, 2.1]])
TOL = 1e-6


def independent_sum(problem: MAPFProblem) -> float:
    """Sum of the agents' static shortest-path costs (a lower bound that ignores conflicts)."""
    return sum(
        static_distances(
            problem.free[problem.kinds[i]],
            tuple(problem.goals[i]),
            problem.connectivity,
            problem.diagonal_cost,
        )[tuple(problem.starts[i])]
        for i in range(problem.n_agents)
    )


# ---------------------------------------------------------------------------- the brute force
def test_brute_force_on_hand_solved_worlds():
    # swap in a corridor: impossible without the pocket, 11 with it (a waits once, b
    # steps into the pocket and out again: 5 + 6)
    f, s, g = world("@@@@@@@\n@a...b@\n@@@@@@@", "@@@@@@@\n@B...A@\n@@@@@@@")
    assert brute_force(MAPFProblem.classic(f, s, g)) is None
    f, s, g = world("@@@@@@@\n@a...b@\n@@@.@@@", "@@@@@@@\n@B...A@\n@@@.@@@")
    problem = MAPFProblem.classic(f, s, g)
    cost, plan = brute_force(problem)
    assert cost == pytest.approx(11.0)
    validate_plan(problem, plan)
    assert plan.sum_of_costs == pytest.approx(cost)
    # two point agents crossing diagonals in a 2x2 room: they can't both go straight
    f, s, g = world("ab\n..", "..\nBA")
    problem = MAPFProblem.classic(f, s, g, connectivity=8)
    cost, plan = brute_force(problem)
    assert cost == pytest.approx(3.0)
    validate_plan(problem, plan)


def test_terminal_goals_may_not_be_passed():
    # a stands in a dead end that b must reach; a's only way out is over its own goal
    f, s, g = world("@.@\na.b", "@.@\nBA.")
    classic = MAPFProblem.classic(f, s, g)
    cost, plan = brute_force(classic)
    assert cost == pytest.approx(6.0)  # a: over its goal into the pocket and back; b waits once
    validate_plan(classic, plan)
    result = solve_cbs(classic)
    assert result.solved and result.sum_of_costs == pytest.approx(6.0)
    validate_plan(classic, result.plan)
    terminal = MAPFProblem(
        free=f[None],
        kinds=[0, 0],
        starts=s,
        goals=g,
        radius=np.full((2, 2), 0.5),
        connectivity=4,
        diagonal_cost=1.0,
        terminal_goals=True,
    )
    assert brute_force(terminal) is None  # a would stop for good on its goal, in b's way
    assert not solve_cbs(terminal, node_limit=200).solved
    assert not solve_pa(terminal).solved


def test_terminal_agent_starting_on_its_goal_may_step_aside():
    # a starts on its goal in b's way: it steps into the bay and back (the solvers and the
    # validator count the start as no arrival; the brute force follows them)
    f, s, g = world("@.@@\nba.B", "@.@@\n.A..")
    assert tuple(s[0]) == tuple(g[0])
    terminal = MAPFProblem(
        free=f[None],
        kinds=[0, 0],
        starts=s,
        goals=g,
        radius=np.full((2, 2), 0.5),
        connectivity=4,
        diagonal_cost=1.0,
        terminal_goals=True,
    )
    cost, plan = brute_force(terminal)
    assert cost == pytest.approx(5.0)
    validate_plan(terminal, plan)
    result = solve_cbs(terminal)
    assert result.solved and result.sum_of_costs == pytest.approx(5.0)
    validate_plan(terminal, result.plan)


# ---------------------------------------------------------------------------- CBS == optimum
CASES = {
    # name: (generator(rng), instances)
    "classic4-3x4-3": (lambda rng: random_classic(rng, (3, 4), 3, 4, 0.15), 25),
    "classic4-4x4-2": (lambda rng: random_classic(rng, (4, 4), 2, 4, 0.2), 20),
    "classic4-4x4-3": (lambda rng: random_classic(rng, (4, 4), 3, 4, 0.25), 20),
    "classic8-3x3-2": (lambda rng: random_classic(rng, (3, 3), 2, 8, 0.1), 20),
    "classic8-4x4-3": (lambda rng: random_classic(rng, (4, 4), 3, 8, 0.3), 15),
    "r1.5-diag1": (lambda rng: random_footprint(rng, (4, 4), 2, ONE_AND_HALF, 1.0), 20),
    "r1.5-diag√2": (lambda rng: random_footprint(rng, (4, 4), 2, ONE_AND_HALF, SQRT2), 20),
    "r2.1-diag1": (lambda rng: random_footprint(rng, (4, 5), 2, MIXED, 1.0), 20),
    "r2.1-diag√2": (lambda rng: random_footprint(rng, (4, 5), 2, MIXED, SQRT2), 20),
    "r1.5-3agents-diag1": (lambda rng: random_footprint(rng, (4, 4), 3, ONE_AND_HALF, 1.0), 12),
    "r1.5-3agents-diag√2": (lambda rng: random_footprint(rng, (4, 4), 3, ONE_AND_HALF, SQRT2), 12),
}


def _check_against_optimum(problem: MAPFProblem, tally: dict[str, int]) -> None:
    if not independently_feasible(problem):
        assert solve_cbs(problem).status == "unsolvable"
        tally["unsolvable"] += 1
        return
    found = brute_force(problem)
    if found is None:
        # CBS cannot prove it in general; it must at least not claim a plan
        result = solve_cbs(problem, node_limit=100, time_limit_s=5)
        assert result.status in ("no_solution", "node_limit"), result.summary()
        tally["no_solution"] += 1
        return
    optimum, witness = found
    validate_plan(problem, witness)  # the brute force's own plan obeys the validator
    assert witness.sum_of_costs == pytest.approx(optimum, abs=TOL)
    if optimum > independent_sum(problem) + TOL:
        tally["interacting"] += 1
    result = solve_cbs(problem, node_limit=1500, time_limit_s=5)
    if result.status in ("node_limit", "timeout"):
        tally["limit"] += 1  # a crowded instance CBS cannot finish quickly
    else:
        assert result.status == "solved", result.summary()
        validate_plan(problem, result.plan)
        assert result.sum_of_costs == pytest.approx(optimum, abs=TOL), (
            f"CBS {result.sum_of_costs} vs optimum {optimum}: starts {problem.starts.tolist()} "
            f"goals {problem.goals.tolist()}"
        )
        assert result.lower_bound == pytest.approx(optimum, abs=TOL)
        tally["solved"] += 1
    ecbs = solve_ecbs(problem, w=1.5, node_limit=1500, time_limit_s=5)
    if ecbs.solved:
        validate_plan(problem, ecbs.plan)
        assert optimum - TOL <= ecbs.sum_of_costs <= 1.5 * optimum + TOL
        assert ecbs.lower_bound is None or ecbs.lower_bound <= optimum + TOL
    pa = solve_pa(problem)
    if pa.solved:
        validate_plan(problem, pa.plan)
        assert pa.sum_of_costs >= optimum - TOL


@pytest.mark.parametrize("case", list(CASES))
def test_cbs_cost_equals_brute_force_optimum(case):
    generate, count = CASES[case]
    rng = np.random.default_rng(sum(map(ord, case)))
    tally = dict.fromkeys(("unsolvable", "no_solution", "interacting", "solved", "limit"), 0)
    for _ in range(count):
        _check_against_optimum(generate(rng), tally)
    # the sample must say something: most solvable instances solved, some with interaction
    assert tally["solved"] >= 0.5 * count, tally
    assert tally["limit"] <= 0.2 * count, tally
    assert tally["interacting"] >= 2, tally


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_cbs_cost_equals_brute_force_optimum_many(case):
    generate, count = CASES[case]
    rng = np.random.default_rng(7 + sum(map(ord, case)))
    tally = dict.fromkeys(("unsolvable", "no_solution", "interacting", "solved", "limit"), 0)
    for _ in range(10 * count):
        _check_against_optimum(generate(rng), tally)
    assert tally["solved"] >= 5 * count, tally
    assert tally["limit"] <= 2 * count, tally


# ---------------------------------------------------------------------------- ECBS and PA bounds
BOUND_CASES = {
    "classic4-8x8-6": (lambda rng: random_classic(rng, (8, 8), 6, 4, 0.2), 8),
    "classic8-8x8-6": (lambda rng: random_classic(rng, (8, 8), 6, 8, 0.2), 8),
    "r1.5-8x8-4-diag1": (lambda rng: random_footprint(rng, (8, 8), 4, ONE_AND_HALF, 1.0), 8),
    "r2.1-8x8-4-diag√2": (lambda rng: random_footprint(rng, (8, 8), 4, MIXED, SQRT2), 8),
}


@pytest.mark.parametrize("case", list(BOUND_CASES))
def test_ecbs_within_weight_of_cbs_and_pa_never_better(case):
    generate, count = BOUND_CASES[case]
    rng = np.random.default_rng(sum(map(ord, case)))
    compared = 0
    for _ in range(count):
        problem = generate(rng)
        cbs = solve(problem, "cbs", fallback=False, time_limit_s=5, node_limit=3000, debug=True)
        if not cbs.solved:
            continue
        compared += 1
        optimum = cbs.sum_of_costs
        for w in (1.2, 1.5):
            ecbs = solve(problem, "ecbs", w=w, fallback=False, time_limit_s=5, debug=True)
            assert ecbs.solved, ecbs.summary()
            assert ecbs.suboptimality == w
            assert optimum - TOL <= ecbs.sum_of_costs <= w * optimum + TOL, (w, ecbs.summary())
            assert ecbs.lower_bound is not None and ecbs.lower_bound <= optimum + TOL
        pa = solve(problem, "pa", fallback=False, time_limit_s=5, debug=True)
        if pa.solved:
            assert pa.sum_of_costs >= optimum - TOL
    assert compared >= count // 2
