"""Vector envs: Gymnasium's sync/async over the single envs and the ids' own vector envs."""

import gymnasium
import numpy as np
import pytest

from oet_gym.envs.vector import OETSingleVectorEnv, OETVectorEnv
from tests.conftest import SMALL


@pytest.mark.parametrize("mode", ["sync", "async", None])
@pytest.mark.parametrize("env_id", ["OET-v0", "OETSingle-v0"])
def test_make_vec_every_mode(env_id, mode):
    envs = gymnasium.make_vec(env_id, num_envs=2, vectorization_mode=mode, **SMALL)
    if mode is None:
        assert isinstance(envs, OETVectorEnv)
    try:
        obs, _ = envs.reset(seed=0)
        assert envs.observation_space.contains(obs)
        envs.action_space.seed(0)
        for _ in range(45):  # past the 40-step limit: autoreset
            obs, rew, _, _, _ = envs.step(envs.action_space.sample())
        assert rew.shape == (2,) and obs["action_mask"].shape[0] == 2
    finally:
        envs.close()


@pytest.mark.parametrize("env_id", ["OET-v0", "OETSingle-v0"])
def test_vector_env_equals_the_single_envs(env_id):
    """Same seeds (seed + i) and actions: every output equal, autoreset included."""
    n = 3
    vec = gymnasium.make_vec(env_id, num_envs=n, **SMALL)
    singles = [gymnasium.make(env_id, **SMALL).unwrapped for _ in range(n)]
    obs, _ = vec.reset(seed=5)
    single_obs = [e.reset(seed=5 + i)[0] for i, e in enumerate(singles)]
    vec.action_space.seed(1)
    done = [False] * n
    resets = 0
    for _ in range(120):
        for i in range(n):
            for key in obs:
                np.testing.assert_array_equal(obs[key][i], np.asarray(single_obs[i][key]))
        actions = vec.action_space.sample()
        obs, rew, term, trunc, _ = vec.step(actions)
        for i, env in enumerate(singles):
            if done[i]:  # NEXT_STEP autoreset: this step only resets
                single_obs[i], _ = env.reset()
                assert rew[i] == 0 and not term[i] and not trunc[i]
                done[i] = False
                resets += 1
                continue
            single_obs[i], r, te, tr, _ = env.step(actions[i])
            assert (r, te, tr) == (rew[i], term[i], trunc[i])
            done[i] = te or tr
    assert resets >= n
    assert len(vec.unwrapped.snapshots) == n
    vec.close()


def test_vector_env_rejects_bad_actions():
    vec = OETSingleVectorEnv(2, **SMALL)
    with pytest.raises(RuntimeError, match="before reset"):
        vec.step(np.zeros(2, np.int64))
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros(3, np.int64))
    with pytest.raises(ValueError, match="integers"):
        vec.step(np.array([0, 9]))
    with pytest.raises(ValueError, match="num_envs"):
        OETVectorEnv(0, **SMALL)
    with pytest.raises(ValueError, match="render"):
        OETVectorEnv(2, render_mode="rgb_array", **SMALL)
