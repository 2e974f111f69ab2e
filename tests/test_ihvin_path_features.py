"""``IHVINGATConfig.path_features``: every move's progress along the static shortest path."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from oet_agents.ihvin import IHVINGAT, CheckpointError, IHVINGATConfig, inputs_from_env
from oet_agents.ihvin.model import (
    BLOCKED_PROGRESS,
    N_PATH_FEATURES,
    path_features,
    path_steps,
    static_occupancy,
)
from oet_gym.actions import ACTION_DELTAS, N_ACTIONS, dihedral_action_permutations, transform_grid
from oet_gym.envs.parallel import parallel_env
from tests.test_ihvin_model import SMALL
from tests.test_ihvin_static_map import assert_compiled_equals_eager
from tests.test_ihvin_static_map import scene as static_scene

PATHS = dataclasses.replace(SMALL, path_features=True)


def scene(n: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """The static-map tests' random scene, with goals."""
    inputs = static_scene(n, seed)
    g = torch.Generator().manual_seed(seed + 100)
    return {**inputs, "goals": torch.randint(0, 16, (1, n, 2), generator=g).float()}


def bfs_reference(free: np.ndarray, goal: np.ndarray, centre: tuple[int, int]) -> list[int]:
    """Moves from the nine cells around ``centre`` to the goal (scipy, 8-connected, -1: none)."""
    h, w = free.shape
    open_ = free | goal
    rows, cols = [], []
    for r in range(h):
        for c in range(w):
            for dr, dc in ACTION_DELTAS[1:]:
                r2, c2 = r + dr, c + dc
                if open_[r, c] and 0 <= r2 < h and 0 <= c2 < w and open_[r2, c2]:
                    rows.append(r * w + c)
                    cols.append(r2 * w + c2)
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(h * w, h * w)).tocsr()
    dist = dijkstra(graph, unweighted=True, indices=np.flatnonzero(goal), min_only=True)
    out = []
    for dr, dc in ACTION_DELTAS:
        r, c = centre[0] + dr, centre[1] + dc
        inside = 0 <= r < h and 0 <= c < w
        ok = inside and open_[r, c] and np.isfinite(dist[r * w + c])
        out.append(int(dist[r * w + c]) if ok else -1)
    return out


@pytest.mark.parametrize(
    ("shape", "density", "centre"),
    [((16, 16), 0.3, (8, 8)), ((32, 32), 0.4, (16, 16)), ((12, 64), 0.35, (0, 63))],
)
def test_path_steps_equal_a_breadth_first_search(shape, density, centre) -> None:
    rng = np.random.default_rng(sum(shape))
    m = 6
    free = rng.random((m, *shape)) > density
    goal = np.zeros_like(free)
    for i in range(m):
        goal[i, rng.integers(shape[0]), rng.integers(shape[1])] = True
    goal[0] = False
    goal[0, 0, 0] = free[0, 0, 0] = False  # a goal on a blocked cell is still a source
    got = path_steps(free, goal, centre)
    assert got.shape == (m, N_ACTIONS)
    expect = np.array([bfs_reference(free[i], goal[i], centre) for i in range(m)])
    np.testing.assert_array_equal(got, expect)
    assert (got == -1).any() and (got > 3).any()  # the case holds walls and long paths


def test_path_steps_refuse_maps_wider_than_a_word() -> None:
    with pytest.raises(ValueError, match="at most 64 wide, got 65"):
        path_steps(np.ones((1, 4, 65), bool), np.zeros((1, 4, 65), bool), (2, 2))


def features(static: torch.Tensor, pos: tuple[int, int], goal: tuple[int, int]) -> torch.Tensor:
    return path_features(static, torch.tensor([pos], dtype=torch.float32),
                         torch.tensor([goal], dtype=torch.float32))[0]  # fmt: skip


def test_a_wall_makes_the_detour_the_progress() -> None:
    # Bead at (8, 8), the centre of a 16 x 16 workspace, so the map is the workspace; goal
    # at (8, 12) behind a wall in column 10, rows 3..15: the way round goes over row 2, 6
    # moves up to (2, 10) and 6 down to the goal, against 4 straight.
    static = torch.zeros(1, 16, 16)
    static[0, 3:16, 10] = 1.0
    f = features(static, (8, 8), (8, 12))
    assert f.shape == (N_PATH_FEATURES,)
    here = 6 + 6
    progress = f[:N_ACTIONS].numpy()
    up_right = 6
    assert tuple(ACTION_DELTAS[up_right]) == (-1, 1)
    assert progress[up_right] == 1.0 and progress[0] == 0.0
    assert progress[2] == -1.0  # down, away from the gap, loses a move
    torch.testing.assert_close(f[N_ACTIONS], torch.tensor(here / 16.0))
    torch.testing.assert_close(f[N_ACTIONS + 1], torch.tensor((here - 4) / 16.0))  # detour
    assert f[N_ACTIONS + 2] == 1.0
    # walled in: out of reach, every move blocked, remaining and detour 0
    static[0, :, 10] = 1.0
    f = features(static, (8, 8), (8, 12))
    assert bool((f[:N_ACTIONS] == BLOCKED_PROGRESS).all())
    assert f[N_ACTIONS:].tolist() == [0.0, 0.0, 0.0]


def test_a_goal_beyond_the_map_and_a_way_it_does_not_show_still_have_a_path() -> None:
    # Bead at workspace cell (2, 2) of 16 x 16: its map shows workspace rows and columns
    # -6..9 (map = workspace + 6), so not the goal (13, 13).
    static = torch.zeros(1, 16, 16)
    static[0, :6, :] = static[0, :, :6] = 1.0  # outside the workspace: padding
    f = features(static, (2, 2), (13, 13))
    # nothing in the way: the straight diagonal, 11 moves, and it is the best move
    assert f[N_ACTIONS] * 16 == 11 and f[N_ACTIONS + 1] == 0.0
    assert int(f[:N_ACTIONS].argmax()) == 8 and tuple(ACTION_DELTAS[8]) == (1, 1)
    # a wall along workspace row 6 across every column the map shows: the way round goes
    # through column 10, which the map does not show (taken as free)
    static[0, 12, 6:] = 1.0
    f = features(static, (2, 2), (13, 13))
    assert f[N_ACTIONS + 2] == 1.0
    # 8 moves to (6, 10), the first cell past the wall, and 7 on to the goal
    assert f[N_ACTIONS] * 16 == 8 + 7 and f[N_ACTIONS + 1] * 16 == 15 - 11
    # the workspace's border is a wall: a bead walled into its corner has no path
    static[0, 11, 6:12] = 1.0  # workspace row 5, columns 0..5
    static[0, 6:12, 11] = 1.0  # workspace column 5, rows 0..5
    assert features(static, (2, 2), (13, 13))[N_ACTIONS + 2] == 0.0


def test_workspace_free_shows_the_part_of_the_wall_the_map_does_not() -> None:
    # As above: bead at (2, 2), goal (13, 13), a wall along workspace row 6. The map shows
    # its columns 0..9; the workspace map says it runs on to column 14, the gap at 15.
    static = torch.zeros(1, 16, 16)
    static[0, :6, :] = static[0, :, :6] = 1.0
    static[0, 12, 6:] = 1.0
    known = np.ones((1, 16, 16), dtype=bool)
    known[0, 6, :15] = False
    pos, goal = torch.tensor([[2.0, 2.0]]), torch.tensor([[13.0, 13.0]])
    guess = path_features(static, pos, goal)[0]
    assert guess[N_ACTIONS] * 16 == 8 + 7  # through column 10, taken as free
    f = path_features(static, pos, goal, torch.from_numpy(known))[0]
    target = np.zeros_like(known)
    target[0, 13, 13] = True
    # the breadth-first search on the workspace map itself: 13 moves to (6, 15), 7 on
    truth = path_steps(known, target, (2, 2))[0]
    assert truth[0] == 13 + 7 and f[N_ACTIONS] * 16 == truth[0]
    np.testing.assert_array_equal(f[:N_ACTIONS].numpy(), np.where(truth >= 0, truth[0] - truth,
                                                                  BLOCKED_PROGRESS))  # fmt: skip
    assert f[N_ACTIONS + 1] * 16 == 20 - 11 and f[N_ACTIONS + 2] == 1.0
    # the workspace map walls the goal off: out of reach
    known[0, 6, 15] = False
    assert path_features(static, pos, goal, torch.from_numpy(known))[0, N_ACTIONS + 2] == 0.0
    with pytest.raises(ValueError, match=r"workspace_free must be \(1, 16, 16\), got \(1, 8, 8\)"):
        path_features(static, pos, goal, torch.ones(1, 8, 8, dtype=torch.bool))


def test_workspace_free_changes_nothing_where_the_map_shows_the_whole_workspace() -> None:
    rng = np.random.default_rng(6)
    static = torch.from_numpy((rng.random((5, 16, 16)) > 0.7).astype(np.float32))
    goals = torch.from_numpy(rng.integers(0, 16, (5, 2))).float()
    pos = torch.full((5, 2), 8.0)
    known = torch.from_numpy(rng.random((5, 16, 16)) > 0.5)
    torch.testing.assert_close(path_features(static, pos, goals, known),
                               path_features(static, pos, goals))  # fmt: skip


def test_workspace_free_is_placed_the_same_for_beads_anywhere_on_the_workspace() -> None:
    # Beads on the workspace take a slice copy of their workspace map onto the canvas; a
    # batch with a bead off the workspace takes the general gather for all. Per bead the
    # features must not depend on which (each bead is computed alone).
    rng = np.random.default_rng(7)
    m = 7
    static = torch.from_numpy((rng.random((m + 1, 16, 16)) > 0.8).astype(np.float32))
    goals = torch.from_numpy(rng.integers(0, 16, (m + 1, 2))).float()
    pos = torch.tensor([[0, 0], [0, 15], [15, 0], [15, 15], [3, 9], [8, 8], [12, 2], [-1, 4]])
    known = torch.from_numpy(rng.random((m + 1, 16, 16)) > 0.3)
    on = path_features(static[:m], pos[:m].float(), goals[:m], known[:m])
    mixed = path_features(static, pos.float(), goals, known)
    torch.testing.assert_close(mixed[:m], on)
    assert (on[:, :N_ACTIONS] == BLOCKED_PROGRESS).any() and (on[:, N_ACTIONS + 2] == 1).any()


def test_the_model_takes_workspace_free_per_bead() -> None:
    model = IHVINGAT(PATHS).eval()
    x = scene(3)
    with torch.no_grad():
        plain = model(**x)
        free = model(**x, workspace_free=torch.ones(1, 3, 16, 16, dtype=torch.bool))
        walled = model(**x, workspace_free=torch.zeros(1, 3, 16, 16, dtype=torch.bool))
    assert free.shape == plain.shape == walled.shape == (1, 3, N_ACTIONS)
    assert not torch.equal(walled, plain)  # nothing free beyond the maps: no path
    with pytest.raises(ValueError, match=r"workspace_free must be \(1, 3, 16, 16\)"):
        model(**x, workspace_free=torch.ones(1, 2, 16, 16, dtype=torch.bool))


def test_at_the_workspace_centre_the_path_is_the_map_s() -> None:
    rng = np.random.default_rng(5)
    static = (rng.random((5, 16, 16)) > 0.7).astype(np.float32)
    goals = rng.integers(0, 16, (5, 2))
    free = static <= 0.5
    free[:, 8, 8] = True
    goal = np.zeros_like(free)
    goal[np.arange(5), goals[:, 0], goals[:, 1]] = True
    pos = torch.full((5, 2), 8.0)
    f = path_features(torch.from_numpy(static), pos, torch.from_numpy(goals).float())
    steps = path_steps(free, goal, (8, 8))
    reach = steps[:, 0] >= 0
    np.testing.assert_array_equal(f[:, N_ACTIONS + 2].numpy() == 1.0, reach)
    np.testing.assert_allclose(f[reach, N_ACTIONS].numpy() * 16, steps[reach, 0])


def test_path_steps_commute_with_the_dihedral_symmetries() -> None:
    # An odd grid has an exact centre: every symmetry maps the cells one to one.
    rng = np.random.default_rng(3)
    free = rng.random((4, 15, 15)) > 0.3
    goal = np.zeros_like(free)
    goal[np.arange(4), rng.integers(0, 15, 4), rng.integers(0, 15, 4)] = True
    base = path_steps(free, goal, (7, 7))
    assert (base > 2).any()
    perms = dihedral_action_permutations()
    for g in range(1, 8):
        moved = path_steps(transform_grid(free, g), transform_grid(goal, g), (7, 7))
        # action a's cell is action perms[g, a]'s after the symmetry
        np.testing.assert_array_equal(moved[:, perms[g]], base, err_msg=g)


def test_on_the_env_the_best_moves_follow_a_shortest_path() -> None:
    env = parallel_env(bead_counts=(4, 4, 4), grid_shape=(16, 16), backend="kinematic")
    observations, infos = env.reset(seed=2)
    x = inputs_from_env(observations, infos)
    static = static_occupancy(x["maps"], x["positions"], x["types"], x["mask"],
                              x["safe_distances"])[0]  # fmt: skip
    f = path_features(static, x["positions"][0], x["goals"][0])
    assert f.shape == (12, N_PATH_FEATURES)
    assert bool((f[:, N_ACTIONS + 2] == 1.0).all())  # no goal is walled off at the start
    reach = f[:, N_ACTIONS + 2] == 1.0
    assert reach.any()
    # a bead in reach of its goal and not on it has a move that gets nearer by one
    moving = reach & (f[:, N_ACTIONS] > 0)
    assert bool((f[moving, :N_ACTIONS].max(dim=1).values == 1.0).all())
    assert bool((f[:, N_ACTIONS + 1] >= 0).all())  # a path is never shorter than straight


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="path_features needs a graph variant"):
        IHVINGATConfig(variant="hvin", path_features=True)
    with pytest.raises(ValueError, match="path_features must be a bool"):
        IHVINGATConfig(path_features="yes")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="at most 32 cells wide"):
        IHVINGATConfig(grid_shape=(36, 36), path_features=True)
    model = IHVINGAT(PATHS).eval()
    inputs = static_scene(3)
    with pytest.raises(ValueError, match=r"path_features needs goals \(1, 3, 2\), got None"):
        model(**inputs)
    assert IHVINGATConfig.from_dict(PATHS.to_dict()) == PATHS
    old = SMALL.to_dict()
    del old["path_features"]
    assert IHVINGATConfig.from_dict(old).path_features is False


def test_a_checkpoint_without_them_starts_a_model_with_them_unchanged(tmp_path) -> None:
    torch.manual_seed(0)
    plain = IHVINGAT(SMALL).eval()
    path = tmp_path / "plain.pt"
    plain.save(path)
    with pytest.raises(CheckpointError, match="path_features: checkpoint False, expected True"):
        IHVINGAT.load(path, config=PATHS)
    model = IHVINGAT.load(path, config=PATHS, free_fields=("path_features",)).eval()
    w = model.fusion.weight
    assert w.shape[1] == plain.fusion.weight.shape[1] + N_PATH_FEATURES
    assert bool((w[:, -N_PATH_FEATURES:] == 0).all())
    inputs = scene(7)
    with torch.no_grad():
        torch.testing.assert_close(model(**inputs), plain(**inputs), rtol=0, atol=1e-6)
        model.fusion.weight[:, -N_PATH_FEATURES:] = 0.5  # now the features count
        assert not torch.allclose(model(**inputs), plain(**inputs))
    model.save(tmp_path / "paths.pt")
    with pytest.raises(CheckpointError, match="path_features: checkpoint True, expected False"):
        IHVINGAT.load(tmp_path / "paths.pt", config=SMALL, free_fields=("path_features",))
    # both new inputs at once, as `oet train --init` grows a plain checkpoint
    both = dataclasses.replace(PATHS, static_map=True)
    grown = IHVINGAT.load(path, config=both, free_fields=("static_map", "path_features"))
    with torch.no_grad():
        torch.testing.assert_close(grown.eval()(**inputs), plain(**inputs), rtol=0, atol=1e-6)


@pytest.mark.parametrize("n", [1, 5, 17])
def test_compiled_and_eager_agree_and_nothing_is_nan(n: int) -> None:
    torch.manual_seed(n)
    model = IHVINGAT(dataclasses.replace(PATHS, static_map=True)).eval()
    with torch.no_grad():
        model.fusion.weight[:, -N_PATH_FEATURES:] += 0.3
    assert_compiled_equals_eager(model, scene(n, seed=n))


def test_padding_beads_get_no_features_and_change_nothing() -> None:
    torch.manual_seed(1)
    model = IHVINGAT(PATHS).eval()
    inputs = scene(6, seed=4)
    padded = {k: v.clone() for k, v in inputs.items()}
    padded["mask"][0, 4:] = False
    with torch.no_grad():
        out = model(**padded)
        keys = ("maps", "positions", "types", "mask", "goals")
        alone = model(**{**inputs, **{k: inputs[k][:, :4] for k in keys}})
    assert bool((out[0, 4:] == 0).all())
    torch.testing.assert_close(out[:, :4], alone, rtol=1e-5, atol=1e-5)
