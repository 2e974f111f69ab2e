"""Fault injection on the simulated rig: every fault holds, reports, recovers or ends cleanly."""

import numpy as np
import pytest

pytest.importorskip("cv2")

import oet_gym
from oet_gym.rig import FaultyCamera, SimulatedRig
from tests.conftest import SMALL

TASK = {k: v for k, v in SMALL.items() if k != "backend"}
FRAMES = 15  # camera frames per control period (0.5 s at 30 fps)


def _env(camera_faults=None, seed=0):
    sim = SimulatedRig(seed=seed, **TASK)
    dev = sim.devices()
    if camera_faults is not None:
        dev["camera"] = FaultyCamera(dev["camera"], **camera_faults)
    env = oet_gym.rig_env(**dev, **TASK)
    obs, infos = env.reset(seed=0)
    return sim, env, obs, infos


def _stop(env):
    return {a: 0 for a in env.agents}


def _kinds(infos, agent):
    return infos[agent]["rig"]["faults"]


def test_no_faults_in_a_quiet_step():
    _sim, env, _, infos = _env()
    assert all(i["rig"]["faults"] == () for i in infos.values())
    _, _, _, _, infos = env.step(_stop(env))
    assert all(i["rig"]["faults"] == () and i["rig"]["held_frames"] == 0 for i in infos.values())
    env.close()


def test_dropped_frame_holds_traps_reports_and_recovers():
    # grab 0 is the reset's frame; grabs 3 and 4 are frames of the first step
    _sim, env, _, _ = _env({"drop": {3, 4}})
    before = env.snapshot.trap_positions_um.copy()
    _, _, term, _, infos = env.step({a: 4 for a in env.agents})  # all RIGHT
    a = env.possible_agents[0]
    assert "dropped_frame" in _kinds(infos, a)
    assert infos[a]["rig"]["held_frames"] == 2 and infos[a]["rig"]["camera_ok"]
    assert not any(term.values()) and len(env.agents) == 6
    moved = env.snapshot.trap_positions_um - before
    np.testing.assert_allclose(moved[:, 0], 10.0, atol=1.5)  # still got there
    _, _, _, _, infos = env.step(_stop(env))
    assert _kinds(infos, a) == ()
    env.close()


def test_late_frame_holds_traps_and_is_reported():
    _sim, env, _, _ = _env({"late": {5}})
    _, _, term, _, infos = env.step(_stop(env))
    assert all("late_frame" in _kinds(infos, a) for a in infos)
    assert not any(term.values())
    env.close()


def test_missed_detection_holds_that_trap_only_and_recovers():
    sim, env, _, _ = _env()
    start = sim.frame_index
    sim.hide_bead(2, range(start + 3, start + 6))  # 3 frames < max_missed_frames
    _, _, term, _, infos = env.step({a: 2 for a in env.agents})  # all DOWN
    agent = env.possible_agents[2]
    assert _kinds(infos, agent) == ("missed_detection",)
    assert infos[agent]["rig"]["held_frames"] == 3
    others = [a for a in infos if a != agent]
    assert all(infos[a]["rig"]["held_frames"] == 0 for a in others)
    assert not any(term.values()) and len(env.agents) == 6
    _, _, _, _, infos = env.step(_stop(env))
    assert _kinds(infos, agent) == ()
    env.close()


def test_spurious_detection_is_ignored_for_tracking_and_becomes_an_impurity():
    sim, env, _, _ = _env()
    start = sim.frame_index
    snap = env.snapshot
    # a free spot far from every bead
    grid = np.stack(np.meshgrid(np.arange(20, 150, 10.0), np.arange(20, 150, 10.0)), -1)
    grid = grid.reshape(-1, 2)
    far = np.linalg.norm(grid[:, None] - snap.bead_positions_um[None], axis=-1).min(axis=1)
    spot = grid[np.argmax(far)]
    sim.add_spurious(tuple(spot), 7.5, range(start, start + FRAMES + 1))
    before = snap.bead_positions_um.copy()
    _, _, term, _, infos = env.step(_stop(env))
    assert all("spurious_detection" in _kinds(infos, a) for a in infos)
    np.testing.assert_allclose(env.snapshot.bead_positions_um, before, atol=1.0)
    debris = env.snapshot.debris
    assert len(debris) >= 1 and np.linalg.norm(debris[:, :2] - spot, axis=1).min() < 1.5
    assert not any(term.values())
    env.close()


def test_bead_lost_from_its_trap_ends_that_agent_only():
    sim, env, _, _ = _env()
    start = sim.frame_index
    sim.kick_bead(0, start + 2, force_pn=(0.0, 400.0))
    agent = env.possible_agents[0]
    _, _, term, _, infos = env.step(_stop(env))
    assert term[agent] and infos[agent]["event"] == "escape"
    assert "lost_bead" in _kinds(infos, agent)
    assert agent not in env.agents and len(env.agents) == 5
    assert not env.backend._on[0]  # its trap was switched off
    assert all(not term[a] for a in env.agents)
    _, _, term, _, infos = env.step(_stop(env))  # the loop goes on
    assert len(env.agents) == 5
    env.close()
    assert sim.projector.is_blank


def test_dead_camera_holds_traps_and_ends_every_agent_cleanly():
    sim, env, _, _ = _env({"dead_from": 4})
    traps = env.snapshot.trap_positions_um.copy()
    _, _, term, _trunc, infos = env.step({a: 4 for a in env.agents})
    assert all(term.values())
    assert all(i["event"] == "escape" for i in infos.values())
    assert all(
        "camera_dead" in i["rig"]["faults"] and not i["rig"]["camera_ok"] for i in infos.values()
    )
    assert env.agents == []
    # traps stopped where they were when the camera died (a few frames into the move)
    assert np.abs(env.snapshot.trap_positions_um - traps).max() < 3.0
    env.close()
    assert sim.projector.is_blank


def test_close_blanks_the_projector_even_when_closing_a_device_fails():
    sim, env, _, _ = _env()

    class Broken:
        def close(self):
            raise RuntimeError("usb gone")

    env.backend.stage = Broken()
    assert not sim.projector.is_blank
    with pytest.raises(RuntimeError, match="usb gone"):
        env.close()
    assert sim.projector.is_blank
