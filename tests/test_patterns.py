"""The pattern library: named patterns, JSON/PNG files, validation messages."""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import oet_gym
from oet_gym.pattern_io import (
    TYPE_COLOURS,
    load_pattern,
    pattern_image,
    preview,
    save_pattern_json,
    save_pattern_png,
)
from oet_gym.patterns import (
    PATTERNS,
    default_counts,
    get_pattern,
    pattern_config,
    validate_layout,
)
from oet_gym.safe_distance import resolve_safe_distances

NAMED = ["crossing", "pinwheel", "lobule", "vascular"]
#: Default bead types ps10, ps15, ps20: the type index of each role (largest first).
ROLE_TYPES = {1: (2,), 2: (2, 0), 3: (2, 1, 0)}


def counts_for(roles: tuple[int, ...]) -> tuple[int, int, int]:
    counts = [0, 0, 0]
    for t, n in zip(ROLE_TYPES[len(roles)], roles, strict=True):
        counts[t] = n
    return (counts[0], counts[1], counts[2])


def assert_feasible(cells: np.ndarray, cfg: oet_gym.OETConfig) -> None:
    """Own check: inside, clear of the wall by the radius, pairwise >= r_s (cell centres)."""
    table = resolve_safe_distances(cfg)
    types = np.array(cfg.agent_types)
    rows, cols = cfg.grid_shape
    assert cells.shape == (cfg.n_beads, 2)
    assert ((cells >= 0) & (cells < [rows, cols])).all()
    xy = (cells[:, ::-1] + 0.5) * cfg.cell_um
    radii = np.array([cfg.bead_types[t].radius_um for t in types])
    w, h = cfg.workspace_um
    assert (xy - radii[:, None] >= 0).all() and (xy + radii[:, None] <= [w, h]).all()
    d = np.hypot(*(xy[:, None] - xy[None]).transpose(2, 0, 1))
    need = table[types[:, None], types[None, :]]
    off = ~np.eye(len(cells), dtype=bool)
    assert (d[off] >= need[off]).all()


def goal_cells(snapshot) -> np.ndarray:
    return np.concatenate([np.asarray(g).reshape(-1, 2) for g in snapshot.goal_cells])


# ---------------------------------------------------------------------- named patterns
def test_registry_has_the_paper_patterns():
    assert set(PATTERNS) == {"random", "ring", "crossing", "pinwheel", "lobule", "vascular"}
    assert PATTERNS["crossing"].provides_starts
    assert not any(PATTERNS[n].provides_starts for n in ("random", "ring", "pinwheel"))


def test_default_counts_follow_the_paper():
    assert default_counts("pinwheel") == (12, 0, 8)  # 12 x 10 µm + 8 x 20 µm, Fig. 9(a)
    assert default_counts("crossing") == (5, 5, 5)
    assert default_counts("lobule") == (6, 0, 12)
    assert default_counts("vascular") == (6, 6, 8)
    assert pattern_config("pinwheel", grid_shape=(40, 40)).grid_shape == (40, 40)
    with pytest.raises(ValueError, match="has no default counts"):
        default_counts("random")


@pytest.mark.parametrize("name", NAMED)
def test_named_pattern_defaults_give_feasible_episodes(name):
    cfg = pattern_config(name, backend="kinematic")
    env = oet_gym.parallel_env(config=cfg)
    seen = set()
    for seed in range(4):
        _, infos = env.reset(seed=seed)
        snap = infos[env.agents[0]]["snapshot"]
        goals = goal_cells(snap)
        assert_feasible(goals, cfg)
        assert_feasible(np.asarray(snap.cells), cfg)
        seen.add(np.asarray(snap.cells).tobytes())
        for _ in range(2):  # stepping works
            env.step({a: 0 for a in env.agents})
    # named patterns are deterministic; only crossing fixes the starts too
    assert len(seen) == (1 if name == "crossing" else 4)


def test_crossing_starts_are_the_goals_reflected_through_the_centre():
    cfg = pattern_config("crossing", backend="kinematic")
    env = oet_gym.parallel_env(config=cfg)
    _, infos = env.reset(seed=0)
    snap = infos[env.agents[0]]["snapshot"]
    goals = goal_cells(snap)
    starts = np.asarray(snap.cells)
    assert (starts == np.array(cfg.grid_shape) - 1 - goals).all()
    # the largest type starts in the upper left quadrant and goes to the lower right
    big = np.array(cfg.agent_types) == 2
    assert (starts[big] < 16).all() and (goals[big] >= 16).all()


def test_explicit_starts_override_the_crossing_starts():
    cfg = pattern_config("crossing", bead_counts=(1, 1, 1), backend="kinematic")
    starts = ((55.0, 155.0), (155.0, 155.0), (255.0, 155.0))
    env = oet_gym.parallel_env(config=cfg, starts_um=starts)
    _, infos = env.reset(seed=0)
    assert np.asarray(infos["ps10_0"]["snapshot"].cells).tolist() == [[15, 5], [15, 15], [15, 25]]


def _range_combos(name: str) -> list[tuple[int, ...]]:
    """Every role-count combination of a pattern's documented range (3 roles: sampled)."""
    pattern = PATTERNS[name]
    out: list[tuple[int, ...]] = []
    for n_roles in (1, 2, 3):
        combos = [c for c in itertools.product(range(0, 19), repeat=n_roles) if min(c) > 0]
        ok = [c for c in combos if pattern.check(list(c)) is None]
        if n_roles == 3 and len(ok) > 150:
            rng = np.random.default_rng(0)
            corners = [
                c
                for c in ok
                if all(v in (min(x[i] for x in ok), max(x[i] for x in ok)) for i, v in enumerate(c))
            ]
            ok = sorted(set(corners) | {ok[i] for i in rng.choice(len(ok), 150, replace=False)})
        out += ok
    return out


@pytest.mark.parametrize("name", NAMED)
def test_named_patterns_fit_across_their_documented_range(name):
    combos = _range_combos(name)
    assert combos
    for roles in combos:
        cfg = oet_gym.make_config(pattern=name, bead_counts=counts_for(roles))
        pattern = get_pattern(name)
        layout = pattern(cfg, _context(cfg), np.random.default_rng(0))
        assert_feasible(layout.goals, cfg)
        if layout.starts is not None:
            assert_feasible(layout.starts, cfg)


@pytest.mark.parametrize(
    ("name", "roles"),
    [
        ("crossing", (10, 10, 10)),
        ("crossing", (1,)),
        ("pinwheel", (8, 12)),
        ("pinwheel", (1, 1)),
        ("pinwheel", (8, 4)),
        ("lobule", (18, 6, 12)),
        ("lobule", (3,)),
        ("lobule", (3, 9)),
        ("vascular", (12, 12, 12)),
        ("vascular", (3, 3, 3)),
    ],
)
def test_range_limits_give_episodes(name, roles):
    cfg = oet_gym.make_config(pattern=name, bead_counts=counts_for(roles), backend="kinematic")
    env = oet_gym.parallel_env(config=cfg)
    for seed in range(3):
        _, infos = env.reset(seed=seed)
        assert_feasible(goal_cells(infos[env.agents[0]]["snapshot"]), cfg)


def _context(cfg):
    from oet_gym.patterns import PatternContext
    from oet_gym.task.occupancy import OccupancyModel

    table = resolve_safe_distances(cfg)
    occ = OccupancyModel(
        cfg.grid_shape,
        cfg.cell_um,
        table,
        np.array([b.radius_um for b in cfg.bead_types]),
        np.zeros((0, 2), dtype=np.int64),
    )
    return PatternContext(table, ~occ.static, occ.offsets)


@pytest.mark.parametrize(
    ("name", "counts", "problem"),
    [
        ("pinwheel", (6, 6, 6), "3 non-empty types, exactly 2"),
        ("pinwheel", (12, 0, 9), "9 large beads, at most 8 (2 per blade)"),
        ("pinwheel", (13, 0, 8), "13 small beads, at most 12 (3 per blade)"),
        ("pinwheel", (10, 0, 5), "the two counts differ by 5, at most 4 (the types alternate)"),
        ("crossing", (11, 1, 1), "11 beads of one type, at most 10"),
        ("lobule", (0, 0, 2), "2 cord beads (largest type), 3 to 18"),
        (
            "lobule",
            (10, 0, 3),
            "10 beads between the cords (smallest type), at most 12 and 3 per "
            "spoke (9 for 3 spokes)",
        ),
        ("lobule", (1, 7, 6), "7 beads lining the central vein (middle type), at most 6"),
        ("vascular", (2, 3, 3), "2 beads on the inner ring, 3 to 12"),
        ("vascular", (3, 3, 13), "13 beads on the outer ring, 3 to 12"),
    ],
)
def test_counts_outside_the_range_name_the_rule(name, counts, problem):
    names = [n for n in ("ps20", "ps15", "ps10") if counts[("ps10", "ps15", "ps20").index(n)]]
    expected = (
        f"pattern={name!r} does not support bead_counts={counts}: {problem} (non-empty types "
        f"by size: {names}); it supports {PATTERNS[name].counts}"
    )
    with pytest.raises(ValueError, match=f"^{re.escape(expected)}$"):
        oet_gym.make_config(pattern=name, bead_counts=counts)


def test_a_pattern_that_does_not_fit_says_so():
    cfg = oet_gym.make_config(pattern="vascular", bead_counts=(6, 6, 8), grid_shape=(16, 16))
    env = oet_gym.parallel_env(config=cfg, backend="kinematic")
    with pytest.raises(
        ValueError,
        match=r"^pattern 'vascular' does not fit with bead_counts=\(6, 6, 8\): it needs a radius "
        r"of at least \d+ µm around the centre, the 160×160 µm workspace has 80 µm; use fewer "
        r"beads or a larger grid$",
    ):
        env.reset(seed=0)


def test_existing_patterns_keep_their_layouts():
    """ring lays out what it did before the pattern library (random: test_determinism)."""
    cfg = oet_gym.make_config(bead_counts=(2, 2, 2), pattern="ring", backend="kinematic")
    _, infos = oet_gym.parallel_env(config=cfg).reset(seed=0)
    assert goal_cells(infos["ps10_0"]["snapshot"]).tolist() == [
        [16, 17],
        [16, 14],
        [19, 19],
        [12, 12],
        [25, 16],
        [6, 15],
    ]


# ---------------------------------------------------------------------- validation messages
CFG = oet_gym.make_config(bead_counts=(2, 0, 1))
TABLE = resolve_safe_distances(CFG)


@pytest.mark.parametrize(
    ("cells", "message"),
    [
        (
            [[10, 10], [10, 12], [20, 20]],
            "goal 0 (ps10) at (10, 10) and goal 1 (ps10) at (10, 12) are 20.0 µm apart, "
            "0.2 µm closer than r_s = 20.2 µm",
        ),
        (
            [[10, 10], [20, 10], [12, 11]],
            "goal 0 (ps10) at (10, 10) and goal 2 (ps20) at (12, 11) are 22.4 µm apart, "
            "3.7 µm closer than r_s = 26.1 µm",
        ),
        (
            [[10, 10], [20, 20], [0, 5]],
            "goal 2 (ps20) at (0, 5) is 5.0 µm from the wall, 5.0 µm closer than the bead's "
            "radius 10.0 µm",
        ),
        (
            [[10, 10], [32, 3], [20, 20]],
            "goal 1 (ps10) at (32, 3) is outside the 32x32 grid (rows 0-31, cols 0-31)",
        ),
        ([[10, 10], [20, 20]], "2 goals for 3 beads"),
    ],
)
def test_every_layout_rule_has_its_message(cells, message):
    with pytest.raises(ValueError, match=f"^{re.escape('pattern x: ' + message)}$"):
        validate_layout(np.array(cells), CFG, TABLE, source="pattern x")


def test_ps20_pair_message_matches_the_issue_example():
    cfg = oet_gym.make_config(bead_counts=(0, 0, 8), grid_shape=(40, 40))
    cells = np.array([[2, 2], [2, 10], [2, 18], [12, 30], [8, 2], [8, 10], [8, 18], [14, 31]])
    expected = (
        "pattern x: goal 3 (ps20) at (12, 30) and goal 7 (ps20) at (14, 31) are 22.4 µm apart, "
        "8.6 µm closer than r_s = 31.0 µm"
    )
    with pytest.raises(ValueError, match=f"^{re.escape(expected)}$"):
        validate_layout(cells, cfg, resolve_safe_distances(cfg), source="pattern x")


def test_a_goal_on_an_obstacle_is_rejected_before_the_episode(tmp_path):
    path = tmp_path / "p.json"
    cfg = oet_gym.make_config(bead_counts=(1, 0, 0))
    save_pattern_json(path, cfg, np.array([[5, 5]]))
    env = oet_gym.parallel_env(
        config=cfg, pattern=str(path), obstacle_cells=((5, 5),), backend="kinematic"
    )
    expected = (
        f"pattern file {str(path)!r}: goal 0 (ps10) at (5, 5) is on a cell blocked for its "
        "type (an obstacle)"
    )
    with pytest.raises(ValueError, match=f"^{re.escape(expected)}$"):
        env.reset(seed=0)


# ---------------------------------------------------------------------- files
@pytest.mark.parametrize("name", NAMED)
def test_json_round_trip(tmp_path, name):
    cfg = pattern_config(name)
    layout = get_pattern(name)(cfg, _context(cfg), np.random.default_rng(0))
    path = tmp_path / f"{name}.json"
    save_pattern_json(path, cfg, layout.goals, layout.starts, description=name)
    back = load_pattern(path, cfg)
    assert (back.goals == layout.goals).all()
    if layout.starts is None:
        assert back.starts is None
    else:
        assert back.starts is not None and (back.starts == layout.starts).all()
    data = json.loads(path.read_text())
    assert data["format"] == "oet-gym-pattern" and data["version"] == 1


@pytest.mark.parametrize("scale", [1, 4])
def test_png_round_trip(tmp_path, scale):
    cfg = pattern_config("vascular")
    layout = get_pattern("vascular")(cfg, _context(cfg), np.random.default_rng(0))
    path = tmp_path / "v.png"
    save_pattern_png(path, cfg, layout.goals, scale=scale)
    assert Image.open(path).size == (32 * scale, 32 * scale)
    back = load_pattern(path, cfg)
    for t in range(cfg.n_types):  # a PNG lists the goals of a type in row-major order
        mine = layout.goals[np.array(cfg.agent_types) == t].tolist()
        theirs = back.goals[np.array(cfg.agent_types) == t].tolist()
        assert sorted(map(tuple, mine)) == list(map(tuple, theirs))


def test_file_patterns_drive_episodes(tmp_path):
    cfg = oet_gym.make_config(bead_counts=(2, 0, 1), backend="kinematic")
    goals = np.array([[5, 5], [5, 25], [25, 16]])
    starts = np.array([[25, 5], [25, 25], [5, 16]])
    path = tmp_path / "p.json"
    save_pattern_json(path, cfg, goals, starts)
    env = oet_gym.parallel_env(config=cfg, pattern=path)  # a Path works too
    assert env.config.pattern == str(path)
    _, infos = env.reset(seed=3)
    snap = infos["ps10_0"]["snapshot"]
    assert np.asarray(snap.cells).tolist() == starts.tolist()
    assert goal_cells(snap).tolist() == goals.tolist()
    png = tmp_path / "p.png"
    save_pattern_png(png, cfg, goals, scale=2)
    env = oet_gym.parallel_env(config=cfg, pattern=str(png))
    _, infos = env.reset(seed=3)
    assert goal_cells(infos["ps10_0"]["snapshot"]).tolist() == goals.tolist()
    assert oet_gym.make_config(env.config.to_dict()) == env.config


def _json(tmp_path: Path, data: object, name: str = "p.json") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


GOOD = {"format": "oet-gym-pattern", "version": 1, "goals": {"ps10": [[5, 5]]}}


@pytest.mark.parametrize(
    ("data", "problem"),
    [
        (
            "{not json",
            "is not valid JSON (line 1, column 2: Expecting property name enclosed in "
            "double quotes)",
        ),
        ([1, 2], "must hold a JSON object, not list"),
        ({**GOOD, "format": "other"}, "'format' must be 'oet-gym-pattern', got 'other'"),
        (
            {**GOOD, "version": 2},
            "schema version 2 is not supported (this oet-gym reads version 1)",
        ),
        (
            {**GOOD, "colour": 1},
            "unknown key(s) ['colour']: allowed ['description', 'format', "
            "'goals', 'grid_shape', 'starts', 'version']",
        ),
        ({k: v for k, v in GOOD.items() if k != "goals"}, "the required key 'goals' is missing"),
        (
            {**GOOD, "goals": {"ps30": [[5, 5]]}},
            "unknown bead type 'ps30' in 'goals': the config's types are ['ps10', 'ps15', 'ps20']",
        ),
        (
            {**GOOD, "goals": {"ps10": [[5, 5.5]]}},
            "goals['ps10'][0] = [5, 5.5] is not a [row, col] pair of integers",
        ),
        ({**GOOD, "goals": [[5, 5]]}, "'goals' must map bead type names to lists of [row, col]"),
        (
            {**GOOD, "grid_shape": [16, 16]},
            "'grid_shape' is [16, 16], the config's grid_shape is [32, 32]",
        ),
        (
            {**GOOD, "goals": {"ps10": [[5, 5], [9, 9]]}},
            "has 2 goals of type ps10, the config has bead_counts[ps10] = 1",
        ),
        (
            {**GOOD, "starts": {"ps10": [[0, 40]]}},
            "start 0 (ps10) at (0, 40) is outside the 32x32 grid (rows 0-31, cols 0-31)",
        ),
    ],
)
def test_bad_json_files_name_the_file_and_the_problem(tmp_path, data, problem):
    path = _json(tmp_path, data)
    expected = f"pattern file {str(path)!r}: {problem}"
    with pytest.raises(ValueError, match=f"^{re.escape(expected)}$"):
        oet_gym.make_config(bead_counts=(1, 0, 0), pattern=str(path))


def test_wall_rule_at_exactly_the_radius_is_allowed(tmp_path):
    cfg = oet_gym.make_config(bead_counts=(1, 0, 0))
    data = {**GOOD, "goals": {"ps10": [[0, 0]]}}  # centre 5 µm from both walls = the radius
    assert load_pattern(_json(tmp_path, data), cfg).goals.tolist() == [[0, 0]]


def test_a_missing_file_is_named(tmp_path):
    path = tmp_path / "nope.png"
    with pytest.raises(
        ValueError, match=f"^pattern file {re.escape(repr(str(path)))}: no such file$"
    ):
        oet_gym.make_config(pattern=str(path))


def _png(tmp_path: Path, img: np.ndarray, name: str = "p.png") -> Path:
    path = tmp_path / name
    Image.fromarray(img).save(path)
    return path


@pytest.mark.parametrize(
    ("edit", "problem"),
    [
        (
            lambda a: a.__setitem__((3, 7), (128, 128, 128)),
            "pixel (x=7, y=3) has colour #808080, which is no bead colour (ps10 #ff0000, ps15 "
            "#00ff00, ps20 #0000ff) and no background (white, black or transparent)",
        ),
        (
            lambda a: a.__setitem__((3, 7), TYPE_COLOURS[3]),
            "pixel (x=7, y=3) has colour #ffff00, which is no bead colour (ps10 #ff0000, ps15 "
            "#00ff00, ps20 #0000ff) and no background (white, black or transparent)",
        ),
        (
            lambda a: a.__setitem__((20, 20), TYPE_COLOURS[0]),
            "has 2 goals of type ps10, the config has bead_counts[ps10] = 1",
        ),
    ],
)
def test_bad_png_files_name_the_file_and_the_problem(tmp_path, edit, problem):
    img = np.full((32, 32, 3), 255, dtype=np.uint8)
    img[5, 5] = TYPE_COLOURS[0]
    edit(img)
    path = _png(tmp_path, img)
    expected = f"pattern file {str(path)!r}: {problem}"
    with pytest.raises(ValueError, match=f"^{re.escape(expected)}$"):
        oet_gym.make_config(bead_counts=(1, 0, 0), pattern=str(path))


def test_png_size_blocks_and_content_are_checked(tmp_path):
    cfg = oet_gym.make_config(bead_counts=(1, 0, 0))
    path = _png(tmp_path, np.full((30, 32, 3), 255, dtype=np.uint8))
    with pytest.raises(
        ValueError,
        match=r"is 32x30 pixels; the 32x32 grid needs 32x32 \(one "
        "pixel per cell\\) or an integer multiple$",
    ):
        load_pattern(path, cfg)
    img = pattern_image(cfg, np.array([[5, 5]]), scale=2)
    img[11, 11] = 255  # one pixel of cell (5, 5) white
    with pytest.raises(
        ValueError,
        match=r"the 2x2 pixel block of cell \(5, 5\) is not one "
        "colour$",
    ):
        load_pattern(_png(tmp_path, img), cfg)
    not_png = tmp_path / "text.png"
    not_png.write_text("hello")
    with pytest.raises(
        ValueError,
        match=f"^pattern file {re.escape(repr(str(not_png)))}: is not a readable PNG image",
    ):
        load_pattern(not_png, cfg)
    rgba = np.zeros((32, 32, 4), dtype=np.uint8)  # transparent background
    rgba[5, 5] = (*TYPE_COLOURS[0], 255)
    assert load_pattern(_png(tmp_path, rgba), cfg).goals.tolist() == [[5, 5]]


def test_config_names_an_unknown_pattern():
    with pytest.raises(
        ValueError,
        match=r"^pattern='nope' is invalid: allowed one of \['crossing'"
        r", 'lobule', 'pinwheel', 'random', 'ring', 'vascular'\] or a \.json/\.png "
        r"file path$",
    ):
        oet_gym.make_config(pattern="nope")


def test_preview_is_an_rgb_image():
    img = preview("pinwheel", scale=2)
    assert img.dtype == np.uint8 and img.shape == (64, 64, 3)
    cfg = pattern_config("pinwheel")
    assert (img[::2, ::2] == TYPE_COLOURS[2]).all(axis=-1).sum() == 8
    assert (img[::2, ::2] == TYPE_COLOURS[0]).all(axis=-1).sum() == 12
    assert preview("random", cfg, seed=1).shape == (256, 256, 3)
