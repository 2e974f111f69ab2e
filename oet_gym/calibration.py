"""Interaction-safe distances r_s[i][j] from the paper's Fig. 2 experiment, in simulation.

For every pair of bead types the experiment holds one trapped bead still and brings a
second trap towards it, very slowly, until a bead escapes (vertical DEP above its weight by
``escape_force_pn``, Sec. II-B of the seed paper). At that boundary moment it records the
trap–trap distance (V-V) and the escaped bead's distance from its own trap centre (M-V):

- *with particle* (Fig. 2(a)): the approaching trap carries a bead of the other type;
  either bead may escape. This gives the symmetric table r_s the task uses.
- *without particle* (Fig. 2(b)): the approaching ring is empty; ``without_particle[e][b]``
  is the V-V distance of an empty ring of type ``e``'s geometry against a trapped bead of
  type ``b`` (the paper's label "e-b").

Each configuration is repeated over seeds (different Brownian noise, approach direction and
start offset); the table is the minimum over seeds (``reduction="min"``) or mean − 2σ. The
approach is coarse (``coarse_speed_um_s``) far from the pair and slow
(``approach_speed_um_s``) from ``slow_margin_um`` before the lit edges would touch the
other bead. Run it with ``python -m oet_gym.calibration --out DIR`` or ``oet calibrate``;
``docs/physics.md`` holds the procedure and the shipped table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shlex
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from oet_gym.config import OETConfig
from oet_gym.safe_distance import pair_key
from oet_gym.sim.forces import effective_escape_speed
from oet_gym.sim.world import World

__all__ = [
    "CalibrationSample",
    "SafeDistanceCalibration",
    "calibrate_safe_distances",
    "format_table",
    "main",
    "plot_calibration",
    "run",
]

Reduction = Literal["min", "mean-2sd"]
_METHOD = (
    "simulated Fig. 2 experiment (oet_gym.calibration.calibrate_safe_distances): one trapped "
    "bead held still, a second trap (with a bead of the other type, or empty) brought towards "
    "it until a bead escapes by the vertical-DEP criterion; V-V = trap-trap distance at that "
    "moment; table = {reduction} over seeds"
)


@dataclass(frozen=True)
class CalibrationSample:
    """One approach run.

    Attributes:
        seed: Index of the repetition.
        vv_um: Trap–trap (V-V) distance at the escape, µm (nan when nothing escaped).
        mv_um: Escaped bead's distance from its own trap centre (M-V), µm.
        escaped: ``"held"`` or ``"moving"`` (which bead escaped), or ``""``.
        escaped_type: Type name of the escaped bead, or ``""``.
        vertical_force_pn: Vertical DEP force on the escaped bead at that moment, pN.
        angle_rad: Direction from the held trap to the approaching one.
        time_s: Simulated time of the escape.
    """

    seed: int
    vv_um: float
    mv_um: float
    escaped: str
    escaped_type: str
    vertical_force_pn: float
    angle_rad: float
    time_s: float

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly dict (floats rounded to 1e-4)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = (None if math.isnan(v) else round(v, 4)) if isinstance(v, float) else v
        return out


@dataclass(frozen=True, eq=False)
class SafeDistanceCalibration:
    """Result of :func:`calibrate_safe_distances`.

    Attributes:
        type_names: Bead type names, the order of the tables.
        table: ``(n, n)`` symmetric V-V safe distance with particle, µm (the task's r_s).
        without_particle: ``(n, n)`` V-V distance with the second ring empty, µm; row =
            the empty ring's type, column = the trapped bead's type.
        with_samples: Samples per unordered pair, keyed by :func:`pair_key`.
        without_samples: Samples per ordered pair, keyed ``(empty_type, bead_type)``.
        reduction: How samples became a table entry (``"min"`` or ``"mean-2sd"``).
        parameters: The experiment's parameters (speeds, margins, seeds, substep).
        physics: The physics config as a dict.
        elapsed_s: Wall time of the calibration (not saved, so that the record is
            reproducible byte for byte).
    """

    type_names: tuple[str, ...]
    table: np.ndarray
    without_particle: np.ndarray
    with_samples: Mapping[str, tuple[CalibrationSample, ...]]
    without_samples: Mapping[tuple[str, str], tuple[CalibrationSample, ...]]
    reduction: Reduction
    parameters: Mapping[str, Any]
    physics: Mapping[str, Any]
    elapsed_s: float = field(default=0.0)

    def to_dict(self, command: str = "") -> dict[str, Any]:
        """The JSON record that :func:`oet_gym.safe_distance.resolve_safe_distances` reads."""
        names = self.type_names
        n = len(names)
        safe = {
            pair_key(names[i], names[j]): round(float(self.table[i, j]), 3)
            for i in range(n)
            for j in range(i, n)
        }
        without = {
            names[e]: {names[b]: round(float(self.without_particle[e, b]), 3) for b in range(n)}
            for e in range(n)
        }
        mv_with = {k: _round(_mean([s.mv_um for s in v])) for k, v in self.with_samples.items()}
        mv_without: dict[str, dict[str, float | None]] = {}
        for (e, b), v in self.without_samples.items():
            mv_without.setdefault(e, {})[b] = _round(_mean([s.mv_um for s in v]))
        samples_without: dict[str, dict[str, list[dict[str, Any]]]] = {}
        for (e, b), v in self.without_samples.items():
            samples_without.setdefault(e, {})[b] = [s.to_dict() for s in v]
        return {
            "method": _METHOD.format(reduction=self.reduction),
            "command": command,
            "reduction": self.reduction,
            "type_names": list(names),
            "safe_distances_um": safe,
            "without_particle_um": without,
            "without_particle_order": "without_particle_um[empty ring's type][trapped bead's type]",
            "mv_distance_um": {"with_particle": mv_with, "without_particle": mv_without},
            "samples": {
                "with_particle": {
                    k: [s.to_dict() for s in v] for k, v in self.with_samples.items()
                },
                "without_particle": samples_without,
            },
            "parameters": dict(self.parameters),
            "physics": dict(self.physics),
        }

    def save(self, path: str | Path, command: str) -> Path:
        """Write :meth:`to_dict` as JSON to ``path`` (parent folders created); return it."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(
            json.dumps(self.to_dict(command), indent=2, ensure_ascii=False) + "\n", "utf-8"
        )
        return path


def _mean(values: Sequence[float]) -> float:
    good = [v for v in values if not math.isnan(v)]
    return float(np.mean(good)) if good else math.nan


def _round(v: float) -> float | None:
    return None if math.isnan(v) else round(v, 4)


def _reduce(values: Sequence[float], reduction: Reduction) -> float:
    good = np.array([v for v in values if not math.isnan(v)])
    if good.size == 0:
        return math.nan
    if reduction == "min":
        return float(good.min())
    return float(good.mean() - 2.0 * good.std(ddof=1)) if good.size > 1 else float(good[0])


@dataclass(frozen=True)
class _Approach:
    """Geometry and schedule of one kind of approach run."""

    held_type: int
    moving_type: int
    moving_has_bead: bool
    contact_um: float


def _approach_once(
    config: OETConfig,
    spec: _Approach,
    rng: np.random.Generator,
    *,
    seed: int,
    approach_speed: float,
    coarse_speed: float,
    start_margin: float,
    slow_margin: float,
) -> CalibrationSample:
    ph = config.physics
    w, h = config.workspace_um
    centre = np.array([w / 2.0, h / 2.0])
    angle = float(rng.uniform(0.0, 2.0 * math.pi))
    jitter = float(rng.uniform(0.0, 1.0))
    unit = np.array([math.cos(angle), math.sin(angle)])
    d_start = spec.contact_um + start_margin + jitter
    d_slow = spec.contact_um + slow_margin
    dt = ph.substep_s
    coarse = np.arange(d_start, d_slow, -coarse_speed * dt)[1:]
    slow = np.arange(d_slow, 0.0, -approach_speed * dt)
    dist = np.concatenate([coarse, slow])
    moving = centre[None, :] + dist[:, None] * unit[None, :]
    path = np.stack([np.broadcast_to(centre, moving.shape), moving], axis=1)
    start = centre + d_start * unit
    if spec.moving_has_bead:
        beads = np.array([centre, start])
        bead_types = np.array([spec.held_type, spec.moving_type])
        owner = np.array([0, 1])
    else:
        beads = np.array([centre])
        bead_types = np.array([spec.held_type])
        owner = np.array([0, -1])
    world = World(
        ph,
        config.bead_types,
        config.workspace_um,
        beads,
        bead_types,
        ring_positions=np.array([centre, start]),
        ring_type_index=np.array([spec.held_type, spec.moving_type]),
        ring_owner=owner,
        brownian=config.disturbances.brownian,
    )
    result = world.run(path, rng, stop_on_escape=True)
    if not result.escapes:
        return CalibrationSample(seed, math.nan, math.nan, "", "", math.nan, angle, world.time_s)
    esc = max(
        result.escapes,
        key=lambda e: (
            e.vertical_force_pn - ph.net_weight(config.bead_types[int(bead_types[e.bead])])
        ),
    )
    rings = esc.ring_positions
    vv = float(np.linalg.norm(rings[0] - rings[1]))
    escaped_type = config.bead_types[int(bead_types[esc.bead])].name
    return CalibrationSample(
        seed=seed,
        vv_um=vv,
        mv_um=esc.offset_um,
        escaped="held" if esc.bead == 0 else "moving",
        escaped_type=escaped_type,
        vertical_force_pn=esc.vertical_force_pn,
        angle_rad=angle,
        time_s=esc.time_s,
    )


def calibrate_safe_distances(
    config: OETConfig | None = None,
    *,
    seeds: int = 5,
    approach_speed_um_s: float = 1.0,
    coarse_speed_um_s: float = 10.0,
    start_margin_um: float = 30.0,
    slow_margin_um: float | None = None,
    reduction: Reduction = "min",
    seed: int = 0,
) -> SafeDistanceCalibration:
    """Run the Fig. 2 experiment for every pair of ``config.bead_types``.

    Args:
        config: Physics, bead types, disturbances (Brownian on/off) and workspace; default
            ``OETConfig(safe_distances="geometric")`` (the config's own table is not used).
        seeds: Repetitions per configuration.
        approach_speed_um_s: Speed of the final approach (the paper: "nearly 0").
        coarse_speed_um_s: Speed far from the pair (must stay well below escape speeds).
        start_margin_um: Start this far beyond the distance where a lit edge meets a bead.
        slow_margin_um: Switch to the slow approach this far beyond that distance (default
            4·λ_f + 3·λ_z + 2 µm = 13 µm; beyond it only the weak dipole force acts).
        reduction: ``"min"`` over seeds (default, conservative) or ``"mean-2sd"``.
        seed: Base seed; run ``s`` of a configuration uses
            ``np.random.default_rng([seed, variant, i, j, s])``.

    Returns:
        The :class:`SafeDistanceCalibration`.

    Raises:
        ValueError: on a parameter out of range (the message names it).
    """
    if config is None:
        config = OETConfig(safe_distances="geometric")
    if not isinstance(config, OETConfig):
        raise ValueError(f"config must be an OETConfig or None, got {type(config).__name__}")
    ph = config.physics
    if slow_margin_um is None:
        slow_margin_um = 4.0 * ph.foreign_ring_width_um + 3.0 * ph.vertical_force_width_um + 2.0
    v_esc = min(effective_escape_speed(ph, b) for b in config.bead_types)
    _check("seeds", seeds, 1, 1000, integer=True)
    _check("approach_speed_um_s", approach_speed_um_s, 1e-3, 0.5 * v_esc)
    _check("coarse_speed_um_s", coarse_speed_um_s, approach_speed_um_s, 0.5 * v_esc)
    _check("slow_margin_um", slow_margin_um, 0.0, 1e3)
    _check("start_margin_um", start_margin_um, slow_margin_um, 1e3)
    if reduction not in ("min", "mean-2sd"):
        raise ValueError(f"reduction={reduction!r} is invalid: allowed 'min' or 'mean-2sd'")
    types = config.bead_types
    names = config.type_names
    n = len(types)
    outer = [ph.ring_outer_radius(b) for b in types]
    radius = [b.radius_um for b in types]
    reach = max(outer) + max(radius) + start_margin_um + 1.0 + max(outer)
    w, h = config.workspace_um
    if reach > min(w, h) / 2.0:
        raise ValueError(
            f"start_margin_um={start_margin_um:g} is invalid: the approach needs a workspace "
            f"half-side of {reach:.0f} µm, the config has {min(w, h) / 2:.0f} µm"
        )
    kwargs = {
        "approach_speed": approach_speed_um_s,
        "coarse_speed": coarse_speed_um_s,
        "start_margin": start_margin_um,
        "slow_margin": slow_margin_um,
    }
    t0 = time.perf_counter()
    table = np.full((n, n), math.nan)
    with_samples: dict[str, tuple[CalibrationSample, ...]] = {}
    for i in range(n):
        for j in range(i, n):
            spec = _Approach(i, j, True, max(outer[j] + radius[i], outer[i] + radius[j]))
            runs = tuple(
                _approach_once(
                    config, spec, np.random.default_rng([seed, 0, i, j, s]), seed=s, **kwargs
                )
                for s in range(seeds)
            )
            with_samples[pair_key(names[i], names[j])] = runs
            table[i, j] = table[j, i] = _reduce([r.vv_um for r in runs], reduction)
    without = np.full((n, n), math.nan)
    without_samples: dict[tuple[str, str], tuple[CalibrationSample, ...]] = {}
    for e in range(n):
        for b in range(n):
            spec = _Approach(b, e, False, outer[e] + radius[b])
            runs = tuple(
                _approach_once(
                    config, spec, np.random.default_rng([seed, 1, e, b, s]), seed=s, **kwargs
                )
                for s in range(seeds)
            )
            without_samples[(names[e], names[b])] = runs
            without[e, b] = _reduce([r.vv_um for r in runs], reduction)
    table.setflags(write=False)
    without.setflags(write=False)
    parameters = {
        "seeds": seeds,
        "seed": seed,
        "approach_speed_um_s": approach_speed_um_s,
        "coarse_speed_um_s": coarse_speed_um_s,
        "start_margin_um": start_margin_um,
        "slow_margin_um": slow_margin_um,
        "substep_s": ph.substep_s,
        "brownian": config.disturbances.brownian,
        "bead_types": [dataclasses.asdict(b) for b in types],
        "held": "with particle: the trap of the lower-index type is held, the other approaches; "
        "without particle: the trapped bead is held, the empty ring approaches",
    }
    return SafeDistanceCalibration(
        type_names=names,
        table=table,
        without_particle=without,
        with_samples=with_samples,
        without_samples=without_samples,
        reduction=reduction,
        parameters=parameters,
        physics=dataclasses.asdict(ph),
        elapsed_s=time.perf_counter() - t0,
    )


def _check(name: str, value: Any, lo: float, hi: float, *, integer: bool = False) -> None:
    ok = isinstance(value, int) if integer else isinstance(value, int | float)
    if isinstance(value, bool) or not ok or not (lo <= value <= hi):
        kind = "an integer" if integer else "a number"
        raise ValueError(f"{name}={value!r} is invalid: allowed {kind} in [{lo:g}, {hi:g}]")


def format_table(result: SafeDistanceCalibration) -> str:
    """The with- and without-particle V-V tables as aligned text."""
    names = result.type_names
    width = max(8, *(len(s) for s in names)) + 2

    def block(title: str, table: np.ndarray) -> list[str]:
        lines = [title, " " * width + "".join(f"{s:>{width}}" for s in names)]
        for i, a in enumerate(names):
            lines.append(
                f"{a:<{width}}" + "".join(f"{table[i, j]:>{width}.2f}" for j in range(len(names)))
            )
        return lines

    lines = block(
        f"r_s: V-V distance with particle, µm ({result.reduction} over seeds)", result.table
    )
    lines.append("")
    lines += block(
        "V-V distance without particle, µm (row: empty ring's type, column: bead's type)",
        result.without_particle,
    )
    return "\n".join(lines)


def plot_calibration(result: SafeDistanceCalibration, path: str | Path) -> Path:
    """Save a Fig. 2(c)-style plot: V-V and M-V distances per type pair, with and without particle.

    Raises:
        ImportError: when matplotlib is missing (with the install hint).
    """
    try:
        from matplotlib.figure import Figure
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("plot_calibration needs matplotlib: pip install 'oet-gym[plot]'") from exc
    names = result.type_names
    n = len(names)
    short = [s.removeprefix("ps") for s in names]
    pairs = [(i, j) for i in range(n) for j in range(i, n)]
    fig = Figure(figsize=(max(6.0, 1.4 * len(pairs) + 2.0), 4.2), layout="constrained")
    axes = fig.subplots(1, 2)
    series = [
        (
            "with particle",
            "C0",
            "o",
            lambda i, j: result.with_samples[pair_key(names[i], names[j])],
        ),
        (
            "without particle (left ring empty)",
            "C1",
            "^",
            lambda i, j: result.without_samples[(names[i], names[j])],
        ),
        (
            "without particle (right ring empty)",
            "C2",
            "v",
            lambda i, j: result.without_samples[(names[j], names[i])],
        ),
    ]
    for ax, attr, label in (
        (axes[0], "vv_um", "V-V distance (µm)"),
        (axes[1], "mv_um", "M-V distance (µm)"),
    ):
        for k, (name, colour, marker, get) in enumerate(series):
            xs, means, sds = [], [], []
            for p, (i, j) in enumerate(pairs):
                if k == 2 and i == j:
                    continue
                vals = np.array([getattr(s, attr) for s in get(i, j)], dtype=float)
                vals = vals[~np.isnan(vals)]
                x = p + (k - 1) * 0.25
                ax.scatter(
                    np.full(vals.size, x), vals, s=10, color=colour, alpha=0.5, marker=marker
                )
                if vals.size:
                    xs.append(x)
                    means.append(vals.mean())
                    sds.append(vals.std())
            ax.errorbar(
                xs,
                means,
                yerr=sds,
                fmt=marker,
                color=colour,
                capsize=3,
                label=name,
                ms=6,
                mfc="none",
            )
        ax.set_xticks(range(len(pairs)), [f"{short[i]}-{short[j]}" for i, j in pairs])
        ax.set_xlabel("bead pair (left-right, µm)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper left")
    fig.suptitle(
        f"Simulated Fig. 2(c): boundary moment of escape ({result.parameters.get('seeds')} seeds)"
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path


def run(
    out_dir: str | Path,
    *,
    config: OETConfig | None = None,
    seeds: int = 5,
    approach_speed_um_s: float = 1.0,
    command: str | None = None,
    plot: bool = True,
    plot_path: str | Path | None = None,
    quiet: bool = False,
    **kwargs: Any,
) -> SafeDistanceCalibration:
    """Calibrate, write ``out_dir/safe_distances.json`` (+ the plot) and print the table.

    Args:
        out_dir: Output folder (created).
        config: As for :func:`calibrate_safe_distances`.
        seeds: Repetitions per configuration.
        approach_speed_um_s: Final approach speed.
        command: Recorded in the JSON (default: this process's command line).
        plot: Also save the Fig. 2(c)-style plot.
        plot_path: Where to save it (default ``out_dir/safe_distances.png``).
        quiet: Do not print.
        **kwargs: Further :func:`calibrate_safe_distances` arguments.

    Returns:
        The calibration.
    """
    out = Path(out_dir)
    result = calibrate_safe_distances(
        config, seeds=seeds, approach_speed_um_s=approach_speed_um_s, **kwargs
    )
    if command is None:
        command = shlex.join([Path(sys.executable).name, *sys.argv])
    json_path = result.save(out / "safe_distances.json", command)
    written = [json_path]
    if plot:
        written.append(plot_calibration(result, plot_path or out / "safe_distances.png"))
    if not quiet:
        print(format_table(result))
        print(
            f"\n{len(result.with_samples) + len(result.without_samples)} configurations × {seeds} "
            f"seeds in {result.elapsed_s:.1f} s; wrote {', '.join(str(p) for p in written)}"
        )
    return result


def main(argv: Sequence[str] | None = None, prog: str = "python -m oet_gym.calibration") -> int:
    """Command line: ``python -m oet_gym.calibration --out DIR [--seeds N] ...``."""
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", default="oet-out/calibration", help="output folder (safe_distances.json, .png)"
    )
    parser.add_argument(
        "--seeds", type=int, default=5, help="repetitions per configuration (default 5)"
    )
    parser.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    parser.add_argument(
        "--approach-speed", type=float, default=1.0, help="final approach speed, µm/s (default 1)"
    )
    parser.add_argument(
        "--reduction", choices=("min", "mean-2sd"), default="min", help="table over seeds"
    )
    parser.add_argument("--plot", default=None, help="plot path (default OUT/safe_distances.png)")
    parser.add_argument("--no-plot", action="store_true", help="do not draw the plot")
    parser.add_argument(
        "--config", default=None, help="JSON file of OETConfig fields (physics, bead_types, ...)"
    )
    args = parser.parse_args(argv)
    argv_list = list(sys.argv[1:] if argv is None else argv)
    config = None
    if args.config:
        from oet_gym.config import make_config

        data = json.loads(Path(args.config).read_text("utf-8"))
        data["safe_distances"] = "geometric"
        config = make_config(OETConfig(safe_distances="geometric"), **data)
    run(
        args.out,
        config=config,
        seeds=args.seeds,
        seed=args.seed,
        approach_speed_um_s=args.approach_speed,
        reduction=args.reduction,
        command=shlex.join(["python", "-m", "oet_gym.calibration", *argv_list]),
        plot=not args.no_plot,
        plot_path=args.plot,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
