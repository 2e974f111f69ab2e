"""Model inputs from the env's ``(observations, infos)``, and padding of several scenes."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from oet_gym.types import AgentID

__all__ = ["INPUT_KEYS", "inputs_from_env", "pad_scenes"]

#: The keys of an inputs dict, in :meth:`IHVINGAT.forward`'s argument order.
INPUT_KEYS = ("maps", "positions", "types", "mask", "safe_distances", "goals")


def inputs_from_env(
    observations: Mapping[AgentID, Mapping[str, Any]],
    infos: Mapping[AgentID, Mapping[str, Any]],
) -> dict[str, Tensor]:
    """One scene's model inputs, batch size 1: ``model(**inputs_from_env(obs, infos))``.

    Bead ``j`` of the scene is the ``j``-th agent of ``observations`` (iteration order), so
    ``logits[0, j]`` is the action of ``list(observations)[j]``. Only the agents present in
    ``observations`` (the active ones) are nodes; arrived beads appear in the occupancy maps.

    Returns:
        ``maps (1, N, 3, H, W)`` float32, ``positions (1, N, 2)`` float32 cells (row, col),
        ``types (1, N)`` int64, ``mask (1, N)`` bool (all True), ``safe_distances (T, T)``
        float32 r_s in cells (``snapshot.safe_distances / snapshot.cell_um``), ``goals
        (1, N, 2)`` float32 goal cells (the observations' ``goal``).

    Raises:
        ValueError: if there are no agents, or the infos carry no snapshot.
    """
    agents = list(observations)
    if not agents:
        raise ValueError("inputs_from_env: no agents in observations")
    snapshot = infos.get(agents[0], {}).get("snapshot")
    if snapshot is None:
        raise ValueError(f"inputs_from_env: infos[{agents[0]!r}] has no 'snapshot'")
    maps = np.stack([np.asarray(observations[a]["maps"], dtype=np.float32) for a in agents])
    pos = np.stack([np.asarray(observations[a]["position"], dtype=np.float32) for a in agents])
    types = np.array([int(observations[a]["bead_type"]) for a in agents], dtype=np.int64)
    goals = np.stack([np.asarray(observations[a]["goal"], dtype=np.float32) for a in agents])
    rs = np.asarray(snapshot.safe_distances, dtype=np.float32) / np.float32(snapshot.cell_um)
    return {
        "maps": torch.from_numpy(maps)[None],
        "positions": torch.from_numpy(pos)[None],
        "types": torch.from_numpy(types)[None],
        "mask": torch.ones(1, len(agents), dtype=torch.bool),
        "safe_distances": torch.from_numpy(rs),
        "goals": torch.from_numpy(goals)[None],
    }


def pad_scenes(scenes: Sequence[Mapping[str, Tensor]]) -> dict[str, Tensor]:
    """Stack single-scene inputs (as from :func:`inputs_from_env`) into one padded batch.

    Scenes with fewer beads are padded with zeros and ``mask = False`` up to the largest
    ``N``; ``safe_distances`` becomes ``(B, T, T)`` (a ``(T, T)`` or ``(1, T, T)`` table per
    scene); ``goals`` is kept where every scene has them.

    Raises:
        ValueError: if ``scenes`` is empty.
    """
    if not scenes:
        raise ValueError("pad_scenes: no scenes")
    b = len(scenes)
    n = max(int(s["maps"].shape[1]) for s in scenes)
    out: dict[str, Tensor] = {}
    keys = ["maps", "positions", "types", "mask"]
    if all("goals" in s for s in scenes):
        keys.append("goals")
    for key in keys:
        first = scenes[0][key]
        buf = first.new_zeros((b, n, *first.shape[2:]))
        for i, s in enumerate(scenes):
            buf[i, : s[key].shape[1]] = s[key][0]
        out[key] = buf
    out["safe_distances"] = torch.stack(
        [s["safe_distances"].reshape(s["safe_distances"].shape[-2:]) for s in scenes]
    )
    return out
