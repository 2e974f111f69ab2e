"""The Algorithm 1 shield: unsafe actions are repaired by the expert before execution."""

import numpy as np
import pytest

import oet_gym
from oet_agents import make_policy, run_episode
from oet_agents.shield import ShieldedPolicy, violations
from tests.conftest import SMALL


def _snapshot(env, seed):
    _, infos = env.reset(seed=seed)
    return next(iter(infos.values()))["snapshot"]


def test_violations_between_a_ps10_and_a_ps20_and_at_the_wall():
    # two traps 40 µm apart on one row; r_s(ps10, ps20) = 26.1 µm
    cfg = dict(SMALL, bead_counts=(1, 0, 1), starts_um=((55.0, 55.0), (95.0, 55.0)))
    snap = _snapshot(oet_gym.parallel_env(**cfg), 0)
    a, b = snap.agent_ids
    assert np.hypot(*(snap.cells[0] - snap.cells[1])) * snap.cell_um == pytest.approx(40.0)
    assert violations(snap, {a: 0, b: 0}) == set()
    assert violations(snap, {a: 4, b: 0}) == set()  # 30 µm after the move
    assert violations(snap, {a: 4, b: 3}) == {a, b}  # 20 µm after the move
    # the wall: a bead in the first column moving left leaves the grid
    cfg = dict(SMALL, bead_counts=(1, 0, 0), starts_um=((5.0, 85.0),))  # column 0
    snap = _snapshot(oet_gym.parallel_env(**cfg), 0)
    (a,) = snap.agent_ids
    assert violations(snap, {a: 3}) == {a}
    assert violations(snap, {a: 4}) == set()


def test_the_margin_widens_r_s_between_moving_beads_unless_already_inside_it():
    import dataclasses

    cfg = dict(SMALL, bead_counts=(1, 0, 1), starts_um=((55.0, 55.0), (95.0, 55.0)))
    snap = _snapshot(oet_gym.parallel_env(**cfg), 0)
    snap = dataclasses.replace(snap, goals=np.array([[0, 0], [15, 15]]))  # goals far apart
    a, b = snap.agent_ids
    move = {a: 4, b: 0}  # 40 µm -> 30 µm; r_s(ps10, ps20) = 26.1 µm
    assert violations(snap, move) == set()
    assert violations(snap, move, margin_um=1.0) == set()  # 30 >= 27.1
    assert violations(snap, move, margin_um=5.0) == {a, b}  # 30 < 31.1
    assert violations(snap, move, margin_um=15.0) == set()  # 40 < 41.1 now: bare r_s
    assert ShieldedPolicy("random", expert="cbs").margin_um == 1.0  # the expert's margin
    with pytest.raises(ValueError, match="margin_um"):
        ShieldedPolicy("random", expert="cbs", margin_um=-1.0)


def test_conflicting_joint_move_is_flagged_for_both():
    cfg = dict(SMALL, bead_counts=(2, 0, 0), starts_um=((55.0, 55.0), (85.0, 55.0)))
    snap = _snapshot(oet_gym.parallel_env(**cfg), 0)
    a, b = snap.agent_ids
    # 30 µm apart; both step towards each other: 10 µm < r_s(ps10, ps10) = 20.2 µm
    assert violations(snap, {a: 4, b: 3}) == {a, b}
    assert violations(snap, {a: 3, b: 4}) == set()


def test_the_last_repair_also_stops_a_bead_that_would_run_into_a_stopped_one():
    from oet_agents.mapf import MAPFProblem
    from oet_agents.shield import _free_by_type

    # three ps10 beads 30 µm apart on one row: a follows b, which runs into c coming the
    # other way; the expert has no better move (it proposes the same), so b and c stop,
    # and then a, following b, would come 20 µm from it (r_s + margin = 21.2 µm)
    cfg = dict(SMALL, bead_counts=(3, 0, 0),
               starts_um=((25.0, 55.0), (55.0, 55.0), (85.0, 55.0)))  # fmt: skip
    snap = _snapshot(oet_gym.parallel_env(**cfg), 0)
    a, b, c = snap.agent_ids
    move = {a: 4, b: 4, c: 3}  # right, right, left
    assert violations(snap, move, margin_um=1.0) == {b, c}
    free = _free_by_type(snap, MAPFProblem)
    out = ShieldedPolicy._repair(snap, move, free, lambda: dict(move), margin_um=1.0)
    assert out == {a: 0, b: 0, c: 0}
    assert violations(snap, out, free, 1.0) == set()
    # where stopping the offenders is enough, the others keep their moves
    move = {a: 3, b: 4, c: 3}  # a leaves to the left
    out = ShieldedPolicy._repair(snap, move, free, lambda: dict(move), margin_um=1.0)
    assert out == {a: 3, b: 0, c: 0}


def test_a_pair_inside_the_margin_does_not_step_diagonally_side_by_side():
    from oet_agents.mapf import MAPFProblem
    from oet_agents.shield import _free_by_type, band_moves

    # two 20 µm beads 31.6 µm apart (cells (5, 4) and (6, 7)): inside r_s + 1 µm = 32.0 µm,
    # so they keep the bare r_s = 31.0 µm; both stepping down-right would keep 31.6 µm
    cfg = dict(SMALL, bead_counts=(0, 0, 2), starts_um=(_um((5, 4)), _um((6, 7))),
               goals_um=(_um((12, 2)), _um((2, 12))))  # fmt: skip
    snap = _snapshot(oet_gym.parallel_env(**cfg), 0)
    a, b = snap.agent_ids
    both = {a: 8, b: 8}
    assert violations(snap, both, margin_um=1.0) == set()
    assert band_moves(snap, both, 1.0) == {a}  # a is behind: it waits, b moves off
    assert band_moves(snap, {a: 4, b: 4}, 1.0) == set()  # straight side by side
    assert band_moves(snap, {a: 8, b: 0}, 1.0) == set()  # one moves (r_s is violations')
    assert band_moves(snap, both, 0.0) == set()
    free = _free_by_type(snap, MAPFProblem)
    out = ShieldedPolicy._repair(snap, both, free, lambda: dict(both), margin_um=1.0)
    assert out == {a: 0, b: 8} and violations(snap, out, free, 1.0) == set()


@pytest.mark.parametrize("inner", ["random", "greedy"])
def test_shield_prevents_every_failure(inner):
    for seed in range(3):
        env = oet_gym.parallel_env(**dict(SMALL, max_steps=30))
        policy = ShieldedPolicy(inner, expert="ecbs")
        m = run_episode(env, policy, seed=seed)
        assert m.escapes == 0 and m.collisions == 0, (inner, seed, m.summary())
        if inner == "random":
            assert policy.actions_replaced > 0 and 0 < policy.shield_rate < 1


def test_shield_leaves_safe_actions_alone():
    env = oet_gym.parallel_env(**SMALL)
    policy = make_policy("shielded", policy="cbs", expert="ecbs")
    m = run_episode(env, policy, seed=0)
    assert m.success
    assert policy.actions_replaced == 0 and policy.stats()["steps"] == m.steps
    # seed 1: CBS keeps every constraint, but two 20 µm beads inside r_s + margin step
    # diagonally side by side once: band_moves has one of them wait that step
    m = run_episode(env, policy, seed=1)
    assert m.success and policy.actions_replaced == 1


def test_behind_the_shield_cbs_keeps_the_bead_it_loses_alone_on_physics():
    # test_expert.py's expected failure: CBS alone loses a 20 µm bead on this seed
    env = oet_gym.parallel_env(**dict(SMALL, backend="physics"))
    cbs = make_policy("cbs", time_limit_s=30, fallback=False)
    shielded = ShieldedPolicy(cbs, expert="cbs")
    m = run_episode(env, shielded, seed=1)
    assert m.success and m.escapes == m.collisions == 0
    assert shielded.actions_replaced == 1  # the one band move


def test_ihvin_gat_by_name_or_checkpoint_path(tmp_path):
    # without a path: the checkpoint shipped in the package, as its model card says
    import hashlib

    from oet_agents.ihvin import IHVINGAT, IHVINGATConfig
    from oet_agents.ihvin.policy import IHVINGATPolicy, shipped_checkpoint, shipped_model_card

    shipped = make_policy("ihvin-gat")
    assert isinstance(shipped, IHVINGATPolicy)
    assert shipped.model.config.variant == "ihvin-gat"
    card = shipped_model_card()
    assert card["sha256"] == hashlib.sha256(shipped_checkpoint().read_bytes()).hexdigest()
    assert card["data"]["generator"]["sampler"]["bead_counts"] == [[6, 6, 6]]
    assert isinstance(make_policy("ihvin-gat-shielded"), ShieldedPolicy)
    with pytest.raises(ValueError, match="does not exist"):
        make_policy(str(tmp_path / "missing.pt"))
    path = tmp_path / "tiny.pt"
    IHVINGAT(IHVINGATConfig(grid_shape=(16, 16))).save(path)  # untrained, for the plumbing
    assert isinstance(make_policy(str(path)), IHVINGATPolicy)
    shielded = make_policy("ihvin-gat", path=str(path), shield=True, expert="ecbs")
    assert isinstance(shielded, ShieldedPolicy)
    # an untrained model behind the shield still loses no bead
    m = run_episode(oet_gym.parallel_env(**dict(SMALL, max_steps=15)), shielded, seed=0)
    assert m.escapes == 0 and m.collisions == 0


def test_evaluate_records_the_shield_counters_per_episode():
    from oet_agents import evaluate

    policy = ShieldedPolicy("random", expert="ecbs")
    result = evaluate(policy, dict(SMALL, max_steps=10), seeds=[0, 1], progress=False)
    stats = [r.policy_stats for r in result.records]
    assert all(s is not None and s["actions_total"] > 0 for s in stats)
    assert sum(s["actions_replaced"] for s in stats) > 0
    # a policy without stats() records None
    plain = evaluate("random", dict(SMALL, max_steps=10), seeds=[0], progress=False)
    assert plain.records[0].policy_stats is None


class _Still:
    """Never moves: without the watchdog every episode times out."""

    def reset(self, seed=None):
        pass

    def act(self, observations, infos):
        return {a: 0 for a in observations}


def test_stalled_beads_are_handed_to_the_expert():
    env = oet_gym.parallel_env(**SMALL)
    m = run_episode(env, ShieldedPolicy(_Still(), expert="ecbs", patience=None), seed=0)
    assert not m.success and m.escapes == m.collisions == 0
    policy = ShieldedPolicy(_Still(), expert="ecbs", patience=3)
    m = run_episode(env, policy, seed=0)
    assert m.success, m.summary()
    assert policy.stats()["beads_handed_over"] == m.n_agents
    assert policy.actions_replaced > 0
    with pytest.raises(ValueError, match="patience"):
        ShieldedPolicy(_Still(), patience=0)


def _um(rc):
    """Centre (x, y) in µm of cell (row, col) on the 10 µm grid."""
    return (rc[1] * 10 + 5.0, rc[0] * 10 + 5.0)


class _Left:
    """Every bead moves left, always."""

    def reset(self, seed=None):
        pass

    def act(self, observations, infos):
        from oet_gym.actions import Action

        return {agent: int(Action.LEFT) for agent in observations}


def test_an_arrival_that_walls_off_another_bead_is_handed_to_the_expert():
    from oet_agents.shield import sealing_arrivals
    from oet_gym.actions import Action

    # a wall of obstacles in column 6 with one gap at row 8; the ps10 bead's goal is the
    # gap, the ps15 bead's goal lies behind it: the ps10 bead must not arrive first
    cfg = dict(
        SMALL,
        bead_counts=(1, 1, 0),
        obstacle_cells=tuple((r, 6) for r in range(16) if r != 8),
        starts_um=(_um((8, 7)), _um((8, 12))),
        goals_um=(_um((8, 6)), _um((8, 2))),
    )
    snap = _snapshot(oet_gym.parallel_env(**cfg), 0)
    a, b = snap.agent_ids
    assert sealing_arrivals(snap, {a: int(Action.LEFT), b: 0}) == {a, b}
    assert sealing_arrivals(snap, {a: 0, b: int(Action.LEFT)}) == set()

    assert not run_episode(oet_gym.parallel_env(**cfg), _Left(), seed=0).success
    shielded = ShieldedPolicy(_Left(), expert="cbs", patience=None)
    m = run_episode(oet_gym.parallel_env(**cfg), shielded, seed=0)
    assert m.success and shielded.stats()["beads_handed_over"] == 2


def test_an_arrival_that_walls_off_a_goal_another_bead_needs_is_caught():
    from oet_agents.shield import sealing_arrivals
    from oet_gym.actions import Action

    # Three ps10 beads on the right of a wall (column 6, one gap at row 8). Goals: the
    # gap, one cell behind the wall, one on the right. Once the gap's bead arrives, both
    # beads still to come can reach a free goal (the right one): a per-bead check passes,
    # but only one of them can have it; the goal behind the wall is lost.
    cfg = dict(
        SMALL,
        bead_counts=(3, 0, 0),
        obstacle_cells=tuple((r, 6) for r in range(16) if r != 8),
        starts_um=(_um((8, 7)), _um((3, 12)), _um((13, 12))),
        goals_um=(_um((8, 6)), _um((8, 2)), _um((12, 12))),
    )
    import dataclasses

    snap = _snapshot(oet_gym.parallel_env(**cfg), 0)
    # Fix the assignment (the env's may differ): bead i -> goal i.
    order = [snap.agent_ids.index(a) for a in snap.agent_ids]
    cells = [tuple(int(x) for x in snap.cells[i]) for i in order]
    goals = {(8, 7): (8, 6), (3, 12): (8, 2), (13, 12): (12, 12)}
    snap = dataclasses.replace(snap, goals=np.array([goals[c] for c in cells]))
    gap = snap.agent_ids[cells.index((8, 7))]
    others = set(snap.agent_ids) - {gap}
    arrive = {a: (int(Action.LEFT) if a == gap else 0) for a in snap.agent_ids}
    sealed = sealing_arrivals(snap, arrive)
    assert gap in sealed and sealed & others
    assert sealing_arrivals(snap, {a: 0 for a in snap.agent_ids}) == set()

    # Left is legal for ever on the right side, so the watchdog has to hand that bead over.
    shielded = ShieldedPolicy(_Left(), expert="cbs", patience=5)
    m = run_episode(oet_gym.parallel_env(**cfg), shielded, seed=0)
    assert m.success and m.escapes == m.collisions == 0


def test_the_free_cell_labels_are_kept_only_for_the_same_free_cells():
    from scipy.ndimage import label

    from oet_agents.shield import _free_labels

    rng = np.random.default_rng(3)
    free = rng.random((3, 12, 12)) > 0.4
    eight = np.ones((3, 3), dtype=bool)
    for t in range(3):
        np.testing.assert_array_equal(_free_labels(free, t), label(free[t], structure=eight)[0])
    assert _free_labels(free, 1) is _free_labels(free.copy(), 1)  # same cells: kept
    walled = free.copy()
    walled[1, :, 6] = False  # a wall down the middle splits type 1's cells
    got = _free_labels(walled, 1)
    np.testing.assert_array_equal(got, label(walled[1], structure=eight)[0])
    assert got.max() > label(free[1], structure=eight)[0].max() or not free[1].any()
    np.testing.assert_array_equal(_free_labels(free, 1), label(free[1], structure=eight)[0])
