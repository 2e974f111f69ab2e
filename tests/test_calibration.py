"""The simulated Fig. 2 experiment and the shipped safe-distance table."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from oet_gym.calibration import (
    calibrate_safe_distances,
    format_table,
    main,
    plot_calibration,
)
from oet_gym.config import OETConfig, PhysicsConfig, default_bead_types
from oet_gym.safe_distance import load_shipped_table, pair_key, resolve_safe_distances

PH = PhysicsConfig()
TYPES = default_bead_types()


def escape_gap(b) -> float:
    """Gap to a lit edge at which a centred bead is lifted: λ_z·√ln(F_z,max/(W + 10 pN))."""
    fz = PH.vertical_force_ratio * PH.trap_force(b)
    return PH.vertical_force_width_um * math.sqrt(
        math.log(fz / (PH.net_weight(b) + PH.escape_force_pn))
    )


@pytest.fixture(scope="module")
def quick():
    return calibrate_safe_distances(seeds=2)


def test_escape_gaps_hand_values() -> None:
    assert [escape_gap(b) for b in TYPES] == pytest.approx([0.302, 0.917, 1.143], abs=1e-3)


def test_without_particle_matches_the_hand_computed_edge_distance(quick) -> None:
    # An empty ring of type e reaches a centred bead b when r_out,e + r_b − V-V = −g_esc(b):
    # V-V = r_e + 4 + 6 + r_b + g_esc(b), e.g. 5 + 10 + 5 + 0.302 = 20.30 µm for 10-10.
    for e, te in enumerate(TYPES):
        for b, tb in enumerate(TYPES):
            expected = PH.ring_outer_radius(te) + tb.radius_um + escape_gap(tb)
            assert quick.without_particle[e, b] == pytest.approx(expected, abs=0.08)


def test_with_particle_table_is_symmetric_and_slightly_below_the_edge_distance(quick) -> None:
    t = quick.table
    np.testing.assert_array_equal(t, t.T)
    for i, a in enumerate(TYPES):
        for j, b in enumerate(TYPES):
            # Either bead may escape (the one with the larger g_esc first); the dipole
            # repulsion pushes both back in their traps by ≤ 0.2 µm, which lets the rings
            # come that much closer.
            edge = a.radius_um + b.radius_um + PH.ring_gap_um + PH.ring_width_um
            top = edge + max(escape_gap(a), escape_gap(b))
            assert top - 0.25 < t[i, j] < top + 0.05
    assert t[0, 0] < t[0, 1] < t[0, 2] and t[1, 1] < t[1, 2] < t[2, 2]


def test_samples_and_escape_details(quick) -> None:
    for key, runs in quick.with_samples.items():
        assert len(runs) == 2
        for r in runs:
            assert r.escaped in ("held", "moving")
            assert r.escaped_type in key.split("-")
            w = PH.net_weight(next(b for b in TYPES if b.name == r.escaped_type))
            assert r.vertical_force_pn - w > PH.escape_force_pn
            assert 0.0 <= r.mv_um < 1.0
    # The larger bead lifts first (its F_z,max/(W + 10 pN) is larger).
    assert {r.escaped_type for r in quick.with_samples["ps10-ps20"]} == {"ps20"}
    assert len(quick.without_samples) == 9


def test_shipped_table_is_this_calibration_of_the_default_physics(quick) -> None:
    record = load_shipped_table()
    assert record["command"].startswith("python -m oet_gym.calibration")
    assert record["physics"] == dataclasses.asdict(PhysicsConfig())
    assert record["reduction"] == "min"
    shipped = resolve_safe_distances(OETConfig())
    # Two seeds here vs five shipped: the minimum over more seeds can only be lower.
    assert (shipped <= quick.table + 1e-9).all()
    np.testing.assert_allclose(shipped, quick.table, atol=0.08)


def test_record_round_trip(tmp_path, quick) -> None:
    path = quick.save(tmp_path / "sub" / "table.json", command="pytest")
    record = json.loads(path.read_text("utf-8"))
    assert record["command"] == "pytest"
    names = quick.type_names
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            assert record["safe_distances_um"][pair_key(a, b)] == pytest.approx(
                quick.table[i, j], abs=1e-3
            )
            assert record["without_particle_um"][a][b] == pytest.approx(
                quick.without_particle[i, j], abs=1e-3
            )
    assert len(record["samples"]["with_particle"]["ps15-ps20"]) == 2
    assert record["physics"]["escape_force_pn"] == PH.escape_force_pn
    assert "ps10" in format_table(quick)


def test_plot_is_written(tmp_path, quick) -> None:
    pytest.importorskip("matplotlib")
    path = plot_calibration(quick, tmp_path / "fig2c.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_command_line(tmp_path, capsys) -> None:
    assert main(["--out", str(tmp_path), "--seeds", "1", "--no-plot"]) == 0
    out = capsys.readouterr().out
    assert "r_s: V-V distance with particle" in out
    record = json.loads((tmp_path / "safe_distances.json").read_text("utf-8"))
    assert (
        record["command"] == f"python -m oet_gym.calibration --out {tmp_path} --seeds 1 --no-plot"
    )
    assert not (tmp_path / "safe_distances.png").exists()


def test_mean_minus_two_sigma_and_subsets_of_types() -> None:
    cfg = OETConfig(
        bead_types=TYPES[:1] + TYPES[2:], bead_counts=(1, 1), safe_distances="geometric"
    )
    res = calibrate_safe_distances(cfg, seeds=3, reduction="mean-2sd")
    assert res.type_names == ("ps10", "ps20")
    vv = [s.vv_um for s in res.with_samples["ps10-ps20"]]
    assert res.table[0, 1] == pytest.approx(np.mean(vv) - 2 * np.std(vv, ddof=1))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"seeds": 0}, "seeds"),
        ({"approach_speed_um_s": 40.0}, "approach_speed_um_s"),
        ({"coarse_speed_um_s": 0.5}, "coarse_speed_um_s"),
        ({"start_margin_um": 1.0}, "start_margin_um"),
        ({"start_margin_um": 500.0}, "start_margin_um"),
        ({"reduction": "max"}, "reduction"),
    ],
)
def test_bad_parameters_are_named(kwargs, name) -> None:
    with pytest.raises(ValueError, match=name):
        calibrate_safe_distances(**kwargs)
