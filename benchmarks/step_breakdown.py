"""Where the time of one kinematic env step goes (for performance work on the task layer).

Replays a fixed sequence of safe-random actions (see ``env_throughput.py``) on the
kinematic parallel env with 20 beads and times each part with ``time.perf_counter``
wrappers (they add ~1 µs per call).

    python benchmarks/step_breakdown.py [--steps 3000]
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from env_throughput import safe_random_actions

import oet_gym
from oet_gym.backends.kinematic import KinematicBackend
from oet_gym.envs.parallel import OETParallelEnv
from oet_gym.task.core import OETTask
from oet_gym.task.occupancy import OccupancyModel

PARTS = [
    (OETParallelEnv, "step", "env.step (all)"),
    (OETTask, "step", "  task.step"),
    (OETTask, "_assign", "    goal assignment"),
    (OETTask, "_result", "    observations + snapshot"),
    (OccupancyModel, "observe_all", "      canvas + observe (compiled)"),
    (OETTask, "_snapshot", "      snapshot"),
    (KinematicBackend, "step", "    backend.step"),
    (OETParallelEnv, "_pack", "  packing observations + infos"),
]
TOTALS: collections.Counter = collections.Counter()


def _timed(cls: type, name: str, label: str) -> None:
    inner = getattr(cls, name)

    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        out = inner(*args, **kwargs)
        TOTALS[label] += time.perf_counter() - t0
        return out

    setattr(cls, name, wrapper)


def main() -> None:
    """Print the per-step time of each part."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=3000)
    args = parser.parse_args()
    for cls, name, label in PARTS:
        _timed(cls, name, label)
    env = oet_gym.parallel_env(backend="kinematic", bead_counts=(7, 7, 6), max_steps=200)
    obs, infos = env.reset(seed=0)
    rng = np.random.default_rng(0)
    plan: list[dict[str, int] | None] = []
    for _ in range(args.steps):
        if not env.agents:
            obs, infos = env.reset()
            plan.append(None)
        actions = safe_random_actions(obs, infos, rng)
        plan.append(actions)
        obs, _, _, _, infos = env.step(actions)
    env.reset(seed=0)
    TOTALS.clear()
    steps = 0
    for planned in plan:
        if planned is None:
            env.reset()
        else:
            env.step(planned)
            steps += 1
    for _, _, label in PARTS:
        print(f"{label:32s} {TOTALS[label] / steps * 1e6:8.1f} µs per step")


if __name__ == "__main__":
    main()
