"""Generate the expert data set: sample tasks, roll the expert out, write shards, resume.

The paper's data set (Sec. IV-A) has 1000 training, 150 validation and 350 test cases of
18 beads, 6 of each type; that is the default of :class:`GenerationSpec`. A *case* is one
episode: :class:`TaskSampler` draws its task (bead counts, impurities, pattern) from the
case's own seed, the expert runs it through :func:`oet_agents.run_episode`, and every
decision becomes samples (:func:`rollout_case`). Cases are grouped into shards of
``shard_size`` consecutive cases per split; :func:`build_shard` makes a shard's bytes from
its :class:`ShardSpec` alone, so any process (a local worker, a Ray task) makes the same
bytes for the same spec.

:func:`generate` writes a data set folder: the shards (atomically, temp file + rename) and
``manifest.json`` (rewritten atomically after every finished shard). Run again on the same
folder with the same spec, it resumes: a shard is done iff its file exists, it is listed in
the manifest and its checksum matches; everything else (missing, unlisted, mismatching
files, leftover temp files) is discarded and made again.

Seeds: case ``i`` of split ``s`` uses ``SeedSequence([seed, s, i])`` (``s`` = 0, 1, 2 for
train, val, test) for both the task draw and the env's reset seed, so splits never share
a case; the reset seeds are checked to be distinct across the whole data set.

Reproducibility: shards are byte-identical for the same spec on the same software as long
as no planning call hits the expert's time limit (a time-out switches the expert to its
fallback, which depends on the machine's speed).
"""

from __future__ import annotations

import json
import multiprocessing
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from oet_agents.dataset import (
    FORMAT_NAME,
    FORMAT_VERSION,
    MANIFEST_NAME,
    SPLITS,
    DatasetError,
    ShardEntry,
    load_manifest,
    sha256_of,
    shard_bytes,
    write_atomic,
)
from oet_gym.task.snapshot import ACTIVE

__all__ = [
    "GenerationReport",
    "GenerationSpec",
    "ShardSpec",
    "TaskSampler",
    "build_shard",
    "case_seed",
    "generate",
    "plan_shards",
    "rollout_case",
]


@dataclass(frozen=True)
class TaskSampler:
    """Draws the task of one case from the case's generator.

    Attributes:
        bead_counts: Choices of beads per type (one tuple per choice, drawn uniformly);
            the default is the paper's 6 of each of the three types.
        impurities: ``(low, high)`` inclusive range of the number of impurities.
        patterns: Goal patterns to draw from uniformly (names of ``oet_gym.patterns``).
        backend: ``"physics"`` or ``"kinematic"``.
        grid_shape: Workspace grid ``(rows, cols)``.
        max_steps: Step limit of an episode.
    """

    bead_counts: tuple[tuple[int, ...], ...] = ((6, 6, 6),)
    impurities: tuple[int, int] = (0, 0)
    patterns: tuple[str, ...] = ("random",)
    backend: str = "physics"
    grid_shape: tuple[int, int] = (32, 32)
    max_steps: int = 200

    def __post_init__(self) -> None:
        if not self.bead_counts or any(not c or min(c) < 0 or sum(c) < 1 for c in self.bead_counts):
            raise ValueError(
                f"bead_counts={self.bead_counts!r} is invalid: allowed a non-empty tuple of "
                "per-type counts, each >= 0 with at least one bead"
            )
        lo, hi = self.impurities
        if not 0 <= lo <= hi:
            raise ValueError(f"impurities={self.impurities!r} is invalid: allowed 0 <= low <= high")
        if not self.patterns:
            raise ValueError("patterns=() is invalid: allowed at least one pattern name")
        if self.backend not in ("physics", "kinematic"):
            raise ValueError(f"backend={self.backend!r} is invalid: allowed 'physics', 'kinematic'")

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        """The env config of one case (a mapping for ``oet_gym.parallel_env``)."""
        counts = self.bead_counts[int(rng.integers(len(self.bead_counts)))]
        impurities = int(rng.integers(self.impurities[0], self.impurities[1] + 1))
        pattern = self.patterns[int(rng.integers(len(self.patterns)))]
        return {
            "bead_counts": tuple(counts),
            "pattern": pattern,
            "backend": self.backend,
            "grid_shape": tuple(self.grid_shape),
            "max_steps": self.max_steps,
            "disturbances": {"impurity_count": impurities},
        }

    def check(self) -> None:
        """Build every config the sampler can draw once, so bad choices fail up front.

        Raises:
            ValueError: from the config, naming the field.
        """
        import oet_gym

        for counts in self.bead_counts:
            for pattern in self.patterns:
                oet_gym.make_config(
                    bead_counts=tuple(counts),
                    pattern=pattern,
                    backend=self.backend,
                    grid_shape=tuple(self.grid_shape),
                    max_steps=self.max_steps,
                    disturbances={"impurity_count": self.impurities[1]},
                )

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict."""
        return {
            "bead_counts": [list(c) for c in self.bead_counts],
            "impurities": list(self.impurities),
            "patterns": list(self.patterns),
            "backend": self.backend,
            "grid_shape": list(self.grid_shape),
            "max_steps": self.max_steps,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TaskSampler:
        """Inverse of :meth:`to_dict`."""
        return cls(
            bead_counts=tuple(tuple(int(v) for v in c) for c in data["bead_counts"]),
            impurities=(int(data["impurities"][0]), int(data["impurities"][1])),
            patterns=tuple(str(p) for p in data["patterns"]),
            backend=str(data["backend"]),
            grid_shape=(int(data["grid_shape"][0]), int(data["grid_shape"][1])),
            max_steps=int(data["max_steps"]),
        )


@dataclass(frozen=True)
class GenerationSpec:
    """Everything that fixes a data set's content (stored in its manifest).

    Attributes:
        sampler: The task sampler.
        policy: Expert name for ``oet_agents.make_policy`` (``"cbs"``, ``"ecbs"``, ``"pa"``).
        seed: Base seed of every case seed.
        cases: Cases per split, ``{"train": n, "val": n, "test": n}`` (paper: 1000/150/350).
        shard_size: Cases per shard.
        time_limit_s: The expert's budget per planning call. Larger than the policy's own
            default (1 s) so that time-outs, whose outcome depends on the machine's speed,
            stay rare; shards count them in ``case_timeouts``.
    """

    sampler: TaskSampler = field(default_factory=TaskSampler)
    policy: str = "cbs"
    seed: int = 0
    cases: Mapping[str, int] = field(
        default_factory=lambda: {"train": 1000, "val": 150, "test": 350}
    )
    shard_size: int = 25
    time_limit_s: float = 10.0

    def __post_init__(self) -> None:
        if self.policy not in ("cbs", "ecbs", "pa"):
            raise ValueError(f"policy={self.policy!r} is invalid: allowed 'cbs', 'ecbs', 'pa'")
        if set(self.cases) - set(SPLITS) or any(
            not isinstance(n, int) or n < 0 for n in self.cases.values()
        ):
            raise ValueError(
                f"cases={dict(self.cases)!r} is invalid: allowed counts >= 0 for {list(SPLITS)}"
            )
        if not isinstance(self.shard_size, int) or self.shard_size < 1:
            raise ValueError(f"shard_size={self.shard_size!r} is invalid: allowed >= 1")
        if not self.time_limit_s > 0:
            raise ValueError(f"time_limit_s={self.time_limit_s!r} is invalid: allowed > 0")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed={self.seed!r} is invalid: allowed an integer >= 0")

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict."""
        return {
            "sampler": self.sampler.to_dict(),
            "policy": self.policy,
            "seed": self.seed,
            "cases": {s: int(self.cases.get(s, 0)) for s in SPLITS},
            "shard_size": self.shard_size,
            "time_limit_s": self.time_limit_s,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> GenerationSpec:
        """Inverse of :meth:`to_dict`."""
        return cls(
            sampler=TaskSampler.from_dict(data["sampler"]),
            policy=str(data["policy"]),
            seed=int(data["seed"]),
            cases={s: int(n) for s, n in data["cases"].items()},
            shard_size=int(data["shard_size"]),
            time_limit_s=float(data["time_limit_s"]),
        )


@dataclass(frozen=True)
class ShardSpec:
    """One shard to make: ``cases[0] <= i < cases[1]`` of ``split``."""

    spec: GenerationSpec
    split: str
    index: int
    cases: tuple[int, int]

    @property
    def file(self) -> str:
        """The shard's file name."""
        return f"{self.split}-{self.index:05d}.npz"


def case_seed(seed: int, split: str, index: int) -> np.random.SeedSequence:
    """The seed sequence of case ``index`` of ``split`` (task draw and reset seed)."""
    return np.random.SeedSequence([seed, SPLITS.index(split), index])


def _reset_seed(seq: np.random.SeedSequence) -> int:
    return int(seq.generate_state(1, np.uint64)[0] >> np.uint64(1))


def plan_shards(spec: GenerationSpec) -> list[ShardSpec]:
    """Every shard of the data set, in split then index order.

    Raises:
        DatasetError: if two cases would share a reset seed (never seen; checked anyway).
    """
    shards = []
    seen: set[int] = set()
    for split in SPLITS:
        n = int(spec.cases.get(split, 0))
        for index, first in enumerate(range(0, n, spec.shard_size)):
            shards.append(ShardSpec(spec, split, index, (first, min(first + spec.shard_size, n))))
        for i in range(n):
            s = _reset_seed(case_seed(spec.seed, split, i))
            if s in seen:
                raise DatasetError(f"case {i} of {split} repeats a reset seed; use another seed")
            seen.add(s)
    return shards


def rollout_case(spec: GenerationSpec, split: str, index: int) -> dict[str, Any]:
    """Run the expert on one case and collect its samples (lists of per-step records).

    Returns:
        ``{"seed", "counts", "impurities", "pattern", "rs_cells", "success", "steps",
        "timeouts", "records"}``; each record is ``(snapshot, [(agent_index, observation, action),
        ...])`` for one decision: the beads still active, in agent order (a parallel env
        also hands over the final observation of a bead that just finished; it is left out).
    """
    import oet_gym
    from oet_agents import run_episode
    from oet_agents.expert import ExpertPolicy

    seq = case_seed(spec.seed, split, index)
    config = spec.sampler.sample(np.random.default_rng(seq))
    reset_seed = _reset_seed(seq)
    env = oet_gym.parallel_env(config)
    policy = ExpertPolicy(spec.policy, time_limit_s=spec.time_limit_s)  # = make_policy(...)
    records: list[tuple[Any, list[tuple[int, Mapping[str, Any], int]]]] = []

    def record(observations: Mapping[str, Any], infos: Mapping[str, Any], actions: Any) -> None:
        snap = next(iter(infos.values()))["snapshot"]
        beads = []
        for agent, obs in observations.items():
            if snap.status[snap.index(agent)] != ACTIVE:
                continue  # the final observation of a bead that just finished
            if agent not in actions:
                raise DatasetError(f"the expert gave no action for {agent} at step {snap.step}")
            beads.append((snap.index(agent), obs, int(actions[agent])))
        beads.sort(key=lambda b: b[0])
        records.append((snap, beads))

    metrics = run_episode(env, policy, seed=reset_seed, on_decision=record)
    env.close()
    first = records[0][0] if records else env.snapshot
    return {
        "seed": reset_seed,
        "counts": tuple(config["bead_counts"]),
        "impurities": config["disturbances"]["impurity_count"],
        "pattern": spec.sampler.patterns.index(config["pattern"]),
        "rs_cells": np.asarray(first.safe_distances / first.cell_um, dtype=np.float32),
        "success": metrics.success,
        "steps": metrics.steps,
        "timeouts": sum(
            any(a.get("status") == "timeout" for a in result.attempts) or result.status == "timeout"
            for _, result in policy.history
        ),
        "records": records,
    }


def _pack(shard: ShardSpec, cases: Sequence[dict[str, Any]]) -> dict[str, np.ndarray]:
    cols: dict[str, list[Any]] = {k: [] for k in ("maps", "position", "goal", "bead_type")}
    cols.update({k: [] for k in ("action_mask", "action", "sample_step", "sample_agent")})
    step_case: list[int] = []
    step_t: list[int] = []
    bead_start = [0]
    beads: dict[str, list[np.ndarray]] = {"cells": [], "goals": [], "types": [], "status": []}
    for c, case in enumerate(cases):
        for snap, samples in case["records"]:
            k = len(step_case)
            step_case.append(c)
            step_t.append(snap.step)
            beads["cells"].append(snap.cells)
            beads["goals"].append(snap.goals)
            beads["types"].append(snap.agent_types)
            beads["status"].append(snap.status)
            bead_start.append(bead_start[-1] + snap.n_agents)
            for agent, obs, action in samples:
                maps = np.asarray(obs["maps"])
                if not np.isin(maps, (0.0, 1.0)).all():
                    raise DatasetError("observation maps are not binary; uint8 would lose them")
                cols["maps"].append(maps.astype(np.uint8))
                cols["position"].append(np.asarray(obs["position"], np.float32))
                cols["goal"].append(np.asarray(obs["goal"], np.float32))
                cols["bead_type"].append(int(obs["bead_type"]))
                cols["action_mask"].append(np.asarray(obs["action_mask"], np.int8))
                cols["action"].append(action)
                cols["sample_step"].append(k)
                cols["sample_agent"].append(agent)
    if not cols["action"]:
        raise DatasetError(f"shard {shard.file}: its cases produced no samples")
    meta = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "split": shard.split,
        "shard": shard.index,
        "cases": list(shard.cases),
        "patterns": list(shard.spec.sampler.patterns),
    }
    return {
        "meta": np.frombuffer(json.dumps(meta, sort_keys=True).encode(), np.uint8),
        "case_index": np.arange(*shard.cases, dtype=np.int32),
        "case_seed": np.array([c["seed"] for c in cases], np.int64),
        "case_counts": np.array([c["counts"] for c in cases], np.int16),
        "case_impurities": np.array([c["impurities"] for c in cases], np.int16),
        "case_pattern": np.array([c["pattern"] for c in cases], np.int16),
        "case_rs_cells": np.stack([c["rs_cells"] for c in cases]).astype(np.float32),
        "case_success": np.array([c["success"] for c in cases], bool),
        "case_steps": np.array([c["steps"] for c in cases], np.int32),
        "case_timeouts": np.array([c["timeouts"] for c in cases], np.int16),
        "step_case": np.array(step_case, np.int32),
        "step_t": np.array(step_t, np.int32),
        "step_bead_start": np.array(bead_start, np.int64),
        "bead_cells": np.concatenate(beads["cells"]).astype(np.int16),
        "bead_goals": np.concatenate(beads["goals"]).astype(np.int16),
        "bead_types": np.concatenate(beads["types"]).astype(np.int8),
        "bead_status": np.concatenate(beads["status"]).astype(np.int8),
        "maps": np.stack(cols["maps"]),
        "position": np.stack(cols["position"]),
        "goal": np.stack(cols["goal"]),
        "bead_type": np.array(cols["bead_type"], np.int8),
        "action_mask": np.stack(cols["action_mask"]),
        "action": np.array(cols["action"], np.uint8),
        "sample_step": np.array(cols["sample_step"], np.int32),
        "sample_agent": np.array(cols["sample_agent"], np.int16),
    }


@dataclass(frozen=True)
class ShardResult:
    """A made shard: its spec, its file bytes and counts (what a worker sends back)."""

    shard: ShardSpec
    data: bytes
    samples: int
    steps: int
    timeouts: int = 0

    def entry(self) -> ShardEntry:
        """The manifest entry of this shard (checksum of :attr:`data`)."""
        import hashlib

        return ShardEntry(
            file=self.shard.file,
            split=self.shard.split,
            index=self.shard.index,
            cases=self.shard.cases,
            samples=self.samples,
            steps=self.steps,
            bytes=len(self.data),
            sha256=hashlib.sha256(self.data).hexdigest(),
        )


def build_shard(shard: ShardSpec) -> ShardResult:
    """Roll out the shard's cases and serialise them (pure: same spec, same bytes)."""
    cases = [rollout_case(shard.spec, shard.split, i) for i in range(*shard.cases)]
    arrays = _pack(shard, cases)
    return ShardResult(
        shard,
        shard_bytes(arrays),
        len(arrays["action"]),
        len(arrays["step_t"]),
        int(arrays["case_timeouts"].sum()),
    )


@dataclass
class GenerationReport:
    """What :func:`generate` did.

    Attributes:
        root: The data set folder.
        made: Shard files made by this call.
        skipped: Shard files found done and kept.
        samples: Samples per split in the whole data set.
        seconds: Wall time of this call.
        timeouts: Planning calls that hit the expert's time limit in the shards made.
    """

    root: Path
    made: list[str]
    skipped: list[str]
    samples: dict[str, int]
    seconds: float
    timeouts: int = 0


def _manifest(spec: GenerationSpec, entries: Mapping[str, ShardEntry]) -> dict[str, Any]:
    import oet_gym

    config = oet_gym.make_config(spec.sampler.sample(np.random.default_rng(0)))
    splits = {}
    for split in SPLITS:
        listed = [e for e in entries.values() if e.split == split]
        splits[split] = {
            "cases": int(spec.cases.get(split, 0)),
            "shards_done": len(listed),
            "samples": sum(e.samples for e in listed),
        }
    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "generator": spec.to_dict(),
        "observation": {
            "grid_shape": list(config.grid_shape),
            "type_names": list(config.type_names),
            "cell_um": config.cell_um,
            "maps_dtype": "uint8",
        },
        "splits": splits,
        "shards": [entries[name].to_dict() for name in sorted(entries)],
    }


def _write_manifest(root: Path, spec: GenerationSpec, entries: Mapping[str, ShardEntry]) -> None:
    text = json.dumps(_manifest(spec, entries), indent=1, sort_keys=True) + "\n"
    write_atomic(root / MANIFEST_NAME, text.encode())


def _done_shards(
    root: Path, spec: GenerationSpec, planned: Sequence[ShardSpec]
) -> dict[str, ShardEntry]:
    """The planned shards found done (file + entry + checksum); the rest are removed."""
    for tmp in root.glob(".*.tmp-*"):
        tmp.unlink()
    if not (root / MANIFEST_NAME).exists():
        return {}
    manifest = load_manifest(root)
    if manifest.get("generator") != spec.to_dict():
        raise DatasetError(
            f"{root / MANIFEST_NAME}: the folder holds a data set of another spec "
            f"({manifest.get('generator')!r}); give the same options or a new --out folder"
        )
    listed = {
        e.file: e for e in (ShardEntry.from_dict(d, str(root)) for d in manifest.get("shards", []))
    }
    done = {}
    for shard in planned:
        entry = listed.get(shard.file)
        path = root / shard.file
        if (
            entry is not None
            and entry.cases == shard.cases
            and path.is_file()
            and path.stat().st_size == entry.bytes
            and sha256_of(path) == entry.sha256
        ):
            done[shard.file] = entry
        elif path.exists():
            path.unlink()
    return done


def _local_results(todo: Sequence[ShardSpec], workers: int) -> Iterator[ShardResult]:
    if workers == 1:
        for shard in todo:
            yield build_shard(shard)
        return
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=multiprocessing.get_context("spawn")
    ) as pool:
        futures = [pool.submit(build_shard, shard) for shard in todo]
        for future in as_completed(futures):
            yield future.result()


def _ray_results(todo: Sequence[ShardSpec], address: str) -> Iterator[ShardResult]:
    try:
        import ray
    except ImportError:
        raise DatasetError(
            "--ray needs Ray: pip install 'oet-gym[ray]' (or pip install ray)"
        ) from None
    started = not ray.is_initialized()
    if started:
        ray.init(address=None if address == "local" else address, include_dashboard=False)
    try:
        remote = ray.remote(build_shard)
        pending = [remote.remote(shard) for shard in todo]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])
    finally:
        if started:
            ray.shutdown()


def generate(
    root: str | Path,
    spec: GenerationSpec | None = None,
    *,
    workers: int = 1,
    ray_address: str | None = None,
    progress: bool = True,
    on_shard: Callable[[ShardResult], None] | None = None,
) -> GenerationReport:
    """Make (or resume) the data set ``spec`` in the folder ``root``.

    Args:
        root: Output folder (created if needed).
        spec: What to make (default: the paper's split of 18-bead CBS episodes).
        workers: Local worker processes (``spawn`` context; scripts need the
            ``if __name__ == "__main__":`` guard when ``workers > 1``).
        ray_address: Run the shards as Ray tasks on this cluster instead (``"local"``
            starts a local Ray instance; ``"auto"`` joins the running one). The driver
            writes the files, so the workers need no shared file system.
        progress: Show a tqdm progress bar over cases.
        on_shard: Called after each shard is written (tests use it to interrupt a run).

    Raises:
        DatasetError: if ``root`` holds a data set of another spec or format.
        ValueError: for bad arguments or a sampler that builds an invalid config.
    """
    import time

    from tqdm import tqdm

    t0 = time.perf_counter()
    spec = GenerationSpec() if spec is None else spec
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers={workers!r} is invalid: allowed an integer >= 1")
    spec.sampler.check()
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    planned = plan_shards(spec)
    done = _done_shards(root, spec, planned)
    skipped = sorted(done)
    todo = [s for s in planned if s.file not in done]
    _write_manifest(root, spec, done)
    made = []
    timeouts = 0
    total = sum(s.cases[1] - s.cases[0] for s in planned)
    bar = tqdm(total=total, desc="expert data set", unit="case", disable=not progress)
    bar.update(total - sum(s.cases[1] - s.cases[0] for s in todo))
    if ray_address is not None:
        results = _ray_results(todo, ray_address)
    else:
        results = _local_results(todo, min(workers, max(len(todo), 1)))
    for result in results:
        write_atomic(root / result.shard.file, result.data)
        done[result.shard.file] = result.entry()
        _write_manifest(root, spec, done)
        made.append(result.shard.file)
        timeouts += result.timeouts
        bar.update(result.shard.cases[1] - result.shard.cases[0])
        if on_shard is not None:
            on_shard(result)
    bar.close()
    samples = {s: sum(e.samples for e in done.values() if e.split == s) for s in SPLITS}
    return GenerationReport(root, made, skipped, samples, time.perf_counter() - t0, timeouts)
