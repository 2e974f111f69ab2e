"""The paper's Fig. 7 ablations: (a-c) single-target VIN / HVIN / IHVIN, (e-g) multi-bead
IHVIN-GAT against Model 2 (IHVIN-GAT without edge weights) and Model 3 (HVIN-GAT without
edge weights).

Each model is an ``oet train`` run folder (``best.pt`` for the evaluation, ``last.pt`` for
its per-epoch history). For each it prints

* the training curves: per epoch the validation accuracy (the paper's AR on the validation
  split) and the validation rollout success (Fig. 7a-b plot them against the epoch: "HVIN
  and IHVIN ... have faster convergence velocity than VIN at equivalent iteration counts");
* AR, SR and PI on held-out seeds (``oet_agents.evaluate`` with the CBS expert as the
  reference, as in ``table2.py``), for the single-target task and, for the multi-bead
  models, for every bead count of ``--beads``.

    python benchmarks/fig7.py --single vin=runs/single-vin hvin=runs/single-hvin \\
        ihvin=runs/single-ihvin --multi ihvin-gat=runs/m6-full ... --beads 4,6,8 \\
        --episodes 50 --plot docs/img/fig7.png --json runs/fig7.json

The tasks: ``--single-task`` and ``--multi-task`` (JSON env configs; the bead counts of the
multi-bead task come from ``--beads``, split over the three types as evenly as possible).
Seeds ``--seed0 ..`` are held out from the data sets (whose cases use 63-bit
``SeedSequence`` seeds). One torch thread per process.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
from _common import machine_info, metric_row, split_counts

from oet_agents import evaluate

SINGLE_TASK = {
    "bead_counts": [0, 0, 1],
    "backend": "kinematic",
    "disturbances": {"impurity_count": 15},
}
MULTI_TASK = {"backend": "kinematic", "grid_shape": [16, 16], "max_steps": 100}


def _runs(specs: list[str]) -> list[tuple[str, Path]]:
    out = []
    for spec in specs:
        label, sep, folder = spec.partition("=")
        if not sep or not folder:
            raise SystemExit(f"fig7.py: expected LABEL=RUN_DIR, got {spec!r}")
        path = Path(folder)
        if not (path / "best.pt").is_file():
            raise SystemExit(f"fig7.py: {path / 'best.pt'} does not exist (an oet train --out?)")
        out.append((label, path))
    return out


def history(run: Path) -> list[dict[str, Any]]:
    """The per-epoch records of a run (``last.pt``), [] if it has none."""
    import torch

    last = run / "last.pt"
    if not last.is_file():
        return []
    state = torch.load(last, map_location="cpu", weights_only=False)
    return [
        {k: v for k, v in rec.items() if isinstance(v, int | float)} for rec in state["history"]
    ]


def run_cell(label: str, run: Path, config: dict[str, Any], args: argparse.Namespace) -> dict:
    """AR, SR, PI of one model on one task."""
    policy = ("ihvin-gat", {"path": str(run / "best.pt"), **args.policy_options})
    seeds = list(range(args.seed0, args.seed0 + args.episodes))
    t0 = time.perf_counter()
    result = evaluate(
        policy, config, seeds=seeds, expert=args.expert, workers=args.workers, progress=False
    )
    return {
        "model": label,
        "counts": list(config["bead_counts"]),
        "beads": int(sum(config["bead_counts"])),
        "episodes": len(seeds),
        **metric_row(result),
        "wall_s": time.perf_counter() - t0,
    }


def _pct(x: float | None) -> str:
    return "–" if x is None or np.isnan(x) else f"{100 * x:.1f}"


def _print_row(kind: str, row: dict) -> None:
    print(
        f"{kind:7s} {row['model']:22s} {row['beads']:5d} {_pct(row['AR']):>6s} "
        f"{_pct(row['SR']):>6s} {_pct(row['PI']):>6s} {row['escapes']:4d} "
        f"{row['collisions']:5d} {_pct(row['expert_SR']):>9s} {row['wall_s']:7.0f}",
        flush=True,
    )


def plot(out: dict, path: Path) -> None:
    """Fig. 7(a-c) curves and bars of the single-target models, (e-g) against bead count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(12, 6.6))
    # Without single-target runs the top row shows the multi-bead training curves.
    curves = out["single_history"] or out.get("multi_history", {})
    for label, hist in curves.items():
        epochs = [r["epoch"] for r in hist]
        axes[0, 0].plot(epochs, [100 * r["val_accuracy"] for r in hist], marker="o", label=label)
        axes[0, 1].plot(epochs, [100 * r["val_success"] for r in hist], marker="o", label=label)
        if not out["single_history"]:
            axes[0, 2].plot(epochs, [r["val_loss"] for r in hist], marker="o", label=label)
    axes[0, 0].set(xlabel="epoch", ylabel="validation AR %", title="(a) accuracy rate")
    axes[0, 1].set(xlabel="epoch", ylabel="validation SR %", title="(b) success rate")
    singles = out["single"]
    if singles:
        axes[0, 2].bar([r["model"] for r in singles], [100 * (r["PI"] or 0) for r in singles])
        axes[0, 2].set(ylabel="PI % (held-out seeds)", title="(c) path increase")
    else:
        axes[0, 2].set(xlabel="epoch", ylabel="validation loss", title="validation loss")
    for metric, ax, name in zip(("AR", "SR", "PI"), axes[1], "efg", strict=True):
        for label in dict.fromkeys(r["model"] for r in out["multi"]):
            sel = [r for r in out["multi"] if r["model"] == label]
            ys = [np.nan if r[metric] is None else 100 * r[metric] for r in sel]
            ax.plot([r["beads"] for r in sel], ys, marker="o", label=label)
        ax.set(xlabel="beads", ylabel=f"{metric} %", title=f"({name}) {metric}")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    """Run the ablations and print them."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--single", nargs="*", default=[], metavar="LABEL=RUN_DIR")
    parser.add_argument("--multi", nargs="*", default=[], metavar="LABEL=RUN_DIR")
    parser.add_argument("--single-task", type=json.loads, default=SINGLE_TASK, metavar="JSON")
    parser.add_argument("--multi-task", type=json.loads, default=MULTI_TASK, metavar="JSON")
    parser.add_argument("--beads", default="4,6,8", help="bead counts of the multi-bead rows")
    parser.add_argument("--episodes", type=int, default=50, help="seeds per row")
    parser.add_argument(
        "--policy-options",
        type=json.loads,
        default={},
        metavar="JSON",
        help='make_ihvin_gat options of every row, e.g. \'{"decode": "safe"}\' '
        "(default: the raw argmax policy)",
    )
    parser.add_argument("--seed0", type=int, default=20_000, help="first seed")
    parser.add_argument("--expert", default="cbs")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--plot", type=Path, default=None)
    args = parser.parse_args()
    singles, multis = _runs(args.single), _runs(args.multi)
    m = machine_info()
    print(f"machine: {m['cpu']}, {m['nproc']} CPUs, Python {m['python']}, {m['date']}")
    print(f"seeds {args.seed0}..{args.seed0 + args.episodes - 1}, expert {args.expert}")
    print(f"single-target task {json.dumps(args.single_task)}")
    print(f"multi-bead task {json.dumps(args.multi_task)}, beads {args.beads}")
    print(f"policy options {json.dumps(args.policy_options)}")

    out: dict[str, Any] = {
        "machine": m,
        "policy_options": args.policy_options,
        "single_history": {},
        "multi_history": {},
        "single": [],
        "multi": [],
    }
    for label, run in singles + multis:
        hist = history(run)
        if (label, run) in singles:
            out["single_history"][label] = hist
        else:
            out["multi_history"][label] = hist
        print(f"training curve of {label} ({run}): epoch, val AR %, val SR %")
        for r in hist:
            print(f"  {r['epoch']:3d} {_pct(r.get('val_accuracy')):>6s} "
                  f"{_pct(r.get('val_success')):>6s}")  # fmt: skip

    header = (
        f"{'task':7s} {'model':22s} {'beads':>5s} {'AR %':>6s} {'SR %':>6s} {'PI %':>6s} "
        f"{'esc.':>4s} {'coll.':>5s} {'expert SR':>9s} {'wall s':>7s}"
    )
    print(header)
    for label, run in singles:
        row = run_cell(label, run, dict(args.single_task), args)
        out["single"].append(row)
        _print_row("single", row)
    for n in [int(b) for b in args.beads.split(",") if b]:
        for label, run in multis:
            config = {**args.multi_task, "bead_counts": list(split_counts(n))}
            row = run_cell(label, run, config, args)
            out["multi"].append(row)
            _print_row("multi", row)
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))
    if args.plot:
        plot(out, args.plot)
        print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
