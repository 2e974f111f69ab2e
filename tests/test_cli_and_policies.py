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


def _oet(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "oet_gym.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_demo_writes_what_it_promises(tmp_path):
    # the default main job: pinwheel, 20 beads of two types, physics, shielded IHVIN-GAT
    out = tmp_path / "demo"
    proc = _oet("demo", "--out", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert "pattern=pinwheel" in proc.stdout and "beads=20 (12 × ps10, 8 × ps20)" in proc.stdout
    assert "success=" in proc.stdout and "arrived=" in proc.stdout
    assert "policy=ihvin-gat-sampled-shielded" in proc.stdout and "shield: " in proc.stdout
    frames = iio.imread(out / "episode.gif")
    assert frames.ndim == 4 and frames.shape[-1] == 3 and frames.dtype == np.uint8
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["n_agents"] == 20
    assert len(frames) <= metrics["steps"] + 1  # identical frames may be merged in a GIF
    final = iio.imread(out / "final.png")
    assert final.dtype == np.uint8 and final.shape == frames.shape[1:]
    for plot in ("trajectories.png", "distance_to_goal.png"):
        img = iio.imread(out / plot)
        assert img.ndim == 3 and img.shape[0] > 100
        assert img.std() > 1  # not a blank canvas


def test_run_a_named_pattern_and_a_pattern_file(tmp_path):
    proc = _oet(
        "run", "--pattern", "vascular", "--backend", "kinematic", "--policy", "ecbs",
        "--max-steps", "60", "--out", str(tmp_path / "v"), "--quiet",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "pattern=vascular" in proc.stdout
    assert (tmp_path / "v" / "final.png").exists()
    # a JSON pattern file: 2 ps10 goals, made by the pattern writer
    import oet_gym
    from oet_gym.pattern_io import save_pattern_json

    cfg = oet_gym.make_config(bead_counts=(2, 0, 0))
    path = tmp_path / "two.json"
    save_pattern_json(path, cfg, np.array([[5, 5], [20, 20]]))
    proc = _oet(
        "run", "--pattern", str(path), "--beads", "2,0,0", "--backend", "kinematic",
        "--max-steps", "60", "--out", str(tmp_path / "f"), "--quiet", "--style", "microscope",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((tmp_path / "f" / "metrics.json").read_text())
    assert metrics["success"] and metrics["n_agents"] == 2


def test_run_bad_arguments_name_the_option(tmp_path):
    proc = _oet("run", "--pattern", "nope", "--out", str(tmp_path), "--quiet")
    assert proc.returncode == 2 and "argument --pattern" in proc.stderr
    proc = _oet("run", "--policy", "nope", "--out", str(tmp_path), "--quiet", "--max-steps", "1")
    assert proc.returncode == 2 and "argument --policy" in proc.stderr
    proc = _oet("run", "--beads", "1,x", "--out", str(tmp_path))
    assert proc.returncode == 2 and "argument --beads" in proc.stderr


def test_patterns_lists_and_previews(tmp_path):
    from oet_gym.patterns import PATTERNS

    proc = _oet("patterns", "--preview", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    for name in PATTERNS:
        assert name in proc.stdout
        img = iio.imread(tmp_path / f"{name}.png")
        assert img.dtype == np.uint8 and img.shape[-1] in (3, 4)


def test_cli_help_for_every_subcommand():
    for args in (["--help"], ["demo", "--help"], ["run", "--help"], ["patterns", "--help"],
                 ["eval", "--help"], ["calibrate", "--help"]):  # fmt: skip
        proc = _oet(*args, timeout=120)
        assert proc.returncode == 0 and "usage" in proc.stdout.lower(), args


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
