"""``KinematicBackend``: beads follow their traps ideally (optional Gaussian offset).

For fast RL and planning experiments. There are no forces: a trapped bead sits at its trap
centre plus ``N(0, position_noise_um²)`` per axis, impurities drift in straight lines and
bounce off the walls (with Brownian steps if enabled), released beads stay where they are.
All escapes and collisions then come from the task's safe-distance predicate.
"""

from __future__ import annotations

import numpy as np

from oet_gym.backends.base import BackendState
from oet_gym.backends.debris import spawn_impurities
from oet_gym.config import OETConfig

__all__ = ["KinematicBackend"]


class KinematicBackend:
    """Ideal trap following; see the module docstring."""

    deterministic = True

    def __init__(self, config: OETConfig) -> None:
        """Create the backend for ``config``."""
        self.config = config
        self._radii = np.array([b.radius_um for b in config.bead_types])
        self._traps = np.zeros((0, 2))
        self._beads = np.zeros((0, 2))
        self._on = np.zeros(0, dtype=bool)
        self._types = np.zeros(0, dtype=np.int64)
        self._debris = np.zeros((0, 2))
        self._debris_r = np.zeros(0)
        self._debris_v = np.zeros((0, 2))
        self._time = 0.0

    def reset(
        self, bead_positions: np.ndarray, bead_types: np.ndarray, rng: np.random.Generator
    ) -> BackendState:
        """Place beads and traps at ``bead_positions``; spawn impurities."""
        bead_positions = np.asarray(bead_positions, dtype=np.float64)
        if (
            bead_positions.ndim != 2
            or bead_positions.shape[1] != 2
            or not np.isfinite(bead_positions).all()
        ):
            raise ValueError(
                f"bead_positions must be a finite (N, 2) array, got shape {bead_positions.shape}"
            )
        self._types = np.asarray(bead_types, dtype=np.int64)
        self._traps = bead_positions.copy()
        self._beads = bead_positions.copy()
        self._on = np.ones(len(bead_positions), dtype=bool)
        self._time = 0.0
        imp = spawn_impurities(self.config, bead_positions, self._types, rng)
        self._debris, self._debris_r, self._debris_v = (
            imp.positions.copy(),
            imp.radii,
            imp.velocities.copy(),
        )
        self._noise(rng)
        return self._state(())

    def step(self, trap_targets: np.ndarray, rng: np.random.Generator) -> BackendState:
        """Jump switched-on traps (and their beads) to ``trap_targets``; drift impurities."""
        trap_targets = np.asarray(trap_targets, dtype=np.float64)
        if trap_targets.shape != self._traps.shape or not np.isfinite(trap_targets).all():
            raise ValueError(
                f"trap_targets must be a finite {self._traps.shape} array, got {trap_targets.shape}"
            )
        dt = self.config.control_period_s
        self._traps[self._on] = trap_targets[self._on]
        self._noise(rng)
        if len(self._debris):
            d = self.config.disturbances
            self._debris += self._debris_v * dt
            if d.brownian:
                diff = np.array([self.config.physics.diffusion(r) for r in self._debris_r])
                self._debris += (
                    rng.normal(size=self._debris.shape) * np.sqrt(2.0 * diff * dt)[:, None]
                )
            w, h = self.config.workspace_um
            for ax, size in ((0, w), (1, h)):
                lo, hi = self._debris_r, size - self._debris_r
                low, high = self._debris[:, ax] < lo, self._debris[:, ax] > hi
                self._debris[:, ax] = np.where(
                    low, 2 * lo - self._debris[:, ax], self._debris[:, ax]
                )
                self._debris[:, ax] = np.where(
                    high, 2 * hi - self._debris[:, ax], self._debris[:, ax]
                )
                self._debris_v[low | high, ax] *= -1.0
                self._debris[:, ax] = np.clip(self._debris[:, ax], lo, hi)
        self._time += dt
        return self._state(())

    def release(self, beads: np.ndarray) -> None:
        """Switch off traps; the beads stay where they are."""
        self._on[np.asarray(beads, dtype=np.int64)] = False

    def close(self) -> None:
        """Nothing to release."""

    def _noise(self, rng: np.random.Generator) -> None:
        sigma = self.config.disturbances.position_noise_um
        on = self._on
        self._beads[on] = self._traps[on]
        if sigma > 0 and on.any():
            self._beads[on] += rng.normal(scale=sigma, size=(int(on.sum()), 2))

    def _state(self, events: tuple) -> BackendState:
        return BackendState(
            bead_positions=self._beads,
            trap_positions=self._traps,
            trapped=self._on,
            trap_on=self._on,
            debris_positions=self._debris,
            debris_radii=self._debris_r,
            time_s=self._time,
            events=events,
        )
