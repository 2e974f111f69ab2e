"""Rig calibration: homography fits, the full projected-pattern calibration, files, errors."""

import json

import numpy as np
import pytest

pytest.importorskip("cv2")

from oet_gym.rig import CalibrationError, RigCalibration, SimulatedRig
from oet_gym.rig.optics import apply_homography, fit_homography
from tests.conftest import SMALL

H_TRUE = np.array([[1.52, -0.03, 12.0], [0.02, 1.49, -7.5], [2e-5, -1e-5, 1.0]])


def test_fit_homography_recovers_a_known_one_from_noisy_points():
    rng = np.random.default_rng(0)
    src = rng.uniform(0, 320, (60, 2))
    dst = apply_homography(H_TRUE, src) + rng.normal(0, 0.1, (60, 2))
    h, rms = fit_homography(src, dst)
    grid = np.stack(np.meshgrid(np.linspace(0, 320, 9), np.linspace(0, 320, 9)), -1).reshape(-1, 2)
    err = np.linalg.norm(apply_homography(h, grid) - apply_homography(H_TRUE, grid), axis=1)
    assert err.max() < 0.1
    assert 0.05 < rms < 0.2  # the noise, reported


def test_fit_homography_rejects_too_few_or_degenerate_points():
    with pytest.raises(CalibrationError, match=">= 4 point pairs"):
        fit_homography(np.zeros((3, 2)), np.zeros((3, 2)))
    line = np.column_stack([np.arange(6.0), np.arange(6.0)])
    with pytest.raises(CalibrationError, match="degenerate"):
        fit_homography(line, line)


@pytest.fixture(scope="module")
def rig_and_calibration():
    rig = SimulatedRig(seed=3, **{k: v for k, v in SMALL.items() if k != "backend"})
    return rig, rig.calibrate()


def test_calibration_from_the_projected_pattern_recovers_the_true_optics(rig_and_calibration):
    rig, cal = rig_and_calibration
    true = rig.true_calibration
    w, h = rig.config.workspace_um
    grid = np.stack(np.meshgrid(np.linspace(0, w, 11), np.linspace(0, h, 11)), -1).reshape(-1, 2)
    cam_err = np.linalg.norm(
        cal.chip_to_camera_points(grid) - true.chip_to_camera_points(grid), axis=1
    )
    proj_err = np.linalg.norm(
        cal.chip_to_projector_points(grid) - true.chip_to_projector_points(grid), axis=1
    )
    assert cam_err.max() < 0.5 and proj_err.max() < 0.5  # pixels
    errors = cal.reprojection_error_px
    assert 0 < errors["camera"] < 0.5 and 0 < errors["projector"] < 0.5
    # each way: the inverses map back
    back = cal.camera_to_chip_points(cal.chip_to_camera_points(grid))
    np.testing.assert_allclose(back, grid, atol=1e-6)
    back = cal.projector_to_chip_points(cal.chip_to_projector_points(grid))
    np.testing.assert_allclose(back, grid, atol=1e-6)
    assert rig.projector.is_blank  # calibration leaves the light off


def test_save_load_round_trip(rig_and_calibration, tmp_path):
    _, cal = rig_and_calibration
    path = cal.save(tmp_path / "cal.json")
    again = RigCalibration.load(path)
    np.testing.assert_allclose(again.camera_to_chip, cal.camera_to_chip)
    np.testing.assert_allclose(again.chip_to_projector, cal.chip_to_projector)
    assert again.camera_size == cal.camera_size and again.projector_size == cal.projector_size
    assert again.reprojection_error_px == pytest.approx(cal.reprojection_error_px)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d.pop("chip_to_projector"), r"missing field\(s\) \['chip_to_projector'\]"),
        (lambda d: d.update(format="other"), "format must be 'oet-gym-rig-calibration'"),
        (lambda d: d.update(version=9), "version 9 is not supported"),
        (lambda d: d.update(camera_to_chip=[[1, 0], [0, 1]]), "camera_to_chip must be a 3×3"),
        (lambda d: d.update(camera_to_chip=[[0] * 3] * 3), "camera_to_chip is singular"),
        (lambda d: d.update(camera_size=[8, 8]), "camera_size must be at least 16×16"),
        (lambda d: d.update(projector_size="big"), r"projector_size must be \[width, height\]"),
    ],
)
def test_bad_calibration_files_name_the_problem(rig_and_calibration, tmp_path, edit, match):
    _, cal = rig_and_calibration
    data = cal.to_dict()
    edit(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match=match):
        RigCalibration.load(path)


def test_unreadable_calibration_files(tmp_path):
    with pytest.raises(CalibrationError, match="no such calibration file"):
        RigCalibration.load(tmp_path / "nope.json")
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="not a JSON calibration file"):
        RigCalibration.load(tmp_path / "x.json")
