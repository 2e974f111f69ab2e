"""``IHVINGATConfig.static_map``: the occupancy the other active beads do not explain."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from oet_agents.ihvin import IHVINGAT, CheckpointError, IHVINGATConfig, inputs_from_env
from oet_agents.ihvin.model import static_occupancy
from oet_agents.ihvin.train import Scene, augment_scene
from oet_gym.actions import N_ACTIONS
from oet_gym.envs.parallel import parallel_env
from oet_gym.safe_distance import footprint_offsets
from tests.test_ihvin_model import SMALL  # the small model sizes of the model tests


def disc(h: int, w: int, centre: tuple[int, int], radius: float) -> torch.Tensor:
    rr, cc = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    return (((rr - centre[0]) ** 2 + (cc - centre[1]) ** 2) < radius**2).float()


def test_a_crafted_scene_keeps_what_no_active_bead_explains() -> None:
    # Bead 0 at (8, 8) (the patch centre (8, 8) of a 16 x 16 map: no padding in view),
    # bead 1 at (8, 12). Bead 0's occupancy: bead 1's footprint and an arrived bead's at (3, 3).
    rs = torch.full((3, 3), 2.5)
    arrived = disc(16, 16, (3, 3), 2.5)
    occ = torch.clamp(disc(16, 16, (8, 12), 2.5) + arrived, max=1.0)
    maps = torch.zeros(1, 2, 3, 16, 16)
    maps[0, 0, 2] = occ
    maps[0, 1, 2] = disc(16, 16, (8, 4), 2.5)  # bead 0 seen from bead 1
    positions = torch.tensor([[[8.0, 8.0], [8.0, 12.0]]])
    types = torch.zeros(1, 2, dtype=torch.long)
    static = static_occupancy(maps, positions, types, torch.ones(1, 2, dtype=torch.bool), rs)
    assert static.shape == (1, 2, 16, 16)
    torch.testing.assert_close(static[0, 0], arrived)
    assert static[0, 1].sum() == 0  # bead 1 sees only bead 0, which is active
    # With bead 1 as padding, nothing is explained: the map stays as it is.
    alone = static_occupancy(maps, positions, types, torch.tensor([[True, False]]), rs)
    torch.testing.assert_close(alone[0, 0], occ)


def test_the_padding_stays_occupied_under_a_footprint() -> None:
    # Bead 0 at workspace cell (1, 8): map rows 0..6 lie outside the workspace.
    maps = torch.zeros(1, 2, 3, 16, 16)
    maps[0, 0, 2, :7] = 1.0
    maps[0, 0, 2] = torch.clamp(maps[0, 0, 2] + disc(16, 16, (7, 8), 2.5), max=1.0)
    positions = torch.tensor([[[1.0, 8.0], [0.0, 8.0]]])  # bead 1 one row above bead 0
    static = static_occupancy(
        maps, positions, torch.zeros(1, 2, dtype=torch.long), torch.ones(1, 2, dtype=torch.bool),
        torch.full((3, 3), 2.5),
    )  # fmt: skip
    assert bool((static[0, 0, :7] == 1).all())  # padding, though inside bead 1's footprint
    assert static[0, 0, 7:].sum() == 0  # bead 1's footprint inside the workspace: free


def test_on_the_env_it_is_the_static_map_and_the_arrived_beads() -> None:
    from oet_agents import make_policy
    from oet_gym.task.snapshot import ACTIVE, ARRIVED

    env = parallel_env(bead_counts=(3, 3, 3), grid_shape=(16, 16), backend="kinematic")
    expert = make_policy("cbs")
    observations, infos = env.reset(seed=4)
    expert.reset(seed=4)
    for _ in range(80):  # until some beads have arrived (fixed obstacles from then on)
        snap = next(iter(infos.values()))["snapshot"]
        if (snap.status == ARRIVED).sum() >= 2:
            break
        observations, _, _, _, infos = env.step(expert.act(observations, infos))
    snap = next(iter(infos.values()))["snapshot"]
    assert (snap.status == ARRIVED).sum() >= 2 and (snap.status > ARRIVED).sum() == 0
    active = [a for a in observations if int(snap.status[snap.index(a)]) == ACTIVE]
    assert len(active) >= 2
    inputs = inputs_from_env({a: observations[a] for a in active}, infos)
    static = static_occupancy(
        inputs["maps"], inputs["positions"], inputs["types"].long(),
        torch.ones(1, len(active), dtype=torch.bool), inputs["safe_distances"],
    )[0].numpy()  # fmt: skip
    h, w = snap.grid_shape
    rs_cells = snap.safe_distances / snap.cell_um
    rr, cc = np.mgrid[:h, :w]
    for k, a in enumerate(active):
        i = snap.index(a)
        t = int(snap.agent_types[i])
        r0, c0 = snap.cells[i] - np.array([h // 2, w // 2])  # map cell (0, 0) in the workspace
        inside = (rr + r0 >= 0) & (rr + r0 < h) & (cc + c0 >= 0) & (cc + c0 < w)
        expect = ~inside  # the padding
        expect[inside] = env.task.occupancy.static[t][rr[inside] + r0, cc[inside] + c0]
        for j in np.flatnonzero(snap.status == ARRIVED):  # the arrived beads' footprints
            u = int(snap.agent_types[j])
            for off in footprint_offsets(float(snap.safe_distances[t, u]), snap.cell_um):
                r, c = snap.cells[j] + off - np.array([r0, c0])
                if 0 <= r < h and 0 <= c < w:
                    expect[r, c] = True
        for b in active:  # under another active bead's footprint: free, whatever else
            if b != a:
                j = snap.index(b)
                d = snap.cells[j] - np.array([r0, c0])
                reach2 = rs_cells[t, int(snap.agent_types[j])] ** 2
                expect[((rr - d[0]) ** 2 + (cc - d[1]) ** 2 < reach2) & inside] = False
        np.testing.assert_array_equal(static[k].astype(bool), expect, err_msg=a)


def test_it_commutes_with_the_dihedral_augmentation() -> None:
    env = parallel_env(bead_counts=(3, 3, 3), grid_shape=(16, 16), backend="kinematic")
    observations, infos = env.reset(seed=1)
    agents = list(observations)
    snap = infos[agents[0]]["snapshot"]
    scene = Scene(
        maps=np.stack([observations[a]["maps"] for a in agents]).astype(np.uint8),
        positions=np.stack([observations[a]["position"] for a in agents]).astype(np.float32),
        types=np.array([int(observations[a]["bead_type"]) for a in agents]),
        actions=np.zeros(len(agents), dtype=np.int64),
        rs=np.asarray(snap.safe_distances / snap.cell_um, dtype=np.float32),
    )

    def static_of(s: Scene) -> np.ndarray:
        return static_occupancy(
            torch.from_numpy(s.maps.astype(np.float32))[None],
            torch.from_numpy(s.positions)[None],
            torch.from_numpy(np.asarray(s.types, dtype=np.int64))[None],
            torch.ones(1, len(s.actions), dtype=torch.bool),
            torch.from_numpy(s.rs),
        )[0].numpy()

    base = static_of(scene)
    assert base.sum() > 0
    for g in range(1, 8):
        moved = augment_scene(scene, g)
        # transform the static map as augment_scene transforms the occupancy channel
        as_maps = scene.maps.copy()
        as_maps[:, 2] = base.astype(np.uint8)
        expect = augment_scene(dataclasses.replace(scene, maps=as_maps), g).maps[:, 2]
        # an even grid loses the first row / column under the transform (transform_grid)
        np.testing.assert_array_equal(static_of(moved)[:, 1:, 1:], expect[:, 1:, 1:], err_msg=g)


def test_config_needs_a_graph_variant() -> None:
    with pytest.raises(ValueError, match="static_map needs a graph variant"):
        IHVINGATConfig(variant="ihvin", static_map=True)
    with pytest.raises(ValueError, match="static_map must be a bool"):
        IHVINGATConfig(static_map=1)  # type: ignore[arg-type]
    cfg = dataclasses.replace(SMALL, static_map=True)
    assert IHVINGATConfig.from_dict(cfg.to_dict()) == cfg
    # a config written before the field existed loads without it
    old = SMALL.to_dict()
    del old["static_map"]
    assert IHVINGATConfig.from_dict(old).static_map is False


def scene(n: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "maps": (torch.rand(1, n, 3, 16, 16, generator=g) > 0.7).float(),
        "positions": torch.randint(0, 16, (1, n, 2), generator=g).float(),
        "types": torch.randint(0, 3, (1, n), generator=g),
        "mask": torch.ones(1, n, dtype=torch.bool),
        "safe_distances": torch.tensor([[2.0, 2.3, 2.6], [2.3, 2.6, 2.9], [2.6, 2.9, 3.1]]),
    }


def test_a_checkpoint_without_it_starts_a_model_with_it_unchanged(tmp_path) -> None:
    torch.manual_seed(0)
    plain = IHVINGAT(SMALL).eval()
    path = tmp_path / "plain.pt"
    plain.save(path)
    with_static = dataclasses.replace(SMALL, static_map=True)
    with pytest.raises(CheckpointError, match="static_map: checkpoint False, expected True"):
        IHVINGAT.load(path, config=with_static)  # only where the caller allows it
    model = IHVINGAT.load(path, config=with_static, free_fields=("static_map",)).eval()
    assert model.config.static_map
    w = model.hvin.levels[0].reward_hidden.weight
    assert w.shape[1] == 4 and bool((w[:, 3] == 0).all())
    inputs = scene(7)
    with torch.no_grad():
        torch.testing.assert_close(model(**inputs), plain(**inputs), rtol=0, atol=1e-6)
        # once its static weights move, the static map changes the logits
        model.hvin.levels[-1].reward_hidden.weight[:, 3] = 1.0
        assert not torch.allclose(model(**inputs), plain(**inputs))
    # round trip, and the reverse direction would drop weights: refused, naming the field
    model.save(tmp_path / "static.pt")
    again = IHVINGAT.load(tmp_path / "static.pt").eval()
    with torch.no_grad():
        assert torch.equal(again(**inputs), model(**inputs))
    with pytest.raises(CheckpointError, match="static_map: checkpoint True, expected False"):
        IHVINGAT.load(tmp_path / "static.pt", config=SMALL, free_fields=("static_map",))


@pytest.mark.parametrize("n", [1, 5, 17])
def test_compiled_and_eager_agree_and_nothing_is_nan(n: int) -> None:
    torch.manual_seed(n)
    model = IHVINGAT(dataclasses.replace(SMALL, static_map=True)).eval()
    assert_compiled_equals_eager(model, scene(n, seed=n))


def assert_compiled_equals_eager(model: IHVINGAT, inputs: dict[str, torch.Tensor]) -> None:
    """The compiled model's logits equal the eager ones, finite, one row per bead."""
    n = int(inputs["maps"].shape[1])
    with torch.no_grad():
        eager = model(**inputs)
        assert model.compile_for_inference()
        fast = model(**inputs)
    assert eager.shape == (1, n, N_ACTIONS)
    assert torch.isfinite(eager).all()
    torch.testing.assert_close(fast, eager, rtol=1e-4, atol=1e-4)


def _dense_reference(maps, positions, types, mask, rs) -> np.ndarray:
    """static_occupancy cell by cell, as the docstring says (numpy, float distances)."""
    b, n, _, h, w = maps.shape
    rs = np.broadcast_to(np.asarray(rs, dtype=np.float64), (b, 3, 3))
    out = maps[:, :, 2].numpy().copy()
    for s in range(b):
        for i in range(n):
            if not mask[s, i]:
                continue
            pi = positions[s, i].numpy().round()
            for r in range(h):
                for c in range(w):
                    g = pi + np.array([r - h // 2, c - w // 2])
                    if not (0 <= g[0] < h and 0 <= g[1] < w):
                        continue  # padding stays
                    for j in range(n):
                        if j == i or not mask[s, j]:
                            continue
                        d = g - positions[s, j].numpy().round()
                        if np.hypot(*d) < rs[s, int(types[s, i]), int(types[s, j])]:
                            out[s, i, r, c] = 0.0
                            break
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_stamped_footprints_equal_a_cell_by_cell_reference(seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    b, n = 2, 6
    maps = (torch.rand(b, n, 3, 12, 12, generator=g) > 0.4).float()
    positions = torch.randint(0, 12, (b, n, 2), generator=g).float()
    types = torch.randint(0, 3, (b, n), generator=g)
    mask = torch.rand(b, n, generator=g) > 0.2
    rs = torch.rand(b, 3, 3, generator=g) * 4.0 + 0.5  # per scene, up to 4.5 cells
    rs = (rs + rs.transpose(1, 2)) / 2
    got = static_occupancy(maps, positions, types, mask, rs).numpy()
    np.testing.assert_array_equal(got, _dense_reference(maps, positions, types, mask, rs))
