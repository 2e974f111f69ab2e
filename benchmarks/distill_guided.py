"""Probe: distil the guided decoding into the argmax policy, with or without the conflict loss.

The argmax ("raw") policy loses beads because two beads that move at once come inside r_s;
the guided decoding (``GUIDED``, no expert) never does. This probe fine-tunes the shipped
model on the guided decoding's own actions, then DAgger-style on the argmax policy's states
relabelled by the guided decoding (which acts along the rollout, so its stall counters
follow it), with ``oet_agents.ihvin.train.batch_loss`` and optionally its
``conflict_weight`` (the expected joint conflicts of the model's own masked policies).
Tasks are drawn like the data set's (18 beads, kinematic backend); after training, the
argmax policies of the shipped model and of every round are rolled out on the validation
seeds (20000 on) at 13, 19 and 25 beads:

    python benchmarks/distill_guided.py --conflict-weight 50 --rounds 5 --steps 400 \
        --out runs/distill50
    python benchmarks/distill_guided.py --eval-only runs/ihvin18g/best.pt   # rollouts only
    python benchmarks/distill_guided.py --eval-only --decode sample   # the sampled policy
    python benchmarks/distill_guided.py --eval-only PT --no-shipped --decode sample \
        --options '{"let_pass": true}' --backend physics --eval-episodes 200

It is a probe, not a training command: nothing it writes ships (``oet train`` trains the
shipped model, docs/ihvin_gat.md).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch
from _common import machine_info, split_counts

_STREAM = 77  # seed-sequence key of the probe's cases (not a data set's)


def rollout(job: tuple[str | None, str, int, int, int | None]) -> tuple[list[Any], bool]:
    """One case: the scenes it visits, labelled by the guided decoding, and its success.

    ``job`` = (student checkpoint or None, teacher checkpoint, seed, case, step limit).
    With a student, the student's argmax policy drives and the teacher labels every step
    it visits; without, the teacher drives and its own actions are the labels.
    """
    import oet_gym
    from oet_agents import run_episode
    from oet_agents.dataset_generate import GenerationSpec
    from oet_agents.ihvin.policy import GUIDED, IHVINGATPolicy
    from oet_agents.ihvin.train import _case, step_scene

    student_path, teacher_path, seed, case, max_steps = job
    torch.set_num_threads(1)
    config, reset_seed = _case(GenerationSpec(), np.random.SeedSequence([seed, _STREAM, case]))
    config = {**config, "backend": "kinematic"}
    if max_steps:
        config["max_steps"] = max_steps
    teacher = IHVINGATPolicy.load(teacher_path, decode="safe", **GUIDED)
    student = IHVINGATPolicy.load(student_path) if student_path else None
    scenes: list[Any] = []

    def record(observations: Any, infos: Any, actions: Any) -> None:
        snap = next(iter(infos.values()))["snapshot"]
        active = [a for a in observations if int(snap.status[snap.index(a)]) == 0]
        if not active:
            return
        labels = teacher.act(observations, infos) if student is not None else actions
        scenes.append(step_scene(observations, snap, active, labels))

    env = oet_gym.parallel_env(config)
    teacher.reset(seed=reset_seed)
    driver = student if student is not None else teacher
    metrics = run_episode(env, driver, seed=reset_seed, on_decision=record)
    env.close()
    return scenes, bool(metrics.success)


def raw_rows(
    path: str | None,
    episodes: int,
    beads: list[int],
    options: dict[str, Any] | None = None,
    backend: str = "kinematic",
) -> list[str]:
    """The raw policy's SR and losses on the validation seeds, one line per bead count.

    ``options`` are the policy's (default: the argmax decoding).
    """
    from oet_agents.evaluation import evaluate

    lines = []
    for n in beads:
        result = evaluate(
            ("ihvin-gat", {**(options or {}), **({} if path is None else {"path": path})}),
            {"bead_counts": split_counts(n), "backend": backend},
            seeds=range(20_000, 20_000 + episodes),
            workers=2,
            progress=False,
        )
        recs = result.records
        sr = 100 * np.mean([r.success for r in recs])
        lines.append(
            f"  {n} beads: SR {sr:.1f} %, escapes {sum(r.escapes for r in recs)}, "
            f"collisions {sum(r.collisions for r in recs)}, "
            f"episodes with a loss {sum(r.escapes + r.collisions > 0 for r in recs)}, "
            f"failed without a loss (step limit) "
            f"{sum(not r.success and r.escapes + r.collisions == 0 for r in recs)}, "
            f"arrived {100 * np.mean([r.arrived / r.n_agents for r in recs]):.1f} %"
        )
    return lines


def main() -> None:
    """Parse the options, train, evaluate."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=Path, default=Path("runs/distill"))
    parser.add_argument("--teacher-cases", type=int, default=400)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--dagger-cases", type=int, default=60)
    parser.add_argument("--steps", type=int, default=300, help="Adam steps per round")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--lr", type=float, default=5e-4)
    parser.add_argument("--conflict-weight", type=float, default=0.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=40)
    parser.add_argument("--eval-only", nargs="*", metavar="PT", default=None,
                        help="only roll out the argmax policies of the shipped model and "
                        "these checkpoints")  # fmt: skip
    parser.add_argument("--decode", choices=["argmax", "sample"], default="argmax",
                        help="the raw decoding of the rollouts after training")  # fmt: skip
    parser.add_argument("--temperature", type=float, default=1.0,
                        help="with --decode sample: the softmax temperature")  # fmt: skip
    parser.add_argument("--min-prob", type=float, default=0.0,
                        help="with --decode sample: draw only among moves this likely")  # fmt: skip
    parser.add_argument("--hold-sealing", action="store_true",
                        help="hold back arrivals that wall another bead off its goals")  # fmt: skip
    parser.add_argument("--make-way", type=int, default=0, metavar="STEPS",
                        help="with --hold-sealing: a held bead makes way for the bead it "
                        "would cut off, for up to STEPS steps")  # fmt: skip
    parser.add_argument("--workspace-paths", action="store_true",
                        help="path features over the workspace's static map")  # fmt: skip
    parser.add_argument("--options", type=json.loads, default={}, metavar="JSON",
                        help="more policy options for the rollouts after training, over "
                        'the flags (\'{"let_pass": true, "unblock": 40}\')')  # fmt: skip
    parser.add_argument("--backend", choices=["kinematic", "physics"], default="kinematic",
                        help="the backend of the rollouts after training")  # fmt: skip
    parser.add_argument("--eval-beads", default="13,19,25",
                        help="bead counts of the rollouts, comma-separated")  # fmt: skip
    parser.add_argument("--no-shipped", action="store_true",
                        help="with --eval-only: not the shipped model")  # fmt: skip
    args = parser.parse_args()
    beads = [int(b) for b in args.eval_beads.split(",")]
    options = {"decode": args.decode}
    if args.decode == "sample":
        options["temperature"] = args.temperature
        if args.min_prob > 0:
            options["min_prob"] = args.min_prob
    if args.hold_sealing:
        options["hold_sealing"] = True
    if args.make_way:
        options["make_way"] = args.make_way
    if args.workspace_paths:
        options["workspace_paths"] = True
    if not isinstance(args.options, dict):
        parser.error(f"--options must be a JSON object, got {args.options!r}")
    options.update(args.options)
    if args.eval_only is not None:
        evaluate_models(
            args.eval_only, args.eval_episodes, options, beads, not args.no_shipped, args.backend
        )
        return

    from oet_agents.ihvin.model import IHVINGAT
    from oet_agents.ihvin.policy import shipped_checkpoint
    from oet_agents.ihvin.train import augment_scene, batch_loss

    m = machine_info()
    print(f"machine: {m['cpu']}, {m['nproc']} CPUs, {m['date']}; {vars(args)}", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    teacher = str(shipped_checkpoint())
    model = IHVINGAT.load(teacher)
    optimizer = torch.optim.Adam(model.parameters(), lr=args.lr)
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    saved: list[str] = []
    with ProcessPoolExecutor(2) as pool:
        jobs = [(None, teacher, args.seed, i, None) for i in range(args.teacher_cases)]
        scenes: list[Any] = []
        for new, _ in pool.map(rollout, jobs):
            scenes += new
        print(f"teacher rollouts: {len(scenes)} scenes, {time.perf_counter() - t0:.0f} s")
        case = args.teacher_cases
        for rnd in range(args.rounds):
            torch.set_num_threads(2)
            model.train()
            total = count = 0.0
            for _ in range(args.steps):
                idx = rng.integers(len(scenes), size=args.batch_size)
                sym = rng.integers(8, size=args.batch_size)
                batch = [augment_scene(scenes[i], int(g)) for i, g in zip(idx, sym, strict=True)]
                loss, n = batch_loss(model, batch, conflict_weight=args.conflict_weight)
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                total, count = total + float(loss.detach()) * n, count + n
            model.eval()
            path = str(args.out / f"round{rnd}.pt")
            model.save(path)
            saved.append(path)
            jobs = [(path, teacher, args.seed, case + i, 100) for i in range(args.dagger_cases)]
            case += args.dagger_cases
            wins = 0
            for new, ok in pool.map(rollout, jobs):
                scenes += new
                wins += ok
            print(
                f"round {rnd}: loss {total / count:.4f}, argmax SR on its {args.dagger_cases} "
                f"rollouts {wins / args.dagger_cases:.2f}, {len(scenes)} scenes, "
                f"{time.perf_counter() - t0:.0f} s",
                flush=True,
            )
    evaluate_models(saved[-1:], args.eval_episodes, options, backend=args.backend)


def evaluate_models(
    paths: list[str],
    episodes: int,
    options: dict[str, Any],
    beads: list[int] | None = None,
    shipped: bool = True,
    backend: str = "kinematic",
) -> None:
    """Print :func:`raw_rows` for the shipped model (unless not ``shipped``) and ``paths``."""
    print(f"raw policy {options}, {backend} backend, validation seeds "
          f"20000..{20_000 + episodes - 1}:")  # fmt: skip
    models = [("shipped", None)] if shipped else []
    for label, path in [*models, *((p, p) for p in paths)]:
        print(label)
        for line in raw_rows(path, episodes, beads or [13, 19, 25], options, backend):
            print(line, flush=True)


if __name__ == "__main__":
    main()
