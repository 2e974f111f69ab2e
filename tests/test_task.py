"""The task on small worlds drawn as text, with expected positions worked out by hand.

Legend of the drawings (one character per cell, spaces ignored):
``A``/``B``/``C`` a bead of type ps10 / ps15 / ps20 (numbered per type in reading order),
``a``/``b``/``c`` a goal of that type (goal j of a type belongs to bead j of that type,
``goal_assignment="off"`` unless a test says otherwise), ``#`` an obstacle cell, ``.`` free.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import oet_gym
from oet_gym.actions import ACTION_DELTAS, Action
from oet_gym.task.occupancy import project_to_patch
from oet_gym.task.snapshot import ACTIVE, ARRIVED, COLLIDED, ESCAPED

CELL = 10.0
TYPES = (
    {"name": "ps10", "diameter_um": 10.0},
    {"name": "ps15", "diameter_um": 15.0},
    {"name": "ps20", "diameter_um": 20.0},
)
#: Explicit safe distances in µm, chosen as round multiples of half a cell.
R_S = ((20.0, 25.0, 30.0), (25.0, 30.0, 35.0), (30.0, 35.0, 40.0))
REWARDS = {"step_cost": 0.25, "progress": 2.0, "arrival": 10.0, "failure": -5.0}


def parse(text: str):
    """Parse a drawing into (grid_shape, beads, goals, obstacles).

    beads / goals: per type index, a list of (row, col) in reading order.
    """
    rows = [line.replace(" ", "") for line in text.strip("\n").splitlines()]
    rows = [r for r in rows if r]
    width = len(rows[0])
    assert all(len(r) == width for r in rows), "ragged drawing"
    beads: dict[int, list[tuple[int, int]]] = {}
    goals: dict[int, list[tuple[int, int]]] = {}
    obstacles = []
    for r, line in enumerate(rows):
        for c, ch in enumerate(line):
            if ch.isupper():
                beads.setdefault(ord(ch) - ord("A"), []).append((r, c))
            elif ch.islower():
                goals.setdefault(ord(ch) - ord("a"), []).append((r, c))
            elif ch == "#":
                obstacles.append((r, c))
            else:
                assert ch == ".", f"unknown map character {ch!r}"
    return (len(rows), width), beads, goals, obstacles


def centre(cell):
    r, c = cell
    return ((c + 0.5) * CELL, (r + 0.5) * CELL)


def world(text: str, **overrides):
    """A kinematic parallel env of the drawn world (reset with seed 0).

    Returns ``(env, obs, infos, ids)`` where ``ids[(type, j)]`` is the agent id of bead j of
    the type.
    """
    shape, beads, goals, obstacles = parse(text)
    n_types = max([*beads, *goals]) + 1
    counts = tuple(len(beads.get(t, [])) for t in range(n_types))
    for t in range(n_types):
        assert len(goals.get(t, [])) == counts[t], f"type {t}: need one goal per bead"
    starts = tuple(centre(p) for t in range(n_types) for p in beads.get(t, []))
    ends = tuple(centre(p) for t in range(n_types) for p in goals.get(t, []))
    kwargs = dict(
        backend="kinematic",
        bead_types=TYPES[:n_types],
        bead_counts=counts,
        grid_shape=shape,
        cell_um=CELL,
        safe_distances=tuple(row[:n_types] for row in R_S[:n_types]),
        starts_um=starts,
        goals_um=ends,
        obstacle_cells=tuple(obstacles),
        goal_assignment="off",
        rewards=REWARDS,
        max_steps=50,
    )
    kwargs.update(overrides)
    env = oet_gym.parallel_env(**kwargs)
    obs, infos = env.reset(seed=0)
    ids = {}
    for t in range(n_types):
        for j in range(counts[t]):
            ids[(t, j)] = f"{TYPES[t]['name']}_{j}"
    return env, obs, infos, ids


def snap(infos):
    return next(iter(infos.values()))["snapshot"]


def cell_of(infos_or_snap, agent):
    s = infos_or_snap if isinstance(infos_or_snap, oet_gym.TaskSnapshot) else snap(infos_or_snap)
    return tuple(s.cells[s.index(agent)].tolist())


def stop_all(env, **actions):
    """All agents STOP except the ones given (keyword = agent id)."""
    out = {a: int(Action.STOP) for a in env.agents}
    out.update({k: int(v) for k, v in actions.items()})
    return out


# ---------------------------------------------------------------- brute-force expectations
def expected_occupancy(s: oet_gym.TaskSnapshot, i: int) -> np.ndarray:
    """Agent i's occupancy channel, by brute force from the snapshot.

    A patch cell is occupied when it is outside the workspace, a static obstacle, too close
    to the chamber wall for the bead, strictly inside a free disc (impurity or failed bead)
    grown by the bead's radius, or its centre is closer than r_s[t_i][t_j] to the trap of
    another present (active or arrived) bead j.
    """
    h, w = s.grid_shape
    ti = int(s.agent_types[i])
    radius = float(s.bead_radii[ti])
    r0, c0 = s.cells[i]
    obstacles = {tuple(o) for o in s.obstacle_cells.tolist()}
    out = np.zeros((h, w), dtype=bool)
    for pr in range(h):
        for pc in range(w):
            r, c = r0 + pr - h // 2, c0 + pc - w // 2
            if not (0 <= r < h and 0 <= c < w):
                out[pr, pc] = True
                continue
            y, x = (r + 0.5) * s.cell_um, (c + 0.5) * s.cell_um
            if (r, c) in obstacles or min(x, y, w * s.cell_um - x, h * s.cell_um - y) < radius:
                out[pr, pc] = True
                continue
            ri = radius
            if any(math.hypot(x - dx, y - dy) < dr + ri for dx, dy, dr in s.debris):
                out[pr, pc] = True
                continue
            for j in range(s.n_agents):
                if j == i or s.status[j] not in (ACTIVE, ARRIVED):
                    continue
                tx, ty = s.trap_positions_um[j]
                if math.hypot(x - tx, y - ty) < s.safe_distances[ti, s.agent_types[j]]:
                    out[pr, pc] = True
                    break
    return out


def expected_mask(s: oet_gym.TaskSnapshot, i: int) -> np.ndarray:
    """Move allowed iff its target is in the grid and free in the own occupancy map."""
    h, w = s.grid_shape
    occ = expected_occupancy(s, i)
    mask = np.zeros(9, dtype=np.int8)
    for a, (dr, dc) in enumerate(ACTION_DELTAS.tolist()):
        r, c = s.cells[i][0] + dr, s.cells[i][1] + dc
        inside = 0 <= r < h and 0 <= c < w
        mask[a] = int(inside and not occ[h // 2 + dr, w // 2 + dc])
    mask[0] = 1
    return mask


# ---------------------------------------------------------------- moves
MOVE_WORLD = """
. . . . . . .
. . . . . . .
. . . . . . .
. . . A . . .
. . . . . . .
. . . . . . .
. . . . . . a
"""


@pytest.mark.parametrize("action", list(Action))
def test_action_moves_trap_one_cell_in_documented_direction(action):
    env, obs, infos, ids = world(MOVE_WORLD)
    a = ids[(0, 0)]
    assert cell_of(infos, a) == (3, 3)
    expected = {
        Action.STOP: (3, 3),
        Action.UP: (2, 3),
        Action.DOWN: (4, 3),
        Action.LEFT: (3, 2),
        Action.RIGHT: (3, 4),
        Action.UP_LEFT: (2, 2),
        Action.UP_RIGHT: (2, 4),
        Action.DOWN_LEFT: (4, 2),
        Action.DOWN_RIGHT: (4, 4),
    }[action]
    obs, _rew, term, trunc, infos = env.step({a: int(action)})
    s = snap(infos)
    assert cell_of(s, a) == expected
    np.testing.assert_allclose(s.trap_positions_um[0], centre(expected))
    np.testing.assert_allclose(s.bead_positions_um[0], centre(expected))  # ideal following
    np.testing.assert_array_equal(obs[a]["position"], np.array(expected, dtype=np.float32))
    assert infos[a]["event"] == "none" and not infos[a]["invalid_action"]
    assert not term[a] and not trunc[a] and env.agents == [a]


def test_all_beads_move_at_once():
    env, _, _, ids = world("""
        . . . . . . . . .
        . A . . . . . A .
        . . . . . . . . .
        . . . . . . . . .
        . . . . a . a . .
    """)
    a0, a1 = ids[(0, 0)], ids[(0, 1)]
    _, _, _, _, infos = env.step({a0: Action.DOWN_RIGHT, a1: Action.LEFT})
    assert cell_of(infos, a0) == (2, 2) and cell_of(infos, a1) == (1, 6)
    _, _, _, _, infos = env.step({a0: Action.RIGHT})  # a1 missing from the dict: it stops
    assert cell_of(infos, a0) == (2, 3) and cell_of(infos, a1) == (1, 6)


CORNER_WORLD = """
A . . . . .
. . . . . .
. . . . . .
. . . . . .
. . . . . .
. . . . . a
"""


@pytest.mark.parametrize(
    ("action", "expected", "invalid"),
    [
        (Action.UP, (0, 0), True),
        (Action.LEFT, (0, 0), True),
        (Action.UP_LEFT, (0, 0), True),
        (Action.UP_RIGHT, (0, 0), True),
        (Action.DOWN_LEFT, (0, 0), True),
        (Action.RIGHT, (0, 1), False),
        (Action.DOWN, (1, 0), False),
        (Action.DOWN_RIGHT, (1, 1), False),
        (Action.STOP, (0, 0), False),
    ],
)
def test_move_off_the_grid_holds_the_trap_and_is_flagged(action, expected, invalid):
    env, _, _, ids = world(CORNER_WORLD)
    a = ids[(0, 0)]
    _, _rew, term, _, infos = env.step({a: int(action)})
    assert cell_of(infos, a) == expected
    assert infos[a]["invalid_action"] is invalid
    assert infos[a]["event"] == "none" and not term[a] and a in env.agents


def test_move_off_the_far_corner_is_held_too():
    env, _, _, ids = world("""
        a . . . .
        . . . . .
        . . . . .
        . . . . A
    """)
    a = ids[(0, 0)]
    for action in (Action.DOWN, Action.RIGHT, Action.DOWN_RIGHT, Action.UP_RIGHT, Action.DOWN_LEFT):
        _, _, _, _, infos = env.step({a: int(action)})
        assert cell_of(infos, a) == (3, 4) and infos[a]["invalid_action"], action
    _, _, _, _, infos = env.step({a: int(Action.UP_LEFT)})
    assert cell_of(infos, a) == (2, 3) and not infos[a]["invalid_action"]


def test_large_bead_may_not_touch_the_wall():
    """A ps20 (radius 10 µm) trap on row 0 would put its centre 5 µm from the wall: held."""
    env, obs, infos, ids = world("""
        . . . . . .
        . . C . . .
        . . . . . .
        . . . . . .
        . . . . c .
        . . . . . .
    """)
    a = ids[(2, 0)]
    assert obs[a]["action_mask"][Action.UP] == 0
    _, _, _, _, infos = env.step({a: int(Action.UP)})
    assert cell_of(infos, a) == (1, 2) and infos[a]["invalid_action"]
    assert infos[a]["event"] == "none"


def test_moving_onto_an_obstacle_is_a_collision():
    env, obs, _, ids = world("""
        . . . . . .
        . A # . . .
        . . . . . .
        . . . . a .
    """)
    a = ids[(0, 0)]
    assert obs[a]["action_mask"][Action.RIGHT] == 0
    _, _rew, term, trunc, infos = env.step({a: int(Action.RIGHT)})
    assert infos[a]["event"] == "collision" and term[a] and not trunc[a]
    assert env.agents == []
    assert snap(infos).status[0] == COLLIDED


# ---------------------------------------------------------------- conflicts
CONFLICT_WORLD = """
. . . . . . . . . .
. . . . . . . . . .
. . A . . C . . . .
. . . . . . . . . .
. . . . . . . . b .
. . . . . . . . . .
. . . . . . . . . .
. . . . . c . . B .
. a . . . . . . . .
. . . . . . . . . .
"""


def test_traps_closer_than_safe_distance_weaker_escapes_stronger_collides():
    # ps10 at (2,2), ps20 at (2,5): 30 µm apart = r_s, allowed (strict <). One step right → 20 µm.
    env, _, _, ids = world(CONFLICT_WORLD)
    small, big, bystander = ids[(0, 0)], ids[(2, 0)], ids[(1, 0)]
    _, rew, term, trunc, infos = env.step({small: int(Action.RIGHT)})
    assert infos[small]["event"] == "escape"
    assert infos[big]["event"] == "collision"
    assert term[small] and term[big] and not trunc[small] and not trunc[big]
    assert infos[bystander]["event"] == "none" and not term[bystander]
    assert env.agents == [bystander]
    s = snap(infos)
    assert s.status[s.index(small)] == ESCAPED and s.status[s.index(big)] == COLLIDED
    # both paid the failure on top of the step cost and progress (goals: small (8,1), big (7,5))
    d_small = math.hypot(6, 1) - math.hypot(6, 2)
    assert rew[small] == pytest.approx(-0.25 + 2.0 * d_small - 5.0)
    assert rew[big] == pytest.approx(-0.25 - 5.0)


def test_exactly_at_the_safe_distance_is_no_conflict():
    env, _, _, ids = world(CONFLICT_WORLD)
    small, big = ids[(0, 0)], ids[(2, 0)]
    # big moves right: 40 µm; then small moves right twice: 30 µm = r_s, still allowed
    _, _, _, _, infos = env.step({big: int(Action.RIGHT)})
    _, _, _, _, infos = env.step({small: int(Action.RIGHT)})
    assert infos[small]["event"] == "none" and infos[big]["event"] == "none"
    assert len(env.agents) == 3
    _, _, _, _, infos = env.step({small: int(Action.RIGHT)})
    assert infos[small]["event"] == "escape" and infos[big]["event"] == "collision"


def test_the_weaker_trap_escapes_even_when_it_holds_the_bigger_bead():
    """Escape is decided by trap force, not by size: make the ps20 trap very weak."""
    types = (TYPES[0], TYPES[1], {"name": "ps20", "diameter_um": 20.0, "force_scale": 0.1})
    env, _, _, ids = world(CONFLICT_WORLD, bead_types=types)
    small, big = ids[(0, 0)], ids[(2, 0)]
    _, _, _, _, infos = env.step({small: int(Action.RIGHT)})
    assert infos[small]["event"] == "collision"
    assert infos[big]["event"] == "escape"


def test_equal_types_both_escape():
    env, _, _, ids = world("""
        . . . . . . . .
        . A . . A . . .
        . . . . . . . .
        . . . . . . . .
        a . . . . . . a
    """)
    a0, a1 = ids[(0, 0)], ids[(0, 1)]
    _, _rew, term, _, infos = env.step({a0: int(Action.RIGHT), a1: int(Action.LEFT)})  # 30 → 10 µm
    assert infos[a0]["event"] == infos[a1]["event"] == "escape"
    assert term[a0] and term[a1] and env.agents == []


def test_two_moves_that_do_not_conflict_leave_both_active():
    env, _, _, ids = world("""
        . . . . . . . .
        . A . . . A . .
        . . . . . . . .
        . . . . . . . .
        a . . . . . . a
    """)
    a0, a1 = ids[(0, 0)], ids[(0, 1)]
    _, _, _term, _, infos = env.step({a0: int(Action.RIGHT), a1: int(Action.LEFT)})  # 40 → 20 µm
    assert infos[a0]["event"] == infos[a1]["event"] == "none"
    assert env.agents == [a0, a1]


# ---------------------------------------------------------------- arrival
ARRIVAL_WORLD = """
. . . . . . . . . .
. . . . . . . . . .
. . A a . . . . . .
. . . . . . . . . .
. . . . . . . . . .
. . . . . . . . . .
. . . . . . . . . .
. . . . . . . A . .
. . . . . . . . . a
. . . . . . . . . .
"""


def test_arrival_terminates_and_pays_the_bonus():
    env, _, _, ids = world(ARRIVAL_WORLD)
    a, other = ids[(0, 0)], ids[(0, 1)]
    _, rew, term, trunc, infos = env.step({a: int(Action.RIGHT)})
    assert infos[a]["event"] == "arrived"
    assert term[a] and not trunc[a]
    assert rew[a] == pytest.approx(-0.25 + 2.0 * 1.0 + 10.0)
    assert rew[other] == pytest.approx(-0.25)
    assert env.agents == [other]
    s = snap(infos)
    assert s.status[s.index(a)] == ARRIVED
    assert tuple(s.goals[s.index(a)].tolist()) == (2, 3)


def test_arrived_bead_stays_as_a_fixed_obstacle():
    env, _, _, ids = world(ARRIVAL_WORLD)
    a, other = ids[(0, 0)], ids[(0, 1)]
    env.step({a: int(Action.RIGHT)})
    # an action for the arrived agent is ignored; it stays on its goal
    obs, _, _, _, infos = env.step({a: int(Action.DOWN), other: int(Action.STOP)})
    s = snap(infos)
    assert cell_of(s, a) == (2, 3) and s.status[s.index(a)] == ARRIVED
    assert a not in infos and a not in obs
    # its footprint (r_s = 20 µm around (2,3)) is in the other agent's occupancy map
    i = s.index(other)
    occ = obs[other]["maps"][2].astype(bool)
    np.testing.assert_array_equal(occ, expected_occupancy(s, i))
    h, w = s.grid_shape
    pr, pc = (2 - 7) + h // 2, (3 - 7) + w // 2  # (2,3) seen from (7,7)
    assert occ[pr, pc] and occ[pr + 1, pc] and occ[pr, pc + 1]
    assert not occ[pr + 2, pc]  # 20 µm away: free (strict <)


def test_walking_into_an_arrived_bead_fails_only_the_walker():
    env, _, _, ids = world("""
        . . . . . . . .
        . A a . . . . .
        . . . . . . . .
        . . . . . . . .
        . . . . . . . .
        . . . . A . . .
        . . . . . . . .
        . . . . . . . a
    """)
    a, b = ids[(0, 0)], ids[(0, 1)]
    env.step({a: int(Action.RIGHT)})  # a arrives at (1,2)
    for action in (Action.UP_LEFT, Action.UP_LEFT):  # b: (5,4) → (3,2), 20 µm from a: fine
        _, _, _, _, infos = env.step({b: int(action)})
        assert infos[b]["event"] == "none"
    _, _rew, term, _, infos = env.step({b: int(Action.UP)})  # (2,2): 10 µm from a
    assert infos[b]["event"] == "escape" and term[b]
    s = snap(infos)
    assert s.status[s.index(a)] == ARRIVED
    assert env.agents == []


# ---------------------------------------------------------------- rewards
REWARD_WORLD = """
. . . . . . . . . .
. . . . . . . . . .
. . A . . . a . . .
. . . . . . . . . .
. . . . . . . . . .
. . . . . . . . . .
. . . . . . . . . .
. . . . . . . . . .
. . . . . . . . . .
. . . . . . . . . .
"""


@pytest.mark.parametrize(
    ("action", "gain"),
    [
        (Action.RIGHT, 1.0),  # 4 → 3 cells
        (Action.LEFT, -1.0),  # 4 → 5
        (Action.STOP, 0.0),
        (Action.UP, 4.0 - math.hypot(1, 4)),  # off the line: 4 → √17
        (Action.DOWN_RIGHT, 4.0 - math.hypot(1, 3)),
        (Action.UP_LEFT, 4.0 - math.hypot(1, 5)),
    ],
)
def test_reward_is_minus_step_cost_plus_progress_times_distance_gained(action, gain):
    env, _, _, ids = world(REWARD_WORLD)
    a = ids[(0, 0)]
    _, rew, _, _, _ = env.step({a: int(action)})
    assert rew[a] == pytest.approx(-0.25 + 2.0 * gain)


def test_diagonal_progress_counts_euclidean_cells():
    env, _, _, ids = world("""
        . . . . . . . .
        . A . . . . . .
        . . . . . . . .
        . . . . . . . .
        . . . . a . . .
        . . . . . . . .
    """)
    a = ids[(0, 0)]
    _, rew, _, _, _ = env.step({a: int(Action.DOWN_RIGHT)})  # 3√2 → 2√2
    assert rew[a] == pytest.approx(-0.25 + 2.0 * math.sqrt(2))


def test_held_move_pays_only_the_step_cost():
    env, _, _, ids = world(CORNER_WORLD)
    a = ids[(0, 0)]
    _, rew, _, _, infos = env.step({a: int(Action.UP)})
    assert infos[a]["invalid_action"]
    assert rew[a] == pytest.approx(-0.25)


def test_default_reward_weights():
    env, _, _, ids = world(REWARD_WORLD, rewards={})
    a = ids[(0, 0)]
    _, rew, _, _, _ = env.step({a: int(Action.RIGHT)})
    assert rew[a] == pytest.approx(-0.01 + 0.1)


# ---------------------------------------------------------------- observations
OBS_WORLD = """
. . . . . . . . . . . . . .
. c . . . . . . . . . . a .
. . . . . . . . . . . . . .
. . . . . . . . . . . . . .
. . . . A . . . C . . . . .
. . . . . . . . . . . . . .
. . . . . . # . . . . . . .
. . . . . . . . . . . . . .
. . . . . . . B . . . . . .
. . . . A . . . . . . . . .
. . . . . . . . . . . . . .
. . . . . . . . . . . . . .
. a . . . . . . . . . . b .
. . . . . . . . . . . . . .
"""


def test_occupancy_channel_matches_brute_force_footprints():
    env, obs, infos, _ = world(OBS_WORLD)
    s = snap(infos)
    for a in env.agents:
        i = s.index(a)
        got = obs[a]["maps"][2]
        assert got.dtype == np.float32 and set(np.unique(got)) <= {0.0, 1.0}
        np.testing.assert_array_equal(got.astype(bool), expected_occupancy(s, i), err_msg=a)


def seen(s, agent, cell):
    """Patch index at which ``agent`` sees world ``cell``."""
    h, w = s.grid_shape
    r0, c0 = s.cells[s.index(agent)]
    return (cell[0] - r0 + h // 2, cell[1] - c0 + w // 2)


def test_footprint_is_per_type_pair():
    """The ps20 trap at (4,8) blocks (1,8), 30 µm away, for ps15 (r_s 35), not ps10 (r_s 30)."""
    _env, obs, infos, ids = world(OBS_WORLD)
    s = snap(infos)
    small, mid = ids[(0, 0)], ids[(1, 0)]
    occ_small, occ_mid = obs[small]["maps"][2], obs[mid]["maps"][2]
    assert occ_small[seen(s, small, (1, 8))] == 0
    assert occ_mid[seen(s, mid, (1, 8))] == 1
    assert occ_small[seen(s, small, (4, 6))] == 1  # 20 µm from the ps20 trap
    assert occ_small[seen(s, small, (4, 5))] == 0  # exactly 30 µm: free (strict <)
    assert occ_small[seen(s, small, (3, 6))] == 1  # 22.4 µm
    assert occ_small[seen(s, small, (6, 6))] == 1 and occ_mid[seen(s, mid, (6, 6))] == 1  # obstacle
    # the wall margin (5 µm from the wall) blocks ps15 (radius 7.5) but not ps10 (radius 5)
    assert occ_small[seen(s, small, (0, 4))] == 0
    assert occ_mid[seen(s, mid, (13, 7))] == 1


def test_own_footprint_is_not_in_own_map_and_position_is_the_centre():
    _env, obs, _infos, ids = world("""
        . . . . . . . . .
        . . . . . . . . .
        . . . . . . . . .
        . . . . . . . . .
        . . . . C . . . .
        . . . . . . . . .
        . . . . . . . . .
        . . . . . . . c .
        . . . . . . . . .
    """)
    a = ids[(2, 0)]
    maps = obs[a]["maps"]
    # the only bead: nothing occupied within the workspace except the wall margin (row/col 0, 8)
    h, w = 9, 9
    occ = maps[2]
    assert occ[h // 2, w // 2] == 0
    assert not occ[1:-1, 1:-1].any()
    # agent at (4,4) = patch centre, so the patch is the workspace: ps20 (radius 10 µm) may not
    # stand on the border cells, whose centres are 5 µm from the wall
    assert occ[0].all() and occ[-1].all() and occ[:, 0].all() and occ[:, -1].all()
    pos = maps[0]
    assert pos[h // 2, w // 2] == 1 and pos.sum() == 1


def test_position_channel_is_one_hot_at_the_patch_centre_everywhere():
    env = oet_gym.parallel_env(
        backend="kinematic",
        safe_distances=R_S,
        bead_counts=(3, 2, 2),
        grid_shape=(12, 15),
        max_steps=20,
    )
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        for a, o in obs.items():
            pos = o["maps"][0]
            assert pos.shape == (12, 15)
            assert pos[6, 7] == 1 and pos.sum() == 1, a


def test_occupancy_matches_brute_force_on_random_layouts():
    env = oet_gym.parallel_env(
        backend="kinematic",
        safe_distances=R_S,
        bead_counts=(3, 3, 2),
        grid_shape=(14, 13),
        max_steps=20,
        obstacle_cells=((3, 3), (7, 8), (10, 2)),
    )
    rng = np.random.default_rng(1)
    for seed in range(4):
        obs, infos = env.reset(seed=seed)
        for _ in range(5):
            s = snap(infos)
            for a in env.agents:
                i = s.index(a)
                got = obs[a]["maps"][2].astype(bool)
                np.testing.assert_array_equal(got, expected_occupancy(s, i), err_msg=a)
                np.testing.assert_array_equal(obs[a]["action_mask"], expected_mask(s, i), err_msg=a)
            acts = {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in env.agents}
            obs, _, _, _, infos = env.step(acts)
            if not env.agents:
                break


EDGE_WORLD = """
. . . . A . . .
. . . . . . . .
. . . . . . . .
. . . . . . . .
. . . . . . . .
. . . . . . . .
. . . . . . . .
. . . . a . . .
"""


def test_padding_is_occupied_even_inside_the_own_footprint():
    """Regression: the own footprint was once subtracted from the padding too (mask allowed UP)."""
    _env, obs, _infos, ids = world(EDGE_WORLD)
    a = ids[(0, 0)]
    occ = obs[a]["maps"][2]
    h, _w = 8, 8
    # agent at (0,4): patch rows < h//2 are above the workspace
    assert occ[: h // 2].all()
    assert obs[a]["action_mask"][Action.UP] == 0


def test_padding_outside_own_footprint_is_occupied():
    _env, obs, _infos, ids = world(EDGE_WORLD)
    a = ids[(0, 0)]
    occ = obs[a]["maps"][2]
    h, w = 8, 8
    # agent at (0,4): patch rows 0..3 lie above the workspace; the own footprint (r_s 20 µm)
    # reaches only patch row 3, so rows 0..2 and the rest of row 3 must be 1
    assert occ[: h // 2 - 1].all()
    assert occ[h // 2 - 1, : w // 2 - 1].all() and occ[h // 2 - 1, w // 2 + 2 :].all()


def test_action_mask_equals_brute_force_at_the_edge():
    _env, obs, infos, ids = world(EDGE_WORLD)
    a = ids[(0, 0)]
    s = snap(infos)
    np.testing.assert_array_equal(obs[a]["action_mask"], expected_mask(s, s.index(a)))


def test_action_mask_equals_brute_force_and_infos():
    env, obs, infos, _ = world(OBS_WORLD)
    rng = np.random.default_rng(0)
    for _ in range(6):
        s = snap(infos)
        for a in env.agents:
            i = s.index(a)
            m = obs[a]["action_mask"]
            assert m.shape == (9,) and m[0] == 1
            np.testing.assert_array_equal(m, infos[a]["action_mask"])
            np.testing.assert_array_equal(m, expected_mask(s, i), err_msg=a)
        acts = {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in env.agents}
        # move one agent at a time so that masked moves never conflict
        first = env.agents[0]
        obs, _, _, _, infos = env.step(stop_all(env, **{first: acts[first]}))
        assert infos[first]["event"] == "none"


def test_mask_blocks_moves_into_another_beads_footprint():
    _env, obs, _, ids = world("""
        . . . . . . . .
        . . . . . . . .
        . . A . A . . .
        . . . . . . . .
        . . . . . . . .
        . . . . . . . .
        a . . . . . . a
    """)
    # 20 µm apart; moving right (10 µm) is masked, left/up/down are not
    m = obs[ids[(0, 0)]]["action_mask"]
    assert m[Action.RIGHT] == 0 and m[Action.UP_RIGHT] == 0 and m[Action.DOWN_RIGHT] == 0
    assert m[Action.LEFT] == 1 and m[Action.UP] == 1 and m[Action.DOWN] == 1 and m[Action.STOP] == 1


def test_masked_single_moves_never_fail_on_random_layouts():
    """One bead at a time takes a random allowed move: it never fails and is never held."""
    env = oet_gym.parallel_env(
        backend="kinematic",
        safe_distances=R_S,
        bead_counts=(2, 2, 2),
        grid_shape=(14, 14),
        max_steps=60,
        obstacle_cells=((6, 6), (6, 7)),
    )
    rng = np.random.default_rng(3)
    obs, infos = env.reset(seed=3)
    for _ in range(40):
        a = env.agents[int(rng.integers(len(env.agents)))]
        choice = int(rng.choice(np.flatnonzero(obs[a]["action_mask"])))
        obs, _, _, _, infos = env.step(stop_all(env, **{a: choice}))
        assert infos[a]["event"] in ("none", "arrived") and not infos[a]["invalid_action"]
        if not env.agents:
            break


# ---------------------------------------------------------------- goal channel
def goal_of(maps):
    cells = np.argwhere(maps[1] == 1)
    assert len(cells) == 1 and maps[1].sum() == 1
    return tuple(cells[0].tolist())


def test_goal_inside_the_patch_is_drawn_at_its_offset():
    _env, obs, _, ids = world(REWARD_WORLD)  # agent (2,2), goal (2,6), patch 10×10, centre (5,5)
    assert goal_of(obs[ids[(0, 0)]]["maps"]) == (5, 9)


def test_goal_outside_the_patch_is_projected_onto_the_edge():
    _, obs, _, ids = world("""
        A . . . . . . .
        . . . . . . . .
        . . . . . . . .
        . . . . . . . .
        . . . . . . . .
        . . . . . . . .
        . . . . . . . .
        . . . . . . . a
    """)
    # offset (7, 7), patch 8×8 with centre (4,4): allowed offsets -4..3 → the corner (7,7)
    assert goal_of(obs[ids[(0, 0)]]["maps"]) == (7, 7)
    _env, obs, _, ids = world("""
        . . . . . . . .
        . . . . . . . .
        . . . . . . . .
        . . . . . . . .
        . . . . . . . .
        . . . . . . . .
        . . . . . . . .
        a . . . . . . A
    """)
    # offset (0, -7): straight left → (4, 0)
    assert goal_of(obs[ids[(0, 0)]]["maps"]) == (4, 0)


def test_project_to_patch_by_hand():
    # patch 8×8, centre (4,4); rows/cols offsets allowed -4..3
    rel = np.array([[0, 0], [2, -3], [10, 0], [0, -9], [-6, 3], [7, 7], [-7, -14]])
    got = project_to_patch(rel, (8, 8))
    np.testing.assert_array_equal(got, [[4, 4], [6, 1], [7, 4], [4, 0], [0, 6], [7, 7], [2, 0]])


@pytest.mark.parametrize("shape", [(8, 8), (9, 9), (8, 13), (15, 6)])
def test_projection_lies_on_the_ray_towards_the_goal(shape):
    h, w = shape
    c = np.array([h // 2, w // 2])
    lo, hi = -c, np.array([h - 1, w - 1]) - c
    rels = np.array(
        [(dr, dc) for dr in range(-2 * h, 2 * h + 1) for dc in range(-2 * w, 2 * w + 1)]
    )
    got = project_to_patch(rels, shape) - c
    for rel, p in zip(rels, got, strict=True):
        if ((rel >= lo) & (rel <= hi)).all():
            assert (p == rel).all(), (rel, p)
            continue
        # on the patch border …
        assert p[0] in (lo[0], hi[0]) or p[1] in (lo[1], hi[1]), (rel, p)
        # … no further out than the goal, same signs, within one cell of the exact ray point
        scale = min(
            hi[k] / rel[k] if rel[k] > hi[k] else lo[k] / rel[k] if rel[k] < lo[k] else 1.0
            for k in range(2)
        )
        exact = rel * scale
        assert np.all(np.sign(p) * np.sign(rel) >= 0), (rel, p)
        assert np.abs(p - exact).max() <= 0.5 + 1e-9, (rel, p, exact)


# ---------------------------------------------------------------- truncation
def test_truncation_at_max_steps():
    env, _, _, ids = world(REWARD_WORLD, max_steps=3)
    a = ids[(0, 0)]
    for _k in range(2):
        _, _, term, trunc, _ = env.step({a: int(Action.STOP)})
        assert not term[a] and not trunc[a] and env.agents == [a]
    _, _, term, trunc, infos = env.step({a: int(Action.STOP)})
    assert trunc == {a: True} and term == {a: False}
    assert env.agents == []
    assert snap(infos).step == 3


def test_arrival_on_the_last_step_terminates_rather_than_truncates():
    env, _, _, ids = world(ARRIVAL_WORLD, max_steps=1)
    a, other = ids[(0, 0)], ids[(0, 1)]
    _, _, term, trunc, _infos = env.step({a: int(Action.RIGHT)})
    assert term == {a: True, other: False}
    assert trunc == {a: False, other: True}
    assert env.agents == []


def test_gymnasium_env_truncates_at_max_steps():
    import gymnasium

    env = gymnasium.make(
        "OET-v0",
        backend="kinematic",
        safe_distances=R_S,
        bead_counts=(1, 1, 1),
        grid_shape=(16, 16),
        max_steps=4,
    )
    env.reset(seed=0)
    for k in range(4):
        _, _, term, trunc, _ = env.step(np.zeros(3, dtype=np.int64))
        assert not term and trunc == (k == 3)


# ---------------------------------------------------------------- the snapshot
def test_snapshot_is_shared_read_only_and_indexable():
    env, _obs, infos, _ids = world(OBS_WORLD)
    snaps = {id(i["snapshot"]) for i in infos.values()}
    assert len(snaps) == 1
    _, _, _, _, infos = env.step(stop_all(env))
    assert len({id(i["snapshot"]) for i in infos.values()}) == 1
    s = snap(infos)
    assert isinstance(s, oet_gym.TaskSnapshot)
    for name in (
        "agent_types",
        "cells",
        "trap_positions_um",
        "bead_positions_um",
        "goals",
        "status",
        "obstacle_cells",
        "debris",
        "safe_distances",
        "bead_radii",
    ):
        arr = getattr(s, name)
        assert isinstance(arr, np.ndarray) and not arr.flags.writeable, name
        with pytest.raises(ValueError):
            arr[...] = 0
    for name in ("goal_cells", "free_goals"):
        for arr in getattr(s, name):
            assert not arr.flags.writeable, name
    with pytest.raises(KeyError, match="nope"):
        s.index("nope")
    with pytest.raises(KeyError):
        s.index("ps10_99")
    for j, a in enumerate(env.possible_agents):
        assert s.index(a) == j
    assert s.step == 1 and s.grid_shape == (14, 14) and s.cell_um == CELL
    np.testing.assert_array_equal(s.safe_distances, np.array(R_S))


def test_old_snapshots_do_not_change():
    env, _, infos, ids = world(REWARD_WORLD)
    s0 = snap(infos)
    cells0 = s0.cells.copy()
    a = ids[(0, 0)]
    _, _, _, _, infos = env.step({a: int(Action.RIGHT)})
    np.testing.assert_array_equal(s0.cells, cells0)
    assert s0.step == 0 and snap(infos).step == 1
    assert cell_of(snap(infos), a) == (2, 3)


def test_observation_space_contains_every_observation():
    env, obs, _, _ = world(OBS_WORLD)
    for _ in range(3):
        for a, o in obs.items():
            assert env.observation_space(a).contains(o), a
        obs, *_ = env.step(stop_all(env))


# ---------------------------------------------------------------- invariants on random runs
def run_random(seed, n_steps, **overrides):
    """Yield (previous snapshot, step outputs) of a masked-random run that resets on episode end."""
    kw = dict(
        backend="kinematic",
        bead_counts=(3, 3, 3),
        grid_shape=(16, 16),
        max_steps=40,
        rewards=REWARDS,
        safe_distances=R_S,
        obstacle_cells=((5, 5), (5, 6), (10, 11)),
    )
    kw.update(overrides)
    env = oet_gym.parallel_env(**kw)
    rng = np.random.default_rng(seed)
    obs, infos = env.reset(seed=seed)
    prev = snap(infos)
    for _ in range(n_steps):
        if not env.agents:
            obs, infos = env.reset()
            prev = snap(infos)
        acts = {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in env.agents}
        out = env.step(acts)
        yield env, prev, acts, out
        obs, infos = out[0], out[4]
        prev = snap(infos)


@pytest.mark.parametrize("seed", range(3))
def test_rewards_and_events_agree_with_the_snapshots(seed):
    failures = arrivals = 0
    for _, prev, acts, (_, rew, term, trunc, infos) in run_random(seed, 120):
        s = snap(infos)
        for a, r in rew.items():
            i = s.index(a)
            goal = prev.goals[i]  # reassignment happens after the rewards
            before = math.dist(prev.cells[i], goal)
            after = math.dist(s.cells[i], goal)
            event = infos[a]["event"]
            expected = -0.25 + 2.0 * (before - after)
            expected += 10.0 * (event == "arrived") - 5.0 * (event in ("escape", "collision"))
            assert r == pytest.approx(expected), (a, event)
            status = {"none": ACTIVE, "arrived": ARRIVED, "escape": ESCAPED, "collision": COLLIDED}
            assert s.status[i] == status[event]
            assert term[a] == (event != "none")
            assert not (term[a] and trunc[a])
            if not infos[a]["invalid_action"]:
                dr, dc = ACTION_DELTAS[acts[a]]
                assert tuple(s.cells[i]) == (prev.cells[i][0] + dr, prev.cells[i][1] + dc)
            else:
                assert tuple(s.cells[i]) == tuple(prev.cells[i])
            failures += event in ("escape", "collision")
            arrivals += event == "arrived"
    assert failures and arrivals


@pytest.mark.parametrize("seed", range(3))
def test_no_two_present_traps_ever_conflict(seed):
    """After every step the active and arrived traps respect r_s pairwise (failures left)."""
    for env, _, _, (_, _, _, _, infos) in run_random(seed, 120):
        s = snap(infos)
        present = np.flatnonzero((s.status == ACTIVE) | (s.status == ARRIVED))
        for x in present:
            for y in present:
                if x < y:
                    d = math.dist(s.trap_positions_um[x], s.trap_positions_um[y])
                    assert d >= s.safe_distance(x, y), (s.agent_ids[x], s.agent_ids[y], d)
        for i in np.flatnonzero(s.status == ACTIVE):
            assert tuple(s.cells[i]) not in {tuple(o) for o in s.obstacle_cells.tolist()}
        active = sorted(s.agent_ids[i] for i in np.flatnonzero(s.status == ACTIVE))
        assert sorted(env.agents) == (active if s.step < env.config.max_steps else [])


def test_occupancy_and_mask_match_brute_force_with_impurities():
    seen_debris = 0
    for env, _, _, (obs, _, _, _, infos) in run_random(5, 40, disturbances={"impurity_count": 4}):
        s = snap(infos)
        seen_debris += len(s.debris)
        for a in env.agents:
            i = s.index(a)
            np.testing.assert_array_equal(obs[a]["maps"][2].astype(bool), expected_occupancy(s, i))
            np.testing.assert_array_equal(obs[a]["action_mask"], expected_mask(s, i))
    assert seen_debris


def test_no_bead_starts_inside_an_impurity():
    env = oet_gym.parallel_env(
        backend="kinematic",
        safe_distances=R_S,
        bead_counts=(3, 3, 3),
        grid_shape=(16, 16),
        disturbances={"impurity_count": 5, "brownian": False, "impurity_drift_um_s": (0.0, 0.0)},
    )
    h, w = 16, 16
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        assert not any(o["maps"][2][h // 2, w // 2] for o in obs.values()), seed
        _, _, _, _, infos = env.step({a: int(Action.STOP) for a in env.agents})
        # a bead may start on its goal and arrive; none may collide
        assert all(i["event"] in ("none", "arrived") for i in infos.values()), seed


def test_a_drifting_impurity_reaching_a_bead_is_a_collision():
    """Stopped beads fail only when a drifting impurity's inflated disc covers their trap."""
    env = oet_gym.parallel_env(
        backend="kinematic",
        safe_distances=R_S,
        bead_counts=(3, 3, 3),
        grid_shape=(16, 16),
        disturbances={"impurity_count": 8, "brownian": False, "impurity_drift_um_s": (20.0, 40.0)},
        max_steps=40,
    )
    collisions = 0
    for seed in range(3):
        _, infos = env.reset(seed=seed)
        while env.agents:
            before = snap(infos)
            _, _, _, _, infos = env.step({a: int(Action.STOP) for a in env.agents})
            s = snap(infos)
            for a, info in infos.items():
                i = s.index(a)
                if info["event"] == "collision":
                    collisions += 1
                    r = s.bead_radii[s.agent_types[i]]
                    x, y = s.trap_positions_um[i]
                    hit = [math.hypot(x - dx, y - dy) < dr + r for dx, dy, dr in s.debris]
                    assert any(hit), a
                else:
                    assert info["event"] in ("none", "arrived") and before.status[i] == ACTIVE
    assert collisions
