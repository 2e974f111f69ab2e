"""Multi-agent path finding: benchmark I/O and planners on grids ((row, col) cells)."""

from oet_agents.mapf.cbs import solve_cbs, solve_ecbs
from oet_agents.mapf.movingai import (
    GridMap,
    MovingAIFormatError,
    Scenario,
    ScenarioTask,
    dump_map,
    dump_scenario,
    load_map,
    load_scenario,
    parse_map,
    parse_scenario,
)
from oet_agents.mapf.plan import Plan, PlanResult, PlanValidationError, validate_plan
from oet_agents.mapf.prioritized import solve_pa
from oet_agents.mapf.problem import MAPFProblem
from oet_agents.mapf.solve import solve

__all__ = [
    "GridMap",
    "MAPFProblem",
    "MovingAIFormatError",
    "Plan",
    "PlanResult",
    "PlanValidationError",
    "Scenario",
    "ScenarioTask",
    "dump_map",
    "dump_scenario",
    "load_map",
    "load_scenario",
    "parse_map",
    "parse_scenario",
    "solve",
    "solve_cbs",
    "solve_ecbs",
    "solve_pa",
    "validate_plan",
]
