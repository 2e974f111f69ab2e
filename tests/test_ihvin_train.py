"""Training of IHVIN-GAT: augmentation, loss, determinism, resume, DAgger, CLI, policy."""

from __future__ import annotations

import itertools
import shutil
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import oet_gym  # noqa: E402
from oet_agents import make_policy, run_episode  # noqa: E402
from oet_agents.dataset_generate import GenerationSpec, TaskSampler, generate  # noqa: E402
from oet_agents.ihvin import IHVINGAT, IHVINGATConfig  # noqa: E402
from oet_agents.ihvin.model import N_PATH_FEATURES  # noqa: E402
from oet_agents.ihvin.policy import IHVINGATPolicy  # noqa: E402
from oet_agents.ihvin.train import (  # noqa: E402
    Scene,
    TrainConfig,
    TrainError,
    augment_scene,
    batch_loss,
    collate,
    collate_targets,
    load_scenes,
    mean_loss,
    scene_conflicts,
    scene_targets,
    train,
)
from oet_gym.actions import (  # noqa: E402
    DIHEDRAL_MATRICES,
    Action,
    dihedral_action_permutations,
)
from oet_gym.cli import main  # noqa: E402
from oet_gym.task.grid import cell_centres  # noqa: E402

#: A small model, so that a few epochs take a second.
SMALL = {
    "reward_hidden": 8,
    "vi_iterations": (2, 2, 2),
    "resnet_stem": 4,
    "resnet_bottleneck": 4,
    "resnet_out": 8,
    "resnet_blocks": 1,
    "node_dim": 16,
    "graph_layers": 1,
    "graph_hops": 2,
    "graph_dim": 16,
    "attention_dim": 8,
}


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ihvin-train") / "data"
    spec = GenerationSpec(
        sampler=TaskSampler(
            bead_counts=((2, 1, 1), (1, 1, 0)),
            backend="kinematic",
            grid_shape=(16, 16),
            max_steps=40,
        ),
        policy="ecbs",
        cases={"train": 16, "val": 2, "test": 0},
        shard_size=8,
    )
    generate(root, spec, progress=False)
    return root


def _config(data: Path, out: Path, **kwargs: object) -> TrainConfig:
    base: dict[str, object] = {
        "epochs": 2,
        "batch_size": 16,
        "val_cases": 1,
        "model": dict(SMALL),
        "progress": False,
    }
    base.update(kwargs)
    return TrainConfig(data=str(data), out=str(out), **base)  # type: ignore[arg-type]


def _same_weights(a: IHVINGAT, b: IHVINGAT) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


# ---------------------------------------------------------------------- augmentation
def _expert_scene(start: np.ndarray, goal: np.ndarray) -> Scene:
    """One bead on an empty 16 x 16 grid and the ECBS expert's first action."""
    config = {
        "bead_counts": (1, 0, 0),
        "backend": "kinematic",
        "grid_shape": (16, 16),
        "max_steps": 40,
        "starts_um": tuple(map(tuple, cell_centres(start[None], 10.0))),
        "goals_um": tuple(map(tuple, cell_centres(goal[None], 10.0))),
    }
    env = oet_gym.parallel_env(config)
    observations, infos = env.reset(seed=0)
    expert = make_policy("ecbs")
    expert.reset(seed=0)
    actions = expert.act(observations, infos)
    agents = list(observations)
    snap = infos[agents[0]]["snapshot"]
    env.close()
    return Scene(
        maps=np.stack([observations[a]["maps"] for a in agents]).astype(np.uint8),
        positions=np.stack([observations[a]["position"] for a in agents]).astype(np.float32),
        types=np.array([int(observations[a]["bead_type"]) for a in agents]),
        actions=np.array([actions[a] for a in agents]),
        rs=np.asarray(snap.safe_distances / snap.cell_um, dtype=np.float32),
    )


def test_augmentation_commutes_with_the_expert_on_a_straight_path() -> None:
    centre = np.array([7.5, 7.5])
    start, goal = np.array([8, 4]), np.array([8, 11])  # goal inside the view
    scene = _expert_scene(start, goal)
    assert scene.actions.tolist() == [Action.RIGHT]
    for g, mat in enumerate(DIHEDRAL_MATRICES):
        rotated = _expert_scene(
            (centre + mat @ (start - centre)).astype(int),
            (centre + mat @ (goal - centre)).astype(int),
        )
        augmented = augment_scene(scene, g)
        assert augmented.actions.tolist() == rotated.actions.tolist(), g
        np.testing.assert_array_equal(augmented.positions, rotated.positions)
        # An even grid loses the first row / column under transform_grid (see its docs).
        np.testing.assert_array_equal(augmented.maps[..., 1:, 1:], rotated.maps[..., 1:, 1:])


# ---------------------------------------------------------------------- training
def test_a_tiny_training_run_lowers_the_loss(data: Path, tmp_path: Path) -> None:
    scenes = load_scenes(data, "train")
    assert sum(len(s.actions) for s in scenes) >= 200  # a few hundred samples
    torch.manual_seed(0)
    before = mean_loss(IHVINGAT(IHVINGATConfig(grid_shape=(16, 16), **SMALL)), scenes, 64)
    result = train(_config(data, tmp_path, epochs=8, val_cases=0, lr=1e-2))
    after = mean_loss(result.model, scenes, 64)
    assert after < before - 0.1, (before, after)
    accuracy = [r["val_accuracy"] for r in result.history]
    assert all(0.0 <= a <= 1.0 for a in accuracy) and accuracy[-1] > accuracy[0]
    assert result.history[-1]["train_loss"] < result.history[0]["train_loss"]
    assert (tmp_path / "best.pt").exists() and (tmp_path / "last.pt").exists()


def test_same_seed_same_weights_and_resume_equals_uninterrupted(data: Path, tmp_path: Path) -> None:
    kwargs = {"dagger_rounds": 1, "dagger_cases": 1}
    a = train(_config(data, tmp_path / "a", **kwargs))
    b = train(_config(data, tmp_path / "b", **kwargs))
    assert _same_weights(a.model, b.model)
    assert a.history == b.history
    assert a.history[0]["dagger_scenes"] > 0
    c = train(_config(data, tmp_path / "c", seed=1, **kwargs))
    assert not _same_weights(a.model, c.model)
    # Stop after one epoch (DAgger round included), then resume to two.
    train(_config(data, tmp_path / "r", **{**kwargs, "epochs": 1}))
    resumed = train(_config(data, tmp_path / "r", **kwargs), resume=True)
    assert _same_weights(a.model, resumed.model)
    assert resumed.history == a.history
    with pytest.raises(TrainError, match=r"another training configuration \(lr: .* given\)"):
        train(_config(data, tmp_path / "r", lr=0.5, **kwargs), resume=True)
    # A run folder copied elsewhere resumes there (the folder is not an option of the run).
    shutil.copytree(tmp_path / "a", tmp_path / "moved")
    again = train(_config(data, tmp_path / "moved", **{**kwargs, "epochs": 3}), resume=True)
    assert again.history[:2] == a.history and len(again.history) == 3


def test_bad_data_sets_name_the_problem(data: Path, tmp_path: Path) -> None:
    with pytest.raises(TrainError, match="manifest"):
        train(_config(tmp_path / "empty", tmp_path / "out"))
    broken = tmp_path / "broken"
    shutil.copytree(data, broken)
    shard = sorted(broken.glob("train-*.npz"))[0]
    shard.write_bytes(shard.read_bytes()[:100])
    with pytest.raises(TrainError, match=shard.name):
        train(_config(broken, tmp_path / "out"))


def test_cli_train(data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    out = tmp_path / "cli"
    args = ["train", "--data", str(data), "--out", str(out), "--epochs", "1"]
    model = json.dumps({**SMALL, "path_features": True})
    args += ["--batch-size", "16", "--val-cases", "1", "--quiet", "--model", model]
    args += ["--targets", "safe-ties", "--unsafe-weight", "0.5", "--mask-logits"]
    args += ["--rollout-decode", "sample", "--rollout-min-prob", "0.05", "--rollout-hold-sealing"]
    args += ["--rollout-make-way", "12", "--rollout-workspace-paths", "--rollout-let-pass"]
    args += ["--rollout-unblock", "30", "--rollout-safe-draws", "--rollout-detour-after", "6"]
    args += ["--rollout-yield-arrivals", "4", "--rollout-detour-routes"]
    assert main(args) == 0
    assert "best epoch 1" in capsys.readouterr().out
    saved = torch.load(out / "last.pt", weights_only=False)["config"]
    objective = (saved["targets"], saved["unsafe_weight"], saved["mask_logits"])
    assert objective == ("safe-ties", 0.5, True) and saved["rollout_decode"] == "sample"
    assert saved["rollout_min_prob"] == 0.05 and saved["rollout_hold_sealing"] is True
    assert saved["rollout_make_way"] == 12 and saved["rollout_workspace_paths"] is True
    assert saved["rollout_let_pass"] is True and saved["rollout_unblock"] == 30
    assert saved["rollout_safe_draws"] is True and saved["rollout_detour_after"] == 6
    assert saved["rollout_yield_arrivals"] == 4 and saved["rollout_detour_routes"] is True
    assert main([*args[:6], "2", *args[7:], "--resume"]) == 0
    assert IHVINGATPolicy.load(out / "best.pt").model.config.grid_shape == (16, 16)
    # --init-buffer (repeatable) reaches the config
    later = [*args[:4], str(tmp_path / "later"), *args[5:]]
    later += ["--init-buffer", str(out / "last.pt"), "--init-buffer", str(out / "last.pt")]
    assert main(later) == 0
    saved = torch.load(tmp_path / "later" / "last.pt", weights_only=False)["config"]
    assert saved["init_buffers"] == (str(out / "last.pt"),) * 2
    assert main(["train", "--data", str(tmp_path / "none"), "--out", str(out), "--quiet"]) == 2
    assert "no manifest" in capsys.readouterr().err


# ---------------------------------------------------------------------- targets
def _two_bead_scene(other: tuple[int, int]) -> Scene:
    """Bead 0 at (8, 4) with its goal 5 rows down and 2 columns right, expert move DOWN;
    bead 1 (same type, r_s 1.5 cells) standing at ``other``; the cell above bead 0 occupied.
    """
    maps = np.zeros((2, 3, 16, 16), dtype=np.uint8)
    maps[:, 0, 8, 8] = 1
    maps[0, 1, 8 + 5, 8 + 2] = 1
    maps[1, 1, 8, 8] = 1
    maps[0, 2, 7, 8] = 1
    return Scene(
        maps=maps,
        positions=np.array([(8, 4), other], dtype=np.float32),
        types=np.array([0, 0]),
        actions=np.array([Action.DOWN, Action.STOP]),
        rs=np.full((1, 1), 1.5, dtype=np.float32),
    )


def test_scene_targets_allow_safe_ties_and_flag_moves_inside_r_s() -> None:
    allowed, unsafe, movable = scene_targets(_two_bead_scene(other=(2, 14)))
    # (5, 2) to go: DOWN and DOWN_RIGHT both leave 4 steps and the same straightness.
    assert set(np.flatnonzero(allowed[0])) == {Action.DOWN, Action.DOWN_RIGHT}
    assert set(np.flatnonzero(allowed[1])) == {Action.STOP}  # no ties for a STOP
    assert not unsafe.any()
    assert not movable[0, Action.UP] and movable[0].sum() == 8
    # Bead 1 standing at (10, 6): DOWN_RIGHT ends sqrt(2) < 1.5 cells from it.
    allowed, unsafe, _ = scene_targets(_two_bead_scene(other=(10, 6)))
    assert set(np.flatnonzero(allowed[0])) == {Action.DOWN}
    assert unsafe[0, Action.DOWN_RIGHT] and not unsafe[0, Action.RIGHT]
    # ... and bead 1's moves towards bead 0's expert move are unsafe too.
    assert unsafe[1, Action.UP_LEFT] and not unsafe[1, Action.STOP]


def test_scene_targets_commute_with_the_symmetries(data: Path) -> None:
    perms = dihedral_action_permutations()
    scenes = load_scenes(data, "train", limit=40)
    for scene in scenes:
        base = scene_targets(scene)
        for g in range(8):
            for mine, theirs in zip(scene_targets(augment_scene(scene, g)), base, strict=True):
                np.testing.assert_array_equal(mine[:, perms[g]], theirs)
    assert any(t[0].sum() > len(t[0]) for t in map(scene_targets, scenes))  # some ties


def test_safe_ties_objective_bounds_and_training(data: Path, tmp_path: Path) -> None:
    scenes = load_scenes(data, "train", limit=32)
    torch.manual_seed(0)
    model = IHVINGAT(IHVINGATConfig(grid_shape=(16, 16), **SMALL)).requires_grad_(False)
    ce, _ = batch_loss(model, scenes)
    ties, _ = batch_loss(model, scenes, "safe-ties")
    penalised, _ = batch_loss(model, scenes, "safe-ties", unsafe_weight=1.0)
    masked, _ = batch_loss(model, scenes, "safe-ties", mask_logits=True)
    assert float(ties) < float(ce)  # the set holds the expert's move and some ties
    assert float(penalised) > float(ties) and float(masked) < float(ties)
    result = train(
        _config(
            data,
            tmp_path,
            epochs=6,
            val_cases=0,
            lr=1e-2,
            targets="safe-ties",
            unsafe_weight=1.0,
            mask_logits=True,
        )
    )
    first, last = result.history[0], result.history[-1]
    assert last["train_loss"] < first["train_loss"]
    for key in ("val_masked_accuracy", "val_set_accuracy", "val_unsafe_rate"):
        assert 0.0 <= last[key] <= 1.0, key
    assert last["val_set_accuracy"] >= last["val_masked_accuracy"]
    with pytest.raises(TrainError, match="targets 'best'"):
        _config(data, tmp_path, targets="best")
    with pytest.raises(TrainError, match="unsafe_weight -1"):
        _config(data, tmp_path, unsafe_weight=-1.0)


def test_scene_conflicts_are_the_joint_moves_that_come_inside_r_s() -> None:
    # Bead 0 at (8, 4), bead 1 three cells to its right at (8, 7), r_s 1.5 cells.
    c = scene_conflicts(_two_bead_scene(other=(8, 7)))
    assert c.shape == (2, 9, 2, 9)
    assert c[0, Action.RIGHT, 1, Action.LEFT] and c[1, Action.LEFT, 0, Action.RIGHT]  # 1 apart
    assert not c[0, Action.RIGHT, 1, Action.STOP]  # 2 cells apart: safe
    assert not c[0, Action.RIGHT, 1, Action.RIGHT]  # both go right: stay 3 apart
    assert not c[:, Action.STOP, :, Action.STOP].any()
    assert not c[0, :, 0].any() and not c[1, :, 1].any()
    np.testing.assert_array_equal(c, c.transpose(2, 3, 0, 1))  # the pair, either way round
    # Far apart: nothing conflicts; already inside r_s: the pair does not count.
    assert not scene_conflicts(_two_bead_scene(other=(2, 14))).any()
    assert not scene_conflicts(_two_bead_scene(other=(8, 5))).any()


def test_scene_conflicts_commute_with_the_symmetries(data: Path) -> None:
    perms = dihedral_action_permutations()
    scenes = load_scenes(data, "train", limit=20)
    for scene in scenes:
        base = scene_conflicts(scene)
        for g in range(8):
            mine = scene_conflicts(augment_scene(scene, g))
            p = perms[g]
            np.testing.assert_array_equal(mine[:, p][:, :, :, p], base)
    assert any(scene_conflicts(s).any() for s in scenes)


def test_conflict_weight_penalises_the_models_own_joint_conflicts(
    data: Path, tmp_path: Path
) -> None:
    scenes = load_scenes(data, "train", limit=32)
    torch.manual_seed(0)
    model = IHVINGAT(IHVINGATConfig(grid_shape=(16, 16), **SMALL)).requires_grad_(False)
    ce, n = batch_loss(model, scenes)
    penalised, m = batch_loss(model, scenes, conflict_weight=1.0)
    assert n == m and float(penalised) > float(ce)  # some joint moves conflict
    # Two beads facing each other, untrained: only the conflict term differs, and it is
    # the product of their probabilities of the conflicting moves, halved per pair twice.
    scene = _two_bead_scene(other=(8, 7))
    scene = Scene(**{**vars(scene), "rs": np.full((3, 3), 1.5, dtype=np.float32)})
    inputs, labels = collate([scene])
    logits = model(**inputs)
    sets = collate_targets([scene], 2)
    allowed = sets[2] | torch.nn.functional.one_hot(labels, 9).bool()
    p = torch.softmax(logits.masked_fill(~allowed, float("-inf")), dim=-1)[0]
    c = torch.from_numpy(scene_conflicts(scene)).float()
    want = float(torch.einsum("ja,jakb,kb->", p, c, p)) / 2 / 2  # per pair, per bead
    plain, _ = batch_loss(model, [scene])
    total, _ = batch_loss(model, [scene], conflict_weight=3.0)
    assert float(total) - float(plain) == pytest.approx(3.0 * want, rel=1e-5)
    result = train(_config(data, tmp_path, epochs=2, val_cases=0, conflict_weight=1.0))
    assert 0.0 <= result.history[-1]["val_conflict_rate"] < 1.0
    with pytest.raises(TrainError, match="conflict_weight -1"):
        _config(data, tmp_path, conflict_weight=-1.0)


# ---------------------------------------------------------------------- policy
def test_policy_save_load_gives_identical_actions(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = IHVINGAT(IHVINGATConfig(grid_shape=(16, 16), **SMALL))
    model.save(tmp_path / "m.pt")
    first, second = IHVINGATPolicy(model), IHVINGATPolicy.load(tmp_path / "m.pt")
    eager = IHVINGATPolicy(IHVINGATPolicy.load(tmp_path / "m.pt").model, jit=False)
    env = oet_gym.parallel_env(
        {"bead_counts": (2, 1, 1), "backend": "kinematic", "grid_shape": (16, 16), "max_steps": 15}
    )
    seen: list[dict[str, int]] = []

    def check(observations: dict, infos: dict, actions: dict[str, int]) -> None:
        assert second.act(observations, infos) == actions
        assert eager.act(observations, infos) == actions
        for agent, action in actions.items():
            assert infos[agent]["action_mask"][action] == 1
        seen.append(actions)

    run_episode(env, first, seed=3, on_decision=check)
    env.close()
    assert seen
    assert second.jit and second.model._inference is not None  # the compiled path ran
    assert eager.model._inference is None


def test_scenes_are_kept_bit_packed_and_unpack_exactly(data: Path) -> None:
    scenes = load_scenes(data, "train")
    s = scenes[0]
    assert s.map_shape == (3, 16, 16)
    assert s.maps.shape == (len(s.actions), 3 * 16 * 16 // 8)
    full = s.unpacked()
    assert full.maps.shape == (len(s.actions), 3, 16, 16) and full.maps.max() == 1
    assert np.array_equal(full.packed().maps, s.maps)
    assert np.array_equal(augment_scene(s, 3).maps, augment_scene(full, 3).maps)


def test_epoch_scenes_draws_that_many_scenes_per_epoch(data: Path, tmp_path: Path) -> None:
    n = len(load_scenes(data, "train"))
    result = train(_config(data, tmp_path, epochs=2, val_cases=0, epoch_scenes=20, val_scenes=5))
    assert [r["scenes_seen"] for r in result.history] == [20, 20]
    assert all(np.isfinite(r["val_loss"]) for r in result.history)
    assert all(r["scenes"] == n > 20 for r in result.history)


def test_cosine_schedule_decays_to_lr_min_and_bad_schedules_are_named(tmp_path: Path) -> None:
    from oet_agents.ihvin.train import learning_rate

    cfg = TrainConfig(data="d", out="o", lr=1e-2, lr_schedule="cosine", lr_min=1e-4)
    assert learning_rate(cfg, 0.0) == pytest.approx(1e-2)
    assert learning_rate(cfg, 0.5) == pytest.approx((1e-2 + 1e-4) / 2)
    assert learning_rate(cfg, 1.0) == pytest.approx(1e-4)
    lrs = [learning_rate(cfg, p / 10) for p in range(11)]
    assert all(a > b for a, b in itertools.pairwise(lrs))
    assert learning_rate(TrainConfig(data="d", out="o", lr=3e-3), 0.7) == 3e-3
    with pytest.raises(TrainError, match="lr_schedule 'step'"):
        TrainConfig(data="d", out="o", lr_schedule="step")
    with pytest.raises(TrainError, match="lr_min"):
        TrainConfig(data="d", out="o", lr=1e-3, lr_min=1e-2)


def test_init_starts_from_a_saved_model_and_rejects_another_architecture(
    data: Path, tmp_path: Path
) -> None:
    first = train(_config(data, tmp_path / "a", epochs=1, val_cases=0))
    # A step with a negligible learning rate: the model is the init file's.
    again = train(_config(data, tmp_path / "b", epochs=1, val_cases=0, max_scenes=1,
                          init=str(tmp_path / "a" / "best.pt"), lr=1e-12))  # fmt: skip
    sa, sb = first.model.state_dict(), again.model.state_dict()
    assert all(torch.allclose(sa[k], sb[k], atol=1e-6) for k in sa)
    fresh = train(_config(data, tmp_path / "c", epochs=1, val_cases=0, max_scenes=1,
                          seed=5, lr=1e-12))  # fmt: skip
    assert not _same_weights(first.model, fresh.model)
    # A finer cosine run records its decaying learning rate per epoch.
    sched = train(_config(data, tmp_path / "d", epochs=2, val_cases=0, lr=1e-2,
                          lr_schedule="cosine", lr_min=1e-3))  # fmt: skip
    assert sched.history[0]["lr_end"] > sched.history[1]["lr_end"] >= 1e-3
    other = dict(SMALL, node_dim=SMALL["node_dim"] * 2)
    with pytest.raises(TrainError, match="node_dim"):
        train(_config(data, tmp_path / "e", model=other, init=str(tmp_path / "a" / "best.pt")))
    # More value-iteration steps change no weight: the init's weights, the new config.
    longer = dict(SMALL, vi_iterations=[2, 2, 7])
    more = train(_config(data, tmp_path / "f", epochs=1, val_cases=0, max_scenes=1, model=longer,
                         init=str(tmp_path / "a" / "best.pt"), lr=1e-12))  # fmt: skip
    assert more.model.config.vi_iterations == (2, 2, 7) != first.model.config.vi_iterations
    sm = more.model.state_dict()
    assert all(torch.allclose(sa[k], sm[k], atol=1e-6) for k in sa)
    both = dict(longer, node_dim=SMALL["node_dim"] * 2)
    with pytest.raises(TrainError, match="node_dim") as err:
        train(_config(data, tmp_path / "g", model=both, init=str(tmp_path / "a" / "best.pt")))
    assert "vi_iterations" not in str(err.value)
    # The static map: the init's weights, zero weights for the new map, and it trains.
    static = dict(SMALL, static_map=True)
    grown = train(_config(data, tmp_path / "h", epochs=1, val_cases=0, max_scenes=4,
                          model=static, init=str(tmp_path / "a" / "best.pt")))  # fmt: skip
    assert grown.model.config.static_map
    w = grown.model.hvin.levels[-1].reward_hidden.weight.detach()
    assert w.shape[1] == 4 and float(w[:, 3].abs().max()) > 0  # trained away from zero
    assert torch.allclose(w[:, :3], sa["hvin.levels.2.reward_hidden.weight"], atol=0.1)
    # The path features likewise: zero fusion weights for them, trained away from zero.
    paths = dict(SMALL, path_features=True)
    grown = train(_config(data, tmp_path / "i", epochs=1, val_cases=0, max_scenes=4,
                          model=paths, init=str(tmp_path / "a" / "best.pt")))  # fmt: skip
    fw = grown.model.fusion.weight.detach()
    assert fw.shape[1] == sa["fusion.weight"].shape[1] + N_PATH_FEATURES
    assert float(fw[:, -N_PATH_FEATURES:].abs().max()) > 0


def test_dagger_rollouts_stop_at_dagger_max_steps(data: Path) -> None:
    from oet_agents.dataset import load_manifest
    from oet_agents.ihvin.train import dagger_scenes

    spec = GenerationSpec.from_dict(load_manifest(data)["generator"])
    torch.manual_seed(0)
    model = IHVINGAT(IHVINGATConfig(grid_shape=(16, 16), **SMALL))  # untrained: wanders
    full = dagger_scenes(model, spec, 0, 0, 2, "ecbs", time_limit_s=0.5)
    short = dagger_scenes(model, spec, 0, 0, 2, "ecbs", time_limit_s=0.5, max_steps=3)
    assert len(full) > 6 and 0 < len(short) <= 6
    # The same states, relabelled the same way, up to the cut.
    assert all(np.array_equal(a.actions, b.actions) for a, b in zip(short, full[:3], strict=False))


def test_sampled_dagger_rollouts_are_seeded_and_leave_the_greedy_path(
    data: Path, tmp_path: Path
) -> None:
    from oet_agents.dataset import load_manifest
    from oet_agents.ihvin.train import dagger_scenes

    spec = GenerationSpec.from_dict(load_manifest(data)["generator"])
    torch.manual_seed(0)
    model = IHVINGAT(IHVINGATConfig(grid_shape=(16, 16), **SMALL))
    runs = [dagger_scenes(model, spec, 0, 0, 1, "ecbs", time_limit_s=0.5, max_steps=6,
                          decode=d) for d in ("sample", "sample", "argmax")]  # fmt: skip
    sampled, again, greedy = ([s.unpacked().positions for s in run] for run in runs)
    assert len(sampled) == len(again) and all(
        np.array_equal(a, b) for a, b in zip(sampled, again, strict=True)
    )  # seeded by the case
    assert any(  # the first state is shared; the draws take the beads elsewhere
        a.shape != b.shape or not np.array_equal(a, b)
        for a, b in zip(sampled[1:], greedy[1:], strict=False)
    )
    # Cutting every move but the most likely one: the greedy rollout's states.
    cut = dagger_scenes(model, spec, 0, 0, 1, "ecbs", time_limit_s=0.5, max_steps=6,
                        decode="sample", min_prob=0.999)  # fmt: skip
    assert [s.unpacked().positions.tolist() for s in cut] == [p.tolist() for p in greedy]
    with pytest.raises(TrainError, match="rollout_decode 'beam'"):
        TrainConfig(data=str(data), out="x", rollout_decode="beam")
    with pytest.raises(TrainError, match=r"rollout_min_prob 0\.1 needs rollout_decode 'sample'"):
        TrainConfig(data=str(data), out="x", rollout_min_prob=0.1)
    with pytest.raises(TrainError, match=r"rollout_min_prob 1\.0: expected a number in \[0, 1\)"):
        TrainConfig(data=str(data), out="x", rollout_decode="sample", rollout_min_prob=1.0)
    with pytest.raises(TrainError, match="rollout_make_way 5 needs rollout_hold_sealing"):
        TrainConfig(data=str(data), out="x", rollout_make_way=5)
    with pytest.raises(TrainError, match=r"rollout_make_way -1: expected an int >= 0"):
        TrainConfig(data=str(data), out="x", rollout_hold_sealing=True, rollout_make_way=-1)
    held = {"rollout_hold_sealing": True}
    with pytest.raises(TrainError, match="rollout_let_pass True needs rollout_make_way"):
        TrainConfig(data=str(data), out="x", rollout_let_pass=True, **held)
    with pytest.raises(TrainError, match="rollout_unblock 9 needs rollout_make_way"):
        TrainConfig(data=str(data), out="x", rollout_unblock=9, **held)
    with pytest.raises(TrainError, match=r"rollout_unblock -2: expected an int >= 0"):
        TrainConfig(data=str(data), out="x", rollout_make_way=5, rollout_unblock=-2, **held)
    with pytest.raises(TrainError, match="rollout_safe_draws needs rollout_decode 'sample'"):
        TrainConfig(data=str(data), out="x", rollout_safe_draws=True)
    with pytest.raises(TrainError, match=r"rollout_detour_after -3: expected an int >= 0"):
        TrainConfig(data=str(data), out="x", rollout_detour_after=-3)
    with pytest.raises(TrainError, match=r"rollout_yield_arrivals -1: expected an int >= 0"):
        TrainConfig(data=str(data), out="x", rollout_yield_arrivals=-1)
    with pytest.raises(TrainError, match="rollout_yield_arrivals 4 needs rollout_make_way"):
        TrainConfig(data=str(data), out="x", rollout_yield_arrivals=4, **held)
    with pytest.raises(TrainError, match="rollout_detour_routes needs rollout_detour_after"):
        TrainConfig(data=str(data), out="x", rollout_detour_routes=True)
    with pytest.raises(TrainError, match="rollout_workspace_paths needs a model with path"):
        train(_config(data, tmp_path / "wp", rollout_workspace_paths=True))


def test_rollouts_run_the_policy_with_hold_sealing(data: Path, monkeypatch) -> None:
    import oet_agents.ihvin.train as train_module
    from oet_agents.dataset import load_manifest
    from oet_agents.ihvin.policy import IHVINGATPolicy

    made: list[tuple] = []
    rules = {"hold_sealing": False, "make_way": 0, "workspace_paths": False,
             "let_pass": False, "unblock": 0, "safe_draws": False, "detour_after": 0}  # fmt: skip

    def policy(model, **kwargs):
        made.append(tuple(kwargs.get(k, v) for k, v in rules.items()))
        return IHVINGATPolicy(model, **kwargs)

    monkeypatch.setattr(train_module, "IHVINGATPolicy", policy)
    spec = GenerationSpec.from_dict(load_manifest(data)["generator"])
    model = IHVINGAT(IHVINGATConfig(grid_shape=(16, 16), path_features=True, **SMALL))
    scenes = train_module.dagger_scenes(model, spec, 0, 0, 1, "ecbs", time_limit_s=0.5,
                                        max_steps=2, hold_sealing=True, make_way=5,
                                        workspace_paths=True, let_pass=True,
                                        unblock=7, detour_after=4)  # fmt: skip
    train_module.validation_success(model, spec, 1, "sample", 0.05, hold_sealing=True,
                                    safe_draws=True)  # fmt: skip
    train_module.validation_success(model, spec, 1)
    assert scenes and made == [
        (True, 5, True, True, 7, False, 4),
        (True, 0, False, False, 0, True, 0),
        (False, 0, False, False, 0, False, 0),
    ]
    with pytest.raises(TypeError, match=r"unknown option\(s\) let_pas"):
        train_module.validation_success(model, spec, 1, let_pas=True)


def test_init_buffers_carry_earlier_dagger_states_and_bad_ones_are_named(
    data: Path, tmp_path: Path
) -> None:
    kwargs = {"epochs": 1, "val_cases": 0, "dagger_rounds": 1, "dagger_cases": 1}
    first = train(_config(data, tmp_path / "a", **kwargs))
    earlier_pt = str(tmp_path / "a" / "last.pt")
    earlier = torch.load(earlier_pt, weights_only=False)["buffer"]
    assert first.history[0]["dagger_scenes"] == len(earlier) > 0
    # The next stage starts its buffer with the earlier one and adds its own round.
    second = train(_config(data, tmp_path / "b", seed=1, init_buffers=[earlier_pt], **kwargs))
    buffer = torch.load(tmp_path / "b" / "last.pt", weights_only=False)["buffer"]
    assert len(buffer) == len(earlier) + second.history[0]["dagger_scenes"]
    assert all(
        np.array_equal(x["actions"], y["actions"]) for x, y in zip(buffer, earlier, strict=False)
    )
    # Its epochs train on the data set plus the carried scenes.
    plain = train(_config(data, tmp_path / "c", seed=1, **kwargs))
    assert second.history[0]["scenes"] == plain.history[0]["scenes"] + len(earlier)
    # A resumed run keeps its state's buffer and does not read the files again.
    (tmp_path / "a" / "last.pt").unlink()
    more = train(
        _config(data, tmp_path / "b", seed=1, init_buffers=[earlier_pt], **{**kwargs, "epochs": 2}),
        resume=True,
    )
    assert more.history[1]["scenes"] == plain.history[0]["scenes"] + len(buffer)
    # Bad files are named: missing, a model file (no buffer), truncated.
    cut = tmp_path / "cut.pt"
    cut.write_bytes((tmp_path / "b" / "last.pt").read_bytes()[:1000])
    for bad, message in (
        (earlier_pt, "not a readable training state"),
        (str(tmp_path / "b" / "best.pt"), "not a training state"),
        (str(cut), "not a readable training state"),
    ):
        with pytest.raises(TrainError, match=f"--init-buffer {bad}: {message}"):
            train(_config(data, tmp_path / "d", init_buffers=[bad], **kwargs))
    # Scenes without goals cannot feed a model with path features.
    state = torch.load(tmp_path / "b" / "last.pt", weights_only=False)
    state["buffer"] = [{**d, "goals": None} for d in state["buffer"]]
    torch.save(state, tmp_path / "nogoals.pt")
    paths = dict(SMALL, path_features=True)
    with pytest.raises(TrainError, match="buffer scene 0 has no goals"):
        train(_config(data, tmp_path / "d", model=paths,
                      init_buffers=[str(tmp_path / "nogoals.pt")], **kwargs))  # fmt: skip
