"""RL throughput: agent-steps/s of the vectorised paths against the plain envs.

Paths, on the RL task (by default 4 beads of two types, 16 × 16, 64-step limit, kinematic):

- ``parallel``: the PettingZoo env, one bead = one agent-step;
- ``OET-v0 plain`` / ``sync ×N`` / ``async ×N``: the centralised Gymnasium env alone and in
  ``gymnasium.make_vec(..., vectorization_mode="sync" | "async")`` (agent-steps = beads
  still active);
- ``OETSingle-v0 plain`` / ``sync ×N`` / ``async ×N``: one bead per env step;
- ``OETVectorEnv ×N`` / ``OETSingleVectorEnv ×N``: the ids' own vector envs
  (``gymnasium.make_vec``'s default for them, :mod:`oet_gym.envs.vector`);
- ``sb3 vec ×N``: the parameter-sharing vector env that ``oet train-rl --env parallel``
  trains on (SuperSuit conversion, flat observations, fixed agent set: every bead slot is a
  sub-env).

Two workloads (``--workload``): ``random`` draws every action uniformly from its action
mask (untimed, between the timed steps; beads then often fail, leave debris and end the
episode early, so each path sees different episodes and many resets), ``stop`` holds every
bead still (every path does the same work: 64 steps with every bead, then a reset). Each
row reports the best of ``--repeats`` rounds of ``--steps`` env steps.

    python benchmarks/rl_throughput.py [--workload stop] [--steps 2000] [--repeats 3] [--envs 4]
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium
import numpy as np
from _common import machine_info

import oet_gym

WORKLOAD = {"name": "random"}


def _masked_choice(rng: np.random.Generator, masks: np.ndarray) -> np.ndarray:
    """One allowed action per row of ``masks`` (``(..., 9)``); all STOP for ``stop``."""
    if WORKLOAD["name"] == "stop":
        return np.zeros(masks.shape[:-1], dtype=np.int64)
    scores = rng.random(masks.shape) * (masks > 0)
    return scores.argmax(axis=-1)


def bench_parallel(cfg: dict, steps: int, seed: int) -> tuple[float, float]:
    env = oet_gym.parallel_env(**cfg)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    agent_steps = 0
    spent = 0.0
    for _ in range(steps):
        if not env.agents:
            t0 = time.perf_counter()
            obs, _ = env.reset()
            spent += time.perf_counter() - t0
        agents = env.agents
        masks = np.stack([obs[a]["action_mask"] for a in agents])
        acts = dict(zip(agents, _masked_choice(rng, masks).tolist(), strict=True))
        t0 = time.perf_counter()
        obs, *_ = env.step(acts)
        spent += time.perf_counter() - t0
        agent_steps += len(agents)
    env.close()
    return steps / spent, agent_steps / spent


def bench_gym(env_id: str, cfg: dict, steps: int, seed: int, mode: str | None, n: int):
    if mode is None:
        env = gymnasium.make(env_id, **cfg)
        vec = False
    else:
        env = gymnasium.make_vec(env_id, num_envs=n, vectorization_mode=mode, **cfg)
        vec = True
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    agent_steps = 0
    spent = 0.0
    for _ in range(steps):
        actions = _masked_choice(rng, np.asarray(obs["action_mask"]))
        if env_id == "OET-v0":
            agent_steps += int(np.asarray(obs["active"]).sum())
        else:
            agent_steps += n if vec else 1
        t0 = time.perf_counter()
        obs, _, term, trunc, _ = env.step(actions)
        if not vec and (term or trunc):
            obs, _ = env.reset()
        spent += time.perf_counter() - t0
    env.close()
    return steps * (n if vec else 1) / spent, agent_steps / spent


def bench_sb3(cfg: dict, steps: int, seed: int, n: int) -> tuple[float, float]:
    from oet_agents.rl.config import RLTrainConfig
    from oet_agents.rl.envs import make_parallel_vec_env

    venv = make_parallel_vec_env(RLTrainConfig(env_config=cfg, n_envs=n))
    venv.seed(seed)
    venv.reset()
    rng = np.random.default_rng(seed)
    spent = 0.0
    slot_steps = 0
    for _ in range(steps):
        actions = _masked_choice(rng, venv.action_masks())
        t0 = time.perf_counter()
        venv.step_async(actions)
        venv.step_wait()
        spent += time.perf_counter() - t0
        slot_steps += venv.num_envs
    venv.close()
    return steps * n / spent, slot_steps / spent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workload", choices=["random", "stop"], default="random")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--envs", type=int, default=4, help="copies in the vector envs")
    parser.add_argument("--beads", default="2,0,2")
    parser.add_argument("--grid", default="16,16")
    parser.add_argument("--json", default=None, help="also write the rows to this file")
    args = parser.parse_args()
    WORKLOAD["name"] = args.workload
    cfg = {
        "bead_counts": tuple(int(v) for v in args.beads.split(",")),
        "grid_shape": tuple(int(v) for v in args.grid.split(",")),
        "max_steps": 64,
        "backend": "kinematic",
    }
    n = args.envs
    rows = {
        "parallel (PettingZoo)": lambda: bench_parallel(cfg, args.steps, 0),
        "OET-v0 plain": lambda: bench_gym("OET-v0", cfg, args.steps, 0, None, 1),
        f"OET-v0 sync x{n}": lambda: bench_gym("OET-v0", cfg, args.steps // n, 0, "sync", n),
        f"OET-v0 async x{n}": lambda: bench_gym("OET-v0", cfg, args.steps // n, 0, "async", n),
        f"OET-v0 OETVectorEnv x{n}": lambda: bench_gym(
            "OET-v0", cfg, args.steps // n, 0, "vector_entry_point", n
        ),
        "OETSingle-v0 plain": lambda: bench_gym("OETSingle-v0", cfg, args.steps, 0, None, 1),
        f"OETSingle-v0 sync x{n}": lambda: bench_gym(
            "OETSingle-v0", cfg, args.steps // n, 0, "sync", n
        ),
        f"OETSingle-v0 async x{n}": lambda: bench_gym(
            "OETSingle-v0", cfg, args.steps // n, 0, "async", n
        ),
        f"OETSingle-v0 OETSingleVectorEnv x{n}": lambda: bench_gym(
            "OETSingle-v0", cfg, args.steps // n, 0, "vector_entry_point", n
        ),
        f"sb3 vec x{n} (parameter sharing)": lambda: bench_sb3(cfg, args.steps // n, 0, n),
    }
    best: dict[str, tuple[float, float]] = {}
    for _ in range(args.repeats):
        for name, fn in rows.items():
            env_rate, agent_rate = fn()
            if name not in best or agent_rate > best[name][1]:
                best[name] = (env_rate, agent_rate)
    print(machine_info())
    print(f"task: {cfg}; workload {args.workload}; best of {args.repeats} rounds")
    print(f"{'path':38s} {'env-steps/s':>12s} {'agent-steps/s':>14s}")
    for name, (env_rate, agent_rate) in best.items():
        print(f"{name:38s} {env_rate:12.0f} {agent_rate:14.0f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(
                {k: {"env_steps_per_s": v[0], "agent_steps_per_s": v[1]} for k, v in best.items()},
                fh,
                indent=2,
            )


if __name__ == "__main__":
    main()
