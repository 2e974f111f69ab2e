"""Probe: how often the model's most likely move follows a shortest path, by detour length.

Rolls a policy out (default: the shipped sampled checkpoint with ``decode="sample"``) on the
validation seeds 20000.. (kinematic backend) and, at every step and for every active
bead, compares the model's most likely allowed move with the first moves of the bead's
shortest static paths (around the static obstacles and the arrived beads, other active
beads ignored: :func:`oet_agents.ihvin.decode.path_prior` without yielding). The bead-steps
are grouped by the *detour*: that path's cost minus the obstacle-free octile distance
(cells, √2 per diagonal), in bins of 2 cells. Where the model plans well, the share
stays high as the detour grows.

    python benchmarks/detour_agreement.py --beads 25 --episodes 8
    python benchmarks/detour_agreement.py --model runs/vi16c80/final.pt
    python benchmarks/detour_agreement.py --vi-iterations 8,8,16   # the same weights,
        # more value-iteration steps at the finest level (no training)

It is a probe, not a metric of the paper.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch
from _common import machine_info, split_counts


def with_iterations(path: str, iterations: tuple[int, int, int], out_dir: Path) -> str:
    """A copy of checkpoint ``path`` whose config runs ``iterations`` value-iteration steps."""
    import dataclasses

    from oet_agents.ihvin import IHVINGAT

    config = dataclasses.replace(IHVINGAT.load(path).config, vi_iterations=iterations)
    # the steps share their weights, so the checkpoint loads into the other config
    out = out_dir / "model.pt"
    IHVINGAT.load(path, config=config, free_fields=("vi_iterations",)).save(out)
    return str(out)


def agreement(path: str, beads: int, episodes: int, decode: str) -> dict[int, list[int]]:
    """``{bin: [bead-steps, of them on a shortest path]}`` over ``episodes`` rollouts."""
    import oet_gym
    from oet_agents.ihvin.decode import free_cells, path_prior
    from oet_agents.ihvin.inputs import inputs_from_env
    from oet_agents.ihvin.policy import IHVINGATPolicy

    policy = IHVINGATPolicy.load(path, decode=decode)
    env = oet_gym.parallel_env({"bead_counts": split_counts(beads), "backend": "kinematic"})
    bins: dict[int, list[int]] = {}
    free_cache: dict = {}
    graphs: dict = {}
    for k in range(episodes):
        observations, infos = env.reset(seed=20_000 + k)
        policy.reset(seed=20_000 + k)
        while observations:
            snap = next(iter(infos.values()))["snapshot"]
            active = [a for a in observations if int(snap.status[snap.index(a)]) == 0]
            if active:
                inputs = inputs_from_env({a: observations[a] for a in active}, infos)
                with torch.inference_mode():
                    logits = policy.model(**inputs)[0].numpy().astype(np.float64)
                mask = np.stack([np.asarray(infos[a]["action_mask"], bool) for a in active])
                mask[:, 0] = True
                logits = np.where(mask, logits, -np.inf)
                gate = np.where(mask, 0.0, -np.inf)
                free = free_cells(snap, free_cache)
                scores = path_prior(snap, active, gate, free, graphs=graphs)
                for j, agent in enumerate(active):
                    if not np.isfinite(scores[j]).any():
                        continue  # goal out of reach
                    best = scores[j].max()
                    i = snap.index(agent)
                    d = np.abs(snap.cells[i] - snap.goals[i]).astype(float)
                    octile = d.max() + (np.sqrt(2.0) - 1.0) * d.min()
                    detour = max(-best - octile, 0.0)
                    b = min(int(detour // 2) * 2, 12)
                    row = bins.setdefault(b, [0, 0])
                    row[0] += 1
                    row[1] += bool(np.isclose(scores[j, int(np.argmax(logits[j]))], best))
            actions = policy.act(observations, infos)
            observations, _, terms, truncs, infos = env.step(actions)
            observations = {a: o for a, o in observations.items() if not (terms[a] or truncs[a])}
    env.close()
    return bins


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--model", default=None, help="checkpoint (default: the shipped "
                        "sampled one)")  # fmt: skip
    parser.add_argument("--decode", choices=["argmax", "sample"], default="sample")
    parser.add_argument("--beads", type=int, default=25)
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--vi-iterations", default=None, metavar="C,M,F",
                        help="run the checkpoint with these value-iteration steps per level, "
                        "coarse to fine")  # fmt: skip
    args = parser.parse_args()
    torch.set_num_threads(1)
    from oet_agents.ihvin.policy import SHIPPED_SAMPLED, shipped_checkpoint

    path = args.model or str(shipped_checkpoint(SHIPPED_SAMPLED))
    with tempfile.TemporaryDirectory() as tmp:
        if args.vi_iterations:
            its = tuple(int(x) for x in args.vi_iterations.split(","))
            if len(its) != 3:
                parser.error(f"--vi-iterations needs three counts, got {args.vi_iterations!r}")
            path = with_iterations(path, its, Path(tmp))  # type: ignore[arg-type]
        bins = agreement(path, args.beads, args.episodes, args.decode)
    m = machine_info()
    print(f"{args.model or 'shipped sampled'} ({args.vi_iterations or 'its own iterations'}), "
          f"decode {args.decode}, {args.beads} beads, validation seeds 20000.."
          f"{20_000 + args.episodes - 1}; {m['cpu']}")  # fmt: skip
    for b in sorted(bins):
        n, ok = bins[b]
        label = f"{b}-{b + 2}" if b < 12 else ">= 12"
        print(f"  detour {label:>6s} cells: {n:5d} bead-steps, most likely move on a "
              f"shortest path {100 * ok / n:5.1f} %")  # fmt: skip


if __name__ == "__main__":
    main()
