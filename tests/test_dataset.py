"""The expert data set: contents, manifest, resume, parallel = serial, streaming, bad input."""

import json
import shutil
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest

import oet_gym
from oet_agents import make_policy, run_episode
from oet_agents.dataset import (
    FORMAT_NAME,
    FORMAT_VERSION,
    MANIFEST_NAME,
    DatasetError,
    ExpertDataset,
    read_shard,
    sha256_of,
    shard_bytes,
)
from oet_agents.dataset_generate import (
    GenerationSpec,
    TaskSampler,
    _reset_seed,
    case_seed,
    generate,
    plan_shards,
)

SPEC = GenerationSpec(
    sampler=TaskSampler(
        bead_counts=((2, 1, 1), (1, 1, 2)),
        impurities=(0, 1),
        grid_shape=(16, 16),
        backend="kinematic",
        max_steps=40,
    ),
    policy="ecbs",
    seed=3,
    cases={"train": 3, "val": 1, "test": 1},
    shard_size=2,
)
FILES = ["test-00000.npz", "train-00000.npz", "train-00001.npz", "val-00000.npz"]


def _bytes(root):
    return {f: (root / f).read_bytes() for f in FILES}


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    root = tmp_path_factory.mktemp("serial")
    report = generate(root, SPEC, progress=False)
    assert sorted(report.made) == FILES and report.skipped == []
    return root


def _direct_rollout(split, index):
    """The case rolled out again from scratch: (t, agent index, obs, action) per decision."""
    seq = case_seed(SPEC.seed, split, index)
    config = SPEC.sampler.sample(np.random.default_rng(seq))
    env = oet_gym.parallel_env(config)
    rows = []

    def hook(observations, infos, actions):
        snap = next(iter(infos.values()))["snapshot"]
        for agent in sorted(observations, key=snap.index):
            if snap.status[snap.index(agent)] != 0:
                continue  # a bead that just finished: its action does not matter
            rows.append((snap.step, snap.index(agent), observations[agent], actions[agent], snap))

    expert = make_policy(SPEC.policy, time_limit_s=SPEC.time_limit_s)
    run_episode(env, expert, seed=_reset_seed(seq), on_decision=hook)
    return rows


def test_shards_hold_what_a_direct_rollout_of_the_expert_gives(serial):
    ds = ExpertDataset(serial, "train")
    samples = list(ds.samples())
    assert len(samples) == len(ds) > 0
    for case in range(SPEC.cases["train"]):
        stored = [s for s in samples if s["case"] == case]
        direct = _direct_rollout("train", case)
        assert len(stored) == len(direct)
        for s, (t, agent, obs, action, snap) in zip(stored, direct, strict=True):
            assert (s["t"], s["agent"], s["action"]) == (t, agent, action)
            np.testing.assert_array_equal(s["maps"], obs["maps"])
            assert s["maps"].dtype == np.float32
            for key in ("position", "goal", "action_mask"):
                np.testing.assert_array_equal(s[key], obs[key])
            assert s["bead_type"] == obs["bead_type"]
            np.testing.assert_array_equal(s["bead_cells"], snap.cells)
            np.testing.assert_array_equal(s["bead_goals"], snap.goals)
            np.testing.assert_array_equal(s["bead_types"], snap.agent_types)
            np.testing.assert_array_equal(s["bead_status"], snap.status)
            np.testing.assert_allclose(s["rs_cells"], snap.safe_distances / snap.cell_um)


def test_steps_group_every_active_bead_of_a_step(serial):
    ds = ExpertDataset(serial, "train")
    steps = list(ds.steps())
    assert len(steps) == ds.n_steps
    assert sum(len(s["action"]) for s in steps) == len(ds)
    for step in steps:
        active = np.flatnonzero(step["bead_status"] == 0)
        np.testing.assert_array_equal(step["agent"], active)
        assert step["maps"].shape == (len(active), 3, 16, 16)


def test_manifest_lists_every_shard_with_counts_and_checksums(serial):
    manifest = json.loads((serial / MANIFEST_NAME).read_text())
    assert manifest["format"] == FORMAT_NAME and manifest["version"] == FORMAT_VERSION
    assert GenerationSpec.from_dict(manifest["generator"]) == SPEC
    assert manifest["observation"]["grid_shape"] == [16, 16]
    assert [e["file"] for e in manifest["shards"]] == FILES
    for entry in manifest["shards"]:
        path = serial / entry["file"]
        assert entry["sha256"] == sha256_of(path) and entry["bytes"] == path.stat().st_size
        arrays = read_shard(path)
        assert entry["samples"] == len(arrays["action"]) and entry["steps"] == len(arrays["step_t"])
        np.testing.assert_array_equal(arrays["case_index"], np.arange(*entry["cases"]))
        assert not arrays["case_timeouts"].any()
    for split, n in SPEC.cases.items():
        assert manifest["splits"][split]["cases"] == n
    # Disjoint splits: no reset seed repeats across the data set.
    seeds = [s for e in manifest["shards"] for s in read_shard(serial / e["file"])["case_seed"]]
    assert len(seeds) == len(set(seeds)) == sum(SPEC.cases.values())


def test_default_spec_is_the_papers_split():
    spec = GenerationSpec()
    assert dict(spec.cases) == {"train": 1000, "val": 150, "test": 350}
    assert spec.sampler.bead_counts == ((6, 6, 6),) and spec.sampler.patterns == ("random",)
    assert len(plan_shards(spec)) == 40 + 6 + 14


def test_rerun_skips_finished_shards_and_remakes_missing_ones_identically(serial, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(serial, root)
    again = generate(root, SPEC, progress=False)
    assert again.made == [] and sorted(again.skipped) == FILES
    (root / "train-00001.npz").unlink()
    (root / "val-00000.npz").write_bytes(b"garbage")  # checksum mismatch: not done
    (root / ".test-00000.npz.tmp-123").write_bytes(b"half")  # an interrupted write
    report = generate(root, SPEC, progress=False)
    assert sorted(report.made) == ["train-00001.npz", "val-00000.npz"]
    assert not list(root.glob(".*tmp*"))
    assert _bytes(root) == _bytes(serial)
    assert (root / MANIFEST_NAME).read_bytes() == (serial / MANIFEST_NAME).read_bytes()


def test_interrupted_run_resumes_without_losing_or_duplicating_shards(serial, tmp_path):
    class Interrupt(Exception):
        pass

    def stop(result):
        raise Interrupt

    with pytest.raises(Interrupt):
        generate(tmp_path, SPEC, progress=False, on_shard=stop)
    assert [e.file for e in ExpertDataset(tmp_path, "train").shards] == ["train-00000.npz"]
    report = generate(tmp_path, SPEC, progress=False)
    assert len(report.made) == 3 and report.skipped == ["train-00000.npz"]
    assert _bytes(tmp_path) == _bytes(serial)


def test_two_workers_write_the_same_bytes_as_one(serial, tmp_path):
    report = generate(tmp_path, SPEC, workers=2, progress=False)
    assert sorted(report.made) == FILES
    assert _bytes(tmp_path) == _bytes(serial)


def test_another_spec_in_the_same_folder_is_refused(serial, tmp_path):
    shutil.copytree(serial, tmp_path / "ds")
    with pytest.raises(DatasetError, match="another spec"):
        generate(tmp_path / "ds", GenerationSpec(seed=9), progress=False)


def _ids(samples):
    return [(s["case"], s["t"], s["agent"]) for s in samples]


def test_streaming_yields_every_sample_once_per_epoch(serial):
    ds = ExpertDataset(serial, "train")
    plain = _ids(ds.samples())
    assert len(set(plain)) == len(plain) == len(ds)
    epochs = [_ids(ds.samples(shuffle=True, buffer_size=7, seed=1, epoch=e)) for e in (0, 1)]
    for order in epochs:
        assert Counter(order) == Counter(plain)
    assert epochs[0] != epochs[1] != plain
    assert epochs[0] == _ids(ds.samples(shuffle=True, buffer_size=7, seed=1, epoch=0))
    shares = [_ids(ds.samples(shards=[i])) for i in range(len(ds.shards))]
    assert sorted(s for share in shares for s in share) == sorted(plain)
    batches = list(ds.batches(5, shuffle=True))
    assert sum(len(b["action"]) for b in batches) == len(ds)
    assert batches[0]["maps"].shape == (5, 3, 16, 16) and batches[0]["maps"].dtype == np.float32


def _broken(serial, tmp_path, name, data):
    root = tmp_path / "ds"
    shutil.copytree(serial, root)
    (root / name).write_bytes(data)
    return root


@pytest.mark.parametrize(
    ("damage", "verify", "message"),
    [
        ("empty", True, "empty"),
        ("truncated", False, "not a readable .npz"),
        ("truncated", True, "truncated"),
        ("flipped", True, "checksum mismatch"),
    ],
)
def test_corrupt_or_empty_shards_name_the_file(serial, tmp_path, damage, verify, message):
    data = (serial / "train-00001.npz").read_bytes()
    if damage == "empty":
        data = b""
    elif damage == "truncated":
        data = data[: len(data) // 2]
    else:
        data = data[:-30] + bytes(b ^ 0xFF for b in data[-30:])
    root = _broken(serial, tmp_path, "train-00001.npz", data)
    ds = ExpertDataset(root, "train", verify=verify)
    with pytest.raises(DatasetError, match=message) as err:
        list(ds.samples())
    assert "train-00001.npz" in str(err.value)


def test_wrong_keys_version_or_no_samples_name_the_file(serial, tmp_path):
    arrays = read_shard(serial / "val-00000.npz")
    wrong_keys = {k: v for k, v in arrays.items() if k != "maps"}
    meta = json.loads(bytes(arrays["meta"]))
    future = dict(
        arrays, meta=np.frombuffer(json.dumps({**meta, "version": 99}).encode(), np.uint8)
    )
    for data, message in ((wrong_keys, "wrong keys"), (future, "version 99")):
        path = tmp_path / "val-00000.npz"
        path.write_bytes(shard_bytes(data))
        with pytest.raises(DatasetError, match=message) as err:
            read_shard(path)
        assert "val-00000.npz" in str(err.value)
    manifest = json.loads((serial / MANIFEST_NAME).read_text())
    (tmp_path / MANIFEST_NAME).write_text(json.dumps({**manifest, "version": 2}))
    with pytest.raises(DatasetError, match="version 2"):
        ExpertDataset(tmp_path, "val")


def test_cli_writes_and_resumes_a_data_set(tmp_path):
    args = [sys.executable, "-m", "oet_gym.cli", "dataset", "--out", str(tmp_path)]
    args += ["--train", "2", "--val", "1", "--test", "1", "--shard-size", "2"]
    args += ["--beads", "2,1,1", "--grid", "16,16", "--backend", "kinematic"]
    args += ["--policy", "ecbs", "--max-steps", "40", "--quiet"]
    first = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert first.returncode == 0, first.stderr
    assert "wrote 3 shards" in first.stdout
    assert len(ExpertDataset(tmp_path, "train")) > 0
    second = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert "wrote 0 shards, kept 3" in second.stdout
    bad = subprocess.run([*args, "--impurities", "3,1"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--impurities" in bad.stderr
    help_ = subprocess.run([*args[:4], "--help"], capture_output=True, text=True)
    assert help_.returncode == 0 and "--shard-size" in help_.stdout


def test_ray_tasks_write_the_same_shards(serial, tmp_path):
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'oet-gym[ray]')")
    report = generate(tmp_path, SPEC, ray_address="local", progress=False)
    assert sorted(report.made) == FILES
    assert _bytes(tmp_path) == _bytes(serial)


def test_torch_loader_workers_share_the_shards(serial):
    torch = pytest.importorskip("torch")
    from oet_agents.dataset_torch import TorchExpertDataset

    ds = TorchExpertDataset(serial, "train", shuffle=True, buffer_size=4)
    loader = torch.utils.data.DataLoader(ds, batch_size=8, num_workers=2)
    batches = list(loader)
    assert sum(len(b["action"]) for b in batches) == len(ds)
    assert batches[0]["maps"].dtype == torch.float32 and batches[0]["maps"].shape[1:] == (3, 16, 16)
    serial_actions = sorted(s["action"] for s in ExpertDataset(serial, "train").samples())
    assert sorted(torch.cat([b["action"] for b in batches]).tolist()) == serial_actions
