"""The IHVIN-GAT model: shapes, masking, graph edges, variants, checkpoints, a tiny overfit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from oet_agents.ihvin import (
    GRAPH_VARIANTS,
    IHVINGAT,
    VARIANTS,
    CheckpointError,
    IHVINGATConfig,
    inputs_from_env,
    pad_scenes,
)
from oet_agents.ihvin.model import FoldedHVIN
from oet_gym.actions import ACTION_DELTAS, N_ACTIONS

torch.set_num_threads(2)

#: Small sizes so the whole file runs in seconds.
SMALL = IHVINGATConfig(
    grid_shape=(16, 16),
    reward_hidden=8,
    vi_iterations=(3, 3, 3),
    resnet_stem=8,
    resnet_bottleneck=8,
    resnet_out=16,
    resnet_blocks=2,
    node_dim=32,
    graph_dim=32,
    attention_dim=8,
)
RS = torch.tensor([[2.0, 2.3, 2.6], [2.3, 2.6, 2.9], [2.6, 2.9, 3.1]])


def make_model(variant: str = "ihvin-gat", seed: int = 0, **kw: object) -> IHVINGAT:
    torch.manual_seed(seed)
    model = IHVINGAT(dataclasses.replace(SMALL, variant=variant, **kw))
    if model.edge_weight_raw is not None:
        with torch.no_grad():  # distinct per-pair weights, so the tests see them
            model.edge_weight_raw.copy_(torch.linspace(-1.0, 1.0, model.edge_weight_raw.numel()))
    return model.eval()


def scene(b: int, n: int, seed: int = 0, spread: float = 16.0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "maps": (torch.rand(b, n, 3, 16, 16, generator=g) > 0.7).float(),
        "positions": torch.rand(b, n, 2, generator=g) * spread,
        "types": torch.randint(0, 3, (b, n), generator=g),
        "mask": torch.ones(b, n, dtype=torch.bool),
        "safe_distances": RS,
    }


@pytest.mark.parametrize("n", [1, 2, 7, 25, 60])
def test_shapes_and_no_nan(n):
    model = make_model()
    with torch.no_grad():
        logits = model(**scene(2, n, seed=n))
        probs = model.action_probabilities(**scene(2, n, seed=n))
    assert logits.shape == (2, n, N_ACTIONS)
    assert torch.isfinite(logits).all()
    torch.testing.assert_close(probs.sum(-1), torch.ones(2, n))


def test_isolated_nodes_no_nan_in_forward_and_backward():
    model = make_model().train()
    inp = scene(1, 5)
    inp["positions"] = torch.tensor([[[0.0, 0.0], [0, 1000], [1000, 0], [1000, 1000], [500, 500]]])
    adj, _ = model.graph_edges(inp["positions"], inp["types"], inp["mask"], RS)
    assert not adj.any()
    logits = model(**inp)
    assert torch.isfinite(logits).all()
    logits.logsumexp(-1).sum().backward()
    for name, p in model.named_parameters():
        assert p.grad is None or torch.isfinite(p.grad).all(), name


def test_padding_does_not_change_real_beads():
    model = make_model()
    real = scene(1, 6, seed=3)
    padded = {k: v.clone() for k, v in real.items()}
    extra = scene(1, 4, seed=4)
    for key in ("maps", "positions", "types", "mask"):
        padded[key] = torch.cat([real[key], extra[key]], dim=1)
    padded["mask"][0, 6:] = False
    padded["positions"][0, 6:] = real["positions"][0, :4]  # padding right on top of real beads
    with torch.no_grad():
        a = model(**real)
        b = model(**padded)
    torch.testing.assert_close(b[:, :6], a, rtol=1e-5, atol=1e-5)
    assert (b[:, 6:] == 0).all()


def test_pad_scenes_matches_separate_scenes():
    model = make_model()
    s1, s2 = scene(1, 3, seed=1), scene(1, 5, seed=2)
    batch = pad_scenes([s1, s2])
    assert batch["maps"].shape == (2, 5, 3, 16, 16)
    assert batch["mask"].tolist() == [[True] * 3 + [False] * 2, [True] * 5]
    with torch.no_grad():
        out = model(**batch)
        torch.testing.assert_close(out[0, :3], model(**s1)[0], rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(out[1], model(**s2)[0], rtol=1e-5, atol=1e-5)


def test_edges_exactly_inside_beta_rs():
    model = make_model()
    beta = model.config.beta
    # Bead 0 of type 0 at the origin; beads of type 1 just inside / on / outside 4·r_s[0][1].
    r = beta * RS[0, 1].item()
    pos = torch.tensor([[[0.0, 0.0], [r - 1e-3, 0.0], [0.0, r], [0.0, -(r + 1e-3)]]])
    types = torch.tensor([[0, 1, 1, 1]])
    mask = torch.ones(1, 4, dtype=torch.bool)
    adj, weights = model.graph_edges(pos, types, mask, RS)
    assert adj[0, 0].tolist() == [False, True, False, False]
    assert adj[0, :, 0].tolist() == [False, True, False, False]  # symmetric
    assert not adj[0].diagonal().any()
    s = model.edge_weights()
    assert weights[0, 0, 1] == s[0, 1]
    assert weights[0, 0, 2] == 0
    # The same distance between two type-2 beads is inside 4·r_s[2][2] (larger r_s).
    adj2, _ = model.graph_edges(pos[:, :2], torch.tensor([[2, 2]]), mask[:, :2], RS)
    assert adj2[0, 0, 1]


def test_noweights_variants_use_one_radius_and_unit_weights():
    model = make_model("ihvin-gat-noweights")
    r = model.config.beta * RS.max().item()
    pos = torch.tensor([[[0.0, 0.0], [r - 1e-3, 0.0], [0.0, r + 1e-3]]])
    adj, weights = model.graph_edges(pos, torch.tensor([[0, 0, 0]]), torch.ones(1, 3).bool(), RS)
    assert adj[0, 0].tolist() == [False, True, False]
    assert weights[0, 0, 1] == 1.0
    assert model.edge_weight_raw is None


def test_edge_weights_symmetric_positive_max_one():
    model = make_model()
    s = model.edge_weights()
    assert s.shape == (3, 3)
    torch.testing.assert_close(s, s.T)
    assert (s > 0).all()
    assert s.max().item() == pytest.approx(1.0)
    assert len(torch.unique(s)) == 6  # one weight per unordered type pair
    assert model.edge_weight_raw is not None and model.edge_weight_raw.numel() == 6
    # Still max 1 after a gradient step.
    model.train()
    opt = torch.optim.SGD(model.parameters(), lr=1.0)
    model(**scene(1, 8, spread=6.0)).sum().backward()
    opt.step()
    assert model.edge_weights().max().item() == pytest.approx(1.0)


def test_edge_weights_scale_the_aggregation():
    model = make_model()
    inp = scene(1, 6, spread=5.0)
    with torch.no_grad():
        a = model(**inp)
        model.edge_weight_raw.copy_(torch.tensor([5.0, -5, -5, -5, -5, -5]))
        b = model(**inp)
    assert not torch.allclose(a, b)


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_builds_and_runs(variant):
    model = make_model(variant)
    with torch.no_grad():
        out = model(**scene(2, 4))
    assert out.shape == (2, 4, N_ACTIONS)
    assert torch.isfinite(out).all()
    assert (model.resnet is not None) == (variant in ("ihvin", "ihvin-gat", "ihvin-gat-noweights"))
    assert (len(model.graph) > 0) == (variant in GRAPH_VARIANTS)
    assert len(model.hvin.levels) == (1 if variant == "vin" else 3)


def test_single_target_variants_plan_each_bead_alone():
    model = make_model("ihvin")
    inp = scene(1, 5, spread=3.0)
    with torch.no_grad():
        together = model(**inp)
        alone = model(inp["maps"][:, 2:3])
    torch.testing.assert_close(together[:, 2:3], alone, rtol=1e-5, atol=1e-5)


def test_graph_variants_need_graph_inputs():
    model = make_model()
    with pytest.raises(ValueError, match="positions, types and safe_distances"):
        model(scene(1, 2)["maps"])
    with pytest.raises(ValueError, match=r"maps must be \(B, N, 3, 16, 16\)"):
        model(torch.zeros(1, 2, 3, 8, 8))
    bad = scene(1, 2)
    bad["types"] = torch.tensor([[0, 3]])
    with pytest.raises(ValueError, match=r"types must lie in \[0, 3\)"):
        model(**bad)
    bad["mask"] = torch.tensor([[True, False]])  # a padding bead's type is ignored
    assert torch.isfinite(model(**bad)).all()


@pytest.mark.parametrize("variant", GRAPH_VARIANTS)
def test_permutation_equivariance(variant):
    model = make_model(variant)
    inp = scene(1, 12, seed=7, spread=8.0)
    perm = torch.randperm(12, generator=torch.Generator().manual_seed(1))
    permuted = dict(inp)
    for key in ("maps", "positions", "types", "mask"):
        permuted[key] = inp[key][:, perm]
    with torch.no_grad():
        a = model(**inp)
        b = model(**permuted)
    torch.testing.assert_close(b, a[:, perm], rtol=1e-5, atol=1e-5)


def test_graph_changes_outputs_with_neighbours():
    model = make_model()
    inp = scene(1, 2, spread=0.0)
    inp["positions"] = torch.tensor([[[5.0, 5.0], [6.0, 6.0]]])
    far = dict(inp, positions=torch.tensor([[[5.0, 5.0], [500.0, 500.0]]]))
    with torch.no_grad():
        assert not torch.allclose(model(**inp)[0, 0], model(**far)[0, 0])


@pytest.mark.parametrize("variant", ["ihvin-gat", "vin"])
def test_save_load_identical_outputs(tmp_path, variant):
    model = make_model(variant, seed=3)
    path = tmp_path / "m.pt"
    model.save(path)
    loaded = IHVINGAT.load(path).eval()
    assert loaded.config == model.config
    inp = scene(2, 9)
    with torch.no_grad():
        assert torch.equal(model(**inp), loaded(**inp))
    IHVINGAT.load(path, config=model.config)  # the expected config matches


def test_truncated_and_corrupt_checkpoints_rejected(tmp_path):
    model = make_model()
    path = tmp_path / "m.pt"
    model.save(path)
    data = path.read_bytes()
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"trunc\.pt: not a readable checkpoint"):
        IHVINGAT.load(trunc)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        IHVINGAT.load(junk)


def test_other_architecture_rejected(tmp_path):
    model = make_model()
    path = tmp_path / "m.pt"
    model.save(path)
    other = dataclasses.replace(SMALL, variant="hvin-gat-noweights")
    with pytest.raises(CheckpointError, match="variant: checkpoint 'ihvin-gat', expected"):
        IHVINGAT.load(path, config=other)
    # A checkpoint whose weights do not fit its own config: names the key and the shapes.
    blob = torch.load(path, weights_only=True)
    blob["state_dict"]["head.weight"] = torch.zeros(9, 7)
    del blob["state_dict"]["head.bias"]
    torch.save(blob, path)
    with pytest.raises(CheckpointError, match=r"head\.weight: shape \(9, 7\) in checkpoint"):
        IHVINGAT.load(path)
    with pytest.raises(CheckpointError, match=r"missing keys \['head\.bias'\]"):
        IHVINGAT.load(path)
    # A plain state_dict is not a checkpoint of this format.
    torch.save(model.state_dict(), path)
    with pytest.raises(CheckpointError, match="not an IHVIN-GAT checkpoint"):
        IHVINGAT.load(path)


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="variant must be one of"):
        IHVINGATConfig(variant="gat")
    with pytest.raises(ValueError, match="grid_shape"):
        IHVINGATConfig(grid_shape=(30, 32))
    with pytest.raises(ValueError, match="graph_hops"):
        IHVINGATConfig(graph_hops=0)
    with pytest.raises(ValueError, match="beta"):
        IHVINGATConfig(beta=1.0)
    with pytest.raises(ValueError, match="unknown keys"):
        IHVINGATConfig.from_dict({**SMALL.to_dict(), "dropout": 0.1})
    assert IHVINGATConfig.from_dict(SMALL.to_dict()) == SMALL


def test_inputs_from_env():
    from oet_gym.envs.parallel import parallel_env

    env = parallel_env(bead_counts=(2, 2, 2))
    obs, infos = env.reset(seed=0)
    inp = inputs_from_env(obs, infos)
    agents = list(obs)
    snap = infos[agents[0]]["snapshot"]
    h, w = snap.grid_shape
    assert inp["maps"].shape == (1, len(agents), 3, h, w)
    assert inp["maps"].dtype == torch.float32
    np.testing.assert_array_equal(inp["positions"][0].numpy(), snap.cells)
    np.testing.assert_array_equal(inp["types"][0].numpy(), snap.agent_types)
    np.testing.assert_allclose(inp["safe_distances"].numpy(), snap.safe_distances / snap.cell_um)
    model = IHVINGAT(dataclasses.replace(SMALL, grid_shape=(h, w))).eval()
    with torch.no_grad():
        probs = model.action_probabilities(**inp)
    assert probs.shape == (1, len(agents), N_ACTIONS)
    with pytest.raises(ValueError, match="no agents"):
        inputs_from_env({}, {})


def goal_scenes(b: int, n: int, seed: int) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """Scenes whose label is the move towards the goal dot (learnable from the maps)."""
    g = torch.Generator().manual_seed(seed)
    inp = scene(b, n, seed=seed, spread=10.0)
    maps = torch.zeros(b, n, 3, 16, 16)
    maps[:, :, 0, 8, 8] = 1.0
    goal = torch.randint(0, 16, (b, n, 2), generator=g)
    bi, ni = torch.meshgrid(torch.arange(b), torch.arange(n), indexing="ij")
    maps[bi, ni, 1, goal[..., 0], goal[..., 1]] = 1.0
    maps[:, :, 2] = (torch.rand(b, n, 16, 16, generator=g) > 0.9).float()
    inp["maps"] = maps
    deltas = torch.tensor(ACTION_DELTAS.tolist())
    step = torch.sign(goal - 8)
    labels = ((step[..., None, :] == deltas).all(-1)).float().argmax(-1)
    return inp, labels


def test_tiny_overfit_lowers_the_loss():
    torch.manual_seed(0)
    model = IHVINGAT(SMALL).train()
    inp, labels = goal_scenes(30, 10, seed=11)  # 300 samples
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(50):
        logits = model(**inp).reshape(-1, N_ACTIONS)
        loss = torch.nn.functional.cross_entropy(logits, labels.ravel())
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.85 * losses[0], losses[::10]


@pytest.mark.parametrize("variant", ["ihvin-gat", "vin", "ihvin"])
def test_compiled_branches_give_the_eager_outputs_for_any_bead_count(variant):
    import pickle

    model = make_model(variant, seed=4)
    eager = make_model(variant, seed=4)
    if not hasattr(torch.jit, "trace"):
        pytest.skip("TorchScript unavailable in this PyTorch")
    assert model.compile_for_inference(example_beads=3)  # a failure here is a bug
    assert model._inference is not None
    with torch.no_grad():
        for b, n in [(1, 1), (2, 7), (1, 40)]:
            inp = scene(b, n, seed=n)
            torch.testing.assert_close(model(**inp), eager(**inp), rtol=1e-5, atol=1e-5)
    # Not used with autograd, dropped by train() and by new weights, not pickled.
    out = model(**scene(1, 3))
    assert out.requires_grad
    assert pickle.loads(pickle.dumps(model))._inference is None
    model.train()
    assert model._inference is None
    model.compile_for_inference()
    model.load_state_dict(make_model(variant, seed=5).state_dict())
    assert model._inference is None


def test_the_same_weights_reuse_their_compiled_graphs_and_new_weights_do_not():
    # PyTorch never frees a traced graph; a process that loads the same model again
    # (a worker running many cases) must not trace it again.
    if not hasattr(torch.jit, "trace"):
        pytest.skip("TorchScript unavailable in this PyTorch")
    first, again = make_model("ihvin-gat", seed=6), make_model("ihvin-gat", seed=6)
    assert first.compile_for_inference() and again.compile_for_inference()
    assert again._inference is first._inference
    other = make_model("ihvin-gat", seed=7)
    assert other.compile_for_inference()
    assert other._inference[0] is not first._inference[0]
    eager = make_model("ihvin-gat", seed=7)
    with torch.no_grad():
        inp = scene(1, 5, seed=2)
        torch.testing.assert_close(other(**inp), eager(**inp), rtol=1e-5, atol=1e-5)
    # one weight changed in place (as an optimiser step does): traced afresh
    with torch.no_grad():
        next(again.parameters()).add_(0.5)
    again.compile_for_inference()
    assert again._inference is not first._inference


@pytest.mark.parametrize(
    ("variant", "iterations"),
    [("ihvin-gat", (3, 3, 3)), ("vin", (3, 3, 3)), ("ihvin-gat", (1, 2, 6)), ("hvin", (6, 2, 1))],
)
def test_folded_hvin_is_the_same_function(variant, iterations):
    # Unequal counts per level: each level must run its own (a coarse level's count run at
    # the finest level once went unnoticed with equal counts everywhere).
    model = make_model(variant, seed=6, vi_iterations=iterations)
    with torch.no_grad():  # a non-zero reward bias, so the folded bias is exercised
        for level in model.hvin.levels:
            level.reward_hidden.bias.uniform_(-1.0, 1.0)
    folded = FoldedHVIN(model.hvin).eval()
    maps = scene(1, 9, seed=3)["maps"][0]
    with torch.no_grad():
        torch.testing.assert_close(folded(maps), model.hvin(maps), rtol=1e-5, atol=1e-5)
    assert not any(p.requires_grad for p in folded.parameters())


@pytest.mark.parametrize("iterations", [(3, 3, 3), (1, 2, 6), (6, 1, 2)])
@pytest.mark.parametrize("radius", [0, 1, 5, 15, 16, 40])
def test_folded_hvin_window_is_the_centre_of_the_full_map(radius, iterations):
    model = make_model("ihvin-gat", seed=7, vi_iterations=iterations)
    maps = scene(1, 6, seed=4)["maps"][0]
    h, w = maps.shape[-2:]
    windowed = FoldedHVIN(model.hvin, radius=radius).eval()
    with torch.no_grad():
        full = model.hvin(maps)
        out = windowed(maps)
    rows = slice(max(h // 2 - radius, 0), min(h // 2 + radius + 1, h))
    cols = slice(max(w // 2 - radius, 0), min(w // 2 + radius + 1, w))
    assert out.shape == full[:, :, rows, cols].shape
    torch.testing.assert_close(out, full[:, :, rows, cols], rtol=1e-5, atol=1e-5)


def test_compiled_graphs_that_differ_from_the_eager_branches_are_not_used(monkeypatch):
    import oet_agents.ihvin.model as ihvin_model

    plain = ihvin_model.FoldedHVIN.forward

    def off_by_one(self, maps):  # a rewrite that is no longer the same function
        return plain(self, maps) + 1.0

    monkeypatch.setattr(ihvin_model.FoldedHVIN, "forward", off_by_one)
    model = make_model(seed=11, reward_hidden=9)  # a config no other test compiles
    with pytest.warns(RuntimeWarning, match="HVIN branch differs"):
        assert model.compile_for_inference() is False
    assert model._inference is None
    inp = scene(1, 4, seed=5)
    with torch.no_grad():
        torch.testing.assert_close(model(**inp), make_model(seed=11, reward_hidden=9)(**inp))


@pytest.mark.parametrize("radius", [-1, 1.5, "1"])
def test_folded_hvin_rejects_a_bad_radius(radius):
    with pytest.raises(ValueError, match="radius"):
        FoldedHVIN(make_model("ihvin-gat").hvin, radius=radius)


def test_folded_hvin_window_at_the_default_size():
    # 32 x 32 maps and 8 iterations per level: the window the compiled model uses.
    torch.manual_seed(2)
    hvin = IHVINGAT(IHVINGATConfig()).hvin.eval()
    maps = (torch.rand(3, 3, 32, 32, generator=torch.Generator().manual_seed(1)) > 0.7).float()
    with torch.no_grad():
        torch.testing.assert_close(
            FoldedHVIN(hvin, radius=1)(maps), hvin(maps)[:, :, 15:18, 15:18], rtol=1e-5, atol=1e-5
        )


def test_compiled_forward_split_over_threads_gives_the_same_logits():
    model, eager = make_model(seed=8), make_model(seed=8)
    assert model.compile_for_inference()
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        inp = scene(1, 25, seed=9)
        with torch.inference_mode():
            torch.testing.assert_close(model(**inp), eager(**inp), rtol=1e-5, atol=1e-5)
        assert torch.get_num_threads() == 2  # restored after the split
    finally:
        torch.set_num_threads(before)


def test_compiled_forward_runs_on_one_intra_op_thread_and_restores_the_count():
    # An intra-op worker woken by any op of the pass would spin on the core that the
    # second chunk of beads runs on; the whole compiled pass keeps to one intra-op thread.
    model, eager = make_model(seed=8), make_model(seed=8)
    assert model.compile_for_inference()
    assert model._inference is not None
    hvin, resnet = model._inference
    seen: list[int] = []

    def counting_hvin(x):
        seen.append(torch.get_num_threads())
        return hvin(x)

    model._inference = (counting_hvin, resnet)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        inp = scene(1, 25, seed=9)
        with torch.inference_mode():
            model(**inp)
            assert seen == [1, 1]  # two chunks, both single-threaded
            seen.clear()
            big = scene(1, 40, seed=9)
            torch.testing.assert_close(model(**big), eager(**big), rtol=1e-5, atol=1e-5)
            assert seen == [1] * 4  # each chunk of 20 beads in two calls of 10
            bad = dict(inp, mask=torch.ones(1, 3, dtype=torch.bool))
            with pytest.raises(ValueError, match="mask"):
                model(**bad)
        assert torch.get_num_threads() == 2  # restored, also after the error
        with torch.no_grad():  # eager outside eval-without-grad: no split, no change
            model.train()
            model(**inp)
        assert seen == [1] * 4 and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
