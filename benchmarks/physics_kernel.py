"""Physics backend: time of one control period, numpy reference vs numba kernel.

20 trapped beads (7 × ps10, 7 × ps15, 6 × ps20) at random cells of the default 32 × 32
workspace that keep every pair at least its calibrated safe distance apart, plus 10
drifting impurities; every period all traps move one diagonal cell (zig-zag: +1, +1 then
-1, -1), beads that escape are released. Times ``SimBackend.step`` (20 substeps) per period
with ``time.perf_counter``; both engines run the same scene and seed in the same process,
after a warm-up (the kernel's first call compiles or loads its numba cache), in interleaved
blocks so that a noisy machine slows both alike. Prints the median (and 10 / 90 %
quantiles) per engine and the speed-up.

    python benchmarks/physics_kernel.py [--periods 400] [--block 50] [--seed 0]
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from oet_gym.backends.sim import SimBackend
from oet_gym.config import DisturbanceConfig, OETConfig
from oet_gym.safe_distance import resolve_safe_distances


def feasible_cells(cfg: OETConfig, rng: np.random.Generator) -> np.ndarray:
    """Random cell centres (µm), all pairs at least their safe distance apart.

    Cells leave one free row and column at the far side so that the zig-zag move fits.
    """
    table = resolve_safe_distances(cfg)
    types = np.array(cfg.agent_types)
    rows, cols = cfg.grid_shape
    while True:
        placed: list[np.ndarray] = []
        for t in types:
            for _ in range(1000):
                cell = rng.integers(0, [cols - 1, rows - 1])
                p = (cell + 0.5) * cfg.cell_um
                ok = all(np.linalg.norm(p - q) >= table[t, types[k]] for k, q in enumerate(placed))
                if ok:
                    placed.append(p)
                    break
        if len(placed) == len(types):
            return np.array(placed)


def make_backend(cfg: OETConfig, engine: str, seed: int) -> tuple[SimBackend, np.random.Generator]:
    backend = SimBackend(cfg, engine=engine)
    rng = np.random.default_rng(seed)
    backend.reset(feasible_cells(cfg, np.random.default_rng(seed)), np.array(cfg.agent_types), rng)
    return backend, rng


def time_periods(backend: SimBackend, rng: np.random.Generator, count: int) -> list[float]:
    """Per-period wall times (s) of ``count`` zig-zag diagonal moves."""
    out = []
    for _ in range(count):
        state = backend.state()
        sign = 1.0 if round(state.time_s / backend.config.control_period_s) % 2 == 0 else -1.0
        targets = state.trap_positions + sign * backend.config.cell_um
        t0 = time.perf_counter()
        state = backend.step(targets, rng)
        out.append(time.perf_counter() - t0)
        lost = np.flatnonzero(~state.trapped & state.trap_on)
        if lost.size:
            backend.release(lost)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=400, help="timed periods per engine")
    parser.add_argument("--block", type=int, default=50, help="periods per interleaved block")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    cfg = OETConfig(bead_counts=(7, 7, 6), disturbances=DisturbanceConfig(impurity_count=10))

    t0 = time.perf_counter()
    time_periods(*make_backend(cfg, "numba", args.seed), 1)
    first = time.perf_counter() - t0

    engines = ("numpy", "numba")
    runs = {e: make_backend(cfg, e, args.seed) for e in engines}
    times: dict[str, list[float]] = {e: [] for e in engines}
    for e in engines:
        time_periods(*runs[e], 10)  # warm-up
    while len(times["numba"]) < args.periods:
        for e in engines:
            times[e] += time_periods(*runs[e], args.block)
    escaped = {e: int((~runs[e][0].state().trapped).sum()) for e in engines}

    print(f"{platform.processor() or platform.machine()}, {platform.python_version()}")
    print(
        f"{cfg.n_beads} beads + {cfg.disturbances.impurity_count} impurities, "
        f"{cfg.substeps} substeps per period, {len(times['numba'])} periods per engine"
    )
    print(f"first kernel call (compile or cache load + one period): {first:.2f} s")
    for e in engines:
        t = np.array(times[e]) * 1e3
        q10, q50, q90 = np.quantile(t, [0.1, 0.5, 0.9])
        print(
            f"{e:6s} median {q50:.3f} ms per period (10 %: {q10:.3f}, 90 %: {q90:.3f}), "
            f"{escaped[e]} beads escaped"
        )
    speedup = np.median(times["numpy"]) / np.median(times["numba"])
    print(f"speed-up {speedup:.1f}×")


if __name__ == "__main__":
    main()
