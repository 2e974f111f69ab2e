"""Success rate of the expert policies (CBS, ECBS, PA with rolling re-planning) on the env.

The default task (default config: random goal pattern, no impurities, goal assignment every
4 steps, 200-step limit) on the kinematic backend, only the bead counts varied: 8, 13, 20
and 25 beads split as evenly as possible over the three types. Each policy is
``oet_agents.make_policy(name)`` with its defaults (1 s planning budget per call, fallback
chain CBS → ECBS → PA, greedy step when no plan is found), run by
``oet_agents.evaluate(policy, config, episodes=N, workers=W)`` on seeds ``0 .. N-1``.
Reported per policy and bead count: success rate, escapes, collisions, beads arrived,
makespan and summed trap path length in cells (means over the successful episodes), the
policy's decision time per step (median and p95 over all steps, and the
mean), plus the wall time of the evaluation.

    python benchmarks/expert_success.py [--episodes 50] [--policies cbs,ecbs,pa]
        [--beads 8,13,20,25] [--workers 2] [--impurities 0] [--json results.json]

``--impurities N`` adds N drifting impurities (``disturbances.impurity_count``), which the
default config does not have.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from _common import machine_info, split_counts

from oet_agents import evaluate


def machine() -> str:
    """CPU model, CPU count, versions and date."""
    m = machine_info()
    return f"{m['cpu']}, {m['nproc']} CPUs, Python {m['python']}, {m['date']}"


def main() -> None:
    """Evaluate every policy on every bead count and print one table."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=50, help="seeded episodes per cell")
    parser.add_argument(
        "--episodes-25", type=int, default=None, help="episodes for 25 beads (default: same)"
    )
    parser.add_argument("--policies", default="cbs,ecbs,pa", help="comma-separated names")
    parser.add_argument("--beads", default="8,13,20,25", help="comma-separated bead counts")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--impurities", type=int, default=0, help="disturbances.impurity_count (default 0)"
    )
    parser.add_argument(
        "--backend", default="kinematic", choices=["kinematic", "physics"], help="world model"
    )
    parser.add_argument("--json", type=Path, default=None, help="write the summaries here")
    args = parser.parse_args()
    policies = [p for p in args.policies.split(",") if p]
    beads = [int(b) for b in args.beads.split(",") if b]
    print(f"machine: {machine()}")
    print(
        f"default config, {args.backend} backend, {args.impurities} impurities, seeds 0..N-1, "
        f"workers={args.workers}; decision time = policy.act per step"
    )
    header = (
        f"{'policy':6s} {'beads':>5s} {'counts':>11s} {'N':>4s} {'SR':>7s} {'arrived':>8s} "
        f"{'escapes':>7s} {'collis.':>7s} {'makespan':>8s} {'path':>6s} {'dec. median':>11s} "
        f"{'dec. p95':>9s} {'dec. mean':>9s} {'wall':>7s}"
    )
    print(header)
    rows: list[dict[str, Any]] = []
    for n in beads:
        counts = split_counts(n)
        episodes = args.episodes_25 if n == 25 and args.episodes_25 else args.episodes
        config: dict[str, Any] = {"bead_counts": counts, "backend": args.backend}
        if args.impurities:
            config["disturbances"] = {"impurity_count": args.impurities}
        for policy in policies:
            t0 = time.perf_counter()
            result = evaluate(
                policy, config, episodes=episodes, workers=args.workers, progress=False
            )
            wall = time.perf_counter() - t0
            s = result.summary
            times = [t for r in result.records for t in r.decision_times_ms]
            mean_ms = float(np.mean(times)) if times else float("nan")
            makespan = "-" if s.makespan_mean is None else f"{s.makespan_mean:.1f}"
            path = "-" if s.sum_of_costs_mean is None else f"{s.sum_of_costs_mean:.1f}"
            print(
                f"{policy:6s} {n:5d} {counts!s:>11s} {s.episodes:4d} "
                f"{100 * s.success_rate:6.1f}% {100 * s.arrived_fraction:7.1f}% "
                f"{s.escapes_total:7d} {s.collisions_total:7d} {makespan:>8s} {path:>6s} "
                f"{s.decision_time_median_ms:9.3f}ms {s.decision_time_p95_ms:7.1f}ms "
                f"{mean_ms:7.2f}ms {wall:6.0f}s",
                flush=True,
            )
            failed = [r.seed for r in result.records if not r.success]
            if failed:
                print(f"       failed seeds: {failed}")
            rows.append(
                {
                    "policy": policy,
                    "beads": n,
                    "bead_counts": counts,
                    "wall_s": wall,
                    "decision_time_mean_ms": mean_ms,
                    "failed_seeds": failed,
                    "summary": result.summary.__dict__,
                }
            )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"machine": machine(), "rows": rows}, indent=1) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
