"""Write the model card of a trained IHVIN-GAT run and copy its best checkpoint.

    python benchmarks/model_card.py --run runs/ihvin18 --data runs/expert18 \
        --train-command "oet train ..." --data-command "oet dataset ..." \
        --wall-s 3600 [--table2 t2.json] [--init-card earlier.json] \
        --out oet_agents/checkpoints/ihvin-gat-18.pt

The card (``--out`` with suffix ``.json``) holds: the data set's generator spec and sample
counts (from its manifest), both commands, the training wall time, the training config
and per-epoch history (from ``last.pt``), the selected epoch, the machine, and, with
``--table2``, the rows of ``benchmarks/table2.py --json``; with ``--init-card``, the
training sections of the model the run started from (``oet train --init``) as earlier
stages. The checkpoint is ``--run/best.pt`` (or with ``--checkpoint last`` the last
epoch's weights from ``last.pt``), loaded and saved again through :class:`IHVINGAT` (so it
is checked).
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import torch
from _common import machine_info

from oet_agents.dataset import load_manifest
from oet_agents.ihvin import IHVINGAT


def main() -> None:
    """Build the card and copy the checkpoint."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--run", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--train-command", required=True)
    p.add_argument("--data-command", required=True)
    p.add_argument("--wall-s", type=float, required=True, help="training wall time")
    p.add_argument("--data-wall-s", type=float, default=None, help="data generation wall time")
    p.add_argument("--table2", type=Path, default=None)
    p.add_argument("--notes", default="")
    p.add_argument(
        "--init-card",
        type=Path,
        default=None,
        help="the card of the model this run started from (--init): its training section "
        "is kept as the first stage",
    )
    p.add_argument(
        "--checkpoint",
        choices=("best", "last"),
        default="best",
        help="best: --run/best.pt (the best validation epoch, default); last: the weights "
        "of the last epoch in --run/last.pt",
    )
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()

    state = torch.load(args.run / "last.pt", map_location="cpu", weights_only=False)
    manifest = load_manifest(args.data)
    splits: dict[str, dict[str, int]] = {}
    for shard in manifest["shards"]:
        d = splits.setdefault(shard["split"], {"cases": 0, "steps": 0, "samples": 0})
        d["cases"] += shard["cases"][1] - shard["cases"][0]
        d["steps"] += shard["steps"]
        d["samples"] += shard["samples"]
    model = IHVINGAT.load(args.run / "best.pt")
    selected = {k: v for k, v in (state["best"] or {}).items() if not k.startswith("key")}
    if args.checkpoint == "last":
        model.load_state_dict(state["model"])
        selected = dict(state["history"][-1])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    model.save(args.out)
    card = {
        "model": "IHVIN-GAT (oet_agents.ihvin), the paper's multi-bead model",
        "checkpoint": args.out.name,
        "sha256": hashlib.sha256(args.out.read_bytes()).hexdigest(),
        "parameters": sum(p.numel() for p in model.parameters()),
        "model_config": model.config.to_dict(),
        "data": {
            "command": args.data_command,
            "generator": manifest["generator"],
            "splits_present": splits,
            "wall_s": args.data_wall_s,
        },
        "training": {
            "command": args.train_command,
            "config": state["config"],
            "epochs_run": state["epoch"],
            "wall_s": args.wall_s,
            "history": state["history"],
            "selected": selected,
            "checkpoint": args.checkpoint,
        },
        "machine": machine_info(),
        "evaluation": None,
        "notes": args.notes,
    }
    if args.init_card:
        earlier = json.loads(args.init_card.read_text())
        card["training"]["init"] = state["config"].get("init")
        card["training"]["stages_before"] = [
            *earlier["training"].get("stages_before", []),
            {k: v for k, v in earlier["training"].items() if k != "stages_before"},
        ]
    if args.table2:
        card["evaluation"] = json.loads(args.table2.read_text())
    args.out.with_suffix(".json").write_text(json.dumps(card, indent=2) + "\n")
    print(f"wrote {args.out} and {args.out.with_suffix('.json')}")


if __name__ == "__main__":
    main()
