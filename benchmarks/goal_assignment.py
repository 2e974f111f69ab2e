"""The paper's Tables III and IV with our env and expert: goal assignment, path length and time.

Table III (normalised path length against how often goals are assigned). For 8, 10, …, 24
beads (split as evenly as possible over the three types) the default task (kinematic
backend, random starts and goals, no impurities, 200-step limit) is played by an expert
policy (``--expert``, default ``"ecbs"``: ``oet_agents.make_policy("ecbs")``, rolling
re-planning; the env's goal assignment decides which goal each bead is sent to, the expert
only plans the paths) with five goal-assignment settings of the config:

* ``T_G = 1, 4, 7``: ``goal_assignment="periodic"``, ``assignment_period=T_G`` (Kuhn–Munkres
  on the eq. (2) costs at reset and every T_G steps);
* ``once``: ``goal_assignment="once"`` (at reset only);
* ``zero``: ``goal_assignment="off"`` (goal j of a type to bead j of that type; the goals
  of the random pattern are drawn independently of the starts, so this is the paper's
  arbitrary assignment, its column "Zero", normalised to 1).

Path length = summed trap path length of all beads in cells (diagonal = √2),
``EpisodeMetrics.sum_of_costs``. The same seeds give the same starts and goal set in all
five settings. Normalised as the paper does (the "Zero" column is 1): per bead count,
``Σ_seeds L(setting) / Σ_seeds L(zero)`` over the seeds on which all five settings
succeeded (every bead arrived); the mean of the per-seed ratios is reported too.

Table IV (time of one goal assignment): ``OETTask._assign`` (eq. (2) cost matrix of every
active bead against every free goal of its type, then one Kuhn–Munkres solve) right after
``reset``, for 8 … 24 beads with 5 impurities, as ``benchmarks/env_throughput.py``'s
``bench_assignment`` (which this reuses for its 24-bead figure): the median of
``--repeats`` calls, per seed, then the median over seeds.

    python benchmarks/goal_assignment.py [--seeds 20] [--expert ecbs] [--workers 2]
        [--beads 8,10,12,14,16,18,20,22,24] [--json results.json] [--quick]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from _common import machine_info, split_counts

sys.path.insert(0, str(Path(__file__).parent))

import oet_gym
from oet_agents import evaluate

#: (column label, config overrides).
SETTINGS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("T_G=1", {"goal_assignment": "periodic", "assignment_period": 1}),
    ("T_G=4", {"goal_assignment": "periodic", "assignment_period": 4}),
    ("T_G=7", {"goal_assignment": "periodic", "assignment_period": 7}),
    ("once", {"goal_assignment": "once"}),
    ("zero", {"goal_assignment": "off"}),
)
#: The paper's Table III (normalised path length, %), for comparison in the output.
PAPER_III = {
    8: (64.72, 65.49, 66.35, 67.13),
    10: (63.42, 64.39, 65.45, 66.76),
    12: (61.70, 62.75, 63.97, 65.33),
    14: (58.49, 59.90, 62.31, 63.62),
    16: (55.72, 58.73, 60.16, 62.82),
    18: (53.13, 56.31, 58.12, 60.98),
    20: (51.21, 53.58, 56.34, 59.24),
    22: (48.74, 51.16, 54.46, 57.76),
    24: (45.82, 49.26, 52.69, 56.13),
}
#: The paper's Table IV (ms).
PAPER_IV = {8: 23, 12: 76, 16: 248, 20: 503, 24: 1673}


def machine() -> str:
    """CPU model, CPU count, versions and date."""
    m = machine_info()
    return f"{m['cpu']}, {m['nproc']} CPUs, Python {m['python']}, numpy {m['numpy']}, {m['date']}"


def table_iii(beads: list[int], seeds: int, expert: str, workers: int) -> list[dict[str, Any]]:
    """Path length per setting, normalised to ``zero``, per bead count."""
    labels = [label for label, _ in SETTINGS]
    print(
        f"Table III: normalised path length, expert {expert!r}, seeds 0..{seeds - 1}, default "
        "task on the kinematic backend; ours (paper) in %"
    )
    print(
        f"{'beads':>5s} {'counts':>11s} {'ok':>5s} "
        + " ".join(f"{label:>16s}" for label in labels[:-1])
        + f" {'zero':>5s} {'zero L':>7s} {'per-seed mean ratio (T_G=1..once)':>35s}"
    )
    rows = []
    for n in beads:
        counts = split_counts(n)
        lengths: dict[str, dict[int, float]] = {}
        success: dict[str, dict[int, bool]] = {}
        t0 = time.perf_counter()
        for label, overrides in SETTINGS:
            config = {"bead_counts": counts, "backend": "kinematic", **overrides}
            result = evaluate(expert, config, episodes=seeds, workers=workers, progress=False)
            lengths[label] = {r.seed: r.sum_of_costs for r in result.records}
            success[label] = {r.seed: r.success for r in result.records}
        wall = time.perf_counter() - t0
        ok = [s for s in range(seeds) if all(success[label][s] for label in labels)]
        zero = sum(lengths["zero"][s] for s in ok)
        norm = {label: sum(lengths[label][s] for s in ok) / zero for label in labels}
        per_seed = {
            label: float(np.mean([lengths[label][s] / lengths["zero"][s] for s in ok]))
            for label in labels
        }
        paper = PAPER_III.get(n)
        cells = [
            f"{100 * norm[label]:6.2f}" + (f" ({paper[k]:.2f})" if paper else " " * 8)
            for k, label in enumerate(labels[:-1])
        ]
        per = " ".join(f"{100 * per_seed[label]:.1f}" for label in labels[:-1])
        print(
            f"{n:5d} {counts!s:>11s} {len(ok):2d}/{seeds:<2d} "
            + " ".join(f"{c:>16s}" for c in cells)
            + f" {1:5d} {zero / len(ok):7.1f} {per:>35s}   [{wall:.0f} s]",
            flush=True,
        )
        rows.append(
            {
                "beads": n,
                "bead_counts": counts,
                "seeds_all_succeeded": ok,
                "successes": {label: sum(success[label].values()) for label in labels},
                "normalised": norm,
                "normalised_per_seed_mean": per_seed,
                "mean_length_zero": zero / len(ok),
                "lengths": {label: lengths[label] for label in labels},
                "wall_s": wall,
            }
        )
    return rows


def assignment_ms(counts: tuple[int, ...], seed: int, repeats: int, impurities: int) -> float:
    """Median ms of one ``OETTask._assign`` after ``reset(seed)`` (as ``bench_assignment``)."""
    env = oet_gym.parallel_env(
        backend="kinematic", bead_counts=counts, disturbances={"impurity_count": impurities}
    )
    env.reset(seed=seed)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        env.task._assign()
        times.append((time.perf_counter() - t0) * 1e3)
    env.close()
    return float(np.median(times))


def table_iv(beads: list[int], seeds: int, repeats: int) -> dict[str, Any]:
    """Time of one goal assignment against bead count."""
    from env_throughput import bench_assignment

    print(
        f"Table IV: one goal assignment (eq. (2) cost matrix + Kuhn–Munkres), 5 impurities, "
        f"median of {repeats} calls per seed, median over seeds 0..{seeds - 1}"
    )
    print(
        f"{'beads':>5s} {'counts':>11s} {'ours ms':>9s} {'min..max over seeds':>20s} "
        f"{'paper ms':>9s}"
    )
    rows = []
    for n in beads:
        counts = split_counts(n)
        per_seed = [assignment_ms(counts, s, repeats, 5) for s in range(seeds)]
        med = float(np.median(per_seed))
        paper = PAPER_IV.get(n)
        print(
            f"{n:5d} {counts!s:>11s} {med:9.3f} {min(per_seed):9.3f}..{max(per_seed):<9.3f} "
            f"{'' if paper is None else paper:>9}",
            flush=True,
        )
        rows.append({"beads": n, "bead_counts": counts, "median_ms": med, "per_seed_ms": per_seed})
    ref = bench_assignment(repeats)
    print(f"env_throughput.bench_assignment (24 beads, 8 per type, seed 0): {ref:.3f} ms")
    return {"rows": rows, "env_throughput_bench_assignment_ms": ref}


def main() -> None:
    """Run both tables."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, default=20, help="episodes per cell of Table III")
    parser.add_argument("--expert", default="ecbs", help="expert policy name (cbs, ecbs, pa)")
    parser.add_argument("--beads", default="8,10,12,14,16,18,20,22,24")
    parser.add_argument("--timing-beads", default="8,12,16,20,24")
    parser.add_argument("--timing-seeds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=200, help="calls per timing")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--tables", default="III,IV", help="which tables: III, IV or both")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--quick", action="store_true", help="a fast smoke run")
    args = parser.parse_args()
    beads = [int(b) for b in args.beads.split(",") if b]
    timing_beads = [int(b) for b in args.timing_beads.split(",") if b]
    if args.quick:
        beads, timing_beads = [8], [8, 24]
        args.seeds, args.timing_seeds, args.repeats = 3, 2, 20
    print(f"machine: {machine()}")
    out: dict[str, Any] = {"machine": machine(), "args": {**vars(args), "json": str(args.json)}}
    tables = args.tables.upper().split(",")
    if "III" in tables:
        out["table_iii"] = table_iii(beads, args.seeds, args.expert, args.workers)
    if "IV" in tables:
        out["table_iv"] = table_iv(timing_beads, args.timing_seeds, args.repeats)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1, default=str) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
