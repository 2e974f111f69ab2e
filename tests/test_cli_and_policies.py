import json
import subprocess
import sys

import imageio.v3 as iio
import numpy as np
import pytest

import oet_gym
from oet_agents import GreedyPolicy, make_policy, run_episode
from oet_gym.task.snapshot import ARRIVED, COLLIDED, ESCAPED
from tests.conftest import SMALL


def test_demo_writes_animation_and_metrics(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "oet_gym.cli",
            "demo",
            "--backend",
            "kinematic",
            "--max-steps",
            "8",
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert "success=" in proc.stdout and "arrived=" in proc.stdout
    frames = iio.imread(out / "episode.gif")
    assert frames.ndim == 4 and frames.shape[-1] == 3 and frames.dtype == np.uint8
    assert frames.shape[0] == 9  # reset + 8 steps
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] == 8 and metrics["n_agents"] == 18


def test_cli_help_for_every_subcommand():
    for args in (["--help"], ["demo", "--help"], ["calibrate", "--help"]):
        proc = subprocess.run(
            [sys.executable, "-m", "oet_gym.cli", *args],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 0 and "usage" in proc.stdout.lower()


def test_make_policy_unknown_name_lists_known():
    with pytest.raises(ValueError, match="greedy"):
        make_policy("no-such-policy")


def test_policy_needs_snapshot_in_infos():
    env = oet_gym.parallel_env(**SMALL)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="snapshot"):
        GreedyPolicy().act(obs, {a: {} for a in obs})


def test_greedy_never_breaks_the_safe_distance_on_kinematic_worlds():
    # The greedy baseline reserves cells at the safe distance; on the kinematic backend no
    # bead can then fail, whatever it achieves.
    env = oet_gym.parallel_env(backend="kinematic", bead_counts=(4, 4, 4), max_steps=60)
    for seed in range(3):
        m = run_episode(env, make_policy("greedy"), seed=seed)
        assert m.escapes == 0 and m.collisions == 0
        assert m.arrived > 0


def test_greedy_is_deterministic_given_seed_and_acts_only_for_given_agents():
    env = oet_gym.parallel_env(**SMALL)
    obs, infos = env.reset(seed=3)
    some = dict(list(obs.items())[:2])
    a1 = GreedyPolicy(seed=1).act(some, infos)
    a2 = GreedyPolicy(seed=1).act(some, infos)
    assert a1 == a2 and set(a1) == set(some)
    assert all(0 <= v < 9 and obs[k]["action_mask"][v] for k, v in a1.items())


def test_run_episode_counts_outcomes():
    env = oet_gym.parallel_env(**SMALL)
    m = run_episode(env, make_policy("random"), seed=0)
    snap = env.snapshot
    assert m.arrived == int((snap.status == ARRIVED).sum())
    assert m.escapes == int((snap.status == ESCAPED).sum())
    assert m.collisions == int((snap.status == COLLIDED).sum())
    assert m.steps <= SMALL["max_steps"]


def test_moves_that_keep_the_calibrated_distance_are_safe_in_the_physics():
    # The shipped table is the physics' own calibration: a policy that never brings traps
    # closer than r_s (during the whole move) must lose no bead on the physics backend.
    env = oet_gym.parallel_env(backend="physics", bead_counts=(4, 4, 4), max_steps=60)
    for seed in range(2):
        m = run_episode(env, make_policy("greedy"), seed=seed)
        assert m.escapes == 0 and m.collisions == 0, m.summary()
        assert m.arrived > 0


def test_examples_run():
    import pathlib

    for path in sorted(pathlib.Path(__file__).parent.parent.joinpath("examples").glob("*.py")):
        proc = subprocess.run(
            [sys.executable, str(path)], capture_output=True, text=True, timeout=300
        )
        assert proc.returncode == 0, (path, proc.stderr)
