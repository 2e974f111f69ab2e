"""The compiled conflict-avoidance table agrees with the numpy definition."""

import numpy as np

from oet_agents.mapf._kernel import cat_kernel
from oet_agents.mapf.geometry import cat_layers


def test_cat_kernel_matches_numpy_definition():
    rng = np.random.default_rng(1)
    for _ in range(100):
        m, length = rng.integers(1, 6), rng.integers(1, 9)
        h, w = rng.integers(3, 14, 2)
        pos = np.stack(
            [rng.integers(0, h, (m, length)), rng.integers(0, w, (m, length))], axis=-1
        ).astype(np.int64)
        radii = rng.choice([0.5, 1.5, 2.02, 2.33, 3.098], m)
        expected = cat_layers(pos, radii, (int(h), int(w)))
        assert np.array_equal(cat_kernel(pos, radii, int(h), int(w)), expected)
