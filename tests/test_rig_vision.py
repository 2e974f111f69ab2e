"""Rig vision on simulated frames: accuracy, bead types, tracking through crossings, impurities."""

import numpy as np
import pytest

pytest.importorskip("cv2")

import oet_gym
from oet_gym.rig import (
    BeadTracker,
    RingRenderer,
    SimulatedRig,
    detect_beads,
    detect_impurities,
    detect_rings,
)
from oet_gym.sim.world import World


@pytest.fixture(scope="module")
def rig():
    rig = SimulatedRig(seed=11, bead_counts=(7, 7, 6))  # default optics, 320 µm workspace
    rig.fitted = rig.calibrate()
    return rig


def _layouts(n):
    env = oet_gym.parallel_env(bead_counts=(7, 7, 6), backend="kinematic")
    for seed in range(n):
        env.reset(seed=seed)
        yield env.snapshot.bead_positions_um.copy(), np.asarray(env.snapshot.agent_types)


def test_detection_accuracy_and_types_at_default_optics(rig):
    cal = rig.fitted
    radii = np.array([b.radius_um for b in rig.config.bead_types])
    rings = RingRenderer(rig.config, cal)
    errors, type_ok, counts = [], [], []
    rng = np.random.default_rng(0)
    for pos, types in _layouts(6):
        for _ in range(4):
            # beads a little off their ring centres, as when moving
            shown = pos + rng.normal(0, 1.5, pos.shape)
            rig.projector.show(rings.render(shown, types))
            beads = pos + rng.normal(0, 0.3, pos.shape)
            det = detect_beads(rig.render_beads(beads, types), cal, radii)
            d = np.linalg.norm(beads[:, None] - det.positions_um[None], axis=-1)
            errors += d.min(axis=0).tolist()
            type_ok += (types[d.argmin(axis=0)] == det.types).tolist()
            counts.append(len(det))
    errors = np.array(errors)
    assert np.median(errors) < 0.5  # µm
    assert np.mean(type_ok) >= 0.99
    assert np.mean(np.array(counts) == 20) >= 0.95
    assert errors.max() < 5.0  # no detection away from every bead


def test_two_same_type_beads_passing_closely_keep_their_identities(rig):
    """200 frames: ps15 pairs in lanes 16 µm apart (1 µm gap) pass each other head-on."""
    cal = rig.fitted
    radii = np.array([b.radius_um for b in rig.config.bead_types])
    rig.projector.blank()
    types = np.array([1, 1, 1, 1])
    start = np.array([[40.0, 100.0], [280.0, 116.0], [40.0, 200.0], [280.0, 216.0]])
    vel = np.array([[1.2, 0.0], [-1.2, 0.0], [1.2, 0.05], [-1.2, -0.05]])  # µm per frame
    tracker = BeadTracker(start, types, gate_um=6.0)
    swaps = 0
    for k in range(1, 201):
        truth = start + k * vel
        det = detect_beads(rig.render_beads(truth, types, rings=False), cal, radii)
        upd = tracker.update(det)
        err = np.linalg.norm(upd.positions_um - truth, axis=1)
        swaps += int((err > 8.0).any())
        assert upd.detected.sum() >= 3
    assert swaps == 0
    np.testing.assert_allclose(tracker.positions, start + 200 * vel, atol=0.5)


def test_tracker_gating_and_spurious_detections():
    from oet_gym.rig.vision import Detections

    tracker = BeadTracker(np.array([[0.0, 0.0], [50.0, 0.0]]), np.array([0, 2]), gate_um=5.0)
    det = Detections(
        centres_px=np.zeros((3, 2)),
        radii_px=np.zeros(3),
        positions_um=np.array([[51.0, 0.5], [1.0, 0.0], [20.0, 0.0]]),
        radii_um=np.array([10.0, 5.0, 5.0]),
        types=np.array([2, 0, 0]),
    )
    upd = tracker.update(det)
    assert upd.detected.tolist() == [True, True]
    np.testing.assert_allclose(upd.positions_um, [[1.0, 0.0], [51.0, 0.5]])
    assert upd.spurious.tolist() == [2]
    # a detection of the wrong type or beyond the gate is not taken
    det2 = Detections(
        np.zeros((2, 2)),
        np.zeros(2),
        np.array([[1.0, 0.0], [60.0, 0.0]]),
        np.zeros(2),
        np.array([2, 2]),
    )
    upd = tracker.update(det2)
    assert upd.detected.tolist() == [False, False]
    assert upd.missed_frames.tolist() == [1, 1]


def test_impurities_are_found_and_beads_are_not(rig):
    cal = rig.fitted
    rig.projector.blank()
    types = np.array([0, 2])
    beads = np.array([[100.0, 100.0], [200.0, 150.0]])
    rig.prepare(beads, types)
    debris = np.array([[60.0, 220.0, 3.0], [250.0, 60.0, 4.0]])
    w = rig.world
    rig.world = World(
        rig.config.physics,
        rig.config.bead_types,
        rig.config.workspace_um,
        beads,
        types,
        debris_positions=debris[:, :2],
        debris_radii=debris[:, 2],
        brownian=False,
    )
    img = rig._render(0)
    rig.world = w
    found = detect_impurities(img, cal, beads, np.array([5.0, 10.0]))
    assert len(found) == 2
    order = np.argsort(found[:, 0])
    np.testing.assert_allclose(found[order, :2], debris[:, :2], atol=1.0)
    np.testing.assert_allclose(found[order, 2], debris[:, 2], atol=1.5)


def test_rings_read_back_from_projector_images(rig):
    cal = rig.true_calibration
    rings = RingRenderer(rig.config, cal)
    pos, types = next(iter(_layouts(1)))
    inner = np.array([rig.config.physics.ring_inner_radius(b) for b in rig.config.bead_types])
    found, r_in = detect_rings(rings.render(pos, types), cal, inner)
    assert len(found) == len(pos)
    d = np.linalg.norm(pos[:, None] - found[None], axis=-1)
    assert d.min(axis=1).max() < 0.3  # µm
    np.testing.assert_allclose(np.sort(r_in), np.sort(inner[types]), atol=1.0)


def test_bad_frames_are_refused_by_name(rig):
    radii = np.array([5.0, 7.5, 10.0])
    with pytest.raises(ValueError, match="uint8 or uint16"):
        detect_beads(np.zeros((50, 50), np.float64), rig.fitted, radii)
    with pytest.raises(ValueError, match="but the calibration is for"):
        detect_beads(np.zeros((50, 50), np.uint8), rig.fitted, radii)
