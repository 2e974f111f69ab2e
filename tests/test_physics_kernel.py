"""The numba kernel against the numpy reference of ``World.run`` on identical noise.

Both engines get the same world, the same ring paths and generators with the same seed
(the kernel's caller draws the noise the numpy path would draw), so they must report the
same events and trapped flags, leave the generator in the same state and agree on every
position to rounding (numpy's SIMD exp/tanh/abs and pairwise sums round differently from
the kernel's scalar loops: ≈ 1e-13 µm measured; tolerance 1e-9 µm).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from oet_gym.backends.sim import SimBackend
from oet_gym.config import DisturbanceConfig, OETConfig, PhysicsConfig, default_bead_types
from oet_gym.sim import World
from oet_gym.sim import world as world_module

PH = PhysicsConfig()
TYPES = default_bead_types()
TOL_UM = 1e-9


def assert_same_result(a, b) -> None:
    """RunResults of the two engines: identical events, numbers to rounding."""
    assert a.substeps == b.substeps
    assert a.contacts == b.contacts
    assert len(a.escapes) == len(b.escapes)
    for x, y in zip(a.escapes, b.escapes, strict=True):
        assert (x.bead, x.substep, x.time_s, x.ring, x.cause) == (
            y.bead,
            y.substep,
            y.time_s,
            y.ring,
            y.cause,
        )
        np.testing.assert_array_equal(x.ring_positions, y.ring_positions)
        np.testing.assert_allclose(x.bead_position, y.bead_position, rtol=0, atol=TOL_UM)
        assert x.offset_um == pytest.approx(y.offset_um, abs=TOL_UM)
        assert x.vertical_force_pn == pytest.approx(y.vertical_force_pn, abs=1e-9)
    assert (a.trajectory is None) == (b.trajectory is None)
    if a.trajectory is not None:
        ta, tb = a.trajectory, b.trajectory
        np.testing.assert_array_equal(ta.time_s, tb.time_s)
        np.testing.assert_array_equal(ta.ring_positions, tb.ring_positions)
        np.testing.assert_array_equal(ta.trapped, tb.trapped)
        for name in ("bead_positions", "debris_positions"):
            u, v = getattr(ta, name), getattr(tb, name)
            assert u.shape == v.shape
            np.testing.assert_allclose(u, v, rtol=0, atol=TOL_UM)


def assert_same_world(a: World, b: World) -> None:
    np.testing.assert_allclose(a.bead_positions, b.bead_positions, rtol=0, atol=TOL_UM)
    np.testing.assert_allclose(a.debris_positions, b.debris_positions, rtol=0, atol=TOL_UM)
    np.testing.assert_array_equal(a.trapped, b.trapped)
    np.testing.assert_array_equal(a.ring_on, b.ring_on)
    np.testing.assert_array_equal(a.ring_positions, b.ring_positions)
    assert a.time_s == b.time_s


def twins(*args, **kwargs) -> tuple[World, World]:
    return World(*args, engine="numba", **kwargs), World(*args, engine="numpy", **kwargs)


def run_both(worlds, rngs, path, **kwargs) -> None:
    results = [w.run(path, g, **kwargs) for w, g in zip(worlds, rngs, strict=True)]
    assert_same_result(*results)
    assert_same_world(*worlds)
    assert rngs[0].bit_generator.state == rngs[1].bit_generator.state
    return results[0]


def random_scene(rng: np.random.Generator, n: int, k: int, size: float, gap: float):
    """n beads (random types) at least ``gap`` apart edge to edge, k debris discs."""
    types = rng.integers(0, 3, size=n)
    radii = np.array([TYPES[t].radius_um for t in types])
    pos: list[np.ndarray] = []
    while len(pos) < n:
        r = radii[len(pos)]
        p = rng.uniform(r + 5.0, size - r - 5.0, size=2)
        if all(np.linalg.norm(p - q) > r + radii[i] + gap for i, q in enumerate(pos)):
            pos.append(p)
    d_pos: list[np.ndarray] = []
    d_rad = rng.uniform(1.0, 4.0, size=k)
    while len(d_pos) < k:
        r = d_rad[len(d_pos)]
        p = rng.uniform(r, size - r, size=2)
        clear = all(np.linalg.norm(p - q) > r + radii[i] for i, q in enumerate(pos))
        if clear and all(np.linalg.norm(p - q) > r + d_rad[i] for i, q in enumerate(d_pos)):
            d_pos.append(p)
    vel = rng.uniform(-5.0, 5.0, size=(k, 2))
    return np.array(pos), types, np.array(d_pos).reshape(k, 2), d_rad, vel


def ring_walk(rng: np.random.Generator, start: np.ndarray, speed: float, steps: int):
    """Every ring moves straight at up to ``speed`` µm/s in its own random direction."""
    angle = rng.uniform(0.0, 2.0 * np.pi, size=len(start))
    v = rng.uniform(0.0, speed, size=len(start))[:, None] * np.stack(
        [np.cos(angle), np.sin(angle)], axis=1
    )
    t = (np.arange(1, steps + 1) * PH.substep_s)[:, None, None]
    return start[None] + t * v[None]


def test_numba_is_the_default_engine_and_unknown_engines_are_refused() -> None:
    world = World(PH, TYPES, (100.0, 100.0), np.array([[50.0, 50.0]]), np.array([0]))
    assert world.engine == world_module.DEFAULT_ENGINE == "numba"
    with pytest.raises(ValueError, match="engine"):
        World(PH, TYPES, (100.0, 100.0), np.array([[50.0, 50.0]]), np.array([0]), engine="x")
    with pytest.raises(ValueError, match="engine"):
        SimBackend(OETConfig(safe_distances="geometric"), engine="x")


@pytest.mark.parametrize("brownian", [True, False])
@pytest.mark.parametrize("seed", range(4))
def test_random_worlds_match_the_reference(seed: int, brownian: bool) -> None:
    # Crowded beads (edges 2-12 µm apart: foreign rings lift and push), debris, rings that
    # move up to 2.5x a bead's escape speed, releases and switched-off rings in between,
    # an external force that piles bodies up, recorded runs.
    rng = np.random.default_rng(seed)
    pos, types, d_pos, d_rad, vel = random_scene(rng, 12, 8, 200.0, rng.uniform(2.0, 12.0))
    worlds = twins(
        PH,
        TYPES,
        (200.0, 200.0),
        pos,
        types,
        debris_positions=d_pos,
        debris_radii=d_rad,
        debris_velocities=vel,
        brownian=brownian,
    )
    rngs = [np.random.default_rng(100 + seed) for _ in range(2)]
    escapes = contacts = 0
    for period in range(8):
        path = ring_walk(rng, worlds[0].ring_positions, 200.0 if period % 3 == 2 else 60.0, 20)
        kwargs = {"record": period % 2 == 0}
        if period == 5:
            centre = np.array([100.0, 100.0])
            bodies = np.concatenate([worlds[0].bead_positions, worlds[0].debris_positions])
            push = centre - bodies
            kwargs["external_force"] = 5.0 * push / np.linalg.norm(push, axis=1, keepdims=True)
        result = run_both(worlds, rngs, path, **kwargs)
        escapes += len(result.escapes)
        contacts += len(result.contacts)
        if period == 3:
            for w in worlds:
                w.release_beads([0, 1])
                w.switch_off([2])
    assert escapes > 0 and contacts > 0  # the scenes exercised both


def test_escape_by_leaving_the_ring_and_empty_rings_match() -> None:
    # Without vertical DEP (F_z,max = 0) a bead escapes only on leaving its ring; an empty
    # ring sweeps over the beads; no dipole force (E = 0).
    physics = dataclasses.replace(PH, vertical_force_ratio=0.0, field_strength_v_per_m=0.0)
    beads = np.array([[60.0, 60.0], [120.0, 60.0], [60.0, 130.0]])
    worlds = twins(
        physics,
        TYPES,
        (200.0, 200.0),
        beads,
        np.array([0, 1, 2]),
        ring_positions=np.array([[60.0, 60.0], [120.0, 60.0], [60.0, 130.0], [100.0, 160.0]]),
        ring_type_index=np.array([0, 1, 2, 2]),
        ring_owner=np.array([0, 1, 2, -1]),
    )
    rngs = [np.random.default_rng(7) for _ in range(2)]
    start = worlds[0].ring_positions
    end = start + np.array([[60.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, -120.0]])
    path = start[None] + np.linspace(0.0, 1.0, 41)[1:, None, None] * (end - start)[None]
    result = run_both(worlds, rngs, path, record=True)
    causes = [e.cause for e in result.escapes]
    assert any(c.startswith("left its ring") for c in causes), causes


def test_escape_at_the_check_after_the_last_substep_matches() -> None:
    # A ring that jumps 10 µm in the run's last substep: the bead is lifted in the check
    # after it (substep = len(path)).
    worlds = twins(PH, TYPES, (200.0, 200.0), np.array([[100.0, 100.0]]), np.array([2]))
    rngs = [np.random.default_rng(1) for _ in range(2)]
    path = np.full((5, 1, 2), 100.0)
    path[-1] += [10.0, 0.0]
    result = run_both(worlds, rngs, path, record=True)
    assert [e.substep for e in result.escapes] == [len(path)]


@pytest.mark.parametrize("seed", range(3))
def test_stop_on_escape_leaves_the_generator_where_the_reference_does(seed: int) -> None:
    # The calibration's run: the kernel stops at the same substep and rewinds its noise.
    centre = np.array([[160.0, 160.0]])
    worlds = twins(
        PH,
        TYPES,
        (320.0, 320.0),
        centre,
        np.array([seed % 3]),
        ring_positions=np.array([[160.0, 160.0], [190.0, 160.0]]),
        ring_type_index=np.array([seed % 3, 2]),
        ring_owner=np.array([0, -1]),
    )
    rngs = [np.random.default_rng(seed) for _ in range(2)]
    d = np.arange(30.0, 20.0, -0.025)[1:]
    path = np.stack([np.broadcast_to(centre[0], (len(d), 2)), centre[0] + d[:, None] * [1, 0]], 1)
    result = run_both(worlds, rngs, path, stop_on_escape=True, record=True)
    assert result.escapes and result.substeps < len(path)
    run_both(worlds, rngs, path[:10])  # and they go on alike


def test_walls_and_pile_ups_match() -> None:
    # Free beads and debris pressed into a corner: walls, debris bounces, many contacts.
    rng = np.random.default_rng(11)
    pos, types, d_pos, d_rad, vel = random_scene(rng, 10, 6, 120.0, 1.0)
    worlds = twins(
        PH,
        TYPES,
        (120.0, 120.0),
        pos,
        types,
        debris_positions=d_pos,
        debris_radii=d_rad,
        debris_velocities=vel * 4.0,
    )
    for w in worlds:
        w.switch_off(np.arange(len(pos)))
    rngs = [np.random.default_rng(3) for _ in range(2)]
    bodies = np.concatenate([pos, d_pos])
    push = 10.0 * (np.array([10.0, 10.0]) - bodies) / 120.0
    path = np.repeat(worlds[0].ring_positions[None], 40, axis=0)
    result = run_both(worlds, rngs, path, external_force=push, record=True)
    assert len(result.contacts) >= 5


def test_sim_backend_episode_matches_the_reference() -> None:
    # The benchmark's workload, small: 12 beads on feasible cells, 6 impurities, diagonal
    # moves with a 3x overspeed period; events and states through the backend.
    cfg = OETConfig(
        safe_distances="geometric",
        bead_counts=(4, 4, 4),
        disturbances=DisturbanceConfig(impurity_count=6),
    )
    cells = np.array([[2 + 5 * (i % 4), 2 + 6 * (i // 4)] for i in range(12)])
    pos = (cells + 0.5) * cfg.cell_um
    backends = [SimBackend(cfg, engine=e) for e in ("numba", "numpy")]
    rngs = [np.random.default_rng(5) for _ in range(2)]
    states = [
        b.reset(pos, np.array(cfg.agent_types), g) for b, g in zip(backends, rngs, strict=True)
    ]
    n_events = 0
    for period in range(10):
        step = 30.0 if period == 6 else 10.0 * (-1) ** period
        states = [
            b.step(s.trap_positions + step, g)
            for b, s, g in zip(backends, states, rngs, strict=True)
        ]
        a, b = states
        assert a.events == b.events
        n_events += len(a.events)
        np.testing.assert_allclose(a.bead_positions, b.bead_positions, rtol=0, atol=TOL_UM)
        np.testing.assert_allclose(a.debris_positions, b.debris_positions, rtol=0, atol=TOL_UM)
        np.testing.assert_array_equal(a.trapped, b.trapped)
        np.testing.assert_array_equal(a.trap_positions, b.trap_positions)
        assert a.time_s == b.time_s
    assert n_events > 0
