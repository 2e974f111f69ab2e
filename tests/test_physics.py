"""Physics of the simulated chip against hand-computed numbers (docs/physics.md, "Tests").

Default parameters (PhysicsConfig()): γ = 6πηr·f_wall = 0.1678 / 0.2516 / 0.3355 pN·s/µm,
F_h,max = 7.5 / 16.875 / 30 pN, F_z,max = 1.5·F_h,max, ρ_sat = 2 µm, ring gap 4 µm,
λ_z = 1 µm, control period 0.5 s in 20 substeps, cell 10 µm.
"""

from __future__ import annotations

import ast
import math
import pathlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oet_gym.backends.base import Backend
from oet_gym.backends.sim import SimBackend
from oet_gym.config import DisturbanceConfig, OETConfig, PhysicsConfig, default_bead_types
from oet_gym.safe_distance import resolve_safe_distances
from oet_gym.sim import World, effective_escape_speed, escape_offset_um, forces, steady_lag_um

PH = PhysicsConfig()
TYPES = default_bead_types()
CFG = OETConfig(safe_distances="geometric")
DIAG_SPEED = math.sqrt(2.0) * CFG.cell_um / CFG.control_period_s  # 28.28 µm/s
RNG = np.random.default_rng


def linear_path(start: np.ndarray, end: np.ndarray, substeps: int) -> np.ndarray:
    frac = (np.arange(1, substeps + 1) / substeps)[:, None, None]
    return start[None] + frac * (end - start)[None]


def lone_world(t: int, *, brownian: bool = True, substep_s: float | None = None) -> World:
    return World(
        PH,
        TYPES,
        (320.0, 320.0),
        np.array([[60.0, 60.0]]),
        np.array([t]),
        brownian=brownian,
        substep_s=substep_s,
    )


# ----------------------------------------------------------------- hand-computed constants


def test_derived_constants_match_the_parameter_sheet() -> None:
    # γ = 6πηr·f_wall, D = k_BT/γ, W = Δρ·(4/3)πr³·g; the sheet's table (f_wall = 1) × 2.
    gamma = [PH.drag(b.radius_um) for b in TYPES]
    assert gamma == pytest.approx([0.1678, 0.2516, 0.3355], abs=1e-4)
    assert [PH.diffusion(b.radius_um) for b in TYPES] == pytest.approx(
        [0.02454, 0.01636, 0.01227], abs=1e-5
    )
    assert [PH.net_weight(b) for b in TYPES] == pytest.approx([0.272, 0.918, 2.177], abs=1e-3)
    # ρ_esc = ρ_e − λ_z·√ln(F_z,max/(W + 10 pN)): 4 − √ln(11.25/10.272) = 3.698 µm for ps10.
    assert [escape_offset_um(PH, b) for b in TYPES] == pytest.approx(
        [3.698, 3.083, 2.857], abs=1e-3
    )
    # v_eff = F_h,max·tanh(ρ_esc/ρ_sat)/γ.
    assert [effective_escape_speed(PH, b) for b in TYPES] == pytest.approx(
        [42.55, 61.18, 79.70], abs=0.01
    )


def test_force_kernels_hand_values() -> None:
    assert forces.push_ramp(np.array([-1.0, 0.0, 1.0, 2.0, 3.0]), 2.0) == pytest.approx(
        [0.0, 0.0, 0.5, 1.0, 1.0]
    )
    peak = np.array([[45.0, 45.0]])
    fz = forces.vertical_force_terms(np.array([[-3.0, 1.0]]), peak, 1.0)
    assert fz[0] == pytest.approx([45.0, 45.0 * math.exp(-1.0)])
    # Dipole: C = 12π ε0 ε_r Re[K]² E² = 2.1089 pN/µm²; two ps20 at 30 µm: C·10⁶/30⁴ = 2.604 pN.
    c = PH.dipole_coefficient(TYPES[2], TYPES[2])
    assert c == pytest.approx(2.1089, abs=1e-4)
    pos = np.array([0.0, 30.0 + 0.0j])
    delta = pos[:, None] - pos[None, :]
    w = np.array([[0.0, c * 1e6], [c * 1e6, 0.0]])
    f = forces.dipole_forces(delta, np.abs(delta), w, np.full((2, 2), 20.0))
    assert f == pytest.approx([-c * 1e6 / 30**4, c * 1e6 / 30**4])
    k = forces.trap_secant_stiffness(np.array([0.0, 2.0]), np.array([30.0, 30.0]), 2.0)
    assert k == pytest.approx([15.0, 30.0 * math.tanh(1.0) / 2.0])


# ----------------------------------------------------------------- (1) drag, (2) diffusion


@pytest.mark.parametrize("t", range(3))
def test_free_bead_moves_at_force_over_drag(t: int) -> None:
    world = lone_world(t, brownian=False)
    world.switch_off([0])
    force = np.array([[1.0, -0.5]])
    world.run(np.full((40, 1, 2), 60.0), RNG(0), external_force=force)  # 1 s
    expected = force[0] / PH.drag(TYPES[t].radius_um) * 1.0
    assert world.bead_positions[0] - 60.0 == pytest.approx(expected, rel=1e-12)


def test_free_bead_msd_matches_stokes_einstein() -> None:
    # 1600 free beads (4 seeds × 400, 40 µm apart so they never touch) for t = 2 s:
    # r²/(4Dt) is χ²₂/2 with mean 1 and sd 1, so the mean over n samples has sd 1/√n:
    # 2.5 % overall (tolerance 10 % = 4σ) and 4.3 % per type (tolerance 15 % ≈ 3.5σ).
    side = 20
    g = (np.arange(side) + 0.5) * 40.0
    pos = np.array([(x, y) for y in g for x in g])
    types = np.arange(len(pos)) % 3
    diff = np.array([PH.diffusion(TYPES[t].radius_um) for t in types])
    ratios = []
    for seed in range(4):
        world = World(PH, TYPES, (800.0, 800.0), pos, types)
        world.switch_off(np.arange(len(pos)))
        res = world.run(np.repeat(pos[None], 80, axis=0), RNG(seed))
        assert res.contacts == ()
        r2 = ((world.bead_positions - pos) ** 2).sum(axis=1)
        ratios.append(r2 / (4.0 * diff * world.time_s))
    ratio = np.concatenate(ratios)
    assert ratio.mean() == pytest.approx(1.0, abs=0.10)
    per_type = [ratio[np.tile(types, 4) == t].mean() for t in range(3)]
    assert per_type == pytest.approx([1.0, 1.0, 1.0], abs=0.15)


# ----------------------------------------------------------------- (3) following, (4) overspeed


@pytest.mark.parametrize("t", range(3))
def test_every_type_follows_a_diagonal_move_per_period(t: int) -> None:
    cfg = OETConfig(safe_distances="geometric", bead_counts=(1, 1, 1))
    backend = SimBackend(cfg)
    rng = RNG(t)
    state = backend.reset(np.array([[50.0, 50.0]]), np.array([t]), rng)
    lag = steady_lag_um(
        DIAG_SPEED, PH.trap_force(TYPES[t]), PH.drag(TYPES[t].radius_um), PH.trap_saturation_um
    )
    assert lag == pytest.approx([1.49, 0.90, 0.66][t], abs=0.01)
    for _ in range(8):
        path = linear_path(state.trap_positions, state.trap_positions + 10.0, backend.substeps)
        state, result = backend.run_path(path, rng, record=True)
        tr = result.trajectory
        offsets = np.linalg.norm(tr.bead_positions[:, 0] - tr.ring_positions[:, 0], axis=1)
        assert not state.events
        assert tr.trapped.all()
        # Bounded lag: the steady lag F(ρ) = γv plus thermal jitter, far from ρ_esc.
        assert offsets.max() < lag + 0.25 < escape_offset_um(PH, TYPES[t])
    rest = np.repeat(state.trap_positions[None], backend.substeps, axis=0)
    state, _ = backend.run_path(rest, rng)
    assert np.linalg.norm(state.bead_positions[0] - state.trap_positions[0]) < 0.2


@pytest.mark.parametrize("mult", [3, 5])
@pytest.mark.parametrize("t", range(3))
def test_a_trap_several_times_faster_loses_its_bead(t: int, mult: int) -> None:
    cfg = OETConfig(safe_distances="geometric")
    backend = SimBackend(cfg)
    rng = RNG(10 + t)
    state = backend.reset(np.array([[30.0, 30.0]]), np.array([t]), rng)
    events = []
    for _ in range(2):
        state = backend.step(state.trap_positions + 10.0 * mult, rng)
        events += state.events
    assert [e.kind for e in events] == ["escape"]
    assert "vertical DEP" in events[0].detail
    assert not state.trapped[0] and state.trap_on[0]
    # The escaped bead is left behind: it feels drag, noise and contacts only.
    assert np.linalg.norm(state.bead_positions[0] - state.trap_positions[0]) > 20.0


@pytest.mark.parametrize("t", range(3))
def test_escape_speed_threshold(t: int) -> None:
    # Constant speed just below / above v_eff (hand value in the first test); 2 s of motion.
    v_eff = effective_escape_speed(PH, TYPES[t])
    for factor, escapes in ((0.95, False), (1.05, True)):
        world = lone_world(t, brownian=False)
        start = np.array([[60.0, 60.0]])
        end = start + np.array([[v_eff * factor * 2.0, 0.0]])
        res = world.run(linear_path(start, end, 80), RNG(0))
        assert bool(res.escapes) is escapes, (factor, res.escapes)


@pytest.mark.parametrize("t", range(3))
def test_semi_implicit_step_matches_a_fine_time_step(t: int) -> None:
    def follow(substep_s: float) -> np.ndarray:
        world = lone_world(t, brownian=False, substep_s=substep_s)
        s = round(0.5 / substep_s)
        start = np.array([[60.0, 60.0]])
        out = []
        for k in range(2):
            world.run(linear_path(start + 10.0 * k, start + 10.0 * (k + 1), s), RNG(0))
            out.append(world.bead_positions[0])
        return np.array(out)

    coarse, fine = follow(PH.substep_s), follow(PH.substep_s / 50)
    assert np.abs(coarse - fine).max() < 0.01


@pytest.mark.parametrize("t", range(3))
def test_steady_lag_at_constant_speed(t: int) -> None:
    # ρ = ρ_sat·artanh(γv/F_h,max) for v = 20 µm/s; e.g. 2·artanh(0.3355·20/30) = 0.455 µm.
    world = lone_world(t, brownian=False)
    start = np.array([[60.0, 60.0]])
    res = world.run(linear_path(start, start + np.array([[40.0, 0.0]]), 80), RNG(0), record=True)
    lag = res.trajectory.ring_positions[-1, 0, 0] - res.trajectory.bead_positions[-1, 0, 0]
    b = TYPES[t]
    expected = steady_lag_um(20.0, PH.trap_force(b), PH.drag(b.radius_um), PH.trap_saturation_um)
    assert lag == pytest.approx(expected, abs=1e-6)


# ----------------------------------------------------------------- (5) safe distances


def _approach(a: int, b: int, distance_end: float, *, speed: float = 4.0) -> tuple[World, list]:
    start_d = distance_end + 8.0
    centre = np.array([160.0, 160.0])
    beads = np.array([centre, centre + np.array([start_d, 0.0])])
    world = World(PH, TYPES, (320.0, 320.0), beads, np.array([a, b]))
    s = round((start_d - distance_end) / speed / PH.substep_s)
    d = np.linspace(start_d, distance_end, s + 1)[1:]
    path = np.stack([np.broadcast_to(centre, (s, 2)), centre + d[:, None] * [1.0, 0.0]], axis=1)
    res = world.run(path, RNG(a * 3 + b))
    hold = world.run(np.repeat(path[-1:], 40, axis=0), RNG(1))
    return world, list(res.escapes) + list(hold.escapes)


@pytest.mark.parametrize(("a", "b"), [(0, 0), (0, 2), (1, 2), (2, 2)])
def test_traps_pushed_closer_than_the_calibrated_distance_escape(a: int, b: int) -> None:
    table = resolve_safe_distances(OETConfig())  # the shipped, calibrated table
    _, escapes = _approach(a, b, table[a, b] - 0.5)
    assert escapes, f"no escape at {table[a, b] - 0.5:.2f} µm"
    _, escapes = _approach(a, b, table[a, b] + 0.3)
    assert not escapes, escapes[0].cause


def test_foreign_ring_lifts_a_bead_at_its_outer_edge() -> None:
    # An empty ps20 ring (r_out = 20 µm) over a ps10 bead: the bead escapes once its edge is
    # within λ_z·√ln(F_z,max/(W + 10)) = 0.30 µm of the lit edge, i.e. at 25.3 µm centre distance.
    centre = np.array([[160.0, 160.0]])
    rings = np.array([[160.0, 160.0], [190.0, 160.0]])
    world = World(
        PH,
        TYPES,
        (320.0, 320.0),
        centre,
        np.array([0]),
        ring_positions=rings,
        ring_type_index=np.array([0, 2]),
        ring_owner=np.array([0, -1]),
        brownian=False,
    )
    d = np.arange(30.0, 20.0, -0.025)[1:]
    path = np.stack([np.broadcast_to(centre[0], (len(d), 2)), centre[0] + d[:, None] * [1, 0]], 1)
    res = world.run(path, RNG(0), stop_on_escape=True)
    vv = np.linalg.norm(np.subtract(*res.escapes[0].ring_positions))
    assert vv == pytest.approx(25.0 + escape_gap(0), abs=0.03)
    assert res.escapes[0].ring == 1


def escape_gap(t: int) -> float:
    b = TYPES[t]
    return PH.vertical_force_width_um * math.sqrt(
        math.log(
            PH.vertical_force_ratio * PH.trap_force(b) / (PH.net_weight(b) + PH.escape_force_pn)
        )
    )


def test_dipole_repulsion_displaces_neighbours_by_the_hand_value() -> None:
    # Two ps20 traps 34 µm apart: F = C·10⁶/d⁴ (1.578 pN at d = 34 µm) balanced by the trap,
    # F_h,max·tanh(ρ/ρ_sat) = F at d = 34 + 2ρ: fixed point ρ = 0.1028 µm, each away.
    beads = np.array([[140.0, 160.0], [174.0, 160.0]])
    world = World(PH, TYPES, (320.0, 320.0), beads, np.array([2, 2]), brownian=False)
    world.run(np.repeat(beads[None], 40, axis=0), RNG(0))
    c = PH.dipole_coefficient(TYPES[2], TYPES[2]) * 1e6
    assert c / 34.0**4 == pytest.approx(1.578, abs=1e-3)
    rho = 0.0
    for _ in range(20):
        rho = PH.trap_saturation_um * math.atanh(
            c / (34.0 + 2 * rho) ** 4 / PH.trap_force(TYPES[2])
        )
    assert rho == pytest.approx(0.1028, abs=1e-4)
    shift = world.bead_positions - beads
    assert shift[:, 0] == pytest.approx([-rho, rho], rel=0.02)
    assert shift[:, 1] == pytest.approx([0.0, 0.0], abs=1e-9)


# ----------------------------------------------------------------- (6) determinism


def _episode(seed: int) -> list[tuple]:
    cfg = OETConfig(
        safe_distances="geometric",
        bead_counts=(2, 2, 2),
        disturbances=DisturbanceConfig(impurity_count=6),
    )
    backend = SimBackend(cfg)
    rng = RNG(seed)
    pos = np.array(
        [[40.0, 40.0], [120.0, 40.0], [200.0, 40.0], [40.0, 200.0], [120.0, 200.0], [220.0, 220.0]]
    )
    state = backend.reset(pos, np.array(cfg.agent_types), rng)
    out = [(state.bead_positions, state.debris_positions, state.debris_radii)]
    moves = np.array([[10.0, 0.0], [0.0, 10.0], [10.0, 10.0], [-10.0, 10.0], [0.0, -10.0], [0, 0]])
    for k in range(10):
        state = backend.step(state.trap_positions + np.roll(moves, k, axis=0), rng)
        out.append((state.bead_positions, state.debris_positions, state.trapped, state.events))
    return out


def test_same_seed_gives_identical_trajectories() -> None:
    a, b, c = _episode(3), _episode(3), _episode(4)
    for x, y in zip(a, b, strict=True):
        for u, v in zip(x, y, strict=True):
            if isinstance(u, np.ndarray):
                np.testing.assert_array_equal(u, v)
            else:
                assert u == v
    assert not np.array_equal(a[-1][0], c[-1][0])


# ----------------------------------------------------------------- (7) contacts


def _min_gap(tr, radii: np.ndarray) -> float:
    pos = np.concatenate([tr.bead_positions, tr.debris_positions], axis=1)
    d = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1)
    gap = d - (radii[:, None] + radii[None, :])
    n = len(radii)
    gap[:, np.arange(n), np.arange(n)] = np.inf
    return float(gap.min())


def test_free_beads_pushed_together_touch_but_never_overlap() -> None:
    beads = np.array([[100.0, 100.0], [140.0, 101.0], [120.0, 140.0]])
    world = World(
        PH,
        TYPES,
        (320.0, 320.0),
        beads,
        np.array([0, 2, 1]),
        debris_positions=np.array([[120.0, 110.0]]),
        debris_radii=np.array([3.0]),
    )
    world.switch_off([0, 1, 2])
    centre = np.array([120.0, 115.0])
    push = centre - np.concatenate([beads, [[120.0, 110.0]]])
    push *= 8.0 / np.linalg.norm(push, axis=1, keepdims=True)
    res = world.run(np.repeat(beads[None], 80, axis=0), RNG(0), external_force=push, record=True)
    radii = np.concatenate([world.bead_radii, world.debris_radii])
    assert _min_gap(res.trajectory, radii) > -1e-6
    assert {(0, 1), (0, 2), (1, 2)} <= set(res.contacts)
    assert any(j == 3 for _, j in res.contacts)  # the debris disc (body 3) was hit too


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 12),
    force=st.floats(0.5, 20.0),
)
def test_random_pile_ups_never_overlap(seed: int, n: int, force: float) -> None:
    rng = RNG(seed)
    pos: list[np.ndarray] = []
    types = rng.integers(0, 3, size=n)
    radii = np.array([TYPES[t].radius_um for t in types])
    while len(pos) < n:
        p = rng.uniform(15.0, 105.0, size=2)
        if all(np.linalg.norm(p - q) > radii[len(pos)] + radii[i] for i, q in enumerate(pos)):
            pos.append(p)
    beads = np.array(pos)
    world = World(PH, TYPES, (120.0, 120.0), beads, types)
    world.switch_off(np.arange(n))
    push = np.array([60.0, 60.0]) - beads
    push *= force / np.maximum(np.linalg.norm(push, axis=1, keepdims=True), 1e-9)
    res = world.run(np.repeat(beads[None], 40, axis=0), rng, external_force=push, record=True)
    assert _min_gap(res.trajectory, world.bead_radii) > -1e-6
    inside = res.trajectory.bead_positions
    assert (inside >= 0.0).all() and (inside <= 120.0).all()


def test_trapped_bead_shoves_debris_and_reports_the_collision() -> None:
    cfg = OETConfig(safe_distances="geometric", bead_counts=(0, 0, 1))
    backend = SimBackend(cfg)
    rng = RNG(5)
    debris = (np.array([[72.0, 60.0]]), np.array([1.5]), np.array([[-2.0, 0.0]]))
    backend.reset(np.array([[60.0, 60.0]]), np.array([2]), rng, debris=debris)
    world = backend.world
    state, result = backend.run_path(
        linear_path(np.array([[60.0, 60.0]]), np.array([[70.0, 60.0]]), 20), rng, record=True
    )
    assert any(e.kind == "collision" and e.bead == 0 and e.other == -1 for e in state.events)
    assert sum(e.kind == "collision" for e in state.events) == 1
    radii = np.concatenate([world.bead_radii, world.debris_radii])
    assert _min_gap(result.trajectory, radii) > -1e-6
    assert state.trapped[0]


def test_walls_keep_bodies_inside_and_debris_bounce() -> None:
    world = World(
        PH,
        TYPES,
        (100.0, 100.0),
        np.array([[50.0, 50.0]]),
        np.array([0]),
        debris_positions=np.array([[96.0, 50.0]]),
        debris_radii=np.array([2.0]),
        debris_velocities=np.array([[5.0, 0.0]]),
        brownian=False,
    )
    world.switch_off([0])
    world.run(np.full((40, 1, 2), 50.0), RNG(0), external_force=np.array([[0, 0], [0.0, 0.0]]))
    # 1 s at +5 µm/s from x = 96: reaches the wall (x = 98) after 0.4 s, back 3 µm by 1 s.
    assert world.debris_positions[0] == pytest.approx([95.0, 50.0], abs=0.13)


# ----------------------------------------------------------------- backend plumbing


def test_sim_backend_follows_the_protocol_and_spawns_debris() -> None:
    cfg = OETConfig(safe_distances="geometric", disturbances=DisturbanceConfig(impurity_count=10))
    backend = SimBackend(cfg)
    assert isinstance(backend, Backend)
    assert backend.deterministic is True
    pos = np.array([[30.0 + 40 * (i % 6), 30.0 + 40 * (i // 6)] for i in range(cfg.n_beads)])
    state = backend.reset(pos, np.array(cfg.agent_types), RNG(0))
    assert state.debris_positions.shape == (10, 2)
    lo, hi = cfg.disturbances.impurity_radius_um
    assert ((state.debris_radii >= lo) & (state.debris_radii <= hi)).all()
    rings = np.array([PH.ring_outer_radius(TYPES[t]) for t in cfg.agent_types])
    d = np.linalg.norm(state.debris_positions[:, None] - pos[None], axis=-1)
    assert (d >= rings[None] + state.debris_radii[:, None]).all()
    np.testing.assert_array_equal(state.bead_positions, pos)
    np.testing.assert_array_equal(state.trap_positions, pos)
    assert state.trapped.all() and state.trap_on.all() and state.time_s == 0.0
    state = backend.step(state.trap_positions, RNG(1))
    assert state.time_s == pytest.approx(cfg.control_period_s)
    with pytest.raises(ValueError):
        state.bead_positions[0, 0] = 1.0


def test_release_frees_the_bead_without_an_event() -> None:
    cfg = OETConfig(safe_distances="geometric")
    backend = SimBackend(cfg)
    rng = RNG(2)
    state = backend.reset(np.array([[60.0, 60.0], [160.0, 60.0]]), np.array([0, 2]), rng)
    backend.release(np.array([1]))
    state = backend.step(state.trap_positions + 10.0, rng)
    assert state.trapped.tolist() == [True, False]
    assert state.trap_on.tolist() == [True, False]
    assert not state.events
    assert np.linalg.norm(state.bead_positions[1] - [160.0, 60.0]) < 1.0
    np.testing.assert_allclose(state.trap_positions[1], [160.0, 60.0])


def test_bad_input_raises_value_error_naming_the_problem() -> None:
    backend = SimBackend(OETConfig(safe_distances="geometric"))
    with pytest.raises(RuntimeError, match="reset"):
        backend.step(np.zeros((1, 2)), RNG(0))
    with pytest.raises(ValueError, match="bead_positions"):
        backend.reset(np.zeros((3, 3)), np.zeros(3, int), RNG(0))
    with pytest.raises(ValueError, match="bead_types"):
        backend.reset(np.array([[50.0, 50.0]]), np.array([7]), RNG(0))
    with pytest.raises(ValueError, match="overlap"):
        backend.reset(np.array([[50.0, 50.0], [55.0, 50.0]]), np.array([0, 0]), RNG(0))
    with pytest.raises(ValueError, match="outside"):
        backend.reset(np.array([[-5.0, 50.0]]), np.array([0]), RNG(0))
    state = backend.reset(np.array([[50.0, 50.0]]), np.array([0]), RNG(0))
    with pytest.raises(ValueError, match="trap_targets"):
        backend.step(np.zeros((2, 2)), RNG(0))
    with pytest.raises(ValueError, match="trap_targets"):
        backend.step(np.full((1, 2), np.nan), RNG(0))
    with pytest.raises(ValueError, match="trap_path"):
        backend.run_path(np.zeros((5, 2, 2)), RNG(0))
    with pytest.raises(ValueError, match="release"):
        backend.release(np.array([3]))
    with pytest.raises(ValueError, match="impurity_count"):
        crowded = OETConfig(
            safe_distances="geometric",
            grid_shape=(4, 4),
            bead_counts=(0, 0, 1),
            disturbances=DisturbanceConfig(impurity_count=500),
        )
        SimBackend(crowded).reset(np.array([[20.0, 20.0]]), np.array([2]), RNG(0))
    assert state.trapped[0]


def test_sim_package_imports_neither_gymnasium_nor_pettingzoo() -> None:
    # Walk oet_gym.sim and every oet_gym module it imports (the package __init__ aside).
    root = pathlib.Path(__file__).resolve().parents[1]
    todo, seen, banned = ["oet_gym.sim.world", "oet_gym.sim.forces", "oet_gym.sim"], set(), set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        rel = pathlib.Path(*name.split("."))
        path = (
            root / (str(rel) + ".py")
            if (root / (str(rel) + ".py")).exists()
            else root / rel / "__init__.py"
        )
        for node in ast.walk(ast.parse(path.read_text("utf-8"))):
            mods = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else ([node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
            )
            for mod in mods:
                top = mod.split(".")[0]
                if top in ("gymnasium", "pettingzoo"):
                    banned.add((name, mod))
                if top == "oet_gym" and mod != "oet_gym":
                    todo.append(mod)
    assert not banned
