"""The guided or sampled decoding on the validation seeds, and where its extra path goes.

The settings of ``GUIDED`` and ``SAMPLED`` (``oet_agents.ihvin.policy``) were chosen on
these seeds, not on Table II's (10000 on): the default task with ``--beads`` beads, seeds
``--seed0`` (20000) on, the kinematic backend (``--backend physics`` for the one Table II
uses). Each run prints SR, PI against the CBS expert (its sums of costs are cached per
seed and backend in ``--cache``, so that a sweep plans each seed once) and the failed
seeds:

    python benchmarks/guided_validation.py --beads 25 --episodes 120
    python benchmarks/guided_validation.py --beads 25 --episodes 120 \\
        --options '{"stall_noise": 0.25}'          # GUIDED with one option changed
    python benchmarks/guided_validation.py --sampled --backend physics --beads 25 \\
        --episodes 100 --workers 2    # make_policy("ihvin-gat-sampled"); --options over SAMPLED

``--breakdown`` instead splits the summed path length of the first ``--episodes`` episodes
(one process) against the lower bound ``LB``, the beads' static shortest paths from their
starts to their first goals:

    path - LB = wasted moves + longer paths from arrivals + goal changes

A move *wastes* its length minus how much it shortened the bead's static shortest path to
its goal (on the free cells of that step); wasted moves are split by what the bead was
doing (stalled, giving way, making way or made way for, other). An *arrival* makes the
others' static paths longer (the arrived bead is an obstacle from then on), and a goal
reassignment changes a bead's remaining path; both are summed over the beads still
active. ``--expert`` breaks down the
CBS expert's own rollouts the same way.

    python benchmarks/guided_validation.py --breakdown --beads 25 --episodes 20
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
from _common import machine_info, split_counts

from oet_agents.evaluation import evaluate


def expert_costs(
    beads: int, seeds: list[int], cache: Path, workers: int, backend: str = "kinematic"
) -> dict[str, list]:
    """Per seed: (CBS solved it, its summed path length), planned once and cached."""
    path = cache / f"expert_{backend}_{beads}.json"
    known = json.loads(path.read_text()) if path.exists() else {}
    todo = [s for s in seeds if str(s) not in known]
    if todo:
        config = {"bead_counts": split_counts(beads), "backend": backend}
        result = evaluate("cbs", config, seeds=todo, workers=workers, progress=False)
        for r in result.records:
            known[str(r.seed)] = [bool(r.success), float(r.sum_of_costs)]
        cache.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(known))
    return known


def validate(args: argparse.Namespace, options: dict[str, Any], seeds: list[int]) -> None:
    """SR and PI of the decoding with ``options`` on ``seeds``."""
    costs = expert_costs(args.beads, seeds, args.cache, args.workers, args.backend)
    config = {"bead_counts": split_counts(args.beads), "backend": args.backend}
    t0 = time.perf_counter()
    result = evaluate((_name(args), options), config, seeds=seeds, workers=args.workers,
                      progress=False)  # fmt: skip
    pis, failed, by_seed, lost = [], [], {}, 0
    for r in result.records:
        solved, soc = costs[str(r.seed)]
        lost += bool(r.escapes or r.collisions)
        if not r.success:
            failed.append(r.seed)
        elif solved and soc > 0:
            pis.append((r.sum_of_costs - soc) / soc)
            by_seed[r.seed] = pis[-1]
    sr = 1 - len(failed) / len(seeds)
    print(f"{args.beads} beads, seeds {seeds[0]}..{seeds[-1]}: SR {100 * sr:.1f} %, "
          f"PI {100 * float(np.mean(pis)):.2f} % (over {len(pis)}; median "
          f"{100 * float(np.median(pis)):.2f}, quartiles {100 * np.percentile(pis, 25):.2f}"
          f"-{100 * np.percentile(pis, 75):.2f}, max {100 * max(pis):.1f}), {lost} episodes "
          f"with a bead lost, failed {failed}, {time.perf_counter() - t0:.0f} s")  # fmt: skip
    worst = sorted(by_seed, key=by_seed.__getitem__, reverse=True)[:10]
    print("largest PI:", ", ".join(f"{s} {100 * by_seed[s]:.1f} %" for s in worst))
    stats = [r.policy_stats for r in result.records if r.policy_stats]
    if stats and "beads_handed_over" in stats[0]:  # behind the shield: how much it did
        replaced = sum(s["actions_replaced"] for s in stats)
        total = sum(s["actions_total"] for s in stats)
        handed = np.mean([s["beads_handed_over"] for s in stats])
        print(f"shield: {100 * replaced / total:.1f} % of the actions replaced, "
              f"{handed:.1f} beads handed to the expert per episode")  # fmt: skip


def _name(args: argparse.Namespace) -> str:
    """The ``make_policy`` name the run evaluates."""
    return "ihvin-gat-sampled" if args.sampled else "ihvin-gat"


def _path_cost(snapshot: Any, agent: str, free: np.ndarray) -> float:
    from oet_agents.ihvin.decode import static_path

    p = static_path(snapshot, agent, free)
    return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0


def breakdown(args: argparse.Namespace, options: dict[str, Any], seeds: list[int]) -> None:
    """Print the split of the summed path length described in the module docstring."""
    import oet_gym
    from oet_agents.ihvin.decode import free_cells
    from oet_agents.policy import make_policy

    policy = make_policy("cbs") if args.expert else make_policy(_name(args), **options)
    env = oet_gym.parallel_env({"bead_counts": split_counts(args.beads), "backend": args.backend})
    wasted = {"stalled": 0.0, "giving way": 0.0, "making way": 0.0, "other": 0.0}
    moved = dict.fromkeys(wasted, 0.0)
    arrivals = goal_changes = path = bound = 0.0
    for seed in seeds:
        observations, infos = env.reset(seed=seed)
        policy.reset(seed=seed)
        snap = next(iter(infos.values()))["snapshot"]
        free = free_cells(snap)
        bound += sum(_path_cost(snap, a, free) for a in observations)
        while env.agents:
            snap = next(iter(infos.values()))["snapshot"]
            free = free_cells(snap)
            active = [a for a in observations if snap.status[snap.index(a)] == 0]
            stalled = dict(zip(active, policy._stalled(snap, active) > 0, strict=True)) \
                if not args.expert else {}  # fmt: skip
            actions = policy.act(observations, infos)
            giving = getattr(getattr(policy, "_giving", None), "giving", {})
            making = getattr(policy, "_making", {})  # bead -> (for whom, since, why)
            making = set(making) | {b for b, _, _ in making.values()}
            before = {a: _path_cost(snap, a, free) for a in active}
            observations, _, _, _, infos = env.step(actions)
            if not infos:
                break
            after = next(iter(infos.values()))["snapshot"]
            free_after = free_cells(after)
            for a in active:
                i = snap.index(a)
                cells = snap.cells.copy()
                cells[i] = after.cells[i]
                moved_to = dataclasses.replace(snap, cells=cells)  # same goal, same free cells
                step = float(np.hypot(*(after.cells[i] - snap.cells[i])))
                if step > 0:
                    kind = ("giving way" if a in giving else "making way" if a in making
                            else "stalled" if stalled.get(a) else "other")  # fmt: skip
                    wasted[kind] += step - (before[a] - _path_cost(moved_to, a, free))
                    moved[kind] += step
                    path += step
                if after.status[i] != 0:
                    continue
                goals = after.goals.copy()
                goals[i] = snap.goals[i]
                same_goal = dataclasses.replace(after, goals=goals)  # its goal before the step
                kept = _path_cost(same_goal, a, free_after)
                arrivals += kept - _path_cost(moved_to, a, free)
                goal_changes += _path_cost(after, a, free_after) - kept
    env.close()
    who = "CBS expert" if args.expert else f"{_name(args)} {options}"
    print(f"{who}, {args.beads} beads, seeds {seeds[0]}..{seeds[-1]}:")
    print(f"  path {path:.1f} cells, LB {bound:.1f} ({100 * (path / bound - 1):+.1f} %)")
    print("  wasted moves: " + ", ".join(
        f"{k} {v:.1f} (of {moved[k]:.1f} moved)" for k, v in wasted.items()))  # fmt: skip
    print(f"  longer paths from arrivals {arrivals:.1f}, goal changes {goal_changes:+.1f}")


def main() -> None:
    """Parse the options and run."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--beads", type=int, default=25)
    parser.add_argument("--episodes", type=int, default=120)
    parser.add_argument("--seed0", type=int, default=20_000)
    parser.add_argument(
        "--options",
        type=json.loads,
        default={},
        metavar="JSON",
        help="policy options over GUIDED's (SAMPLED's with --sampled)",
    )
    parser.add_argument(
        "--sampled",
        action="store_true",
        help='make_policy("ihvin-gat-sampled") instead of the guided decoding',
    )
    parser.add_argument("--backend", choices=("kinematic", "physics"), default="kinematic")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--cache", type=Path, default=Path("runs/validation"))
    parser.add_argument("--breakdown", action="store_true")
    parser.add_argument("--expert", action="store_true", help="with --breakdown: CBS itself")
    args = parser.parse_args()
    if not isinstance(args.options, dict):
        parser.error(f"--options must be a JSON object, got {args.options!r}")
    from oet_agents.ihvin.policy import GUIDED, SAMPLED

    base = dict(SAMPLED) if args.sampled else {"decode": "safe", **GUIDED}
    options = {**base, **args.options}
    seeds = list(range(args.seed0, args.seed0 + args.episodes))
    m = machine_info()
    print(f"machine: {m['cpu']}, {m['nproc']} CPUs, {m['date']}")
    (breakdown if args.breakdown else validate)(args, options, seeds)


if __name__ == "__main__":
    main()
