"""Frozen, validated configuration of an OET task.

Every config is a frozen dataclass validated at construction: a bad value raises
``ValueError`` naming the field, the value and the allowed range. Build configs from plain
mappings with :func:`make_config` (unknown keys are errors, never ignored), and vary them
with :func:`dataclasses.replace`. Derived quantities are properties, never stored fields.

Units: µm, s, pN (so a viscosity in Pa·s is numerically pN·s/µm²).
"""

from __future__ import annotations

import dataclasses
import math
import os
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

__all__ = [
    "BOLTZMANN_PN_UM",
    "BeadType",
    "DisturbanceConfig",
    "OETConfig",
    "PhysicsConfig",
    "RewardConfig",
    "default_bead_types",
    "make_config",
]

#: Boltzmann constant in pN·µm/K.
BOLTZMANN_PN_UM = 1.380649e-5
#: Standard gravity in m/s².
_G = 9.80665
#: Vacuum permittivity in F/m.
_EPS0 = 8.8541878128e-12


def _fail(name: str, value: Any, allowed: str) -> typing.NoReturn:
    raise ValueError(f"{name}={value!r} is invalid: allowed {allowed}")


def _check_number(
    name: str,
    value: Any,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    integer: bool = False,
) -> None:
    """Check that ``value`` is a finite number in the given range, else raise ValueError."""
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    left = "(" if lo_open or lo is None else "["
    right = ")" if hi_open or hi is None else "]"
    rng = f"{left}{lo_s}, {hi_s}{right}"
    kind = "an integer" if integer else "a finite number"
    if isinstance(value, bool) or not isinstance(value, int | float):
        _fail(name, value, f"{kind} in {rng}")
    if integer and not isinstance(value, int):
        _fail(name, value, f"{kind} in {rng}")
    if not math.isfinite(value):
        _fail(name, value, f"{kind} in {rng}")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        _fail(name, value, f"{kind} in {rng}")
    if hi is not None and (value > hi or (hi_open and value == hi)):
        _fail(name, value, f"{kind} in {rng}")


def _check_range_pair(name: str, value: Any, lo: float, hi: float | None = None) -> None:
    if not isinstance(value, tuple) or len(value) != 2:
        _fail(name, value, "a pair (low, high)")
    _check_number(f"{name}[0]", value[0], lo, hi)
    _check_number(f"{name}[1]", value[1], lo, hi)
    if value[0] > value[1]:
        _fail(name, value, "low <= high")


@dataclass(frozen=True)
class BeadType:
    """A kind of bead (microtarget).

    Attributes:
        name: Identifier used in agent ids (``f"{name}_{j}"``); letters, digits, ``-``.
        diameter_um: Bead diameter in µm.
        re_k: Real part of the Clausius–Mossotti factor at the drive frequency (negative
            DEP, -0.5 < Re[K] < 0, for polystyrene in a medium of a few mS/m).
        density_kg_m3: Bead density (polystyrene 1050 kg/m³).
        force_scale: Multiplies the size-scaled trap force of this type (1 = polystyrene;
            cells or other materials differ).
    """

    name: str
    diameter_um: float
    re_k: float = -0.45
    density_kg_m3: float = 1050.0
    force_scale: float = 1.0

    def __post_init__(self) -> None:
        if (
            not isinstance(self.name, str)
            or not self.name
            or not all(ch.isalnum() or ch == "-" for ch in self.name)
        ):
            _fail("bead_types.name", self.name, "a non-empty string of letters, digits and '-'")
        _check_number(f"bead_types[{self.name}].diameter_um", self.diameter_um, 1.0, 200.0)
        _check_number(f"bead_types[{self.name}].re_k", self.re_k, -0.5, 1.0)
        _check_number(f"bead_types[{self.name}].density_kg_m3", self.density_kg_m3, 100.0, 20000.0)
        _check_number(
            f"bead_types[{self.name}].force_scale", self.force_scale, 0.0, 100.0, lo_open=True
        )

    @property
    def radius_um(self) -> float:
        """Bead radius in µm."""
        return self.diameter_um / 2.0


def default_bead_types() -> tuple[BeadType, ...]:
    """The paper's three polystyrene bead types: 10, 15 and 20 µm (``ps10``, ``ps15``, ``ps20``)."""
    return (BeadType("ps10", 10.0), BeadType("ps15", 15.0), BeadType("ps20", 20.0))


@dataclass(frozen=True)
class PhysicsConfig:
    """Physical parameters of the simulated OET chip; sources in ``docs/physics.md``.

    Attributes:
        viscosity: Medium viscosity η in pN·s/µm² (= Pa·s); water at 25 °C.
        temperature_k: Temperature for Brownian motion.
        medium_density_kg_m3: Medium density, for the beads' net weight.
        medium_rel_permittivity: Relative permittivity ε_r of the medium.
        wall_factor: Near-wall drag correction f_wall (Goldman–Cox–Brenner), γ = 6πηr·f_wall.
        trap_force_ref_pn: Maximum horizontal trap force F_h,max of a bead of radius
            ``trap_force_ref_radius_um``.
        trap_force_ref_radius_um: Reference radius for ``trap_force_ref_pn``.
        trap_force_exponent: n in F_h,max(r) = F_ref·(r/r_ref)^n.
        trap_saturation_um: ρ_sat: the own-trap force is F_h,max·tanh(ρ/ρ_sat).
        ring_gap_um: Gap between the bead's edge and the ring's inner lit edge when the
            bead is centred: r_in = r_bead + ring_gap_um.
        ring_width_um: Width of the lit annulus: r_out = r_in + ring_width_um.
        vertical_force_ratio: F_z,max / F_h,max (vertical DEP peak at a lit edge).
        vertical_force_width_um: λ_z, width of the vertical-force peak at a lit edge.
        escape_force_pn: A bead escapes when vertical DEP minus its weight exceeds this.
        foreign_ring_width_um: λ_f, range over which a foreign ring's lit annulus pushes a
            bead away once the bead's edge overlaps its outer edge.
        field_strength_v_per_m: Effective field E_eff of the bead–bead dipole repulsion.
        debris_light_force_pn: Peak repulsion of debris by lit annuli.
        substep_s: Integration time step (a divisor of the control period is best).
    """

    viscosity: float = 8.9e-4
    temperature_k: float = 298.15
    medium_density_kg_m3: float = 997.0
    medium_rel_permittivity: float = 78.0
    wall_factor: float = 2.0
    trap_force_ref_pn: float = 30.0
    trap_force_ref_radius_um: float = 10.0
    trap_force_exponent: float = 2.0
    trap_saturation_um: float = 2.0
    ring_gap_um: float = 4.0
    ring_width_um: float = 6.0
    vertical_force_ratio: float = 1.5
    vertical_force_width_um: float = 1.0
    escape_force_pn: float = 10.0
    foreign_ring_width_um: float = 2.0
    field_strength_v_per_m: float = 2.0e4
    debris_light_force_pn: float = 0.5
    substep_s: float = 0.025

    def __post_init__(self) -> None:
        c = "physics"
        _check_number(f"{c}.viscosity", self.viscosity, 1e-5, 1.0)
        _check_number(f"{c}.temperature_k", self.temperature_k, 200.0, 400.0)
        _check_number(f"{c}.medium_density_kg_m3", self.medium_density_kg_m3, 100.0, 20000.0)
        _check_number(f"{c}.medium_rel_permittivity", self.medium_rel_permittivity, 1.0, 200.0)
        _check_number(f"{c}.wall_factor", self.wall_factor, 1.0, 10.0)
        _check_number(f"{c}.trap_force_ref_pn", self.trap_force_ref_pn, 0.0, 1e4, lo_open=True)
        _check_number(
            f"{c}.trap_force_ref_radius_um", self.trap_force_ref_radius_um, 0.0, 1e3, lo_open=True
        )
        _check_number(f"{c}.trap_force_exponent", self.trap_force_exponent, 0.0, 4.0)
        _check_number(f"{c}.trap_saturation_um", self.trap_saturation_um, 0.0, 50.0, lo_open=True)
        _check_number(f"{c}.ring_gap_um", self.ring_gap_um, 0.0, 100.0, lo_open=True)
        _check_number(f"{c}.ring_width_um", self.ring_width_um, 0.0, 100.0, lo_open=True)
        _check_number(f"{c}.vertical_force_ratio", self.vertical_force_ratio, 0.0, 100.0)
        _check_number(
            f"{c}.vertical_force_width_um", self.vertical_force_width_um, 0.0, 50.0, lo_open=True
        )
        _check_number(f"{c}.escape_force_pn", self.escape_force_pn, 0.0, 1e4, lo_open=True)
        _check_number(
            f"{c}.foreign_ring_width_um", self.foreign_ring_width_um, 0.0, 50.0, lo_open=True
        )
        _check_number(f"{c}.field_strength_v_per_m", self.field_strength_v_per_m, 0.0, 1e7)
        _check_number(f"{c}.debris_light_force_pn", self.debris_light_force_pn, 0.0, 1e3)
        _check_number(f"{c}.substep_s", self.substep_s, 0.0, 1.0, lo_open=True)
        if self.trap_saturation_um >= self.ring_gap_um:
            _fail(
                f"{c}.trap_saturation_um",
                self.trap_saturation_um,
                f"less than physics.ring_gap_um={self.ring_gap_um} (the force must saturate "
                "before the bead reaches the lit edge)",
            )

    @property
    def kT(self) -> float:
        """Thermal energy k_B·T in pN·µm."""
        return BOLTZMANN_PN_UM * self.temperature_k

    @property
    def medium_permittivity(self) -> float:
        """Absolute medium permittivity ε_m in F/m."""
        return _EPS0 * self.medium_rel_permittivity

    def drag(self, radius_um: float) -> float:
        """Drag coefficient γ = 6πηr·f_wall in pN·s/µm."""
        return 6.0 * math.pi * self.viscosity * radius_um * self.wall_factor

    def diffusion(self, radius_um: float) -> float:
        """Stokes–Einstein diffusion coefficient D = k_BT/γ in µm²/s."""
        return self.kT / self.drag(radius_um)

    def net_weight(self, bead: BeadType) -> float:
        """Weight minus buoyancy of a bead in pN."""
        volume_m3 = 4.0 / 3.0 * math.pi * (bead.radius_um * 1e-6) ** 3
        return (bead.density_kg_m3 - self.medium_density_kg_m3) * volume_m3 * _G * 1e12

    def trap_force(self, bead: BeadType) -> float:
        """Maximum horizontal trap force F_h,max of a bead type in pN."""
        ratio = bead.radius_um / self.trap_force_ref_radius_um
        return bead.force_scale * self.trap_force_ref_pn * ratio**self.trap_force_exponent

    def escape_speed(self, bead: BeadType) -> float:
        """Trap speed above which the bead is left behind: F_h,max/γ in µm/s."""
        return self.trap_force(bead) / self.drag(bead.radius_um)

    def ring_inner_radius(self, bead: BeadType) -> float:
        """Inner radius of the bead's ring electrode in µm."""
        return bead.radius_um + self.ring_gap_um

    def ring_outer_radius(self, bead: BeadType) -> float:
        """Outer radius of the bead's ring electrode in µm."""
        return bead.radius_um + self.ring_gap_um + self.ring_width_um

    def dipole_coefficient(self, a: BeadType, b: BeadType) -> float:
        """C in F = C·r_a³·r_b³/d⁴ (pN, µm): 12π ε_m Re[K_a] Re[K_b] E_eff².

        In SI this is N/m², which is numerically pN/µm².
        """
        return (
            12.0
            * math.pi
            * self.medium_permittivity
            * a.re_k
            * b.re_k
            * self.field_strength_v_per_m**2
        )


@dataclass(frozen=True)
class DisturbanceConfig:
    """Disturbances of the liquid environment.

    Attributes:
        impurity_count: Number of free debris discs (impurities).
        impurity_radius_um: (min, max) radius of the impurities.
        impurity_drift_um_s: (min, max) drift speed of the impurities.
        brownian: Brownian motion of beads and impurities on/off.
        position_noise_um: Standard deviation of the bead's offset from its trap in the
            kinematic backend (0 = ideal following).
    """

    impurity_count: int = 0
    impurity_radius_um: tuple[float, float] = (1.0, 5.0)
    impurity_drift_um_s: tuple[float, float] = (0.5, 5.0)
    brownian: bool = True
    position_noise_um: float = 0.0

    def __post_init__(self) -> None:
        _check_number("disturbances.impurity_count", self.impurity_count, 0, 500, integer=True)
        _check_range_pair("disturbances.impurity_radius_um", self.impurity_radius_um, 0.1, 50.0)
        _check_range_pair("disturbances.impurity_drift_um_s", self.impurity_drift_um_s, 0.0, 100.0)
        if not isinstance(self.brownian, bool):
            _fail("disturbances.brownian", self.brownian, "True or False")
        _check_number("disturbances.position_noise_um", self.position_noise_um, 0.0, 5.0)


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the shaped per-agent reward.

    ``r = -step_cost + progress * (d_before - d_after) / cell + arrival * arrived
    + failure * failed``, with ``d`` the Euclidean trap–goal distance.

    Attributes:
        step_cost: Paid every step by every active agent.
        progress: Reward per cell of distance gained towards the assigned goal.
        arrival: Bonus on reaching a goal.
        failure: Added on escape or collision (negative).
    """

    step_cost: float = 0.01
    progress: float = 0.1
    arrival: float = 1.0
    failure: float = -1.0

    def __post_init__(self) -> None:
        _check_number("rewards.step_cost", self.step_cost, -100.0, 100.0)
        _check_number("rewards.progress", self.progress, -100.0, 100.0)
        _check_number("rewards.arrival", self.arrival, -1000.0, 1000.0)
        _check_number("rewards.failure", self.failure, -1000.0, 1000.0)


SafeDistanceSpec = Literal["calibrated", "geometric"] | tuple[tuple[float, ...], ...]
GoalAssignment = Literal["periodic", "once", "off"]
BackendName = Literal["physics", "kinematic"]


@dataclass(frozen=True)
class OETConfig:
    """The complete configuration of an OET task.

    Attributes:
        bead_types: The bead types (default: ``ps10``, ``ps15``, ``ps20``).
        bead_counts: Number of beads of each type, in the order of ``bead_types``.
        grid_shape: ``(rows, cols)`` of the grid.
        cell_um: Side of one grid cell in µm.
        control_period_s: Duration of one env step (one move of every trap).
        physics: Physical parameters (used by the physics backend and calibration).
        disturbances: Impurities and noise.
        safe_distances: ``"calibrated"`` (the shipped table, see
            :func:`oet_gym.calibrate_safe_distances`), ``"geometric"`` (ring-geometry
            estimate) or an explicit symmetric table in µm, indexed like ``bead_types``.
        goal_assignment: ``"periodic"`` (Kuhn–Munkres every ``assignment_period`` steps),
            ``"once"`` (at reset only) or ``"off"`` (goal j of a type to bead j).
        assignment_period: T_G, steps between goal assignments.
        detour_discount: γ of eq. (2): weight of the w-th bead on the straight line is γ^w.
        obstacle_weight: λ of eq. (2): weight of detours around impurities and obstacles.
        rewards: Reward weights.
        max_steps: Step limit (truncation).
        backend: ``"physics"`` (overdamped beads in ring traps) or ``"kinematic"``.
        pattern: Goal pattern: ``"random"``, a name from :mod:`oet_gym.patterns`
            (``ring``, ``crossing``, ``pinwheel``, ``lobule``, ``vascular``) or the path of a
            ``.json`` / ``.png`` pattern file (relative to the working directory; see
            ``docs/patterns.md``). Named patterns check the bead counts, files are read and
            validated when the config is built. ``crossing`` and JSON files with ``starts``
            fix the starts too.
        starts_um: Explicit start positions ``((x, y), ...)`` in µm, one per bead in agent
            order (type by type), or None for random starts (or the pattern's starts).
        goals_um: Explicit goal positions, like ``starts_um``; overrides ``pattern``.
        obstacle_cells: Static blocked cells ``((row, col), ...)``.
        arrival_tolerance_um: A bead has arrived when its trap is on the goal cell and the
            bead is within this distance of the goal.
    """

    bead_types: tuple[BeadType, ...] = field(default_factory=default_bead_types)
    bead_counts: tuple[int, ...] = (6, 6, 6)
    grid_shape: tuple[int, int] = (32, 32)
    cell_um: float = 10.0
    control_period_s: float = 0.5
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    disturbances: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    safe_distances: SafeDistanceSpec = "calibrated"
    goal_assignment: GoalAssignment = "periodic"
    assignment_period: int = 4
    detour_discount: float = 0.5
    obstacle_weight: float = 1.0
    rewards: RewardConfig = field(default_factory=RewardConfig)
    max_steps: int = 200
    backend: BackendName = "physics"
    pattern: str = "random"
    starts_um: tuple[tuple[float, float], ...] | None = None
    goals_um: tuple[tuple[float, float], ...] | None = None
    obstacle_cells: tuple[tuple[int, int], ...] = ()
    arrival_tolerance_um: float = 5.0

    def __post_init__(self) -> None:  # noqa: C901 - one check per field
        if not isinstance(self.bead_types, tuple) or not self.bead_types:
            _fail("bead_types", self.bead_types, "a non-empty tuple of BeadType")
        for b in self.bead_types:
            if not isinstance(b, BeadType):
                _fail("bead_types", b, "BeadType instances")
        names = [b.name for b in self.bead_types]
        if len(set(names)) != len(names):
            _fail("bead_types", names, "unique type names")
        if not isinstance(self.bead_counts, tuple) or len(self.bead_counts) != len(self.bead_types):
            _fail(
                "bead_counts",
                self.bead_counts,
                f"a tuple of {len(self.bead_types)} counts (one per bead type)",
            )
        for name, n in zip(names, self.bead_counts, strict=True):
            _check_number(f"bead_counts[{name}]", n, 0, 200, integer=True)
        if sum(self.bead_counts) < 1:
            _fail("bead_counts", self.bead_counts, "at least one bead in total")
        if not isinstance(self.grid_shape, tuple) or len(self.grid_shape) != 2:
            _fail("grid_shape", self.grid_shape, "a pair (rows, cols)")
        _check_number("grid_shape[0]", self.grid_shape[0], 4, 512, integer=True)
        _check_number("grid_shape[1]", self.grid_shape[1], 4, 512, integer=True)
        _check_number("cell_um", self.cell_um, 1.0, 1000.0)
        _check_number("control_period_s", self.control_period_s, 0.01, 60.0)
        if not isinstance(self.physics, PhysicsConfig):
            _fail("physics", self.physics, "a PhysicsConfig")
        if not isinstance(self.disturbances, DisturbanceConfig):
            _fail("disturbances", self.disturbances, "a DisturbanceConfig")
        if not isinstance(self.rewards, RewardConfig):
            _fail("rewards", self.rewards, "a RewardConfig")
        self._check_safe_distances()
        if self.goal_assignment not in typing.get_args(GoalAssignment):
            _fail("goal_assignment", self.goal_assignment, "'periodic', 'once' or 'off'")
        _check_number("assignment_period", self.assignment_period, 1, 10_000, integer=True)
        _check_number("detour_discount", self.detour_discount, 0.0, 1.0)
        _check_number("obstacle_weight", self.obstacle_weight, 0.0, 100.0)
        _check_number("max_steps", self.max_steps, 1, 1_000_000, integer=True)
        if self.backend not in typing.get_args(BackendName):
            _fail("backend", self.backend, "'physics' or 'kinematic'")
        from oet_gym.patterns import PATTERNS, is_pattern_file

        if isinstance(self.pattern, os.PathLike):
            object.__setattr__(self, "pattern", os.fspath(self.pattern))
        if not isinstance(self.pattern, str) or not (
            self.pattern in PATTERNS or is_pattern_file(self.pattern)
        ):
            _fail("pattern", self.pattern, f"one of {sorted(PATTERNS)} or a .json/.png file path")
        self._check_positions("starts_um", self.starts_um)
        self._check_positions("goals_um", self.goals_um)
        rows, cols = self.grid_shape
        if not isinstance(self.obstacle_cells, tuple):
            _fail("obstacle_cells", self.obstacle_cells, "a tuple of (row, col) cells")
        for i, cell in enumerate(self.obstacle_cells):
            if (
                not isinstance(cell, tuple)
                or len(cell) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) for v in cell)
                or not (0 <= cell[0] < rows and 0 <= cell[1] < cols)
            ):
                _fail(
                    f"obstacle_cells[{i}]",
                    cell,
                    f"a (row, col) of ints inside the {rows}x{cols} grid",
                )
        _check_number("arrival_tolerance_um", self.arrival_tolerance_um, 0.0, 1000.0, lo_open=True)
        self._check_capacity()
        from oet_gym.patterns import check_pattern

        check_pattern(self)  # a named pattern's counts; a file read and validated

    def _check_safe_distances(self) -> None:
        spec = self.safe_distances
        if isinstance(spec, str):
            if spec not in ("calibrated", "geometric"):
                _fail("safe_distances", spec, "'calibrated', 'geometric' or an n×n table in µm")
            return
        n = len(self.bead_types)
        if (
            not isinstance(spec, tuple)
            or len(spec) != n
            or any(not isinstance(row, tuple) or len(row) != n for row in spec)
        ):
            _fail("safe_distances", spec, f"a symmetric {n}×{n} tuple of tuples in µm")
        for i in range(n):
            for j in range(n):
                _check_number(f"safe_distances[{i}][{j}]", spec[i][j], 0.0, 1e4, lo_open=True)
                if spec[i][j] != spec[j][i]:
                    _fail(
                        f"safe_distances[{i}][{j}]",
                        spec[i][j],
                        f"equal to safe_distances[{j}][{i}]={spec[j][i]} (symmetric)",
                    )

    def _check_positions(self, name: str, value: Any) -> None:
        if value is None:
            return
        w, h = self.workspace_um
        if not isinstance(value, tuple) or len(value) != self.n_beads:
            _fail(name, value, f"a tuple of {self.n_beads} (x, y) positions in µm, one per bead")
        for i, p in enumerate(value):
            if not isinstance(p, tuple) or len(p) != 2:
                _fail(f"{name}[{i}]", p, "an (x, y) pair in µm")
            _check_number(f"{name}[{i}].x", p[0], 0.0, w, lo_open=True, hi_open=True)
            _check_number(f"{name}[{i}].y", p[1], 0.0, h, lo_open=True, hi_open=True)

    def _check_capacity(self) -> None:
        """Reject configs whose beads cannot fit at their safe distances (area estimate)."""
        for bead, n in zip(self.bead_types, self.bead_counts, strict=True):
            for side, cells in zip(self.workspace_um[::-1], self.grid_shape, strict=True):
                centres = [(k + 0.5) * self.cell_um for k in range(cells)]
                if n and not any(bead.radius_um <= c <= side - bead.radius_um for c in centres):
                    _fail(
                        f"bead_types[{bead.name}].diameter_um",
                        bead.diameter_um,
                        f"a bead whose centre fits on a cell centre at least its radius from the "
                        f"walls of the {self.workspace_um[0]:g}×{self.workspace_um[1]:g} µm "
                        "workspace",
                    )
        # Random close packing of discs covers ≈ 0.55 of the plane; discs of diameter r_s.
        from oet_gym.safe_distance import resolve_safe_distances

        table = resolve_safe_distances(self)
        area = sum(n * math.pi * (table[i][i] / 2.0) ** 2 for i, n in enumerate(self.bead_counts))
        w, h = self.workspace_um
        if area > 0.55 * w * h:
            _fail(
                "bead_counts",
                self.bead_counts,
                f"counts whose safe-distance discs fit the {w:g}×{h:g} µm workspace "
                f"(they need {area:.0f} µm² > 0.55 × {w * h:.0f} µm²)",
            )

    @property
    def n_beads(self) -> int:
        """Total number of beads."""
        return sum(self.bead_counts)

    @property
    def n_types(self) -> int:
        """Number of bead types."""
        return len(self.bead_types)

    @property
    def workspace_um(self) -> tuple[float, float]:
        """Workspace size ``(width, height)`` in µm."""
        return (self.grid_shape[1] * self.cell_um, self.grid_shape[0] * self.cell_um)

    @property
    def type_names(self) -> tuple[str, ...]:
        """Names of the bead types, in order."""
        return tuple(b.name for b in self.bead_types)

    @property
    def agent_types(self) -> tuple[int, ...]:
        """Type index of every bead, in agent order (all of type 0, then type 1, ...)."""
        return tuple(t for t, n in enumerate(self.bead_counts) for _ in range(n))

    @property
    def agent_ids(self) -> tuple[str, ...]:
        """Agent ids ``f"{type_name}_{j}"`` in agent order."""
        return tuple(
            f"{b.name}_{j}"
            for b, n in zip(self.bead_types, self.bead_counts, strict=True)
            for j in range(n)
        )

    @property
    def substeps(self) -> int:
        """Physics substeps per control period."""
        return max(1, round(self.control_period_s / self.physics.substep_s))

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly dict that :func:`make_config` turns back into this config."""
        return _to_plain(self)


def _to_plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple):
        return [_to_plain(v) for v in value]
    return value


_NESTED = {"physics": PhysicsConfig, "disturbances": DisturbanceConfig, "rewards": RewardConfig}


def _build(cls: type, data: Mapping[str, Any], where: str) -> Any:
    if isinstance(data, cls):
        return data
    if not isinstance(data, Mapping):
        _fail(where, data, f"a mapping of {cls.__name__} fields")
    fields = dataclasses.fields(cls)
    names = {f.name for f in fields}
    unknown = sorted(set(data) - names, key=repr)
    if unknown:
        raise ValueError(f"unknown {where} key(s) {unknown}: allowed keys are {sorted(names)}")
    required = [
        f.name
        for f in fields
        if f.default is dataclasses.MISSING
        and f.default_factory is dataclasses.MISSING
        and f.name not in data
    ]
    if required:
        raise ValueError(f"{where} is missing the required key(s) {required}")
    return cls(**{k: _tuplify(v) for k, v in data.items()})


def _tuplify(value: Any) -> Any:
    if isinstance(value, list | tuple):
        return tuple(_tuplify(v) for v in value)
    return value


def make_config(config: OETConfig | Mapping[str, Any] | None = None, **overrides: Any) -> OETConfig:
    """Build a validated :class:`OETConfig` from a config, a mapping and/or keyword overrides.

    Nested sections (``physics``, ``disturbances``, ``rewards``) may be given as mappings;
    a mapping given for a section replaces only the keys it names. Bead types may be given
    as mappings of :class:`BeadType` fields. Lists become tuples.

    Raises:
        ValueError: on an unknown key or an invalid value (the message names the field).
    """
    base = OETConfig() if config is None or isinstance(config, Mapping) else config
    if config is not None and not isinstance(config, OETConfig | Mapping):
        _fail("config", config, "an OETConfig, a mapping or None")
    data: dict[str, Any] = dict(config) if isinstance(config, Mapping) else {}
    for key, value in overrides.items():
        if key in _NESTED and isinstance(value, Mapping) and isinstance(data.get(key), Mapping):
            value = {**data[key], **value}  # a section given twice: later keys win, others stay
        data[key] = value
    names = {f.name for f in dataclasses.fields(OETConfig)}
    unknown = sorted(set(data) - names, key=repr)
    if unknown:
        raise ValueError(f"unknown config key(s) {unknown}: allowed keys are {sorted(names)}")
    changes: dict[str, Any] = {}
    for key, value in data.items():
        if key in _NESTED:
            if isinstance(value, Mapping):
                current = dataclasses.asdict(getattr(base, key))
                current.update(value)
                value = _build(_NESTED[key], current, key)
            elif not isinstance(value, _NESTED[key]):
                _fail(key, value, f"a {_NESTED[key].__name__} or a mapping of its fields")
        elif key == "bead_types":
            if not isinstance(value, Sequence) or isinstance(value, str):
                _fail("bead_types", value, "a sequence of BeadType or mappings")
            value = tuple(_build(BeadType, b, "bead_types[]") for b in value)
        else:
            value = _tuplify(value)
        changes[key] = value
    return dataclasses.replace(base, **changes)
