"""A ``torch.utils.data.IterableDataset`` over :class:`oet_agents.dataset.ExpertDataset`.

Each data-loader worker reads its own share of the shards (shard ``i`` goes to worker
``i % num_workers``), so every sample comes once per epoch however many workers load.
Call :meth:`TorchExpertDataset.set_epoch` before each epoch for a new shuffle order.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from oet_agents.dataset import ExpertDataset

__all__ = ["TorchExpertDataset"]

#: The sample keys handed to torch (the per-sample tensors; graph inputs stay in steps()).
TENSOR_KEYS = ("maps", "position", "goal", "bead_type", "action_mask", "action")


class TorchExpertDataset(IterableDataset):  # type: ignore[type-arg]
    """Samples of one split as tensor dicts (``maps`` float32 ``(3, H, W)``, ``action``...).

    Example:
        >>> ds = TorchExpertDataset("data/expert", "train", shuffle=True)  # doctest: +SKIP
        >>> loader = torch.utils.data.DataLoader(ds, batch_size=64, num_workers=2)  # doctest: +SKIP
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        *,
        shuffle: bool = False,
        buffer_size: int = 4096,
        seed: int = 0,
    ) -> None:
        """Open ``split`` of the data set in ``root`` (see :class:`ExpertDataset`)."""
        super().__init__()
        self.source = ExpertDataset(root, split)
        self.shuffle = shuffle
        self.buffer_size = buffer_size
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Use the shuffle order of ``epoch``."""
        self.epoch = epoch

    def __len__(self) -> int:
        """Number of samples of the split."""
        return len(self.source)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        """Yield this worker's samples."""
        info = get_worker_info()
        shards = range(len(self.source.shards))
        if info is not None:
            shards = shards[info.id :: info.num_workers]
        for sample in self.source.samples(
            shuffle=self.shuffle,
            buffer_size=self.buffer_size,
            seed=self.seed,
            epoch=self.epoch,
            shards=list(shards),
        ):
            yield {key: torch.as_tensor(np.asarray(sample[key])) for key in TENSOR_KEYS}
