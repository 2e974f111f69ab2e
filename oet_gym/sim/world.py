"""The simulated chip: overdamped beads in ring traps, free debris, hard contacts, escapes.

A :class:`World` holds N beads, R ring electrodes (each owned by at most one bead; a ring
without a bead is the paper's "without particle" electrode) and K debris discs, and
advances them substep by substep along a given ring trajectory:

1. geometry of every body against every ring (:mod:`oet_gym.sim.forces`);
2. escape check (vertical DEP above weight + ``escape_force_pn``, or the bead outside its
   own ring); an escaped bead feels drag, noise and contacts only from then on;
3. overdamped step, semi-implicit in the own-trap force, Euler–Maruyama noise;
4. hard contacts: overlaps are removed by a mobility-weighted projection (the overdamped
   limit of a stiff contact force), walls confine every centre to the workspace.

:meth:`World.run` integrates with the numba kernel of :mod:`oet_gym.sim._kernels` (the same
steps in plain loops, one call per run) unless the world was made with ``engine="numpy"``:
then with the vectorised numpy code of this module, the readable reference that the kernel
is tested against (same noise, same events, positions to rounding).

Hard contacts are resolved here rather than by pymunk: Chipmunk integrates positions
*before* it solves contacts, so driving bodies by their overdamped velocity (set velocity,
step, read position) leaves pushed beads overlapping by a whole substep's displacement
(2.3 µm measured for a 20 µm bead at 90 µm/s and 25 ms), and its per-body Python access
costs more than half of a whole substep here. See ``docs/physics.md``.

Units: µm, s, pN; positions ``(x, y)`` in the world frame (origin top-left, y down).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from oet_gym.config import BeadType, PhysicsConfig
from oet_gym.sim import forces

if TYPE_CHECKING:
    from oet_gym.sim._kernels import KernelLog, KernelModel

__all__ = ["DEFAULT_ENGINE", "ENGINES", "EscapeRecord", "RunResult", "Trajectory", "World"]

#: Integrators of :meth:`World.run`: the numba kernel (:mod:`oet_gym.sim._kernels`) and the
#: vectorised numpy reference (this module and :mod:`oet_gym.sim.forces`). Both follow the
#: same trajectory for a seed (to rounding, ≈ 1e-13 µm).
ENGINES = ("numba", "numpy")
#: The engine of a :class:`World` created without ``engine``.
DEFAULT_ENGINE = "numba"

# Reductions without the ndarray-method wrappers (they dominate on these small arrays).
_min, _max, _any = np.minimum.reduce, np.maximum.reduce, np.logical_or.reduce

#: Overlaps below this (µm) are not contacts (floating-point noise of a projection).
CONTACT_TOLERANCE_UM = 1e-9
#: Pairs closer than contact + this (µm) join a projection pass.
_CONTACT_SKIN_UM = 1.0
#: Passes of the contact projection per substep (each pass resolves every overlap found).
_MAX_CONTACT_PASSES = 100


@dataclass(frozen=True, eq=False)
class EscapeRecord:
    """One bead leaving its trap.

    Attributes:
        bead: Index of the bead.
        substep: Substep of the run at whose start the escape was detected (the run's
            last substep + 1 for the check after it).
        time_s: World time of the detection.
        bead_position: ``(x, y)`` of the bead, µm.
        ring_positions: ``(R, 2)`` ring centres at that moment, µm.
        offset_um: Distance from the bead to its own ring centre (the paper's M-V distance).
        vertical_force_pn: Total vertical DEP force on the bead, pN.
        ring: Ring whose lit edge contributed most to the vertical force.
        cause: Human-readable cause.
    """

    bead: int
    substep: int
    time_s: float
    bead_position: tuple[float, float]
    ring_positions: np.ndarray
    offset_um: float
    vertical_force_pn: float
    ring: int
    cause: str


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Per-substep record of a run (index 0 = before the first substep).

    Attributes:
        time_s: ``(S + 1,)`` times.
        bead_positions: ``(S + 1, N, 2)`` µm.
        ring_positions: ``(S + 1, R, 2)`` µm.
        trapped: ``(S + 1, N)`` bool (after that instant's escape check).
        debris_positions: ``(S + 1, K, 2)`` µm.
    """

    time_s: np.ndarray
    bead_positions: np.ndarray
    ring_positions: np.ndarray
    trapped: np.ndarray
    debris_positions: np.ndarray


@dataclass(frozen=True, eq=False)
class RunResult:
    """What :meth:`World.run` observed.

    Attributes:
        escapes: Escapes in the order they happened.
        contacts: Body pairs ``(i, j)``, ``i < j``, that were in hard contact at least once
            (beads are ``0..N-1``, debris ``N..N+K-1``; debris–debris pairs are left out).
        substeps: Substeps actually integrated (fewer than asked on ``stop_on_escape``).
        trajectory: The per-substep record when asked for, else None.
    """

    escapes: tuple[EscapeRecord, ...]
    contacts: tuple[tuple[int, int], ...]
    substeps: int
    trajectory: Trajectory | None = None


def _as_points(name: str, value: object, n: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2 or (n is not None and arr.shape[0] != n):
        want = f"({n}, 2)" if n is not None else "(n, 2)"
        raise ValueError(f"{name} must have shape {want} (x, y in µm), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def _as_index(name: str, value: object, n: int, lo: int, hi: int) -> np.ndarray:
    arr = np.asarray(value)
    if arr.shape != (n,) or (n and not np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"{name} must be {n} integers, got {value!r}")
    arr = arr.astype(np.int64)
    if n and (arr.min() < lo or arr.max() >= hi):
        raise ValueError(f"{name} must lie in [{lo}, {hi}), got {arr.tolist()}")
    return arr


def _clip_point(z: complex, margin: float, width: float, height: float) -> complex:
    return complex(
        min(max(z.real, margin), width - margin), min(max(z.imag, margin), height - margin)
    )


def _to_complex(points: np.ndarray) -> np.ndarray:
    return points[:, 0] + 1j * points[:, 1]


def _to_points(z: np.ndarray) -> np.ndarray:
    """A new ``(..., 2)`` float array (x, y) of complex points (``np.stack`` costs 4× more)."""
    return np.ascontiguousarray(z).view(np.float64).reshape((*z.shape, 2)).copy()


class World:
    """Beads, ring electrodes and debris on the chip, advanced in overdamped substeps.

    Args:
        physics: Physical parameters.
        bead_types: The bead types that ``bead_type_index`` and ``ring_type_index`` index.
        workspace_um: ``(width, height)``; walls keep every bead centre inside it and every
            debris disc wholly inside it.
        bead_positions: ``(N, 2)`` bead centres, µm.
        bead_type_index: ``(N,)`` type of every bead.
        ring_positions: ``(R, 2)`` ring centres (default: one ring on every bead).
        ring_type_index: ``(R,)`` type whose geometry each ring has (default: its owner's).
        ring_owner: ``(R,)`` bead held by each ring, or -1 for an empty ring (default: ring
            i holds bead i). A bead owns at most one ring and starts trapped if it has one.
        debris_positions: ``(K, 2)`` debris centres, µm.
        debris_radii: ``(K,)`` debris radii, µm.
        debris_velocities: ``(K, 2)`` debris drift velocities, µm/s.
        brownian: Thermal noise on/off.
        substep_s: Integration step (default ``physics.substep_s``).
        engine: ``"numba"`` (the jitted kernel) or ``"numpy"`` (the vectorised reference);
            default :data:`DEFAULT_ENGINE`.

    Raises:
        ValueError: on inconsistent shapes, indices out of range, bodies outside the
            workspace, overlapping bodies (the message names the offender) or an unknown
            engine.
    """

    def __init__(
        self,
        physics: PhysicsConfig,
        bead_types: Sequence[BeadType],
        workspace_um: tuple[float, float],
        bead_positions: np.ndarray,
        bead_type_index: np.ndarray,
        *,
        ring_positions: np.ndarray | None = None,
        ring_type_index: np.ndarray | None = None,
        ring_owner: np.ndarray | None = None,
        debris_positions: np.ndarray | None = None,
        debris_radii: np.ndarray | None = None,
        debris_velocities: np.ndarray | None = None,
        brownian: bool = True,
        substep_s: float | None = None,
        engine: str | None = None,
    ) -> None:
        if not isinstance(physics, PhysicsConfig):
            raise ValueError(f"physics must be a PhysicsConfig, got {type(physics).__name__}")
        engine = DEFAULT_ENGINE if engine is None else engine
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
        self.engine = engine
        self.physics = physics
        self.bead_types = tuple(bead_types)
        self.consts = forces.type_constants(physics, self.bead_types)
        w, h = (float(v) for v in workspace_um)
        if not (w > 0 and h > 0):
            raise ValueError(f"workspace_um must be positive (width, height), got {workspace_um}")
        self.workspace_um = (w, h)
        dt = physics.substep_s if substep_s is None else float(substep_s)
        if not dt > 0:
            raise ValueError(f"substep_s must be > 0, got {substep_s}")
        self.substep_s = dt
        self.brownian = bool(brownian)

        beads = _as_points("bead_positions", bead_positions)
        n = len(beads)
        types = _as_index("bead_type_index", bead_type_index, n, 0, len(self.bead_types))
        if ring_positions is None:
            rings = beads.copy()
            ring_types = types.copy() if ring_type_index is None else ring_type_index
            owner = np.arange(n) if ring_owner is None else ring_owner
        else:
            rings = _as_points("ring_positions", ring_positions)
            if ring_type_index is None or ring_owner is None:
                raise ValueError("ring_type_index and ring_owner are required with ring_positions")
            ring_types, owner = ring_type_index, ring_owner
        n_rings = len(rings)
        ring_types = _as_index("ring_type_index", ring_types, n_rings, 0, len(self.bead_types))
        owner = _as_index("ring_owner", owner, n_rings, -1, n)
        owned = owner[owner >= 0]
        if len(np.unique(owned)) != len(owned):
            raise ValueError(f"ring_owner gives a bead more than one ring: {owner.tolist()}")

        if debris_positions is None:
            debris = np.zeros((0, 2))
        else:
            debris = _as_points("debris_positions", debris_positions)
        k = len(debris)
        d_radii = (
            np.zeros(0) if debris_radii is None else np.asarray(debris_radii, dtype=np.float64)
        )
        d_vel = (
            np.zeros((k, 2))
            if debris_velocities is None
            else _as_points("debris_velocities", debris_velocities, k)
        )
        if d_radii.shape != (k,) or not np.all(np.isfinite(d_radii)) or (k and d_radii.min() <= 0):
            raise ValueError(f"debris_radii must be {k} positive radii in µm, got {debris_radii!r}")

        self._n, self._k, self._r = n, k, n_rings
        m = n + k
        self._m = m
        c = self.consts
        self._types = types
        radius = np.concatenate([c.radius[types], d_radii])
        drag = np.concatenate([c.drag[types], [physics.drag(r) for r in d_radii]])
        self._radius = radius
        self._mobility = 1.0 / drag
        self._a = dt * self._mobility
        self._noise = np.sqrt(2.0 * physics.kT / drag * dt)
        self._push_scale = np.concatenate(
            [c.trap_force[types], np.full(k, physics.debris_light_force_pn)]
        )
        self._drift = (
            np.concatenate([np.zeros(n, complex), _to_complex(d_vel)])
            if m
            else np.zeros(0, complex)
        )
        self._trap_force = c.trap_force[types]
        self._fz_max = c.vertical_force[types]
        self._weight = c.net_weight[types]
        self._lo = np.concatenate([np.zeros(n), d_radii])
        self._lo2 = np.repeat(self._lo[:, None], 2, axis=1)
        self._inv_wh = np.array([1.0 / w, 1.0 / h])
        if k and (2 * d_radii.max() >= min(w, h)):
            raise ValueError(f"debris_radii must fit the {w:g}×{h:g} µm workspace")

        self._ring_types = ring_types
        ring_inner = c.ring_inner[ring_types]
        ring_outer = c.ring_outer[ring_types]
        self._ring_mid = 0.5 * (ring_inner + ring_outer)
        self._inner_gap = ring_inner[None, :] - radius[:, None]
        self._outer_reach = radius[:, None] + ring_outer[None, :]
        self._owner = owner
        own = np.full(n, -1, dtype=np.int64)
        own[owned] = np.nonzero(owner >= 0)[0]
        self._own = own
        self._own_safe = np.where(own >= 0, own, 0)
        self._own_mid = np.where(
            own >= 0, self._ring_mid[self._own_safe] if n_rings else 0.0, np.inf
        )
        self._arange_n = np.arange(n)
        self._not_own = owner[None, :] != np.arange(m)[:, None]
        self._dipole = c.dipole[types[:, None], types[None, :]] * (1.0 - np.eye(n))
        self._bead_contact = radius[:n, None] + radius[None, :n]
        upper = np.triu(np.ones((m, m), dtype=bool), k=1)
        self._rsum = radius[:, None] + radius[None, :]
        self._contact_limit = np.where(upper, self._rsum - CONTACT_TOLERANCE_UM, -np.inf)
        self._has_dipole = n > 1 and bool(np.any(self._dipole != 0))

        self._x = (
            np.concatenate([_to_complex(beads), _to_complex(debris)]) if m else np.zeros(0, complex)
        )
        self._ring = _to_complex(rings) if n_rings else np.zeros(0, complex)
        self._ring_on = np.ones(n_rings, dtype=bool)
        self._trapped = own >= 0
        self._time = 0.0
        self._geom: forces.RingGeometry | None = None
        self._pair: tuple[np.ndarray, np.ndarray] | None = None
        self._model: KernelModel | None = None
        self._log: KernelLog | None = None
        self._update_masks()
        self._check_inside_and_apart()

    # ------------------------------------------------------------------ state

    @property
    def n_beads(self) -> int:
        """Number of beads N."""
        return self._n

    @property
    def n_rings(self) -> int:
        """Number of rings R."""
        return self._r

    @property
    def n_debris(self) -> int:
        """Number of debris discs K."""
        return self._k

    @property
    def time_s(self) -> float:
        """World time in s."""
        return self._time

    @property
    def bead_positions(self) -> np.ndarray:
        """``(N, 2)`` bead centres, µm (a copy)."""
        return _to_points(self._x[: self._n])

    @property
    def debris_positions(self) -> np.ndarray:
        """``(K, 2)`` debris centres, µm (a copy)."""
        return _to_points(self._x[self._n :])

    @property
    def debris_radii(self) -> np.ndarray:
        """``(K,)`` debris radii, µm (a copy)."""
        return self._radius[self._n :].copy()

    @property
    def ring_positions(self) -> np.ndarray:
        """``(R, 2)`` ring centres, µm (a copy)."""
        return _to_points(self._ring)

    @property
    def ring_on(self) -> np.ndarray:
        """``(R,)`` True while the ring is projected (a copy)."""
        return self._ring_on.copy()

    @property
    def trapped(self) -> np.ndarray:
        """``(N,)`` True while the bead is held by its own ring (a copy)."""
        return self._trapped.copy()

    @property
    def bead_radii(self) -> np.ndarray:
        """``(N,)`` bead radii, µm (a copy)."""
        return self._radius[: self._n].copy()

    def switch_off(self, rings: Sequence[int] | np.ndarray) -> None:
        """Stop projecting the given rings; the beads they held float free.

        Raises:
            ValueError: on a ring index out of range.
        """
        idx = np.asarray(rings, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= self._r):
            raise ValueError(f"ring indices must lie in [0, {self._r}), got {idx.tolist()}")
        self._ring_on[idx] = False
        held = self._owner[idx]
        self._trapped[held[held >= 0]] = False
        self._update_masks()

    def release_beads(self, beads: Sequence[int] | np.ndarray) -> None:
        """Free the given beads and switch off their rings.

        Raises:
            ValueError: on a bead index out of range.
        """
        idx = np.asarray(beads, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= self._n):
            raise ValueError(f"bead indices must lie in [0, {self._n}), got {idx.tolist()}")
        own = self._own[idx]
        self._trapped[idx] = False
        self.switch_off(own[own >= 0])

    # ------------------------------------------------------------------ dynamics

    def run(
        self,
        ring_path: np.ndarray,
        rng: np.random.Generator,
        *,
        external_force: np.ndarray | None = None,
        stop_on_escape: bool = False,
        record: bool = False,
    ) -> RunResult:
        """Advance ``len(ring_path)`` substeps with the rings following ``ring_path``.

        Args:
            ring_path: ``(S, R, 2)`` ring centres at the end of each substep, µm (rings that
                are off may be given anywhere).
            rng: The only source of randomness (Brownian noise).
            external_force: Optional constant ``(N, 2)`` force on the beads or ``(N + K, 2)``
                on all bodies, pN (for tests and calibration).
            stop_on_escape: Stop right after the first substep that detects an escape.
            record: Also return the per-substep :class:`Trajectory`.

        Returns:
            The :class:`RunResult` (escapes, contacts, substeps integrated, trajectory).

        Raises:
            ValueError: on a badly shaped or non-finite ``ring_path`` / ``external_force``.
        """
        path = np.asarray(ring_path, dtype=np.float64)
        if path.ndim != 3 or path.shape[1:] != (self._r, 2):
            raise ValueError(f"ring_path must have shape (S, {self._r}, 2), got {path.shape}")
        if not np.isfinite(path).all():
            raise ValueError("ring_path must be finite")
        ext = self._external(external_force)
        if self.engine == "numba":
            return self._run_kernel(path, rng, ext, stop_on_escape, record)
        zpath = path[..., 0] + 1j * path[..., 1]
        escapes: list[EscapeRecord] = []
        contacts: set[tuple[int, int]] = set()
        rec: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []
        dt = self.substep_s
        done = 0
        for s in range(len(zpath)):
            geom = self._geometry()
            rho = self._own_offsets(geom)
            self._check_escapes(geom, rho, s, escapes)
            if record:
                rec.append((self._time, self._x.copy(), self._ring.copy(), self._trapped.copy()))
            if stop_on_escape and escapes:
                break
            target = self._tentative(geom, rho, zpath[s], rng, ext)
            self._pair = None
            self._x = self._resolve_contacts(target, contacts)
            self._ring = zpath[s]
            self._geom = None
            self._time += dt
            done += 1
        else:
            geom = self._geometry()
            self._check_escapes(geom, self._own_offsets(geom), done, escapes)
            if record:
                rec.append((self._time, self._x.copy(), self._ring.copy(), self._trapped.copy()))
        traj = self._trajectory(rec) if record else None
        return RunResult(tuple(escapes), tuple(sorted(contacts)), done, traj)

    def _run_kernel(
        self,
        path: np.ndarray,
        rng: np.random.Generator,
        ext: np.ndarray | None,
        stop_on_escape: bool,
        record: bool,
    ) -> RunResult:
        """:meth:`run` by the numba kernel, with the numpy path's noise, events and records."""
        from oet_gym.sim import _kernels

        steps, m = len(path), self._m
        draw = self.brownian and m > 0
        if draw:
            # The kernel draws nothing: the same normals as the numpy path, in its order.
            before = rng.bit_generator.state if stop_on_escape else None
            noise = _kernels.draw_noise(rng, steps, m)
        else:
            noise = np.zeros((steps, m, 2))
        if self._model is None:
            self._model = self._kernel_model()
        log = self._log
        if record or log is None or len(log.times) != steps + 1:
            log = _kernels.new_log(self._n, m, steps, record)
            self._log = None if record else log
        ring_start = _to_points(self._ring)
        path = np.ascontiguousarray(path)
        # x, drift and trapped are updated in place through these views.
        done, n_escapes, n_contacts = _kernels.run_substeps(
            self._model,
            self._x.view(np.float64).reshape(m, 2),
            self._drift.view(np.float64).reshape(m, 2),
            self._trapped,
            self._time,
            ring_start,
            path,
            noise,
            np.zeros((m, 2)) if ext is None else ext.view(np.float64).reshape(m, 2),
            ext is not None,
            stop_on_escape,
            log,
        )
        if draw and done < steps and before is not None:
            # Stopped early: leave rng where the numpy path (done draws) leaves it.
            rng.bit_generator.state = before
            _kernels.draw_noise(rng, done, m)
        self._time = float(log.times[done])
        if done:
            self._ring = path[done - 1].copy().view(np.complex128).reshape(self._r)
        self._geom = self._pair = None
        if n_escapes:
            self._update_masks()
        return self._kernel_result(log, done, n_escapes, n_contacts, ring_start, path, record)

    def _kernel_result(
        self,
        log: KernelLog,
        done: int,
        n_escapes: int,
        n_contacts: int,
        ring_start: np.ndarray,
        path: np.ndarray,
        record: bool,
    ) -> RunResult:
        """The :class:`RunResult` of a kernel run, as the numpy path reports it."""
        n = self._n
        rings = (
            np.concatenate([ring_start[None], path[:done]])
            if record or n_escapes
            else np.zeros((0, *ring_start.shape))
        )
        escapes = tuple(self._kernel_escape(log, e, rings) for e in range(n_escapes))
        contacts = tuple(map(tuple, log.contact_pairs[:n_contacts].tolist()))
        traj = None
        if record:
            traj = Trajectory(
                time_s=log.times[: done + 1].copy(),
                bead_positions=log.positions[: done + 1, :n].copy(),
                ring_positions=rings,
                trapped=log.trapped[: done + 1].copy(),
                debris_positions=log.positions[: done + 1, n:].copy(),
            )
        return RunResult(escapes, contacts, done, traj)

    def _kernel_escape(self, log: KernelLog, e: int, rings: np.ndarray) -> EscapeRecord:
        b, s, ring = int(log.escape_bead[e]), int(log.escape_substep[e]), int(log.escape_ring[e])
        fz, rho = float(log.escape_force[e]), float(log.escape_offset[e])
        return EscapeRecord(
            bead=b,
            substep=s,
            time_s=float(log.times[s]),
            bead_position=(float(log.escape_position[e, 0]), float(log.escape_position[e, 1])),
            ring_positions=rings[s].copy(),
            offset_um=rho,
            vertical_force_pn=fz,
            ring=ring,
            cause=self._escape_cause(b, bool(log.escape_lifted[e]), fz, rho, ring),
        )

    def _kernel_model(self) -> KernelModel:
        """The world's constants for :func:`oet_gym.sim._kernels.run_substeps`."""
        from oet_gym.sim import _kernels

        ph = self.physics
        w, h = self.workspace_um
        c = np.ascontiguousarray
        return _kernels.KernelModel(
            n_beads=self._n,
            radius=c(self._radius),
            mobility=c(self._mobility),
            step_mobility=c(self._a),
            noise=c(self._noise),
            push_scale=c(self._push_scale),
            trap_force=c(self._trap_force, dtype=np.float64),
            lift_peak=c(self._fz_max, dtype=np.float64),
            weight=c(self._weight, dtype=np.float64),
            lift_bound=c(self._gstar, dtype=np.float64),
            own=c(self._own),
            own_mid=c(self._own_mid, dtype=np.float64),
            owner=c(self._owner),
            ring_on=c(self._ring_on),
            ring_mid=c(self._ring_mid, dtype=np.float64),
            inner_gap=c(self._inner_gap),
            outer_reach=c(self._outer_reach),
            dipole=c(self._dipole, dtype=np.float64),
            wall_margin=c(self._lo),
            width=float(w),
            height=float(h),
            dt=float(self.substep_s),
            escape_force=float(ph.escape_force_pn),
            lift_width=float(ph.vertical_force_width_um),
            push_width=float(ph.foreign_ring_width_um),
            saturation=float(ph.trap_saturation_um),
            has_dipole=self._has_dipole,
            brownian=self.brownian,
        )

    def _external(self, external_force: np.ndarray | None) -> np.ndarray | None:
        if external_force is None:
            return None
        f = np.asarray(external_force, dtype=np.float64)
        if (
            f.ndim != 2
            or f.shape[1] != 2
            or f.shape[0] not in (self._n, self._m)
            or not np.isfinite(f).all()
        ):
            raise ValueError(
                f"external_force must be finite with shape ({self._n}, 2) or ({self._m}, 2), "
                f"got {f.shape}"
            )
        out = np.zeros(self._m, complex)
        out[: len(f)] = _to_complex(f)
        return out

    def _trajectory(
        self, rec: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]
    ) -> Trajectory:
        n = self._n
        xs = np.stack([r[1] for r in rec]) if rec else np.zeros((0, self._m), complex)
        rings = np.stack([r[2] for r in rec]) if rec else np.zeros((0, self._r), complex)
        return Trajectory(
            time_s=np.array([r[0] for r in rec]),
            bead_positions=_to_points(xs[:, :n]),
            ring_positions=_to_points(rings),
            trapped=np.stack([r[3] for r in rec]) if rec else np.zeros((0, n), bool),
            debris_positions=_to_points(xs[:, n:]),
        )

    def _update_masks(self) -> None:
        """Fold the on/trapped masks into the per-pair strengths (after any mask change)."""
        n, ph = self._n, self.physics
        trapped, on = self._trapped, self._ring_on
        feels = np.concatenate([trapped, np.ones(self._k, dtype=bool)])
        active = self._not_own & on[None, :] & feels[:, None]
        self._push = np.where(active, self._push_scale[:, None], 0.0)
        self._push_off = np.where(active, 0.0, np.inf)
        lit = on[None, :] & trapped[:, None]
        self._lift_peak = np.where(lit, self._fz_max[:, None], 0.0)
        self._lift_mask = np.where(lit, 0.0, np.inf)
        # A bead can only be lifted when some lit edge is closer than g*: even R_on edges at
        # that gap give R_on·F_z,max·exp(−(g*/λ_z)²) = W + F_esc (a conservative bound).
        need = self._weight + ph.escape_force_pn
        total = max(int(on.sum()), 1) * self._fz_max
        with np.errstate(divide="ignore", invalid="ignore"):
            gstar = ph.vertical_force_width_um * np.sqrt(np.log(np.maximum(total / need, 1.0)))
        self._gstar = np.where(total > need, gstar, -np.inf)
        self._trap_force_on = np.where(trapped, self._trap_force, 0.0)
        self._dip_weight = self._dipole * (trapped[:, None] & trapped[None, :])
        self._any_trapped = bool(trapped[:n].any())
        self._model = None  # the kernel's constants depend on the masks: rebuilt on the next run

    def _own_offsets(self, geom: forces.RingGeometry) -> np.ndarray:
        """ρ: distance of every bead from its own ring's centre (inf without a ring)."""
        if not self._r:
            return np.full(self._n, np.inf)
        return geom.dist[self._arange_n, self._own_safe]

    def _geometry(self) -> forces.RingGeometry:
        if self._geom is None:
            self._geom = forces.ring_geometry(
                self._x, self._ring, self._inner_gap, self._outer_reach
            )
        return self._geom

    def _check_escapes(
        self, geom: forces.RingGeometry, rho: np.ndarray, substep: int, out: list[EscapeRecord]
    ) -> None:
        if not self._any_trapped:
            return
        n, ph = self._n, self.physics
        gap = geom.gap[:n]
        outside = rho >= self._own_mid
        maybe = outside | (_min(gap + self._lift_mask, axis=1) < self._gstar)
        if not _any(maybe, axis=None):
            return
        terms = forces.vertical_force_terms(gap, self._lift_peak, ph.vertical_force_width_um)
        fz = np.add.reduce(terms, axis=1)
        # Escape criterion (seed paper Sec. II-B): vertical DEP − weight > ≈10 pN; or the
        # bead's centre has crossed its own annulus' mid-line (it is outside its ring).
        lifted = fz - self._weight > ph.escape_force_pn
        escaped = self._trapped & (lifted | outside)
        if not _any(escaped, axis=None):
            return
        for b in np.nonzero(escaped)[0].tolist():
            ring = int(np.argmax(terms[b]))
            cause = self._escape_cause(b, bool(lifted[b]), float(fz[b]), float(rho[b]), ring)
            out.append(
                EscapeRecord(
                    bead=b,
                    substep=substep,
                    time_s=self._time,
                    bead_position=(float(self._x[b].real), float(self._x[b].imag)),
                    ring_positions=_to_points(self._ring),
                    offset_um=float(rho[b]),
                    vertical_force_pn=float(fz[b]),
                    ring=ring,
                    cause=cause,
                )
            )
        self._trapped &= ~escaped
        self._update_masks()

    def _escape_cause(self, b: int, lifted: bool, fz: float, rho: float, ring: int) -> str:
        if lifted:
            where = "its own ring's inner edge" if ring == self._own[b] else self._ring_name(ring)
            return (
                f"vertical DEP {fz:.2f} pN − weight {self._weight[b]:.2f} pN > "
                f"{self.physics.escape_force_pn:g} pN at {where} (offset {rho:.2f} µm)"
            )
        return f"left its ring (offset {rho:.2f} µm ≥ {self._own_mid[b]:.2f} µm)"

    def _ring_name(self, ring: int) -> str:
        owner = int(self._owner[ring])
        return (
            f"the edge of bead {owner}'s ring" if owner >= 0 else f"the edge of empty ring {ring}"
        )

    def _pairs(self) -> tuple[np.ndarray, np.ndarray]:
        if self._pair is None:
            delta = self._x[:, None] - self._x[None, :]
            self._pair = (delta, np.abs(delta))
        return self._pair

    def _tentative(
        self,
        geom: forces.RingGeometry,
        rho: np.ndarray,
        ring_end: np.ndarray,
        rng: np.random.Generator,
        ext: np.ndarray | None,
    ) -> np.ndarray:
        """Overdamped step without contacts: semi-implicit own trap, explicit other forces."""
        n, ph, dt = self._n, self.physics, self.substep_s
        # Lit annuli push only bodies whose edge overlaps them: skip the kernel otherwise.
        if self._r and self._m and _min(geom.gap + self._push_off, axis=None) < 0.0:
            force = forces.ring_push(geom, self._push, ph.foreign_ring_width_um, self._ring_mid)
        else:
            force = np.zeros(self._m, complex)
        if self._has_dipole and self._any_trapped:
            delta, dist = self._pairs()
            force[:n] += forces.dipole_forces(
                delta[:n, :n], dist[:n, :n], self._dip_weight, self._bead_contact
            )
        if ext is not None:
            force = force + ext
        # Overdamped Euler–Maruyama: dx = F/γ·dt + √(2D·dt)·ξ, D = k_BT/γ (Stokes–Einstein).
        num = self._x + self._a * force
        if self._k:
            num += self._drift * dt
        if self.brownian and self._m:
            num += self._noise * rng.standard_normal(2 * self._m).view(np.complex128)
        if not self._any_trapped:
            return num
        k = forces.trap_secant_stiffness(rho, self._trap_force_on, ph.trap_saturation_um)
        # Semi-implicit own trap: x' = (x + dt/γ·(k·c' + F) + noise) / (1 + dt·k/γ).
        an = self._a[:n] * k
        num[:n] = (num[:n] + an * ring_end[self._own_safe]) / (1.0 + an)
        return num

    def _clamp(self, x: np.ndarray) -> np.ndarray:
        w, h = self.workspace_um
        flat = x.view(np.float64).reshape(-1, 2)
        if not self._m or (
            _min(flat - self._lo2, axis=None) >= 0.0
            and _max((flat + self._lo2) * self._inv_wh, axis=None) <= 1.0
        ):
            return x
        xr, yi = x.real, x.imag
        lo = self._lo
        cx = np.clip(xr, lo, w - lo)
        cy = np.clip(yi, lo, h - lo)
        if self._k:
            n = self._n
            # Debris bounce off the walls: the drift turns back into the workspace.
            dr = self._drift[n:]
            vx = np.where(
                cx[n:] <= lo[n:],
                np.abs(dr.real),
                np.where(cx[n:] >= w - lo[n:], -np.abs(dr.real), dr.real),
            )
            vy = np.where(
                cy[n:] <= lo[n:],
                np.abs(dr.imag),
                np.where(cy[n:] >= h - lo[n:], -np.abs(dr.imag), dr.imag),
            )
            self._drift[n:] = vx + 1j * vy
        return cx + 1j * cy

    def _resolve_contacts(self, x: np.ndarray, contacts: set[tuple[int, int]]) -> np.ndarray:
        """Remove overlaps: each pair moves apart along its centre line by mobility shares.

        Gauss–Seidel passes over the overlapping pairs; a body held by a wall passes its
        share on to the other body of the pair.
        """
        x = self._clamp(x)
        self._x = x
        if self._m < 2:
            return x
        mob, n = self._mobility, self._n
        w, h = self.workspace_um
        lo = self._lo
        for _ in range(_MAX_CONTACT_PASSES):
            delta = x[:, None] - x[None, :]
            dist = np.abs(delta)
            hit = dist < self._contact_limit
            if not _any(hit, axis=None):
                self._pair = (delta, dist)
                return x
            for i, j in np.argwhere(hit).tolist():
                if i < n:
                    contacts.add((i, j))
            # Also the pairs about to touch: a correction may push them together in this pass.
            pairs = np.argwhere(dist < self._contact_limit + _CONTACT_SKIN_UM).tolist()
            # Symmetric Gauss–Seidel: a forward and a backward sweep per pass, so that a
            # push travels along a chain of touching bodies in either direction.
            for i, j in pairs + pairs[::-1]:
                dz = x[i] - x[j]
                d = abs(dz)
                depth = self._rsum[i, j] - d
                if depth <= CONTACT_TOLERANCE_UM:
                    continue
                unit = dz / d if d > 1e-12 else 1.0 + 0.0j
                # Overdamped hard contact: each body is displaced by its mobility share.
                share = depth / (mob[i] + mob[j])
                xi = _clip_point(x[i] + unit * (share * mob[i]), lo[i], w, h)
                moved = abs(xi - x[i])
                x[i] = xi
                x[j] = _clip_point(x[j] - unit * (depth - moved), lo[j], w, h)
        self._pair = None
        return x

    def _check_inside_and_apart(self) -> None:
        w, h = self.workspace_um
        lo = self._lo
        x = self._x
        bad = (x.real < lo) | (x.real > w - lo) | (x.imag < lo) | (x.imag > h - lo)
        if bad.any():
            i = int(np.argmax(bad))
            kind = f"bead {i}" if i < self._n else f"debris {i - self._n}"
            raise ValueError(
                f"{kind} at ({x[i].real:.3g}, {x[i].imag:.3g}) µm is outside the "
                f"{w:g}×{h:g} µm workspace"
            )
        if self._m < 2:
            return
        overlap = self._rsum - np.abs(x[:, None] - x[None, :])
        hit = (overlap > 1e-6) & np.triu(np.ones((self._m, self._m), dtype=bool), k=1)
        if hit.any():
            i, j = (int(v) for v in np.argwhere(hit)[0])
            name = lambda b: f"bead {b}" if b < self._n else f"debris {b - self._n}"  # noqa: E731
            raise ValueError(f"{name(i)} and {name(j)} overlap by {overlap[i, j]:.3g} µm")
