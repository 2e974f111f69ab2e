"""The one action table and its dihedral symmetries (DESIGN §3, "Actions")."""

import itertools

import numpy as np
import pytest

from oet_gym.actions import (
    ACTION_DELTAS,
    ACTION_LENGTHS,
    DIHEDRAL_MATRICES,
    N_ACTIONS,
    Action,
    apply_action,
    delta_to_action,
    dihedral_action_permutations,
    transform_grid,
)

# The documented table, written out by hand: (row, col) displacement, UP = row - 1.
EXPECTED = {
    "STOP": (0, 0),
    "UP": (-1, 0),
    "DOWN": (1, 0),
    "LEFT": (0, -1),
    "RIGHT": (0, 1),
    "UP_LEFT": (-1, -1),
    "UP_RIGHT": (-1, 1),
    "DOWN_LEFT": (1, -1),
    "DOWN_RIGHT": (1, 1),
}
EXPECTED_VALUES = {
    "STOP": 0,
    "UP": 1,
    "DOWN": 2,
    "LEFT": 3,
    "RIGHT": 4,
    "UP_LEFT": 5,
    "UP_RIGHT": 6,
    "DOWN_LEFT": 7,
    "DOWN_RIGHT": 8,
}

PERMS = dihedral_action_permutations()


def compose(g: int, h: int) -> np.ndarray:
    """Action permutation of "first h, then g"."""
    return PERMS[g][PERMS[h]]


def index_of_perm(p: np.ndarray) -> int:
    hits = [k for k in range(8) if np.array_equal(PERMS[k], p)]
    assert len(hits) == 1, f"{p} is not exactly one of the 8 symmetries"
    return hits[0]


# ---------------------------------------------------------------- the table
def test_action_table_matches_the_contract():
    assert N_ACTIONS == 9 == len(Action)
    for name, delta in EXPECTED.items():
        a = Action[name]
        assert int(a) == EXPECTED_VALUES[name]
        assert tuple(ACTION_DELTAS[a].tolist()) == delta


@pytest.mark.parametrize("name", list(EXPECTED))
def test_apply_action_and_delta_to_action_are_inverse(name):
    a = Action[name]
    dr, dc = EXPECTED[name]
    assert apply_action((5, 7), a) == (5 + dr, 7 + dc)
    assert delta_to_action(dr, dc) == a


def test_up_decreases_row_and_right_increases_col():
    assert apply_action((3, 3), Action.UP) == (2, 3)
    assert apply_action((3, 3), Action.DOWN) == (4, 3)
    assert apply_action((3, 3), Action.LEFT) == (3, 2)
    assert apply_action((3, 3), Action.RIGHT) == (3, 4)
    assert apply_action((3, 3), Action.UP_RIGHT) == (2, 4)
    assert apply_action((3, 3), Action.DOWN_LEFT) == (4, 2)


@pytest.mark.parametrize("delta", [(2, 0), (0, -2), (1, 2), (-3, -3)])
def test_delta_to_action_rejects_long_moves(delta):
    with pytest.raises(ValueError, match="single-cell move"):
        delta_to_action(*delta)


def test_lengths_and_read_only_tables():
    np.testing.assert_allclose(ACTION_LENGTHS, [0, 1, 1, 1, 1, *[np.sqrt(2)] * 4])
    for table in (ACTION_DELTAS, ACTION_LENGTHS, PERMS):
        with pytest.raises(ValueError):
            table[0] = 0  # read-only


# ---------------------------------------------------------------- the group
def test_eight_distinct_permutations_of_the_nine_actions():
    assert PERMS.shape == (8, 9)
    for g in range(8):
        assert sorted(PERMS[g].tolist()) == list(range(9)), f"g={g} is not a permutation"
        assert PERMS[g, Action.STOP] == Action.STOP
    assert len({tuple(p.tolist()) for p in PERMS}) == 8


def test_identity_is_element_zero():
    np.testing.assert_array_equal(PERMS[0], np.arange(9))
    np.testing.assert_array_equal(DIHEDRAL_MATRICES[0], np.eye(2))


def test_closure_and_agreement_with_matrix_products():
    for g, h in itertools.product(range(8), repeat=2):
        k = index_of_perm(compose(g, h))
        product = DIHEDRAL_MATRICES[g] @ DIHEDRAL_MATRICES[h]
        np.testing.assert_array_equal(product, DIHEDRAL_MATRICES[k])


def test_every_element_has_an_inverse():
    identity = np.arange(9)
    for g in range(8):
        inverses = [h for h in range(8) if np.array_equal(compose(g, h), identity)]
        assert len(inverses) == 1
        assert np.array_equal(compose(inverses[0], g), identity)


def test_symmetries_preserve_move_length_and_rotation_order():
    for g in range(8):
        np.testing.assert_allclose(ACTION_LENGTHS[PERMS[g]], ACTION_LENGTHS)
        assert round(abs(np.linalg.det(DIHEDRAL_MATRICES[g]))) == 1
    # four proper rotations (det +1), four reflections (det -1)
    dets = sorted(round(np.linalg.det(m)) for m in DIHEDRAL_MATRICES)
    assert dets == [-1] * 4 + [1] * 4
    # a quarter turn generates the rotations: applying it 4 times is the identity
    quarter = next(
        g
        for g in range(8)
        if np.array_equal(PERMS[g][[Action.UP]], [Action.LEFT])
        and round(np.linalg.det(DIHEDRAL_MATRICES[g])) == 1
    )
    p = np.arange(9)
    for _ in range(4):
        p = PERMS[quarter][p]
    np.testing.assert_array_equal(p, np.arange(9))


# ---------------------------------------------------------------- transform_grid
def one_hot(shape, cell):
    grid = np.zeros(shape, dtype=np.int64)
    grid[cell] = 1
    return grid


def where_one(grid):
    cells = np.argwhere(grid == 1)
    assert len(cells) == 1
    return tuple(cells[0].tolist())


@pytest.mark.parametrize("g", range(8))
def test_transform_grid_moves_offset_d_to_m_times_d_on_odd_grids(g):
    n = 7
    c = np.array([n // 2, n // 2])
    for d in itertools.product(range(-3, 4), repeat=2):
        src = tuple((c + d).tolist())
        out = transform_grid(one_hot((n, n), src), g)
        assert where_one(out) == tuple((c + DIHEDRAL_MATRICES[g] @ np.array(d)).tolist()), (g, d)


@pytest.mark.parametrize("g", range(8))
@pytest.mark.parametrize("n", [6, 7, 8])
def test_transform_grid_maps_relative_offsets_by_m(g, n):
    """Offsets between any two marked cells transform by M_g (any grid size)."""
    rng = np.random.default_rng(g * 10 + n)
    for _ in range(20):
        p, q = rng.integers(0, n, size=(2, 2))
        if (p == q).all():
            continue
        grid = np.zeros((n, n), dtype=np.int64)
        grid[tuple(p)] = 1
        grid[tuple(q)] = 2
        c = np.array([n // 2, n // 2])
        # the rotation centre is (n//2, n//2): on even grids some cells rotate out of the grid
        if not all(
            ((c + DIHEDRAL_MATRICES[g] @ (x - c)) >= 0).all()
            and ((c + DIHEDRAL_MATRICES[g] @ (x - c)) < n).all()
            for x in (p, q)
        ):
            continue
        out = transform_grid(grid, g)
        p2, q2 = np.argwhere(out == 1)[0], np.argwhere(out == 2)[0]
        np.testing.assert_array_equal(q2 - p2, DIHEDRAL_MATRICES[g] @ (q - p))
        np.testing.assert_array_equal(p2 - c, DIHEDRAL_MATRICES[g] @ (p - c))


@pytest.mark.parametrize("g", range(8))
@pytest.mark.parametrize("a", range(9))
def test_act_then_transform_equals_transform_then_permuted_act(g, a):
    n = 9
    start = (3, 5)
    moved = apply_action(start, a)
    left = transform_grid(one_hot((n, n), moved), g)
    mid = where_one(transform_grid(one_hot((n, n), start), g))
    right = one_hot((n, n), apply_action(mid, int(PERMS[g, a])))
    np.testing.assert_array_equal(left, right)


def test_transform_grid_composes_like_the_group_and_keeps_leading_axes():
    rng = np.random.default_rng(0)
    grid = rng.integers(0, 100, size=(2, 3, 5, 5))
    for g, h in itertools.product(range(8), repeat=2):
        k = index_of_perm(compose(g, h))
        twice = transform_grid(transform_grid(grid, h), g)
        np.testing.assert_array_equal(twice, transform_grid(grid, k))
    out = transform_grid(grid, 5)
    assert out.shape == grid.shape and out.flags.c_contiguous
    np.testing.assert_array_equal(transform_grid(grid, 0), grid)


@pytest.mark.parametrize("g", [-1, 8, 100])
def test_transform_grid_rejects_unknown_symmetry(g):
    with pytest.raises(ValueError, match="symmetry"):
        transform_grid(np.zeros((3, 3)), g)


@pytest.mark.parametrize("g", range(8))
def test_transform_grid_keeps_an_odd_observation_centred(g):
    h = w = 9
    patch = np.zeros((3, h, w), dtype=np.float32)
    patch[0, h // 2, w // 2] = 1.0
    out = transform_grid(patch, g)
    assert where_one(out[0]) == (h // 2, w // 2)


def test_transform_grid_keeps_an_even_observation_centred():
    h = w = 8
    patch = np.zeros((3, h, w), dtype=np.float32)
    patch[0, h // 2, w // 2] = 1.0
    for g in range(8):
        assert where_one(transform_grid(patch, g)[0]) == (h // 2, w // 2), g
