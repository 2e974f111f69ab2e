"""The configuration of the IHVIN-GAT model (sizes in ``docs/ihvin_gat.md``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

__all__ = ["GRAPH_VARIANTS", "SINGLE_TARGET_VARIANTS", "VARIANTS", "IHVINGATConfig"]

#: Variants for single-target planning (Sec. III-C end, Fig. 7a–c): no graph layers.
SINGLE_TARGET_VARIANTS = ("vin", "hvin", "ihvin")
#: Variants for the multi-bead task (Fig. 7e–g): the paper's model, Model 2 and Model 3.
GRAPH_VARIANTS = ("ihvin-gat", "ihvin-gat-noweights", "hvin-gat-noweights")
VARIANTS = SINGLE_TARGET_VARIANTS + GRAPH_VARIANTS


def _positive(name: str, value: object) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"IHVINGATConfig.{name} must be a positive int, got {value!r}")


@dataclass(frozen=True)
class IHVINGATConfig:
    """Sizes and variant of :class:`~oet_agents.ihvin.model.IHVINGAT`.

    Attributes:
        grid_shape: ``(H, W)`` of the observation maps; both divisible by 4 (three HVIN
            levels) and at least 8 (the ResNet branch's 8×8 patch).
        n_types: Number of bead types T (size of the r_s table and of the edge weights).
        variant: One of :data:`VARIANTS`. ``"vin"``: one value-iteration level at full
            resolution; ``"hvin"``: three levels coarse-to-fine; ``"ihvin"``: HVIN plus the
            ResNet branch. These three use the single-target head (nine features of the centre
            cell). ``"ihvin-gat"``: the paper's model (IHVIN node features, graph layers with
            type-dependent edges and learnable per-type-pair weights, eq. 9);
            ``"ihvin-gat-noweights"`` (Model 2) and ``"hvin-gat-noweights"`` (Model 3): without
            the enhanced attention of eq. 9 — every edge has weight 1 and the edge radius is
            the type-independent ``beta * max(r_s)``; Model 3 drops the ResNet branch.
        reward_hidden: Channels of the 3×3 convolution of the reward network (VIN's ``l_h``).
        q_channels: Q (action) channels of the value iteration (VIN's ``l_q``); Feature 1 has
            this many channels. 9 gives the paper's "nine features of the centre cell".
        vi_iterations: Value-iteration steps per level, coarse to fine
            ``(H/4, H/2, H)``. The ``"vin"`` variant runs ``sum(vi_iterations)`` steps at
            full resolution (equal total iteration count, Fig. 7a).
        resnet_stem: Channels of the 3×3 convolution after the ×4 up-sampling.
        resnet_bottleneck: Inner width of the bottleneck blocks (Table I: 16).
        resnet_out: Output width of the bottleneck blocks (Table I: 64); Feature 2's size.
        resnet_blocks: Number of bottleneck blocks, the first with stride 2 (Table I: 6).
        node_dim: Size of the fused node feature f (output of the fusion layer).
        graph_layers: Number of graph layers (eq. 6).
        graph_hops: K of eq. 6: powers ``(α ⊙ S)^k`` for ``k = 0 … K-1``.
        graph_dim: Output size G of every graph layer.
        attention_dim: Size of the projection in the attention score (eq. 8).
        beta: Ratio of the communication radius to r_s (eq. 9; paper: 4).
        static_map: Graph variants only: the HVIN branch also reads a fourth map, the
            occupancy that the scene's other active beads do not explain (arrived beads,
            obstacles, wall margins, padding: what stays put), computed from the nodes'
            positions, types and r_s (:func:`~oet_agents.ihvin.model.static_occupancy`).
            Not in the paper, whose one occupancy map cannot tell a bead that will move
            from one that never will; off by default.
        path_features: Graph variants only: the fusion layer also reads
            :data:`~oet_agents.ihvin.model.N_PATH_FEATURES` numbers per bead from its
            shortest path to the goal around what stays (the static map's occupied cells;
            :func:`~oet_agents.ihvin.model.path_features`, over the whole workspace, to the
            bead's own goal, ``forward``'s ``goals``): per move, how much nearer the goal
            it takes the bead, and the remaining path and its detour. The value iteration
            sees only the map and as far as its iterations reach; this is the whole path.
            Not in the paper; off by default. Maps at most 32 cells wide.
    """

    grid_shape: tuple[int, int] = (32, 32)
    n_types: int = 3
    variant: str = "ihvin-gat"
    reward_hidden: int = 32
    q_channels: int = 9
    vi_iterations: tuple[int, int, int] = (8, 8, 8)
    resnet_stem: int = 16
    resnet_bottleneck: int = 16
    resnet_out: int = 64
    resnet_blocks: int = 6
    node_dim: int = 128
    graph_layers: int = 2
    graph_hops: int = 3
    graph_dim: int = 128
    attention_dim: int = 32
    beta: float = 4.0
    static_map: bool = False
    path_features: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "grid_shape", tuple(self.grid_shape))
        object.__setattr__(self, "vi_iterations", tuple(self.vi_iterations))
        if self.variant not in VARIANTS:
            raise ValueError(
                f"IHVINGATConfig.variant must be one of {list(VARIANTS)}, got {self.variant!r}"
            )
        if len(self.grid_shape) != 2 or any(
            not isinstance(s, int) or s < 8 or s % 4 for s in self.grid_shape
        ):
            raise ValueError(
                "IHVINGATConfig.grid_shape must be two ints >= 8 divisible by 4, "
                f"got {self.grid_shape!r}"
            )
        if len(self.vi_iterations) != 3:
            raise ValueError(
                "IHVINGATConfig.vi_iterations must give 3 levels (coarse to fine), "
                f"got {self.vi_iterations!r}"
            )
        for k in self.vi_iterations:
            _positive("vi_iterations", k)
        for name in (
            "n_types", "reward_hidden", "q_channels", "resnet_stem", "resnet_bottleneck",
            "resnet_out", "resnet_blocks", "node_dim", "graph_layers", "graph_hops",
            "graph_dim", "attention_dim",
        ):  # fmt: skip
            _positive(name, getattr(self, name))
        if not isinstance(self.static_map, bool):
            raise ValueError(f"IHVINGATConfig.static_map must be a bool, got {self.static_map!r}")
        if self.static_map and not self.uses_graph:
            raise ValueError(
                "IHVINGATConfig.static_map needs a graph variant (the other beads' "
                f"positions), got variant {self.variant!r}"
            )
        if not isinstance(self.path_features, bool):
            raise ValueError(
                f"IHVINGATConfig.path_features must be a bool, got {self.path_features!r}"
            )
        if self.path_features and not self.uses_graph:
            raise ValueError(
                "IHVINGATConfig.path_features needs a graph variant (the static map needs "
                f"the other beads' positions), got variant {self.variant!r}"
            )
        if self.path_features and self.grid_shape[1] > 32:
            raise ValueError(
                "IHVINGATConfig.path_features needs maps at most 32 cells wide, got "
                f"grid_shape {self.grid_shape!r}"
            )
        if not self.beta > 1.0:
            raise ValueError(f"IHVINGATConfig.beta must be > 1 (eq. 9), got {self.beta!r}")

    @property
    def uses_graph(self) -> bool:
        """True for the multi-bead variants (graph layers over the beads of a scene)."""
        return self.variant in GRAPH_VARIANTS

    @property
    def uses_resnet(self) -> bool:
        """True where the ResNet branch (Feature 2) is part of the model."""
        return self.variant in ("ihvin", "ihvin-gat", "ihvin-gat-noweights")

    @property
    def uses_edge_weights(self) -> bool:
        """True for the enhanced attention of eq. 9 (type-dependent edges and weights)."""
        return self.variant == "ihvin-gat"

    @property
    def hvin_channels(self) -> int:
        """Input maps of the HVIN branch: the observation's three, plus the static map."""
        return 4 if self.static_map else 3

    @property
    def hierarchical(self) -> bool:
        """True where value iteration runs on three levels (all variants but ``"vin"``)."""
        return self.variant != "vin"

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict of every field."""
        d = dataclasses.asdict(self)
        d["grid_shape"] = list(self.grid_shape)
        d["vi_iterations"] = list(self.vi_iterations)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> IHVINGATConfig:
        """Rebuild from :meth:`to_dict`'s output; unknown keys raise ``ValueError``."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"IHVINGATConfig: unknown keys {unknown}")
        return cls(**d)
