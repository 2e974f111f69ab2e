"""Pure-numpy force model of beads, debris and ring electrodes (stateless, no I/O).

Every function here is a vectorised kernel over all bodies × all rings (or all bead pairs)
that :class:`oet_gym.sim.world.World` calls once per substep, plus the scalar closed forms
that the tests and ``docs/physics.md`` use as hand-computed expectations.

Conventions: µm, s, pN. Inside the kernels a 2-D vector ``(x, y)`` is the complex number
``x + 1j*y`` (one array op instead of two per component; ``abs`` is the Euclidean norm).
Bodies are the beads (first) and the debris discs; rings are the projected ring electrodes
(each owned by at most one bead).

The model, with the equations and their sources, is in ``docs/physics.md``:

- own trap: F = F_h,max·tanh(ρ/ρ_sat) towards the ring centre (saturated spring, the
  parameter sheet's simpler form);
- every lit edge lifts a bead with F_z = F_z,max·exp(−(g/λ_z)²), g the gap between the
  bead's edge and the edge (0 once they overlap);
- foreign rings push a bead out of their lit annulus with F_h,max·s(−g/λ_f), s a smooth
  ramp from 0 (edge touching the light) to 1 (λ_f into it);
- like-DEP dipoles repel with C·r_i³·r_k³/d⁴ (Hwang, Kim, Park, J. Phys. Chem. B 2008);
- debris feel the same annulus push with ``debris_light_force_pn``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from oet_gym.config import BeadType, PhysicsConfig

__all__ = [
    "RingGeometry",
    "TypeConstants",
    "dipole_forces",
    "effective_escape_speed",
    "escape_offset_um",
    "push_ramp",
    "ring_geometry",
    "ring_push",
    "steady_lag_um",
    "trap_force_magnitude",
    "trap_secant_stiffness",
    "type_constants",
    "vertical_force_terms",
]

#: Distances below this (µm) count as zero when a direction is needed.
_TINY_UM = 1e-12


@dataclass(frozen=True, eq=False)
class TypeConstants:
    """Per-bead-type constants derived from a :class:`PhysicsConfig` (arrays of shape (n,)).

    Attributes:
        radius: Bead radius r in µm.
        drag: γ = 6πηr·f_wall in pN·s/µm.
        diffusion: D = k_BT/γ in µm²/s.
        trap_force: F_h,max in pN.
        vertical_force: F_z,max = ``vertical_force_ratio``·F_h,max in pN.
        net_weight: Weight minus buoyancy in pN.
        ring_inner: Inner radius r_in of the type's ring in µm.
        ring_outer: Outer radius r_out of the type's ring in µm.
        dipole: ``(n, n)`` C_ab·r_a³·r_b³ in pN·µm⁴ (force = this / d⁴).
    """

    radius: np.ndarray
    drag: np.ndarray
    diffusion: np.ndarray
    trap_force: np.ndarray
    vertical_force: np.ndarray
    net_weight: np.ndarray
    ring_inner: np.ndarray
    ring_outer: np.ndarray
    dipole: np.ndarray

    @property
    def ring_mid(self) -> np.ndarray:
        """Mid-line radius of the lit annulus, where a ring's push changes side (µm)."""
        return 0.5 * (self.ring_inner + self.ring_outer)


def type_constants(physics: PhysicsConfig, bead_types: Sequence[BeadType]) -> TypeConstants:
    """Precompute the :class:`TypeConstants` of ``bead_types`` under ``physics``."""
    if not bead_types:
        raise ValueError("bead_types must name at least one BeadType")
    r = np.array([b.radius_um for b in bead_types])
    f_h = np.array([physics.trap_force(b) for b in bead_types])
    dipole = np.array(
        [
            [physics.dipole_coefficient(a, b) * a.radius_um**3 * b.radius_um**3 for b in bead_types]
            for a in bead_types
        ]
    )
    consts = TypeConstants(
        radius=r,
        drag=np.array([physics.drag(x) for x in r]),
        diffusion=np.array([physics.diffusion(x) for x in r]),
        trap_force=f_h,
        vertical_force=physics.vertical_force_ratio * f_h,
        net_weight=np.array([physics.net_weight(b) for b in bead_types]),
        ring_inner=np.array([physics.ring_inner_radius(b) for b in bead_types]),
        ring_outer=np.array([physics.ring_outer_radius(b) for b in bead_types]),
        dipole=dipole,
    )
    for name in (
        "radius",
        "drag",
        "diffusion",
        "trap_force",
        "vertical_force",
        "net_weight",
        "ring_inner",
        "ring_outer",
        "dipole",
    ):
        getattr(consts, name).setflags(write=False)
    return consts


# --------------------------------------------------------------------------- scalar closed forms


def trap_force_magnitude(
    offset_um: float | np.ndarray, f_max: float, saturation_um: float
) -> float | np.ndarray:
    """Own-trap restoring force F_h,max·tanh(ρ/ρ_sat) in pN at offset ρ from the ring centre."""
    return f_max * np.tanh(np.asarray(offset_um) / saturation_um)


def steady_lag_um(speed_um_s: float, f_max: float, drag: float, saturation_um: float) -> float:
    """Offset ρ at which a bead follows a trap moving at constant speed: F(ρ) = γ·v.

    ρ = ρ_sat·artanh(γv/F_h,max); ``inf`` when γv ≥ F_h,max (the bead is left behind).
    """
    ratio = drag * speed_um_s / f_max
    if ratio >= 1.0:
        return math.inf
    return saturation_um * math.atanh(ratio)


def escape_offset_um(physics: PhysicsConfig, bead: BeadType) -> float:
    """Offset from its own trap centre at which a lone trapped bead escapes, µm.

    The vertical force of the own ring's inner edge, F_z,max·exp(−((ρ_e − ρ)/λ_z)²) with
    ρ_e = ``ring_gap_um``, exceeds weight + ``escape_force_pn`` at
    ρ = ρ_e − λ_z·√ln(F_z,max / (W + F_esc)); when F_z,max is too small for that, the bead
    escapes only on leaving its ring: its centre crosses the annulus mid-line,
    ρ = r + ρ_e + w/2.
    """
    f_z = physics.vertical_force_ratio * physics.trap_force(bead)
    need = physics.net_weight(bead) + physics.escape_force_pn
    if f_z > need:
        return physics.ring_gap_um - physics.vertical_force_width_um * math.sqrt(
            math.log(f_z / need)
        )
    return bead.radius_um + physics.ring_gap_um + 0.5 * physics.ring_width_um


def effective_escape_speed(physics: PhysicsConfig, bead: BeadType) -> float:
    """Trap speed above which a lone bead escapes, µm/s: F(ρ_esc)/γ (≤ ``escape_speed``)."""
    rho = escape_offset_um(physics, bead)
    f = physics.trap_force(bead) * math.tanh(rho / physics.trap_saturation_um)
    return f / physics.drag(bead.radius_um)


# --------------------------------------------------------------------------- vectorised kernels


def trap_secant_stiffness(
    offset_um: np.ndarray, f_max: np.ndarray, saturation_um: float
) -> np.ndarray:
    """Secant stiffness k = F(ρ)/ρ of the own trap (pN/µm); tends to F_h,max/ρ_sat at 0.

    Used by the semi-implicit step x' = (x + dt/γ·(k·c' + F)) / (1 + dt·k/γ), which is
    unconditionally stable and reproduces the exact steady lag F(ρ) = γ·v.
    """
    rho = np.maximum(offset_um, 1e-9)
    return f_max * np.tanh(rho * (1.0 / saturation_um)) / rho


@dataclass(frozen=True, eq=False)
class RingGeometry:
    """Body × ring geometry of one instant (arrays of shape (M, R)).

    Attributes:
        delta: Complex vector from ring centre to body centre, µm.
        dist: Its length, µm.
        gap: Gap between the body's edge and the nearest lit edge of the ring (the inner
            edge while the body's centre is inside the annulus' mid-line, else the outer
            edge), µm; negative when they overlap.
    """

    delta: np.ndarray
    dist: np.ndarray
    gap: np.ndarray


def ring_geometry(
    body_pos: np.ndarray,
    ring_pos: np.ndarray,
    inner_gap: np.ndarray,
    outer_reach: np.ndarray,
) -> RingGeometry:
    """The :class:`RingGeometry` of bodies (complex ``(M,)``) and rings (complex ``(R,)``).

    The gap to the nearer edge is max(r_in − r − d, d − r − r_out): the first term is the
    larger exactly when d < ½(r_in + r_out).

    Args:
        body_pos: Body centres.
        ring_pos: Ring centres.
        inner_gap: ``(M, R)`` r_in,j − r_m (gap to the inner edge of a body at the centre).
        outer_reach: ``(M, R)`` r_m + r_out,j (centre distance of touching the outer edge).
    """
    delta = body_pos[:, None] - ring_pos[None, :]
    dist = np.abs(delta)
    gap = np.maximum(inner_gap - dist, dist - outer_reach)
    return RingGeometry(delta=delta, dist=dist, gap=gap)


def push_ramp(overlap_um: np.ndarray, width_um: float) -> np.ndarray:
    """Smooth ramp of a ring's push: 0 until the body's edge overlaps the lit edge, 1 after λ_f.

    s(u) = 3u² − 2u³ with u = clip(o/λ_f, 0, 1), o the overlap (−gap).
    """
    u = np.maximum(np.asarray(overlap_um) * (1.0 / width_um), 0.0)
    np.minimum(u, 1.0, out=u)
    return u * u * (3.0 - 2.0 * u)


def ring_push(
    geom: RingGeometry, strength: np.ndarray, width_um: float, ring_mid: np.ndarray
) -> np.ndarray:
    """Horizontal push of lit annuli on bodies, complex ``(M,)`` pN.

    F = F_p·s(−g/λ_f) (:func:`push_ramp`) away from the annulus (outwards outside its
    mid-line, towards the centre inside), summed over rings: nothing while the body's edge
    is clear of the light, F_p once it is λ_f into it (the electrokinetic interference of
    neighbouring electrodes).

    Args:
        geom: The body × ring geometry.
        strength: ``(M, R)`` F_p for each body and ring that acts on it, else 0.
        width_um: λ_f.
        ring_mid: ``(R,)`` mid-line radii ½(r_in + r_out) of the rings.
    """
    mag = strength * push_ramp(-geom.gap, width_um)
    np.negative(mag, out=mag, where=geom.dist < ring_mid)
    return np.add.reduce(mag / (geom.dist + _TINY_UM) * geom.delta, axis=1)


def vertical_force_terms(gap: np.ndarray, peak: np.ndarray, width_um: float) -> np.ndarray:
    """Per-ring vertical DEP force, ``(N, R)`` pN: F_z,max·exp(−(max(g, 0)/λ_z)²).

    Args:
        gap: ``(N, R)`` edge gaps (:class:`RingGeometry`).
        peak: ``(N, R)`` F_z,max of the bead where the ring is lit, else 0.
        width_um: λ_z.
    """
    g = np.maximum(gap, 0.0) * (1.0 / width_um)
    return peak * np.exp(-(g * g))


def dipole_forces(
    delta: np.ndarray, dist: np.ndarray, weight: np.ndarray, contact: np.ndarray
) -> np.ndarray:
    """Dipole–dipole repulsion between beads, complex ``(N,)`` pN.

    F_i = Σ_j C_ij·r_i³·r_j³/d⁴ along (x_i − x_j)/d (point dipoles, Hwang et al. 2008),
    with d clipped at contact.

    Args:
        delta: ``(N, N)`` complex x_i − x_j.
        dist: ``(N, N)`` |x_i − x_j|.
        weight: ``(N, N)`` C_ij·r_i³·r_j³ for pairs that take part (0 on the diagonal).
        contact: ``(N, N)`` r_i + r_j.
    """
    d = np.maximum(dist, contact)
    d2 = d * d
    return np.add.reduce(weight / (d2 * d2 * d) * delta, axis=1)
