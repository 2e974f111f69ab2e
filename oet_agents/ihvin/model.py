"""The IHVIN-GAT network (the paper's Sec. III-C and III-D, Figs. 5 and 6).

Per bead, an HVIN branch (value iteration coarse-to-fine on the three target-centred input
maps) in parallel with a ResNet-bottleneck branch on the 8×8 occupancy patch around the bead;
the two are fused into a node feature, and graph layers
``F' = σ(Σ_{k<K} (α ⊙ S)^k F W_k)`` (eq. 6) aggregate the features of the beads closer than
``β·r_s`` (eq. 9) into 9-way action logits over the table of :mod:`oet_gym.actions`.

Batch layout: every tensor is padded to ``(B, N, ...)`` — ``B`` scenes (time steps) of at most
``N`` beads — with a boolean ``mask (B, N)`` marking the real beads. The per-bead branches run
only on the real beads (gathered into one ``(sum N_b, 3, H, W)`` batch); padding beads never
enter the graph, and their logits are 0. Positions and r_s are in cells.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import warnings
import zipfile
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from oet_agents.ihvin.config import IHVINGATConfig
from oet_gym.actions import N_ACTIONS

__all__ = ["CHECKPOINT_FORMAT", "IHVINGAT", "CheckpointError"]

#: Tag stored in every checkpoint, checked on load.
CHECKPOINT_FORMAT = "oet_agents.ihvin.IHVINGAT/1"

#: How many sets of frozen inference graphs :meth:`IHVINGAT.compile_for_inference` keeps,
#: by config and weights. PyTorch never frees a traced graph (its global compilation unit
#: holds it, pytorch/pytorch#35600; about 20 MB each here), so a process that builds the
#: same policy again and again (a worker running many cases, a sweep over decoding
#: options) reuses them instead of tracing anew.
COMPILED_CACHE_SIZE = 16
_COMPILED: OrderedDict[tuple[str, str, int, str], tuple[Any, Any]] = OrderedDict()


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded into the requested model."""


# ---------------------------------------------------------------------------- HVIN branch
class ValueIterationLevel(nn.Module):
    """One HVIN level: reward network and K Bellman updates as convolutions (eqs. 4–5)."""

    def __init__(
        self, reward_hidden: int, q_channels: int, iterations: int, in_channels: int = 3
    ) -> None:
        super().__init__()
        self.iterations = iterations
        # Reward map from the input maps: a 3×3 then a 1×1 convolution (Fig. 5a; VIN's h, r).
        self.reward_hidden = nn.Conv2d(in_channels, reward_hidden, 3, padding=1)
        self.reward = nn.Conv2d(reward_hidden, 1, 1, bias=False)
        # Bellman update Q(a) = Σ W^a * [R, V] (eq. 5) as one 3×3 convolution over [R, V].
        self.transition = nn.Conv2d(2, q_channels, 3, padding=1, bias=False)

    def forward(self, maps: Tensor, value: Tensor | None) -> tuple[Tensor, Tensor]:
        """Return ``(q, value)`` after K iterations, starting from ``value`` (or zero)."""
        r = self.reward(self.reward_hidden(maps))
        v = torch.zeros_like(r) if value is None else value
        q = self.transition(torch.cat([r, v], dim=1))
        for _ in range(self.iterations - 1):
            v = q.amax(dim=1, keepdim=True)  # V = max_a Q(a) (eq. 4)
            q = self.transition(torch.cat([r, v], dim=1))
        return q, q.amax(dim=1, keepdim=True)


class HVIN(nn.Module):
    """Three levels (max-pool ×2 twice), value iteration coarse to fine; or one level (VIN).

    Output: Feature 1, the finest level's Q maps ``(M, q_channels, H, W)``.
    """

    def __init__(self, config: IHVINGATConfig) -> None:
        super().__init__()
        c = config
        iters: tuple[int, ...] = c.vi_iterations if c.hierarchical else (sum(c.vi_iterations),)
        self.levels = nn.ModuleList(
            ValueIterationLevel(c.reward_hidden, c.q_channels, k, c.hvin_channels) for k in iters
        )

    def forward(self, maps: Tensor) -> Tensor:
        """Feature 1 of ``maps (M, C, H, W)`` (``C = config.hvin_channels``)."""
        pyramid = [maps]
        for _ in range(len(self.levels) - 1):
            pyramid.append(F.max_pool2d(pyramid[-1], 2))
        value: Tensor | None = None
        q = maps  # replaced below; the module has at least one level
        for level, level_maps in zip(self.levels, reversed(pyramid), strict=True):
            if value is not None:
                value = F.interpolate(value, scale_factor=2.0, mode="nearest")
            q, value = level(level_maps, value)
        return q


class FoldedHVIN(nn.Module):
    """The same function as an :class:`HVIN`, rearranged for inference (not trainable).

    Two exact rewrites per level, both of linear maps (zero padding commutes with them):

    * the reward network has no activation between its 3×3 and 1×1 convolutions, so the
      two fold into one 3×3 convolution with 1 output channel (``W = W_1x1 · W_3x3``,
      ``b = W_1x1 · b_3x3``): 27 multiply-adds per cell instead of ``27 · reward_hidden``;
    * the Bellman update ``W * [R, V]`` splits into ``W_R * R + W_V * V``; ``W_R * R`` does
      not change between iterations, so it is computed once per level and each iteration
      convolves the value map alone.

    With ``radius``, it also computes only what the output window around the centre
    depends on: a 3×3 convolution reaches one cell, so iteration ``k`` of ``K`` of the
    finest level needs ``q`` on the window grown by ``K - k`` cells (clipped to the map,
    where the zero padding is the original's), and each coarser level only the cells the
    finer level's initial value is up-sampled from. The model reads Feature 1 at the 3×3
    cells around the bead, so its compiled graph uses ``radius=1``: the finest level's
    eight iterations compute ``q`` on 17×17 down to 3×3 cells instead of 32×32.

    The outputs equal the original's up to float rounding (tested to 1e-5).
    """

    def __init__(self, hvin: HVIN, radius: int | None = None) -> None:
        super().__init__()
        if radius is not None and (not isinstance(radius, int) or radius < 0):
            raise ValueError(f"FoldedHVIN: radius must be an int >= 0 or None, got {radius!r}")
        self.radius = radius
        reward_w, reward_b, vr_w, vv_w, iterations = [], [], [], [], []
        with torch.no_grad():
            for level in hvin.levels:
                assert isinstance(level, ValueIterationLevel)
                hidden, out = level.reward_hidden, level.reward
                mix = out.weight[:, :, 0, 0]  # (1, reward_hidden)
                reward_w.append(torch.einsum("oh,hckl->ockl", mix, hidden.weight).clone())
                bias = hidden.bias if hidden.bias is not None else torch.zeros(mix.shape[1])
                reward_b.append((mix @ bias).clone())
                vr_w.append(level.transition.weight[:, 0:1].clone())
                vv_w.append(level.transition.weight[:, 1:2].clone())
                iterations.append(level.iterations)
        self.iterations = iterations
        self.reward_w = nn.ParameterList(nn.Parameter(w, requires_grad=False) for w in reward_w)
        self.reward_b = nn.ParameterList(nn.Parameter(b, requires_grad=False) for b in reward_b)
        self.vr_w = nn.ParameterList(nn.Parameter(w, requires_grad=False) for w in vr_w)
        self.vv_w = nn.ParameterList(nn.Parameter(w, requires_grad=False) for w in vv_w)

    def forward(self, maps: Tensor) -> Tensor:
        """Feature 1 of ``maps (M, 3, H, W)``, as :meth:`HVIN.forward`.

        With ``radius`` set, only the ``(2 radius + 1)²`` cells around the centre
        ``(H // 2, W // 2)``: ``HVIN.forward(maps)[:, :, H//2 - radius : H//2 + radius + 1,
        W//2 - radius : ...]`` (clipped to the map).
        """
        pyramid = [maps]
        for _ in range(len(self.iterations) - 1):
            pyramid.append(F.max_pool2d(pyramid[-1], 2))
        shapes = [(int(m.shape[-2]), int(m.shape[-1])) for m in pyramid]
        plan = self._windows(shapes)
        value: Tensor | None = None
        value_win = (0, 0, 0, 0)
        q = maps
        for k, level_maps in enumerate(reversed(pyramid)):
            wins = plan[len(pyramid) - 1 - k]  # [input maps, W_0, W_1, ..., W_K]
            r = F.conv2d(_crop(level_maps, wins[0]), self.reward_w[k], self.reward_b[k], padding=1)
            r = _crop(r, _within(wins[1], wins[0]))  # the reward map on W_0
            qr = _crop(F.conv2d(r, self.vr_w[k], padding=1), _within(wins[2], wins[1]))
            if value is None:
                q = qr  # V starts at zero on the coarsest level
            else:
                up = F.interpolate(value, scale_factor=2.0, mode="nearest")
                r0, r1, c0, c1 = value_win
                v0 = _crop(up, _within(wins[1], (2 * r0, 2 * r1, 2 * c0, 2 * c1)))
                q = qr + _crop(F.conv2d(v0, self.vv_w[k], padding=1), _within(wins[2], wins[1]))
            for j in range(3, len(wins)):  # iteration j - 1: q on W_{j-2} -> W_{j-1}
                v = F.conv2d(q.amax(dim=1, keepdim=True), self.vv_w[k], padding=1)
                q = _crop(qr, _within(wins[j], wins[2])) + _crop(v, _within(wins[j], wins[j - 1]))
            value, value_win = q.amax(dim=1, keepdim=True), wins[-1]
        return q

    def _windows(self, shapes: list[tuple[int, int]]) -> list[list[tuple[int, int, int, int]]]:
        """Per level (finest first), the windows ``(r0, r1, c0, c1)`` each stage needs.

        Per level: the input maps, then ``W_0`` (the reward map and the initial value) and
        ``W_1 .. W_K`` (``q`` after each iteration; ``W_K`` is the output); each is the next
        one grown by one cell (a 3×3 convolution) and clipped to the level's map. Without
        ``radius``: whole maps.
        """
        plan: list[list[tuple[int, int, int, int]]] = []
        need: tuple[int, int, int, int] | None = None
        fine_to_coarse = self.iterations[::-1]  # self.iterations runs coarse to fine
        for level, (h, w) in enumerate(shapes):
            full = (0, h, 0, w)
            if self.radius is None:
                out = full
            elif level == 0:
                rad = self.radius
                out = _clip((h // 2 - rad, h // 2 + rad + 1, w // 2 - rad, w // 2 + rad + 1), h, w)
            else:  # the coarse cells the finer level's W_0 up-samples from
                assert need is not None
                out = (need[0] // 2, (need[1] + 1) // 2, need[2] // 2, (need[3] + 1) // 2)
            wins = [out]
            for _ in range(fine_to_coarse[level] + 1):
                r0, r1, c0, c1 = wins[-1]
                wins.append(_clip((r0 - 1, r1 + 1, c0 - 1, c1 + 1), h, w))
            wins.reverse()  # [maps, W_0, W_1, ..., W_K]
            plan.append(wins)
            need = wins[1]
        return plan


def _clip(win: tuple[int, int, int, int], h: int, w: int) -> tuple[int, int, int, int]:
    return (max(win[0], 0), min(win[1], h), max(win[2], 0), min(win[3], w))


def _within(
    inner: tuple[int, int, int, int], outer: tuple[int, int, int, int]
) -> tuple[int, int, int, int]:
    """``inner`` in the coordinates of a tensor that covers ``outer``."""
    return (inner[0] - outer[0], inner[1] - outer[0], inner[2] - outer[2], inner[3] - outer[2])


def _crop(x: Tensor, win: tuple[int, int, int, int]) -> Tensor:
    return x[..., win[0] : win[1], win[2] : win[3]]


# ---------------------------------------------------------------------------- ResNet branch
class Bottleneck(nn.Module):
    """A ResNet bottleneck block (1×1, 3×3, 1×1; Table I) with GroupNorm.

    GroupNorm instead of BatchNorm keeps every bead's output independent of the others in
    the batch (padding and batch composition never change a bead's features).
    """

    def __init__(self, in_ch: int, mid: int, out: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, mid, 1, bias=False)
        self.norm1 = nn.GroupNorm(_groups(mid), mid)
        self.conv2 = nn.Conv2d(mid, mid, 3, stride=stride, padding=1, bias=False)
        self.norm2 = nn.GroupNorm(_groups(mid), mid)
        self.conv3 = nn.Conv2d(mid, out, 1, bias=False)
        self.norm3 = nn.GroupNorm(_groups(out), out)
        self.shortcut: nn.Module
        if stride != 1 or in_ch != out:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_ch, out, 1, stride=stride, bias=False), nn.GroupNorm(_groups(out), out)
            )
        else:
            self.shortcut = nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        """Residual update of ``x``."""
        y = F.relu(self.norm1(self.conv1(x)))
        y = F.relu(self.norm2(self.conv2(y)))
        y = self.norm3(self.conv3(y))
        return F.relu(y + self.shortcut(x))


def _groups(channels: int) -> int:
    for g in (8, 4, 2):
        if channels % g == 0:
            return g
    return 1


class LocalResNet(nn.Module):
    """8×8 occupancy patch → ×4 up-sampling → 3×3 conv → bottlenecks → avg pool (Feature 2)."""

    PATCH = 8
    SCALE = 4

    def __init__(self, config: IHVINGATConfig) -> None:
        super().__init__()
        c = config
        self.stem = nn.Conv2d(1, c.resnet_stem, 3, padding=1, bias=False)
        self.stem_norm = nn.GroupNorm(_groups(c.resnet_stem), c.resnet_stem)
        blocks = [Bottleneck(c.resnet_stem, c.resnet_bottleneck, c.resnet_out, stride=2)]
        for _ in range(c.resnet_blocks - 1):
            blocks.append(Bottleneck(c.resnet_out, c.resnet_bottleneck, c.resnet_out, 1))
        self.blocks = nn.Sequential(*blocks)

    def forward(self, maps: Tensor) -> Tensor:
        """Feature 2 ``(M, resnet_out)`` of ``maps (M, 3, H, W)``."""
        h, w = maps.shape[-2:]
        r0, c0 = h // 2 - self.PATCH // 2, w // 2 - self.PATCH // 2
        # The bead sits at (H // 2, W // 2): row/col 4 of the 8×8 patch.
        patch = maps[:, 2:3, r0 : r0 + self.PATCH, c0 : c0 + self.PATCH]
        x = F.interpolate(patch, scale_factor=float(self.SCALE), mode="nearest")
        x = F.relu(self.stem_norm(self.stem(x)))
        x = self.blocks(x)
        return x.mean(dim=(2, 3))


# ---------------------------------------------------------------------------- graph layers
class GraphAttentionLayer(nn.Module):
    """``F' = σ(Σ_{k<K} (α ⊙ S)^k F W_k)`` (eq. 6) with attention from eqs. 7–8.

    The attention score of the edge i → j is ``LeakyReLU(H · [g_i ‖ g_j])`` with
    ``g = [f ‖ x] W_a``: the node feature with the global position stacked in (Fig. 6c),
    projected by a shared ``W_a``; ``H`` is the shared vector of eq. 8. The softmax (eq. 7)
    runs over the neighbours ``N_i`` only; a node with no neighbours gets ``α = 0`` (its
    output is ``σ(F W_0)``, never NaN). Self-loops are not edges: the ``k = 0`` term carries
    the node's own feature.
    """

    def __init__(self, in_dim: int, out_dim: int, hops: int, attention_dim: int) -> None:
        super().__init__()
        self.filters = nn.ModuleList(nn.Linear(in_dim, out_dim, bias=(k == 0)) for k in range(hops))
        self.attention_proj = nn.Linear(in_dim + 2, attention_dim, bias=False)
        self.attention_vec = nn.Parameter(torch.empty(2, attention_dim))
        nn.init.normal_(self.attention_vec, std=attention_dim**-0.5)

    def attention(self, f: Tensor, pos: Tensor, adj: Tensor) -> Tensor:
        """α ``(B, N, N)`` over the edges ``adj`` (rows with no edge are all 0)."""
        g = self.attention_proj(torch.cat([f, pos], dim=-1))
        e = (g @ self.attention_vec[0])[:, :, None] + (g @ self.attention_vec[1])[:, None, :]
        e = F.leaky_relu(e, 0.2).masked_fill(~adj, torch.finfo(e.dtype).min)
        # Finite fill: an all-masked row gives a finite uniform softmax, zeroed by adj.
        return torch.softmax(e, dim=-1) * adj

    def forward(self, f: Tensor, pos: Tensor, adj: Tensor, weights: Tensor) -> Tensor:
        """New node features ``(B, N, out_dim)``; ``weights`` is S (0 off the edges)."""
        a = self.attention(f, pos, adj) * weights
        out = self.filters[0](f)
        x = f
        for w_k in self.filters[1:]:
            x = a @ x  # (α ⊙ S)^k F, one 1-hop aggregation at a time
            out = out + w_k(x)
        return F.relu(out)


# ---------------------------------------------------------------------------- inference
#: Fewest beads per thread for which :func:`_per_bead_parallel` splits the batch.
MIN_BEADS_PER_THREAD = 4
#: Most beads per call of the compiled branches; larger chunks go in pieces. On the 2-core
#: VM (2 MiB of L2 per core) the ResNet branch took 0.41 ms per bead in calls of 12–13
#: beads, 0.51–0.54 ms for 16–26 and 0.84 ms for 50 (``docs/ihvin_gat.md``).
MAX_BEADS_PER_CALL = 13
_pool: ThreadPoolExecutor | None = None
_pool_key = (0, 0)  # (process id, workers): a forked child has none of the parent's threads


def _one_thread() -> None:
    torch.set_num_threads(1)


def _per_bead_parallel(
    fn: Callable[[Tensor], tuple[Tensor | None, ...]], maps: Tensor, threads: int
) -> tuple[Tensor | None, ...]:
    """``fn(maps)``, computed on the beads split into one chunk per thread, at once.

    Called with one intra-op thread (see :meth:`IHVINGAT.forward`); ``threads`` is the
    caller's torch thread count. Each chunk runs single-threaded on its own OS thread (the
    frozen graphs release the GIL), which on two cores beats two intra-op threads on the
    whole batch: the per-bead convolutions are small, and intra-op threads synchronise
    after every one. The result is the same as ``fn(maps)`` on the whole batch (every bead
    is computed alone; GroupNorm never mixes beads). With one thread or few beads, all
    chunks run on the calling thread. Each thread's share goes in calls of at most
    :data:`MAX_BEADS_PER_CALL` beads, whose tensors stay in the core's cache.
    """
    global _pool, _pool_key
    k = min(threads, maps.shape[0] // MIN_BEADS_PER_THREAD)
    if k < 2:
        return _in_pieces(fn, maps)
    if _pool is None or _pool_key != (os.getpid(), k - 1):
        if _pool is not None and _pool_key[0] == os.getpid():
            _pool.shutdown(wait=False)
        _pool = ThreadPoolExecutor(k - 1, thread_name_prefix="ihvin", initializer=_one_thread)
        _pool_key = (os.getpid(), k - 1)
    chunks = maps.tensor_split(k)
    futures = [_pool.submit(_in_pieces, fn, chunk) for chunk in chunks[1:]]
    parts = [_in_pieces(fn, chunks[0])] + [f.result() for f in futures]
    return _cat(parts)


def _in_pieces(
    fn: Callable[[Tensor], tuple[Tensor | None, ...]], maps: Tensor
) -> tuple[Tensor | None, ...]:
    """``fn(maps)`` in calls of at most :data:`MAX_BEADS_PER_CALL` beads (cache-sized)."""
    pieces = -(-maps.shape[0] // MAX_BEADS_PER_CALL)
    if pieces <= 1:
        return fn(maps)
    return _cat([fn(piece) for piece in maps.tensor_split(pieces)])


def _cat(parts: list[tuple[Tensor | None, ...]]) -> tuple[Tensor | None, ...]:
    return tuple(None if o[0] is None else torch.cat(o) for o in zip(*parts, strict=True))


class _IntraOpThreads:
    """``with _IntraOpThreads(n):`` runs the block with ``n`` torch intra-op threads."""

    def __init__(self, n: int) -> None:
        self.n, self.before = n, n

    def __enter__(self) -> int:
        self.before = torch.get_num_threads()
        if self.before != self.n:
            torch.set_num_threads(self.n)
        return self.before

    def __exit__(self, *exc: object) -> None:
        if self.before != self.n:
            torch.set_num_threads(self.before)


# ---------------------------------------------------------------------------- static map
def static_occupancy(
    maps: Tensor, positions: Tensor, types: Tensor, mask: Tensor, safe_distances: Tensor
) -> Tensor:
    """``(B, N, H, W)``: each bead's occupancy map less the other real beads' footprints.

    What stays occupied is what will not move: arrived beads, obstacles, inflated
    impurities and debris, wall margins and the padding (``IHVINGATConfig.static_map``).
    A footprint is drawn as the env draws it
    (:func:`oet_gym.safe_distance.footprint_offsets`): the cells whose centre is closer
    than ``r_s[t_i][t_j]`` (here in cells) to bead j's cell, in bead i's target-centred
    map (bead i at ``(H // 2, W // 2)``). A cell that another real bead's footprint covers
    counts as free even where an arrived bead covers it too, except outside the workspace
    (the maps are a workspace-sized patch), which stays occupied. Padding beads (``mask``
    False) draw nothing.

    Args:
        maps: ``(B, N, C, H, W)`` observation maps (channel 2: occupancy).
        positions: ``(B, N, 2)`` bead cells (row, col).
        types: ``(B, N)`` type indices (any valid index on padding).
        mask: ``(B, N)`` True for real beads.
        safe_distances: ``(T, T)`` or ``(B, T, T)`` r_s in cells.
    """
    b, n, _, h, w = maps.shape
    rs = safe_distances.to(torch.float64)
    if rs.dim() == 2:
        rs = rs.expand(b, -1, -1)
    batch = torch.arange(b, device=maps.device)[:, None, None]
    # squared distances are whole numbers: d² < r² exactly when d² <= ceil(r²) - 1
    limit = torch.ceil(rs[batch, types[:, :, None], types[:, None, :]] ** 2).to(torch.int32) - 1
    offset = (positions[:, None, :, :] - positions[:, :, None, :]).round().to(torch.int32)
    eye = torch.eye(n, dtype=torch.bool, device=maps.device)
    # a pair that is not two real beads gets limit -1: it covers nothing
    limit = limit.masked_fill(~(mask[:, :, None] & mask[:, None, :]) | eye, -1)
    # Stamp every pair's disc (cells within its reach) into bead i's map: O(pairs · reach²)
    # instead of a distance per pair and cell.
    reach = math.isqrt(max(int(limit.max()) if limit.numel() else 0, 0))
    span = torch.arange(-reach, reach + 1, device=maps.device, dtype=torch.int32)
    d_row, d_col = (t.reshape(-1) for t in torch.meshgrid(span, span, indexing="ij"))
    near = (limit >= 0) & (offset[..., 0].abs() <= h // 2 + reach)
    near &= offset[..., 1].abs() <= w // 2 + reach
    bb, ii, jj = torch.nonzero(near, as_tuple=True)  # the pairs that can reach i's map
    inside_disc = d_row[None] ** 2 + d_col[None] ** 2 <= limit[bb, ii, jj][:, None]  # (P, K²)
    r = offset[bb, ii, jj, 0][:, None] + d_row[None] + h // 2  # map row of each stamp cell
    c = offset[bb, ii, jj, 1][:, None] + d_col[None] + w // 2
    hit = inside_disc & (r >= 0) & (r < h) & (c >= 0) & (c < w)
    flat = ((bb[:, None] * n + ii[:, None]) * h + r) * w + c
    covered = torch.zeros(b * n * h * w, dtype=torch.bool, device=maps.device)
    covered[flat[hit].long()] = True
    covered = covered.view(b, n, h, w)
    rows = torch.arange(h, device=maps.device, dtype=torch.int32) - h // 2
    cols = torch.arange(w, device=maps.device, dtype=torch.int32) - w // 2
    # outside the workspace (the padding) stays occupied under any footprint
    cell = positions.round().to(torch.int32)
    g_row = rows[None, None, :] + cell[..., 0:1]  # (B, N, H): the map rows' workspace rows
    g_col = cols[None, None, :] + cell[..., 1:2]
    inside = ((g_row >= 0) & (g_row < h))[..., :, None] & ((g_col >= 0) & (g_col < w))[..., None, :]
    return maps[:, :, 2] * (~(covered & inside)).to(maps.dtype)


# ---------------------------------------------------------------------------- path features
#: Path features per bead (``IHVINGATConfig.path_features``): the progress of each of the
#: nine moves along the static shortest path, the remaining path, its detour and whether
#: the goal is in reach.
N_PATH_FEATURES = N_ACTIONS + 3
#: :func:`path_features`' value for a move onto a cell that is not free or from which the
#: goal is out of reach (below any real progress, which is -1, 0 or 1).
BLOCKED_PROGRESS = -3.0
#: Widest map :func:`path_steps` takes (one 64-bit word per map row).
MAX_PATH_WIDTH = 64


def path_steps(free: np.ndarray, goal: np.ndarray, centre: tuple[int, int]) -> np.ndarray:
    """``(M, 9)`` moves from the 3 × 3 cells around ``centre`` to the goal; -1: no path.

    A breadth-first search over the free cells of each map, 8-connected (every move
    counts 1: the Chebyshev metric of the grid, with obstacles), from the goal cells
    (``goal``, sources even where not free) outwards until the nine cells (in
    ``oet_gym.actions.ACTION_DELTAS`` order around ``centre``) are reached or nothing new
    is. Every map row is one 64-bit word, so one BFS layer of all ``M`` maps is a few
    shifts, ors and ands on an ``(M, H)`` array. A cell outside the map, not free, or
    without a path gets -1.

    Args:
        free: ``(M, H, W)`` bool, the cells a bead may stand on (``W`` <= 64).
        goal: ``(M, H, W)`` bool, the goal cells.
        centre: ``(row, col)`` of the bead.
    """
    from oet_gym.actions import ACTION_DELTAS

    h, w = free.shape[1:]
    if w > MAX_PATH_WIDTH:
        raise ValueError(f"path_steps: maps at most {MAX_PATH_WIDTH} wide, got {w}")
    free = free | goal
    free_bits, reached = _row_words(free), _row_words(goal)  # (M, H)
    full = np.uint64((1 << w) - 1)
    one = np.uint64(1)
    rr = centre[0] + ACTION_DELTAS[:, 0]
    cc = centre[1] + ACTION_DELTAS[:, 1]
    inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
    rr, cc = np.clip(rr, 0, h - 1), np.clip(cc, 0, w - 1)
    bit = cc.astype(np.uint64)  # each cell's bit in its row's word
    # the cells that can still be reached: free ones inside the map
    open_ = free[:, rr, cc] & inside[None, :]
    steps = np.where(((reached[:, rr] >> bit) & one).astype(bool) & open_, 0, -1)
    todo = open_ & (steps < 0)
    grown = np.empty_like(reached)
    for k in range(1, h * w + 1):
        if not todo.any():
            break
        row = reached | ((reached << one) & full) | (reached >> one)
        grown[:] = row
        grown[:, 1:] |= row[:, :-1]
        grown[:, :-1] |= row[:, 1:]
        grown &= free_bits
        if np.array_equal(grown, reached):
            break
        reached, grown = grown, reached
        hit = ((reached[:, rr] >> bit) & one).astype(bool) & todo
        steps[hit] = k
        todo &= ~hit
    return steps


def _row_words(cells: np.ndarray) -> np.ndarray:
    """``(M, H)`` uint64: each row of ``(M, H, W)`` bool cells as a word, column c as bit c."""
    m, h, w = cells.shape
    packed = np.zeros((m, h, 8), dtype=np.uint8)
    packed[..., : -(-w // 8)] = np.packbits(cells, axis=2, bitorder="little")
    return packed.view("<u8")[..., 0].astype(np.uint64, copy=False)


def path_features(
    static: Tensor, positions: Tensor, goals: Tensor, workspace_free: Tensor | None = None
) -> Tensor:
    """``(M, N_PATH_FEATURES)`` static-path features of target-centred maps.

    The shortest path runs on a canvas twice the map's size around the bead, which holds
    the whole workspace wherever the bead stands: inside the map (the workspace-sized
    patch around the bead) the cells ``static`` leaves free (:func:`static_occupancy`;
    > 0.5 is occupied), outside it the rest of the workspace, which the map does not show,
    taken as free (the optimistic guess of a planner that has not seen a region), and
    beyond the workspace nothing. The goal is the bead's own (``goals``, workspace cells:
    the observation's ``goal``), not the map's goal channel, which projects a far goal onto
    the map's edge. So a goal beyond the map, or a way round through what the map does not
    show, still has a path.

    Per bead, from the moves to the goal along that path (:func:`path_steps`, Chebyshev):
    for every move ``a`` (in ``oet_gym.actions`` order) how much nearer the goal its cell is
    than the bead's (-1, 0 or 1; 0 for STOP; :data:`BLOCKED_PROGRESS` where the cell is not
    free or the goal out of reach from it), then the remaining moves and the detour
    (remaining minus the straight Chebyshev distance), both over the map's side, and 1 if
    the goal is in reach (else all 0 but the blocked moves). The guided decoding adds a
    path prior like this to the logits; here the model gets it as an input and learns how
    to use it.

    With ``workspace_free`` the rest of the workspace is what it says instead of free:
    the canvas then holds the true static map, and a bead whose map hides a wall near the
    workspace's edge is not led to it and back. (A bead's map is centred on it, so a bead
    off the centre does not see the far edge of the workspace.)

    Args:
        static: ``(M, H, W)`` maps, the bead at ``(H // 2, W // 2)``; the workspace is
            ``H × W`` too (``W`` <= 32, so that the canvas fits :func:`path_steps`).
        positions: ``(M, 2)`` bead cells (row, col) in the workspace.
        goals: ``(M, 2)`` goal cells in the workspace.
        workspace_free: ``(M, H, W)`` bool, in workspace cells: where each bead may stand
            around the static obstacles and the arrived beads (the planners' free cells,
            :func:`oet_agents.ihvin.decode.free_cells` of its type); None: the part its
            map does not show is taken as free.
    """
    m, h, w = static.shape
    pos = positions.detach().cpu().round().to(torch.int64).numpy()
    goal = goals.detach().cpu().round().to(torch.int64).numpy()
    # canvas cell (y, x) is workspace cell (y - h + row, x - w + col); the bead at (h, w)
    ys, xs = np.arange(2 * h), np.arange(2 * w)
    in_rows = (ys[None] >= h - pos[:, :1]) & (ys[None] < 2 * h - pos[:, :1])
    in_cols = (xs[None] >= w - pos[:, 1:]) & (xs[None] < 2 * w - pos[:, 1:])
    inside = in_rows[:, :, None] & in_cols[:, None, :]
    r0, c0 = h - h // 2, w - w // 2  # where the map's (0, 0) lies on the canvas
    if workspace_free is None:
        free = inside
    else:
        if tuple(workspace_free.shape) != (m, h, w):
            raise ValueError(
                f"workspace_free must be ({m}, {h}, {w}), got {tuple(workspace_free.shape)}"
            )
        known = workspace_free.detach().cpu().numpy().astype(bool)
        if ((pos >= 0) & (pos < (h, w))).all():  # the workspace lies inside the canvas
            free = np.zeros_like(inside)
            for k, (r, c) in enumerate(pos.tolist()):  # one slice copy a bead
                free[k, h - r : 2 * h - r, w - c : 2 * w - c] = known[k]
        else:  # a bead off the workspace: the cells nearest the canvas's, masked
            rows = np.clip(ys[None] - h + pos[:, :1], 0, h - 1)  # (M, 2H) workspace rows
            cols = np.clip(xs[None] - w + pos[:, 1:], 0, w - 1)
            free = known[np.arange(m)[:, None, None], rows[:, :, None], cols[:, None, :]] & inside
        free[:, r0 : r0 + h, c0 : c0 + w] = inside[:, r0 : r0 + h, c0 : c0 + w]
    free[:, r0 : r0 + h, c0 : c0 + w] &= static.detach().cpu().numpy() <= 0.5
    free[:, h, w] = True  # where the bead stands
    target = np.zeros_like(free)
    gy = np.clip(goal[:, 0] - pos[:, 0] + h, 0, 2 * h - 1)
    gx = np.clip(goal[:, 1] - pos[:, 1] + w, 0, 2 * w - 1)
    target[np.arange(m), gy, gx] = True
    steps = torch.from_numpy(path_steps(free, target, (h, w))).to(static.device, static.dtype)
    here = steps[:, 0]
    reach = here >= 0
    ok = reach[:, None] & (steps >= 0)
    progress = torch.where(ok, here[:, None] - steps, torch.full_like(steps, BLOCKED_PROGRESS))
    straight = torch.from_numpy(np.abs(goal - pos).max(axis=1)).to(static.device, static.dtype)
    side = float(max(h, w))
    zero = torch.zeros_like(here)
    remaining = torch.where(reach, here / side, zero)
    detour = torch.where(reach, (here - straight) / side, zero)
    return torch.cat(
        [progress, remaining[:, None], detour[:, None], reach[:, None].to(static.dtype)], dim=1
    )


# ---------------------------------------------------------------------------- the model
class IHVINGAT(nn.Module):
    """IHVIN-GAT and its ablations (``config.variant``); see the module docstring.

    ``forward(maps, positions, types, mask, safe_distances) -> logits (B, N, 9)``. The
    single-target variants (``"vin"``, ``"hvin"``, ``"ihvin"``) use only ``maps`` (and
    ``mask``); each bead is then planned alone.
    """

    def __init__(self, config: IHVINGATConfig | None = None) -> None:
        super().__init__()
        self.config = c = config if config is not None else IHVINGATConfig()
        self.hvin = HVIN(c)
        self.resnet = LocalResNet(c) if c.uses_resnet else None
        q = c.q_channels
        if not c.uses_graph:
            # Single-target head: the q_channels features of the centre cell (and Feature 2
            # projected to as many), then a linear layer to the nine actions.
            self.feature2_proj = nn.Linear(c.resnet_out, q) if c.uses_resnet else None
            self.fusion = nn.Linear(2 * q if c.uses_resnet else q, N_ACTIONS)
            self.graph = nn.ModuleList()
            self.head: nn.Linear | None = None
        else:
            # Node feature: the 3×3 patch of Feature 1, flattened, stacked with Feature 2
            # projected to the same size, then a linear layer (Fig. 5c).
            self.feature2_proj = nn.Linear(c.resnet_out, 9 * q) if c.uses_resnet else None
            width = 18 * q if c.uses_resnet else 9 * q
            if c.path_features:  # the path features join last
                width += N_PATH_FEATURES
            self.fusion = nn.Linear(width, c.node_dim)
            dims = [c.node_dim] + [c.graph_dim] * c.graph_layers
            self.graph = nn.ModuleList(
                GraphAttentionLayer(dims[i], dims[i + 1], c.graph_hops, c.attention_dim)
                for i in range(c.graph_layers)
            )
            self.head = nn.Linear(c.graph_dim, N_ACTIONS)
        # s_{i-p} of eq. 9: one raw parameter per unordered type pair (diagonal included).
        n_pairs = c.n_types * (c.n_types + 1) // 2
        self.edge_weight_raw = nn.Parameter(torch.zeros(n_pairs)) if c.uses_edge_weights else None
        rows, cols = torch.triu_indices(c.n_types, c.n_types)
        pair_index = torch.zeros(c.n_types, c.n_types, dtype=torch.long)
        pair_index[rows, cols] = torch.arange(n_pairs)
        pair_index[cols, rows] = torch.arange(n_pairs)
        self.pair_index: Tensor
        self.register_buffer("pair_index", pair_index, persistent=False)

    # ------------------------------------------------------------------ parts
    def edge_weights(self) -> Tensor:
        """The ``(T, T)`` symmetric table s_{i-p} > 0 with ``max = 1`` (eq. 9).

        All ones for the variants without edge weights.
        """
        t = self.config.n_types
        if self.edge_weight_raw is None:
            return torch.ones(t, t, device=self.pair_index.device)
        s = F.softplus(self.edge_weight_raw)
        return (s / s.max())[self.pair_index]

    def graph_edges(
        self, positions: Tensor, types: Tensor, mask: Tensor, safe_distances: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Edges and their weights S of eq. 9.

        Args:
            positions: ``(B, N, 2)`` bead cells (row, col), float.
            types: ``(B, N)`` type indices.
            mask: ``(B, N)`` True for real beads.
            safe_distances: ``(T, T)`` or ``(B, T, T)`` r_s in cells.

        Returns:
            ``adj (B, N, N)`` bool (i ≠ j, both real, ``‖x_i − x_j‖ < β·r_s[t_i][t_j]``;
            without edge weights the radius is ``β·max r_s``) and ``S (B, N, N)`` float
            (``s[t_i][t_j]`` on the edges, 0 elsewhere).
        """
        c = self.config
        rs = safe_distances.to(positions.dtype)
        if rs.dim() == 2:
            rs = rs.expand(positions.shape[0], -1, -1)
        dist = torch.cdist(positions, positions)
        t = types
        if c.uses_edge_weights:
            b = torch.arange(positions.shape[0], device=positions.device)[:, None, None]
            radius = c.beta * rs[b, t[:, :, None], t[:, None, :]]
        else:
            radius = c.beta * rs.amax(dim=(1, 2))[:, None, None]
        n = positions.shape[1]
        eye = torch.eye(n, dtype=torch.bool, device=positions.device)
        adj = (dist < radius) & mask[:, :, None] & mask[:, None, :] & ~eye
        if c.uses_edge_weights:
            s = self.edge_weights()
            weights = s[t[:, :, None], t[:, None, :]] * adj
        else:
            weights = adj.to(positions.dtype)
        return adj, weights

    # ------------------------------------------------------------------ inference
    def compile_for_inference(self, example_beads: int = 4) -> bool:
        """Trace and freeze the per-bead branches for faster inference (same outputs).

        The HVIN and ResNet branches run as frozen ``torch.jit.trace`` graphs (the 24
        value-iteration steps lose their Python overhead), the HVIN branch first rewritten
        exactly (:class:`FoldedHVIN`: the linear reward network folded into one
        convolution, the reward term of the Bellman update computed once per level, and
        only the cells the patch that Feature 1 is read at depends on).
        ``torch.jit.optimize_for_inference`` (oneDNN layouts) is not applied: with the
        GroupNorms between the convolutions it converted layouts at every block and was
        slower on both branches.
        They are used only in eval mode without autograd (``torch.no_grad`` or
        ``inference_mode``); :meth:`train` and :meth:`load_state_dict` drop them, so they
        never run stale weights. Returns False (and stays eager) if tracing fails on this
        platform (or a PyTorch without TorchScript).

        A model with the same config and weights as one compiled before in this process
        gets that one's graphs (the last :data:`COMPILED_CACHE_SIZE` are kept), since
        PyTorch never frees a traced graph.
        """
        self.eval()
        key = self._weights_key(example_beads)
        if key in _COMPILED:
            _COMPILED.move_to_end(key)
            self._inference = _COMPILED[key]
            return True
        h, w = self.config.grid_shape
        channels = self.config.hvin_channels
        example = torch.zeros(example_beads, channels, h, w, device=self.pair_index.device)
        try:
            with torch.no_grad(), warnings.catch_warnings():
                # TorchScript is deprecated in favour of torch.compile, which needs a C++
                # toolchain and tens of seconds per shape on CPU; tracing takes about one.
                warnings.simplefilter("ignore", DeprecationWarning)
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                frozen: list[Any] = []
                radius = 1 if self.config.uses_graph else 0  # the cells Feature 1 is read at
                for branch in (FoldedHVIN(self.hvin, radius).eval(), self.resnet):
                    if branch is None:
                        frozen.append(None)
                        continue
                    frozen.append(torch.jit.freeze(torch.jit.trace(branch, example)))
        except (RuntimeError, AttributeError, torch.jit.Error):  # no TorchScript here
            self._inference = None
            return False
        with torch.no_grad():
            mismatch = self._check_compiled(frozen[0], frozen[1], radius)
        if mismatch:
            warnings.warn(
                f"IHVINGAT.compile_for_inference: the compiled {mismatch}; the model stays eager",
                RuntimeWarning,
                stacklevel=2,
            )
            self._inference = None
            return False
        self._inference = (frozen[0], frozen[1])
        _COMPILED[key] = self._inference
        while len(_COMPILED) > COMPILED_CACHE_SIZE:
            _COMPILED.popitem(last=False)
        return True

    def _check_compiled(self, hvin: Any, resnet: Any, radius: int) -> str:
        """What differs between the compiled branches and the eager ones on a probe.

        Empty when they agree (to 1e-4 of the output's scale) on random binary maps: the
        compiled graphs are a rewrite (:class:`FoldedHVIN`) that must stay the same function.
        """
        h, w = self.config.grid_shape
        gen = torch.Generator().manual_seed(0)
        shape = (2, self.config.hvin_channels, h, w)
        probe = (torch.rand(shape, generator=gen) > 0.7).float().to(self.pair_index.device)
        rows = slice(max(h // 2 - radius, 0), h // 2 + radius + 1)
        cols = slice(max(w // 2 - radius, 0), w // 2 + radius + 1)
        pairs = [("HVIN branch", hvin(probe), self.hvin(probe)[:, :, rows, cols])]
        if resnet is not None and self.resnet is not None:
            pairs.append(("ResNet branch", resnet(probe), self.resnet(probe)))
        for name, fast, ref in pairs:
            err = float((fast - ref).abs().max())
            if not err <= 1e-4 * (1.0 + float(ref.abs().max())):
                return f"{name} differs from the eager one by up to {err:.3g}"
        return ""

    def _weights_key(self, example_beads: int) -> tuple[str, str, int, str]:
        """What the frozen graphs depend on: config, weights (a digest), example, device."""
        digest = hashlib.sha256()
        for name, tensor in self.state_dict().items():
            digest.update(name.encode())
            digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
        device = str(self.pair_index.device)
        return (json.dumps(self.config.to_dict(), sort_keys=True), digest.hexdigest(),
                example_beads, device)  # fmt: skip

    _inference: tuple[Any, Any] | None = None

    def train(self, mode: bool = True) -> IHVINGAT:
        """As :meth:`nn.Module.train`; ``mode=True`` also drops the inference graphs."""
        if mode:
            self._inference = None
        return super().train(mode)

    def load_state_dict(self, *args: Any, **kwargs: Any) -> Any:
        """As :meth:`nn.Module.load_state_dict`; also drops the inference graphs."""
        self._inference = None
        return super().load_state_dict(*args, **kwargs)

    def __getstate__(self) -> dict[str, Any]:
        # The traced graphs do not pickle; a copy (e.g. in a worker process) recompiles.
        state = dict(super().__getstate__())
        state.pop("_inference", None)
        return state

    def _compiled(self) -> bool:
        """Whether a call now runs the compiled inference graphs."""
        return self._inference is not None and not self.training and not torch.is_grad_enabled()

    def node_features(self, maps: Tensor, threads: int = 1, extra: Tensor | None = None) -> Tensor:
        """Per-bead features of ``maps (M, C, H, W)``.

        ``(M, node_dim)`` for the graph variants, ``(M, 9)`` logits for the single-target ones.
        ``extra`` (``(M, N_PATH_FEATURES)``, with ``config.path_features``) joins the
        fusion layer's input after Feature 1 and Feature 2.
        With the compiled graphs, the beads are split over ``threads`` OS threads, in
        calls of at most :data:`MAX_BEADS_PER_CALL` beads (:func:`_per_bead_parallel`).
        """
        c = self.config
        fast = self._compiled()
        hvin, resnet = self._inference if fast and self._inference else (self.hvin, self.resnet)
        h, w = maps.shape[-2:]
        r0, c0 = h // 2, w // 2
        patch = (slice(r0 - 1, r0 + 2), slice(c0 - 1, c0 + 2)) if c.uses_graph else (r0, c0)

        def branches(x: Tensor) -> tuple[Tensor, Tensor | None]:
            # The compiled HVIN computes the patch only (FoldedHVIN's radius).
            q = hvin(x) if fast else hvin(x)[:, :, patch[0], patch[1]]
            return q.flatten(1), (resnet(x) if resnet is not None else None)

        local, feature2 = _per_bead_parallel(branches, maps, threads) if fast else branches(maps)
        assert local is not None
        if feature2 is not None and self.feature2_proj is not None:
            local = torch.cat([local, self.feature2_proj(feature2)], dim=1)
        if extra is not None:
            local = torch.cat([local, extra.to(local.dtype)], dim=1)
        out = self.fusion(local)
        return F.relu(out) if c.uses_graph else out

    # ------------------------------------------------------------------ forward
    def forward(
        self,
        maps: Tensor,
        positions: Tensor | None = None,
        types: Tensor | None = None,
        mask: Tensor | None = None,
        safe_distances: Tensor | None = None,
        goals: Tensor | None = None,
        workspace_free: Tensor | None = None,
    ) -> Tensor:
        """Action logits ``(B, N, 9)`` for every bead of every scene, in one pass.

        Args:
            maps: ``(B, N, 3, H, W)`` float observation maps (own position, goal, occupancy).
            positions: ``(B, N, 2)`` bead cells (row, col); required by the graph variants.
            types: ``(B, N)`` long type indices; required by the graph variants.
            mask: ``(B, N)`` bool, True for real beads (default: all real).
            safe_distances: ``(T, T)`` or ``(B, T, T)`` r_s in cells; required by the graph
                variants.
            goals: ``(B, N, 2)`` goal cells (row, col); required with
                ``config.path_features``, else unused.
            workspace_free: ``(B, N, H, W)`` bool, with ``config.path_features``: each
                bead's free cells over the whole workspace, for the part of the workspace
                its map does not show (:func:`path_features`); None: taken as free, as in
                training.

        Returns:
            Logits over :class:`oet_gym.actions.Action`; 0 for padding beads.

        Raises:
            ValueError: on inconsistent shapes or missing graph inputs.

        With the compiled graphs (:meth:`compile_for_inference`) the whole pass runs with
        one intra-op thread, the beads split over the caller's torch threads instead: an
        intra-op worker woken by any op of the pass stays spinning on its core for a while
        afterwards (OpenMP's wait policy), where the second chunk of beads has to run.
        """
        if not self._compiled():
            return self._forward(
                maps, positions, types, mask, safe_distances, goals, workspace_free, threads=1
            )
        with _IntraOpThreads(1) as threads:
            return self._forward(
                maps, positions, types, mask, safe_distances, goals, workspace_free, threads
            )

    def _forward(
        self,
        maps: Tensor,
        positions: Tensor | None,
        types: Tensor | None,
        mask: Tensor | None,
        safe_distances: Tensor | None,
        goals: Tensor | None,
        workspace_free: Tensor | None,
        threads: int,
    ) -> Tensor:
        c = self.config
        if maps.dim() != 5 or tuple(maps.shape[2:]) != (3, *c.grid_shape):
            raise ValueError(
                f"maps must be (B, N, 3, {c.grid_shape[0]}, {c.grid_shape[1]}), "
                f"got {tuple(maps.shape)}"
            )
        b, n = maps.shape[:2]
        if mask is None:
            mask = torch.ones(b, n, dtype=torch.bool, device=maps.device)
        if tuple(mask.shape) != (b, n):
            raise ValueError(f"mask must be ({b}, {n}), got {tuple(mask.shape)}")
        mask = mask.bool()
        if not c.uses_graph:
            feats = self.node_features(maps[mask], threads)
            nodes = feats.new_zeros(b, n, feats.shape[-1])
            nodes[mask] = feats
            return nodes
        if positions is None or types is None or safe_distances is None:
            raise ValueError(f"variant {c.variant!r} needs positions, types and safe_distances")
        if tuple(positions.shape) != (b, n, 2) or tuple(types.shape) != (b, n):
            raise ValueError(
                f"positions must be ({b}, {n}, 2) and types ({b}, {n}), got "
                f"{tuple(positions.shape)} and {tuple(types.shape)}"
            )
        t = c.n_types
        if tuple(safe_distances.shape[-2:]) != (t, t) or safe_distances.dim() not in (2, 3):
            raise ValueError(
                f"safe_distances must be ({t}, {t}) or (B, {t}, {t}), "
                f"got {tuple(safe_distances.shape)}"
            )
        real_types = types[mask]
        if real_types.numel() and (real_types.min() < 0 or real_types.max() >= t):
            raise ValueError(f"types must lie in [0, {t}), got {real_types.unique().tolist()}")
        pos = positions.to(maps.dtype)
        types = types.long().masked_fill(~mask, 0)  # padding may carry any type
        maps, extra = self._static_inputs(
            maps, pos, types, mask, safe_distances, goals, workspace_free
        )
        feats = self.node_features(maps[mask], threads, extra)
        nodes = feats.new_zeros(b, n, feats.shape[-1])
        nodes[mask] = feats
        adj, weights = self.graph_edges(pos, types, mask, safe_distances)
        pos_scaled = pos / float(max(c.grid_shape))
        x = nodes
        for layer in self.graph:
            x = layer(x, pos_scaled, adj, weights)
        head = self.head
        if head is None:  # unreachable: every graph variant builds a head
            raise RuntimeError("graph variant without an output head")
        return head(x) * mask[:, :, None]

    def _static_inputs(
        self,
        maps: Tensor,
        pos: Tensor,
        types: Tensor,
        mask: Tensor,
        safe_distances: Tensor,
        goals: Tensor | None,
        workspace_free: Tensor | None,
    ) -> tuple[Tensor, Tensor | None]:
        """``maps`` with the static map stacked (``static_map``) and the path features."""
        c = self.config
        b, n = maps.shape[:2]
        extra = None
        if c.static_map or c.path_features:
            static = static_occupancy(maps, pos, types, mask, safe_distances)
            if c.path_features:
                if goals is None or tuple(goals.shape) != (b, n, 2):
                    got = None if goals is None else tuple(goals.shape)
                    raise ValueError(f"path_features needs goals ({b}, {n}, 2), got {got}")
                known = None
                if workspace_free is not None:
                    if tuple(workspace_free.shape) != (b, n, *c.grid_shape):
                        raise ValueError(
                            f"workspace_free must be ({b}, {n}, {c.grid_shape[0]}, "
                            f"{c.grid_shape[1]}), got {tuple(workspace_free.shape)}"
                        )
                    known = workspace_free[mask]
                extra = path_features(static[mask], pos[mask], goals[mask], known)
            if c.static_map:
                maps = torch.cat([maps, static[:, :, None]], dim=2)
        return maps, extra

    def action_probabilities(self, *args: Tensor | None, **kwargs: Tensor | None) -> Tensor:
        """Softmax of :meth:`forward` over the nine actions (uniform for padding beads)."""
        return torch.softmax(self(*args, **kwargs), dim=-1)

    # ------------------------------------------------------------------ checkpoints
    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the config (as JSON text) and the ``state_dict`` to ``path`` (``torch.save``)."""
        torch.save(
            {
                "format": CHECKPOINT_FORMAT,
                "config": json.dumps(self.config.to_dict()),
                "state_dict": self.state_dict(),
            },
            Path(path),
        )

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        config: IHVINGATConfig | None = None,
        map_location: str | torch.device = "cpu",
        free_fields: tuple[str, ...] = (),
    ) -> IHVINGAT:
        """Rebuild a model from :meth:`save`'s file (``torch.load(weights_only=True)``).

        Args:
            path: The checkpoint.
            config: If given, the checkpoint's config must equal it, except in
                ``free_fields``; the model is then built with ``config`` and the
                checkpoint's weights. Free may be ``"vi_iterations"`` (the value-iteration
                steps share their weights) and ``"static_map"``: a checkpoint without the
                static map loads into a model with it, the reward networks' weights for
                the fourth map set to zero, so the model computes the same function
                until it is trained; likewise ``"path_features"`` (zero fusion weights
                for the path features).
            map_location: Device for the tensors.
            free_fields: See ``config``.

        Raises:
            CheckpointError: (a ``ValueError``) if the file is unreadable (truncated,
                corrupt), not an IHVIN-GAT checkpoint, of another config than ``config``, or
                its weights do not fit the architecture its config describes; the message
                names the field, key or shape that differs.
        """
        path = Path(path)
        try:
            blob = torch.load(path, map_location=map_location, weights_only=True)
        except FileNotFoundError:
            raise
        except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile) as err:
            raise CheckpointError(
                f"{path}: not a readable checkpoint (truncated or corrupt?): {err}"
            ) from err
        except Exception as err:  # the unpickler raises assorted types on corrupt data
            raise CheckpointError(f"{path}: not a readable checkpoint: {err!r}") from err
        if not isinstance(blob, dict) or blob.get("format") != CHECKPOINT_FORMAT:
            found = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
            raise CheckpointError(
                f"{path}: not an IHVIN-GAT checkpoint (format {found!r}, "
                f"expected {CHECKPOINT_FORMAT!r})"
            )
        try:
            saved = IHVINGATConfig.from_dict(json.loads(blob["config"]))
        except (KeyError, TypeError, ValueError) as err:
            raise CheckpointError(f"{path}: bad config in checkpoint: {err}") from err
        built = saved
        if config is not None and saved != config:
            for name in ("static_map", "path_features"):  # its weights would be lost
                if getattr(saved, name) and not getattr(config, name):
                    free_fields = tuple(f for f in free_fields if f != name)
            diffs = _config_diffs(saved, config, skip=free_fields)
            if diffs:
                raise CheckpointError(
                    f"{path}: checkpoint config differs from the expected: {diffs}"
                )
            built = config
        model = cls(built)
        state = blob.get("state_dict")
        if not isinstance(state, dict):
            raise CheckpointError(f"{path}: checkpoint has no state_dict")
        if built.static_map and not saved.static_map:
            state = _with_static_inputs(state, model.state_dict())
        if built.path_features and not saved.path_features:
            state = _with_path_inputs(state, model.state_dict())
        _check_state(path, model.state_dict(), state)
        model.load_state_dict(state)
        return model.to(map_location)


def _with_static_inputs(state: dict[str, Any], expected: dict[str, Any]) -> dict[str, Any]:
    """``state`` with zero weights for the static map added to the HVIN reward networks."""
    out = dict(state)
    for key, want in expected.items():
        got = state.get(key)
        if (
            key.startswith("hvin.levels.")
            and key.endswith("reward_hidden.weight")
            and isinstance(got, Tensor)
            and got.dim() == 4
            and got.shape[1] + 1 == want.shape[1]
        ):
            out[key] = torch.cat([got, got.new_zeros(got.shape[0], 1, *got.shape[2:])], dim=1)
    return out


def _with_path_inputs(state: dict[str, Any], expected: dict[str, Any]) -> dict[str, Any]:
    """``state`` with zero fusion weights for the path features (the last inputs)."""
    out = dict(state)
    got, want = state.get("fusion.weight"), expected["fusion.weight"]
    if (
        isinstance(got, Tensor)
        and got.dim() == 2
        and got.shape[1] + N_PATH_FEATURES == want.shape[1]
    ):
        out["fusion.weight"] = torch.cat([got, got.new_zeros(got.shape[0], N_PATH_FEATURES)], 1)
    return out


def _config_diffs(
    saved: IHVINGATConfig, expected: IHVINGATConfig, skip: tuple[str, ...] = ()
) -> str:
    a, b = saved.to_dict(), expected.to_dict()
    return "; ".join(
        f"{k}: checkpoint {a[k]!r}, expected {b[k]!r}" for k in a if a[k] != b[k] and k not in skip
    )


def _check_state(path: Path, expected: dict[str, Any], state: dict[str, Any]) -> None:
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    problems = []
    if missing:
        problems.append(f"missing keys {missing[:5]}{' …' if len(missing) > 5 else ''}")
    if unexpected:
        problems.append(f"unexpected keys {unexpected[:5]}{' …' if len(unexpected) > 5 else ''}")
    for key in sorted(set(expected) & set(state)):
        got = state[key]
        if not isinstance(got, Tensor) or got.shape != expected[key].shape:
            shape = tuple(got.shape) if isinstance(got, Tensor) else type(got).__name__
            want = tuple(expected[key].shape)
            problems.append(f"{key}: shape {shape} in checkpoint, {want} in model")
    if problems:
        raise CheckpointError(
            f"{path}: weights do not match the architecture of its config: " + "; ".join(problems)
        )
