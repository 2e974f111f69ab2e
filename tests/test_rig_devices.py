"""Rig devices: replay and OpenCV cameras, pygame projector (dummy video), null stage, frames."""

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("cv2")

from oet_gym.rig import (
    CameraError,
    Frame,
    NullStage,
    OpenCVCamera,
    ReplayCamera,
    save_frames,
)
from oet_gym.rig.devices import check_frame


def _frames(n=5, shape=(32, 48)):
    return [np.full(shape, 10 * i, dtype=np.uint8) for i in range(n)]


def test_replay_camera_plays_recorded_frames_then_stops(tmp_path):
    path = save_frames(
        tmp_path / "rec.npz", [Frame(f, 0.1 * i, i) for i, f in enumerate(_frames())]
    )
    with ReplayCamera(path) as cam:
        got = [cam.grab() for _ in range(5)]
        assert [int(f.image[0, 0]) for f in got] == [0, 10, 20, 30, 40]
        assert [f.timestamp_s for f in got] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
        with pytest.raises(CameraError, match="end of the recording"):
            cam.grab()
    with pytest.raises(CameraError, match="after close"):
        cam.grab()


def test_replay_camera_loops_with_increasing_timestamps():
    cam = ReplayCamera(_frames(3), fps=10.0, loop=True)
    stamps = [cam.grab().timestamp_s for _ in range(7)]
    assert np.all(np.diff(stamps) > 0)
    assert stamps[3] == pytest.approx(0.3)


@pytest.mark.parametrize(
    ("frames", "match"),
    [
        ([], "at least one frame"),
        ([np.zeros((32, 32), np.float32)], "uint8 or uint16"),
        ([np.zeros((32, 32, 4), np.uint8)], "grayscale or"),
        ([np.zeros((32, 32), np.uint8), np.zeros((33, 32), np.uint8)], "same shape"),
    ],
)
def test_replay_camera_rejects_bad_frames(frames, match):
    with pytest.raises(ValueError, match=match):
        ReplayCamera(frames)


def test_check_frame_names_the_problem():
    with pytest.raises(ValueError, match="numpy array"):
        check_frame([[1, 2]])
    with pytest.raises(ValueError, match="too small"):
        check_frame(np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="calibration is for 64×32"):
        check_frame(np.zeros((40, 40), np.uint8), (32, 64))
    assert check_frame(np.zeros((20, 30, 3), np.uint8)).shape == (20, 30, 3)


def test_opencv_camera_reads_a_video_file(tmp_path):
    import cv2

    path = str(tmp_path / "clip.avi")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48))
    if not writer.isOpened():
        pytest.skip("no MJPG writer in this OpenCV build")
    for i in range(4):
        writer.write(np.full((48, 64, 3), 40 * i, dtype=np.uint8))
    writer.release()
    with OpenCVCamera(path) as cam:
        frames = [cam.grab() for _ in range(4)]
        assert all(f.image.shape == (48, 64) and f.image.dtype == np.uint8 for f in frames)
        assert [f.index for f in frames] == [0, 1, 2, 3]
        assert abs(int(frames[3].image.mean()) - 120) < 8
        with pytest.raises(CameraError):
            cam.grab()
    with pytest.raises(CameraError, match="cannot open"):
        OpenCVCamera(str(tmp_path / "missing.avi"))


def test_pygame_projector_shows_blanks_and_closes_headless():
    code = (
        "import os; os.environ['SDL_VIDEODRIVER'] = 'dummy'\n"
        "import numpy as np\n"
        "from oet_gym.rig import PygameProjector\n"
        "with PygameProjector(display=0, resolution=(64, 48), fullscreen=False) as p:\n"
        "    p.show(np.full((48, 64), 200, np.uint8))\n"
        "    arr = __import__('pygame').surfarray.array3d(p._screen)\n"
        "    assert arr.shape == (64, 48, 3) and int(arr.max()) == 200\n"
        "    try:\n"
        "        p.show(np.zeros((10, 10), np.uint8))\n"
        "    except ValueError as e:\n"
        "        assert '(48, 64) uint8' in str(e)\n"
        "    else:\n"
        "        raise SystemExit('no error')\n"
        "    p.blank()\n"
        "    assert int(__import__('pygame').surfarray.array3d(p._screen).max()) == 0\n"
        "assert not p._open\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")


def test_null_stage_remembers_and_validates():
    with NullStage() as stage:
        stage.move_to((1.0, 2.0, 3.0))
        assert stage.position() == (1.0, 2.0, 3.0)
        with pytest.raises(ValueError, match=r"\(x, y, z\)"):
            stage.move_to((1.0, 2.0))
