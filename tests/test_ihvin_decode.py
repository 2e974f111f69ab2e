"""Safe decoding of the IHVIN-GAT logits (no expert): conflict-free joint moves, detours."""

import dataclasses

import numpy as np
import pytest

import oet_gym
from oet_agents import run_episode
from oet_agents.ihvin import IHVINGAT, IHVINGATConfig
from oet_agents.ihvin.decode import detour_scores, free_cells, path_prior, safe_decode
from oet_agents.ihvin.policy import (
    GUIDED,
    SAMPLED,
    SAMPLED_SHIELDED,
    IHVINGATPolicy,
    make_ihvin_gat,
)
from oet_agents.shield import violations
from oet_gym.actions import Action
from tests.conftest import SMALL

NEG = -np.inf


def _um(rc):
    """Centre (x, y) in µm of cell (row, col) on the 10 µm grid."""
    return (rc[1] * 10 + 5.0, rc[0] * 10 + 5.0)


def _snapshot(**cfg):
    _, infos = oet_gym.parallel_env(**dict(SMALL, **cfg)).reset(seed=0)
    return next(iter(infos.values()))["snapshot"]


#: Bead a crosses the grid along row 8; bead b stands next to its goal (7, 8), which lies
#: on a's shortest path, 7 cells ahead of it.
GOAL_ON_THE_WAY = dict(
    bead_counts=(2, 0, 0),
    starts_um=(_um((8, 1)), _um((6, 8))),
    goals_um=(_um((8, 14)), _um((7, 8))),
)


def _logits(*preferred):
    """One row per bead: its preferred moves in order (then STOP), the rest forbidden."""
    out = np.full((len(preferred), 9), NEG)
    for k, moves in enumerate(preferred):
        for rank, a in enumerate([*moves, int(Action.STOP)]):
            out[k, a] = -float(rank)
    return out


def test_two_beads_stepping_towards_each_other_the_surer_one_moves():
    # two ps10 beads 40 µm apart on one row, each wants to step towards the other: both
    # moving leaves 20 µm < r_s = 20.2 µm, one moving leaves 30 µm
    snap = _snapshot(bead_counts=(2, 0, 0), starts_um=(_um((5, 5)), _um((5, 9))))
    a, b = snap.agent_ids
    right, left, up = int(Action.RIGHT), int(Action.LEFT), int(Action.UP)
    logits = _logits([right], [left, up])
    logits[0, right] = 5.0  # a is sure of its move, b is not
    greedy = {a: right, b: left}
    assert violations(snap, greedy, margin_um=1.0) == {a, b}
    out = safe_decode(snap, [a, b], logits, margin_um=1.0)
    assert out == {a: right, b: up}  # b takes its second choice
    assert violations(snap, out, margin_um=1.0) == set()
    # by distance to the goal instead: the same here (equal distances: a first, stable)
    assert safe_decode(snap, [b, a], logits[::-1], margin_um=1.0) == out


def _walk_real_states(decide, episodes=4, steps=4):
    """Step a 25-bead kinematic env with ``decide(observations, snapshot)``'s joint moves."""
    env = oet_gym.parallel_env(bead_counts=(8, 8, 9), backend="kinematic")
    for seed in range(episodes):
        observations, infos = env.reset(seed=seed)
        for _ in range(steps):
            snap = next(iter(infos.values()))["snapshot"]
            observations, _, _, _, infos = env.step(decide(observations, snap))


def test_safe_decode_keeps_every_constraint_on_real_states():
    rng = np.random.default_rng(0)
    checked = []

    def decide(observations, snap):
        agents = list(observations)
        masks = np.stack([observations[x]["action_mask"] for x in agents]).astype(bool)
        logits = np.where(masks, rng.normal(size=masks.shape) * 3, NEG)
        logits[:, 0] = rng.normal(size=len(agents))
        out = safe_decode(snap, agents, logits, margin_um=1.0)
        assert set(out) == set(agents)
        assert violations(snap, out, margin_um=1.0) == set()
        greedy = dict(zip(agents, logits.argmax(1).tolist(), strict=True))
        checked.append(bool(violations(snap, greedy, margin_um=1.0)))
        return out

    _walk_real_states(decide)
    assert any(checked)  # the greedy joint moves did break r_s somewhere


def test_free_cells_are_cached_per_arrival_state():
    from oet_agents import make_policy
    from oet_agents.mapf import MAPFProblem

    env = oet_gym.parallel_env(bead_counts=(3, 3, 3), backend="kinematic")
    policy = make_policy("greedy")
    observations, infos = env.reset(seed=1)
    policy.reset(seed=1)
    cache: dict = {}
    hits = computed = 0
    while env.agents:
        snap = next(iter(infos.values()))["snapshot"]
        before = cache.get("free")
        free = free_cells(snap, cache)
        hits += free is before
        computed += free is not before
        np.testing.assert_array_equal(free, MAPFProblem.from_snapshot(snap, agents=[]).free)
        assert not free.flags.writeable
        observations, _, _, _, infos = env.step(policy.act(observations, infos))
    arrivals = int((snap.status != 0).sum())
    assert hits > 0 and 1 <= computed <= arrivals + 1  # once at the start, once per change


def test_a_bead_with_no_safe_move_stays():
    snap = _snapshot(bead_counts=(2, 0, 0), starts_um=(_um((5, 5)), _um((5, 8))))
    a, b = snap.agent_ids
    right, left = int(Action.RIGHT), int(Action.LEFT)
    logits = _logits([right], [left])
    logits[:, 0] = NEG  # neither may stop on its own preference: the fallback is to stay
    logits[0, right] = 5.0
    out = safe_decode(snap, [a, b], logits, margin_um=0.0)
    assert out[b] == int(Action.STOP) and violations(snap, out) == set()


def _ranked(*rows):
    """Logits from explicit rankings: row k's moves best first, the rest forbidden."""
    out = np.full((len(rows), 9), NEG)
    for k, moves in enumerate(rows):
        for rank, a in enumerate(moves):
            out[k, int(a)] = -float(rank)
    return out


def test_a_pushing_bead_moves_the_bead_in_its_way_first():
    # a wants RIGHT, but b stands 30 µm ahead (a's move would leave 20 < 21.2 µm); b would
    # rather stay, and steps UP (its best move other than staying) only when pushed
    snap = _snapshot(bead_counts=(2, 0, 0), starts_um=(_um((5, 5)), _um((5, 8))))
    a, b = snap.agent_ids
    logits = _ranked([Action.RIGHT, Action.STOP], [Action.STOP, Action.UP, Action.RIGHT])
    assert safe_decode(snap, [a, b], logits) == {a: 0, b: 0}
    for push in ([1.0, 0.0], [1.0, 1.0]):  # b's own priority is lower either way
        out = safe_decode(snap, [a, b], logits, push=np.array(push))
        assert out == {a: int(Action.RIGHT), b: int(Action.UP)}
        assert violations(snap, out, margin_um=1.0) == set()
    # b has no move but staying: a cannot push it, and stays (b keeps its choice)
    stuck = _ranked([Action.RIGHT, Action.STOP], [Action.STOP])
    assert safe_decode(snap, [a, b], stuck, push=np.array([1.0, 0.0])) == {a: 0, b: 0}
    # the higher priority decides first: b pushes a out of its way instead
    back = _ranked([Action.RIGHT, Action.STOP, Action.LEFT], [Action.LEFT, Action.STOP])
    out = safe_decode(snap, [a, b], back, push=np.array([1.0, 2.0]))
    assert out == {a: int(Action.LEFT), b: int(Action.LEFT)}
    assert violations(snap, out, margin_um=1.0) == set()


def test_a_push_chains_as_deep_as_push_depth():
    # a, b, c in a row, 30 µm apart; a wants RIGHT, b and c can only step RIGHT or stay
    snap = _snapshot(bead_counts=(3, 0, 0), starts_um=(_um((5, 2)), _um((5, 5)), _um((5, 8))))
    agents = list(snap.agent_ids)
    right = int(Action.RIGHT)
    logits = _ranked([right, 0], [0, right], [0, right])
    push = np.array([1.0, 0.0, 0.0])
    assert safe_decode(snap, agents, logits, push=push, push_depth=1) == dict.fromkeys(agents, 0)
    out = safe_decode(snap, agents, logits, push=push, push_depth=2)
    assert out == dict.fromkeys(agents, right)
    assert violations(snap, out, margin_um=1.0) == set()


def test_safe_decode_with_pushes_keeps_every_constraint_on_real_states():
    rng = np.random.default_rng(1)
    pushed = []

    def decide(observations, snap):
        agents = list(observations)
        free = free_cells(snap)
        logits = rng.normal(size=(len(agents), 9)) * 3  # unmasked: moves into beads too
        push = np.where(rng.random(len(agents)) < 0.3, rng.random(len(agents)) + 0.1, 0.0)
        out = safe_decode(snap, agents, logits, free, push=push, push_depth=2)
        assert violations(snap, out, free, margin_um=1.0) == set()
        pushed.append(out != safe_decode(snap, agents, logits, free))
        return out

    _walk_real_states(decide)
    assert any(pushed)  # the pushes changed some joint moves


def test_bad_decode_arguments_name_the_problem():
    snap = _snapshot(bead_counts=(2, 0, 0), starts_um=(_um((5, 5)), _um((5, 8))))
    with pytest.raises(ValueError, match="order"):
        safe_decode(snap, list(snap.agent_ids), np.zeros((2, 9)), order="random")
    with pytest.raises(ValueError, match="shape"):
        safe_decode(snap, list(snap.agent_ids), np.zeros((2, 5)))
    with pytest.raises(ValueError, match="push must have shape"):
        safe_decode(snap, list(snap.agent_ids), np.zeros((2, 9)), push=np.ones(3))
    with pytest.raises(ValueError, match="push_depth"):
        safe_decode(snap, list(snap.agent_ids), np.zeros((2, 9)), push_depth=0)
    model = IHVINGAT(IHVINGATConfig(grid_shape=(16, 16)))
    for kwargs, name in [
        ({"decode": "beam"}, "decode"),
        ({"order": "x"}, "order"),
        ({"margin_um": -1.0}, "margin_um"),
        ({"stall_patience": 0}, "stall_patience"),
        ({"stall_noise": -0.5}, "stall_noise"),
        ({"path_prior": -1.0}, "path_prior"),
        ({"yield_cost": -1.0}, "yield_cost"),
        ({"decode": "argmax", "path_prior": 1.0}, "path_prior"),
        ({"push_depth": -1}, "push_depth"),
        ({"decode": "safe", "stall_yield": True}, "stall_yield"),
        ({"give_way": -1}, "give_way"),
        ({"give_way": 2.5}, "give_way"),
        ({"give_way": 5}, "give_way needs decode='safe'"),
        ({"decode": "safe", "stall_patience": None, "give_way": 5}, "stall_patience"),
        ({"arrival_cost": -1.0}, "arrival_cost"),
        ({"decode": "safe", "arrival_cost": 1.0}, "arrival_cost needs path_prior"),
        ({"decode": "sample", "temperature": 0.0}, "temperature"),
        ({"decode": "sample", "temperature": float("nan")}, "temperature"),
        ({"decode": "sample", "min_prob": 1.0}, "min_prob"),
        ({"decode": "sample", "min_prob": -0.1}, "min_prob"),
        ({"min_prob": 0.1}, "min_prob needs decode='sample'"),
    ]:
        with pytest.raises(ValueError, match=name):
            IHVINGATPolicy(model, **kwargs)


def test_detour_scores_lead_around_a_wall():
    # obstacles in column 8, rows 2..13; the bead at (8, 7) wants its goal at (8, 10)
    # straight through the wall (the model's favourite move is RIGHT, into it)
    snap = _snapshot(
        bead_counts=(1, 0, 0),
        obstacle_cells=tuple((r, 8) for r in range(2, 14)),
        starts_um=(_um((8, 7)),),
        goals_um=(_um((8, 10)),),
    )
    (a,) = snap.agent_ids
    logits = np.zeros((1, 9))
    logits[0, int(Action.RIGHT)] = 5.0
    scores = detour_scores(snap, [a], logits)
    assert scores[0, int(Action.RIGHT)] == NEG  # a blocked cell: no path through it
    best = int(np.argmax(scores[0]))
    assert best == int(Action.DOWN)  # along the wall to its nearer end (row 13)
    assert scores[0, 0] < scores[0, best]  # waiting is worse than the path's next step
    noisy = detour_scores(snap, [a], logits, rng=np.random.default_rng(0), noise=1.0)
    assert np.isfinite(noisy).sum() == np.isfinite(scores).sum() and not np.allclose(
        noisy[np.isfinite(noisy)], scores[np.isfinite(scores)]
    )


def test_path_prior_is_the_detour_field_and_a_bead_near_its_goal_yields():
    # b's goal is 7 cells ahead of a (beyond the 6-cell horizon)
    snap = _snapshot(**GOAL_ON_THE_WAY)
    a, b = snap.agent_ids
    logits = np.zeros((2, 9))
    base = path_prior(snap, [a, b], logits)
    detour = detour_scores(snap, [a, b], logits)
    moves = np.isfinite(detour[:, 1:])
    assert np.array_equal(moves, np.isfinite(base[:, 1:]))
    assert np.allclose(base[:, 1:][moves], detour[:, 1:][moves], atol=2e-3)  # no tie-break
    assert int(np.argmax(base[0])) == int(Action.RIGHT)
    assert int(np.argmax(base[1])) == int(Action.DOWN)  # b's best move is to arrive

    cache: dict = {}
    out = path_prior(snap, [a, b], logits, yield_cost=3.0, graphs=cache)
    assert np.array_equal(out[0], base[0])  # a has further to go: it never yields
    down = int(Action.DOWN)
    assert out[1, down] == base[1, down] - 3.0  # arriving on a's way costs the yield
    assert out[1, 0] == base[1, 0]  # waiting where it stands (off a's first 6 cells) does not
    assert int(np.argmax(out[1])) != down
    assert len(cache) == 1  # one type, one free mask
    assert np.array_equal(path_prior(snap, [a, b], logits, yield_cost=3.0, graphs=cache), out)
    # within the horizon any cell near the path costs: a two cells to the left of b
    snap2 = _snapshot(
        bead_counts=(2, 0, 0),
        starts_um=(_um((8, 4)), _um((6, 8))),
        goals_um=(_um((8, 14)), _um((7, 8))),
    )
    near = path_prior(snap2, [a, b], logits, yield_cost=3.0)
    far = path_prior(snap2, [a, b], logits)
    assert near[1, 0] == far[1, 0] - 3.0  # b stands within r_s of a's next cells


class _Straight:
    """A stand-in for the model: each bead's logits point straight at ``goal``."""

    training = False
    _inference = "eager"

    def __init__(self, goal):
        self.goal = np.asarray(goal)

    def eval(self):
        return self

    def __call__(self, **inputs):
        import torch

        from oet_gym.actions import ACTION_DELTAS

        pos = inputs["positions"][0].numpy()
        out = torch.full((1, len(pos), 9), -5.0)
        for k, p in enumerate(pos):
            step = np.sign(self.goal - np.round(p)).astype(int)
            out[0, k, int(np.flatnonzero((ACTION_DELTAS == step).all(1))[0])] = 5.0
        return out  # (batch 1, beads, 9), as the model


def _arrived(snap, agent):
    """``snap`` with ``agent`` arrived at its goal (a static obstacle from then on)."""
    import dataclasses

    i = snap.index(agent)
    status, cells = snap.status.copy(), snap.cells.copy()
    status[i], cells[i] = 1, snap.goals[i]
    return dataclasses.replace(snap, status=status, cells=cells)


def _path_cost(snap, agent):
    from oet_agents.ihvin.decode import static_path

    p = static_path(snap, agent, free_cells(snap))
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


def test_an_arrival_costs_what_it_adds_to_the_others_paths():
    from oet_agents.ihvin.decode import CUT_OFF_CELLS

    snap = _snapshot(**GOAL_ON_THE_WAY)
    a, b = snap.agent_ids
    logits = np.zeros((2, 9))
    base = path_prior(snap, [a, b], logits)
    cache: dict = {}
    out = path_prior(snap, [a, b], logits, arrival_cost=2.0, graphs=cache)
    longer = _path_cost(_arrived(snap, b), a) - _path_cost(snap, a)
    assert longer > 1.0  # a must go round b's goal
    down = int(Action.DOWN)
    assert out[1, down] == pytest.approx(base[1, down] - 2.0 * longer)
    others = np.arange(9) != down
    assert np.array_equal(out[1, others], base[1, others])  # only the arrival costs
    assert np.array_equal(out[0], base[0])  # a arrives nowhere
    assert int(np.argmax(out[1])) != down  # b lets a pass first
    weighed = path_prior(snap, [a, b], logits, arrival_cost=np.array([2.0, 0.0]))
    assert np.array_equal(weighed, base)  # b's own weight is 0
    with pytest.raises(ValueError, match="arrival_cost"):
        path_prior(snap, [a, b], logits, arrival_cost=np.array([1.0, -1.0]))
    free_after = free_cells(_arrived(snap, b))
    assert any(k[1:] == (free_after[0].tobytes(),) for k in cache)  # reused once b arrives

    # a goal in the only gap of a wall cuts the bead behind it off
    snap, (c, d) = _wall_with_a_gap((1, 1, 0), [((8, 7), (8, 6)), ((3, 12), (8, 2))])
    base = path_prior(snap, [c, d], np.zeros((2, 9)))
    out = path_prior(snap, [c, d], np.zeros((2, 9)), arrival_cost=0.5)
    left = int(Action.LEFT)
    assert out[0, left] == base[0, left] - 0.5 * CUT_OFF_CELLS


def test_the_policy_holds_an_arrival_on_another_beads_way():
    cfg = dict(SMALL, **GOAL_ON_THE_WAY)
    observations, infos = oet_gym.parallel_env(**cfg).reset(seed=0)
    a, b = next(iter(infos.values()))["snapshot"].agent_ids
    import torch

    torch.manual_seed(0)
    model = IHVINGAT(IHVINGATConfig(grid_shape=(16, 16)))
    moves = {}
    for cost in (0.0, 1.0):  # the prior outweighs the untrained model's logits
        policy = IHVINGATPolicy(model, decode="safe", path_prior=100.0, arrival_cost=cost)
        moves[cost] = policy.act(observations, infos)[b]
    assert moves[0.0] == int(Action.DOWN)  # b arrives at once, on a's way
    assert moves[1.0] != int(Action.DOWN)  # b lets a pass first

    def arrivals(patience):
        """The steps at which a and b arrive (None: not in 30 steps)."""
        env = oet_gym.parallel_env(**cfg)
        observations, infos = env.reset(seed=0)
        policy = IHVINGATPolicy(model, decode="safe", path_prior=100.0, arrival_cost=1.0,
                                stall_patience=patience, stall_noise=0.0)  # fmt: skip
        steps: dict = {}
        for step in range(1, 31):
            observations, _, _, _, infos = env.step(policy.act(observations, infos))
            snap = next(iter(infos.values()))["snapshot"]
            for x in (a, b):
                if snap.status[snap.index(x)] == 1:
                    steps.setdefault(x, step)
            if not env.agents:
                break
        return steps.get(a), steps.get(b)

    # b waits for a, but a cannot pass within r_s of b: without a stall rule both wait
    assert arrivals(None) == (None, None)
    # stalled after 2 steps, b no longer waits: it arrives and a goes round its goal
    at_a, at_b = arrivals(2)
    assert at_b is not None and at_b <= 4 and at_a is not None


def test_the_stall_rule_gets_a_bead_round_a_wall_the_model_walks_into():
    cfg = dict(
        SMALL,
        bead_counts=(1, 0, 0),
        obstacle_cells=tuple((r, 8) for r in range(2, 14)),
        starts_um=(_um((8, 6)),),
        goals_um=(_um((8, 10)),),
        max_steps=40,
    )
    for patience, arrives in [(None, False), (3, True)]:
        policy = IHVINGATPolicy(
            _Straight((8, 10)), jit=False, decode="safe", stall_patience=patience
        )
        m = run_episode(oet_gym.parallel_env(**cfg), policy, seed=0)
        assert m.success is arrives, (patience, m.summary())
        assert m.escapes == m.collisions == 0
        assert (policy.stats()["actions_replaced"] > 0) is arrives


class _Stay:
    """A stand-in for the model that wants every bead to stay (STOP)."""

    training = False
    _inference = "eager"

    def eval(self):
        return self

    def __call__(self, **inputs):
        import torch

        out = torch.full((1, inputs["positions"].shape[1], 9), -5.0)
        out[..., 0] = 5.0
        return out


def test_a_stalled_bead_with_stall_yield_still_gives_way():
    # as in the path-prior test: b stands next to its goal, which lies on a's way; the
    # model wants both to stay, so after one step both are stalled
    cfg = dict(
        SMALL,
        bead_counts=(2, 0, 0),
        starts_um=(_um((8, 1)), _um((6, 8))),
        goals_um=(_um((8, 14)), _um((7, 8))),
    )
    moves = {}
    for stall_yield in (False, True):
        policy = IHVINGATPolicy(
            _Stay(), jit=False, decode="safe", stall_patience=1, stall_noise=0.0,
            path_prior=2.0, yield_cost=2.0, stall_yield=stall_yield,
        )  # fmt: skip
        env = oet_gym.parallel_env(**cfg)
        observations, infos = env.reset(seed=0)
        policy.reset(seed=0)
        assert policy.act(observations, infos) == {"ps10_0": 0, "ps10_1": 0}  # not stalled
        observations, _, _, _, infos = env.step({"ps10_0": 0, "ps10_1": 0})
        moves[stall_yield] = policy.act(observations, infos)
    right, down = int(Action.RIGHT), int(Action.DOWN)
    assert moves[False] == {"ps10_0": right, "ps10_1": down}  # b arrives on a's way
    assert moves[True] == {"ps10_0": right, "ps10_1": 0}  # b waits for a to pass


def test_safe_decoding_with_the_shipped_model_loses_no_bead_and_is_reproducible():
    env = oet_gym.parallel_env(bead_counts=(4, 4, 5), backend="kinematic")
    runs = []
    pushing = {**GUIDED, "push_depth": 2}
    for kwargs in ({}, {}, GUIDED, GUIDED, pushing):
        policy = make_ihvin_gat(decode="safe", **kwargs)
        m = run_episode(env, policy, seed=10_003)
        assert m.escapes == m.collisions == 0, m.summary()
        runs.append((m.steps, m.arrived, m.sum_of_costs, policy.stats()["actions_replaced"]))
    assert runs[0] == runs[1] and runs[2] == runs[3]
    assert runs[0][1] == runs[2][1] == runs[4][1] == 13  # all arrive on this seed
    assert runs[2] != runs[0]  # the path prior changed the moves


def test_the_path_prior_on_its_own_thread_gives_the_same_moves():
    env = oet_gym.parallel_env(bead_counts=(4, 4, 5), backend="kinematic", max_steps=60)
    threaded = make_ihvin_gat(decode="safe", **GUIDED)
    inline = make_ihvin_gat(decode="safe", prior_thread=False, **GUIDED)
    assert threaded.prior_thread and not inline.prior_thread
    inline.reset(seed=10_004)
    steps = []

    def check(observations: dict, infos: dict, actions: dict[str, int]) -> None:
        assert inline.act(observations, infos) == actions
        steps.append(actions)

    run_episode(env, threaded, seed=10_004, on_decision=check)
    env.close()
    assert len(steps) > 10


def test_ihvin_gat_safe_by_name():
    from oet_agents import make_policy

    policy = make_policy("ihvin-gat-safe")
    assert isinstance(policy, IHVINGATPolicy) and policy.decode == "safe"
    assert make_policy("ihvin-gat").decode == "argmax"
    guided = make_policy("ihvin-gat-guided")
    assert guided.decode == "safe" and (guided.path_prior, guided.yield_cost) == (2.0, 2.0)
    assert make_policy("ihvin-gat-guided", yield_cost=0.0).yield_cost == 0.0
    with pytest.raises(ValueError, match="ihvin-gat-safe"):
        make_policy("ihvin-gat-sfe")  # the message lists the known names


def test_the_sampled_checkpoint_ships_with_its_card_and_replays_a_seed():
    import hashlib

    from oet_agents import make_policy
    from oet_agents.ihvin.policy import SHIPPED_SAMPLED, shipped_checkpoint, shipped_model_card

    sampled = make_policy("ihvin-gat-sampled")
    assert isinstance(sampled, IHVINGATPolicy) and sampled.decode == "sample"
    # the shipped model's architecture, with the static map and the path features
    shipped = make_policy("ihvin-gat").model.config
    expect = dataclasses.replace(shipped, static_map=True, path_features=True)
    assert sampled.model.config == expect
    card = shipped_model_card(SHIPPED_SAMPLED)
    digest = hashlib.sha256(shipped_checkpoint(SHIPPED_SAMPLED).read_bytes()).hexdigest()
    assert card["sha256"] == digest and card["checkpoint"] == SHIPPED_SAMPLED
    trained = card["training"]["config"]
    assert trained["conflict_weight"] > 0 and trained["rollout_decode"] == "sample"
    env = oet_gym.parallel_env(bead_counts=(3, 3, 3), backend="kinematic", max_steps=40)
    runs = [run_episode(env, sampled, seed=s) for s in (5, 5, 6)]
    keys = [(m.steps, m.arrived, m.sum_of_costs, m.escapes) for m in runs]
    assert keys[0] == keys[1] and keys[0] != keys[2]  # seeded per episode
    assert make_policy("ihvin-gat-sampled", temperature=0.5).temperature == 0.5
    assert sampled.min_prob == SAMPLED["min_prob"] > 0 and sampled.hold_sealing
    assert sampled.make_way == SAMPLED["make_way"] > 0 and sampled.workspace_paths
    assert sampled.let_pass and sampled.unblock == SAMPLED["unblock"] > 0
    assert sampled.safe_draws and sampled.detour_after == SAMPLED["detour_after"] > 0
    assert sampled.yield_arrivals == SAMPLED["yield_arrivals"] > 0 and sampled.detour_routes
    assert make_policy("ihvin-gat-sampled", min_prob=0.0).min_prob == 0.0
    from oet_agents.shield import ShieldedPolicy

    shielded = make_policy("ihvin-gat-sampled-shielded", patience=7)
    assert isinstance(shielded, ShieldedPolicy) and shielded.patience == 7
    inner = shielded.policy
    # measured with unblock 20 (SAMPLED_SHIELDED); the raw policy unblocks sooner
    assert inner.unblock == SAMPLED_SHIELDED["unblock"] == 20 > sampled.unblock
    assert {k: v for k, v in SAMPLED_SHIELDED.items() if k != "unblock"} == {
        k: v for k, v in SAMPLED.items() if k != "unblock"
    }
    assert inner.decode == "sample" and inner.detour_routes and inner.model.config == expect
    run = run_episode(env, shielded, seed=5)
    assert run.escapes == run.collisions == 0 and shielded.stats()["actions_total"] > 0


def _wall_with_a_gap(bead_counts, starts_goals):
    """A wall in column 6 with one gap at row 8; bead k starts and ends as given, in order.

    Returns the snapshot (goals fixed to the given ones, not the env's assignment) and the
    agent ids in the order of ``starts_goals``.
    """
    import dataclasses

    snap = _snapshot(
        bead_counts=bead_counts,
        obstacle_cells=tuple((r, 6) for r in range(16) if r != 8),
        starts_um=tuple(_um(s) for s, _ in starts_goals),
        goals_um=tuple(_um(g) for _, g in starts_goals),
    )
    goal_of = dict(starts_goals)
    cells = [tuple(int(x) for x in c) for c in snap.cells]
    snap = dataclasses.replace(snap, goals=np.array([goal_of[c] for c in cells]))
    return snap, [snap.agent_ids[cells.index(s)] for s, _ in starts_goals]


def test_a_sealing_arrival_is_decoded_again_and_the_beads_after_it_adapt():
    from oet_agents.ihvin.decode import _decode_once, _hold_sealing
    from oet_agents.shield import sealing_arrivals

    # Bead a (ps10) stands at the gap's mouth, the gap is its goal; bead b (ps15) must get
    # through the gap to its goal behind the wall, so a must not arrive first. Bead c
    # (ps15) decides after a and steps left to 30 µm from the gap, which is safe from a
    # arriving but 20 µm < 24.3 µm from a held back at (8, 7): holding a after the
    # decoding would break r_s.
    snap, (a, b, c) = _wall_with_a_gap(
        (1, 2, 0), [((8, 7), (8, 6)), ((3, 12), (8, 2)), ((8, 10), (14, 14))]
    )
    left = int(Action.LEFT)
    logits = _logits([left], [], [left])
    logits[0, left] = 5.0  # a decides first, c second
    logits[2, left] = 4.0
    agents = [a, b, c]
    free = free_cells(snap)
    rows = np.array([snap.index(x) for x in agents])
    chosen = _decode_once(logits, snap, rows, free, 1.0, "confidence", None, 2).tolist()
    first = dict(zip(agents, chosen, strict=True))
    assert first == {a: left, b: 0, c: left}
    assert sealing_arrivals(snap, first, free) == {a, b, c}  # b or c: one is cut off
    assert _hold_sealing(snap, first, free, 1.0) == (None, [a])  # holding a breaks r_s
    out = safe_decode(snap, agents, logits, free, margin_um=1.0)
    assert out == {a: 0, b: 0, c: 0}  # decoded again with a's arrival forbidden
    assert sealing_arrivals(snap, out, free) == set()
    assert violations(snap, out, free, margin_um=1.0) == set()


def test_one_sealing_arrival_does_not_hold_back_the_other_arrivals():
    from oet_agents.ihvin.decode import _hold_sealing
    from oet_agents.shield import sealing_arrivals

    # As above, a's arrival at the gap walls b's goal off; d, a ps10 far from it, arrives
    # at its own goal at the same step, which seals nothing.
    snap, (a, d, b) = _wall_with_a_gap(
        (2, 1, 0), [((8, 7), (8, 6)), ((13, 13), (14, 14)), ((3, 12), (8, 2))]
    )
    left, down_right = int(Action.LEFT), int(Action.DOWN_RIGHT)
    free = free_cells(snap)
    both = {a: left, b: 0, d: down_right}
    assert a in sealing_arrivals(snap, both, free)
    held, sealing = _hold_sealing(snap, both, free, 1.0)
    assert held == {a: 0, b: 0, d: down_right} and sealing == [a]
    assert safe_decode(snap, [a, b, d], _logits([left], [], [down_right]), free) == held
    # with a second choice, a takes it instead of waiting next to the gap
    right = int(Action.RIGHT)
    out = safe_decode(snap, [a, b, d], _logits([left, right], [], [down_right]), free)
    assert out == {a: right, b: 0, d: down_right}


def _corridor(max_steps=60):
    """Two ps10 beads swap ends of a corridor (row 8) with one siding (column 7, up)."""
    open_cells = {(8, c) for c in range(1, 15)} | {(r, 7) for r in range(4, 8)}
    return oet_gym.parallel_env(**dict(
        SMALL,
        bead_counts=(2, 0, 0),
        obstacle_cells=tuple(
            (r, c) for r in range(16) for c in range(16) if (r, c) not in open_cells
        ),
        starts_um=(_um((8, 2)), _um((8, 13))),
        goals_um=(_um((8, 13)), _um((8, 2))),
        goal_assignment="off",  # bead j to goal j: they must pass each other
        max_steps=max_steps,
    ))  # fmt: skip


def _corridor_swap(give_way):
    """The corridor run by the safe decoding of a model that says stay."""
    policy = IHVINGATPolicy(
        _Stay(), jit=False, decode="safe", stall_patience=1, stall_noise=0.0,
        path_prior=2.0, yield_cost=2.0, stall_yield=True, give_way=give_way,
    )  # fmt: skip
    return run_episode(_corridor(), policy, seed=0)


def test_give_way_lets_two_beads_pass_each_other_in_a_corridor():
    stuck = _corridor_swap(give_way=0)
    assert not stuck.success and stuck.arrived == 0  # face to face until the step limit
    passed = _corridor_swap(give_way=10)
    assert passed.success, passed.summary()
    assert passed.escapes == passed.collisions == 0
    # one of them went up the siding and back: longer than the two straight runs
    assert passed.sum_of_costs > 2 * 11


def test_make_policy_rejects_an_option_nothing_would_take():
    from oet_agents import make_policy

    assert make_policy("ihvin-gat-guided", give_way=7).give_way == 7
    with pytest.raises(TypeError, match="give_wy"):
        make_policy("ihvin-gat", give_wy=7)
    with pytest.raises(TypeError, match="patience"):
        make_policy("ihvin-gat", patience=3)  # the shield's option, without the shield
    assert make_policy("ihvin-gat-shielded", patience=3).patience == 3


def _branched_corridor(branch_cols: tuple[int, ...], b_col: int):
    """Two ps10 beads in a corridor along row 8 (columns 1-14), branches up from it.

    Each branch column has rows 4-7 open. Bead a starts at (8, 2) for (8, 13); bead b
    stands at (8, ``b_col``) with its goal at (8, 1).
    """
    open_cells = {(8, c) for c in range(1, 15)} | {(r, c) for r in range(4, 8) for c in branch_cols}
    return _snapshot(
        bead_counts=(2, 0, 0),
        obstacle_cells=tuple(
            (r, c) for r in range(16) for c in range(16) if (r, c) not in open_cells
        ),
        starts_um=(_um((8, 2)), _um((8, b_col))),
        goals_um=(_um((8, 13)), _um((8, 1))),
        goal_assignment="off",
    )


def test_give_way_scores_lead_to_the_nearest_cell_off_the_other_path():
    from oet_agents.ihvin.decode import give_way_scores, static_path

    def scene(branch):
        return _branched_corridor((7,) if branch else (), b_col=10)

    snap = scene(branch=True)
    a, b = snap.agent_ids
    free = free_cells(snap)
    path = static_path(snap, a, free)
    assert path.tolist() == [[8, c] for c in range(2, 14)]  # along the corridor
    scores = give_way_scores(snap, b, a, path, free)
    # the siding is up the branch (row 5 and above: 3 cells off row 8); b heads left to it
    assert int(np.argmax(scores)) == int(Action.LEFT)
    assert scores[int(Action.RIGHT)] < scores[int(Action.LEFT)]
    assert scores[0] < scores[int(Action.LEFT)]  # away from a siding, waiting costs more
    # no branch: no cell off a's path, so nothing to score
    snap = scene(branch=False)
    a, b = snap.agent_ids
    free = free_cells(snap)
    assert np.isneginf(give_way_scores(snap, b, a, static_path(snap, a, free), free)).all()


def test_give_way_scores_with_the_goal_weighed_step_aside_toward_the_goal():
    # a crosses along row 8 to (8, 13); b, at (8, 11), must step off a's path. Two
    # branches lead up: at column 14 (the nearer siding, 4.4 cells) and at column 7
    # (6.4 cells), the one on the way to b's goal (8, 1).
    from oet_agents.ihvin.decode import give_way_scores, goal_distances, static_path

    snap = _branched_corridor((7, 14), b_col=11)
    a, b = snap.agent_ids
    free = free_cells(snap)
    path = static_path(snap, a, free)
    goal = goal_distances(snap, b, free)
    assert goal[8 * 16 + 1] == 0 and goal[8 * 16 + 11] == pytest.approx(10.0)
    nearest = give_way_scores(snap, b, a, path, free)
    assert int(np.argmax(nearest)) == int(Action.RIGHT)  # to the siding at column 14
    for weight in (0.5, 1.0):
        toward = give_way_scores(snap, b, a, path, free, goal_dist=goal, goal_weight=weight)
        assert int(np.argmax(toward)) == int(Action.LEFT), weight  # to column 7
        assert toward[0] < toward[int(Action.LEFT)]  # off a siding, waiting costs more
    # weighted at 0 or without the distances: the nearest siding, as before
    same = give_way_scores(snap, b, a, path, free, goal_dist=goal, goal_weight=0.0)
    np.testing.assert_array_equal(same, nearest)
    # no siding can reach the goal: the distances are left out
    cut = np.full_like(goal, np.inf)
    np.testing.assert_array_equal(
        give_way_scores(snap, b, a, path, free, goal_dist=cut, goal_weight=1.0), nearest
    )


def test_siding_goal_needs_make_way_and_is_not_negative():
    from oet_agents import make_policy

    assert make_policy("ihvin-gat-sampled").siding_goal == SAMPLED["siding_goal"] > 0
    with pytest.raises(ValueError, match="siding_goal needs make_way"):
        make_policy("ihvin-gat", siding_goal=0.5)
    with pytest.raises(ValueError, match="siding_goal must be >= 0"):
        make_policy("ihvin-gat-sampled", siding_goal=-1.0)


def _sampling_state():
    import torch

    torch.manual_seed(3)
    model = IHVINGAT(IHVINGATConfig(grid_shape=(16, 16)))
    env = oet_gym.parallel_env(**dict(SMALL, bead_counts=(2, 2, 1)))
    observations, infos = env.reset(seed=4)
    return model, observations, infos


def _masked_probs(model, observations, infos):
    """The model's masked softmax per bead (rows in ``observations`` order) and the masks."""
    import torch

    from oet_agents.ihvin.inputs import inputs_from_env

    with torch.no_grad():
        logits = model(**inputs_from_env(observations, infos))[0].double()
    masks = np.stack([np.asarray(infos[a]["action_mask"], bool) for a in observations])
    masks[:, 0] = True  # STOP is always allowed
    logits[~torch.from_numpy(masks)] = -np.inf
    return torch.softmax(logits, dim=-1).numpy(), masks


def _draw_frequencies(policy, observations, infos, draws=600):
    """How often each bead (row) drew each move over ``draws`` seeded single steps."""
    counts = np.zeros((len(observations), 9))
    for seed in range(draws):
        policy.reset(seed=seed)
        actions = policy.act(observations, infos)
        for k, a in enumerate(observations):
            counts[k, actions[a]] += 1
    return counts / draws


def test_sampling_draws_allowed_moves_with_the_softmax_frequencies():
    model, observations, infos = _sampling_state()
    probs, masks = _masked_probs(model, observations, infos)
    policy = IHVINGATPolicy(model, jit=False, decode="sample")
    freq = _draw_frequencies(policy, observations, infos)
    assert (freq[~masks] == 0).all()  # never a move the mask forbids
    # binomial standard error <= 0.02 at 600 draws: 0.07 is more than 3.5 of them
    assert np.abs(freq - probs).max() < 0.07, (freq - probs).round(3)
    assert (freq > 0).sum() > len(observations)  # not one move per bead: it does sample
    assert policy.stats()["actions_total"] == len(observations)  # one act since the last reset


def test_min_prob_sampling_draws_only_the_likely_moves_renormalised():
    model, observations, infos = _sampling_state()
    probs, masks = _masked_probs(model, observations, infos)
    cut = float(np.quantile(probs[masks], 0.6))  # cuts some allowed moves of some beads
    keep = (probs >= cut) | (probs == probs.max(axis=1, keepdims=True))
    assert (masks & ~keep).any()
    expected = np.where(keep, probs, 0.0)
    expected /= expected.sum(axis=1, keepdims=True)
    policy = IHVINGATPolicy(model, jit=False, decode="sample", min_prob=cut)
    freq = _draw_frequencies(policy, observations, infos)
    assert (freq[~keep] == 0).all()  # never a cut move
    assert np.abs(freq - expected).max() < 0.07, (freq - expected).round(3)
    # above every probability but the largest: the argmax
    greedy = IHVINGATPolicy(model, jit=False).act(observations, infos)
    top = IHVINGATPolicy(model, jit=False, decode="sample", min_prob=0.999)
    top.reset(seed=0)
    assert top.act(observations, infos) == greedy


def test_sampling_is_seeded_and_tends_to_the_argmax_when_cold():
    model, observations, infos = _sampling_state()
    sampler = IHVINGATPolicy(model, jit=False, decode="sample")
    runs = []
    for seed in (1, 1, 2):
        sampler.reset(seed=seed)
        runs.append([sampler.act(observations, infos) for _ in range(5)])
    assert runs[0] == runs[1] and runs[0] != runs[2]
    greedy = IHVINGATPolicy(model, jit=False).act(observations, infos)
    cold = IHVINGATPolicy(model, jit=False, decode="sample", temperature=1e-4)
    cold.reset(seed=0)
    assert all(cold.act(observations, infos) == greedy for _ in range(5))


def _fixed_logits_model(rows):
    """A stand-in for the model: the same logits (one row per bead, in order) every call."""
    import torch

    class Fixed(torch.nn.Module):
        def forward(self, **_):
            return (torch.tensor(rows, dtype=torch.float32),)

    return Fixed()


def _gap_env(with_env=False):
    """Bead a (ps10) next to the wall's gap, its goal; bead b (ps15) must pass the gap.

    Returns (observations, infos, snapshot), and the env first if ``with_env``.
    """
    walls = tuple((r, 6) for r in range(16) if r != 8)
    env = oet_gym.parallel_env(**dict(
        SMALL, bead_counts=(1, 1, 0), obstacle_cells=walls, goal_assignment="off",
        starts_um=(_um((8, 7)), _um((3, 12))), goals_um=(_um((8, 6)), _um((8, 2))),
    ))  # fmt: skip
    observations, infos = env.reset(seed=0)
    out = observations, infos, next(iter(infos.values()))["snapshot"]
    return (env, *out) if with_env else out


@pytest.mark.parametrize("decode", ["argmax", "sample"])
def test_hold_sealing_gives_a_sealing_arrival_the_next_move(decode):
    from oet_agents.shield import sealing_arrivals

    observations, infos, snap = _gap_env()
    a, b = (snap.agent_ids[snap.index(x)] for x in observations)
    assert np.array_equal(snap.goals[snap.index(a)], (8, 6))
    left, right = int(Action.LEFT), int(Action.RIGHT)
    rows = np.full((2, 9), -3.0)
    rows[0, left], rows[0, right], rows[0, 0] = 9.0, 6.0, 3.0  # a: arrive, else right
    rows[1, 0] = 9.0  # b: stay
    options = {"decode": decode, "min_prob": 0.01 if decode == "sample" else 0.0}
    plain = IHVINGATPolicy(_fixed_logits_model(rows), jit=False, **options)
    held = IHVINGATPolicy(_fixed_logits_model(rows), jit=False, hold_sealing=True, **options)
    for seed in range(3):
        plain.reset(seed=seed)
        held.reset(seed=seed)
        first = plain.act(observations, infos)
        assert first == {a: left, b: 0}  # the likely moves (sampling: p(left) = 0.95)
        assert sealing_arrivals(snap, first) == {a, b}
        assert held.act(observations, infos) == {a: right, b: 0}
        assert held.stats()["actions_replaced"] == 1  # a's move is not its argmax
    # with no other move than arriving and staying, a stays
    rows[0, right] = -3.0
    only = IHVINGATPolicy(_fixed_logits_model(rows), jit=False, hold_sealing=True, **options)
    only.reset(seed=0)
    assert only.act(observations, infos) == {a: 0, b: 0}


def test_hold_sealing_leaves_moves_that_seal_nothing_alone():
    from oet_agents.shield import sealing_arrivals

    model, observations, infos = _sampling_state()
    plain = IHVINGATPolicy(model, jit=False, decode="sample", min_prob=0.05)
    held = IHVINGATPolicy(model, jit=False, decode="sample", min_prob=0.05, hold_sealing=True)
    snap = next(iter(infos.values()))["snapshot"]
    for seed in range(20):
        plain.reset(seed=seed)
        held.reset(seed=seed)
        actions = plain.act(observations, infos)
        assert not sealing_arrivals(snap, actions)  # nothing to hold here
        assert held.act(observations, infos) == actions  # the same draws


def test_hold_sealing_is_refused_with_the_safe_decoding():
    model, _, _ = _sampling_state()
    with pytest.raises(ValueError, match="hold_sealing is for decode='argmax' or 'sample'"):
        IHVINGATPolicy(model, decode="safe", hold_sealing=True)


def test_goal_cuts_off_names_the_beads_an_arrival_would_wall_in():
    from oet_agents.shield import goal_cuts_off

    _, _, snap = _gap_env()
    a, b = snap.agent_ids  # a (ps10) next to the gap, its goal; b (ps15) must pass it
    assert np.array_equal(snap.goals[snap.index(a)], (8, 6))
    assert goal_cuts_off(snap, a) == {b}
    assert goal_cuts_off(snap, b) == set()  # b's goal behind the wall walls in no one


def _make_way_run(make_way, steps, let_pass=False, trail=None):
    """The gap scene stepped with a's logits 'arrive, else stay' and b's 'stay'.

    ``trail``: a list that gets (a's cell, b's cell, a's status, b's status) after each step.
    """
    from oet_agents.ihvin.decode import static_path

    env, observations, infos, snap = _gap_env(with_env=True)
    a, b = snap.agent_ids
    rows = np.full((2, 9), -3.0)
    rows[0, int(Action.LEFT)], rows[0, 0] = 9.0, 3.0  # a: arrive, else stay
    rows[1, 0] = 9.0  # b: stay
    policy = IHVINGATPolicy(
        _fixed_logits_model(rows), jit=False, hold_sealing=True, make_way=make_way,
        let_pass=let_pass,
    )  # fmt: skip
    path = static_path(snap, b, free_cells(snap))
    cells, moves = [], []
    for _ in range(steps):
        if not env.agents:
            break
        actions = policy.act(observations, infos)
        moves.append(actions[a])
        observations, _, _, _, infos = env.step(actions)
        snap = next(iter(infos.values()))["snapshot"]
        cells.append(snap.cells[snap.index(a)].copy())
        if trail is not None:
            trail.append((tuple(snap.cells[0]), tuple(snap.cells[1]), *snap.status.tolist()))
    return snap, path, cells, moves, policy


def test_make_way_takes_a_held_bead_off_the_path_of_the_bead_it_would_wall_in():
    from oet_agents.shield import pair_limits

    snap, path, cells, moves, policy = _make_way_run(make_way=30, steps=12)
    a, b = snap.agent_ids
    assert moves[0] == 0  # held back: its only other move is to stay
    assert all(m != int(Action.LEFT) for m in moves)  # it never arrives and seals
    reach = pair_limits(snap, policy.margin_um)[0, 1] / snap.cell_um
    off = [bool((np.hypot(*(path - c).T) >= reach).all()) for c in cells]
    assert not off[0] and off[-1]  # from on b's path (a stands in it) to a siding
    first = off.index(True)
    assert all(off[first:])  # and it waits there
    assert policy._making == {a: (b, 1, "seal")}
    # without the rule it stays next to its goal, in b's way
    _, _, still, moves, _ = _make_way_run(make_way=0, steps=4)
    assert moves == [0, 0, 0, 0] and all(np.array_equal(c, (8, 7)) for c in still)


def test_make_way_ends_after_its_steps():
    _, _, cells, moves, _ = _make_way_run(make_way=3, steps=8)
    # held at step 1, away for steps 2-4, then its logits again: left (no arrival from
    # there) until the wall stops it, where it stays
    assert moves[0] == 0 and any(moves[1:4])
    assert not any(moves[4:6]) and all(np.array_equal(c, cells[3]) for c in cells[3:6])


def test_make_way_needs_hold_sealing():
    model, _, _ = _sampling_state()
    with pytest.raises(ValueError, match="make_way needs hold_sealing=True"):
        IHVINGATPolicy(model, decode="sample", make_way=5)
    with pytest.raises(ValueError, match="make_way must be an int >= 0"):
        IHVINGATPolicy(model, decode="sample", hold_sealing=True, make_way=-1)
    with pytest.raises(ValueError, match="let_pass needs make_way"):
        IHVINGATPolicy(model, decode="sample", hold_sealing=True, let_pass=True)
    with pytest.raises(ValueError, match="unblock needs make_way"):
        IHVINGATPolicy(model, decode="sample", hold_sealing=True, unblock=5)
    with pytest.raises(ValueError, match="unblock must be an int >= 0"):
        IHVINGATPolicy(model, decode="sample", hold_sealing=True, make_way=5, unblock=-1)


def test_let_pass_takes_the_bead_made_way_for_through_the_gap():
    trail: list = []
    _, path, _, moves, _ = _make_way_run(make_way=30, steps=30, let_pass=True, trail=trail)
    # b (its model says stay) walks its static path through the gap once a stands clear
    walked = [b for _, b, _, _ in trail]
    route = [tuple(c) for c in path.tolist()]
    assert set(walked) <= set(route) and any(b[1] < 6 for b in walked)
    moved = [route.index(b) for b in dict.fromkeys(walked)]  # one cell along it per move
    assert moved == sorted(moved) and np.all(np.diff(moved) == 1)
    # a never arrives (its goal in the gap would wall b in) while b is still to pass
    assert int(Action.LEFT) not in moves[: walked.index(next(b for b in walked if b[1] < 6))]
    # without it b stays where it started, and a waits at its siding
    trail = []
    _make_way_run(make_way=30, steps=12, trail=trail)
    assert all(b == (3, 12) for _, b, _, _ in trail)


def test_keep_clear_stops_a_rule_move_into_another_bead_s_move():
    from oet_agents.ihvin.decode import keep_clear, near_path
    from oet_agents.shield import pair_limits

    probe = _snapshot(bead_counts=(2, 0, 0), starts_um=(_um((8, 2)), _um((8, 12))))
    reach = pair_limits(probe, 1.0)[0, 1] / probe.cell_um  # r_s + 1 µm, in cells
    gap = int(np.floor(reach)) + 2  # one step of either is safe, of both is not
    snap = _snapshot(bead_counts=(2, 0, 0), starts_um=(_um((8, 2)), _um((8, 2 + gap))))
    a, b = snap.agent_ids
    right, left = int(Action.RIGHT), int(Action.LEFT)
    assert keep_clear(snap, {a: right, b: left}, [a]) == {a: 0, b: left}
    assert keep_clear(snap, {a: right, b: 0}, [a]) == {a: right, b: 0}
    assert keep_clear(snap, {a: right, b: left}, []) == {a: right, b: left}  # not a rule's
    # near_path: the cells within r_s + 1 µm of a path
    k = int(np.floor(reach))
    assert near_path(snap, a, b, (8, 2), np.array([[0, 0], [8, 2 + k]]))
    assert not near_path(snap, a, b, (8, 2), np.array([[8, 3 + k]]))
    assert near_path(snap, a, b, np.array([[0, 0], [8, 3]]), np.array([[8, 3 + k]]))


def _corridor_stay(unblock, steps=60):
    """The corridor run by the sampled decoding of a model that says stay, with the rules."""
    policy = IHVINGATPolicy(
        _Stay(), jit=False, decode="sample", hold_sealing=True, make_way=30, let_pass=True,
        unblock=unblock,
    )  # fmt: skip
    env = _corridor(max_steps=steps)
    observations, infos = env.reset(seed=0)
    cells = []
    while env.agents:
        actions = policy.act(observations, infos)
        observations, _, _, _, infos = env.step(actions)
        snap = next(iter(infos.values()))["snapshot"]
        cells.append((tuple(snap.cells[0]), tuple(snap.cells[1]), *snap.status.tolist()))
    return cells, snap


def test_unblock_has_the_bead_in_a_stalled_bead_s_way_make_way():
    from oet_gym.task.snapshot import ACTIVE

    cells, snap = _corridor_stay(unblock=3, steps=40)
    # both stall; the first (ps10_0, as far from its goal as the other) has the other,
    # which stands on its path, go up the siding (3 cells off row 8), and walks past it
    up = next(k for k, (_, b, _, _) in enumerate(cells) if b == (5, 7))
    past = next(k for k, (a, _, _, _) in enumerate(cells) if a[1] > 7)
    assert up < past and all(b == (5, 7) for _, b, _, _ in cells[up : past + 1])
    assert snap.status.tolist() == [ACTIVE, ACTIVE]  # nobody lost (the model says stay)
    # the turn ends once the other's own way home keeps clear of ps10_0's: from then on
    # both follow their models again (here: stay)
    assert cells[-1][0] == cells[-2][0] and cells[-1][0][1] > 7
    # without the rule neither moves
    cells, snap = _corridor_stay(unblock=0, steps=20)
    assert all(a == (8, 2) and b == (8, 13) for a, b, _, _ in cells)


def test_a_bead_held_for_sealing_goes_first_when_the_other_was_making_way_for_it():
    model = _fixed_logits_model(np.zeros((2, 9)))
    _, _, snap = _gap_env()
    a, b = snap.agent_ids  # a's arrival would wall b in
    policy = IHVINGATPolicy(model, jit=False, hold_sealing=True, make_way=10, unblock=5)
    policy._making = {b: (a, 0, "block")}  # b was making way for a
    policy._start_making_way(snap, {a})
    assert policy._making == {a: (b, policy._step, "seal")}


def test_workspace_paths_feed_the_snapshot_s_free_cells_to_the_path_features():

    seen = []

    class Spy(IHVINGAT):
        def forward(self, *args, **kwargs):
            seen.append(kwargs.get("workspace_free"))
            return super().forward(*args, **kwargs)

    model = Spy(IHVINGATConfig(grid_shape=(16, 16), n_types=3, reward_hidden=4,
                               q_channels=4, vi_iterations=(2, 2, 2), resnet_stem=4,
                               resnet_bottleneck=4, resnet_out=8, node_dim=8,
                               graph_dim=8, attention_dim=4, path_features=True))  # fmt: skip
    observations, infos, snap = _gap_env()  # a wall the beads' maps do not show whole
    known = free_cells(snap)[[int(snap.agent_types[snap.index(a)]) for a in observations]]
    assert not known.all()
    IHVINGATPolicy(model, jit=False, workspace_paths=True).act(observations, infos)
    IHVINGATPolicy(model, jit=False).act(observations, infos)
    assert len(seen) == 2 and seen[1] is None
    np.testing.assert_array_equal(seen[0].numpy(), known[None])
    with pytest.raises(ValueError, match="workspace_paths needs a model with path features"):
        IHVINGATPolicy(_sampling_state()[0], workspace_paths=True)


def _in_the_way(gap_extra=0):
    """Bead a (ps10) at (8, 2) heads right for (8, 13); bead b (ps10) stands on row 8.

    b stands at the first column where a's move right would bring the two traps within
    r_s + 1 µm (plus ``gap_extra`` columns). Returns the env.
    """
    from oet_agents.shield import pair_limits

    limit = pair_limits(_snapshot(bead_counts=(2, 0, 0)), 1.0)[0, 1]  # µm, ps10-ps10
    col = 3 + int(np.floor(limit / 10.0)) + gap_extra  # 10 µm cells
    return oet_gym.parallel_env(**dict(
        SMALL, bead_counts=(2, 0, 0), goal_assignment="off",
        starts_um=(_um((8, 2)), _um((8, col))), goals_um=(_um((8, 13)), _um((2, col))),
    ))  # fmt: skip


def test_progress_blocked_when_every_shortest_move_runs_into_a_standing_bead():
    from oet_agents.ihvin.decode import progress_blocked

    right, up = np.zeros((1, 9), dtype=bool), np.zeros((1, 9), dtype=bool)
    right[0, int(Action.RIGHT)] = up[0, int(Action.UP)] = True
    for extra, blocked in ((0, True), (1, False)):
        _, infos = _in_the_way(extra).reset(seed=0)
        snap = next(iter(infos.values()))["snapshot"]
        a = snap.agent_ids[0]
        free = free_cells(snap)
        assert progress_blocked(snap, [a], right, free).tolist() == [blocked]
        assert progress_blocked(snap, [a], up, free).tolist() == [False]  # up is open
        assert progress_blocked(snap, [a], right | up, free).tolist() == [False]


def _first_moves(env, rows, steps=6, **options):
    """a's cell after each step, with a model of fixed logits ``rows`` (a's, then b's)."""
    policy = IHVINGATPolicy(_fixed_logits_model(rows), jit=False, **options)
    observations, infos = env.reset(seed=0)
    policy.reset(seed=0)
    out = []
    for _ in range(steps):
        observations, _, _, _, infos = env.step(policy.act(observations, infos))
        out.append(tuple(int(x) for x in next(iter(infos.values()))["snapshot"].cells[0]))
    return out


def test_detour_after_takes_the_shortest_move_or_waits_until_stuck():
    up, right = int(Action.UP), int(Action.RIGHT)
    rows = np.full((2, 9), -9.0)
    rows[1, 0] = 9.0  # b stays
    rows[0, up], rows[0, right], rows[0, 0] = 9.0, 6.0, 3.0  # a: up (a detour), else right
    open_way = _in_the_way(gap_extra=3)
    assert _first_moves(open_way, rows, 1) == [(7, 2)]  # the model's own move: up
    # without its detour, a takes its shortest move (right), along row 8
    assert _first_moves(open_way, rows, 3, detour_after=2) == [(8, 3), (8, 4), (8, 5)]
    # b in the way: a waits (STOP is now its best move) until it has gone detour_after
    # steps without progress with right blocked; then its detour comes back
    rows[0, up], rows[0, 0], rows[0, right] = 9.0, 6.0, 3.0
    moves = _first_moves(_in_the_way(), rows, 5, detour_after=3)
    assert moves[:3] == [(8, 2)] * 3 and moves[3] == (7, 2)


def test_route_moves_lead_round_the_standing_beads_or_say_none():
    from oet_agents.ihvin.decode import route_moves

    def routes(env):
        _, infos = env.reset(seed=0)
        snap = next(iter(infos.values()))["snapshot"]
        out = route_moves(snap, snap.agent_ids[0], free_cells(snap))
        return None if out is None else {Action(k).name for k in np.flatnonzero(out)}

    # b stands on a's row: round it, above or below; further off, straight on is shortest too
    assert routes(_in_the_way()) == {"STOP", "UP_RIGHT", "DOWN_RIGHT"}
    assert routes(_in_the_way(gap_extra=3)) == {"STOP", "RIGHT", "UP_RIGHT", "DOWN_RIGHT"}
    walled = oet_gym.parallel_env(**dict(
        SMALL, bead_counts=(2, 0, 0), goal_assignment="off",
        starts_um=(_um((8, 2)), _um((8, 12))), goals_um=(_um((8, 13)), _um((2, 12))),
    ))  # fmt: skip
    assert routes(walled) is None  # b stands within r_s of a's goal


def _route_reference(snap, agent, free):
    """route_moves written out: a new move graph on the cells r_s + 1 µm off the others."""
    from scipy.sparse.csgraph import dijkstra

    from oet_agents.mapf.lowlevel import GridGraph
    from oet_agents.shield import pair_limits

    i, (h, w) = snap.index(agent), snap.grid_shape
    others = [j for j in range(snap.n_agents) if j != i and snap.status[j] == 0]
    mask = free[int(snap.agent_types[i])].copy()
    rr, cc = np.indices((h, w))
    for j in others:
        reach = pair_limits(snap, 1.0)[i, j] / snap.cell_um
        mask &= (rr - snap.cells[j, 0]) ** 2 + (cc - snap.cells[j, 1]) ** 2 >= reach**2
    here, goal = (int(r) * w + int(c) for r, c in (snap.cells[i], snap.goals[i]))
    mask.reshape(-1)[here] = True
    if not mask.reshape(-1)[goal]:
        return None
    graph = GridGraph(mask, 8, float(np.sqrt(2.0)))
    dist = dijkstra(graph._reverse, directed=True, indices=goal)
    if not np.isfinite(dist[here]):
        return None
    v = graph.nbr[here]
    ahead = np.where(v >= 0, dist[np.maximum(v, 0)], np.inf) + graph.move_costs(0.0)
    return ((v >= 0) & (ahead <= dist[here] + 1e-9)) | (np.arange(9) == 0)


def test_route_moves_match_a_search_on_a_new_graph_on_real_states():
    from oet_agents.ihvin.decode import route_moves

    graphs, seen = {}, []

    def decide(observations, snap):
        free = free_cells(snap)
        for a in observations:
            got, want = route_moves(snap, a, free, 1.0, graphs), _route_reference(snap, a, free)
            assert (got is None) == (want is None)
            if got is not None:
                np.testing.assert_array_equal(got, want)
            seen.append(got is None)
        return {a: 0 for a in observations}

    _walk_real_states(decide, episodes=2, steps=1)
    assert any(seen) and not all(seen)  # both kinds of answer were checked


def test_detour_routes_leave_a_stuck_bead_only_the_way_round():
    up, right, up_right = int(Action.UP), int(Action.RIGHT), int(Action.UP_RIGHT)
    rows = np.full((2, 9), -9.0)
    rows[1, 0] = 9.0  # b stays
    rows[0, up], rows[0, up_right], rows[0, 0], rows[0, right] = 9.0, 7.0, 6.0, 3.0
    # stuck after 3 steps: the model's own detour (up), or with the routes the way round
    assert _first_moves(_in_the_way(), rows, 4, detour_after=3)[3] == (7, 2)
    moves = _first_moves(_in_the_way(), rows, 4, detour_after=3, detour_routes=True)
    assert moves[:3] == [(8, 2)] * 3 and moves[3] == (7, 3)
    with pytest.raises(ValueError, match="detour_routes needs detour_after"):
        IHVINGATPolicy(_fixed_logits_model(rows), detour_routes=True)


def test_safe_draws_keep_two_beads_heading_for_each_other_apart():
    from oet_agents.shield import violations

    left, right = int(Action.LEFT), int(Action.RIGHT)
    rows = np.full((2, 9), -9.0)
    rows[0, right] = rows[1, left] = 9.0  # a and b step towards each other
    rows[:, 0] = 0.0
    env = _in_the_way(gap_extra=1)  # one move of a alone keeps r_s; both do not
    for safe, conflict in ((False, True), (True, False)):
        policy = IHVINGATPolicy(
            _fixed_logits_model(rows), jit=False, decode="sample", safe_draws=safe
        )
        observations, infos = env.reset(seed=0)
        policy.reset(seed=0)
        snap = next(iter(infos.values()))["snapshot"]
        actions = policy.act(observations, infos)
        assert bool(violations(snap, actions, free_cells(snap), 1.0)) == conflict
        assert sum(v != 0 for v in actions.values()) == (2 if conflict else 1)


def test_the_sealing_answer_is_kept_for_the_same_question_only():
    from oet_agents.ihvin.decode import _sealing_arrivals
    from oet_agents.shield import sealing_arrivals

    *_, snap = _gap_env()
    a, b = snap.agent_ids
    free = free_cells(snap)
    for actions in ({a: int(Action.LEFT), b: 0}, {a: 0, b: 0}, {a: int(Action.LEFT), b: 0}):
        got = _sealing_arrivals(snap, actions, free)
        assert bool(got) == bool(sealing_arrivals(snap, actions, free))
    assert got == [a]
    *_, snap2 = _gap_env()  # an equal state, another snapshot: asked again
    assert _sealing_arrivals(snap2, {a: int(Action.LEFT), b: 0}, free_cells(snap2)) == [a]


def test_bad_safe_draws_and_detour_after_options_name_the_problem():
    model = _fixed_logits_model(np.zeros((2, 9)))
    with pytest.raises(ValueError, match="safe_draws needs decode='sample'"):
        IHVINGATPolicy(model, jit=False, decode="argmax", safe_draws=True)
    with pytest.raises(ValueError, match="detour_after is for"):
        IHVINGATPolicy(model, jit=False, decode="safe", detour_after=3)
    with pytest.raises(ValueError, match="detour_after must be an int >= 0"):
        IHVINGATPolicy(model, jit=False, decode="sample", detour_after=-1)


def test_shortest_moves_are_the_path_prior_s_best_moves_on_real_states():
    from oet_agents.ihvin.decode import shortest_moves

    def decide(observations, snap):
        agents = [a for a in observations if snap.status[snap.index(a)] == 0]
        free = free_cells(snap)
        prior = path_prior(snap, agents, np.zeros((len(agents), 9)), free, wait_cost=0.0)
        best = prior >= prior[:, :1] - 1e-9  # as cheap as staying: on a shortest path
        got = shortest_moves(snap, agents, free)
        assert np.array_equal(got, best) and got[:, 0].all()
        assert not got.all()  # some moves lead away from the goal
        return {a: int(np.flatnonzero(got[k])[-1]) for k, a in enumerate(agents)}

    _walk_real_states(decide, episodes=2, steps=6)


def test_beads_far_from_the_rest_are_placed_at_once_with_the_same_joint_move(monkeypatch):
    from oet_agents.ihvin import decode

    rng = np.random.default_rng(3)
    seen = {"far": 0}
    place_far = decode._JointMove.place_far

    def counted(self):
        place_far(self)
        seen["far"] += int(self.decided.sum())

    def decide(observations, snap):
        agents = [a for a in observations if snap.status[snap.index(a)] == 0]
        logits = rng.normal(size=(len(agents), 9)) * 3
        free = free_cells(snap)
        monkeypatch.setattr(decode._JointMove, "place_far", counted)
        fast = safe_decode(snap, agents, logits, free)
        monkeypatch.setattr(decode._JointMove, "place_far", lambda self: None)
        slow = safe_decode(snap, agents, logits, free)
        assert fast == slow
        return fast

    _walk_real_states(decide, episodes=3, steps=6)
    assert seen["far"] > 0  # the shortcut did take some beads


def test_yield_arrivals_has_a_bead_whose_arrival_lengthens_another_s_path_wait():
    from oet_agents.ihvin.decode import arrival_lengthening

    env = oet_gym.parallel_env(**dict(SMALL, **GOAL_ON_THE_WAY, goal_assignment="off"))
    observations, infos = env.reset(seed=0)
    snap = next(iter(infos.values()))["snapshot"]
    a, b = snap.agent_ids  # b's goal, one cell below it, lies on a's way along row 8
    free = free_cells(snap)
    longer = arrival_lengthening(snap, b, free)
    assert set(longer) == {a} and longer[a] >= 1.0
    assert arrival_lengthening(snap, a, free) == {}  # a's goal is in nobody's way
    down = int(Action.DOWN)
    rows = np.full((2, 9), -3.0)
    rows[0, 0] = 9.0  # a: stay
    rows[1, down], rows[1, 0] = 9.0, 3.0  # b: arrive, else stay

    def policy(**options):
        model = _fixed_logits_model(rows)
        return IHVINGATPolicy(model, jit=False, hold_sealing=True, make_way=10, **options)

    assert policy().act(observations, infos)[b] == down  # without the rule b arrives
    waits = policy(yield_arrivals=1)
    assert waits.act(observations, infos)[b] == 0
    assert waits._making == {b: (a, 1, "seal")}  # and makes way for a
    waits._making.clear()
    assert waits.act(observations, infos)[b] == down  # once per goal
    # a lengthening below the threshold is not worth the wait
    assert policy(yield_arrivals=int(np.ceil(longer[a])) + 1).act(observations, infos)[b] == down
    with pytest.raises(ValueError, match="yield_arrivals needs make_way"):
        IHVINGATPolicy(_fixed_logits_model(rows), jit=False, hold_sealing=True, yield_arrivals=2)
    with pytest.raises(ValueError, match="yield_arrivals must be an int >= 0"):
        policy(yield_arrivals=-1)
