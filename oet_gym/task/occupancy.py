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
from oet_gym.task import _kernels
from oet_gym.task.grid import inflated_disc_masks, wall_margin_mask

#: Observation channels.
CH_POSITION, CH_GOAL, CH_OCCUPANCY = 0, 1, 2
N_CHANNELS = 3


#: Value added to the occupancy canvas for blocked cells (padding, obstacles, wall
#: margins, inflated impurities); footprint counts never reach it.
BLOCKED = _kernels.BLOCKED


@dataclass
class OccupancyModel:
    """Precomputed footprints for one config; builds occupancy canvases and observations.

    The occupancy of every type lives on one padded integer canvas ``(T, Hc, Wc)``: the
    workspace at offset ``(pad_r, pad_c)``, footprint counts of the traps inside, and
    ``BLOCKED`` on the padding, static obstacles, wall margins and inflated discs. A cell
    is occupied for type t when its canvas value is > 0 (after removing the bead's own
    footprint from its own view).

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
            [
                footprint_offsets(float(self.safe_distances[t, u]), self.cell_um, max(h, w))
                for u in range(n_types)
            ]
            for t in range(n_types)
        ]
        reach = max(int(np.abs(o).max(initial=0)) for row in self.offsets for o in row)
        self.pad_r = max(h // 2, reach + 1)
        self.pad_c = max(w // 2, reach + 1)
        hc, wc = h + 2 * self.pad_r, w + 2 * self.pad_c
        self.canvas_shape = (n_types, hc, wc)
        #: offsets[t][u] as one padded (T, T, K, 2) array with the valid lengths (T, T).
        k_max = max(len(o) for row in self.offsets for o in row)
        self._offsets = np.zeros((n_types, n_types, max(k_max, 1), 2), dtype=np.int64)
        self._n_offsets = np.zeros((n_types, n_types), dtype=np.int64)
        for t in range(n_types):
            for u in range(n_types):
                off = self.offsets[t][u]
                self._offsets[t, u, : len(off)] = off
                self._n_offsets[t, u] = len(off)
        static = np.zeros(self.grid_shape, dtype=bool)
        if len(self.obstacle_cells):
            static[self.obstacle_cells[:, 0], self.obstacle_cells[:, 1]] = True
        #: Per type: static obstacles plus cells too close to the wall for the bead.
        self.static = np.stack(
            [
                static | wall_margin_mask(float(r), self.cell_um, self.grid_shape)
                for r in self.bead_radii
            ]
        )
        self._static_canvas = np.full(self.canvas_shape, BLOCKED, dtype=np.int32)
        self._static_canvas[:, self.pad_r : self.pad_r + h, self.pad_c : self.pad_c + w] = (
            self.static * BLOCKED
        )
        #: Per type: the own footprint drawn around the patch centre, to remove from a view.
        self.own_stamp = np.zeros((n_types, h, w), dtype=np.int64)
        for t in range(n_types):
            off = self.offsets[t][t]
            rr, cc = off[:, 0] + h // 2, off[:, 1] + w // 2
            ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
            self.own_stamp[t, rr[ok], cc[ok]] = 1
        self._own_mask = self.own_stamp > 0
        self._deltas = ACTION_DELTAS
        #: Per type: the patch cells of the own footprint, padded, and their numbers.
        own = [np.argwhere(self._own_mask[t]) for t in range(n_types)]
        self._own_cells = np.zeros((n_types, max(max(len(o) for o in own), 1), 2), np.int64)
        self._n_own = np.array([len(o) for o in own], dtype=np.int64)
        for t, o in enumerate(own):
            self._own_cells[t, : len(o)] = o
        self._scratch = np.empty(self.canvas_shape, dtype=np.int32)
        self._no_disc_masks = np.zeros((0, h, w), dtype=bool)

    def disc_masks(self, discs_um: np.ndarray) -> np.ndarray:
        """``(T, H, W)`` bool: free discs ``(x, y, radius)`` inflated by each type's radius."""
        return inflated_disc_masks(
            discs_um[:, :2], discs_um[:, 2], self.bead_radii, self.cell_um, self.grid_shape
        )

    def canvas(
        self,
        cells: np.ndarray,
        types: np.ndarray,
        present: np.ndarray,
        discs: np.ndarray | None = None,
    ) -> np.ndarray:
        """The ``(T, Hc, Wc)`` occupancy canvas (see the class docstring).

        Args:
            cells: ``(N, 2)`` trap cells.
            types: ``(N,)`` type indices.
            present: ``(N,)`` bool, traps that occupy space (active and arrived beads).
            discs: Optional ``(T, H, W)`` bool from :meth:`disc_masks`.
        """
        out = self._static_canvas.copy()
        _kernels.add_footprints(
            out, cells, types, present, self._offsets, self._n_offsets, self.pad_r, self.pad_c
        )
        if discs is not None:
            h, w = self.grid_shape
            out[:, self.pad_r : self.pad_r + h, self.pad_c : self.pad_c + w] += discs * BLOCKED
        return out

    def blocked_at(self, canvas: np.ndarray, cells: np.ndarray, types: np.ndarray) -> np.ndarray:
        """``(N,)`` bool: the bead's cell is blocked for its type (obstacle, wall, impurity)."""
        return canvas[types, cells[:, 0] + self.pad_r, cells[:, 1] + self.pad_c] >= BLOCKED

    def observe(
        self,
        canvas: np.ndarray,
        cells: np.ndarray,
        types: np.ndarray,
        goals: np.ndarray,
        counted: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Target-centred maps and action masks of every bead.

        Args:
            canvas: Output of :meth:`canvas`.
            cells: ``(N, 2)`` trap cells of all beads.
            types: ``(N,)`` type indices.
            goals: ``(N, 2)`` assigned goal cells.
            counted: ``(N,)`` bool, True where the bead's own footprint is in the canvas
                (and so must be removed from its own view).

        Returns:
            ``maps`` ``(N, 3, H, W)`` float32 and ``action_mask`` ``(N, 9)`` int8.
        """
        h, w = self.grid_shape
        n = len(cells)
        maps = np.empty((n, N_CHANNELS, h, w), dtype=np.float32)  # the kernel writes it all
        masks = np.empty((n, len(self._deltas)), dtype=np.int8)
        # Occupied = some footprint or block covers the cell; inside the bead's own footprint
        # its own trap contributes exactly 1, so there it takes a count above 1.
        _kernels.observe(
            canvas,
            cells,
            types,
            goals,
            counted,
            self._own_mask,
            self.pad_r,
            self.pad_c,
            self._deltas,
            maps,
            masks,
        )
        return maps, masks

    def observe_all(
        self,
        cells: np.ndarray,
        types: np.ndarray,
        goals: np.ndarray,
        status: np.ndarray,
        discs: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Observations of every bead from the bead status, in one compiled call.

        The same as :meth:`canvas` with the active and arrived traps present, then
        :meth:`observe` with them counted, then the mask "STOP only" for beads that are done.

        Args:
            cells: ``(N, 2)`` trap cells of all beads.
            types: ``(N,)`` type indices.
            goals: ``(N, 2)`` assigned goal cells.
            status: ``(N,)`` bead status (``oet_gym.task.snapshot.ACTIVE`` …).
            discs: Optional ``(T, H, W)`` bool from :meth:`disc_masks`.

        Returns:
            ``maps`` ``(N, 3, H, W)`` float32, ``action_mask`` ``(N, 9)`` int8 and the masks
            as bits ``(N,)`` int64 (bit ``a`` set when action ``a`` is allowed).
        """
        h, w = self.grid_shape
        n = len(cells)
        maps = np.empty((n, N_CHANNELS, h, w), dtype=np.float32)
        masks = np.empty((n, len(self._deltas)), dtype=np.int8)
        codes = np.empty(n, dtype=np.int64)
        _kernels.observe_all(
            self._static_canvas,
            self._no_disc_masks if discs is None else discs,
            cells,
            types,
            goals,
            status,
            self._offsets,
            self._n_offsets,
            self._own_cells,
            self._n_own,
            self.pad_r,
            self.pad_c,
            self._deltas,
            self._scratch,
            maps,
            masks,
            codes,
        )
        return maps, masks, codes


def project_to_patch(rel: np.ndarray, patch_shape: tuple[int, int]) -> np.ndarray:
    """Patch cells of goals at offsets ``rel`` (``(n, 2)`` rows, cols) from the patch centre.

    A goal outside the patch is marked on the patch edge, on the straight line from the
    centre towards it (the paper's Fig. 4). The numpy reference of what the compiled
    :func:`oet_gym.task._kernels.observe` draws (the tests check they agree).
    """
    h, w = patch_shape
    centre = np.array([h // 2, w // 2])
    hi = np.array([h - 1, w - 1]) - centre
    rel = np.asarray(rel, dtype=np.float64).reshape(-1, 2)
    # Largest per-axis overshoot ratio: |rel| / bound on the side rel points to (≥ 1 outside).
    bound = np.where(rel > 0, hi, centre).astype(np.float64)
    ratio = np.abs(rel) / np.maximum(bound, 1e-12)
    scale = 1.0 / np.maximum(ratio.max(axis=1), 1.0)
    proj = np.rint(rel * scale[:, None]).astype(np.int64)
    return np.clip(proj, -centre, hi) + centre
