"""Same seed + same actions ⇒ identical trajectories (DESIGN §3, "Randomness"), by hand.

Episodes that end are reset (without a seed) and the run goes on, so the env's generator
carries over episodes exactly as in training.
"""

import random

import gymnasium
import numpy as np
import pytest

import oet_gym

N_STEPS = 200
#: Explicit safe distances (µm), so that these tests do not depend on the shipped calibration.
TABLE = ((22.0, 24.5, 27.0), (24.5, 27.0, 29.5), (27.0, 29.5, 32.0))
BASE = dict(
    backend="kinematic",
    bead_counts=(3, 3, 3),
    grid_shape=(16, 16),
    max_steps=200,
    safe_distances=TABLE,
)
VARIANTS = {
    "plain": {},
    "impurities+noise": {"disturbances": {"impurity_count": 5, "position_noise_um": 0.8}},
    "impurities, no brownian": {"disturbances": {"impurity_count": 5, "brownian": False}},
    "short episodes": {"max_steps": 17, "assignment_period": 3},
}


def assert_same(x, y, where=""):
    """Deep equality of nested env outputs (dicts, tuples, arrays, snapshots, scalars)."""
    if isinstance(x, dict):
        assert isinstance(y, dict) and list(x) == list(y), f"{where}: keys {list(x)} != {list(y)}"
        for k in x:
            assert_same(x[k], y[k], f"{where}[{k!r}]")
    elif isinstance(x, list | tuple):
        assert type(x) is type(y) and len(x) == len(y), where
        for k, (a, b) in enumerate(zip(x, y, strict=True)):
            assert_same(a, b, f"{where}[{k}]")
    elif isinstance(x, np.ndarray):
        assert isinstance(y, np.ndarray) and x.dtype == y.dtype and x.shape == y.shape, where
        np.testing.assert_array_equal(x, y, err_msg=where)
    elif isinstance(x, oet_gym.TaskSnapshot):
        assert x == y, f"{where}: snapshots differ"
        for name in x.__dataclass_fields__:
            assert_same(getattr(x, name), getattr(y, name), f"{where}.{name}")
    else:
        assert type(x) is type(y) and x == y, f"{where}: {x!r} != {y!r}"


def masked_actions(rng, obs, agents):
    return {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in agents}


def parallel_run(seed, n_steps=N_STEPS, **overrides):
    """Outputs of a parallel env driven by masked random actions from a seeded rng."""
    env = oet_gym.parallel_env(**{**BASE, **overrides})
    rng = np.random.default_rng(12345)
    obs, infos = env.reset(seed=seed)
    out = [("reset", obs, infos)]
    resets = 0
    for _ in range(n_steps):
        if not env.agents:
            obs, infos = env.reset()
            out.append(("reset", obs, infos))
            resets += 1
        step = env.step(masked_actions(rng, obs, env.agents))
        out.append(("step", *step, list(env.agents)))
        obs = step[0]
    return out, resets


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_parallel_env_is_deterministic(variant):
    a, resets = parallel_run(7, **VARIANTS[variant])
    b, _ = parallel_run(7, **VARIANTS[variant])
    if variant in ("plain", "short episodes"):
        assert resets >= 1  # the run crossed at least one episode boundary
    events = {e["event"] for step in a if step[0] == "step" for e in step[5].values()}
    assert {"none", "escape", "collision", "arrived"} <= events  # every kind of output compared
    assert_same(a, b)


def gym_run(seed, n_steps=N_STEPS, **overrides):
    env = gymnasium.make("OET-v0", **{**BASE, **overrides})
    rng = np.random.default_rng(999)
    obs, info = env.reset(seed=seed)
    out = [("reset", obs, info)]
    resets = 0
    for _ in range(n_steps):
        mask = obs["action_mask"]
        action = np.array([rng.choice(np.flatnonzero(m)) for m in mask], dtype=np.int64)
        obs, rew, term, trunc, info = env.step(action)
        out.append(("step", obs, rew, term, trunc, info))
        if term or trunc:
            obs, info = env.reset()
            out.append(("reset", obs, info))
            resets += 1
    return out, resets


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_gymnasium_env_is_deterministic(variant):
    a, resets = gym_run(3, **VARIANTS[variant])
    b, _ = gym_run(3, **VARIANTS[variant])
    if variant in ("plain", "short episodes"):
        assert resets >= 1
    assert_same(a, b)


def test_parallel_and_gymnasium_envs_agree():
    """The two adapters over one task: same seed and joint actions give the same world."""
    par = oet_gym.parallel_env(**BASE)
    gym_env = gymnasium.make("OET-v0", **BASE)
    obs_p, infos_p = par.reset(seed=5)
    obs_g, info_g = gym_env.reset(seed=5)
    rng = np.random.default_rng(0)
    ids = par.possible_agents
    for _ in range(60):
        if not par.agents:
            obs_p, infos_p = par.reset()
            obs_g, info_g = gym_env.reset()
        snap_p = next(iter(infos_p.values()))["snapshot"]
        assert snap_p == info_g["snapshot"]
        for a in par.agents:
            i = ids.index(a)
            np.testing.assert_array_equal(obs_p[a]["maps"], obs_g["maps"][i])
            np.testing.assert_array_equal(obs_p[a]["action_mask"], obs_g["action_mask"][i])
        acts = masked_actions(rng, obs_p, par.agents)
        joint = np.array([acts.get(a, 0) for a in ids])
        obs_p, rew_p, _term_p, _trunc_p, infos_p = par.step(acts)
        obs_g, rew_g, term_g, trunc_g, info_g = gym_env.step(joint)
        assert rew_g == pytest.approx(sum(rew_p.values()))
        for a, info in infos_p.items():
            assert info["event"] == info_g["events"][ids.index(a)]
        assert (term_g or trunc_g) == (not par.agents)


def test_different_seeds_give_different_layouts():
    env = oet_gym.parallel_env(**BASE)
    layouts = []
    for seed in range(6):
        _, infos = env.reset(seed=seed)
        s = next(iter(infos.values()))["snapshot"]
        layouts.append((s.cells.tobytes(), s.goals.tobytes()))
    assert len({c for c, _ in layouts}) == 6
    assert len({g for _, g in layouts}) == 6
    # and the same seed again gives the first layout back
    _, infos = env.reset(seed=0)
    s = next(iter(infos.values()))["snapshot"]
    assert (s.cells.tobytes(), s.goals.tobytes()) == layouts[0]


def test_different_seeds_give_different_impurities_and_noise():
    kw = {**BASE, "disturbances": {"impurity_count": 5, "position_noise_um": 0.8}}
    runs = [parallel_run(seed, n_steps=5, **kw)[0] for seed in (0, 1)]
    s0, s1 = (r[0][2][next(iter(r[0][2]))]["snapshot"] for r in runs)
    assert not np.array_equal(s0.debris, s1.debris)
    assert not np.array_equal(s0.bead_positions_um, s1.bead_positions_um)


def test_position_noise_and_impurities_are_really_random_within_a_run():
    """Sanity for the variants above: noise moves beads off the cell centres, impurities drift."""
    noisy = {"disturbances": {"impurity_count": 5, "position_noise_um": 0.8}}
    env = oet_gym.parallel_env(**{**BASE, **noisy})
    _, infos = env.reset(seed=0)
    s0 = next(iter(infos.values()))["snapshot"]
    _, _, _, _, infos = env.step({a: 0 for a in env.agents})
    s1 = next(iter(infos.values()))["snapshot"]
    assert s0.debris.shape == (5, 3)
    assert not np.allclose(s0.bead_positions_um, s0.trap_positions_um)
    assert not np.array_equal(s0.bead_positions_um, s1.bead_positions_um)
    assert not np.array_equal(s0.debris[:, :2], s1.debris[:, :2])


def test_reset_with_the_same_seed_replays_the_episode_on_the_same_env():
    noisy = {"disturbances": {"impurity_count": 3, "position_noise_um": 0.5}}
    env = oet_gym.parallel_env(**{**BASE, **noisy})
    outs = []
    for _ in range(2):
        rng = np.random.default_rng(0)
        obs, infos = env.reset(seed=11)
        trace = [infos]
        for _ in range(30):
            if not env.agents:
                break
            obs, rew, term, trunc, infos = env.step(masked_actions(rng, obs, env.agents))
            trace.append((rew, term, trunc, infos))
        outs.append(trace)
    assert_same(outs[0], outs[1])


def test_library_never_touches_the_global_rngs():
    np_state = np.random.get_state()
    py_state = random.getstate()
    parallel_run(0, n_steps=40, disturbances={"impurity_count": 4, "position_noise_um": 0.5})
    gym_run(0, n_steps=20)
    after = np.random.get_state()
    assert np_state[0] == after[0] and np_state[2:] == after[2:]
    np.testing.assert_array_equal(np_state[1], after[1])
    assert random.getstate() == py_state


def test_global_rng_state_does_not_change_the_trajectory():
    np.random.seed(1)
    random.seed(1)
    a, _ = parallel_run(4, n_steps=40, disturbances={"impurity_count": 4, "position_noise_um": 0.5})
    np.random.seed(2)
    random.seed(2)
    b, _ = parallel_run(4, n_steps=40, disturbances={"impurity_count": 4, "position_noise_um": 0.5})
    assert_same(a, b)
