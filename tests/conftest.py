import pytest

import oet_gym

SMALL = dict(bead_counts=(2, 2, 2), grid_shape=(16, 16), max_steps=40, backend="kinematic")


@pytest.fixture
def small_config():
    return oet_gym.make_config(**SMALL)
