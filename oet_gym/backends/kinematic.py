"""``KinematicBackend``: beads follow their traps ideally (optional Gaussian offset).

For fast RL and planning experiments. There are no forces: a trapped bead sits at its trap
centre plus ``N(0, position_noise_um²)`` per axis, impurities drift in straight lines and
bounce off the walls (with Brownian steps if enabled), released beads stay where they are.
All escapes and collisions then come from the task's safe-distance predicate.
"""

from __future__ import annotations

import numpy as np

from oet_gym.backends.base import BackendState, frozen_state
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
        self._all_on = True
        self._types = np.zeros(0, dtype=np.int64)
        self._debris = np.zeros((0, 2))
        self._debris_r = _frozen(np.zeros(0))
        self._no_debris = _frozen(np.zeros((0, 2)))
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
        self._traps = _frozen(bead_positions.copy())
        self._beads = self._traps
        self._on = _frozen(np.ones(len(bead_positions), dtype=bool))
        self._all_on = True
        self._time = 0.0
        imp = spawn_impurities(self.config, bead_positions, self._types, rng)
        self._debris, self._debris_r, self._debris_v = (
            imp.positions.copy(),
            _frozen(imp.radii.copy()),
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
        if self._all_on:
            self._traps = _frozen(trap_targets.copy())
        else:
            self._traps = _frozen(np.where(self._on[:, None], trap_targets, self._traps))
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
        on = self._on.copy()
        on[np.asarray(beads, dtype=np.int64)] = False
        self._on = _frozen(on)
        self._all_on = bool(on.all())

    def close(self) -> None:
        """Nothing to release."""

    def _noise(self, rng: np.random.Generator) -> None:
        """Trapped beads sit on their traps (plus noise); released beads stay put."""
        sigma = self.config.disturbances.position_noise_um
        on = self._on
        beads = self._traps
        if sigma > 0 and on.any():
            beads = self._traps.copy()
            beads[on] += rng.normal(scale=sigma, size=(int(on.sum()), 2))
        if not self._all_on:
            beads = np.where(on[:, None], beads, self._beads)
        self._beads = _frozen(beads) if beads.flags.writeable else beads

    def _state(self, events: tuple) -> BackendState:
        if len(self._debris):  # impurities move in place: hand over copies
            debris = _frozen(self._debris.copy())
        else:
            debris = self._no_debris
        return frozen_state(
            bead_positions=self._beads,
            trap_positions=self._traps,
            trapped=self._on,
            trap_on=self._on,
            debris_positions=debris,
            debris_radii=self._debris_r,
            time_s=self._time,
            events=events,
        )


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr
