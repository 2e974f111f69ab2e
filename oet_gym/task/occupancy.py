"""Per-type occupancy maps (the paper's Fig. 3) and the target-centred observation (Fig. 4).

For a bead of type t, another trap of type u occupies every cell whose centre is closer than
``r_s[t][u]`` to that trap's centre (:func:`oet_gym.safe_distance.footprint_offsets`), so
the map of type t is free exactly where a type-t trap may stand. Impurities and free
(failed) beads are inflated by the bead's radius; static obstacle cells and cells too close
to the chamber wall for the bead are blocked.

Observations are cut from maps padded to twice the workspace side: the workspace sits at
offset ``(H // 2, W // 2)`` of a ``(2H, 2W)`` canvas whose padding is occupied, and the patch
of agent at cell ``(r, c)`` is ``canvas[r : r + H, c : c + W]``, which puts the agent at the
patch centre ``(H // 2, W // 2)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from oet_gym.actions import ACTION_DELTAS
from oet_gym.safe_distance import footprint_offsets
from oet_gym.task.grid import disc_cells_mask, wall_margin_mask

#: Observation channels.
CH_POSITION, CH_GOAL, CH_OCCUPANCY = 0, 1, 2
N_CHANNELS = 3


@dataclass
class OccupancyModel:
    """Precomputed footprints for one config; builds maps and observations per step.

    Attributes:
        grid_shape: ``(H, W)``.
        cell_um: Cell side in µm.
        safe_distances: ``(T, T)`` table in µm.
        bead_radii: ``(T,)`` bead radius per type in µm.
        obstacle_cells: ``(M, 2)`` static blocked cells.
    """

    grid_shape: tuple[int, int]
    cell_um: float
    safe_distances: np.ndarray
    bead_radii: np.ndarray
    obstacle_cells: np.ndarray

    def __post_init__(self) -> None:
        h, w = self.grid_shape
        n_types = len(self.bead_radii)
        self.offsets = [
            [footprint_offsets(float(self.safe_distances[t, u]), self.cell_um) for u in range(n_types)]
            for t in range(n_types)
        ]
        static = np.zeros(self.grid_shape, dtype=bool)
        if len(self.obstacle_cells):
            static[self.obstacle_cells[:, 0], self.obstacle_cells[:, 1]] = True
        #: Per type: static obstacles plus cells too close to the wall for the bead.
        self.static = np.stack(
            [static | wall_margin_mask(float(r), self.cell_um, self.grid_shape) for r in self.bead_radii]
        )
        #: Per type: the own footprint, drawn at the patch centre, to subtract from counts.
        self.own_stamp = np.zeros((n_types, h, w), dtype=np.int16)
        for t in range(n_types):
            off = self.offsets[t][t]
            rr, cc = off[:, 0] + h // 2, off[:, 1] + w // 2
            ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
            self.own_stamp[t, rr[ok], cc[ok]] = 1
        self._deltas = ACTION_DELTAS

    def footprint_counts(self, cells: np.ndarray, types: np.ndarray, present: np.ndarray) -> np.ndarray:
        """``(T, H, W)`` int16: for each type t, how many present traps' footprints cover a cell."""
        h, w = self.grid_shape
        n_types = len(self.bead_radii)
        counts = np.zeros((n_types, h * w), dtype=np.int64)
        for t in range(n_types):
            flat = []
            for u in range(n_types):
                sel = cells[present & (types == u)]
                if not len(sel):
                    continue
                off = self.offsets[t][u]
                rr = (sel[:, None, 0] + off[None, :, 0]).ravel()
                cc = (sel[:, None, 1] + off[None, :, 1]).ravel()
                ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
                flat.append(rr[ok] * w + cc[ok])
            if flat:
                counts[t] = np.bincount(np.concatenate(flat), minlength=h * w)
        return counts.reshape(n_types, h, w).astype(np.int16)

    def blocked_maps(self, discs_um: np.ndarray) -> np.ndarray:
        """``(T, H, W)`` bool: static obstacles, wall margins and discs inflated by each radius.

        Args:
            discs_um: ``(K, 3)`` free discs ``(x, y, radius)``: impurities and failed beads.
        """
        out = self.static.copy()
        if len(discs_um):
            for t, r in enumerate(self.bead_radii):
                out[t] |= disc_cells_mask(discs_um[:, :2], discs_um[:, 2] + r, self.cell_um, self.grid_shape)
        return out

    def observe(
        self,
        cells: np.ndarray,
        types: np.ndarray,
        goals: np.ndarray,
        counts: np.ndarray,
        blocked: np.ndarray,
        counted: np.ndarray,
        agents: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Target-centred maps and action masks.

        Args:
            cells: ``(N, 2)`` trap cells of all beads.
            types: ``(N,)`` type indices.
            goals: ``(N, 2)`` assigned goal cells.
            counts: Output of :meth:`footprint_counts`.
            blocked: Output of :meth:`blocked_maps`.
            counted: ``(N,)`` bool, True where the bead's own footprint is in ``counts``
                (and so must be removed from its own map).
            agents: Indices to observe (default all).

        Returns:
            ``maps`` ``(n, 3, H, W)`` float32 and ``action_mask`` ``(n, 9)`` int8.
        """
        h, w = self.grid_shape
        idx = np.arange(len(cells)) if agents is None else np.asarray(agents)
        n = len(idx)
        maps = np.zeros((n, N_CHANNELS, h, w), dtype=np.float32)
        masks = np.zeros((n, len(self._deltas)), dtype=np.int8)
        if n == 0:
            return maps, masks
        n_types = len(self.bead_radii)
        canvas = np.ones((n_types, 2 * h, 2 * w), dtype=np.int16)
        canvas[:, h // 2 : h // 2 + h, w // 2 : w // 2 + w] = counts + blocked.astype(np.int16) * 1000
        windows = np.lib.stride_tricks.sliding_window_view(canvas, (h, w), axis=(1, 2))
        sel_cells = cells[idx]
        sel_types = types[idx]
        patch = windows[sel_types, sel_cells[:, 0], sel_cells[:, 1]]
        patch = patch - self.own_stamp[sel_types] * counted[idx][:, None, None].astype(np.int16)
        occ = patch > 0
        maps[:, CH_OCCUPANCY] = occ
        maps[:, CH_POSITION, h // 2, w // 2] = 1.0
        rel = goals[idx] - sel_cells
        g_rc = project_to_patch(rel, (h, w))
        maps[np.arange(n), CH_GOAL, g_rc[:, 0], g_rc[:, 1]] = 1.0
        tr = h // 2 + self._deltas[:, 0]
        tc = w // 2 + self._deltas[:, 1]
        masks[:] = ~occ[:, tr, tc]
        masks[:, 0] = 1
        return maps, masks


def project_to_patch(rel: np.ndarray, patch_shape: tuple[int, int]) -> np.ndarray:
    """Patch cells of goals at offsets ``rel`` (``(n, 2)`` rows, cols) from the patch centre.

    A goal outside the patch is marked on the patch edge, on the straight line from the
    centre towards it (the paper's Fig. 4).
    """
    h, w = patch_shape
    centre = np.array([h // 2, w // 2])
    lo = -centre
    hi = np.array([h - 1, w - 1]) - centre
    rel = np.asarray(rel, dtype=np.float64).reshape(-1, 2)
    scale = np.ones(len(rel))
    for ax in range(2):
        with np.errstate(divide="ignore", invalid="ignore"):
            s_hi = np.where(rel[:, ax] > hi[ax], hi[ax] / rel[:, ax], 1.0)
            s_lo = np.where(rel[:, ax] < lo[ax], lo[ax] / rel[:, ax], 1.0)
        scale = np.minimum(scale, np.minimum(s_hi, s_lo))
    proj = np.rint(rel * scale[:, None]).astype(np.int64)
    proj = np.clip(proj, lo, hi)
    return proj + centre
