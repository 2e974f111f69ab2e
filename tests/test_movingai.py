"""MovingAI benchmark I/O: the shipped sample files, round trips and malformed input."""

import pickle
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from oet_agents.mapf import (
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

# Copies of /work/shared/benchmarks/movingai (Stern et al. 2019), unchanged.
DATA = Path(__file__).resolve().parent / "data" / "movingai"
MAP_FILE = DATA / "random-32-32-10.map"
SCEN_FILE = DATA / "random-32-32-10-random-1.scen"

TINY_MAP = "type octile\nheight 3\nwidth 4\nmap\n..@.\nG.TS\n.O.W\n"


@pytest.fixture(scope="module")
def grid_map() -> GridMap:
    return load_map(MAP_FILE)


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(SCEN_FILE)


def map_lines() -> list[str]:
    return MAP_FILE.read_text().splitlines()


def scen_lines() -> list[str]:
    return SCEN_FILE.read_text().splitlines()


@contextmanager
def raises_at(line: int | None, *fragments: str):
    """Expect a MovingAIFormatError on ``line`` whose message contains ``fragments``."""
    with pytest.raises(MovingAIFormatError) as info:
        yield info
    message = str(info.value)
    assert info.value.line == line, message
    if line is not None:
        assert f"line {line}:" in message
    for fragment in fragments:
        assert fragment in message, message


# --- the sample files -----------------------------------------------------------------


def test_sample_map(grid_map):
    assert grid_map.name == "random-32-32-10.map"
    assert grid_map.shape == (32, 32)
    assert grid_map.free.dtype == np.bool_
    assert np.count_nonzero(~grid_map.free) == 102
    assert np.count_nonzero(grid_map.free) == 922
    # Row 0 of the file is ".......@.........@@.......@....." (row, col) indexing.
    assert not grid_map.free[0, 7] and grid_map.free[0, 6]
    assert not grid_map.free[0, 17] and not grid_map.free[0, 18]


def test_map_is_read_only(grid_map):
    with pytest.raises(ValueError):
        grid_map.free[0, 0] = False
    source = np.ones((2, 2), dtype=bool)
    tiny = GridMap("tiny", source)
    source[0, 0] = False
    assert tiny.free.all()


def test_sample_scenario(scenario, grid_map):
    assert scenario.name == "random-32-32-10-random-1.scen"
    assert len(scenario.tasks) == 461
    first = scenario.tasks[0]
    assert first == ScenarioTask(
        bucket=3,
        map_name="random-32-32-10.map",
        map_shape=(32, 32),
        start=(6, 11),
        goal=(18, 7),
        optimal_length=13.65685425,
    )
    assert scenario.tasks[-1].start == (0, 14) and scenario.tasks[-1].goal == (0, 5)
    scenario.check(grid_map)


def test_instance(scenario):
    starts, goals = scenario.instance(20)
    assert starts.shape == goals.shape == (20, 2)
    assert starts.dtype == goals.dtype == np.int64
    assert tuple(starts[0]) == (6, 11) and tuple(goals[0]) == (18, 7)
    assert tuple(starts[1]) == (9, 29) and tuple(goals[1]) == (16, 1)
    full_starts, _ = scenario.instance(len(scenario.tasks))
    np.testing.assert_array_equal(full_starts[:20], starts)
    for bad in (0, -1, len(scenario.tasks) + 1):
        with pytest.raises(ValueError, match="k must be between 1 and 461"):
            scenario.instance(bad)


def test_sample_files_round_trip_as_text(grid_map, scenario):
    assert dump_map(grid_map) == MAP_FILE.read_text()
    assert dump_scenario(scenario) == SCEN_FILE.read_text()


# --- round trips ----------------------------------------------------------------------


def test_tiny_map_characters():
    tiny = parse_map(TINY_MAP, name="tiny")
    expected = np.array(
        [[1, 1, 0, 1], [1, 1, 0, 1], [1, 0, 1, 0]],
        dtype=bool,
    )
    np.testing.assert_array_equal(tiny.free, expected)
    assert parse_map(dump_map(tiny), name="tiny") == tiny


@settings(max_examples=40, deadline=None)
@given(free=hnp.arrays(np.bool_, hnp.array_shapes(min_dims=2, max_dims=2, max_side=12)))
def test_map_round_trip(free):
    grid = GridMap("m", free)
    assert parse_map(dump_map(grid), name="m") == grid


@st.composite
def scenarios(draw):
    height = draw(st.integers(1, 40))
    width = draw(st.integers(1, 40))
    cell = st.tuples(st.integers(0, height - 1), st.integers(0, width - 1))
    task = st.builds(
        ScenarioTask,
        bucket=st.integers(0, 100),
        map_name=st.just("some map.map"),
        map_shape=st.just((height, width)),
        start=cell,
        goal=cell,
        optimal_length=st.floats(0, 1e4, allow_nan=False, allow_infinity=False),
    )
    return Scenario("s", tuple(draw(st.lists(task, max_size=8))))


@settings(max_examples=40, deadline=None)
@given(scenario=scenarios())
def test_scenario_round_trip(scenario):
    assert parse_scenario(dump_scenario(scenario), name="s") == scenario


def test_scenario_header_and_trailing_blank_lines():
    body = "0\tm.map\t3\t2\t0\t1\t2\t1\t2.00000000\n"
    assert parse_scenario("version 1.0\n" + body + "\n\n") == parse_scenario("version 1\n" + body)
    assert parse_scenario("version 1\n").tasks == ()


def test_error_attributes_and_pickle():
    error = MovingAIFormatError("a.map", 3, "x", "y")
    assert (error.path, error.line) == ("a.map", 3)
    assert str(error) == "a.map, line 3: expected x, found y"
    clone = pickle.loads(pickle.dumps(error))
    assert (clone.path, clone.line, str(clone)) == (error.path, error.line, str(error))
    assert isinstance(error, ValueError)


# --- malformed .map -------------------------------------------------------------------


def parse_map_lines(lines: list[str]) -> GridMap:
    return parse_map("\n".join(lines) + "\n", name="bad.map")


@pytest.mark.parametrize(
    ("line", "text", "fragment"),
    [
        (1, "type tile", "'type octile'"),
        (2, "height thirty-two", "'height N'"),
        (2, "width 32", "'height N'"),
        (3, "width 0", "'width N'"),
        (4, "maps", "'map'"),
    ],
)
def test_bad_map_header(line, text, fragment):
    lines = map_lines()
    lines[line - 1] = text
    with raises_at(line, "bad.map", fragment, repr(text)):
        parse_map_lines(lines)


def test_map_header_cut_short():
    with raises_at(3, "'width N'", "end of the file"):
        parse_map("type octile\nheight 2\n", name="bad.map")


def test_map_missing_row():
    lines = map_lines()
    del lines[20]
    with raises_at(36, "32 map rows", "only 31 before the end"):
        parse_map_lines([*lines, "", ""])


def test_map_extra_row():
    lines = map_lines()
    with raises_at(37, "end of the map after 32 rows", "another row"):
        parse_map_lines([*lines, "." * 32])


def test_map_row_width():
    lines = map_lines()
    lines[6] = lines[6][:-1]  # row 2
    with raises_at(7, "a row of 32 characters", "31 characters"):
        parse_map_lines(lines)


def test_map_unknown_character():
    lines = map_lines()
    lines[14] = lines[14][:4] + "x" + lines[14][5:]  # row 10, col 4
    with raises_at(15, "'x' at column 5 (col 4)", "'.GS'", "'@OTW'"):
        parse_map_lines(lines)


def test_load_map_names_the_file(tmp_path):
    path = tmp_path / "broken.map"
    path.write_text("type octile\nheight 1\nwidth 2\nmap\n.?\n")
    with raises_at(5, str(path)) as info:
        load_map(path)
    assert info.value.path == str(path)


# --- malformed .scen ------------------------------------------------------------------


def parse_scen_lines(lines: list[str]) -> Scenario:
    return parse_scenario("\n".join(lines) + "\n", name="bad.scen")


def replace_field(line: str, index: int, value: str) -> str:
    fields = line.split("\t")
    fields[index] = value
    return "\t".join(fields)


@pytest.mark.parametrize("header", ["version 2", "version", "", "3\trandom-32-32-10.map"])
def test_bad_scenario_header(header):
    lines = scen_lines()
    lines[0] = header
    with raises_at(1, "bad.scen", "'version 1'"):
        parse_scen_lines(lines)


def test_empty_scenario():
    with raises_at(1, "an empty file"):
        parse_scenario("\n\n", name="bad.scen")


@pytest.mark.parametrize(
    ("index", "value", "fragment"),
    [
        (0, "three", "an integer as the bucket"),
        (4, "11.5", "an integer as the start x"),
        (5, "", "an integer as the start y"),
        (7, "1e3", "an integer as the goal y"),
        (8, "long", "a finite non-negative number as the optimal length"),
        (8, "nan", "a finite non-negative number as the optimal length"),
        (8, "-1.0", "a finite non-negative number as the optimal length"),
        (2, "0", "a positive integer as the map width"),
        (1, "", "a map name"),
    ],
)
def test_bad_scenario_field(index, value, fragment):
    lines = scen_lines()
    lines[2] = replace_field(lines[2], index, value)
    with raises_at(3, "bad.scen", fragment, repr(value)):
        parse_scen_lines(lines)


def test_scenario_wrong_number_of_fields():
    lines = scen_lines()
    lines[3] = "\t".join(lines[3].split("\t")[:-1])
    with raises_at(4, "9 tab-separated fields", "8 fields"):
        parse_scen_lines(lines)
    lines = scen_lines()
    lines[3] = lines[3].replace("\t", " ")
    with raises_at(4, "9 tab-separated fields", "1 field in"):
        parse_scen_lines(lines)


def test_scenario_blank_line_between_tasks():
    lines = scen_lines()
    lines.insert(5, "")
    with raises_at(6, "a task line", "a blank line"):
        parse_scen_lines(lines)


def test_scenario_start_outside_its_own_size():
    lines = scen_lines()
    lines[9] = replace_field(lines[9], 5, "32")
    with raises_at(10, "start x in [0, 32) and y in [0, 32)", "x=", "y=32"):
        parse_scen_lines(lines)


# --- Scenario.check -------------------------------------------------------------------


def with_task(scenario: Scenario, index: int, **changes) -> Scenario:
    tasks = list(scenario.tasks)
    old = tasks[index]
    tasks[index] = ScenarioTask(**{**old.__dict__, **changes})
    return Scenario(scenario.name, tuple(tasks))


def test_check_start_on_obstacle(scenario, grid_map):
    blocked = tuple(int(v) for v in np.argwhere(~grid_map.free)[0])
    assert blocked == (0, 7)
    bad = with_task(scenario, 4, start=blocked)
    with raises_at(6, scenario.name, "a start on a passable cell", "(row 0, col 7) (x=7, y=0)"):
        bad.check(grid_map)


def test_check_start_on_obstacle_from_file(grid_map):
    lines = scen_lines()
    lines[7] = replace_field(replace_field(lines[7], 4, "7"), 5, "0")  # x=7, y=0 is '@'
    bad = parse_scen_lines(lines)
    with raises_at(8, "bad.scen", "blocked in 'random-32-32-10.map'"):
        bad.check(grid_map)


def test_check_goal_outside_map(scenario, grid_map):
    small = GridMap("small.map", np.ones((32, 32), dtype=bool))
    bad = with_task(scenario, 2, goal=(3, 40))
    with raises_at(4, "a goal inside the 32x32 map", "(row 3, col 40)"):
        bad.check(small)


def test_check_map_size(scenario, grid_map):
    wide = GridMap("wide.map", np.ones((32, 33), dtype=bool))
    with raises_at(2, "height 32, width 33", "height 32, width 32"):
        scenario.check(wide)


def test_check_duplicate_goal(scenario, grid_map):
    bad = with_task(scenario, 6, goal=scenario.tasks[1].goal)
    with raises_at(8, "a goal no earlier task uses", "the goal of line 3"):
        bad.check(grid_map)


def test_grid_map_validates_its_array():
    with pytest.raises(ValueError, match="2-D bool array"):
        GridMap("m", np.ones((3, 3), dtype=np.int64))
    with pytest.raises(ValueError, match="2-D bool array"):
        GridMap("m", np.ones(3, dtype=bool))
