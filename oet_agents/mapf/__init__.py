"""Multi-agent path finding: benchmark I/O and planners on grids ((row, col) cells)."""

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

__all__ = [
    "GridMap",
    "MovingAIFormatError",
    "Scenario",
    "ScenarioTask",
    "dump_map",
    "dump_scenario",
    "load_map",
    "load_scenario",
    "parse_map",
    "parse_scenario",
]
