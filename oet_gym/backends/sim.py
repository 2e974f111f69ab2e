"""``SimBackend``: the physics backend (overdamped beads in ring traps, :mod:`oet_gym.sim`).

Each control period every switched-on trap moves linearly from where it is to its target
over ``config.substeps`` substeps of ``control_period_s / substeps``; the beads follow
through the force model of :mod:`oet_gym.sim.forces`, escape when the vertical DEP force
exceeds their weight by ``escape_force_pn`` (or when they leave their ring), and touch
each other and the debris as hard discs. Physics and parameters: ``docs/physics.md``.
"""

from __future__ import annotations

import numpy as np

from oet_gym.backends.base import BackendState, PhysicalEvent
from oet_gym.backends.debris import spawn_impurities
from oet_gym.config import OETConfig
from oet_gym.sim.world import ENGINES, RunResult, World

__all__ = ["SimBackend"]


class SimBackend:
    """The simulated chip behind the :class:`~oet_gym.backends.base.Backend` protocol.

    Bead ``i`` is held by trap (ring) ``i`` of its own type's geometry. Traps start centred
    on their beads and stay on until :meth:`release`.

    Args:
        config: The task configuration (physics, disturbances, workspace, control period).
        engine: Integrator of the world, ``"numba"`` or ``"numpy"`` (the reference); default
            :data:`oet_gym.sim.world.DEFAULT_ENGINE`.

    Raises:
        ValueError: if ``config`` is not an :class:`OETConfig` or ``engine`` is unknown.
    """

    deterministic = True

    def __init__(self, config: OETConfig, *, engine: str | None = None) -> None:
        if not isinstance(config, OETConfig):
            raise ValueError(f"config must be an OETConfig, got {type(config).__name__}")
        if engine is not None and engine not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
        self.config = config
        self.engine = engine
        self.substeps = config.substeps
        self.substep_s = config.control_period_s / self.substeps
        self._world: World | None = None

    @property
    def world(self) -> World:
        """The current :class:`~oet_gym.sim.world.World` (after :meth:`reset`)."""
        if self._world is None:
            raise RuntimeError("SimBackend: call reset() before using the world")
        return self._world

    def reset(
        self,
        bead_positions: np.ndarray,
        bead_types: np.ndarray,
        rng: np.random.Generator,
        *,
        debris: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> BackendState:
        """Place beads with their traps centred on them and spawn the impurities.

        Impurities (``config.disturbances.impurity_count``) get a radius and a drift speed
        uniform in the configured ranges, a uniform drift direction and a uniform position
        clear of every ring and of each other, all drawn from ``rng``.

        Args:
            bead_positions: ``(N, 2)`` bead (and trap) centres, µm.
            bead_types: ``(N,)`` type index of every bead.
            rng: The only source of randomness.
            debris: Optional explicit impurities ``(positions (K, 2), radii (K,),
                drift velocities (K, 2))`` instead of random ones (scripted scenes, tests).

        Raises:
            ValueError: on badly shaped positions or types, beads outside the workspace or
                overlapping, or impurities that do not fit.
        """
        cfg = self.config
        pos = np.asarray(bead_positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 2 or not np.isfinite(pos).all():
            raise ValueError(
                f"bead_positions must be a finite (N, 2) array in µm, got shape {pos.shape}"
            )
        types = np.asarray(bead_types)
        if types.shape != (len(pos),) or (len(pos) and not np.issubdtype(types.dtype, np.integer)):
            raise ValueError(
                f"bead_types must be {len(pos)} integer type indices, got {bead_types!r}"
            )
        types = types.astype(np.int64)
        if len(types) and (types.min() < 0 or types.max() >= cfg.n_types):
            raise ValueError(f"bead_types must lie in [0, {cfg.n_types}), got {types.tolist()}")
        if debris is None:
            imp = spawn_impurities(self.config, pos, types, rng)
            debris_pos, radii, vel = imp.positions, imp.radii, imp.velocities
        else:
            debris_pos, radii, vel = (np.asarray(a, dtype=np.float64) for a in debris)
        self._world = World(
            cfg.physics,
            cfg.bead_types,
            cfg.workspace_um,
            pos,
            types,
            debris_positions=debris_pos,
            debris_radii=radii,
            debris_velocities=vel,
            brownian=cfg.disturbances.brownian,
            substep_s=self.substep_s,
            engine=self.engine,
        )
        return self._state(())

    def step(self, trap_targets: np.ndarray, rng: np.random.Generator) -> BackendState:
        """Move every switched-on trap linearly to ``trap_targets`` over one control period.

        Raises:
            ValueError: if ``trap_targets`` is not a finite ``(N, 2)`` array.
        """
        world = self.world
        targets = np.asarray(trap_targets, dtype=np.float64)
        if targets.shape != (world.n_beads, 2) or not np.isfinite(targets).all():
            raise ValueError(
                f"trap_targets must be a finite ({world.n_beads}, 2) array in µm, "
                f"got shape {targets.shape}"
            )
        start = world.ring_positions
        end = np.where(world.ring_on[:, None], targets, start)
        frac = (np.arange(1, self.substeps + 1) / self.substeps)[:, None, None]
        path = start[None] + frac * (end - start)[None]
        # Switched-off traps already stay where they are: no need for run_path's masking.
        result = world.run(path, rng)
        return self._state(self._events(result))

    def run_path(
        self,
        trap_path: np.ndarray,
        rng: np.random.Generator,
        *,
        stop_on_escape: bool = False,
        record: bool = False,
    ) -> tuple[BackendState, RunResult]:
        """Advance ``len(trap_path)`` substeps with the traps on an explicit trajectory.

        Args:
            trap_path: ``(S, N, 2)`` trap centres at the end of each substep, µm (entries of
                switched-off traps are ignored).
            rng: The only source of randomness.
            stop_on_escape: Stop at the first escape (the calibration's "boundary moment").
            record: Keep the per-substep trajectory in the returned :class:`RunResult`.

        Returns:
            The state after the run (its events cover the whole run) and the raw
            :class:`~oet_gym.sim.world.RunResult`.

        Raises:
            ValueError: on a badly shaped or non-finite ``trap_path``.
        """
        world = self.world
        path = np.asarray(trap_path, dtype=np.float64)
        if path.ndim != 3 or path.shape[1:] != (world.n_beads, 2):
            raise ValueError(f"trap_path must have shape (S, {world.n_beads}, 2), got {path.shape}")
        on = world.ring_on
        path = np.where(on[None, :, None], path, world.ring_positions[None])
        result = world.run(path, rng, stop_on_escape=stop_on_escape, record=record)
        return self._state(self._events(result)), result

    def _events(self, result: RunResult) -> tuple[PhysicalEvent, ...]:
        n = self.world.n_beads
        events = [PhysicalEvent("escape", e.bead, detail=e.cause) for e in result.escapes]
        for i, j in result.contacts:
            if j < n:
                events.append(
                    PhysicalEvent("collision", i, other=j, detail=f"bead {i} touched bead {j}")
                )
            else:
                events.append(
                    PhysicalEvent(
                        "collision",
                        i,
                        other=-(j - n + 1),
                        detail=f"bead {i} touched impurity {j - n}",
                    )
                )
        return tuple(events)

    def release(self, beads: np.ndarray) -> None:
        """Switch off the traps of the given bead indices; those beads float free.

        Raises:
            ValueError: on an index out of range.
        """
        idx = np.asarray(beads, dtype=np.int64).reshape(-1)
        n = self.world.n_beads
        if idx.size and (idx.min() < 0 or idx.max() >= n):
            raise ValueError(f"release: bead indices must lie in [0, {n}), got {idx.tolist()}")
        self.world.release_beads(idx)

    def state(self) -> BackendState:
        """The current state, with no events."""
        return self._state(())

    def close(self) -> None:
        """Drop the world (nothing else to release)."""
        self._world = None

    def _state(self, events: tuple[PhysicalEvent, ...]) -> BackendState:
        w = self.world
        return BackendState(
            bead_positions=w.bead_positions,
            trap_positions=w.ring_positions,
            trapped=w.trapped,
            trap_on=w.ring_on,
            debris_positions=w.debris_positions,
            debris_radii=w.debris_radii,
            time_s=w.time_s,
            events=events,
        )
