"""rig_env over the simulated rig: the simulated env's interface, the expert on both, API test."""

import subprocess
import sys

import gymnasium
import numpy as np
import pytest

pytest.importorskip("cv2")

import oet_gym
from oet_gym.rig import RigBackend, SimulatedRig
from tests.conftest import SMALL

TASK = {k: v for k, v in SMALL.items() if k != "backend"}


def _rig_env(seed=0, **extra):
    sim = SimulatedRig(seed=seed, **TASK)
    return sim, oet_gym.rig_env(**sim.devices(), **TASK, **extra)


def _run(env, policy, seed):
    obs, infos = env.reset(seed=seed)
    policy.reset(seed=seed)
    events, steps = [], 0
    while env.agents:
        obs, _, _, _, infos = env.step(policy.act(obs, infos))
        events += [i["event"] for i in infos.values() if i["event"] != "none"]
        steps += 1
    return events, steps, env.snapshot


def test_rig_env_has_the_simulated_envs_spaces_infos_and_snapshot():
    sim, rig = _rig_env()
    ref = oet_gym.parallel_env(**TASK)
    assert isinstance(rig.backend, RigBackend) and rig.backend.deterministic is False
    assert rig.possible_agents == ref.possible_agents
    for a in ref.possible_agents:
        assert rig.observation_space(a) == ref.observation_space(a)
        assert rig.action_space(a) == ref.action_space(a)
        assert rig.observation_space(a) is rig.observation_space(a)
    obs_r, info_r = rig.reset(seed=2)
    obs_s, info_s = ref.reset(seed=2)
    for a in ref.possible_agents:
        assert rig.observation_space(a).contains(obs_r[a])
        assert set(info_r[a]) == set(info_s[a]) | {"rig"}
        for key in info_s[a]:
            assert type(info_r[a][key]) is type(info_s[a][key])
    snap_r, snap_s = rig.snapshot, ref.snapshot
    assert type(snap_r) is type(snap_s)
    for name in snap_s.__dataclass_fields__:
        a, b = getattr(snap_r, name), getattr(snap_s, name)
        if isinstance(b, np.ndarray):
            assert a.shape == b.shape and a.dtype == b.dtype, name
    # the same seed gives the same task: starts, goals, observations of the first step
    np.testing.assert_array_equal(snap_r.cells, snap_s.cells)
    np.testing.assert_array_equal(snap_r.goals, snap_s.goals)
    for a in ref.possible_agents:
        np.testing.assert_array_equal(obs_r[a]["maps"], obs_s[a]["maps"])
    frame = rig.backend.last_frame
    assert frame.image.shape == rig.backend.calibration.camera_size[::-1]
    assert len(rig.backend.last_detections) == len(ref.possible_agents)
    # the rig found the beads where the simulated chip has them
    np.testing.assert_allclose(snap_r.bead_positions_um, sim.world.bead_positions, atol=0.5)
    rig.close()
    assert sim.projector.is_blank


def test_the_same_expert_policy_completes_the_same_seeded_task_on_sim_and_rig():
    from oet_agents.policy import make_policy

    policy = make_policy("cbs")
    sim_env = oet_gym.parallel_env(**TASK, backend="physics")
    _, rig_env = _rig_env()
    for env in (sim_env, rig_env):
        events, steps, snap = _run(env, policy, seed=0)
        assert set(events) == {"arrived"}, events
        assert (np.asarray(snap.status) == 1).all()
        assert steps < TASK["max_steps"]
    # the traps ended on their cells (PSMC settled) and the beads in them
    centres = (snap.cells[:, ::-1] + 0.5) * snap.cell_um
    assert np.abs(snap.trap_positions_um - centres).max() < 1.5
    assert np.abs(snap.bead_positions_um - centres).max() < 2.5
    rig_env.close()


def test_pettingzoo_parallel_api_test_passes_on_the_rig_env():
    from pettingzoo.test import parallel_api_test

    _, env = _rig_env(seed=1)
    parallel_api_test(env, num_cycles=8)
    env.close()


def test_oetrig_v0_is_registered_nondeterministic_and_runs_on_a_simulated_rig():
    spec = gymnasium.spec("OETRig-v0")
    assert spec.nondeterministic is True
    env = gymnasium.make("OETRig-v0", **TASK, rig_seed=0)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    obs, _reward, _term, _trunc, info = env.step(np.zeros(6, dtype=np.int64))
    assert info["rig"].frames == 15 and info["rig"].camera_ok
    env.close()


def test_rig_env_needs_a_calibration_for_real_devices():
    from oet_gym.rig import ReplayCamera

    sim = SimulatedRig(seed=0, **TASK)
    cam = ReplayCamera([np.zeros((64, 64), np.uint8)])
    with pytest.raises(ValueError, match="needs calibration="):
        oet_gym.rig_env(camera=cam, projector=sim.projector, **TASK)


def test_import_oet_gym_does_not_need_opencv():
    code = (
        "import sys; sys.modules['cv2'] = None\n"
        "import oet_gym, gymnasium\n"
        "gymnasium.make('OET-v0', backend='kinematic')\n"
        "try:\n"
        "    oet_gym.rig_env(camera=None, projector=None)\n"
        "except ImportError as e:\n"
        "    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "pip install 'oet-gym[rig]'" in out.stdout


def test_reset_catches_beads_where_they_are_and_carries_them_to_the_starts():
    """The hardware path: beads are not at the requested starts; the traps carry them."""
    sim = SimulatedRig(seed=4, **TASK)
    dev = sim.devices()

    class Offset:  # an operator who put every bead 4 µm right and 3 µm down of its start
        def prepare(self, positions, types, rng):
            sim.prepare(positions + np.array([4.0, 3.0]), types, rng)

    cfg = oet_gym.make_config(**TASK)
    backend = RigBackend(cfg, dev["camera"], dev["projector"], dev["calibration"], scene=Offset())
    ref = oet_gym.parallel_env(cfg)
    ref.reset(seed=0)
    starts = ref.snapshot.trap_positions_um
    state = backend.reset(starts, np.asarray(ref.snapshot.agent_types), np.random.default_rng(0))
    np.testing.assert_allclose(state.trap_positions, starts, atol=0.5)
    np.testing.assert_allclose(state.bead_positions, starts, atol=1.5)
    np.testing.assert_allclose(sim.world.bead_positions, starts, atol=1.5)
    assert state.trapped.all() and sim.world.trapped.all()
    backend.close()
    assert sim.projector.is_blank


def test_reset_names_the_type_when_beads_are_missing():
    from oet_gym.rig import ReplayCamera

    sim = SimulatedRig(seed=0, **TASK)
    cal = sim.calibrate()
    w, h = cal.camera_size
    empty = ReplayCamera([np.full((h, w), 140, np.uint8)] * 3)
    cfg = oet_gym.make_config(**TASK)
    backend = RigBackend(cfg, empty, sim.projector, cal)
    with pytest.raises(RuntimeError, match="2 ps10 bead"):
        backend.reset(np.array([[30.0, 30.0], [80.0, 80.0]]), np.array([0, 0]), None)


def test_impurities_on_the_chip_reach_the_snapshot_without_faults():
    task = {**TASK, "disturbances": {"impurity_count": 3}}
    sim = SimulatedRig(seed=0, **task)
    env = oet_gym.rig_env(**sim.devices(), **task)
    env.reset(seed=1)
    for _ in range(2):
        _, _, _, _, infos = env.step({a: 0 for a in env.agents})
        assert all(i["rig"]["faults"] == () for i in infos.values())
    seen = env.snapshot.debris
    truth = np.column_stack([sim.world.debris_positions, sim.world.debris_radii])
    assert len(seen) == len(truth) == 3
    d = np.linalg.norm(truth[:, None, :2] - seen[None, :, :2], axis=-1)
    assert d.min(axis=1).max() < 1.0
    np.testing.assert_allclose(seen[d.argmin(axis=1), 2], truth[:, 2], atol=1.0)
    env.close()
