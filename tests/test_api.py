"""The frameworks' own checkers on every registered id and on the PettingZoo envs."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test

import oet_gym
from tests.conftest import SMALL

BACKENDS = ["kinematic", "physics"]


def _has_physics() -> bool:
    try:
        import oet_gym.backends.sim  # noqa: F401
    except ImportError:
        return False
    return True


def _backends():
    return [
        b
        if b == "kinematic" or _has_physics()
        else pytest.param(b, marks=pytest.mark.skip("no physics"))
        for b in BACKENDS
    ]


@pytest.mark.parametrize("env_id", oet_gym.ENV_IDS)
@pytest.mark.parametrize("backend", _backends())
def test_gymnasium_check_env(env_id, backend):
    env = gymnasium.make(env_id, **{**SMALL, "backend": backend})
    gym_check_env(env.unwrapped, skip_render_check=False)
    env.close()


@pytest.mark.parametrize("env_id", oet_gym.ENV_IDS)
def test_sb3_check_env(env_id):
    sb3_env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gymnasium.make(env_id, **SMALL)
    sb3_env_checker.check_env(env.unwrapped, warn=True)


@pytest.mark.parametrize("env_id", oet_gym.ENV_IDS)
def test_make_with_module_prefix_in_fresh_interpreter(env_id):
    import subprocess
    import sys

    code = (
        f"import gymnasium; e = gymnasium.make('oet_gym:{env_id}', backend='kinematic', "
        "bead_counts=(1, 1, 1)); o, i = e.reset(seed=0); e.step(e.action_space.sample()); "
        "print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")


@pytest.mark.parametrize("backend", _backends())
def test_parallel_api(backend):
    parallel_api_test(oet_gym.parallel_env(**{**SMALL, "backend": backend}), num_cycles=50)


def test_parallel_seed():
    parallel_seed_test(lambda: oet_gym.parallel_env(**SMALL), num_cycles=50)


def test_aec_api():
    api_test(oet_gym.env(**SMALL), num_cycles=50)


# Few beads on a large grid, so random actions rarely end an agent within max_cycles (the
# PettingZoo test resets without a seed and needs most agents alive after 4 steps).
SPARSE = dict(bead_counts=(1, 1, 1), grid_shape=(32, 32), backend="kinematic")


def test_max_cycles():
    # max_cycles_test resets without a seed and samples random actions: with a random
    # layout a bead could arrive or fail within its 4 steps and end the episode early.
    # Seed 10 puts the three beads ≥ 13 cells apart and ≥ 7 moves from their goals, so
    # no 4 moves can end the episode early (checked below).
    fixed = 10
    probe = oet_gym.parallel_env(**SPARSE)
    _, infos = probe.reset(seed=fixed)
    snap = next(iter(infos.values()))["snapshot"]
    gaps = np.hypot(*(snap.cells[:, None] - snap.cells[None]).transpose(2, 0, 1))
    assert np.sort(gaps, axis=None)[len(gaps)] > 12
    assert np.abs(snap.cells - snap.goals).max(1).min() > 6

    def seeded(env):
        reset = env.reset

        def reset_seeded(seed=None, options=None):
            return reset(seed=fixed if seed is None else seed, options=options)

        env.reset = reset_seeded
        return env

    class Mod:
        @staticmethod
        def parallel_env(max_cycles):
            return seeded(oet_gym.parallel_env(**SPARSE, max_steps=max_cycles))

        @staticmethod
        def env(max_cycles):
            return seeded(oet_gym.env(**SPARSE, max_steps=max_cycles))

    max_cycles_test(Mod)


def test_spaces_are_the_same_objects():
    env = oet_gym.parallel_env(**SMALL)
    for a in env.possible_agents:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a)
    assert env.possible_agents[0] == "ps10_0"
    assert env.possible_agents[-1] == "ps20_1"


@pytest.mark.parametrize("mode", ["rgb_array", "ansi"])
def test_render_modes(mode):
    env = oet_gym.parallel_env(**SMALL, render_mode=mode)
    env.reset(seed=0)
    frame = env.render()
    if mode == "rgb_array":
        assert (
            isinstance(frame, np.ndarray)
            and frame.dtype == np.uint8
            and frame.ndim == 3
            and frame.shape[2] == 3
        )
    else:
        assert isinstance(frame, str) and len(frame.splitlines()) == 16 + 1
