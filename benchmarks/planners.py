"""Planner benchmarks: our CBS / ECBS / PA on MovingAI classic MAPF and on the OET task.

Sections (issue 3):

a. Classic MAPF, 4-connected, MovingAI ``random-32-32-10`` (``tests/data/movingai``), the
   first 20 and 30 agents of ``random-32-32-10-random-1.scen``: our optimal CBS against
   pymapf 0.9's CBS (``benchmarks/_pymapf_reference.py``) in the same run, the two
   alternating, best of ``--repeats`` each; the sums of costs must be equal.
b. ECBS (w = 1.2) on the first 100 agents of the same scenario: time, SOC, SOC / lower
   bound (the lower bound ECBS proves, the sum of its focal low-level lower bounds).
c. The heterogeneous OET task: 20 beads (7 × ps10, 7 × ps15, 6 × ps20) on 32 × 32 with 5
   impurities, the planning problem of the snapshot after ``reset(seed)``
   (``MAPFProblem.from_snapshot``): median and p95 solve time of CBS, ECBS and PA, each
   with a 10 s limit and no fallback.
d. Solve time against bead count (5 … 30 beads, split as evenly as possible over the three
   types), ``--table-seeds`` instances each: the paper's Fig. 7(d) comparison.

Timing: wall clock (``time.perf_counter``) of one ``oet_agents.mapf.solve`` call (its
per-problem setup included) after the numba kernel is warm. The machine may be noisy, so
every instance is solved ``--repeats`` times and the fastest run is kept, except that a run
that hits the time limit is not repeated. A timed-out run enters the medians and
percentiles at its wall time (≥ the limit); a median printed with ``>`` is such a time, so
only a lower bound. Instances that are infeasible at reset (a goal covered by an impurity,
found by ``MAPFProblem.infeasibility`` without search) are skipped and counted; the seeds
run on until the wanted number of feasible instances is reached. Every plan is checked
with the independent validator (``validate_plan``) outside the timed region.

    python benchmarks/planners.py [--quick] [--json results.json]
        [--sections abcd] [--repeats 3] [--seeds 30] [--table-seeds 10]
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

from oet_agents.mapf import (
    MAPFProblem,
    load_map,
    load_scenario,
    solve,
    validate_plan,
)
from oet_agents.mapf._kernel import warm_up

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "movingai"
MAP = DATA / "random-32-32-10.map"
SCEN = DATA / "random-32-32-10-random-1.scen"
METHODS = ("cbs", "ecbs", "pa")


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    return machine_info()


def timed_solve(
    problem: MAPFProblem, method: str, time_limit_s: float, repeats: int, **kw: Any
) -> dict[str, Any]:
    """Best of ``repeats`` calls of ``solve`` (a run on a limit is not repeated)."""
    best: dict[str, Any] | None = None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        result = solve(problem, method, time_limit_s=time_limit_s, fallback=False, **kw)
        seconds = time.perf_counter() - t0
        if result.plan is not None:
            validate_plan(problem, result.plan)
        run = {
            "status": result.status,
            "seconds": seconds,
            "sum_of_costs": None if result.plan is None else float(result.sum_of_costs),
            "makespan": None if result.plan is None else int(result.makespan),
            "nodes_expanded": int(result.nodes_expanded),
            "lower_bound": None if result.lower_bound is None else float(result.lower_bound),
            "solver": result.solver,
        }
        if best is None or seconds < best["seconds"]:
            best = run
        if result.status in ("timeout", "node_limit"):
            break
    assert best is not None
    return best


# ---------------------------------------------------------------------- a, b: classic


def section_classic(agents: list[int], repeats: int, pymapf_limit: float) -> list[dict[str, Any]]:
    """Our CBS vs pymapf's CBS, alternating, best of ``repeats`` each."""
    grid = load_map(MAP)
    scenario = load_scenario(SCEN)
    scenario.check(grid)
    try:
        import pymapf
        from _pymapf_reference import solve_with_pymapf

        have_pymapf = f"pymapf {pymapf.__version__}"
    except ImportError as exc:
        have_pymapf = None
        print(
            f"  pymapf column skipped ({exc}); install it with "
            "`pip install -c constraints.txt pymapf==0.9.0`"
        )
    print(f"a. classic MAPF, 4-connected, {scenario.name}, CBS; best of {repeats} (alternating)")
    print(
        f"  {'agents':>6s} {'ours s':>9s} {'pymapf s':>9s} {'speed-up':>9s} {'SOC':>6s} "
        f"{'pymapf SOC':>10s} {'LB':>5s} {'ours nodes':>10s} {'pymapf nodes':>12s}"
    )
    rows = []
    for k in agents:
        starts, goals = scenario.instance(k)
        problem = MAPFProblem.classic(grid.free, starts, goals, connectivity=4, name=f"{k}")
        ours: list[dict[str, Any]] = []
        theirs: list[dict[str, Any]] = []
        for _ in range(repeats):
            ours.append(timed_solve(problem, "cbs", 300.0, 1))
            if have_pymapf:
                theirs.append(solve_with_pymapf(grid.free, starts, goals, pymapf_limit))
        best = min(ours, key=lambda r: r["seconds"])
        if best["status"] != "solved" or best["solver"] != "cbs":
            raise RuntimeError(f"our CBS did not solve {k} agents: {best}")
        row: dict[str, Any] = {
            "agents": k,
            "ours_seconds": best["seconds"],
            "ours_seconds_all": [r["seconds"] for r in ours],
            "ours_sum_of_costs": best["sum_of_costs"],
            "ours_nodes": best["nodes_expanded"],
            "pymapf": have_pymapf,
        }
        line = f"  {k:6d} {best['seconds']:9.4f}"
        if theirs:
            ref = min(theirs, key=lambda r: r["seconds"])
            if not ref["solved"]:
                line += f" {'timeout':>9s}"
            else:
                if ref["sum_of_costs"] != best["sum_of_costs"]:
                    raise AssertionError(
                        f"{k} agents: our CBS SOC {best['sum_of_costs']} != pymapf "
                        f"{ref['sum_of_costs']}"
                    )
                speedup = ref["seconds"] / best["seconds"]
                row.update(
                    pymapf_seconds=ref["seconds"],
                    pymapf_seconds_all=[r["seconds"] for r in theirs],
                    pymapf_sum_of_costs=ref["sum_of_costs"],
                    pymapf_expansions=ref["expansions"],
                    soc_lower_bound=ref["soc_lower_bound"],
                    speedup=speedup,
                )
                line += (
                    f" {ref['seconds']:9.3f} {speedup:8.1f}x {best['sum_of_costs']:6.0f} "
                    f"{ref['sum_of_costs']:10d} {ref['soc_lower_bound']:5d} "
                    f"{best['nodes_expanded']:10d} {ref['expansions']:12d}"
                )
        else:
            line += f" {'-':>9s} {'-':>9s} {best['sum_of_costs']:6.0f}"
        print(line, flush=True)
        rows.append(row)
    return rows


def section_ecbs(agents: int, repeats: int) -> dict[str, Any]:
    """ECBS w = 1.2 on the first ``agents`` agents of the scenario."""
    grid = load_map(MAP)
    scenario = load_scenario(SCEN)
    starts, goals = scenario.instance(agents)
    problem = MAPFProblem.classic(grid.free, starts, goals, connectivity=4)
    run = timed_solve(problem, "ecbs", 60.0, repeats, w=1.2)
    ratio = (
        run["sum_of_costs"] / run["lower_bound"]
        if run["sum_of_costs"] is not None and run["lower_bound"]
        else float("nan")
    )
    print(f"b. ECBS w=1.2, {agents} agents, {scenario.name}, 4-connected; best of {repeats}")
    print(
        f"  status {run['status']}, {run['seconds']:.3f} s, SOC {run['sum_of_costs']}, "
        f"lower bound {run['lower_bound']}, SOC / LB {ratio:.4f}, "
        f"high-level nodes {run['nodes_expanded']}",
        flush=True,
    )
    return {"agents": agents, **run, "soc_over_lower_bound": ratio}


# ---------------------------------------------------------------------- c, d: OET task


def oet_instances(counts: tuple[int, ...], wanted: int, impurities: int) -> dict[str, Any]:
    """The first ``wanted`` feasible reset instances (seeds 0, 1, …) of a bead count."""
    import oet_gym

    env = oet_gym.parallel_env(
        bead_counts=counts, backend="kinematic", disturbances={"impurity_count": impurities}
    )
    problems: list[tuple[int, MAPFProblem]] = []
    skipped: list[tuple[int, str]] = []
    seed = 0
    while len(problems) < wanted and seed < 20 * wanted + 20:
        _, infos = env.reset(seed=seed)
        snapshot = next(iter(infos.values()))["snapshot"]
        problem = MAPFProblem.from_snapshot(snapshot)
        why = problem.infeasibility()
        if why is None:
            problems.append((seed, problem))
        else:
            skipped.append((seed, why))
        seed += 1
    env.close()
    return {"problems": problems, "skipped": skipped}


def stats(runs: list[dict[str, Any]], limit: float) -> dict[str, Any]:
    """Median / p95 / timeouts of a list of runs."""
    seconds = np.array([r["seconds"] for r in runs])
    timeouts = sum(r["status"] in ("timeout", "node_limit") for r in runs)
    solved = sum(r["status"] == "solved" for r in runs)
    median = float(np.median(seconds))
    return {
        "n": len(runs),
        "solved": solved,
        "timeouts": timeouts,
        "other": len(runs) - solved - timeouts,
        "median_s": median,
        "p95_s": float(np.percentile(seconds, 95)),
        "max_s": float(seconds.max()),
        "median_is_timeout": bool(median >= limit),
        "soc_mean_solved": float(np.mean([r["sum_of_costs"] for r in runs if r["sum_of_costs"]]))
        if solved
        else None,
    }


def fmt_time(seconds: float, limit: float) -> str:
    """Seconds, or milliseconds under 1 s, with ``>`` for a time at the limit."""
    if seconds >= limit:
        return f">{limit:g} s"
    return f"{seconds * 1e3:.1f} ms" if seconds < 1 else f"{seconds:.2f} s"


def section_task(seeds: int, repeats: int, limit: float) -> dict[str, Any]:
    """Section c: CBS / ECBS / PA on the default heterogeneous task."""
    counts = (7, 7, 6)
    inst = oet_instances(counts, seeds, impurities=5)
    problems = inst["problems"]
    print(
        f"c. OET task, beads {counts} on 32x32, 5 impurities, {len(problems)} feasible reset "
        f"instances (seeds {problems[0][0]}..{problems[-1][0]}; skipped as infeasible at reset: "
        f"{[s for s, _ in inst['skipped']]}), limit {limit:g} s, no fallback, best of {repeats}"
    )
    runs: dict[str, list[dict[str, Any]]] = {m: [] for m in METHODS}
    for seed, problem in problems:
        for method in METHODS:
            run = timed_solve(problem, method, limit, repeats, w=1.2)
            runs[method].append({"seed": seed, **run})
    out: dict[str, Any] = {
        "bead_counts": counts,
        "impurities": 5,
        "skipped": inst["skipped"],
        "time_limit_s": limit,
    }
    optimum = {r["seed"]: r["sum_of_costs"] for r in runs["cbs"] if r["status"] == "solved"}
    print(
        f"  {'solver':6s} {'median':>10s} {'p95':>10s} {'max':>10s} {'solved':>7s} "
        f"{'timeouts':>8s} {'SOC / CBS optimum (mean)':>25s}"
    )
    for method in METHODS:
        s = stats(runs[method], limit)
        ratios = [
            r["sum_of_costs"] / optimum[r["seed"]]
            for r in runs[method]
            if r["seed"] in optimum and r["sum_of_costs"] is not None
        ]
        s["soc_over_cbs_mean"] = float(np.mean(ratios)) if ratios else None
        out[method] = {**s, "runs": runs[method]}
        median, p95 = fmt_time(s["median_s"], limit), fmt_time(s["p95_s"], limit)
        print(
            f"  {method:6s} {median:>10s} {p95:>10s} {fmt_time(s['max_s'], limit):>10s}"
            f" {s['solved']:4d}/{s['n']:<2d} {s['timeouts']:8d}"
            f" {s['soc_over_cbs_mean'] or float('nan'):25.4f}",
            flush=True,
        )
    return out


def section_table(
    bead_counts: list[int], seeds: int, repeats: int, limit: float
) -> list[dict[str, Any]]:
    """Section d: median solve time against bead count (Fig. 7(d))."""
    from oet_gym.config import make_config

    print(
        f"d. solve time vs bead count, 5 impurities, {seeds} feasible reset instances per count, "
        f"limit {limit:g} s, no fallback, best of {repeats}; cells: median (p95) [timeouts]"
    )
    print(f"  {'beads':>5s} {'counts':>12s} " + " ".join(f"{m:>26s}" for m in METHODS))
    rows = []
    for n in bead_counts:
        counts = split_counts(n)
        try:
            make_config(bead_counts=counts, disturbances={"impurity_count": 5})
        except ValueError as exc:
            print(f"  {n:5d} {counts!s:>12s} rejected by the config: {exc}")
            rows.append({"beads": n, "bead_counts": counts, "rejected": str(exc)})
            continue
        inst = oet_instances(counts, seeds, impurities=5)
        row: dict[str, Any] = {
            "beads": n,
            "bead_counts": counts,
            "seeds": [s for s, _ in inst["problems"]],
            "skipped": inst["skipped"],
        }
        cells = []
        for method in METHODS:
            runs = [
                {"seed": seed, **timed_solve(problem, method, limit, repeats, w=1.2)}
                for seed, problem in inst["problems"]
            ]
            s = stats(runs, limit)
            row[method] = {**s, "runs": runs}
            cells.append(
                f"{fmt_time(s['median_s'], limit)} ({fmt_time(s['p95_s'], limit)}) "
                f"[{s['timeouts']}]"
            )
        note = f"  (skipped infeasible: {len(inst['skipped'])})" if inst["skipped"] else ""
        print(
            f"  {n:5d} {counts!s:>12s} " + " ".join(f"{c:>26s}" for c in cells) + note,
            flush=True,
        )
        rows.append(row)
    return rows


def main() -> None:
    """Run the sections and print the tables."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="a fast smoke run")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--sections", default="abcd", help="which sections to run")
    parser.add_argument("--repeats", type=int, default=3, help="runs per instance; best kept")
    parser.add_argument("--seeds", type=int, default=30, help="instances of section c (>= 20)")
    parser.add_argument("--table-seeds", type=int, default=10, help="instances per row of d")
    parser.add_argument("--time-limit", type=float, default=10.0, help="limit of c and d, s")
    parser.add_argument("--pymapf-time-limit", type=float, default=300.0)
    args = parser.parse_args()
    agents = [20, 30]
    ecbs_agents = 100
    table_counts = [5, 10, 15, 20, 25, 30]
    if args.quick:
        agents, args.repeats, args.seeds, args.table_seeds = [20], 1, 3, 2
        table_counts, args.time_limit, args.pymapf_time_limit = [5, 10], 2.0, 30.0

    info = machine()
    print(
        f"machine: {info['cpu']}, {info['nproc']} CPUs, Python {info['python']}, numpy "
        f"{info['numpy']}, numba {info['numba']}, {info['date']}"
    )
    t0 = time.perf_counter()
    warm_up()
    print(f"numba kernel warm-up: {time.perf_counter() - t0:.2f} s (not in any timing)")
    results: dict[str, Any] = {"machine": info, "args": vars(args) | {"json": str(args.json)}}
    if "a" in args.sections:
        results["classic_cbs"] = section_classic(agents, args.repeats, args.pymapf_time_limit)
    if "b" in args.sections:
        results["classic_ecbs"] = section_ecbs(ecbs_agents, args.repeats)
    if "c" in args.sections:
        results["task"] = section_task(args.seeds, args.repeats, args.time_limit)
    if "d" in args.sections:
        results["table"] = section_table(
            table_counts, args.table_seeds, args.repeats, args.time_limit
        )
    print(f"total {time.perf_counter() - t0:.0f} s")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1, default=str) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
