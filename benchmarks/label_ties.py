"""How a model's greedy moves relate to the expert's on the validation split.

For each model and the first ``--scenes`` validation scenes of a data set, prints the share
of beads whose most likely move (no action mask) is the expert's, the share whose move
differs but leaves the same Chebyshev distance to the goal, and the share whose move is a
safe tie of the expert's (in the target set of ``oet_agents.ihvin.train.scene_targets``
but not the expert's own move); then, with the policy's action mask as the greedy policy
plays, the shares of the expert's move, of the target set and of the unsafe moves (those
inside r_s of another bead's expert move).

    python benchmarks/label_ties.py --data runs/expert18 --scenes 1500 \\
        runs/ihvin18c/best.pt [more models ...]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch
from _common import machine_info

from oet_agents.ihvin import IHVINGAT
from oet_agents.ihvin.train import (
    IGNORE,
    collate,
    collate_targets,
    load_scenes,
    validation_metrics,
)
from oet_gym.actions import ACTION_DELTAS


@torch.no_grad()
def tie_shares(model: IHVINGAT, scenes: list, batch_size: int = 32) -> dict[str, float]:
    """Shares of beads (unmasked argmax) equal to, Chebyshev-tied with, or a safe tie of
    the expert's move."""
    model.eval()
    deltas = torch.tensor(ACTION_DELTAS, dtype=torch.float32)
    n = same = cheb = tie = 0
    for lo in range(0, len(scenes), batch_size):
        batch = scenes[lo : lo + batch_size]
        inputs, labels = collate(batch)
        allowed, _, _ = collate_targets(batch, labels.shape[1])
        pred = model(**inputs).argmax(dim=-1)
        real = labels != IGNORE
        maps = inputs["maps"][:, :, 1]  # goal channel
        h, w = maps.shape[-2:]
        flat = maps.flatten(2).argmax(dim=-1)
        offset = torch.stack([flat // w - h // 2, flat % w - w // 2], dim=-1).float()
        left = (offset[..., None, :] - deltas).abs().amax(dim=-1)  # (B, N, 9)
        lab = labels.clamp(min=0)
        hit = pred == labels
        equal_left = (
            left.gather(-1, pred[..., None])[..., 0] == left.gather(-1, lab[..., None])[..., 0]
        )
        in_set = allowed.gather(-1, pred[..., None])[..., 0]
        n += int(real.sum())
        same += int((hit & real).sum())
        cheb += int((~hit & equal_left & real).sum())
        tie += int((~hit & in_set & real).sum())
    return {"expert": same / n, "same_chebyshev": cheb / n, "safe_tie": tie / n, "beads": n}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("models", nargs="+", help="IHVIN-GAT model files (best.pt)")
    parser.add_argument("--data", required=True, help="expert data set folder")
    parser.add_argument("--scenes", type=int, default=1500, help="validation scenes used")
    args = parser.parse_args()
    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    info = machine_info()
    print(f"machine: {info['cpu']}, {info['nproc']} CPUs, {info['date']}")
    scenes = load_scenes(args.data, "val", limit=args.scenes)
    print(f"{args.data}: first {len(scenes)} validation scenes")
    print(f"{'model':34s} {'beads':>6s} {'=exp.':>6s} {'cheb.':>6s} {'tie':>6s} "
          f"{'|mask: =exp.':>12s} {'in S':>6s} {'unsafe':>7s}")  # fmt: skip
    for path in args.models:
        model = IHVINGAT.load(path)
        t = tie_shares(model, scenes)
        v = validation_metrics(model, scenes, 32)
        print(
            f"{path:34s} {t['beads']:6d} {100 * t['expert']:5.1f}% "
            f"{100 * t['same_chebyshev']:5.1f}% {100 * t['safe_tie']:5.1f}% "
            f"{100 * v['masked_accuracy']:11.1f}% {100 * v['set_accuracy']:5.1f}% "
            f"{100 * v['unsafe_rate']:6.2f}%"
        )


if __name__ == "__main__":
    main()
