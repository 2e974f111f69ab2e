"""Rendering: schematic and microscope frames, the window, recording, episode plots."""

import importlib.util
import subprocess
import sys
import warnings

import numpy as np
import pytest
from conftest import SMALL

import oet_gym
from oet_gym import render
from oet_gym.render import DEFAULT_PX_PER_UM, Renderer, render_microscope, render_rgb
from oet_gym.task.snapshot import ACTIVE, ESCAPED, TaskSnapshot

H = W = 16 * 10 * round(DEFAULT_PX_PER_UM)  # SMALL: 16 x 16 cells of 10 µm


def _moves(env, obs):
    """A move other than STOP for every agent that has one (so that frames change)."""
    actions = {}
    for a in env.agents:
        mask = np.array(obs[a]["action_mask"], dtype=np.int8)
        if mask[1:].any():
            mask[0] = 0
        actions[a] = int(env.action_space(a).sample(mask))
    return actions


def _snapshot(config, beads, *, step=0, debris=(), grid=(16, 16), assigned=False):
    """A hand-made snapshot: ``beads`` is ``[(type, (x, y), trap_xy_or_None, status), ...]``."""
    n_types = config.n_types
    empty = np.zeros((0, 2), dtype=np.int64)
    xy = np.array([b[1] for b in beads], dtype=np.float64).reshape(-1, 2)
    traps = np.array([b[2] or b[1] for b in beads], dtype=np.float64).reshape(-1, 2)
    return TaskSnapshot(
        step=step,
        grid_shape=grid,
        cell_um=10.0,
        type_names=config.type_names,
        agent_ids=tuple(f"{config.type_names[b[0]]}_{j}" for j, b in enumerate(beads)),
        agent_types=np.array([b[0] for b in beads], dtype=np.int64),
        cells=(traps[:, ::-1] // 10).astype(np.int64),
        trap_positions_um=traps,
        bead_positions_um=xy,
        goals=np.zeros((len(beads), 2), dtype=np.int64),
        status=np.array([b[3] for b in beads], dtype=np.int64),
        goal_cells=tuple(empty for _ in range(n_types)),
        free_goals=tuple(empty for _ in range(n_types)),
        obstacle_cells=empty,
        debris=np.array(debris, dtype=np.float64).reshape(-1, 3),
        safe_distances=np.zeros((n_types, n_types)),
        bead_radii=np.array([b.radius_um for b in config.bead_types]),
        assigned_this_step=assigned,
    )


# ---------------------------------------------------------------------------- frames
def test_rgb_frames_are_uint8_and_follow_the_state():
    env = oet_gym.parallel_env(**SMALL, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    first = env.render()
    assert isinstance(first, np.ndarray) and first.dtype == np.uint8
    assert first.shape == (H, W, 3)
    snap = env.snapshot
    copy = TaskSnapshot(**{f: getattr(snap, f) for f in snap.__dataclass_fields__})
    np.testing.assert_array_equal(env.render(), first)  # rendering changes nothing
    assert snap == copy
    env.step(_moves(env, obs))
    second = env.render()
    assert second.shape == first.shape and not np.array_equal(first, second)
    env.close()


@pytest.mark.parametrize("mode", ["rgb_array", "microscope", "ansi"])
@pytest.mark.parametrize("env_id", oet_gym.ENV_IDS)
def test_every_env_renders_every_mode(env_id, mode):
    import gymnasium

    env = gymnasium.make(env_id, **SMALL, render_mode=mode)
    env.reset(seed=1)
    env.step(env.action_space.sample())
    out = env.render()
    if mode == "ansi":
        assert isinstance(out, str) and out.startswith("step 1")
    else:
        assert isinstance(out, np.ndarray) and out.dtype == np.uint8 and out.shape == (H, W, 3)
    env.close()


def test_render_mode_is_listed_and_checked():
    env = oet_gym.parallel_env(**SMALL)
    assert env.metadata["render_modes"] == ["rgb_array", "ansi", "human", "microscope"]
    assert env.render() is None  # no render_mode
    with pytest.raises(ValueError, match="render_mode"):
        oet_gym.parallel_env(**SMALL, render_mode="bogus")
    cfg = oet_gym.make_config(**SMALL)
    for kwargs, match in (
        ({"mode": "human3d"}, "render_mode"),
        ({"style": "cartoon"}, "style"),
        ({"px_per_um": 0.0}, "px_per_um"),
        ({"trail_steps": -1}, "trail_steps"),
    ):
        with pytest.raises(ValueError, match=match):
            Renderer(cfg, **kwargs)


def test_scale_follows_px_per_um(small_config):
    snap = _snapshot(small_config, [(0, (80.0, 80.0), None, ACTIVE)])
    assert render_rgb(small_config, snap, px_per_um=1.0).shape == (160, 160, 3)
    assert render_rgb(small_config, snap, px_per_um=4.0).shape == (640, 640, 3)
    assert render_microscope(small_config, snap, px_per_um=3.0).shape == (480, 480, 3)


def test_schematic_colours_beads_by_type_and_marks_failures(small_config):
    s = DEFAULT_PX_PER_UM
    beads = [(0, (40.0, 40.0), None, ACTIVE), (2, (120.0, 120.0), None, ACTIVE)]
    beads.append((1, (40.0, 120.0), None, ESCAPED))
    img = render_rgb(small_config, _snapshot(small_config, beads, debris=[(120.0, 40.0, 4.0)]))
    for t, (x, y), _, _ in beads[:2]:
        np.testing.assert_array_equal(img[int(y * s), int(x * s)], render.TYPE_COLOURS[t])
    assert tuple(img[int(120 * s), int(40 * s)]) == (140, 20, 20)  # failed: dark red
    assert tuple(img[int(40 * s), int(120 * s)]) == (120, 120, 120)  # impurity: grey
    # The ring is lit around the trap: tinted, between the radii from the config.
    ph, bead = small_config.physics, small_config.bead_types[2]
    r_mid = (ph.ring_inner_radius(bead) + ph.ring_outer_radius(bead)) / 2
    row = int(121 * s)  # off the grid lines
    ring = img[row, int((120 + r_mid) * s)].astype(int)
    gap = img[row, int((120 + bead.radius_um + 1.5) * s)].astype(int)
    outside = img[row, int((120 + ph.ring_outer_radius(bead) + 1.5) * s)].astype(int)
    assert tuple(gap) == tuple(outside) == (250, 250, 250)
    expected = 0.35 * render.TYPE_COLOURS[2] + 0.65 * 250  # translucent orange
    np.testing.assert_allclose(ring, expected, atol=1.0)


def test_trails_show_recent_positions_and_reset_with_the_episode(small_config):
    s = DEFAULT_PX_PER_UM
    r = Renderer(small_config, "rgb_array", trail_steps=3)
    path = [(40.0 + 10 * k, 80.0) for k in range(6)]
    frames = [
        r.frame(_snapshot(small_config, [(0, p, None, ACTIVE)], step=k)) for k, p in enumerate(path)
    ]
    last = frames[-1]
    bare = render_rgb(small_config, _snapshot(small_config, [(0, path[-1], None, ACTIVE)]))
    row = int(80 * s)
    # 3 steps back (x = 60..90 µm) the trail is drawn; 4+ steps back (x < 60) not.
    assert not np.array_equal(last[row, int(65 * s)], bare[row, int(65 * s)])
    np.testing.assert_array_equal(last[row, int(45 * s)], bare[row, int(45 * s)])
    # A new episode (step 0) forgets the old trail.
    again = r.frame(_snapshot(small_config, [(0, path[-1], None, ACTIVE)], step=0))
    np.testing.assert_array_equal(again, bare)


# ---------------------------------------------------------------------------- microscope
def test_microscope_looks_like_the_camera(small_config):
    s = DEFAULT_PX_PER_UM
    bead = small_config.bead_types[2]
    ph = small_config.physics
    snap = _snapshot(small_config, [(2, (80.0, 80.0), None, ACTIVE)])
    img = render_microscope(small_config, snap).astype(int)
    assert img.shape == (H, W, 3) and img.dtype == int
    row = int(80 * s)
    background = img[row, int(20 * s)]
    assert 115 <= background.mean() <= 160  # mid grey
    assert np.ptp(background) <= 2  # grey, not coloured
    centre = img[row, int(80 * s)].mean()
    assert centre < background.mean() - 40  # the bead is dark
    r_mid = (ph.ring_inner_radius(bead) + ph.ring_outer_radius(bead)) / 2
    ring = img[row, int((80 + r_mid) * s)].mean()
    assert ring > background.mean() + 30  # the ring is lit
    halo = img[row, int((80 + bead.radius_um * 1.15) * s)].mean()
    assert halo > img[row, int((80 + bead.radius_um * 0.8) * s)].mean() + 20  # bright halo
    corner = render_microscope(small_config, _snapshot(small_config, [])).astype(int)
    assert corner[2, 2].mean() < corner[H // 2, W // 2].mean() - 10  # vignetting


def test_microscope_is_deterministic_and_noise_needs_a_generator(small_config):
    snap = _snapshot(
        small_config, [(0, (50.0, 60.0), (52.0, 60.0), ACTIVE)], debris=[(100, 100, 3)]
    )
    a = render_microscope(small_config, snap)
    np.testing.assert_array_equal(a, render_microscope(small_config, snap))
    noisy = [
        render_microscope(small_config, snap, noise_std=0.05, rng=np.random.default_rng(7))
        for _ in range(2)
    ]
    np.testing.assert_array_equal(*noisy)
    assert not np.array_equal(noisy[0], a)
    with pytest.raises(ValueError, match="rng"):
        render_microscope(small_config, snap, noise_std=0.05)
    with pytest.raises(ValueError, match="noise_std"):
        render_microscope(small_config, snap, noise_std=-1.0)


def test_microscope_render_mode_of_the_env():
    env = oet_gym.parallel_env(**SMALL, render_mode="microscope")
    env.reset(seed=3)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (H, W, 3)
    assert 90 < np.median(frame) < 160


# ---------------------------------------------------------------------------- human
@pytest.fixture
def dummy_video(monkeypatch):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")


def test_pettingzoo_render_test_aec(dummy_video):
    from pettingzoo.test import render_test

    render_test(lambda render_mode=None: oet_gym.env(**SMALL, render_mode=render_mode))


def test_human_mode_with_a_headless_driver_is_silent(dummy_video):
    env = oet_gym.parallel_env(**SMALL, render_mode="human")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        obs, _ = env.reset(seed=0)  # draws the window
        env.step(_moves(env, obs))
        assert env.render() is None
    assert env._renderer.last_frame.shape == (H, W, 3)
    env.close()


def test_human_mode_without_a_display_falls_back_offscreen_with_a_warning(monkeypatch):
    pytest.importorskip("pygame")
    for var in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setattr(render, "_warned_headless", False)
    env = oet_gym.parallel_env(**SMALL, render_mode="human")
    with pytest.warns(RuntimeWarning, match="no display"):
        obs, _ = env.reset(seed=0)
    env.step(_moves(env, obs))
    assert env.render() is None
    frame = env._renderer.last_frame
    assert frame.dtype == np.uint8 and frame.shape == (H, W, 3)
    env.close()


def test_human_mode_without_pygame_names_the_extra(monkeypatch):
    from gymnasium.error import DependencyNotInstalled

    monkeypatch.setitem(sys.modules, "pygame", None)
    env = oet_gym.parallel_env(**SMALL, render_mode="human")  # building needs no pygame
    with pytest.raises(DependencyNotInstalled, match=r"oet-gym\[render\]"):
        env.reset(seed=0)


def test_heavy_libraries_are_imported_only_when_used():
    code = (
        "import sys, oet_gym, oet_gym.render, oet_gym.plots, oet_gym.wrappers\n"
        "env = oet_gym.parallel_env(bead_counts=(1, 1, 1), grid_shape=(8, 8),"
        " backend='kinematic', render_mode='rgb_array')\n"
        "env.reset(seed=0); env.render()\n"
        "print(sorted(m for m in ('pygame', 'matplotlib') if m in sys.modules))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "[]"


# ---------------------------------------------------------------------------- recording
def _run(env, steps=None):
    obs, _ = env.reset(seed=0)
    n, infos = 0, {}
    while env.agents and (steps is None or n < steps):
        obs, _, _, _, infos = env.step(_moves(env, obs))
        n += 1
    return n, infos


def test_record_episode_writes_a_playable_gif(tmp_path):
    import imageio.v3 as iio

    from oet_gym.wrappers import RecordEpisode

    env = RecordEpisode(oet_gym.parallel_env(**{**SMALL, "max_steps": 6}), tmp_path / "vid")
    n, infos = _run(env)
    path = tmp_path / "vid" / "episode-0000.gif"
    assert env.written == [path] and path.is_file()
    assert all(info["recording"] == [path] for info in infos.values())
    frames = iio.imread(path, index=None)
    assert frames.shape == (n + 1, H, W, 3)
    assert iio.immeta(path, index=0)["duration"] == 250  # render_fps 4
    env.close()
    assert env.written == [path]  # nothing left to write


def test_record_episode_mp4_microscope_and_trigger(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    import imageio.v3 as iio

    from oet_gym.wrappers import RecordEpisode

    env = RecordEpisode(
        oet_gym.parallel_env(**{**SMALL, "max_steps": 5}),
        tmp_path,
        formats=("gif", "mp4"),
        style="microscope",
        px_per_um=1.0,
        episode_trigger=lambda k: k % 2 == 1,
        fps=8,
    )
    _run(env)
    assert env.written == []  # episode 0 not recorded
    n, _ = _run(env, steps=3)
    env.close()  # the unfinished episode is written on close
    assert [p.name for p in env.written] == ["episode-0001.gif", "episode-0001.mp4"]
    frames = list(iio.imiter(tmp_path / "episode-0001.mp4", plugin="FFMPEG"))
    assert len(frames) == n + 1 and frames[0].shape == (160, 160, 3)


def test_gym_record_episode(tmp_path):
    import gymnasium
    import imageio.v3 as iio

    from oet_gym.wrappers import GymRecordEpisode

    env = GymRecordEpisode(gymnasium.make("OET-v0", **{**SMALL, "max_steps": 4}), tmp_path)
    env.reset(seed=0)
    done, n, info = False, 0, {}
    while not done:
        _, _, term, trunc, info = env.step(env.action_space.sample())
        done, n = term or trunc, n + 1
    assert info["recording"] == [tmp_path / "episode-0000.gif"]
    assert iio.imread(info["recording"][0], index=None).shape[1:] == (H, W, 3)
    env.close()


def test_recording_bad_arguments(tmp_path, monkeypatch):
    from gymnasium.error import DependencyNotInstalled

    from oet_gym.wrappers import RecordEpisode, write_video

    base = oet_gym.parallel_env(**SMALL)
    with pytest.raises(ValueError, match="formats"):
        RecordEpisode(base, tmp_path, formats=("avi",))
    with pytest.raises(ValueError, match="fps"):
        RecordEpisode(base, tmp_path, fps=0)
    with pytest.raises(ValueError, match="suffix"):
        write_video([np.zeros((4, 4, 3), np.uint8)], tmp_path / "x.avi", 4)
    with pytest.raises(ValueError, match="no frames"):
        write_video([], tmp_path / "x.gif", 4)
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda name, *a: None if name == "imageio_ffmpeg" else find_spec(name, *a),
    )
    with pytest.raises(DependencyNotInstalled, match="imageio-ffmpeg"):
        RecordEpisode(base, tmp_path, formats=("mp4",))


# ---------------------------------------------------------------------------- plots
def test_distance_to_goal_is_eq_11(small_config):
    from oet_gym.plots import distance_to_goal

    # Goals are cell (0, 0) (centre (5, 5) µm) for every bead of the hand-made snapshot.
    beads = [(0, (8.0, 9.0), None, ACTIVE), (0, (5.0, 15.0), None, ACTIVE)]
    beads.append((2, (65.0, 85.0), None, ESCAPED))
    d = distance_to_goal([_snapshot(small_config, beads)])
    np.testing.assert_allclose(d, [[5.0 + 10.0, 0.0, 100.0]])


def test_trajectory_recorder_with_run_episode_and_plots(tmp_path):
    pytest.importorskip("matplotlib")
    from oet_agents import GreedyPolicy, run_episode
    from oet_gym.plots import TrajectoryRecorder, plot_distance_to_goal, plot_trajectories

    env = oet_gym.parallel_env(**{**SMALL, "max_steps": 12})
    recorder = TrajectoryRecorder(control_period_s=env.config.control_period_s)
    run_episode(env, GreedyPolicy(), seed=0, on_step=recorder)
    steps = len(recorder)
    assert recorder[0].step == 0 and recorder.bead_positions().shape == (steps, 6, 2)
    run_episode(env, GreedyPolicy(), seed=1, on_step=recorder)  # a new episode replaces
    assert recorder[0].step == 0 and len(recorder) == recorder[-1].step + 1
    assert render.TrajectoryRecorder is TrajectoryRecorder

    fig = plot_trajectories(recorder, tmp_path / "traj.png")
    assert (tmp_path / "traj.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(fig.axes[0].lines) >= 6  # one line per bead at least
    fig = plot_distance_to_goal(recorder, tmp_path / "dist.png")
    assert (tmp_path / "dist.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ax = fig.axes[0]
    marks = [s.step for s in recorder if s.assigned_this_step and s.step > 0]
    vlines = [ln for ln in ax.lines if ln.get_linestyle() == ":"]
    assert len(vlines) == len(marks) and marks  # T_G = 4: re-assignments within 12 steps
    assert ax.get_xlabel() == "time (s)"
    np.testing.assert_allclose(vlines[0].get_xdata()[0], marks[0] * 0.5)


def test_plots_need_a_history_and_name_the_extra(monkeypatch, tmp_path):
    from oet_gym.plots import plot_distance_to_goal, plot_trajectories

    with pytest.raises(ValueError, match="empty"):
        plot_trajectories([], tmp_path / "x.png")
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    snap = _snapshot(oet_gym.make_config(**SMALL), [(0, (5.0, 5.0), None, ACTIVE)])
    with pytest.raises(ImportError, match=r"oet-gym\[plot\]"):
        plot_distance_to_goal([snap])
