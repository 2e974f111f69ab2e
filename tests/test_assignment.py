"""Goal assignment: eq. (2) costs and Kuhn–Munkres within each bead type (DESIGN §4.1)."""

import itertools
import math

import numpy as np
import pytest

import oet_gym
from oet_gym.task.assignment import assign_goals, assignment_cost, detour_length
from oet_gym.task.snapshot import ACTIVE, ARRIVED

#: Explicit safe distances (µm), so that these tests do not depend on the shipped calibration.
TABLE = ((22.0, 24.5, 27.0), (24.5, 27.0, 29.5), (27.0, 29.5, 32.0))


def brute_force(cost: np.ndarray) -> float:
    m, g = cost.shape
    return min(sum(cost[i, p[i]] for i in range(m)) for p in itertools.permutations(range(g), m))


def total(cost: np.ndarray, assignment: np.ndarray) -> float:
    return float(cost[np.arange(len(assignment)), assignment].sum())


def check_is_assignment(assignment: np.ndarray, m: int, g: int) -> None:
    assert assignment.shape == (m,)
    assert len(set(assignment.tolist())) == m, "two beads share a goal"
    assert ((assignment >= 0) & (assignment < g)).all()


# ---------------------------------------------------------------- optimality
@pytest.mark.parametrize("seed", range(30))
def test_assignment_is_optimal_on_random_costs(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 7))
    g = int(rng.integers(m, 7))
    cost = rng.uniform(0, 10, size=(m, g))
    if seed % 3 == 0:
        cost = np.round(cost)  # with ties
    a = assign_goals(cost)
    check_is_assignment(a, m, g)
    assert total(cost, a) == pytest.approx(brute_force(cost))


def random_world(rng, m, g):
    beads = rng.uniform(0, 12, size=(m, 2))
    goals = rng.uniform(0, 12, size=(g, 2))
    others = rng.uniform(0, 12, size=(int(rng.integers(0, 6)), 2))
    other_r = rng.uniform(0.5, 3.0, size=len(others))
    obst = rng.uniform(0, 12, size=(int(rng.integers(0, 6)), 2))
    obst_r = rng.uniform(0.3, 2.0, size=len(obst))
    return beads, goals, others, other_r, obst, obst_r


@pytest.mark.parametrize("seed", range(30))
def test_assignment_is_optimal_for_eq2_costs(seed):
    rng = np.random.default_rng(1000 + seed)
    m = int(rng.integers(1, 7))
    g = int(rng.integers(m, 7))
    beads, goals, others, other_r, obst, obst_r = random_world(rng, m, g)
    cost = assignment_cost(beads, goals, others, other_r, obst, obst_r, 0.5, 1.5)
    assert cost.shape == (m, g)
    manhattan = np.abs(beads[:, None] - goals[None]).sum(-1)
    assert (cost >= manhattan - 1e-12).all()
    a = assign_goals(cost)
    check_is_assignment(a, m, g)
    assert total(cost, a) == pytest.approx(brute_force(cost))


def test_no_beads_and_too_few_goals():
    assert assign_goals(np.zeros((0, 3))).shape == (0,)
    with pytest.raises(ValueError, match="3 beads to 2"):
        assign_goals(np.zeros((3, 2)))


# ---------------------------------------------------------------- equivariance
@pytest.mark.parametrize("seed", range(20))
def test_permuting_beads_permutes_the_assignment(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 7))
    g = int(rng.integers(m, 8))
    cost = rng.uniform(0, 10, size=(m, g))  # continuous: no ties
    p = rng.permutation(m)
    np.testing.assert_array_equal(assign_goals(cost[p]), assign_goals(cost)[p])


@pytest.mark.parametrize("seed", range(20))
def test_permuting_goals_relabels_the_assignment(seed):
    rng = np.random.default_rng(100 + seed)
    m = int(rng.integers(1, 7))
    g = int(rng.integers(m, 8))
    cost = rng.uniform(0, 10, size=(m, g))
    q = rng.permutation(g)  # new goal k is old goal q[k]
    inverse = np.argsort(q)
    np.testing.assert_array_equal(assign_goals(cost[:, q]), inverse[assign_goals(cost)])


@pytest.mark.parametrize("seed", range(10))
def test_eq2_cost_is_equivariant_in_beads_and_goals(seed):
    rng = np.random.default_rng(200 + seed)
    beads, goals, others, other_r, obst, obst_r = random_world(rng, 4, 5)
    cost = assignment_cost(beads, goals, others, other_r, obst, obst_r, 0.5, 1.0)
    p, q = rng.permutation(4), rng.permutation(5)
    k = rng.permutation(len(others))
    cost2 = assignment_cost(
        beads[p], goals[q], others[k], other_r[k], obst[::-1], obst_r[::-1], 0.5, 1.0
    )
    np.testing.assert_allclose(cost2, cost[p][:, q])


# ---------------------------------------------------------------- detours
def test_detour_length_hand_values():
    r = 2.0
    assert detour_length(np.array(0.0), np.array(r)) == pytest.approx(r * (math.pi - 2))
    assert detour_length(np.array(r), np.array(r)) == 0.0
    assert detour_length(np.array(r + 0.1), np.array(r)) == 0.0
    assert detour_length(np.array(-0.0), np.array(r)) == pytest.approx(r * (math.pi - 2))
    # L = R/2: 2(R·acos(1/2) − √(R² − R²/4)) = 2R(π/3 − √3/2)
    half = 2 * 2 * (math.pi / 3 - math.sqrt(3) / 2)
    assert detour_length(np.array(1.0), np.array(2.0)) == pytest.approx(half)
    assert detour_length(np.array(0.5), np.array(0.0)) == 0.0


def test_detour_length_decreases_with_offset():
    r = 3.0
    offsets = np.linspace(0.0, 4.0, 401)
    d = detour_length(offsets, np.full_like(offsets, r))
    assert (np.diff(d) <= 1e-12).all()
    assert (np.diff(d[offsets < r]) < 0).all()  # strictly inside the disc
    assert (d[offsets >= r] == 0).all()
    # and grows with the radius at a fixed offset
    radii = np.linspace(0.5, 5.0, 50)
    assert (np.diff(detour_length(np.full_like(radii, 0.4), radii)) > 0).all()


SEG_START = np.array([[0.0, 0.0]])
SEG_END = np.array([[0.0, 10.0]])  # (row, col): along the columns, Manhattan 10
NONE = np.zeros((0, 2))


def cost_with_beads(cells, radii, discount=0.5):
    cells, radii = np.array(cells, dtype=float), np.array(radii, dtype=float)
    cost = assignment_cost(SEG_START, SEG_END, cells, radii, NONE, np.zeros(0), discount, 1.0)
    return float(cost[0, 0])


def test_clear_segment_costs_the_manhattan_distance():
    assert cost_with_beads([[3.0, 5.0], [-4.0, 2.0]], [1.0, 2.0]) == pytest.approx(10.0)
    # beads behind the start or past the goal do not count either
    assert cost_with_beads([[0.0, -1.0], [0.0, 11.0]], [2.0, 2.0]) == pytest.approx(10.0)
    diag = assignment_cost(
        np.array([[1.0, 2.0]]),
        np.array([[4.0, -2.0]]),
        NONE,
        np.zeros(0),
        NONE,
        np.zeros(0),
        0.5,
        1.0,
    )
    assert diag[0, 0] == pytest.approx(3 + 4)


def test_a_bead_on_the_segment_adds_a_discounted_detour():
    gamma = 0.5
    got = cost_with_beads([[0.0, 4.0]], [2.0], gamma)
    assert got > 10.0
    assert got == pytest.approx(10.0 + gamma * 2.0 * (math.pi - 2))
    # an offset bead adds less; one outside its radius adds nothing
    off = cost_with_beads([[1.0, 4.0]], [2.0], gamma)
    assert 10.0 < off < got
    assert off == pytest.approx(10.0 + gamma * float(detour_length(np.array(1.0), np.array(2.0))))
    assert cost_with_beads([[2.5, 4.0]], [2.0], gamma) == pytest.approx(10.0)


def test_blocking_beads_are_ranked_by_position_along_the_segment():
    gamma = 0.3
    d1, d2 = 1.0 * (math.pi - 2), 2.0 * (math.pi - 2)
    # radius 1 first (col 3), radius 2 second (col 7); listed in either order
    near_small = cost_with_beads([[0.0, 3.0], [0.0, 7.0]], [1.0, 2.0], gamma)
    assert near_small == pytest.approx(10.0 + gamma * d1 + gamma**2 * d2)
    assert cost_with_beads([[0.0, 7.0], [0.0, 3.0]], [2.0, 1.0], gamma) == pytest.approx(near_small)
    # swap which one comes first
    near_big = cost_with_beads([[0.0, 3.0], [0.0, 7.0]], [2.0, 1.0], gamma)
    assert near_big == pytest.approx(10.0 + gamma * d2 + gamma**2 * d1)
    # a third blocking bead weighs γ³; a non-blocking one in between does not take a rank
    three = cost_with_beads([[0.0, 2.0], [5.0, 4.0], [0.0, 5.0], [0.0, 8.0]], [1.0] * 4, gamma)
    assert three == pytest.approx(10.0 + (gamma + gamma**2 + gamma**3) * d1)


def test_obstacles_weigh_lambda_without_discount():
    lam = 2.5
    obst = np.array([[0.0, 3.0], [0.0, 7.0]])
    obst_r = np.array([1.0, 1.0])
    got = assignment_cost(SEG_START, SEG_END, NONE, np.zeros(0), obst, obst_r, 0.5, lam)[0, 0]
    assert got == pytest.approx(10.0 + lam * 2 * (math.pi - 2))
    zero = assignment_cost(SEG_START, SEG_END, NONE, np.zeros(0), obst, obst_r, 0.5, 0.0)[0, 0]
    assert zero == pytest.approx(10.0)


# ---------------------------------------------------------------- inside the env
def masked_random(rng, obs, agents):
    return {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in agents}


def check_within_type(s):
    """Every assigned goal is a goal of the bead's own type; active beads share none."""
    for t in range(len(s.type_names)):
        own = {tuple(g) for g in s.goal_cells[t].tolist()}
        free = {tuple(g) for g in s.free_goals[t].tolist()}
        beads = np.flatnonzero(s.agent_types == t)
        for i in beads:
            assert tuple(s.goals[i].tolist()) in own, (s.agent_ids[i], s.goals[i], own)
        active = [i for i in beads if s.status[i] == ACTIVE]
        goals = [tuple(s.goals[i].tolist()) for i in active]
        assert len(set(goals)) == len(goals), f"step {s.step}: two active beads share a goal"
        assert set(goals) <= free, f"step {s.step}: an active bead is assigned a taken goal"
        for i in beads:
            if s.status[i] == ARRIVED:
                assert tuple(s.cells[i].tolist()) == tuple(s.goals[i].tolist())
                assert tuple(s.goals[i].tolist()) not in free


def eq2_cost_from_snapshot(s, t, detour_discount, obstacle_weight):
    """The eq. (2) cost matrix for type t as documented, from the snapshot (no static obstacles).

    Other beads: active and arrived ones, radius r_s[t][u]. Obstacles: free discs (failed
    beads, impurities) with their radius inflated by the type's bead radius. All in cells.
    """
    beads = [i for i in range(s.n_agents) if s.agent_types[i] == t and s.status[i] == ACTIVE]
    others = [j for j in range(s.n_agents) if s.status[j] in (ACTIVE, ARRIVED)]
    cost = np.zeros((len(beads), len(s.free_goals[t])))
    for k, i in enumerate(beads):
        rest = [j for j in others if j != i]
        radii = np.array([s.safe_distances[t, s.agent_types[j]] for j in rest]) / s.cell_um
        debris = s.debris.reshape(-1, 3)
        deb_cells = np.column_stack([debris[:, 1], debris[:, 0]]) / s.cell_um - 0.5
        deb_r = (debris[:, 2] + s.bead_radii[t]) / s.cell_um
        cost[k] = assignment_cost(
            s.cells[[i]].astype(float),
            s.free_goals[t].astype(float),
            s.cells[rest].astype(float),
            radii,
            deb_cells,
            deb_r,
            detour_discount,
            obstacle_weight,
        )[0]
    return beads, cost


def test_periodic_assignment_stays_within_type_and_is_a_bijection():
    env = oet_gym.parallel_env(
        backend="kinematic",
        safe_distances=TABLE,
        bead_counts=(4, 3, 3),
        grid_shape=(20, 20),
        max_steps=80,
        goal_assignment="periodic",
        assignment_period=2,
    )
    rng = np.random.default_rng(0)
    assignments = 0
    for seed in range(2):
        obs, infos = env.reset(seed=seed)
        s = next(iter(infos.values()))["snapshot"]
        assert s.assigned_this_step
        check_within_type(s)
        while env.agents:
            obs, _, _, _, infos = env.step(masked_random(rng, obs, env.agents))
            if not infos:
                break
            s = next(iter(infos.values()))["snapshot"]
            check_within_type(s)
            assert s.assigned_this_step == (s.step % 2 == 0)
            assignments += s.assigned_this_step
    assert assignments > 5


def test_env_assignment_is_optimal_for_the_documented_cost():
    """At assignment steps, the env's choice has the brute-force optimal eq. (2) total cost."""
    discount = 0.5
    env = oet_gym.parallel_env(
        backend="kinematic",
        safe_distances=TABLE,
        bead_counts=(4, 3, 4),
        grid_shape=(20, 20),
        max_steps=60,
        assignment_period=1,
        detour_discount=discount,
        obstacle_weight=1.5,
    )
    rng = np.random.default_rng(1)
    obs, infos = env.reset(seed=1)
    checked = 0
    while env.agents:
        s = next(iter(infos.values()))["snapshot"]
        assert s.assigned_this_step
        for t in range(3):
            beads, cost = eq2_cost_from_snapshot(s, t, discount, 1.5)
            if not beads:
                continue
            free = [tuple(g) for g in s.free_goals[t].tolist()]
            chosen = np.array([free.index(tuple(s.goals[i].tolist())) for i in beads])
            assert total(cost, chosen) == pytest.approx(brute_force(cost)), (s.step, t)
            checked += 1
        obs, _, _, _, infos = env.step(masked_random(rng, obs, env.agents))
        if not infos:
            break
    assert checked > 10


def test_assignment_off_keeps_goal_j_for_bead_j():
    cell = 10.0
    starts = ((25.0, 25.0), (105.0, 105.0), (55.0, 145.0))
    goals = ((145.0, 145.0), (25.0, 145.0), (145.0, 25.0))
    env = oet_gym.parallel_env(
        backend="kinematic",
        safe_distances=TABLE,
        bead_counts=(2, 0, 1),
        grid_shape=(16, 16),
        cell_um=cell,
        starts_um=starts,
        goals_um=goals,
        goal_assignment="off",
        max_steps=30,
    )
    expected = [(int(y // cell), int(x // cell)) for x, y in goals]
    rng = np.random.default_rng(0)
    obs, infos = env.reset(seed=0)
    while env.agents:
        s = next(iter(infos.values()))["snapshot"]
        assert [tuple(g) for g in s.goals.tolist()] == expected
        assert not s.assigned_this_step
        for a in env.agents:
            np.testing.assert_array_equal(obs[a]["goal"], expected[s.index(a)])
        obs, _, _, _, infos = env.step(masked_random(rng, obs, env.agents))
        if not infos:
            break


def test_assignment_off_versus_on_for_crossed_goals():
    """Two same-type beads whose listed goals cross: "off" keeps them, "periodic" swaps them."""
    starts = ((25.0, 25.0), (25.0, 135.0))
    goals = ((35.0, 135.0), (35.0, 25.0))  # goal 0 is near bead 1 and vice versa
    kw = dict(
        backend="kinematic",
        safe_distances=TABLE,
        bead_counts=(2, 0, 0),
        grid_shape=(16, 16),
        starts_um=starts,
        goals_um=goals,
    )
    _, infos = oet_gym.parallel_env(**kw, goal_assignment="off").reset(seed=0)
    s = infos["ps10_0"]["snapshot"]
    assert [tuple(g) for g in s.goals.tolist()] == [(13, 3), (2, 3)]
    _, infos = oet_gym.parallel_env(**kw, goal_assignment="periodic").reset(seed=0)
    s = infos["ps10_0"]["snapshot"]
    assert [tuple(g) for g in s.goals.tolist()] == [(2, 3), (13, 3)]


def test_assignment_once_never_changes_active_goals():
    env = oet_gym.parallel_env(
        backend="kinematic",
        safe_distances=TABLE,
        bead_counts=(3, 3, 3),
        grid_shape=(20, 20),
        max_steps=40,
        goal_assignment="once",
    )
    rng = np.random.default_rng(2)
    obs, infos = env.reset(seed=2)
    s0 = next(iter(infos.values()))["snapshot"]
    assert s0.assigned_this_step
    while env.agents:
        obs, _, _, _, infos = env.step(masked_random(rng, obs, env.agents))
        if not infos:
            break
        s = next(iter(infos.values()))["snapshot"]
        assert not s.assigned_this_step
        np.testing.assert_array_equal(s.goals, s0.goals)
