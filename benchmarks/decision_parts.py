"""Where the time of one sampled-policy decision goes (for performance work on the policy).

The states of ``table2.py``'s decision-time run: the default task with ``--beads`` beads
(kinematic backend), the first ``--steps`` steps of ``--seeds`` episodes from seed 10000,
while every bead is active (the driver's arrivals held back, STOP). Each episode is
replayed ``--repeats`` times with the policy reset to the same seed, so every replay
takes the same decisions; each part of ``IHVINGATPolicy.act`` is timed by a
``time.perf_counter`` wrapper (about 1 µs a call) on the function that does it, and the
figure kept per part is its best replay (the least disturbed by the rest of the machine)
of the mean per warm step (steps after each episode's first).

    python benchmarks/decision_parts.py [--beads 25] [--seeds 20] [--repeats 3] [--threads 1]
        [--options JSON]      # policy options over SAMPLED, e.g. '{"yield_arrivals": 0}'

The parts nest (indented under the part that calls them). With one torch thread (the
default) the per-bead branches run on the calling thread, so the parts add up to the
step; with two they run on two threads and the step is shorter than the sum. To time
another checkout's package with this script, put it first on ``PYTHONPATH``.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import machine_info, split_counts

import oet_agents.ihvin.decode as decode
import oet_agents.ihvin.model as model
import oet_agents.ihvin.policy as policy
import oet_agents.shield as shield
import oet_gym
from oet_agents.ihvin.policy import SAMPLED, SHIPPED_SAMPLED, IHVINGATPolicy, shipped_checkpoint

#: (owner, attribute, label): module functions and policy methods, in the order they run.
PARTS = [
    (IHVINGATPolicy, "act", "policy.act (all)"),
    (policy, "inputs_from_env", "  inputs from the observations"),
    (decode, "free_cells", "  free cells (cached per arrival)"),
    (model, "static_occupancy", "  model: static map"),
    (model, "path_features", "  model: path features"),
    (model, "path_steps", "    breadth-first searches"),
    (model, "_per_bead_parallel", "  model: per-bead branches"),
    (IHVINGATPolicy, "_detours", "  detour_after: shortest-move mask"),
    (decode, "shortest_moves", "    shortest_moves"),
    (IHVINGATPolicy, "_draw", "  draw (safe_draws: safe_decode)"),
    (decode, "safe_decode", "    safe_decode"),
    (IHVINGATPolicy, "_sealing_rules", "  sealing and make-way rules"),
    (IHVINGATPolicy, "_yield_arrivals", "    yield_arrivals"),
    (shield, "sealing_arrivals", "  sealing check (all calls)"),
]
TOTALS: collections.Counter = collections.Counter()


def _timed(owner: Any, name: str, label: str) -> None:
    inner = getattr(owner, name, None)
    if inner is None:  # a part an older checkout does not have
        return

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        out = inner(*args, **kwargs)
        if TIMING[0]:
            TOTALS[label] += time.perf_counter() - t0
        return out

    setattr(owner, name, wrapper)


TIMING = [False]  # set on the warm steps only


def record(beads: int, seeds: int, steps: int) -> list[list[tuple[Any, Any]]]:
    """Per episode, the (observations, infos) of its steps while all beads are active."""
    from oet_agents.ihvin.decode import _arrives

    driver = IHVINGATPolicy.load(str(shipped_checkpoint(SHIPPED_SAMPLED)), **SAMPLED)
    env = oet_gym.parallel_env({"bead_counts": split_counts(beads), "backend": "kinematic"})
    episodes = []
    for k in range(seeds):
        observations, infos = env.reset(seed=10_000 + k)
        driver.reset(seed=10_000 + k)
        states = []
        for _ in range(steps):
            snap = next(iter(infos.values()))["snapshot"]
            if len(observations) < beads or (snap.status != 0).any():
                break
            states.append((observations, infos))
            actions = driver.act(observations, infos)
            held = {a: 0 if _arrives(snap, a, v) else v for a, v in actions.items()}
            observations, _, _, _, infos = env.step(held)
        episodes.append(states)
    env.close()
    return episodes


def main() -> None:
    """Print the mean time per warm step of each part."""
    import torch

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--beads", type=int, default=25)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--options", type=json.loads, default={}, metavar="JSON",
                        help="policy options over SAMPLED for the timed policy (the states "
                        "stay those of SAMPLED)")  # fmt: skip
    args = parser.parse_args()
    if not isinstance(args.options, dict):
        parser.error(f"--options must be a JSON object, got {args.options!r}")
    torch.set_num_threads(args.threads)
    print(machine_info())
    episodes = record(args.beads, args.seeds, args.steps)
    warm = sum(max(len(e) - 1, 0) for e in episodes)
    if not warm:
        raise SystemExit("decision_parts: no warm step recorded (every bead arrived at once?)")
    options = {**SAMPLED, **args.options}
    pol = IHVINGATPolicy.load(str(shipped_checkpoint(SHIPPED_SAMPLED)), **options)
    first = episodes[0][0]
    for _ in range(3):  # compile and warm up
        pol.act(*first)
    for owner, name, label in PARTS:
        _timed(owner, name, label)
    best: dict[str, float] = {}
    for _ in range(args.repeats):
        TOTALS.clear()
        for k, states in enumerate(episodes):
            pol.reset(seed=10_000 + k)
            for step, (observations, infos) in enumerate(states):
                TIMING[0] = step > 0
                pol.act(observations, infos)
        TIMING[0] = False
        for _, _, label in PARTS:
            per_step = 1000 * TOTALS[label] / warm
            best[label] = min(best.get(label, np.inf), per_step)
    print(f"{args.beads} beads, {warm} warm steps of {args.seeds} episodes, {args.threads} torch "
          f"thread(s), best of {args.repeats} replays, ms per step:")  # fmt: skip
    for owner, name, label in PARTS:
        if hasattr(owner, name):
            print(f"  {label:<40s} {best[label]:7.2f}")


if __name__ == "__main__":
    main()
