"""Impurity spawning shared by the simulated backends."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from oet_gym.config import OETConfig

#: Clearance (µm) between a spawned impurity and any ring's outer edge or other impurity.
SPAWN_CLEARANCE_UM = 1.0
#: Candidate positions drawn per impurity before giving up.
_SPAWN_TRIES = 2000


@dataclass(frozen=True)
class Impurities:
    """Initial impurities: ``positions`` (K, 2) µm, ``radii`` (K,), ``velocities`` (K, 2) µm/s."""

    positions: np.ndarray
    radii: np.ndarray
    velocities: np.ndarray


def spawn_impurities(
    config: OETConfig, bead_positions: np.ndarray, bead_types: np.ndarray, rng: np.random.Generator
) -> Impurities:
    """Draw ``config.disturbances.impurity_count`` impurities clear of the beads' rings.

    Radius and drift speed are uniform in their configured ranges, the drift direction
    uniform. Each impurity lies inside the workspace, outside every ring's lit annulus
    (so it is neither pushed by light at once nor on top of a bead, which the task would
    count as a collision) and apart from the earlier impurities, with
    ``SPAWN_CLEARANCE_UM`` to spare.

    Raises:
        ValueError: if an impurity cannot be placed (too many or too large for the space).
    """
    d = config.disturbances
    k = d.impurity_count
    if k == 0:
        return Impurities(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)))
    ph = config.physics
    w, h = config.workspace_um
    beads = np.asarray(bead_positions, dtype=np.float64).reshape(-1, 2)
    ring_out = np.array([ph.ring_outer_radius(b) for b in config.bead_types])[
        np.asarray(bead_types, dtype=np.int64)
    ]
    radii = rng.uniform(*d.impurity_radius_um, size=k)
    speed = rng.uniform(*d.impurity_drift_um_s, size=k)
    angle = rng.uniform(0.0, 2.0 * np.pi, size=k)
    placed: list[np.ndarray] = []
    for i, r in enumerate(radii.tolist()):
        if 2 * r >= min(w, h):
            raise ValueError(
                f"impurity radius {r:.3g} µm does not fit the {w:g}×{h:g} µm workspace"
            )
        cand = np.column_stack(
            [rng.uniform(r, w - r, _SPAWN_TRIES), rng.uniform(r, h - r, _SPAWN_TRIES)]
        )
        ok = np.ones(_SPAWN_TRIES, dtype=bool)
        if len(beads):
            dist = np.linalg.norm(cand[:, None, :] - beads[None, :, :], axis=-1)
            ok &= (dist >= ring_out[None, :] + r + SPAWN_CLEARANCE_UM).all(axis=1)
        if placed:
            dist = np.linalg.norm(cand[:, None, :] - np.array(placed)[None, :, :], axis=-1)
            ok &= (dist >= radii[: len(placed)][None, :] + r + SPAWN_CLEARANCE_UM).all(axis=1)
        if not ok.any():
            raise ValueError(
                f"disturbances.impurity_count={k}: no free position for impurity {i} "
                f"(radius {r:.3g} µm) after {_SPAWN_TRIES} tries; lower the count"
            )
        placed.append(cand[int(np.argmax(ok))])
    velocities = np.column_stack([speed * np.cos(angle), speed * np.sin(angle)])
    return Impurities(np.array(placed), radii, velocities)
