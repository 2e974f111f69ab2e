"""Bad input gets a clear error and leaves the env usable (DESIGN §3, "Configs").

Every invalid action or config raises ``ValueError`` (``RuntimeError`` for calls out of
order) whose message names what was wrong; an env that refused a step is exactly as if the
bad call had never happened (checked against a twin env with the same seed).
"""

import dataclasses
import math

import gymnasium
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import oet_gym

#: Explicit safe distances (µm), so that these tests do not depend on the shipped calibration.
TABLE = ((22.0, 24.5, 27.0), (24.5, 27.0, 29.5), (27.0, 29.5, 32.0))
SMALL = dict(
    backend="kinematic",
    bead_counts=(2, 2, 2),
    grid_shape=(12, 12),
    max_steps=30,
    safe_distances=TABLE,
)
AGENT = "ps15_1"


def first_valid_actions(obs, agents):
    """A deterministic valid joint action: the last allowed move of every agent."""
    return {a: int(np.flatnonzero(obs[a]["action_mask"])[-1]) for a in agents}


def twins(**overrides):
    kw = {**SMALL, **overrides}
    a, b = oet_gym.parallel_env(**kw), oet_gym.parallel_env(**kw)
    obs_a, _ = a.reset(seed=3)
    obs_b, _ = b.reset(seed=3)
    return a, b, obs_a, obs_b


def assert_steps_equal(x, y):
    obs_x, rew_x, term_x, trunc_x, inf_x = x
    obs_y, rew_y, term_y, trunc_y, inf_y = y
    assert rew_x == rew_y and term_x == term_y and trunc_x == trunc_y
    assert list(obs_x) == list(obs_y)
    for a in obs_x:
        for k in obs_x[a]:
            np.testing.assert_array_equal(obs_x[a][k], obs_y[a][k])
        assert inf_x[a]["event"] == inf_y[a]["event"]
        assert inf_x[a]["invalid_action"] == inf_y[a]["invalid_action"]
    assert next(iter(inf_x.values()))["snapshot"] == next(iter(inf_y.values()))["snapshot"]


# ---------------------------------------------------------------- actions
BAD_ACTIONS = [
    pytest.param(-1, "-1", id="minus-one"),
    pytest.param(9, "9", id="nine"),
    pytest.param(100, "100", id="hundred"),
    pytest.param("a", "'a'", id="string"),
    pytest.param(1.5, "1.5", id="float"),
    pytest.param(None, "None", id="none"),
    pytest.param(np.array([1, 2]), "shape (2,)", id="array-2"),
    pytest.param(float("nan"), "nan", id="nan"),
    pytest.param([1], "[1]", id="list"),
    pytest.param(np.int64(9), "9", id="np-int-9"),
]


@pytest.mark.parametrize(("bad", "shown"), BAD_ACTIONS)
def test_bad_action_value_is_refused_and_changes_nothing(bad, shown):
    env, twin, obs, _ = twins()
    good = first_valid_actions(obs, env.agents)
    with pytest.raises(ValueError) as err:
        env.step({**good, AGENT: bad})
    assert AGENT in str(err.value) and shown in str(err.value)
    assert_steps_equal(env.step(good), twin.step(good))


@pytest.mark.parametrize("bad_id", ["ps10_9", "ps30_0", "", "PS10_0", 0, ("ps10_0",)])
def test_unknown_agent_id_is_refused_and_changes_nothing(bad_id):
    env, twin, obs, _ = twins()
    good = first_valid_actions(obs, env.agents)
    with pytest.raises(ValueError, match="unknown agent id") as err:
        env.step({**good, bad_id: 0})
    assert repr(bad_id) in str(err.value)
    assert_steps_equal(env.step(good), twin.step(good))


@pytest.mark.parametrize("bad", [[0, 1, 2, 3, 4, 5], None, 3, "ps10_0", np.zeros(6, dtype=int)])
def test_non_dict_actions_are_refused(bad):
    env, twin, obs, _ = twins()
    with pytest.raises(ValueError, match="dict"):
        env.step(bad)
    good = first_valid_actions(obs, env.agents)
    assert_steps_equal(env.step(good), twin.step(good))


@pytest.mark.parametrize("ok", [np.int64(4), np.int8(4), np.array(4), np.array([4]), 4])
def test_integer_like_actions_are_accepted(ok):
    env, twin, obs, _ = twins()
    good = first_valid_actions(obs, env.agents)
    assert_steps_equal(env.step({**good, AGENT: ok}), twin.step({**good, AGENT: 4}))


@pytest.mark.parametrize("bad", [True, False])
def test_bool_action_is_refused(bad):
    env, _, _, _ = twins()
    with pytest.raises(ValueError):
        env.step({AGENT: bad})


def test_np_bool_action_is_refused():
    env, _, _, _ = twins()
    with pytest.raises(ValueError, match=AGENT):
        env.step({AGENT: np.True_})


def test_step_before_reset_and_after_the_end_is_a_runtime_error():
    env = oet_gym.parallel_env(**{**SMALL, "max_steps": 2})
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    env.reset(seed=0)
    env.step({})
    env.step({})
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    obs, _ = env.reset(seed=0)  # usable again
    assert len(env.agents) == 6
    env.step(first_valid_actions(obs, env.agents))


@pytest.mark.parametrize("env_id", ["OET-v0", "OETSingle-v0"])
def test_gymnasium_envs_refuse_steps_out_of_order(env_id):
    env = gymnasium.make(env_id, **{**SMALL, "max_steps": 2}).unwrapped
    action = np.zeros(6, dtype=np.int64) if env_id == "OET-v0" else 0
    with pytest.raises(RuntimeError, match="reset"):
        env.step(action)
    env.reset(seed=0)
    env.step(action)
    _, _, term, trunc, _ = env.step(action)
    assert term or trunc
    with pytest.raises(RuntimeError, match="reset"):
        env.step(action)
    env.reset(seed=1)
    env.step(action)


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros(5, dtype=np.int64),
        np.zeros(7, dtype=np.int64),
        np.zeros((6, 1), dtype=np.int64),
        np.zeros((2, 3), dtype=np.int64),
        0,
        None,
        [0, 1],
    ],
)
def test_oet_v0_wrong_shaped_action(bad):
    env = gymnasium.make("OET-v0", **SMALL)
    twin = gymnasium.make("OET-v0", **SMALL)
    env.reset(seed=3)
    twin.reset(seed=3)
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        env.step(bad)
    good = np.zeros(6, dtype=np.int64)
    a, b = env.step(good), twin.step(good)
    assert a[1:4] == b[1:4] and a[4]["snapshot"] == b[4]["snapshot"]


@pytest.mark.parametrize(("bad_index", "bad"), [(0, 9), (3, -1), (5, 1.5)])
def test_oet_v0_out_of_range_entry_names_the_bead(bad_index, bad):
    env = gymnasium.make("OET-v0", **SMALL)
    env.reset(seed=3)
    action = [0] * 6
    action[bad_index] = bad
    with pytest.raises(ValueError) as err:
        env.step(action)
    assert env.unwrapped.config.agent_ids[bad_index] in str(err.value)


def test_oet_v0_error_names_the_right_bead_for_a_mixed_type_action():
    env = gymnasium.make("OET-v0", **SMALL)
    env.reset(seed=3)
    with pytest.raises(ValueError, match=r"ps20_1.*'x'"):
        env.step([1, 2, 0, 0, 0, "x"])


def test_oet_single_refuses_bad_actions():
    env = gymnasium.make("OETSingle-v0", **SMALL)
    twin = gymnasium.make("OETSingle-v0", **SMALL)
    env.reset(seed=4)
    twin.reset(seed=4)
    for bad in (-1, 9, "a", None, np.array([1, 2]), 2.5):
        with pytest.raises(ValueError, match=env.unwrapped.agent):
            env.step(bad)
    a, b = env.step(0), twin.step(0)
    assert a[1:4] == b[1:4] and a[4]["snapshot"] == b[4]["snapshot"]


# ---------------------------------------------------------------- configs
@pytest.mark.parametrize(
    "overrides",
    [
        {"bogus": 1},
        {"bead_count": (1, 1, 1)},  # typo of bead_counts
        {"seed": 3},
    ],
)
def test_unknown_top_level_key(overrides):
    key = next(iter(overrides))
    with pytest.raises(ValueError, match=f"unknown config key.*'{key}'"):
        oet_gym.parallel_env(**SMALL, **overrides)
    with pytest.raises(ValueError, match=f"'{key}'"):
        oet_gym.parallel_env({**SMALL, **overrides})
    with pytest.raises(ValueError, match=f"'{key}'"):
        gymnasium.make("OET-v0", **SMALL, **overrides)


@pytest.mark.parametrize(
    ("section", "key"),
    [
        ("physics", "bogus"),
        ("disturbances", "impurities"),
        ("rewards", "arival"),
    ],
)
def test_unknown_nested_key(section, key):
    with pytest.raises(ValueError, match=f"unknown {section} key.*'{key}'"):
        oet_gym.parallel_env(**SMALL, **{section: {key: 1}})


def test_unknown_bead_type_key():
    with pytest.raises(ValueError, match="'size'"):
        oet_gym.make_config(
            bead_types=[{"name": "x", "diameter_um": 10.0, "size": 3}],
            bead_counts=(1,),
            safe_distances=((20.0,),),
        )


def test_bead_type_missing_field():
    with pytest.raises(ValueError, match="diameter_um"):
        oet_gym.make_config(bead_types=[{"name": "x"}], bead_counts=(1,), safe_distances=((20.0,),))


@pytest.mark.parametrize("where", ["top", "physics"])
def test_unknown_non_string_key(where):
    data = {1: 2, "bogus": 3}
    with pytest.raises(ValueError, match="bogus"):
        if where == "top":
            oet_gym.make_config(data)
        else:
            oet_gym.make_config(physics=data)


def test_non_string_key_alone_is_a_value_error():
    with pytest.raises(ValueError, match="unknown config key"):
        oet_gym.make_config({1: 2})


OUT_OF_RANGE = [
    ({"grid_shape": (2, 12)}, "grid_shape[0]=2", "[4, 512]"),
    ({"grid_shape": (12, 600)}, "grid_shape[1]=600", "[4, 512]"),
    ({"grid_shape": (12.0, 12)}, "grid_shape[0]=12.0", "an integer"),
    ({"grid_shape": (12,)}, "grid_shape=(12,)", "(rows, cols)"),
    ({"cell_um": 0.5}, "cell_um=0.5", "[1, 1000]"),
    ({"cell_um": math.inf}, "cell_um=inf", "[1, 1000]"),
    ({"max_steps": 0}, "max_steps=0", "[1, "),
    ({"max_steps": 2.5}, "max_steps=2.5", "an integer"),
    ({"bead_counts": (-1, 1, 1)}, "bead_counts[ps10]=-1", "[0, 200]"),
    ({"bead_counts": (1, 1)}, "bead_counts=(1, 1)", "3 counts"),
    ({"bead_counts": (0, 0, 0)}, "bead_counts=(0, 0, 0)", "at least one bead"),
    ({"assignment_period": 0}, "assignment_period=0", "[1, 10000]"),
    ({"detour_discount": 1.5}, "detour_discount=1.5", "[0, 1]"),
    ({"obstacle_weight": -0.1}, "obstacle_weight=-0.1", "[0, 100]"),
    ({"arrival_tolerance_um": 0.0}, "arrival_tolerance_um=0.0", "(0, 1000]"),
    ({"control_period_s": 0.0}, "control_period_s=0.0", "[0.01, 60]"),
    ({"goal_assignment": "maybe"}, "goal_assignment='maybe'", "'periodic', 'once' or 'off'"),
    ({"rewards": {"step_cost": 1e3}}, "rewards.step_cost=1000.0", "[-100, 100]"),
    ({"rewards": {"failure": math.nan}}, "rewards.failure=nan", "[-1000, 1000]"),
    ({"physics": {"viscosity": 2.0}}, "physics.viscosity=2.0", "[1e-05, 1]"),
    ({"disturbances": {"impurity_count": 501}}, "disturbances.impurity_count=501", "[0, 500]"),
    ({"disturbances": {"position_noise_um": 6.0}}, "disturbances.position_noise_um=6.0", "[0, 5]"),
    ({"disturbances": {"brownian": "yes"}}, "disturbances.brownian='yes'", "True or False"),
    (
        {"safe_distances": ((0.0, 1, 1), (1, 1, 1), (1, 1, 1))},
        "safe_distances[0][0]=0.0",
        "(0, 10000]",
    ),
    (
        {"safe_distances": ((20, 21, 22), (20, 20, 20), (22, 20, 20))},
        "safe_distances[0][1]=21",
        "symmetric",
    ),
    ({"safe_distances": "measured"}, "safe_distances='measured'", "'calibrated', 'geometric'"),
    ({"obstacle_cells": ((12, 0),)}, "obstacle_cells[0]=(12, 0)", "12x12 grid"),
]


@pytest.mark.parametrize(("overrides", "field", "allowed"), OUT_OF_RANGE)
def test_out_of_range_value_names_field_and_range(overrides, field, allowed):
    with pytest.raises(ValueError) as err:
        oet_gym.parallel_env(**{**SMALL, **overrides})
    msg = str(err.value)
    assert field in msg and allowed in msg, msg


@pytest.mark.parametrize("field", ["starts_um", "goals_um"])
@pytest.mark.parametrize(("k", "axis"), [(0, "x"), (4, "y")])
def test_nan_position_names_the_field(field, k, axis):
    pos = [[15.0 + 20 * i, 15.0 + 20 * i] for i in range(6)]
    pos[k][0 if axis == "x" else 1] = math.nan
    with pytest.raises(ValueError, match=rf"{field}\[{k}\]\.{axis}=nan"):
        oet_gym.parallel_env(**SMALL, **{field: pos})


@pytest.mark.parametrize(
    ("pos", "shown"),
    [
        ((-1.0, 50.0), "starts_um[0].x=-1.0"),
        ((50.0, 120.0), "starts_um[0].y=120.0"),
        ((50.0,), "starts_um[0]=(50.0,)"),
        (("a", 50.0), "starts_um[0].x='a'"),
    ],
)
def test_bad_start_position_names_the_field(pos, shown):
    starts = [pos] + [[15.0 + 20 * i, 15.0 + 20 * i] for i in range(1, 6)]
    with pytest.raises(ValueError) as err:
        oet_gym.parallel_env(**SMALL, starts_um=starts)
    assert shown in str(err.value)


def test_wrong_number_of_positions():
    with pytest.raises(ValueError, match=r"starts_um.*6"):
        oet_gym.parallel_env(**SMALL, starts_um=[[15.0, 15.0]] * 5)


def build_and_reset(**kw):
    env = oet_gym.parallel_env(**kw)
    env.reset(seed=0)
    return env


@pytest.mark.parametrize("counts", [(50, 50, 50), (0, 0, 60)])
def test_more_beads_than_fit(counts):
    with pytest.raises(ValueError, match=r"bead_counts|could not place"):
        build_and_reset(**{**SMALL, "bead_counts": counts})


def test_beads_that_cannot_be_placed_are_a_value_error_at_reset():
    free = {(r, c) for r in range(2, 5) for c in range(2, 5)}
    blocked = tuple((r, c) for r in range(12) for c in range(12) if (r, c) not in free)
    env = oet_gym.parallel_env(**{**SMALL, "bead_counts": (3, 0, 0)}, obstacle_cells=blocked)
    with pytest.raises(ValueError, match="could not place 3 beads"):
        env.reset(seed=0)


def test_conflicting_explicit_starts_name_both_agents():
    starts = [[15.0, 15.0], [25.0, 15.0], [15.0, 95.0], [45.0, 95.0], [75.0, 95.0], [105.0, 55.0]]
    with pytest.raises(ValueError, match=r"ps10_0 and ps10_1.*safe distance"):
        build_and_reset(**SMALL, starts_um=starts)


def test_conflicting_explicit_goals_name_both_agents():
    goals = [[15.0 + 30 * i, 15.0] for i in range(4)] + [[45.0, 85.0], [55.0, 95.0]]
    with pytest.raises(ValueError, match=r"ps20_0 and ps20_1"):
        build_and_reset(**SMALL, goals_um=goals)


def test_start_on_an_obstacle_names_the_agent():
    starts = [[15.0 + 30 * i, 15.0] for i in range(4)] + [[45.0, 85.0], [95.0, 85.0]]
    with pytest.raises(ValueError, match=r"ps20_0 at cell \(8, 4\) is blocked"):
        build_and_reset(**SMALL, starts_um=starts, obstacle_cells=((8, 4),))


def test_calibrated_table_without_the_pair_says_what_to_do():
    with pytest.raises(ValueError, match="calibrate"):
        oet_gym.parallel_env(
            backend="kinematic",
            bead_types=[{"name": "cell", "diameter_um": 12.0}],
            bead_counts=(2,),
        )


def test_config_of_the_wrong_type():
    for bad in (5, "OET-v0", [1, 2]):
        with pytest.raises(ValueError, match="config="):
            oet_gym.parallel_env(bad)
    with pytest.raises(ValueError, match="render_mode"):
        oet_gym.parallel_env(**SMALL, render_mode="human3d")


def test_make_config_never_mutates_its_inputs():
    physics = {"viscosity": 1e-3}
    data = {**SMALL, "physics": physics, "bead_counts": [1, 1, 1]}
    before = repr(data)
    cfg = oet_gym.make_config(data)
    assert repr(data) == before
    assert cfg.bead_counts == (1, 1, 1) and cfg.physics.viscosity == 1e-3


def test_config_round_trips_through_json():
    import json

    cfg = oet_gym.make_config(
        **SMALL,
        obstacle_cells=((1, 2),),
        disturbances={"impurity_count": 3},
        rewards={"arrival": 4.0},
    )
    assert oet_gym.make_config(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_section_mapping_replaces_only_the_keys_it_names():
    cfg = oet_gym.make_config(**SMALL, rewards={"arrival": 4.0})
    cfg2 = oet_gym.make_config(cfg, rewards={"step_cost": 0.5})
    assert cfg2.rewards.arrival == 4.0 and cfg2.rewards.step_cost == 0.5


def test_section_in_mapping_and_keywords_merge():
    cfg = oet_gym.make_config({**SMALL, "rewards": {"arrival": 4.0}}, rewards={"step_cost": 0.5})
    assert cfg.rewards.arrival == 4.0 and cfg.rewards.step_cost == 0.5


# ---------------------------------------------------------------- fuzzing
JUNK = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=5),
    st.lists(st.integers(-3, 3), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)
#: Values inside the documented ranges (small grids, so that every example runs fast).
VALID = {
    "bead_counts": st.tuples(*[st.integers(0, 4)] * 3),
    "grid_shape": st.tuples(st.integers(4, 24), st.integers(4, 24)),
    "cell_um": st.floats(5.0, 30.0),
    "max_steps": st.integers(1, 30),
    "rewards": st.fixed_dictionaries(
        {},
        optional={k: st.floats(-5.0, 5.0) for k in ("step_cost", "progress", "arrival", "failure")},
    ),
    "goal_assignment": st.sampled_from(["periodic", "once", "off"]),
    "assignment_period": st.integers(1, 6),
    "detour_discount": st.floats(0.0, 1.0),
    "obstacle_weight": st.floats(0.0, 5.0),
    "disturbances": st.fixed_dictionaries(
        {},
        optional={
            "impurity_count": st.integers(0, 10),
            "position_noise_um": st.floats(0.0, 3.0),
            "brownian": st.booleans(),
            "impurity_radius_um": st.tuples(st.floats(0.1, 4.0), st.floats(4.0, 8.0)),
        },
    ),
    "safe_distances": st.one_of(
        st.sampled_from(["calibrated", "geometric"]),
        st.floats(5.0, 45.0).map(lambda d: ((d, d, d),) * 3),
    ),
    "pattern": st.sampled_from(["random", "ring"]),
    "obstacle_cells": st.lists(st.tuples(st.integers(0, 3), st.integers(0, 3)), max_size=6),
    "arrival_tolerance_um": st.floats(0.5, 20.0),
    "control_period_s": st.floats(0.05, 2.0),
}
FIELDS = set(VALID) | {f.name for f in dataclasses.fields(oet_gym.OETConfig)}
#: Values just outside the ranges, of the wrong type, or nonsense.
BAD = st.one_of(
    JUNK,
    st.sampled_from([-1, 0, -0.5, 1e9, math.nan, math.inf, (), (0,), (1, 2, 3, 4), "", "x"]),
    st.dictionaries(st.sampled_from(["bogus", "step_cost", "impurity_count"]), JUNK, max_size=2),
)


@st.composite
def configs(draw):
    """A config dict that is mostly valid, with at most one corrupted value or unknown key."""
    cfg = draw(st.fixed_dictionaries({}, optional=VALID))
    corruption = draw(st.sampled_from(["none", "none", "value", "key"]))
    if corruption == "value":
        cfg[draw(st.sampled_from(sorted(VALID)))] = draw(BAD)
    elif corruption == "key":
        cfg[draw(st.text(min_size=1, max_size=8).filter(lambda k: k not in FIELDS))] = draw(JUNK)
    return cfg


def exercise(env):
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        if not env.agents:
            break
        obs, *_ = env.step(first_valid_actions(obs, env.agents))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(configs())
def test_fuzzed_configs_give_a_working_env_or_a_value_error(cfg):
    try:
        env = oet_gym.parallel_env(backend="kinematic", **cfg)
    except ValueError:
        return
    try:
        env.reset(seed=0)  # a layout that cannot be placed, a pattern that does not fit
    except ValueError:
        return
    exercise(env)  # once reset, stepping must work


BEAD_TYPES = st.fixed_dictionaries(
    {
        "name": st.sampled_from(["a", "b-1", "c", "a", "", "x y"]),
        "diameter_um": st.one_of(st.floats(0.0, 250.0), JUNK),
    },
    optional={
        "force_scale": st.one_of(st.floats(-1.0, 5.0), JUNK),
        "re_k": st.one_of(st.floats(-1.0, 1.0), JUNK),
    },
)


@settings(max_examples=60, deadline=None)
@given(st.lists(BEAD_TYPES, max_size=3), st.floats(5.0, 40.0))
def test_fuzzed_bead_types_give_a_working_env_or_a_value_error(types, r_s):
    n = len(types)
    try:
        env = oet_gym.parallel_env(
            backend="kinematic",
            bead_types=types,
            bead_counts=(1,) * n,
            grid_shape=(12, 12),
            safe_distances=((r_s,) * n,) * n,
        )
    except ValueError:
        return
    exercise(env)


ids = st.sampled_from(["ps10_0", "ps10_1", "ps15_0", "ps15_1", "ps20_0", "ps20_1"])
BAD_IDS = st.one_of(st.sampled_from(["ps10_2", "ps25_0", "", "agent"]), st.integers(0, 5))
GOOD_VALUES = st.one_of(
    st.integers(0, 8), st.integers(0, 8).map(np.int64), st.integers(0, 8).map(np.array)
)
BAD_VALUES = st.one_of(
    st.integers(-(10**9), -1),
    st.integers(9, 10**9),
    st.text(max_size=3),
    st.none(),
    st.floats(0.0, 8.0).map(lambda x: math.floor(x) + 0.5),
    st.just(np.array([1, 2])),
    st.just(math.nan),
    st.just([3]),
    st.just(np.int64(-1)),
)


@st.composite
def action_dicts(draw):
    good = draw(st.dictionaries(ids, GOOD_VALUES, max_size=6))
    kind = draw(st.sampled_from(["good", "good", "bad_value", "bad_id", "not_a_dict"]))
    if kind == "good":
        return good, True
    if kind == "bad_value":
        return {**good, draw(ids): draw(BAD_VALUES)}, False
    if kind == "bad_id":
        return {**good, draw(BAD_IDS): draw(GOOD_VALUES)}, False
    return draw(st.one_of(st.lists(st.integers(0, 8), max_size=6), st.none(), st.integers())), False


@settings(max_examples=60, deadline=None)
@given(st.lists(action_dicts(), min_size=1, max_size=25))
def test_fuzzed_action_streams(stream):
    env = oet_gym.parallel_env(**SMALL)
    twin = oet_gym.parallel_env(**SMALL)
    env.reset(seed=1)
    twin.reset(seed=1)
    for actions, valid in stream:
        if not env.agents:
            env.reset()
            twin.reset()
        if not valid:
            with pytest.raises(ValueError):
                env.step(actions)
            continue
        a, b = env.step(actions), twin.step({k: int(v) for k, v in actions.items()})
        assert_steps_equal(a, b)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.one_of(
            st.lists(st.integers(-2, 10), min_size=6, max_size=6),
            st.lists(st.integers(0, 8), min_size=0, max_size=8),
        ),
        min_size=1,
        max_size=15,
    )
)
def test_fuzzed_joint_actions_on_oet_v0(stream):
    env = gymnasium.make("OET-v0", **SMALL).unwrapped
    twin = gymnasium.make("OET-v0", **SMALL).unwrapped
    env.reset(seed=2)
    twin.reset(seed=2)
    for action in stream:
        valid = len(action) == 6 and all(0 <= a < 9 for a in action)
        if not valid:
            with pytest.raises(ValueError):
                env.step(action)
            continue
        a, b = env.step(np.array(action)), twin.step(list(action))
        assert a[1:4] == b[1:4] and a[4]["snapshot"] == b[4]["snapshot"]
        if a[2] or a[3]:
            env.reset()
            twin.reset()
