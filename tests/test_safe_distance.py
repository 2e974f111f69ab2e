import math

import numpy as np
import pytest

import oet_gym
from oet_gym.safe_distance import (
    conflict_pairs,
    footprint_offsets,
    min_distance_during_moves,
    resolve_safe_distances,
    traps_conflict,
)


def test_min_distance_during_moves_hand_values():
    # head-on along x: 40 µm apart, each moves 10 µm towards the other -> closest 20 at the end
    assert min_distance_during_moves([0, 0], [10, 0], [40, 0], [30, 0]) == pytest.approx(20.0)
    # crossing diagonals: (0,0)->(10,10) and (10,0)->(0,10) meet at (5,5) halfway
    assert min_distance_during_moves([0, 0], [10, 10], [10, 0], [0, 10]) == pytest.approx(0.0)
    # parallel moves keep their distance
    assert min_distance_during_moves([0, 0], [10, 0], [0, 25], [10, 25]) == pytest.approx(25.0)
    # one still: closest approach of a passing trap is the perpendicular distance
    assert min_distance_during_moves([0, 0], [20, 0], [10, 7], [10, 7]) == pytest.approx(7.0)


def test_swept_predicate_catches_a_crossing_the_end_points_miss():
    table = np.array([[21.0]])
    start = np.array([[20.0, 20.0], [30.0, 40.0]])  # cells (1,1) and (3,2) at 10 µm
    end = np.array([[30.0, 20.0], [20.0, 40.0]])  # one moves right, the other left
    types = np.array([0, 0])
    assert conflict_pairs(end, types, table) == []  # 22.4 µm apart at the end
    assert min_distance_during_moves(start[0], end[0], start[1], end[1]) == pytest.approx(20.0)
    assert conflict_pairs(start, types, table, end=end) == [(0, 1)]


def test_env_fails_beads_whose_traps_cross_closer_than_r_s():
    r_s = ((21.0, 21.0, 21.0),) * 3
    env = oet_gym.parallel_env(
        backend="kinematic",
        safe_distances=r_s,
        bead_counts=(2, 0, 0),
        grid_shape=(8, 8),
        starts_um=((25.0, 25.0), (35.0, 45.0)),
        goals_um=((75.0, 75.0), (5.0, 75.0)),
        goal_assignment="off",
    )
    env.reset(seed=0)
    _, _, term, _, infos = env.step({"ps10_0": 4, "ps10_1": 3})  # RIGHT and LEFT
    assert infos["ps10_0"]["event"] == "escape" and infos["ps10_1"]["event"] == "escape"
    assert term == {"ps10_0": True, "ps10_1": True}


def test_predicate_is_strict_and_symmetric():
    assert not traps_conflict([0, 0], [20, 0], 20.0)
    assert traps_conflict([0, 0], [19.999, 0], 20.0)
    assert traps_conflict([19.999, 0], [0, 0], 20.0)


@pytest.mark.parametrize("r_s", [9.0, 10.0, 14.2, 20.0, 31.0])
def test_footprint_is_the_set_of_conflicting_cell_centres(r_s):
    off = {tuple(o) for o in footprint_offsets(r_s, 10.0).tolist()}
    for dr in range(-5, 6):
        for dc in range(-5, 6):
            assert ((dr, dc) in off) == traps_conflict([0, 0], [dc * 10.0, dr * 10.0], r_s)


def test_shipped_table_is_symmetric_and_positive():
    table = resolve_safe_distances(oet_gym.make_config())
    assert np.allclose(table, table.T) and (table > 0).all()
    # bigger beads need more room
    assert table[0, 0] < table[1, 1] < table[2, 2]


def test_calibrated_table_for_unknown_types_names_the_pair():
    with pytest.raises(ValueError, match="ps7-ps7"):
        oet_gym.make_config(bead_types=[{"name": "ps7", "diameter_um": 7.0}], bead_counts=(1,))


def test_geometric_estimate_matches_ring_geometry():
    cfg = oet_gym.make_config(safe_distances="geometric")
    ph = cfg.physics
    a, b = cfg.bead_types[0], cfg.bead_types[2]
    expected = (
        max(ph.ring_outer_radius(b) + a.radius_um, ph.ring_outer_radius(a) + b.radius_um) + 2.0
    )
    assert resolve_safe_distances(cfg)[0, 2] == pytest.approx(expected)
    assert math.isfinite(expected)
