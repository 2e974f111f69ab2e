"""RL baselines: library shapes, training entry points (tiny budgets), save/load, curriculum."""

import json
import subprocess
import sys

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import oet_gym
from oet_gym.marl import LIBRARY_SHAPES, MARLWrapper, flatten_observation, marl_env
from tests.conftest import SMALL

pytest.importorskip("stable_baselines3", reason="needs the [rl] extra (stable-baselines3)")
pytest.importorskip("sb3_contrib", reason="needs the [rl] extra (sb3-contrib)")
pytest.importorskip("supersuit", reason="needs the [rl] extra (supersuit)")

from oet_agents import evaluate, make_policy
from oet_agents.rl import RLTrainConfig, SB3Policy
from oet_agents.rl.envs import CurriculumParallelEnv, make_parallel_vec_env
from oet_agents.rl.train import RLTrainError, train_rl

FOUR = dict(bead_counts=(2, 0, 2), grid_shape=(12, 12), max_steps=24, backend="kinematic")


def tiny(tmp_path, **kw):
    base = dict(
        timesteps=256,
        n_steps=32,
        batch_size=64,
        n_envs=2,
        checkpoint_every=128,
        net_arch=(32,),
        env_config=FOUR,
        out=str(tmp_path / "run"),
        learning_starts=64,
        progress=False,
    )
    base.update(kw)
    return RLTrainConfig(**base)


# ---------------------------------------------------------------------- library shapes
@pytest.mark.parametrize("library", [None, *LIBRARY_SHAPES])
def test_marl_env_passes_parallel_api_test(library):
    parallel_api_test(marl_env(library, **SMALL), num_cycles=60)


def test_fixed_agents_keep_finished_beads_until_the_end():
    env = marl_env("sb3", **SMALL)
    obs, infos = env.reset(seed=3)
    rng = np.random.default_rng(0)
    finished_seen = False
    while env.agents:
        assert env.agents == env.possible_agents
        actions = {a: int(rng.choice(np.flatnonzero(obs[a][-9:]))) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(actions)
        assert set(obs) == set(env.possible_agents)
        for a, info in infos.items():
            if info["finished"] and info["event"] == 0:  # finished at an earlier step
                finished_seen = True
                assert not obs[a][:-9].any() and obs[a][-9:].tolist() == [1] + [0] * 8
                assert rew[a] == 0.0
        done = [term[a] or trunc[a] for a in term]
        assert all(done) or not any(done)  # everyone ends together
    assert finished_seen


def test_flatten_layout():
    env = oet_gym.parallel_env(**SMALL)
    obs, _ = env.reset(seed=0)
    a = env.agents[0]
    vec = flatten_observation(obs[a], env.config)
    k = 3 * 16 * 16
    assert vec.dtype == np.float32 and vec.shape == (k + 4 + 3 + 9,)
    np.testing.assert_array_equal(vec[:k], obs[a]["maps"].ravel())
    np.testing.assert_allclose(vec[k : k + 2], obs[a]["position"] / 15)
    assert vec[k + 4 + obs[a]["bead_type"]] == 1.0
    np.testing.assert_array_equal(vec[-9:], obs[a]["action_mask"])
    assert MARLWrapper(env, observation="flat").observation_space(a).contains(vec)


def test_masked_observation_for_tianshou_and_rllib():
    env = marl_env("rllib", **SMALL)
    obs, _ = env.reset(seed=0)
    o = next(iter(obs.values()))
    assert set(o) == {"observations", "action_mask"} and o["action_mask"].dtype == np.int8
    with pytest.raises(ValueError, match="observation="):
        MARLWrapper(oet_gym.parallel_env(**SMALL), observation="image")


# ---------------------------------------------------------------------- SB3 vector env
def test_sb3_vec_env_masks_truncation_and_success():
    cfg = RLTrainConfig(env_config=FOUR, n_envs=2)
    venv = make_parallel_vec_env(cfg)
    venv.seed(0)
    obs = venv.reset()
    assert obs.shape == (8, 3 * 144 + 4 + 3 + 9) and venv.num_envs == 8
    assert venv.action_masks().shape == (8, 9)
    seen_done = False
    for _ in range(FOUR["max_steps"]):
        venv.step_async(np.zeros(8, dtype=np.int64))  # everyone stops: truncated at the end
        obs, _rew, dones, infos = venv.step_wait()
        if dones.any():
            seen_done = True
            assert dones.all()
            assert all("is_success" in i and "terminal_observation" in i for i in infos)
            assert all(i.get("TimeLimit.truncated") for i in infos)
    assert seen_done
    venv.close()


# ---------------------------------------------------------------------- curriculum
def test_curriculum_switches_bead_counts_by_timesteps():
    cfg = RLTrainConfig(env_config=FOUR, curriculum=({"until": 10, "bead_counts": (1, 0, 1)},))
    env = CurriculumParallelEnv(cfg, timesteps_per_step=4)
    env.reset(seed=0)
    assert len(env.agents) == 2 and len(env.possible_agents) == 4
    for _ in range(3):
        env.step({a: 0 for a in env.agents})
    env.reset()
    assert len(env.agents) == 4  # 12 timesteps > until=10: the full task
    assert cfg.stage_at(0).bead_counts == (1, 0, 1) and cfg.stage_at(10) is None


def test_curriculum_impurity_stage():
    cfg = RLTrainConfig(env_config=FOUR, curriculum=({"until": 100, "impurity_count": 3},))
    env = CurriculumParallelEnv(cfg)
    _, infos = env.reset(seed=0)
    assert len(next(iter(infos.values()))["snapshot"].debris) == 3


def test_config_validation():
    with pytest.raises(ValueError, match="algo"):
        RLTrainConfig(algo="sac")
    with pytest.raises(ValueError, match="curriculum"):
        RLTrainConfig(env_config=FOUR, curriculum=({"until": 5, "bead_counts": (3, 0, 1)},))
    with pytest.raises(ValueError, match="rewards"):
        RLTrainConfig(rewards={"bonus": 1.0})
    with pytest.raises(ValueError, match="unknown train-rl config"):
        RLTrainConfig.from_dict({"algo": "ppo", "lr": 1e-3})
    cfg = RLTrainConfig(rewards={"progress": 0.5}, curriculum=({"until": 3, "impurity_count": 2},))
    assert cfg.task_config()["rewards"] == {"progress": 0.5}
    assert cfg.task_config(cfg.curriculum[0])["disturbances"] == {"impurity_count": 2}
    assert RLTrainConfig.from_dict(cfg.to_dict()) == cfg


# ---------------------------------------------------------------------- training + policies
CASES = [
    ("ppo", "parallel"),
    ("maskable-ppo", "parallel"),
    ("dqn", "OETSingle-v0"),
    ("ppo", "OETSingle-v0"),
]


@pytest.mark.parametrize(("algo", "env"), CASES)
def test_train_then_save_load_gives_identical_actions(tmp_path, algo, env):
    cfg = tiny(
        tmp_path,
        algo=algo,
        env=env,
        eval_episodes=1,
        curriculum=({"until": 128, "bead_counts": (1, 0, 1)},),
    )
    result = train_rl(cfg)
    out = tmp_path / "run"
    assert result.timesteps >= 256 and len(result.history) >= 1  # whole rollouts
    assert {"last.zip", "policy.pt", "best_policy.pt", "progress.jsonl"} <= {
        p.name for p in out.iterdir()
    }
    policy = make_policy(algo, path=out / "policy.pt")
    assert isinstance(policy, SB3Policy) and policy.algo == algo
    copy = tmp_path / "copy.pt"
    policy.save(copy)
    again = make_policy(str(copy))  # a .pt path: dispatched on its content
    penv = oet_gym.parallel_env(**FOUR)
    for seed in range(3):
        obs, infos = penv.reset(seed=seed)
        for _ in range(5):
            if not penv.agents:
                break
            a1, a2 = policy.act(obs, infos), again.act(obs, infos)
            assert a1 == a2
            for agent, u in a1.items():
                assert obs[agent]["action_mask"][u] or u == 0
            obs, _, _, _, infos = penv.step(a1)
        batch = np.stack([flatten_observation(o, penv.config) for o in obs.values()])
        np.testing.assert_array_equal(policy.scores(batch), again.scores(batch))


def test_make_policy_errors(tmp_path):
    with pytest.raises(ValueError, match="needs path"):
        make_policy("ppo")
    with pytest.raises(ValueError, match="does not exist"):
        make_policy("dqn", path=tmp_path / "none.pt")
    train_rl(tiny(tmp_path, timesteps=128))
    with pytest.raises(ValueError, match="holds a 'ppo' policy"):
        make_policy("dqn", path=tmp_path / "run" / "policy.pt")


def test_resume_continues_and_refuses_other_options(tmp_path):
    single = dict(env="OETSingle-v0")  # 64 timesteps per rollout: checkpoints on the dot
    cfg = tiny(tmp_path, timesteps=128, **single)
    train_rl(cfg)
    with pytest.raises(RLTrainError, match="already holds a run"):
        train_rl(cfg)
    with pytest.raises(RLTrainError, match="learning_rate"):
        train_rl(tiny(tmp_path, timesteps=256, learning_rate=1e-2, **single), resume=True)
    result = train_rl(tiny(tmp_path, timesteps=256, **single), resume=True)
    assert result.timesteps >= 256
    lines = (tmp_path / "run" / "progress.jsonl").read_text().splitlines()
    assert [json.loads(x)["timesteps"] for x in lines] == [128, 256]


def test_rl_policy_in_evaluate_next_to_cbs(tmp_path):
    train_rl(tiny(tmp_path, timesteps=128, algo="maskable-ppo"))
    seeds = [0, 1]
    ours = evaluate(str(tmp_path / "run" / "policy.pt"), FOUR, seeds=seeds, progress=False)
    cbs = evaluate("cbs", FOUR, seeds=seeds, progress=False)
    assert ours.seeds == cbs.seeds == seeds
    assert 0.0 <= ours.summary.success_rate <= 1.0
    from oet_gym.cli import main

    args = [
        "eval",
        "--policy",
        str(tmp_path / "run" / "policy.pt"),
        "--expert",
        "cbs",
        "--seeds",
        "0,1",
        "--beads",
        "2,0,2",
        "--grid",
        "12,12",
        "--max-steps",
        "24",
        "--backend",
        "kinematic",
        "--quiet",
        "--out",
        str(tmp_path / "eval.json"),
    ]
    assert main(args) == 0
    assert json.loads((tmp_path / "eval.json").read_text())["seeds"] == seeds


def test_cli_train_rl_smoke_and_resume(tmp_path, capsys):
    from oet_gym.cli import main

    out = tmp_path / "cli"
    base = [
        "train-rl",
        "--algo",
        "dqn",
        "--env",
        "OETSingle-v0",
        "--beads",
        "1,0,1",
        "--grid",
        "8,8",
        "--max-steps",
        "16",
        "--n-envs",
        "1",
        "--checkpoint-every",
        "64",
        "--out",
        str(out),
    ]
    run = subprocess.run(
        [sys.executable, "-m", "oet_gym.cli", *base, "--timesteps", "64"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    assert "[dqn OETSingle-v0]" in run.stdout and (out / "policy.pt").is_file()
    assert main([*base, "--timesteps", "128", "--resume"]) == 0
    assert "trained 128 timesteps" in capsys.readouterr().out
    assert main([*base, "--timesteps", "256"]) == 2  # the run exists: --resume needed
    assert "already holds a run" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*base, "--timesteps", "64", "--rewards", "{oops"])
    assert "--rewards" in capsys.readouterr().err
