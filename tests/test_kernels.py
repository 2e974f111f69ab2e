"""The compiled task kernels agree with the readable numpy definitions."""

import numpy as np
import pytest

from oet_gym.safe_distance import conflict_pairs
from oet_gym.task import _kernels
from oet_gym.task.occupancy import project_to_patch


@pytest.mark.parametrize("seed", range(20))
def test_swept_conflicts_equal_the_predicate(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 25))
    start = rng.integers(0, 12, size=(n, 2)).astype(float) * 10.0
    end = start + rng.integers(-1, 2, size=(n, 2)) * 10.0
    types = rng.integers(0, 3, size=n)
    table = np.array([[20.2, 23.3, 26.1], [23.3, 25.8, 28.5], [26.1, 28.5, 31.0]])
    active = rng.random(n) < 0.7
    present = active | (rng.random(n) < 0.5)
    expected = conflict_pairs(start, types, table, active, end=end, present=present)
    got = _kernels.swept_conflicts(start, end, table[types][:, types], active, present)
    assert [tuple(p) for p in got.tolist()] == expected


@pytest.mark.parametrize("shape", [(8, 8), (9, 7), (32, 32)])
def test_observe_goal_channel_equals_project_to_patch(shape):
    h, w = shape
    rng = np.random.default_rng(h * w)
    n = 50
    cells = np.column_stack([rng.integers(0, h, n), rng.integers(0, w, n)])
    goals = np.column_stack([rng.integers(0, h, n), rng.integers(0, w, n)])
    canvas = np.zeros((1, 3 * h, 3 * w), dtype=np.int32)
    maps = np.full((n, 3, h, w), 7.0, np.float32)  # the kernel must overwrite everything
    masks = np.full((n, 9), 7, np.int8)
    deltas = np.array(
        [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)]
    )
    _kernels.observe(
        canvas,
        cells,
        np.zeros(n, np.int64),
        goals,
        np.zeros(n, bool),
        np.zeros((1, h, w), bool),
        h,
        w,
        deltas,
        maps,
        masks,
    )
    expected = project_to_patch(goals - cells, shape)
    got = np.array([np.argwhere(m[1])[0] for m in maps])
    np.testing.assert_array_equal(got, expected)
    assert (maps[:, 0, h // 2, w // 2] == 1).all() and maps[:, 0].sum() == n
    assert set(np.unique(maps).tolist()) <= {0.0, 1.0} and set(np.unique(masks).tolist()) <= {0, 1}
