"""Imitation training of IHVIN-GAT on an expert data set (``oet train``).

Read top to bottom: configuration, data (scenes), augmentation, loss, validation, DAgger,
checkpoints, and :func:`train`, the loop that ties them together.

* A *scene* is one env step of one case: every active bead's observation maps, its cell,
  type and expert action, and the r_s table of the case. A *batch* is ``batch_size``
  scenes (default 64, the paper's batch), padded to the largest bead count of the batch;
  the loss is the cross-entropy of the expert actions averaged over the real beads of the
  batch (padding masked out).
* Each scene of a batch is transformed by one of the 8 dihedral symmetries, drawn per
  scene: maps by :func:`oet_gym.actions.transform_grid` (occupancy filled with 1 as outside
  the workspace), cells rotated about the workspace centre with the same matrix, actions
  by :func:`oet_gym.actions.dihedral_action_permutations`.
* After every epoch: rollout success rate (greedy policy) on the first ``val_cases``
  validation cases of the data set, the cross-entropy on the validation split, a training
  checkpoint ``last.pt`` (model, optimizer, RNG states, DAgger buffer, history) and, if the
  epoch is the best so far (higher success rate, then lower validation loss), the model in
  ``best.pt`` (an :meth:`IHVINGAT.save` file, loadable by :meth:`IHVINGATPolicy.load`).
* DAgger (``dagger_rounds``): after each of the first ``dagger_rounds`` epochs the current
  policy runs on ``dagger_cases`` fresh cases drawn like the training ones; each visited
  step is relabelled by the expert (``make_policy(expert)`` acting on the same observations
  and infos) and the scenes join an in-memory buffer trained on with the data set (saved in
  ``last.pt``, so a resumed run has it too).

Everything random derives from ``seed`` (model initialisation from ``torch.manual_seed``;
the scene order and symmetries of epoch ``e`` from ``numpy.random.default_rng([seed, e])``),
so on CPU two runs with the same seed give identical weights, and ``resume=True`` continues
from ``last.pt`` exactly as if it had not stopped.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor
from tqdm.auto import tqdm

from oet_agents.dataset import DatasetError, ExpertDataset, load_manifest
from oet_agents.ihvin.config import IHVINGATConfig
from oet_agents.ihvin.model import IHVINGAT
from oet_agents.ihvin.policy import IHVINGATPolicy
from oet_gym.actions import (
    ACTION_DELTAS,
    ACTION_LENGTHS,
    DIHEDRAL_MATRICES,
    dihedral_action_permutations,
    transform_grid,
)
from oet_gym.safe_distance import min_distance_during_moves

__all__ = [
    "INIT_FREE_FIELDS",
    "Scene",
    "TrainConfig",
    "TrainError",
    "TrainResult",
    "augment_scene",
    "batch_loss",
    "collate",
    "load_scenes",
    "scene_targets",
    "train",
]

LR_SCHEDULES = ("constant", "cosine")
TARGETS = ("expert", "safe-ties")
#: The decodings the validation and DAgger rollouts may use (:class:`IHVINGATPolicy`'s).
ROLLOUT_DECODES = ("argmax", "sample")
IGNORE = -100  # label of padding beads (ignored by the cross-entropy)
_DAGGER_STREAM = 3  # SeedSequence([seed, 3, round, i]): never a data set split (0, 1, 2)


class TrainError(ValueError):
    """Training cannot start: empty data set, bad shard, mismatching checkpoint."""


# ---------------------------------------------------------------------- configuration
@dataclass
class TrainConfig:
    """Everything that fixes a training run.

    Attributes:
        data: The expert data set folder (``oet dataset --out``).
        out: Folder of ``last.pt`` (training state), ``best.pt`` (best model) and
            ``history.json``.
        epochs: Passes over the training scenes (data set plus DAgger buffer).
        batch_size: Scenes (env steps) per batch.
        lr: Adam's learning rate.
        seed: Seed of initialisation, order and augmentation.
        augment: Draw one of the 8 dihedral symmetries per scene (else the identity).
        val_cases: Validation cases rolled out per epoch (0: no rollouts).
        dagger_rounds: DAgger rounds, one after each of the first epochs.
        dagger_cases: Cases rolled out per DAgger round.
        expert: Expert that relabels DAgger states (``make_policy`` name).
        dagger_time_limit_s: The expert's time limit per relabelled step (None: the data
            set's ``time_limit_s``). The policy's own states can be far harder to plan
            than the expert's; the expert's fallback chain keeps each call within it.
        dagger_max_steps: Cut DAgger rollouts after this many steps (None: the task's
            step limit); a policy that is stuck repeats its states.
        max_scenes: Use at most this many training scenes of the data set (None: all).
        epoch_scenes: Scenes per epoch, drawn afresh (without replacement) from all the
            training scenes each epoch (None: every scene, one full pass). Shorter epochs
            validate and checkpoint more often on a slow machine.
        val_scenes: Compute the validation loss on the first this many validation scenes
            (None: all of them).
        model: Fields of :class:`IHVINGATConfig` (``grid_shape`` and ``n_types`` are taken
            from the data set when not given).
        init: Start from the weights of this :meth:`IHVINGAT.save` file (``best.pt`` of an
            earlier run, or a shipped checkpoint) instead of a fresh initialisation; its
            architecture must match ``model`` and the data set (the error names the field
            that differs), except in :data:`INIT_FREE_FIELDS`, which change no weight: a
            model trained with 8 fine value-iteration steps can be fine-tuned with 16.
            Fine-tuning and continuing a stopped run with a new schedule.
        init_buffers: ``last.pt`` files of earlier runs whose DAgger buffers start this
            run's (DAgger's aggregation across stages: the states that earlier policies
            visited, relabelled by the expert, stay in the training set). They join this
            run's buffer, so its ``last.pt`` holds them too and a later stage needs only
            this run's. Read once, at the start; a resumed run has them in its own state.
        lr_schedule: ``"constant"`` (``lr`` throughout) or ``"cosine"`` (``lr`` decays along
            a half cosine to ``lr_min`` over the ``epochs`` epochs, updated every batch).
        lr_min: The final learning rate of the cosine schedule.
        targets: ``"expert"``: the cross-entropy of the expert's action. ``"safe-ties"``:
            the log-likelihood of the set of moves that tie with the expert's on its own
            path cost and keep r_s from the other beads' expert moves (see
            :func:`scene_targets`); the expert breaks those ties by search order, which no
            local observation shows and no dihedral symmetry preserves.
        unsafe_weight: Weight of the penalty ``-log(1 - P(unsafe moves))``: the moves that
            would bring the bead inside r_s of another bead's expert move (0: none).
        mask_logits: Train on the logits masked as the policy masks them (moves out of the
            workspace or into occupied cells get probability 0; the expert's own move and
            STOP stay allowed).
        conflict_weight: Weight of the expected number of *joint* conflicts per bead under
            the model's own masked policies (:func:`scene_conflicts`: two beads whose moves,
            drawn independently from their predicted distributions, bring them inside r_s;
            0: none). Unlike ``unsafe_weight`` it does not assume that the other bead makes
            its expert move; the argmax policy's beads all follow the model.
        rollout_decode: The raw policy that the validation and DAgger rollouts run:
            ``"argmax"`` or ``"sample"`` (each bead draws its move from its masked softmax,
            seeded by the case; the policy the conflict loss's expectation is about).
        rollout_min_prob: With ``rollout_decode="sample"``: the rollouts draw only among
            the moves at least this likely (``IHVINGATPolicy(min_prob=...)``), so that the
            DAgger states are those of the policy run with that cut (0: none).
        rollout_hold_sealing: The rollouts hold back the arrivals that wall another bead
            off from its goals (``IHVINGATPolicy(hold_sealing=True)``), so that the DAgger
            states include those of beads held next to their goals.
        rollout_make_way: With ``rollout_hold_sealing``: a held bead makes way for up to
            this many steps for the bead it would wall in (``IHVINGATPolicy(make_way=...)``;
            0: no).
        rollout_let_pass: With ``rollout_make_way``: the bead made way for takes its
            static path once the other stands clear (``IHVINGATPolicy(let_pass=True)``).
        rollout_unblock: With ``rollout_make_way``: the beads in the way of a bead stalled
            for this many steps make way for it (``IHVINGATPolicy(unblock=...)``; 0: no).
        rollout_workspace_paths: The rollouts' path features see the whole workspace
            (``IHVINGATPolicy(workspace_paths=True)``; needs a model with path features).
        rollout_safe_draws: With ``rollout_decode="sample"``: the rollouts' draws keep
            r_s between the beads (``IHVINGATPolicy(safe_draws=True)``).
        rollout_detour_after: The rollouts' beads leave their shortest static paths only
            after this many steps without progress with those moves blocked
            (``IHVINGATPolicy(detour_after=...)``; 0: no such limit).
        rollout_yield_arrivals: With ``rollout_make_way``: an arrival that would make
            another bead's static path this many cells longer waits and makes way for it
            (``IHVINGATPolicy(yield_arrivals=...)``; 0: no).
        rollout_detour_routes: With ``rollout_detour_after``: a stuck bead's detours only
            along a shortest way round the standing beads
            (``IHVINGATPolicy(detour_routes=True)``).
        progress: Show tqdm progress bars.
    """

    data: str
    out: str
    epochs: int = 10
    batch_size: int = 64
    lr: float = 1e-3
    seed: int = 0
    augment: bool = True
    val_cases: int = 5
    dagger_rounds: int = 0
    dagger_cases: int = 4
    expert: str = "ecbs"
    dagger_time_limit_s: float | None = 1.0
    dagger_max_steps: int | None = 60
    max_scenes: int | None = None
    epoch_scenes: int | None = None
    val_scenes: int | None = None
    model: dict[str, Any] = field(default_factory=dict)
    init: str | None = None
    init_buffers: tuple[str, ...] = ()
    lr_schedule: str = "constant"
    lr_min: float = 0.0
    targets: str = "expert"
    unsafe_weight: float = 0.0
    mask_logits: bool = False
    conflict_weight: float = 0.0
    rollout_decode: str = "argmax"
    rollout_min_prob: float = 0.0
    rollout_hold_sealing: bool = False
    rollout_make_way: int = 0
    rollout_let_pass: bool = False
    rollout_unblock: int = 0
    rollout_workspace_paths: bool = False
    rollout_safe_draws: bool = False
    rollout_detour_after: int = 0
    rollout_yield_arrivals: int = 0
    rollout_detour_routes: bool = False
    progress: bool = True

    def __post_init__(self) -> None:
        if self.lr_schedule not in LR_SCHEDULES:
            raise TrainError(
                f"lr_schedule {self.lr_schedule!r}: expected one of {', '.join(LR_SCHEDULES)}"
            )
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise TrainError(f"lr {self.lr!r}: expected a finite number > 0")
        if self.targets not in TARGETS:
            raise TrainError(f"targets {self.targets!r}: expected one of {', '.join(TARGETS)}")
        if not (self.unsafe_weight >= 0 and math.isfinite(self.unsafe_weight)):
            raise TrainError(f"unsafe_weight {self.unsafe_weight!r}: expected a finite number >= 0")
        if not (self.conflict_weight >= 0 and math.isfinite(self.conflict_weight)):
            raise TrainError(
                f"conflict_weight {self.conflict_weight!r}: expected a finite number >= 0"
            )
        self.init_buffers = tuple(str(p) for p in self.init_buffers)
        self._check_rollout()
        if not (0 <= self.lr_min <= self.lr):
            raise TrainError(f"lr_min {self.lr_min!r}: expected 0 <= lr_min <= lr ({self.lr})")

    def _check_rollout(self) -> None:
        """The ``rollout_*`` fields' checks (:class:`TrainError` naming the field)."""
        if self.rollout_decode not in ROLLOUT_DECODES:
            raise TrainError(f"rollout_decode {self.rollout_decode!r}: expected one of "
                             f"{', '.join(ROLLOUT_DECODES)}")  # fmt: skip
        if not 0 <= self.rollout_min_prob < 1:
            raise TrainError(f"rollout_min_prob {self.rollout_min_prob!r}: expected a number "
                             "in [0, 1)")  # fmt: skip
        if self.rollout_min_prob > 0 and self.rollout_decode != "sample":
            raise TrainError(f"rollout_min_prob {self.rollout_min_prob!r} needs "
                             f"rollout_decode 'sample', got {self.rollout_decode!r}")  # fmt: skip
        if not isinstance(self.rollout_make_way, int) or self.rollout_make_way < 0:
            raise TrainError(f"rollout_make_way {self.rollout_make_way!r}: expected an int >= 0")
        if self.rollout_make_way and not self.rollout_hold_sealing:
            raise TrainError(f"rollout_make_way {self.rollout_make_way!r} needs "
                             "rollout_hold_sealing")  # fmt: skip
        if not isinstance(self.rollout_unblock, int) or self.rollout_unblock < 0:
            raise TrainError(f"rollout_unblock {self.rollout_unblock!r}: expected an int >= 0")
        if not isinstance(self.rollout_detour_after, int) or self.rollout_detour_after < 0:
            raise TrainError(f"rollout_detour_after {self.rollout_detour_after!r}: expected "
                             "an int >= 0")  # fmt: skip
        if not isinstance(self.rollout_yield_arrivals, int) or self.rollout_yield_arrivals < 0:
            raise TrainError(f"rollout_yield_arrivals {self.rollout_yield_arrivals!r}: "
                             "expected an int >= 0")  # fmt: skip
        if self.rollout_safe_draws and self.rollout_decode != "sample":
            raise TrainError(f"rollout_safe_draws needs rollout_decode 'sample', got "
                             f"{self.rollout_decode!r}")  # fmt: skip
        if self.rollout_detour_routes and not self.rollout_detour_after:
            raise TrainError("rollout_detour_routes needs rollout_detour_after")
        for name in ("rollout_let_pass", "rollout_unblock", "rollout_yield_arrivals"):
            if getattr(self, name) and not self.rollout_make_way:
                raise TrainError(f"{name} {getattr(self, name)!r} needs rollout_make_way")

    def rollout_options(self) -> dict[str, Any]:
        """The policy options of the validation and DAgger rollouts (``rollout_*``)."""
        return {
            "decode": self.rollout_decode,
            "min_prob": self.rollout_min_prob,
            "hold_sealing": self.rollout_hold_sealing,
            "make_way": self.rollout_make_way,
            "let_pass": self.rollout_let_pass,
            "unblock": self.rollout_unblock,
            "workspace_paths": self.rollout_workspace_paths,
            "safe_draws": self.rollout_safe_draws,
            "detour_after": self.rollout_detour_after,
            "yield_arrivals": self.rollout_yield_arrivals,
            "detour_routes": self.rollout_detour_routes,
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (stored in the checkpoint)."""
        return dataclasses.asdict(self)


@dataclass
class TrainResult:
    """What :func:`train` returns: the trained model and the per-epoch history."""

    model: IHVINGAT
    history: list[dict[str, Any]]
    best: dict[str, Any] | None


# ---------------------------------------------------------------------- data
@dataclass
class Scene:
    """One env step: the active beads' inputs and expert actions (numpy, unpadded).

    ``maps`` is ``(A, 3, H, W)`` uint8 (0/1), or, in the bit-packed form that training
    keeps in memory (:meth:`packed`, 8 times smaller), ``(A, ceil(3 H W / 8))`` uint8 with
    ``map_shape = (3, H, W)``; :meth:`unpacked` restores it exactly.
    """

    maps: np.ndarray  # (A, 3, H, W) uint8, or (A, bytes) bit-packed
    positions: np.ndarray  # (A, 2) float32 cells (row, col)
    types: np.ndarray  # (A,) int64
    actions: np.ndarray  # (A,) int64
    rs: np.ndarray  # (T, T) float32 r_s in cells
    map_shape: tuple[int, int, int] | None = None  # set while ``maps`` is bit-packed
    goals: np.ndarray | None = None  # (A, 2) float32 goal cells (row, col), if known

    def packed(self) -> Scene:
        """The scene with its binary maps bit-packed (no-op when packed already)."""
        if self.map_shape is not None:
            return self
        a = self.maps.shape[0]
        bits = np.packbits(self.maps.reshape(a, -1).astype(bool), axis=1)
        shape = tuple(int(d) for d in self.maps.shape[1:])
        return dataclasses.replace(self, maps=bits, map_shape=shape)  # type: ignore[arg-type]

    def unpacked(self) -> Scene:
        """The scene with ``(A, 3, H, W)`` uint8 maps (no-op when unpacked already)."""
        if self.map_shape is None:
            return self
        a, size = self.maps.shape[0], int(np.prod(self.map_shape))
        maps = np.unpackbits(self.maps, axis=1, count=size).reshape(a, *self.map_shape)
        return dataclasses.replace(self, maps=maps, map_shape=None)


def load_scenes(root: str | Path, split: str, limit: int | None = None) -> list[Scene]:
    """Every step of ``split`` as a bit-packed :class:`Scene`, in data set order.

    The binary maps are kept bit-packed (:meth:`Scene.packed`): 3 H W / 8 bytes per sample,
    384 bytes on the default 32 × 32 grid, so the paper's 1000 training cases (about
    160,000 samples) take about 60 MB.

    Raises:
        TrainError: if the folder is not a data set, a shard is bad (the message names the
            file) or the split is empty.
    """
    try:
        ds = ExpertDataset(root, split)
        scenes = []
        for step in ds.steps():
            scenes.append(
                Scene(
                    maps=step["maps"].astype(np.uint8),
                    positions=np.asarray(step["position"], dtype=np.float32),
                    types=step["bead_type"],
                    actions=step["action"],
                    rs=np.asarray(step["rs_cells"], dtype=np.float32),
                    goals=np.asarray(step["goal"], dtype=np.float32),
                ).packed()
            )
            if limit is not None and len(scenes) >= limit:
                break
    except DatasetError as err:
        raise TrainError(f"cannot read the {split!r} split of {root}: {err}") from err
    if not scenes and split == "train":
        raise TrainError(f"data set {root}: the {split!r} split holds no samples")
    return scenes


# ---------------------------------------------------------------------- augmentation
_FILL = (0.0, 0.0, 1.0)  # per channel: own position, goal, occupancy (outside = occupied)


def augment_scene(scene: Scene, g: int) -> Scene:
    """Scene under dihedral symmetry ``g``: maps, cells and action labels, consistently.

    Maps go through :func:`transform_grid` (about the bead at ``(H // 2, W // 2)``). Cells
    rotate about the workspace centre ``((H - 1) / 2, (W - 1) / 2)`` with the same matrix,
    so every offset between beads becomes ``DIHEDRAL_MATRICES[g] @ offset``; the labels
    map through ``dihedral_action_permutations()[g]``.
    """
    scene = scene.unpacked()
    if g == 0:
        return scene
    h, w = scene.maps.shape[-2:]
    maps = np.stack(
        [transform_grid(scene.maps[:, c], g, fill=_FILL[c]) for c in range(scene.maps.shape[1])],
        axis=1,
    ).astype(scene.maps.dtype)
    centre = np.array([(h - 1) / 2, (w - 1) / 2])
    mat = DIHEDRAL_MATRICES[g].astype(np.float64)
    positions = ((scene.positions - centre) @ mat.T + centre).astype(np.float32)
    goals = None
    if scene.goals is not None:
        goals = ((scene.goals - centre) @ mat.T + centre).astype(np.float32)
    actions = dihedral_action_permutations()[g][scene.actions]
    return Scene(maps, positions, scene.types, actions, scene.rs, goals=goals)


def collate(scenes: Sequence[Scene]) -> tuple[dict[str, Tensor], Tensor]:
    """Padded model inputs ``(B, N, ...)`` and labels ``(B, N)`` (``-100`` on padding)."""
    scenes = [s.unpacked() for s in scenes]
    b, n = len(scenes), max(len(s.actions) for s in scenes)
    h, w = scenes[0].maps.shape[-2:]
    maps = torch.zeros(b, n, 3, h, w)
    positions = torch.zeros(b, n, 2)
    types = torch.zeros(b, n, dtype=torch.long)
    mask = torch.zeros(b, n, dtype=torch.bool)
    labels = torch.full((b, n), IGNORE, dtype=torch.long)
    for i, s in enumerate(scenes):
        a = len(s.actions)
        maps[i, :a] = torch.from_numpy(s.maps.astype(np.float32))
        positions[i, :a] = torch.from_numpy(s.positions)
        types[i, :a] = torch.from_numpy(np.asarray(s.types, dtype=np.int64))
        mask[i, :a] = True
        labels[i, :a] = torch.from_numpy(np.asarray(s.actions, dtype=np.int64))
    rs = torch.stack([torch.from_numpy(s.rs) for s in scenes])
    inputs = {
        "maps": maps,
        "positions": positions,
        "types": types,
        "mask": mask,
        "safe_distances": rs,
    }
    if all(s.goals is not None for s in scenes):
        goals = torch.zeros(b, n, 2)
        for i, s in enumerate(scenes):
            goals[i, : len(s.actions)] = torch.from_numpy(np.asarray(s.goals, dtype=np.float32))
        inputs["goals"] = goals
    return inputs, labels


# ---------------------------------------------------------------------- targets
_SQRT2 = math.sqrt(2.0)


def scene_targets(
    scene: Scene, conflicts: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per bead and action: ``allowed`` (the target set), ``unsafe`` and ``movable``.

    All three are ``(A, 9)`` bool, computed from the scene alone (so they commute with
    :func:`augment_scene`: every quantity below is invariant under the dihedral group).

    * ``allowed``: the expert's action, and the moves that *tie* with it and are safe. A
      move ties when it leaves the same Chebyshev distance to the goal (the expert's path
      cost, one step per move) and the same length-plus-octile-distance (the expert's
      straighter-path tie-break), i.e. when the expert's search could have taken it at the
      same cost. The goal is read from the goal map; a bead whose goal is projected onto
      the map's edge (or one cell inside it), or whose expert action is STOP, has no ties.
    * ``unsafe``: the moves (not allowed) that bring the bead closer than r_s to another
      bead of the scene while that one makes its expert move (closest approach of the two
      straight moves, as the env checks). Pairs already inside r_s do not count.
    * ``movable``: what the policy's action mask allows, read from the occupancy map (the
      cell a move leads to is free; the map is 1 outside the workspace), and STOP. The
      expert's move is not always in it: the expert may follow a bead that leaves the cell.

    ``conflicts`` is the scene's :func:`scene_conflicts` when the caller has it already.
    """
    s = scene.unpacked()
    labels = np.asarray(s.actions, dtype=np.int64)
    n = len(labels)
    h, w = s.maps.shape[-2:]
    idx = np.arange(n)
    delta = ACTION_DELTAS.astype(np.float64)

    # Ties on the expert's own path cost.
    goal = s.maps[:, 1].reshape(n, -1).argmax(axis=1)
    gr, gc = np.divmod(goal, w)
    offset = np.stack([gr - h // 2, gc - w // 2], axis=1).astype(np.float64)
    # The map's edges sit at offsets -H/2 and H/2 - 1; judged symmetrically so that the
    # rule commutes with the symmetries, which map an offset to its negative.
    on_edge = np.abs(offset).max(axis=1) >= min(h, w) // 2 - 1
    rest = np.abs(offset[:, None, :] - delta[None])  # (A, 9, 2)
    far, near = rest.max(axis=-1), rest.min(axis=-1)
    key = ACTION_LENGTHS[None] + far - near + _SQRT2 * near
    ties = (far == far[idx, labels][:, None]) & (np.abs(key - key[idx, labels][:, None]) < 1e-6)
    ties[:, 0] = False
    ties &= ((labels != 0) & ~on_edge)[:, None]

    # Bead j's move a against bead k's expert move: (A, 9, A).
    if conflicts is None:
        conflicts = scene_conflicts(s)
    unsafe = conflicts[:, :, idx, labels].any(axis=-1)

    allowed = ties & ~unsafe
    allowed[idx, labels] = True
    unsafe &= ~allowed
    rows = h // 2 + ACTION_DELTAS[:, 0]
    cols = w // 2 + ACTION_DELTAS[:, 1]
    movable = s.maps[:, 2][:, rows, cols] == 0
    movable[:, 0] = True
    return allowed, unsafe, movable


def scene_conflicts(scene: Scene) -> np.ndarray:
    """``(A, 9, A, 9)`` bool: bead ``j``'s move ``a`` and bead ``k``'s move ``b`` conflict.

    Two moves conflict when the closest approach of the two straight moves (as the env
    checks) is below the pair's r_s. Pairs already inside r_s, and a bead with itself, do
    not count; two beads that both stay never newly conflict. Computed from the scene
    alone, so it commutes with :func:`augment_scene` (tested).
    """
    s = scene.unpacked()
    types = np.asarray(s.types, dtype=np.int64)
    n = len(types)
    delta = ACTION_DELTAS.astype(np.float64)
    pos = s.positions.astype(np.float64)
    mine = pos[:, None, None, None, :]
    theirs = pos[None, None, :, None, :]
    gap = min_distance_during_moves(
        mine, mine + delta[None, :, None, None, :], theirs, theirs + delta[None, None, None]
    )  # (A, 9, A, 9)
    limit = s.rs[types[:, None], types[None, :]].astype(np.float64)  # (A, A)
    inside = np.linalg.norm(pos[:, None] - pos[None], axis=-1) < limit
    out = (gap < limit[:, None, :, None]) & ~inside[:, None, :, None]
    out[np.arange(n), :, np.arange(n)] = False
    return out


def collate_conflicts(tables: Sequence[np.ndarray], n: int) -> Tensor:
    """:func:`scene_conflicts` tables, padded to ``(B, n, 9, n, 9)`` (padding: False)."""
    k = ACTION_DELTAS.shape[0]
    out = torch.zeros(len(tables), n, k, n, k, dtype=torch.bool)
    for i, c in enumerate(tables):
        out[i, : len(c), :, : len(c)] = torch.from_numpy(c)
    return out


def collate_targets(
    scenes: Sequence[Scene], n: int, conflicts: Sequence[np.ndarray] | None = None
) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`scene_targets` of ``scenes``, padded to ``(B, n, 9)`` (padding: all False).

    ``conflicts``: the scenes' :func:`scene_conflicts`, when the caller has them already.
    """
    out = torch.zeros(3, len(scenes), n, ACTION_DELTAS.shape[0], dtype=torch.bool)
    tables = conflicts if conflicts is not None else [None] * len(scenes)
    for i, (scene, table) in enumerate(zip(scenes, tables, strict=True)):
        for k, arr in enumerate(scene_targets(scene, table)):
            out[k, i, : len(arr)] = torch.from_numpy(arr)
    return out[0], out[1], out[2]


# ---------------------------------------------------------------------- loss
def _plain(targets: str, unsafe_weight: float, mask_logits: bool) -> bool:
    """True when the objective is the plain cross-entropy (no target sets needed)."""
    return targets == "expert" and unsafe_weight == 0 and not mask_logits


def _objective(
    logits: Tensor,
    labels: Tensor,
    sets: tuple[Tensor, Tensor, Tensor] | None,
    targets: str,
    unsafe_weight: float,
    mask_logits: bool,
    reduction: str = "mean",
) -> Tensor:
    """The training loss per :class:`TrainConfig` (``reduction`` over the real beads).

    ``sets`` is :func:`collate_targets` of the batch; None only for the plain cross-entropy.
    """
    real = labels != IGNORE
    if _plain(targets, unsafe_weight, mask_logits):
        return F.cross_entropy(logits[real], labels[real], reduction=reduction)
    assert sets is not None
    allowed, unsafe, movable = sets
    if targets == "expert":
        allowed = F.one_hot(labels.clamp(min=0), logits.shape[-1]).bool() & real[..., None]
    if mask_logits:  # the target set stays allowed: the expert may follow a bead
        logits = logits.masked_fill(~(movable | allowed), float("-inf"))
    logp = F.log_softmax(logits[real], dim=-1)
    per_bead = -torch.logsumexp(logp.masked_fill(~allowed[real], float("-inf")), dim=-1)
    if unsafe_weight > 0:
        p_unsafe = logp.exp().masked_fill(~unsafe[real], 0.0).sum(dim=-1)
        per_bead = per_bead - unsafe_weight * torch.log1p(-p_unsafe.clamp(max=1 - 1e-6))
    return per_bead.mean() if reduction == "mean" else per_bead.sum()


def _joint_conflicts(logits: Tensor, labels: Tensor, movable: Tensor, conflicts: Tensor) -> Tensor:
    """``(B,)``: the expected conflicting pairs per scene (:func:`scene_conflicts`).

    Each bead's policy is the softmax of its logits over the moves the action mask
    allows (and its expert move, which the mask may call occupied), and the beads draw
    independently.
    """
    allowed = movable | F.one_hot(labels.clamp(min=0), logits.shape[-1]).bool()
    p = torch.softmax(logits.masked_fill(~allowed, float("-inf")), dim=-1)
    p = p.masked_fill((labels == IGNORE)[..., None], 0.0)
    return torch.einsum("bja,bjakc,bkc->b", p, conflicts.to(p.dtype), p) / 2


def batch_loss(
    model: IHVINGAT,
    scenes: Sequence[Scene],
    targets: str = "expert",
    unsafe_weight: float = 0.0,
    mask_logits: bool = False,
    conflict_weight: float = 0.0,
) -> tuple[Tensor, int]:
    """Mean loss over the real beads of ``scenes``, and their number.

    With the defaults the cross-entropy of the expert actions; ``targets``,
    ``unsafe_weight``, ``mask_logits`` and ``conflict_weight`` as in :class:`TrainConfig`
    (the conflict term: ``conflict_weight`` times the expected conflicting pairs of the
    batch per real bead).
    """
    inputs, labels = collate(scenes)
    logits = model(**inputs)
    plain = _plain(targets, unsafe_weight, mask_logits)
    tables = [scene_conflicts(s) for s in scenes] if conflict_weight > 0 else None
    sets = None
    if not plain or tables is not None:
        sets = collate_targets(scenes, logits.shape[1], tables)
    loss = _objective(logits, labels, sets, targets, unsafe_weight, mask_logits)
    n = int((labels != IGNORE).sum())
    if tables is not None:
        assert sets is not None
        conflicts = collate_conflicts(tables, labels.shape[1])
        expected = _joint_conflicts(logits, labels, sets[2], conflicts)
        loss = loss + conflict_weight * expected.sum() / max(n, 1)
    return loss, n


@torch.no_grad()
def validation_metrics(
    model: IHVINGAT,
    scenes: Sequence[Scene],
    batch_size: int,
    targets: str = "expert",
    unsafe_weight: float = 0.0,
    mask_logits: bool = False,
    conflict_weight: float = 0.0,
) -> dict[str, float]:
    """Bead-weighted validation metrics over ``scenes`` (no augmentation; NaN if empty).

    * ``loss``: the training objective (by default the cross-entropy).
    * ``accuracy``: the paper's AR on the validation set, the share of beads whose most
      likely action (argmax of the logits, no action mask) is the expert's.
    * ``masked_accuracy``: the same with the policy's action mask (the move the greedy
      policy would make).
    * ``set_accuracy``: the masked argmax is in the target set of :func:`scene_targets`
      (the expert's move or a safe tie).
    * ``unsafe_rate``: the masked argmax is one of :func:`scene_targets`' unsafe moves.
    * ``conflict_rate``: pairs of beads whose masked argmax moves conflict
      (:func:`scene_conflicts`), per bead: what the greedy policy would lose there.
    """
    model.eval()
    keys = ("loss", "accuracy", "masked_accuracy", "set_accuracy", "unsafe_rate",
            "conflict_rate")  # fmt: skip
    sums = dict.fromkeys(keys, 0.0)
    count = 0
    for lo in range(0, len(scenes), batch_size):
        batch = scenes[lo : lo + batch_size]
        inputs, labels = collate(batch)
        logits = model(**inputs)
        real = labels != IGNORE
        tables = [scene_conflicts(s) for s in batch]
        sets = collate_targets(batch, logits.shape[1], tables)
        sums["loss"] += float(
            _objective(logits, labels, sets, targets, unsafe_weight, mask_logits, "sum")
        )
        sums["accuracy"] += int((logits.argmax(dim=-1) == labels)[real].sum())
        allowed, unsafe, movable = sets
        greedy = logits.masked_fill(~movable, float("-inf")).argmax(dim=-1, keepdim=True)
        sums["masked_accuracy"] += int((greedy[..., 0] == labels)[real].sum())
        sums["set_accuracy"] += int(allowed.gather(-1, greedy)[..., 0][real].sum())
        sums["unsafe_rate"] += int(unsafe.gather(-1, greedy)[..., 0][real].sum())
        conflicts = collate_conflicts(tables, labels.shape[1])
        moves = F.one_hot(greedy[..., 0], logits.shape[-1]).float() * real[..., None]
        hits = torch.einsum("bja,bjakc,bkc->", moves, conflicts.float(), moves) / 2
        sums["conflict_rate"] += float(hits)
        if conflict_weight > 0:
            expected = _joint_conflicts(logits, labels, movable, conflicts)
            sums["loss"] += conflict_weight * float(expected.sum())
        count += int(real.sum())
    return {k: (v / count if count else math.nan) for k, v in sums.items()}


def mean_loss(model: IHVINGAT, scenes: Sequence[Scene], batch_size: int) -> float:
    """Bead-weighted mean cross-entropy over ``scenes`` (no augmentation), NaN if none."""
    return validation_metrics(model, scenes, batch_size)["loss"]


# ---------------------------------------------------------------------- rollouts
def _case(spec: Any, seq: np.random.SeedSequence) -> tuple[dict[str, Any], int]:
    from oet_agents.dataset_generate import _reset_seed

    config = spec.sampler.sample(np.random.default_rng(seq))
    return config, _reset_seed(seq)


#: The rule options a rollout policy takes (:meth:`TrainConfig.rollout_options`'s).
ROLLOUT_RULES = ("hold_sealing", "make_way", "workspace_paths", "let_pass", "unblock",
                 "safe_draws", "detour_after", "yield_arrivals", "detour_routes")  # fmt: skip


def _rollout_policy(
    model: IHVINGAT, decode: str, min_prob: float, rules: dict[str, Any]
) -> IHVINGATPolicy:
    """The raw policy of the validation and DAgger rollouts.

    Raises:
        TypeError: for a rule that is not one of :data:`ROLLOUT_RULES`.
    """
    unknown = sorted(set(rules) - set(ROLLOUT_RULES))
    if unknown:
        raise TypeError(f"rollout policy: unknown option(s) {', '.join(unknown)}; expected "
                        f"some of {', '.join(ROLLOUT_RULES)}")  # fmt: skip
    return IHVINGATPolicy(model, decode=decode, min_prob=min_prob, **rules)


def validation_success(model: IHVINGAT, spec: Any, n_cases: int, decode: str = "argmax",
                       min_prob: float = 0.0, **rules: Any) -> float:  # fmt: skip
    """Fraction of the first ``n_cases`` validation cases the raw policy solves.

    ``decode``: ``"argmax"`` (greedy) or ``"sample"`` (seeded by each case); ``min_prob``
    and ``rules`` (``hold_sealing``, ``make_way``, ``workspace_paths``, ``let_pass``,
    ``unblock``, ``safe_draws``, ``detour_after``, ``yield_arrivals``, ``detour_routes``):
    :class:`IHVINGATPolicy`'s.
    """
    import oet_gym
    from oet_agents import run_episode
    from oet_agents.dataset_generate import case_seed

    if n_cases <= 0:
        return math.nan
    policy = _rollout_policy(model, decode, min_prob, rules)
    wins = 0
    for i in range(n_cases):
        config, reset_seed = _case(spec, case_seed(spec.seed, "val", i))
        env = oet_gym.parallel_env(config)
        wins += run_episode(env, policy, seed=reset_seed).success
        env.close()
    model.train()
    return wins / n_cases


def step_scene(
    observations: Mapping[str, Any],
    snapshot: Any,
    active: Sequence[str],
    labels: Mapping[str, int],
) -> Scene:
    """The bit-packed :class:`Scene` of one env step: ``active``'s inputs and ``labels``."""
    return Scene(
        maps=np.stack([observations[a]["maps"] for a in active]).astype(np.uint8),
        positions=np.stack([observations[a]["position"] for a in active]).astype(np.float32),
        types=np.array([int(observations[a]["bead_type"]) for a in active]),
        actions=np.array([int(labels[a]) for a in active]),
        rs=np.asarray(snapshot.safe_distances / snapshot.cell_um, dtype=np.float32),
        goals=np.stack([observations[a]["goal"] for a in active]).astype(np.float32),
    ).packed()


def dagger_scenes(model: IHVINGAT, spec: Any, seed: int, rnd: int, n_cases: int,
                  expert_name: str, time_limit_s: float | None = None,
                  max_steps: int | None = None, decode: str = "argmax",
                  min_prob: float = 0.0, **rules: Any) -> list[Scene]:  # fmt: skip
    """Roll the raw policy out and relabel every visited step with the expert.

    ``time_limit_s`` is the expert's limit per step (None: the data set's), ``max_steps``
    cuts each rollout short (None: the task's step limit), ``decode``, ``min_prob`` and
    ``rules`` are the policy's (:func:`validation_success`'s; ``"argmax"`` or
    ``"sample"``, seeded by each case).
    """
    import oet_gym
    from oet_agents import make_policy, run_episode

    policy = _rollout_policy(model, decode, min_prob, rules)
    limit = spec.time_limit_s if time_limit_s is None else time_limit_s
    expert = make_policy(expert_name, time_limit_s=limit)
    scenes: list[Scene] = []

    def relabel(observations: Mapping[str, Any], infos: Mapping[str, Any], _: Any) -> None:
        snap = next(iter(infos.values()))["snapshot"]
        active = [a for a in observations if int(snap.status[snap.index(a)]) == 0]
        if not active:
            return
        scenes.append(step_scene(observations, snap, active, expert.act(observations, infos)))

    for i in range(n_cases):
        config, reset_seed = _case(spec, np.random.SeedSequence([seed, _DAGGER_STREAM, rnd, i]))
        if max_steps is not None:
            config = {**config, "max_steps": min(int(config.get("max_steps", max_steps)),
                                                 max_steps)}  # fmt: skip
        env = oet_gym.parallel_env(config)
        expert.reset(seed=reset_seed)
        run_episode(env, policy, seed=reset_seed, on_decision=relabel)
        env.close()
    model.train()
    return scenes


# ---------------------------------------------------------------------- checkpoints
def _save_atomic(obj: Any, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _scene_arrays(scenes: Sequence[Scene]) -> list[dict[str, np.ndarray]]:
    return [dataclasses.asdict(s) for s in scenes]


def _batches(
    n: int, batch_size: int, rng: np.random.Generator, limit: int | None = None
) -> Iterator[np.ndarray]:
    order = rng.permutation(n)[:limit]
    for lo in range(0, len(order), batch_size):
        yield order[lo : lo + batch_size]


def learning_rate(config: TrainConfig, progress: float) -> float:
    """The learning rate at ``progress`` in [0, 1] of the run (epochs done / ``epochs``)."""
    if config.lr_schedule == "constant":
        return config.lr
    p = min(max(progress, 0.0), 1.0)
    return config.lr_min + 0.5 * (config.lr - config.lr_min) * (1.0 + math.cos(math.pi * p))


# ---------------------------------------------------------------------- the loop

#: Config fields a ``TrainConfig.init`` checkpoint may differ in from ``model``: the
#: value iteration's weights are shared by all its steps, so a level may run more or
#: fewer of them; a checkpoint without the static map starts a model with it
#: (:meth:`IHVINGAT.load`'s ``free_fields``).
INIT_FREE_FIELDS = ("vi_iterations", "static_map", "path_features")


def _init_model(path: str, config: IHVINGATConfig) -> IHVINGAT:
    """A model of ``config`` with the weights of checkpoint ``path`` (``TrainConfig.init``)."""
    try:
        return IHVINGAT.load(path, config=config, free_fields=INIT_FREE_FIELDS)
    except (OSError, ValueError) as err:
        raise TrainError(f"--init {path}: {err}") from err


def load_buffer(path: str, map_shape: tuple[int, int], n_types: int,
                need_goals: bool) -> list[Scene]:  # fmt: skip
    """The DAgger buffer of a training state ``path`` (``TrainConfig.init_buffers``).

    Raises:
        TrainError: naming ``path`` if it is not a readable training state, or its scenes
            do not fit the data set (map size, bead types) or lack the goals that a model
            with ``path_features`` needs.
    """
    where = f"--init-buffer {path}"
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises many kinds for a truncated or foreign file
        raise TrainError(f"{where}: not a readable training state ({err})") from err
    if not isinstance(state, dict) or not isinstance(state.get("buffer"), list):
        raise TrainError(f"{where}: not a training state (an `oet train` last.pt with a "
                         "DAgger buffer)")  # fmt: skip
    scenes: list[Scene] = []
    for i, d in enumerate(state["buffer"]):
        try:
            scene = Scene(**d)
        except TypeError as err:
            raise TrainError(f"{where}: buffer scene {i} is not a scene ({err})") from err
        shape = scene.map_shape[1:] if scene.map_shape is not None else scene.maps.shape[-2:]
        if tuple(shape) != tuple(map_shape) or scene.rs.shape != (n_types, n_types):
            raise TrainError(
                f"{where}: buffer scene {i} has {tuple(shape)} maps and {scene.rs.shape[0]} "
                f"bead types; the data set has {tuple(map_shape)} and {n_types}"
            )
        if need_goals and scene.goals is None:
            raise TrainError(f"{where}: buffer scene {i} has no goals, which a model with "
                             "path_features needs")  # fmt: skip
        scenes.append(scene)
    return scenes


def train(config: TrainConfig, *, resume: bool = False) -> TrainResult:
    """Train (or, with ``resume``, continue from ``out/last.pt``) and return the model.

    Raises:
        TrainError: for an empty or bad data set (naming the shard) or a checkpoint of
            another configuration.
    """
    from oet_agents.dataset_generate import GenerationSpec

    torch.use_deterministic_algorithms(True, warn_only=True)
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        manifest = load_manifest(config.data)
    except DatasetError as err:
        raise TrainError(f"cannot read the data set {config.data}: {err}") from err
    spec = GenerationSpec.from_dict(manifest["generator"])

    # Data: the training scenes and the validation split (for the validation loss).
    train_scenes = load_scenes(config.data, "train", config.max_scenes)
    val_limit = min(x for x in (config.max_scenes, config.val_scenes, 1 << 62) if x)
    val_scenes = load_scenes(config.data, "val", val_limit)
    h, w = train_scenes[0].unpacked().maps.shape[-2:]
    model_kwargs: dict[str, Any] = {
        "grid_shape": (h, w),
        "n_types": int(train_scenes[0].rs.shape[0]),
    }
    model_kwargs.update(config.model)

    # Model and optimiser, initialised from the seed.
    torch.manual_seed(config.seed)
    model = IHVINGAT(IHVINGATConfig(**model_kwargs))
    if config.init is not None:
        model = _init_model(config.init, model.config)
    if config.rollout_workspace_paths and not model.config.path_features:
        raise TrainError("rollout_workspace_paths needs a model with path features "
                         '(--model \'{"path_features": true}\')')  # fmt: skip
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    history: list[dict[str, Any]] = []
    best: dict[str, Any] | None = None
    buffer: list[Scene] = []
    start = 0
    last = out / "last.pt"
    if resume and last.exists():
        state = torch.load(last, map_location="cpu", weights_only=False)
        # May change between a run and its resumption: the budget, the progress bars, and
        # where the folders are (a run folder copied or moved resumes from its new place).
        free = ("epochs", "progress", "out", "data")
        # Fields added since the checkpoint was written count with their defaults.
        defaults = TrainConfig(data=config.data, out=config.out).to_dict()
        saved = {k: v for k, v in {**defaults, **state["config"]}.items() if k not in free}
        given = {k: v for k, v in config.to_dict().items() if k not in free}
        if saved != given:
            diff = ", ".join(
                f"{k}: {saved.get(k)!r} in the checkpoint, {given.get(k)!r} given"
                for k in sorted(set(saved) | set(given))
                if saved.get(k) != given.get(k)
            )
            raise TrainError(
                f"{last}: checkpoint of another training configuration ({diff}); "
                "give the same options or a new output folder"
            )
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        history, best, start = state["history"], state["best"], state["epoch"]
        buffer = [Scene(**d) for d in state["buffer"]]
    else:
        for path in config.init_buffers:
            buffer.extend(load_buffer(path, (h, w), model.config.n_types,
                                      model.config.path_features))  # fmt: skip

    perms = 8 if config.augment else 1
    objective = (config.targets, config.unsafe_weight, config.mask_logits,
                 config.conflict_weight)  # fmt: skip
    for epoch in range(start, config.epochs):
        # One epoch: shuffled batches of scenes, one random symmetry per scene.
        rng = np.random.default_rng([config.seed, epoch])
        scenes = train_scenes + buffer
        model.train()
        total, count = 0.0, 0
        bar = tqdm(
            list(_batches(len(scenes), config.batch_size, rng, config.epoch_scenes)),
            desc=f"epoch {epoch + 1}/{config.epochs}",
            disable=not config.progress,
            leave=False,
        )
        for b, idx in enumerate(bar):
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(config, (epoch + b / len(bar)) / config.epochs)
            gs = rng.integers(perms, size=len(idx))
            batch = [augment_scene(scenes[i], int(g)) for i, g in zip(idx, gs, strict=True)]
            loss, n = batch_loss(model, batch, *objective)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * n
            count += n
            bar.set_postfix(loss=f"{total / count:.4f}")

        # Validation: rollout success, then the loss on the validation split.
        sr = validation_success(model, spec, config.val_cases, **config.rollout_options())
        val = validation_metrics(model, val_scenes, config.batch_size, *objective)
        val_loss, val_accuracy = val["loss"], val["accuracy"]
        record = {
            "epoch": epoch + 1,
            "train_loss": total / count,
            "val_loss": val_loss,
            "val_accuracy": val_accuracy,
            "val_masked_accuracy": val["masked_accuracy"],
            "val_set_accuracy": val["set_accuracy"],
            "val_unsafe_rate": val["unsafe_rate"],
            "val_conflict_rate": val["conflict_rate"],
            "val_success": sr,
            "scenes": len(scenes),
            "scenes_seen": min(len(scenes), config.epoch_scenes or len(scenes)),
            "lr_end": optimizer.param_groups[0]["lr"],
        }

        # DAgger: roll the policy out, let the expert relabel, keep the scenes.
        if epoch < config.dagger_rounds:
            new = dagger_scenes(model, spec, config.seed, epoch, config.dagger_cases,
                                config.expert, config.dagger_time_limit_s,
                                config.dagger_max_steps,
                                **config.rollout_options())  # fmt: skip
            buffer.extend(new)
            record["dagger_scenes"] = len(new)
        history.append(record)

        key = (-1.0 if math.isnan(sr) else sr, -val_loss if not math.isnan(val_loss) else 0.0)
        if best is None or key > (best["key_sr"], best["key_loss"]):
            best = {"epoch": epoch + 1, "key_sr": key[0], "key_loss": key[1], **record}
            model.save(out / "best.pt")
        _save_atomic(
            {
                "config": config.to_dict(),
                "epoch": epoch + 1,
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "torch_rng": torch.get_rng_state(),
                "history": history,
                "best": best,
                "buffer": _scene_arrays(buffer),
            },
            last,
        )
        if config.progress:
            tqdm.write(
                f"epoch {epoch + 1}: train loss {record['train_loss']:.4f}, "
                f"val loss {val_loss:.4f}, val accuracy {val_accuracy:.3f} "
                f"(masked {val['masked_accuracy']:.3f}, in set {val['set_accuracy']:.3f}, "
                f"unsafe {val['unsafe_rate']:.4f}, conflicts {val['conflict_rate']:.4f}), "
                f"val success {sr:.2f}"
            )
    model.eval()
    return TrainResult(model=model, history=history, best=best)
