"""The expert data set on disk: format ``oet-expert-dataset`` version 1, and its reader.

A data set is a folder holding ``manifest.json`` and shards ``{split}-{index:05d}.npz``
(``docs/dataset.md`` is the full reference). Each shard holds the whole episodes of a
contiguous range of cases of one split, rolled out by an expert
(:mod:`oet_agents.dataset_generate` writes them). A shard has four levels of rows, tied
together by index columns:

* cases (``case_*``): seed, bead counts, impurities, pattern, r_s table in cells, outcome;
* steps (``step_*``): one row per env step, with ``step_bead_start`` offsets into the beads;
* beads (``bead_*``): every bead of a step (the graph inputs: cell, goal, type, status);
* samples: one row per active bead per step, its observation and the expert action.

Observation maps are binary, so they are stored as ``uint8`` (lossless; the reader gives
``float32`` back, equal to the env's observation). Shards are deflated ``.npz`` files with
fixed zip timestamps, so the same samples give the same bytes.

:class:`ExpertDataset` streams one split shard by shard, never holding more than one shard
and a shuffle buffer; every problem with a shard (missing, empty, truncated, wrong keys,
wrong checksum, another format version) raises :class:`DatasetError` naming the file.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MANIFEST_NAME",
    "SHARD_KEYS",
    "SPLITS",
    "DatasetError",
    "ExpertDataset",
    "ShardEntry",
    "load_manifest",
    "read_shard",
    "shard_bytes",
    "write_atomic",
]

#: Format name written in the manifest and in every shard's ``meta``.
FORMAT_NAME = "oet-expert-dataset"
#: Format version; bumped whenever a key, dtype or meaning changes.
FORMAT_VERSION = 1
#: The manifest's file name inside a data set folder.
MANIFEST_NAME = "manifest.json"
#: The splits, in order.
SPLITS = ("train", "val", "test")

#: Every key of a shard with its dtype and shape (C cases, K steps, B beads, S samples,
#: T bead types, H x W grid). ``meta`` is the UTF-8 JSON of the shard's header.
SHARD_KEYS: dict[str, tuple[str, str]] = {
    "meta": ("uint8", "(n,) UTF-8 JSON: format, version, split, shard, cases, patterns"),
    "case_index": ("int32", "(C,) index of the case in its split"),
    "case_seed": ("int64", "(C,) env reset seed of the case"),
    "case_counts": ("int16", "(C, T) beads per type"),
    "case_impurities": ("int16", "(C,) number of impurities"),
    "case_pattern": ("int16", "(C,) index into meta['patterns']"),
    "case_rs_cells": ("float32", "(C, T, T) safe distances r_s in cells"),
    "case_success": ("bool", "(C,) every bead arrived"),
    "case_steps": ("int32", "(C,) env steps of the episode"),
    "case_timeouts": ("int16", "(C,) planning calls that hit the expert's time limit"),
    "step_case": ("int32", "(K,) row of the step's case"),
    "step_t": ("int32", "(K,) env step index (0 = after reset)"),
    "step_bead_start": ("int64", "(K + 1,) the step's beads are rows [start[k], start[k+1])"),
    "bead_cells": ("int16", "(B, 2) trap cell (row, col) of every bead"),
    "bead_goals": ("int16", "(B, 2) assigned goal cell (row, col)"),
    "bead_types": ("int8", "(B,) type index"),
    "bead_status": ("int8", "(B,) 0 active, 1 arrived, 2 escaped, 3 collided"),
    "maps": ("uint8", "(S, 3, H, W) observation maps, 0 or 1"),
    "position": ("float32", "(S, 2) observation 'position' (row, col)"),
    "goal": ("float32", "(S, 2) observation 'goal' (row, col)"),
    "bead_type": ("int8", "(S,) observation 'bead_type'"),
    "action_mask": ("int8", "(S, 9) observation 'action_mask'"),
    "action": ("uint8", "(S,) the expert's action"),
    "sample_step": ("int32", "(S,) row of the sample's step"),
    "sample_agent": ("int16", "(S,) the bead's index in its step's beads (agent order)"),
}

#: The row level of every key but ``meta`` and ``step_bead_start``.
_LEVELS = {
    key: "sample" if not key.startswith(("case_", "step_", "bead_")) else key.split("_")[0]
    for key in SHARD_KEYS
    if key not in ("meta", "step_bead_start")
}
_LEVELS.update(bead_type="sample", sample_step="sample", sample_agent="sample")

#: Fixed zip entry timestamp, for byte-identical shards.
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


class DatasetError(ValueError):
    """A data set folder, manifest or shard is missing, corrupt or of another format."""


@dataclass(frozen=True)
class ShardEntry:
    """One shard as listed in the manifest.

    Attributes:
        file: File name inside the data set folder.
        split: ``"train"``, ``"val"`` or ``"test"``.
        index: Shard index inside the split.
        cases: ``(first, stop)`` case indices of the split the shard holds.
        samples: Number of samples (active bead-steps).
        steps: Number of env steps.
        bytes: File size.
        sha256: Hex SHA-256 of the file.
    """

    file: str
    split: str
    index: int
    cases: tuple[int, int]
    samples: int
    steps: int
    bytes: int
    sha256: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (the manifest's entry)."""
        return {
            "file": self.file,
            "split": self.split,
            "index": self.index,
            "cases": list(self.cases),
            "samples": self.samples,
            "steps": self.steps,
            "bytes": self.bytes,
            "sha256": self.sha256,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str) -> ShardEntry:
        """Parse a manifest entry; ``where`` names the manifest in errors."""
        try:
            return cls(
                file=str(data["file"]),
                split=str(data["split"]),
                index=int(data["index"]),
                cases=(int(data["cases"][0]), int(data["cases"][1])),
                samples=int(data["samples"]),
                steps=int(data["steps"]),
                bytes=int(data["bytes"]),
                sha256=str(data["sha256"]),
            )
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise DatasetError(f"{where}: bad shard entry {dict(data)!r} ({exc!r})") from None


def shard_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """Serialise a shard: a deflated ``.npz`` with fixed timestamps, keys in given order."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key, arr in arrays.items():
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            data = io.BytesIO()
            np.lib.format.write_array(data, np.ascontiguousarray(arr), allow_pickle=False)
            zf.writestr(info, data.getvalue())
    return buf.getvalue()


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temp file and a rename (never half a file)."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def sha256_of(path: Path) -> str:
    """Hex SHA-256 of a file."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_shard(path: str | Path, entry: ShardEntry | None = None) -> dict[str, np.ndarray]:
    """Read and check one shard.

    Args:
        path: The shard file.
        entry: Its manifest entry; when given, the size and SHA-256 are checked too.

    Returns:
        Every key of :data:`SHARD_KEYS` as an array (``meta`` decoded into a dict under
        the key ``"meta"`` is left as bytes; use :func:`shard_meta`).

    Raises:
        DatasetError: naming the file and the problem: missing, empty, size or checksum
            mismatch, not a readable ``.npz`` (truncated or corrupt), missing or unknown
            keys, wrong dtypes, another format or version, inconsistent row counts, or no
            samples.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"shard {path}: file is missing")
    size = path.stat().st_size
    if size == 0:
        raise DatasetError(f"shard {path}: file is empty (0 bytes)")
    if entry is not None:
        if size != entry.bytes:
            raise DatasetError(
                f"shard {path}: size {size} bytes, the manifest says {entry.bytes} "
                "(truncated or overwritten)"
            )
        digest = sha256_of(path)
        if digest != entry.sha256:
            raise DatasetError(
                f"shard {path}: checksum mismatch (sha256 {digest}, the manifest says "
                f"{entry.sha256})"
            )
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
    except Exception as exc:  # zipfile, zlib and numpy raise many kinds
        raise DatasetError(
            f"shard {path}: not a readable .npz (truncated or corrupt: {exc!r})"
        ) from None
    _check_arrays(path, arrays)
    return arrays


def shard_meta(arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The decoded ``meta`` header of a shard's arrays."""
    meta: dict[str, Any] = json.loads(bytes(arrays["meta"]).decode("utf-8"))
    return meta


def _check_arrays(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    missing = sorted(set(SHARD_KEYS) - set(arrays))
    extra = sorted(set(arrays) - set(SHARD_KEYS))
    if missing or extra:
        raise DatasetError(
            f"shard {path}: wrong keys (missing {missing}, unexpected {extra}); "
            f"a {FORMAT_NAME} v{FORMAT_VERSION} shard has {list(SHARD_KEYS)}"
        )
    for key, (dtype, _) in SHARD_KEYS.items():
        if arrays[key].dtype != np.dtype(dtype):
            raise DatasetError(
                f"shard {path}: key {key!r} has dtype {arrays[key].dtype}, expected {dtype}"
            )
    try:
        meta = shard_meta(arrays)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"shard {path}: unreadable 'meta' header ({exc})") from None
    if meta.get("format") != FORMAT_NAME or meta.get("version") != FORMAT_VERSION:
        raise DatasetError(
            f"shard {path}: format {meta.get('format')!r} version {meta.get('version')!r}, "
            f"this reader reads {FORMAT_NAME!r} version {FORMAT_VERSION}"
        )
    n_samples = len(arrays["action"])
    if n_samples == 0:
        raise DatasetError(f"shard {path}: holds no samples (empty shard)")
    n_steps = len(arrays["step_case"])
    n_beads = len(arrays["bead_types"])
    rows = {"case": len(arrays["case_index"]), "step": n_steps, "bead": n_beads}
    rows["sample"] = n_samples
    for key, level in _LEVELS.items():
        if len(arrays[key]) != rows[level]:
            raise DatasetError(
                f"shard {path}: key {key!r} has {len(arrays[key])} rows, not {rows[level]}"
            )
    start = arrays["step_bead_start"]
    if len(start) != n_steps + 1 or start[0] != 0 or start[-1] != n_beads:
        raise DatasetError(f"shard {path}: 'step_bead_start' does not cover the beads")


def load_manifest(root: str | Path) -> dict[str, Any]:
    """Read and check ``root/manifest.json``.

    Raises:
        DatasetError: if it is missing, not JSON, or of another format or version.
    """
    path = Path(root) / MANIFEST_NAME
    if not path.is_file():
        raise DatasetError(f"{path}: no manifest (not an {FORMAT_NAME} folder)")
    try:
        manifest: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc})") from None
    if manifest.get("format") != FORMAT_NAME or manifest.get("version") != FORMAT_VERSION:
        raise DatasetError(
            f"{path}: format {manifest.get('format')!r} version {manifest.get('version')!r}, "
            f"this reader reads {FORMAT_NAME!r} version {FORMAT_VERSION}"
        )
    return manifest


class ExpertDataset:
    """Streaming reader of one split of an expert data set (numpy only).

    It loads one shard at a time, so a data set of any size streams in bounded memory.
    Iterating yields sample dicts (:meth:`samples`), batches (:meth:`batches`) or whole
    steps (:meth:`steps`, every bead of a step, as a graph model needs). With ``shuffle``
    the shard order is drawn per epoch and samples pass a shuffle buffer; every sample is
    yielded exactly once per epoch either way.

    A sample dict holds the bead's observation (``maps`` float32 ``(3, H, W)``,
    ``position``, ``goal``, ``bead_type``, ``action_mask``), the expert ``action``, the
    graph inputs of its step (``bead_cells``, ``bead_goals``, ``bead_types``,
    ``bead_status`` of every bead, ``rs_cells`` ``(T, T)``), ``agent`` (the bead's row in
    those) and where it came from (``split``, ``case``, ``t``).

    Example:
        >>> ds = ExpertDataset("data/expert", "train")  # doctest: +SKIP
        >>> for batch in ds.batches(64, shuffle=True, seed=0):  # doctest: +SKIP
        ...     loss = model(batch["maps"], ...)
    """

    def __init__(self, root: str | Path, split: str = "train", *, verify: bool = True) -> None:
        """Open ``split`` of the data set in ``root``.

        Args:
            root: The data set folder (holding ``manifest.json``).
            split: ``"train"``, ``"val"`` or ``"test"``.
            verify: Check each shard's size and SHA-256 against the manifest on load.

        Raises:
            DatasetError: for a bad manifest or an unknown split.
        """
        if split not in SPLITS:
            raise DatasetError(f"split={split!r} is invalid: allowed {list(SPLITS)}")
        self.root = Path(root)
        self.split = split
        self.verify = verify
        self.manifest = load_manifest(self.root)
        where = str(self.root / MANIFEST_NAME)
        self.shards: list[ShardEntry] = sorted(
            (
                e
                for e in (ShardEntry.from_dict(d, where) for d in self.manifest.get("shards", []))
                if e.split == split
            ),
            key=lambda e: e.index,
        )

    def __len__(self) -> int:
        """Number of samples of the split."""
        return sum(e.samples for e in self.shards)

    @property
    def n_steps(self) -> int:
        """Number of env steps of the split."""
        return sum(e.steps for e in self.shards)

    def load(self, shard: int | ShardEntry) -> dict[str, np.ndarray]:
        """Read one shard (by position in :attr:`shards` or by entry); see :func:`read_shard`."""
        entry = self.shards[shard] if isinstance(shard, int) else shard
        return read_shard(self.root / entry.file, entry if self.verify else None)

    def _shard_order(
        self, shuffle: bool, seed: int, epoch: int, shards: Sequence[int] | None
    ) -> list[int]:
        order = list(range(len(self.shards))) if shards is None else list(shards)
        if shuffle:
            rng = np.random.default_rng([seed, epoch])
            order = [order[i] for i in rng.permutation(len(order))]
        return order

    def samples(
        self,
        *,
        shuffle: bool = False,
        buffer_size: int = 4096,
        seed: int = 0,
        epoch: int = 0,
        shards: Sequence[int] | None = None,
    ) -> Iterator[dict[str, Any]]:
        """Yield every sample of the split once.

        Args:
            shuffle: Shuffle the shard order and the samples through a buffer.
            buffer_size: Samples held by the shuffle buffer.
            seed: Seed of the shuffle; ``(seed, epoch)`` fixes the order.
            epoch: Epoch number, for a new order each epoch.
            shards: Positions in :attr:`shards` to read (default: all), e.g. one share per
                data-loader worker.
        """
        rng = np.random.default_rng([seed, epoch, 1])
        buffer: list[dict[str, Any]] = []
        for position in self._shard_order(shuffle, seed, epoch, shards):
            arrays = self.load(position)
            for sample in _shard_samples(arrays, self.split):
                if not shuffle:
                    yield sample
                    continue
                if len(buffer) < buffer_size:
                    buffer.append(sample)
                    continue
                j = int(rng.integers(len(buffer)))
                buffer[j], sample = sample, buffer[j]
                yield sample
        if buffer:
            for j in rng.permutation(len(buffer)):
                yield buffer[j]

    def batches(
        self, batch_size: int, *, drop_last: bool = False, **kwargs: Any
    ) -> Iterator[dict[str, np.ndarray]]:
        """Yield stacked batches of the observation keys, ``action``, ``case`` and ``t``.

        Args:
            batch_size: Samples per batch.
            drop_last: Drop a last batch smaller than ``batch_size``.
            **kwargs: Passed to :meth:`samples` (``shuffle``, ``seed``, ...).
        """
        if batch_size < 1:
            raise ValueError(f"batch_size={batch_size!r} is invalid: allowed >= 1")
        keys = ("maps", "position", "goal", "bead_type", "action_mask", "action", "case", "t")
        chunk: list[dict[str, Any]] = []
        for sample in self.samples(**kwargs):
            chunk.append(sample)
            if len(chunk) == batch_size:
                yield {k: np.stack([np.asarray(s[k]) for s in chunk]) for k in keys}
                chunk = []
        if chunk and not drop_last:
            yield {k: np.stack([np.asarray(s[k]) for s in chunk]) for k in keys}

    def steps(
        self,
        *,
        shuffle: bool = False,
        seed: int = 0,
        epoch: int = 0,
        shards: Sequence[int] | None = None,
    ) -> Iterator[dict[str, Any]]:
        """Yield every step once: its active beads' observations and actions, stacked.

        Each dict holds ``maps`` ``(A, 3, H, W)`` float32, ``position``, ``goal``,
        ``bead_type``, ``action_mask``, ``action`` and ``agent`` for the A active beads,
        and the graph inputs (``bead_cells``, ``bead_goals``, ``bead_types``,
        ``bead_status`` of all beads, ``rs_cells``), ``split``, ``case`` and ``t``. With
        ``shuffle``, shards and the steps inside each shard come in a random order.
        """
        rng = np.random.default_rng([seed, epoch, 2])
        for position in self._shard_order(shuffle, seed, epoch, shards):
            arrays = self.load(position)
            n_steps = len(arrays["step_case"])
            rows = np.searchsorted(arrays["sample_step"], np.arange(n_steps + 1))
            order = rng.permutation(n_steps) if shuffle else range(n_steps)
            for k in order:
                lo, hi = int(rows[k]), int(rows[k + 1])
                step = _step_graph(arrays, int(k), self.split)
                step["maps"] = arrays["maps"][lo:hi].astype(np.float32)
                for key in ("position", "goal", "action_mask"):
                    step[key] = arrays[key][lo:hi]
                step["bead_type"] = arrays["bead_type"][lo:hi].astype(np.int64)
                step["action"] = arrays["action"][lo:hi].astype(np.int64)
                step["agent"] = arrays["sample_agent"][lo:hi].astype(np.int64)
                yield step


def _step_graph(arrays: Mapping[str, np.ndarray], k: int, split: str) -> dict[str, Any]:
    lo, hi = int(arrays["step_bead_start"][k]), int(arrays["step_bead_start"][k + 1])
    case = int(arrays["step_case"][k])
    return {
        "split": split,
        "case": int(arrays["case_index"][case]),
        "t": int(arrays["step_t"][k]),
        "bead_cells": arrays["bead_cells"][lo:hi].astype(np.int64),
        "bead_goals": arrays["bead_goals"][lo:hi].astype(np.int64),
        "bead_types": arrays["bead_types"][lo:hi].astype(np.int64),
        "bead_status": arrays["bead_status"][lo:hi].astype(np.int64),
        "rs_cells": arrays["case_rs_cells"][case],
    }


def _shard_samples(arrays: Mapping[str, np.ndarray], split: str) -> Iterator[dict[str, Any]]:
    graphs: dict[int, dict[str, Any]] = {}
    for s in range(len(arrays["action"])):
        k = int(arrays["sample_step"][s])
        if k not in graphs:
            graphs = {k: _step_graph(arrays, k, split)}
        sample = dict(graphs[k])
        sample["maps"] = arrays["maps"][s].astype(np.float32)
        sample["position"] = arrays["position"][s]
        sample["goal"] = arrays["goal"][s]
        sample["bead_type"] = int(arrays["bead_type"][s])
        sample["action_mask"] = arrays["action_mask"][s]
        sample["action"] = int(arrays["action"][s])
        sample["agent"] = int(arrays["sample_agent"][s])
        yield sample
