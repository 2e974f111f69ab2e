"""Numba kernel of :meth:`oet_gym.sim.world.World.run`: the whole substep loop in plain loops.

The same model, step for step, as the numpy reference in :mod:`oet_gym.sim.world` and
:mod:`oet_gym.sim.forces` (equations and sources: ``docs/physics.md``), written as loops over
bodies × rings and body pairs so that one call integrates a whole run without per-substep
Python overhead. Per substep:

1. escape check of every trapped bead (vertical DEP − weight > ``escape_force_pn``, or the
   bead's centre beyond its own annulus' mid-line);
2. overdamped step: explicit ring push, dipole repulsion, external force, debris drift and
   Brownian noise; semi-implicit secant stiffness of the own trap;
3. walls (debris bounce) and the mobility-weighted contact projection.

The kernel draws no random numbers: the caller passes the standard normals that the numpy
path would draw (:func:`draw_noise`), so both engines follow the same trajectory for a
seed. Positions are ``(M, 2)`` float arrays (beads first, then debris) that the kernel
updates in place. Body–ring distances are computed where they are used, and only where
they can matter: a pair whose squared distance already puts the body clear of the ring's
light (and of the vertical-force bound g*) is skipped, as the numpy path's zero terms are.
Results agree with the numpy path to rounding (about 1e-13 µm per run: numpy's SIMD
``exp``/``tanh``/``abs`` and its pairwise sums round differently).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

__all__ = ["KernelLog", "KernelModel", "draw_noise", "new_log", "run_substeps"]

#: Every kernel function: compiled once (cached on disk), numpy's floating-point error model
#: (x/0 gives inf or nan, as in the numpy path, with no Python ZeroDivisionError branches).
_jit = numba.njit(cache=True, error_model="numpy")

#: Distances below this (µm) count as zero when a direction is needed (as in forces.py).
_TINY_UM = 1e-12
#: Overlaps below this (µm) are not contacts (world.CONTACT_TOLERANCE_UM).
_CONTACT_TOLERANCE_UM = 1e-9
#: Pairs closer than contact + this (µm) join a projection pass (world._CONTACT_SKIN_UM).
_CONTACT_SKIN_UM = 1.0
#: Passes of the contact projection per substep (world._MAX_CONTACT_PASSES).
_MAX_CONTACT_PASSES = 100


class KernelModel(NamedTuple):
    """Constants of one world during a run (``M`` bodies, ``N`` beads, ``R`` rings).

    Attributes:
        n_beads: N; bodies ``0..N-1`` are beads, ``N..M-1`` debris.
        radius: ``(M,)`` body radii, µm.
        mobility: ``(M,)`` 1/γ, µm/(pN·s).
        step_mobility: ``(M,)`` dt/γ, µm/pN.
        noise: ``(M,)`` √(2D·dt) per axis, µm.
        push_scale: ``(M,)`` full strength of a lit annulus' push (F_h,max or the debris
            light force), pN.
        trap_force: ``(N,)`` F_h,max, pN.
        lift_peak: ``(N,)`` F_z,max, pN.
        weight: ``(N,)`` net weight W, pN.
        lift_bound: ``(N,)`` g*: no bead is lifted while every lit edge is farther than
            this (µm; -inf when it cannot be lifted at all).
        own: ``(N,)`` ring of every bead, -1 for none.
        own_mid: ``(N,)`` mid-line radius of the own ring (inf without one), µm.
        owner: ``(R,)`` bead of every ring, -1 for an empty ring.
        ring_on: ``(R,)`` True while the ring is projected.
        ring_mid: ``(R,)`` mid-line radii ½(r_in + r_out), µm.
        inner_gap: ``(M, R)`` r_in,j − r_i, µm.
        outer_reach: ``(M, R)`` r_i + r_out,j, µm.
        dipole: ``(N, N)`` C_ik·r_i³·r_k³ (0 on the diagonal), pN·µm⁴.
        wall_margin: ``(M,)`` how far a centre stays from the walls (0 for beads, the
            radius for debris), µm.
        width: Workspace width, µm.
        height: Workspace height, µm.
        dt: Substep, s.
        escape_force: ``escape_force_pn``.
        lift_width: λ_z, µm.
        push_width: λ_f, µm.
        saturation: ρ_sat, µm.
        has_dipole: False when no pair of beads repels (skips the pair loop).
        brownian: Thermal noise on/off.
    """

    n_beads: int
    radius: np.ndarray
    mobility: np.ndarray
    step_mobility: np.ndarray
    noise: np.ndarray
    push_scale: np.ndarray
    trap_force: np.ndarray
    lift_peak: np.ndarray
    weight: np.ndarray
    lift_bound: np.ndarray
    own: np.ndarray
    own_mid: np.ndarray
    owner: np.ndarray
    ring_on: np.ndarray
    ring_mid: np.ndarray
    inner_gap: np.ndarray
    outer_reach: np.ndarray
    dipole: np.ndarray
    wall_margin: np.ndarray
    width: float
    height: float
    dt: float
    escape_force: float
    lift_width: float
    push_width: float
    saturation: float
    has_dipole: bool
    brownian: bool


class KernelLog(NamedTuple):
    """What :func:`run_substeps` observed (filled in place; at most N escapes per run).

    Attributes:
        times: ``(S + 1,)`` world time at every instant (t0 + dt + dt + …, as the numpy
            path adds), s.
        escape_bead: ``(N,)`` bead of escape e.
        escape_substep: ``(N,)`` substep at whose start it was detected.
        escape_position: ``(N, 2)`` the bead's centre then, µm.
        escape_offset: ``(N,)`` distance to its own ring's centre, µm.
        escape_force: ``(N,)`` total vertical DEP force, pN.
        escape_ring: ``(N,)`` ring with the largest vertical-force term.
        escape_lifted: ``(N,)`` True for the vertical criterion, False for "left its ring".
        contact: ``(N, M)`` True where bead i and body j > i were in hard contact.
        contact_pairs: ``(N·M, 2)`` those pairs ``(i, j)`` in lexicographic order.
        positions: ``(S + 1, M, 2)`` body centres at every instant (``(0, M, 2)`` unless
            recording), µm.
        trapped: ``(S + 1, N)`` trapped flags after every instant's escape check.
    """

    times: np.ndarray
    escape_bead: np.ndarray
    escape_substep: np.ndarray
    escape_position: np.ndarray
    escape_offset: np.ndarray
    escape_force: np.ndarray
    escape_ring: np.ndarray
    escape_lifted: np.ndarray
    contact: np.ndarray
    contact_pairs: np.ndarray
    positions: np.ndarray
    trapped: np.ndarray


def new_log(n_beads: int, n_bodies: int, substeps: int, record: bool) -> KernelLog:
    """A :class:`KernelLog` for runs of ``substeps`` substeps (reusable: runs overwrite it)."""
    rows = substeps + 1 if record else 0
    return KernelLog(
        times=np.zeros(substeps + 1),
        escape_bead=np.zeros(n_beads, np.int64),
        escape_substep=np.zeros(n_beads, np.int64),
        escape_position=np.zeros((n_beads, 2)),
        escape_offset=np.zeros(n_beads),
        escape_force=np.zeros(n_beads),
        escape_ring=np.zeros(n_beads, np.int64),
        escape_lifted=np.zeros(n_beads, np.bool_),
        contact=np.zeros((n_beads, n_bodies), np.bool_),
        contact_pairs=np.zeros((n_beads * n_bodies, 2), np.int64),
        positions=np.zeros((rows, n_bodies, 2)),
        trapped=np.zeros((rows, n_beads), np.bool_),
    )


def draw_noise(rng: np.random.Generator, substeps: int, n_bodies: int) -> np.ndarray:
    """The ``(S, M, 2)`` standard normals of a run, in the numpy path's order.

    The numpy path draws ``rng.standard_normal(2M)`` per substep and reads it as M complex
    numbers (x, y interleaved); one ``(S, M, 2)`` draw gives the same numbers.
    """
    return rng.standard_normal((substeps, n_bodies, 2))


# --------------------------------------------------------------------------- geometry


@_jit
def _norm(x, y):
    """|(x, y)| (plain √(x² + y²): 3–5× faster than ``hypot`` here, same to rounding)."""
    return math.sqrt(x * x + y * y)


@_jit
def _offset(x, ring, i, j):
    """Vector from ring j's centre to body i and its length d."""
    ddx = x[i, 0] - ring[j, 0]
    ddy = x[i, 1] - ring[j, 1]
    return ddx, ddy, _norm(ddx, ddy)


@_jit
def _edge_gap(model, i, j, d):
    """Gap between body i's edge and ring j's nearer lit edge: max(r_in − r − d, d − r − r_out)."""
    return max(model.inner_gap[i, j] - d, d - model.outer_reach[i, j])


@_jit
def _within(model, x, ring, i, j, margin):
    """Whether d < r_i + r_out,j + margin (else the gap is ≥ margin), without a square root."""
    ddx = x[i, 0] - ring[j, 0]
    ddy = x[i, 1] - ring[j, 1]
    reach = model.outer_reach[i, j] + margin
    return ddx * ddx + ddy * ddy < reach * reach


# --------------------------------------------------------------------------- escapes


@_jit
def _may_be_lifted(model, x, ring, b):
    """False when every lit edge is at least g* from bead b (then it cannot be lifted)."""
    bound = model.lift_bound[b]
    if bound < 0.0:
        return False
    for j in range(ring.shape[0]):
        if model.ring_on[j] and _within(model, x, ring, b, j, bound):
            d = _offset(x, ring, b, j)[2]
            if _edge_gap(model, b, j, d) < bound:
                return True
    return False


@_jit
def _vertical_force(model, x, ring, b):
    """Total vertical DEP force on bead b and the ring of its largest term (first on ties)."""
    inv_width = 1.0 / model.lift_width
    total = 0.0
    best, best_term = 0, -1.0
    for j in range(ring.shape[0]):
        term = 0.0
        if model.ring_on[j]:
            # F_z = F_z,max·exp(−(max(g, 0)/λ_z)²)
            g = max(_edge_gap(model, b, j, _offset(x, ring, b, j)[2]), 0.0) * inv_width
            term = model.lift_peak[b] * math.exp(-(g * g))
        total += term
        if term > best_term:
            best, best_term = j, term
    return total, best


@_jit
def _check_escapes(model, substep, x, ring, trapped, log, n_escapes):
    """Free every trapped bead that is lifted or outside its ring; returns the escape count."""
    for b in range(model.n_beads):
        if not trapped[b]:
            continue
        rho = _offset(x, ring, b, model.own[b])[2]
        outside = rho >= model.own_mid[b]
        if not outside and not _may_be_lifted(model, x, ring, b):
            continue
        fz, lit = _vertical_force(model, x, ring, b)
        # Escape criterion: F_z − W > escape_force_pn, or ρ ≥ r_mid of the own ring.
        lifted = fz - model.weight[b] > model.escape_force
        if not (lifted or outside):
            continue
        e = n_escapes
        log.escape_bead[e] = b
        log.escape_substep[e] = substep
        log.escape_position[e, 0] = x[b, 0]
        log.escape_position[e, 1] = x[b, 1]
        log.escape_offset[e] = rho
        log.escape_force[e] = fz
        log.escape_ring[e] = lit
        log.escape_lifted[e] = lifted
        trapped[b] = False
        n_escapes += 1
    return n_escapes


# --------------------------------------------------------------------------- forces


@_jit
def _ring_push(model, x, ring, i):
    """Push of every lit foreign annulus on body i, F_p·s(−g/λ_f) away from the light."""
    fx, fy = 0.0, 0.0
    inv_width = 1.0 / model.push_width
    for j in range(ring.shape[0]):
        if not model.ring_on[j] or model.owner[j] == i or not _within(model, x, ring, i, j, 0.0):
            continue
        ddx, ddy, d = _offset(x, ring, i, j)
        gap = _edge_gap(model, i, j, d)
        if gap >= 0.0:
            continue
        # s(u) = 3u² − 2u³, u = clip(−g/λ_f, 0, 1); outwards outside the mid-line, else inwards
        u = min(max(-gap * inv_width, 0.0), 1.0)
        mag = model.push_scale[i] * (u * u * (3.0 - 2.0 * u))
        if d < model.ring_mid[j]:
            mag = -mag
        c = mag / (d + _TINY_UM)
        fx += c * ddx
        fy += c * ddy
    return fx, fy


@_jit
def _dipole_forces(model, x, trapped, force):
    """Dipole repulsion between trapped beads into ``force`` (N, 2), pN.

    F_i = Σ_k C_ik·r_i³·r_k³/d⁴ along (x_i − x_k)/d, d clipped at contact r_i + r_k; each
    pair is evaluated once (equal and opposite).
    """
    n = model.n_beads
    force.fill(0.0)
    if not model.has_dipole:
        return
    for i in range(n):
        if not trapped[i]:
            continue
        for k in range(i + 1, n):
            w = model.dipole[i, k]
            if w == 0.0 or not trapped[k]:
                continue
            ddx = x[i, 0] - x[k, 0]
            ddy = x[i, 1] - x[k, 1]
            d = max(_norm(ddx, ddy), model.radius[i] + model.radius[k])
            d2 = d * d
            c = w / (d2 * d2 * d)
            force[i, 0] += c * ddx
            force[i, 1] += c * ddy
            force[k, 0] -= c * ddx
            force[k, 1] -= c * ddy


@_jit
def _step_bodies(model, x, drift, ring, ring_end, noise, ext, has_ext, trapped, scratch):
    """Overdamped step of every body without contacts (x is updated in place).

    Euler–Maruyama x' = x + dt/γ·F + dt·v_drift + √(2D·dt)·ξ, then for a trapped bead the
    semi-implicit own trap x' ← (x' + a·c') / (1 + a), a = dt·k/γ, with the secant
    stiffness k = F_h,max·tanh(ρ/ρ_sat)/ρ at the start of the substep (rings at ``ring``)
    and c' the ring's position at its end (``ring_end``).
    """
    dipole, new_x = scratch
    _dipole_forces(model, x, trapped, dipole)
    n = model.n_beads
    for i in range(x.shape[0]):
        fx, fy = _ring_push(model, x, ring, i) if i >= n or trapped[i] else (0.0, 0.0)
        if i < n:
            fx += dipole[i, 0]
            fy += dipole[i, 1]
        if has_ext:
            fx += ext[i, 0]
            fy += ext[i, 1]
        a = model.step_mobility[i]
        nx = x[i, 0] + a * fx
        ny = x[i, 1] + a * fy
        if i >= n:
            nx += drift[i, 0] * model.dt
            ny += drift[i, 1] * model.dt
        if model.brownian:
            nx += model.noise[i] * noise[i, 0]
            ny += model.noise[i] * noise[i, 1]
        if i < n and trapped[i]:
            j = model.own[i]
            rho = max(_offset(x, ring, i, j)[2], 1e-9)
            k = model.trap_force[i] * math.tanh(rho * (1.0 / model.saturation)) / rho
            an = a * k
            # Multiply by the reciprocal, as numpy's complex / real division does.
            inv = 1.0 / (1.0 + an)
            nx = (nx + an * ring_end[j, 0]) * inv
            ny = (ny + an * ring_end[j, 1]) * inv
        new_x[i, 0] = nx
        new_x[i, 1] = ny
    for i in range(x.shape[0]):
        x[i, 0] = new_x[i, 0]
        x[i, 1] = new_x[i, 1]


# --------------------------------------------------------------------------- walls, contacts


@_jit
def _inside(model, x):
    """True when every centre keeps its wall margin (the numpy path's fast-path test)."""
    inv_w, inv_h = 1.0 / model.width, 1.0 / model.height
    for i in range(x.shape[0]):
        lo = model.wall_margin[i]
        if x[i, 0] - lo < 0.0 or x[i, 1] - lo < 0.0:
            return False
        if (x[i, 0] + lo) * inv_w > 1.0 or (x[i, 1] + lo) * inv_h > 1.0:
            return False
    return True


@_jit
def _clip(v, margin, size):
    """Clip v to [margin, size − margin]."""
    return min(max(v, margin), size - margin)


@_jit
def _bounce(v, at_low, at_high):
    """Drift component after a wall: pointing away from the wall that was reached."""
    if at_low:
        return abs(v)
    if at_high:
        return -abs(v)
    return v


@_jit
def _clamp(model, x, drift):
    """Walls: clip every centre to its margin; debris that reach a wall turn their drift back."""
    if _inside(model, x):
        return
    w, h = model.width, model.height
    for i in range(x.shape[0]):
        lo = model.wall_margin[i]
        cx, cy = _clip(x[i, 0], lo, w), _clip(x[i, 1], lo, h)
        x[i, 0] = cx
        x[i, 1] = cy
        if i >= model.n_beads:
            drift[i, 0] = _bounce(drift[i, 0], cx <= lo, cx >= w - lo)
            drift[i, 1] = _bounce(drift[i, 1], cy <= lo, cy >= h - lo)


@_jit
def _separate(model, x, i, j):
    """Move an overlapping pair apart along its centre line by mobility shares.

    Body i moves by share·μ_i (share = depth/(μ_i + μ_j)), clipped by the walls; body j
    takes the rest of the overlap, so a body held by a wall passes its share on.
    """
    dzx = x[i, 0] - x[j, 0]
    dzy = x[i, 1] - x[j, 1]
    d = _norm(dzx, dzy)
    depth = (model.radius[i] + model.radius[j]) - d
    if depth <= _CONTACT_TOLERANCE_UM:
        return
    ux, uy = 1.0, 0.0
    if d > _TINY_UM:
        inv = 1.0 / d
        ux, uy = dzx * inv, dzy * inv
    mob_i, mob_j = model.mobility[i], model.mobility[j]
    share = depth / (mob_i + mob_j)
    step = share * mob_i
    w, h = model.width, model.height
    xi = _clip(x[i, 0] + ux * step, model.wall_margin[i], w)
    yi = _clip(x[i, 1] + uy * step, model.wall_margin[i], h)
    moved = _norm(xi - x[i, 0], yi - x[i, 1])
    x[i, 0] = xi
    x[i, 1] = yi
    rest = depth - moved
    x[j, 0] = _clip(x[j, 0] - ux * rest, model.wall_margin[j], w)
    x[j, 1] = _clip(x[j, 1] - uy * rest, model.wall_margin[j], h)


@_jit
def _find_pairs(model, x, pairs, contact):
    """Pairs within contact + skin (into ``pairs``); marks bead contacts; (count, any hit)."""
    n_pairs, hit = 0, False
    m = x.shape[0]
    for i in range(m):
        for j in range(i + 1, m):
            ddx, ddy = x[i, 0] - x[j, 0], x[i, 1] - x[j, 1]
            limit = (model.radius[i] + model.radius[j]) - _CONTACT_TOLERANCE_UM
            reach = limit + _CONTACT_SKIN_UM
            if ddx * ddx + ddy * ddy >= reach * reach:
                continue  # far apart: no √ needed
            d = _norm(ddx, ddy)
            if d < limit:
                hit = True
                if i < model.n_beads:
                    contact[i, j] = True
            if d < reach:
                pairs[n_pairs, 0] = i
                pairs[n_pairs, 1] = j
                n_pairs += 1
    return n_pairs, hit


@_jit
def _resolve_contacts(model, x, drift, pairs, contact):
    """Walls, then symmetric Gauss–Seidel passes until no pair overlaps (≤ 100 passes)."""
    _clamp(model, x, drift)
    if x.shape[0] < 2:
        return
    for _ in range(_MAX_CONTACT_PASSES):
        n_pairs, hit = _find_pairs(model, x, pairs, contact)
        if not hit:
            return
        for p in range(n_pairs):
            _separate(model, x, pairs[p, 0], pairs[p, 1])
        for p in range(n_pairs - 1, -1, -1):
            _separate(model, x, pairs[p, 0], pairs[p, 1])


# --------------------------------------------------------------------------- the run


@_jit
def _record(log, row, x, trapped):
    for i in range(x.shape[0]):
        log.positions[row, i, 0] = x[i, 0]
        log.positions[row, i, 1] = x[i, 1]
    for b in range(trapped.shape[0]):
        log.trapped[row, b] = trapped[b]


@_jit
def _list_contacts(log):
    """Fill ``log.contact_pairs`` from ``log.contact`` in lexicographic order; the count."""
    count = 0
    for i in range(log.contact.shape[0]):
        for j in range(log.contact.shape[1]):
            if log.contact[i, j]:
                log.contact_pairs[count, 0] = i
                log.contact_pairs[count, 1] = j
                count += 1
    return count


@_jit
def _substeps(model, x, drift, trapped, ring_start, ring_path, noise, ext, has_ext, stop, log):
    """The substep loop of :func:`run_substeps`; returns (substeps integrated, escapes)."""
    m = x.shape[0]
    scratch = (np.empty((model.n_beads, 2)), np.empty((m, 2)))
    pairs = np.empty((max(m * (m - 1) // 2, 1), 2), np.int64)
    record = log.positions.shape[0] > 0
    n_escapes = np.int64(0)  # not Literal[int](0): one compiled _check_escapes
    ring = ring_start
    for s in range(ring_path.shape[0]):
        n_escapes = _check_escapes(model, s, x, ring, trapped, log, n_escapes)
        if record:
            _record(log, s, x, trapped)
        if stop and n_escapes > 0:
            return s, n_escapes
        end = ring_path[s]
        _step_bodies(model, x, drift, ring, end, noise[s], ext, has_ext, trapped, scratch)
        _resolve_contacts(model, x, drift, pairs, log.contact)
        log.times[s + 1] = log.times[s] + model.dt
        ring = end
    steps = ring_path.shape[0]
    n_escapes = _check_escapes(model, steps, x, ring, trapped, log, n_escapes)
    if record:
        _record(log, steps, x, trapped)
    return steps, n_escapes


@_jit
def run_substeps(
    model, x, drift, trapped, time, ring_start, ring_path, noise, ext, has_ext, stop_on_escape, log
):
    """Integrate ``len(ring_path)`` substeps of one world (the numpy path's ``World.run``).

    Args:
        model: The world's :class:`KernelModel`.
        x: ``(M, 2)`` body centres, µm; updated in place.
        drift: ``(M, 2)`` drift velocities (debris rows), µm/s; updated in place (bounces).
        trapped: ``(N,)`` trapped flags; updated in place (escapes).
        time: World time before the first substep, s.
        ring_start: ``(R, 2)`` ring centres before the first substep, µm.
        ring_path: ``(S, R, 2)`` ring centres at the end of every substep, µm.
        noise: ``(S, M, 2)`` standard normals (:func:`draw_noise`; any values without
            Brownian motion).
        ext: ``(M, 2)`` constant external force, pN; used when ``has_ext``.
        has_ext: Whether there is an external force.
        stop_on_escape: Stop right after the first substep that detects an escape.
        log: A :func:`new_log` of ``S`` substeps; times, escapes, contacts and (when it has
            rows) the trajectory are written into it.

    Returns:
        ``(substeps integrated, number of escapes, number of contact pairs)``.
    """
    log.times[0] = time
    log.contact.fill(False)
    done, n_escapes = _substeps(
        model, x, drift, trapped, ring_start, ring_path, noise, ext, has_ext, stop_on_escape, log
    )
    return done, n_escapes, _list_contacts(log)
