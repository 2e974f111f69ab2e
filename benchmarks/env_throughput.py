"""Env throughput: env-steps/s and agent-steps/s of the OET parallel env, per backend.

20 beads of three types (7 × ps10, 7 × ps15, 6 × ps20) on the default 32 × 32 workspace,
goals from the ``random`` pattern. Two workloads: ``masked random`` draws every action
uniformly from the agent's action mask (beads then often fail and leave, and the episodes
end early), ``safe random`` draws uniformly among the moves that keep every pair of traps
apart during the whole move (beads stay, as POGEMA's agents do). The actions are drawn in
an untimed first pass and replayed (the env is deterministic), so only ``env.step`` and the
resets it triggers are timed, back to back, as in POGEMA's loop. In the same run, POGEMA (16
agents, 32 × 32,
obstacle density 0.2, random actions) when it can be imported — by this interpreter or by
the one given with ``--pogema-python`` (POGEMA pins gymnasium 0.28 and numpy < 2, so it
usually lives in its own virtual environment; ``benchmarks/setup_pogema.sh`` makes one).
Also the time of one goal assignment for 24 beads (cost matrix included).

    python benchmarks/env_throughput.py [--steps 2000] [--repeats 3]
        [--pogema-python /tmp/pogema-venv/bin/python]

Rounds alternate between POGEMA and the OET envs; each row reports its best round.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time

import numpy as np

import oet_gym
from oet_gym.actions import ACTION_DELTAS
from oet_gym.safe_distance import min_distance_during_moves
from oet_gym.task.snapshot import ACTIVE, ARRIVED

POGEMA_CODE = r"""
import json, sys, time
import numpy as np
from pogema import GridConfig, pogema_v0
steps = int(sys.argv[1])
env = pogema_v0(GridConfig(num_agents=16, size=32, density=0.2, max_episode_steps=256, seed=0))
env.reset(seed=0)
rng = np.random.default_rng(0)
actions = rng.integers(5, size=(steps, 16)).tolist()
agent_steps = 0
t0 = time.perf_counter()
for a in actions:
    obs, rew, term, trunc, info = env.step(a)
    agent_steps += 16
    if all(term) or all(trunc):
        env.reset()
dt = time.perf_counter() - t0
print(json.dumps({"env_steps_per_s": steps / dt, "agent_steps_per_s": agent_steps / dt}))
"""


def safe_random_actions(obs: dict, infos: dict, rng: np.random.Generator) -> dict[str, int]:
    """Random moves that keep every pair of traps at their safe distance during the move."""
    snap = next(iter(infos.values()))["snapshot"]
    present = (snap.status == ACTIVE) | (snap.status == ARRIVED)
    planned = snap.cells.astype(np.float64).copy()
    out = {}
    for agent in rng.permutation(list(obs)):
        i = snap.index(agent)
        others = np.flatnonzero(present & (np.arange(snap.n_agents) != i))
        limit = snap.safe_distances[snap.agent_types[i], snap.agent_types[others]] / snap.cell_um
        choice = 0
        for a in rng.permutation(np.flatnonzero(obs[agent]["action_mask"])):
            target = snap.cells[i] + ACTION_DELTAS[a]
            d = min_distance_during_moves(
                snap.cells[i], target, snap.cells[others], planned[others]
            )
            if not (d < limit).any():
                choice = int(a)
                break
        planned[i] = snap.cells[i] + ACTION_DELTAS[choice]
        out[str(agent)] = choice
    return out


def masked_random_actions(obs: dict, infos: dict, rng: np.random.Generator) -> dict[str, int]:
    """Uniform over each agent's action mask."""
    return {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in obs}


def bench_oet(backend: str, steps: int, workload, seed: int = 0) -> dict[str, float]:
    """Time ``steps`` env steps with actions from ``workload``.

    A first, untimed pass draws the actions (and notes where episodes reset); a second
    pass replays them on a fresh env with the same seed — the env is deterministic, so it
    goes through the same states — timing ``reset``/``step`` back to back, as POGEMA's
    loop does with its pre-drawn actions. Drawing actions between timed steps would also
    charge the env for the policy's effect on the CPU caches.
    """
    make = lambda: oet_gym.parallel_env(backend=backend, bead_counts=(7, 7, 6), max_steps=200)  # noqa: E731
    env = make()
    obs, infos = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    plan: list[dict[str, int] | None] = []
    for _ in range(steps):
        if not env.agents:
            obs, infos = env.reset()
            plan.append(None)
        actions = workload(obs, infos, rng)
        plan.append(actions)
        obs, _, _, _, infos = env.step(actions)
    env.close()
    env = make()
    env.reset(seed=seed)
    agent_steps = 0
    t0 = time.perf_counter()
    for actions in plan:
        if actions is None:
            env.reset()
        else:
            env.step(actions)
            agent_steps += len(actions)
    elapsed = time.perf_counter() - t0
    env.close()
    return {
        "env_steps_per_s": steps / elapsed,
        "agent_steps_per_s": agent_steps / elapsed,
        "mean_agents_per_step": agent_steps / steps,
    }


def bench_pogema(steps: int, python: str | None) -> dict[str, float] | None:
    """POGEMA's throughput, from this interpreter or another one."""
    exe = python or sys.executable
    out = subprocess.run([exe, "-c", POGEMA_CODE, str(steps)], capture_output=True, text=True)
    if out.returncode != 0:
        print(
            f"POGEMA not measured ({exe}): "
            f"{out.stderr.strip().splitlines()[-1] if out.stderr else out.returncode}"
        )
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def bench_assignment(repeats: int = 200) -> float:
    """Median ms of one goal assignment (eq. 2 cost matrices + Kuhn–Munkres) for 24 beads."""
    env = oet_gym.parallel_env(
        backend="kinematic", bead_counts=(8, 8, 8), disturbances={"impurity_count": 5}
    )
    env.reset(seed=0)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        env.task._assign()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def main() -> None:
    """Run the benchmark and print a table."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=2000, help="env steps per measurement")
    parser.add_argument("--pogema-python", default=None, help="interpreter that can import pogema")
    parser.add_argument("--backends", default="kinematic,physics", help="comma-separated backends")
    parser.add_argument("--repeats", type=int, default=3, help="alternating rounds (best kept)")
    args = parser.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, "
        f"python {platform.python_version()}, "
        f"numpy {np.__version__}"
    )
    # Rounds alternate between the envs, and each row keeps its best round: on a shared,
    # noisy machine the fastest of several runs is the least disturbed one (as timeit).
    best: dict[str, dict[str, float]] = {}
    rounds: dict[str, list[float]] = {}

    def keep(label: str, result: dict[str, float] | None) -> None:
        if result is None:
            return
        rounds.setdefault(label, []).append(result["agent_steps_per_s"])
        if label not in best or result["agent_steps_per_s"] > best[label]["agent_steps_per_s"]:
            best[label] = result

    workloads = (("safe random", safe_random_actions), ("masked random", masked_random_actions))
    for _ in range(args.repeats):
        keep("POGEMA (16 agents, random)", bench_pogema(args.steps, args.pogema_python))
        for backend in args.backends.split(","):
            for name, workload in workloads:
                keep(f"oet {backend}, {name}", bench_oet(backend, args.steps, workload))
    ref = best.get("POGEMA (16 agents, random)")
    print(f"best of {args.repeats} alternating rounds of {args.steps} steps")
    print(
        f"{'env':36s} {'env-steps/s':>12s} {'agent-steps/s':>14s} {'vs POGEMA':>10s} "
        f"{'per-round ratios, median':>25s}"
    )
    pogema_rounds = rounds.get("POGEMA (16 agents, random)")
    for label, r in best.items():
        ratio = r["agent_steps_per_s"] / ref["agent_steps_per_s"] if ref else float("nan")
        paired = (
            np.median(np.array(rounds[label]) / np.array(pogema_rounds))
            if pogema_rounds
            else float("nan")
        )
        agents = r.get("mean_agents_per_step")
        note = f"   (mean {agents:.1f} agents/step)" if agents else ""
        print(
            f"{label:36s} {r['env_steps_per_s']:12.0f} {r['agent_steps_per_s']:14.0f} "
            f"{ratio:10.2f} {paired:25.2f}{note}"
        )
    print(f"goal assignment, 24 beads, cost matrix included: {bench_assignment():.3f} ms (median)")


if __name__ == "__main__":
    main()
