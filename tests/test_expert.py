"""The expert policies (CBS / ECBS / PA with rolling re-planning) on the env."""

import numpy as np
import pytest

import oet_gym
from oet_agents import make_policy, run_episode
from oet_agents.expert import ExpertPolicy
from oet_agents.mapf import MAPFProblem, solve, validate_plan
from oet_gym.task.snapshot import ARRIVED
from tests.conftest import SMALL


@pytest.mark.parametrize("method", ["cbs", "ecbs", "pa"])
def test_expert_solves_small_tasks_without_failures(method):
    for seed in range(3):
        env = oet_gym.parallel_env(**SMALL)
        policy = make_policy(method, debug=True)
        m = run_episode(env, policy, seed=seed)
        assert m.success, (method, seed, m.summary())
        assert m.escapes == 0 and m.collisions == 0
        assert policy.history and all(r.plan is not None for _, r in policy.history)


def test_expert_with_drifting_impurities():
    cfg = dict(SMALL, disturbances={"impurity_count": 3}, max_steps=60)
    for seed in range(3):
        env = oet_gym.parallel_env(**cfg)
        policy = make_policy("ecbs", debug=True)
        m = run_episode(env, policy, seed=seed)
        assert m.escapes == 0 and m.collisions == 0, (seed, m.summary())


@pytest.mark.parametrize("method", ["ecbs", "pa"])
def test_expert_on_physics_backend(method):
    for seed in range(3):
        env = oet_gym.parallel_env(**dict(SMALL, backend="physics"))
        m = run_episode(env, make_policy(method), seed=seed)
        assert m.success and m.escapes == 0 and m.collisions == 0, (seed, m.summary())


@pytest.mark.xfail(
    reason="known: the calibrated r_s are quasi-static; two 20 µm beads whose traps move "
    "side by side 31.6 µm apart (r_s 31.0 µm) lose one by vertical DEP on the physics backend, "
    "and the safety margin is dropped for this pair because its goals are that close",
    strict=False,
)
def test_cbs_expert_physics_parallel_moves_at_the_safe_distance():
    env = oet_gym.parallel_env(**dict(SMALL, backend="physics"))
    m = run_episode(env, make_policy("cbs", time_limit_s=30, fallback=False), seed=1)
    assert m.escapes == 0


def test_plan_is_reused_while_valid_and_redone_on_reassignment():
    # goals fixed: one plan for the whole episode
    env = oet_gym.parallel_env(**dict(SMALL, goal_assignment="once"))
    policy = make_policy("cbs")
    m = run_episode(env, policy, seed=0)
    assert m.success
    assert len(policy.history) == 1
    # periodic re-assignment every step may change goals: the expert replans when they do
    env = oet_gym.parallel_env(**dict(SMALL, goal_assignment="periodic", assignment_period=1))
    policy = make_policy("cbs")
    observations, infos = env.reset(seed=0)
    policy.reset(seed=0)
    goals_seen = []
    while env.agents:
        snap = next(iter(infos.values()))["snapshot"]
        goals_seen.append(snap.goals.copy())
        actions = policy.act(observations, infos)
        observations, _, _, _, infos = env.step(actions)
    plan_steps = [step for step, _ in policy.history]
    # a replan happened at every step where an active bead's goal changed
    for k in range(1, len(goals_seen)):
        if not np.array_equal(goals_seen[k], goals_seen[k - 1]):
            assert k in plan_steps or k - 1 in plan_steps


def test_expert_actions_follow_a_valid_plan():
    env = oet_gym.parallel_env(**dict(SMALL, goal_assignment="once"))
    observations, infos = env.reset(seed=4)
    snap = next(iter(infos.values()))["snapshot"]
    problem = MAPFProblem.from_snapshot(snap)
    result = solve(problem, "cbs", debug=True)
    assert result.solved
    validate_plan(problem, result.plan)
    policy = ExpertPolicy("cbs")
    policy.reset(seed=4)
    actions = policy.act(observations, infos)
    plan = policy._plan
    for agent, a in actions.items():
        i = snap.index(agent)
        path = plan[i]
        if len(path) > 1:
            assert tuple(path[0] + oet_gym.actions.ACTION_DELTAS[a]) == tuple(path[1])


def test_every_bead_arrives_on_its_goal_cell():
    env = oet_gym.parallel_env(**dict(SMALL, goal_assignment="once"))
    run_episode(env, make_policy("pa"), seed=2)
    snap = env.snapshot
    assert (snap.status == ARRIVED).all()
    assert np.array_equal(snap.cells, snap.goals)


def test_bad_expert_arguments():
    with pytest.raises(ValueError, match="method='astar'"):
        ExpertPolicy("astar")
    with pytest.raises(ValueError, match="time_limit_s"):
        make_policy("cbs", time_limit_s=0)
    with pytest.raises(ValueError, match="debris_margin_um"):
        make_policy("ecbs", debris_margin_um=-1)
    with pytest.raises(ValueError, match="node_limit"):
        make_policy("cbs", node_limit=0)
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("cbs2")


def test_node_limit_makes_the_expert_independent_of_the_clock():
    # with a node limit well inside a generous time limit, two runs choose the same plans
    cfg = dict(SMALL, goal_assignment="once")
    runs = []
    for _ in range(2):
        policy = make_policy("cbs", time_limit_s=60.0, node_limit=50)
        m = run_episode(oet_gym.parallel_env(**cfg), policy, seed=3)
        runs.append((m.path_lengths, [(s, r.solver, r.status) for s, r in policy.history]))
    assert runs[0] == runs[1]
