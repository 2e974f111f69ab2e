"""Impurity spawning shared by the simulated backends."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from oet_gym.config import OETConfig

_TRIES = 200


@dataclass(frozen=True)
class Impurities:
    """Initial impurities: ``positions`` (K, 2) µm, ``radii`` (K,), ``velocities`` (K, 2) µm/s."""

    positions: np.ndarray
    radii: np.ndarray
    velocities: np.ndarray


def spawn_impurities(
    config: OETConfig, bead_positions: np.ndarray, bead_radii: np.ndarray, rng: np.random.Generator
) -> Impurities:
    """Draw ``config.disturbances.impurity_count`` impurities clear of the beads.

    Radius and drift speed are uniform in their configured ranges, the drift direction
    uniform. Each impurity is placed inside the workspace and at least one cell plus the
    two radii away from every bead and earlier impurity, so no bead starts on an impurity
    (which the task would count as a collision).

    Raises:
        ValueError: if the impurities cannot be placed (too many for the free space).
    """
    d = config.disturbances
    k = d.impurity_count
    if k == 0:
        return Impurities(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)))
    w, h = config.workspace_um
    radii = rng.uniform(*d.impurity_radius_um, size=k)
    speed = rng.uniform(*d.impurity_drift_um_s, size=k)
    angle = rng.uniform(0.0, 2.0 * np.pi, size=k)
    occupied = [np.asarray(bead_positions, dtype=np.float64).reshape(-1, 2)]
    occupied_r = [np.asarray(bead_radii, dtype=np.float64).reshape(-1)]
    positions = np.zeros((k, 2))
    for i, r in enumerate(radii):
        centres = np.concatenate(occupied)
        clear = np.concatenate(occupied_r) + r + config.cell_um
        for _ in range(_TRIES):
            p = np.array([rng.uniform(r, w - r), rng.uniform(r, h - r)])
            if not len(centres) or (np.hypot(*(centres - p).T) >= clear).all():
                break
        else:
            raise ValueError(
                f"could not place impurity {i} of disturbances.impurity_count={k} clear of the beads; "
                "use fewer or smaller impurities"
            )
        positions[i] = p
        occupied.append(p[None, :])
        occupied_r.append(np.array([r]))
    velocities = np.column_stack([speed * np.cos(angle), speed * np.sin(angle)])
    return Impurities(positions, radii, velocities)
