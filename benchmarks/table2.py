"""The paper's Table II: IHVIN-GAT trained on 18 beads, evaluated on 13, 15, ..., 25 beads.

For every bead count ``n`` (split over the three types as evenly as possible) the policy
plays ``--episodes`` held-out seeds (``--seed0 .. --seed0 + N - 1``; the data set's cases use
63-bit seeds drawn from ``SeedSequence``, so these never coincide) of the default task on
the chosen backend, with the CBS expert rolled out on the same seeds for PI and asked at
every step of the policy's rollout for AR (``oet_agents.evaluate``). Each row is run four
times: the raw policy (every bead its most likely allowed move, the paper's "without the
safety check"), the same logits with the safe decoding and stall rule of
``IHVINGATPolicy(decode="safe")`` (no expert; the share of moves that differ from the
argmax is printed), the guided safe decoding (``make_policy("ihvin-gat-guided")``: the
logits plus a static shortest-path prior with yielding, no expert), and the policy behind
the Algorithm 1 shield (unsafe actions replaced by the expert's; the share of replaced
actions is printed). A fifth row, "sampled", is the raw policy made stochastic (every bead
draws its move from its masked softmax, ``decode="sample"``) with the second shipped
checkpoint (``--sampled-model``, default ``make_policy("ihvin-gat-sampled")``'s: trained
with the joint-conflict loss for that decoding). A sixth, "sampled-shield", is that sampled
policy behind the shield (its beads stalled for 10 steps handed to the expert, as in the
"shield" row; the beads handed over per episode are printed). Each mode is a row of
:data:`MODES`.

    python benchmarks/table2.py [--model PATH] [--episodes 20] [--beads 13,15,...,25]
        [--backend physics] [--workers 2] [--no-raw] [--no-safe] [--no-guided] [--no-shield]
        [--no-sampled] [--no-sampled-shield] [--sampled-model PATH]
        [--guided-options JSON] [--sampled-options JSON]
        [--json out.json] [--plot docs/img/table2.png] [--models LABEL=PATH ...]

``--models`` evaluates further checkpoints (the ablations of Fig. 7e-g: ``oet train --model
'{"variant": "ihvin-gat-noweights"}'`` and ``hvin-gat-noweights``; with ``--beads 1`` the
single-target ones of Fig. 7a-c) raw, next to ``--model``. The script also prints the
policy's decision time: the median of ``policy.act`` per step in the 25-bead rows, the
model's forward pass on 25 and 100 synthetic beads with 1 and 2 torch threads, and
``policy.act`` with 2 threads on real 25-bead states while all 25 beads are active. The
evaluation runs one torch thread per process (``OMP_NUM_THREADS=1`` unless set).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

# One torch thread per process (set before torch loads; the spawned workers inherit it):
# two workers with two threads each would fight over the two cores.
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
from _common import machine_info, metric_row, split_counts

from oet_agents import evaluate
from oet_agents.ihvin.policy import (
    GUIDED,
    SAMPLED,
    SAMPLED_SHIELDED,
    SHIPPED_SAMPLED,
    shipped_checkpoint,
)

PAPER = {  # Table II of the paper: AR, SR, PI in %
    13: (97.2, 94.7, 1.08),
    15: (95.9, 93.5, 1.23),
    17: (94.2, 92.9, 1.47),
    19: (92.7, 89.6, 1.73),
    21: (90.1, 87.8, 2.01),
    23: (87.1, 83.1, 2.43),
    25: (84.3, 80.9, 2.96),
}


def _quartiles(q: Any) -> str:
    """The PI quartiles (25th / median / 75th percentile) in %, or a dash."""
    return "–" if q is None else "/".join(f"{100 * v:.1f}" for v in q)


def _handed(row: dict) -> str:
    """Beads the shield handed to the expert, per episode, or a dash (no shield)."""
    h = row.get("handed_over_per_episode")
    return "–" if h is None else f"{h:.1f}"


def _pct(x: float | None) -> str:
    return "–" if x is None or np.isnan(x) else f"{100 * x:.1f}"


#: Policy options of each mode (``make_ihvin_gat``); "shield" adds the Algorithm 1 shield.
MODES: dict[str, dict[str, Any]] = {
    "raw": {"decode": "argmax"},
    "safe": {"decode": "safe"},
    "guided": {"decode": "safe", **GUIDED},
    "shield": {"decode": "argmax", "shield": True},
    "sampled": dict(SAMPLED),
    "sampled-shield": {**SAMPLED_SHIELDED, "shield": True},
}


def run_row(label: str, path: str, n: int, mode: str, args: argparse.Namespace) -> dict:
    """Evaluate one (model, bead count, mode) cell."""
    config: dict[str, Any] = {"bead_counts": split_counts(n), "backend": args.backend}
    options = {"shield": False, **MODES[mode]}
    kwargs = {"path": path, "expert": args.expert, **options}
    shield, decode = options["shield"], options["decode"]
    policy = ("ihvin-gat", kwargs)
    seeds = list(range(args.seed0, args.seed0 + args.episodes))
    t0 = time.perf_counter()
    result = evaluate(
        policy, config, seeds=seeds, expert=args.expert, workers=args.workers, progress=False
    )
    wall = time.perf_counter() - t0
    s = result.summary
    replaced = total = handed = 0.0
    for r in result.records:
        if r.policy_stats:
            replaced += r.policy_stats["actions_replaced"]
            total += r.policy_stats["actions_total"]
            handed += r.policy_stats.get("beads_handed_over", 0.0)
    return {
        "model": label,
        "beads": n,
        "counts": split_counts(n),
        "shield": shield,
        "decode": decode,
        "mode": mode,
        "options": {k: v for k, v in options.items() if k != "shield"},
        "episodes": len(seeds),
        **metric_row(result),
        "shield_rate": replaced / total if total else None,
        "handed_over_per_episode": handed / len(seeds) if shield else None,
        "decision_median_ms": s.decision_time_median_ms,
        "decision_p95_ms": s.decision_time_p95_ms,
        "wall_s": wall,
    }


def forward_times(
    path: str,
    counts: tuple[int, ...] = (25, 100),
    threads: int = 2,
    repeats: int = 15,
    sampled: str | None = None,
) -> dict:
    """Forward time (ms, best and median of ``repeats``) on synthetic scenes, per bead count.

    The modes run alternately, call by call, so all see the same machine load: ``"eager"``
    (plain PyTorch, ``threads`` intra-op threads), ``"jit-1"`` (the per-bead branches as
    frozen TorchScript graphs, :meth:`IHVINGAT.compile_for_inference`, all beads on the
    calling thread; a compiled pass always runs with one intra-op thread) and ``"jit"``
    (the same graphs with the beads split over the ``threads`` threads, one
    single-threaded chunk each: what :class:`IHVINGATPolicy` runs). With ``sampled`` (a
    checkpoint), ``"jit-sampled"`` is that checkpoint run as ``"jit"`` (the sampled
    policy's model, which has the static map).
    """
    import torch

    import oet_agents.ihvin.model as ihvin_model
    from oet_agents.ihvin import IHVINGAT

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    eager = IHVINGAT.load(path).eval()
    jit = IHVINGAT.load(path)
    jit.compile_for_inference()
    split = ihvin_model.MIN_BEADS_PER_THREAD
    modes = [("eager", eager, split), ("jit-1", jit, 1 << 30), ("jit", jit, split)]
    if sampled is not None:
        other = IHVINGAT.load(sampled)
        other.compile_for_inference()
        modes.append(("jit-sampled", other, split))
    h, w = eager.config.grid_shape
    gen = torch.Generator().manual_seed(0)
    out: dict = {}
    for n in counts:
        inputs = {
            "maps": (torch.rand(1, n, 3, h, w, generator=gen) > 0.8).float(),
            "positions": torch.rand(1, n, 2, generator=gen) * h,
            "types": torch.randint(0, eager.config.n_types, (1, n), generator=gen),
            "safe_distances": torch.full((eager.config.n_types,) * 2, 3.0),
            "goals": torch.randint(0, h, (1, n, 2), generator=gen).float(),  # path features
        }
        times: dict[str, list[float]] = {name: [] for name, _, _ in modes}
        with torch.inference_mode():
            for i in range(repeats + 3):
                for name, model, min_beads in modes:
                    ihvin_model.MIN_BEADS_PER_THREAD = min_beads
                    t = time.perf_counter()
                    model(**inputs)
                    if i >= 3:
                        times[name].append(1000 * (time.perf_counter() - t))
        ihvin_model.MIN_BEADS_PER_THREAD = split
        out[n] = {
            name: {"best_ms": min(ts), "median_ms": float(np.median(ts))}
            for name, ts in times.items()
        }
    torch.set_num_threads(before)
    return out


def act_times(
    path: str,
    n: int = 25,
    seeds: int = 20,
    steps: int = 6,
    threads: int = 2,
    seed0: int = 10_000,
    modes: tuple[str, ...] = ("raw", "safe", "guided", "guided-inline"),
    sampled: str | None = None,
) -> list[dict]:
    """``IHVINGATPolicy.act`` time (ms) on real task states with all ``n`` beads active.

    The whole decision of a step as the env runs it (inputs from the observations, the
    compiled forward pass, the action mask, the decoding), on the first ``steps`` steps of
    ``seeds`` episodes of the default task (kinematic backend, which only changes how the
    beads move between the timed calls). One policy per mode (of :data:`MODES`,
    unshielded; ``"guided-inline"`` is ``"guided"`` with its path prior computed after the
    model on the calling thread, ``prior_thread=False``), called alternately on the same
    states (so all see the same machine load) and reset at every episode, as an
    evaluation does; three warm-up calls on the first state first. The env steps with the
    actions of the ``"safe"`` mode (the first mode's without it), which keep the beads
    apart, its arrivals held back (STOP), so that all ``n`` beads stay active. Per mode
    two figures: ``"warm"``, the steps after the first, and ``"first"``, each episode's
    first step, where the decodings that plan on the static map build their move graphs
    and distance fields for the episode (they rebuild them only when a bead arrives).
    With ``sampled`` (a checkpoint), a ``"sampled"`` mode runs it with ``decode="sample"``
    as well.
    """
    import torch

    import oet_gym
    from oet_agents.ihvin.decode import _arrives
    from oet_agents.ihvin.policy import IHVINGATPolicy

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    options = {**MODES, "guided-inline": {**MODES["guided"], "prior_thread": False}}
    policies = [IHVINGATPolicy.load(path, **options[mode]) for mode in modes]
    if sampled is not None:
        modes = (*modes, "sampled")
        policies.append(IHVINGATPolicy.load(sampled, **MODES["sampled"]))
    env = oet_gym.parallel_env({"bead_counts": split_counts(n), "backend": "kinematic"})
    driver = modes.index("safe") if "safe" in modes else 0
    times: dict[str, list[list[float]]] = {"first": [[] for _ in modes],
                                           "warm": [[] for _ in modes]}  # fmt: skip
    for k in range(seeds):
        observations, infos = env.reset(seed=seed0 + k)
        if k == 0:  # warm-up: builds the compiled graphs, which TorchScript's
            for _ in range(3):  # profiling executor then optimises over the next calls
                for policy in policies:
                    policy.act(observations, infos)
        for policy in policies:
            policy.reset(seed=seed0 + k)
        for step in range(steps):
            snap = next(iter(infos.values()))["snapshot"]
            if len(observations) < n or (snap.status != 0).any():
                break
            actions = []
            for policy, ts in zip(policies, times["first" if step == 0 else "warm"],
                                  strict=True):  # fmt: skip
                t = time.perf_counter()
                actions.append(policy.act(observations, infos))
                ts.append(1000 * (time.perf_counter() - t))
            # the driver's moves, arrivals held back
            drive = {a: 0 if _arrives(snap, a, v) else v for a, v in actions[driver].items()}
            observations, _, _, _, infos = env.step(drive)
    env.close()
    torch.set_num_threads(before)
    return [
        {
            "beads": n,
            "mode": mode,
            "steps": kind,
            "calls": len(ts),
            "best_ms": min(ts),
            "median_ms": float(np.median(ts)),
            "p90_ms": float(np.percentile(ts, 90)),
        }
        for kind in ("warm", "first")
        for mode, ts in zip(modes, times[kind], strict=True)
    ]


def plot(rows: list[dict], path: Path) -> None:
    """SR, AR and PI against the bead count, one line per (model, decoding, shield)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))

    def mode_of(r: dict) -> str:  # rows written before the "mode" key: from their options
        return str(r.get("mode") or ("shield" if r["shield"] else
                                     "safe" if r.get("decode") == "safe" else "raw"))  # fmt: skip

    names = {"raw": "", "safe": " safe decoding", "guided": " guided decoding",
             "shield": " + shield", "sampled": " sampled (conflict-trained)",
             "sampled-shield": " sampled + shield"}  # fmt: skip
    keys = sorted({(r["model"], mode_of(r)) for r in rows})
    for metric, ax, scale in zip(("AR", "SR", "PI"), axes, (100, 100, 100), strict=True):
        beads = sorted(PAPER)
        paper = [PAPER[b][("AR", "SR", "PI").index(metric)] for b in beads]
        ax.plot(beads, paper, "k--", marker="o", label="paper (Table II)")
        for model, mode in keys:
            sel = [r for r in rows if (r["model"], mode_of(r)) == (model, mode)]
            xs = [r["beads"] for r in sel]
            ys = [np.nan if r[metric] is None else scale * r[metric] for r in sel]
            ax.plot(xs, ys, marker="s", label=model + names.get(mode, " " + mode))
        ax.set_xlabel("beads")
        ax.set_ylabel(f"{metric} (%)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def main() -> None:
    """Run the table and print it."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--model", default=None, help="checkpoint (default: the shipped one)")
    parser.add_argument("--episodes", type=int, default=20, help="seeds per row")
    parser.add_argument("--seed0", type=int, default=10_000, help="first seed")
    parser.add_argument("--beads", default="13,15,17,19,21,23,25")
    parser.add_argument("--backend", default="physics", choices=["physics", "kinematic"])
    parser.add_argument("--expert", default="cbs")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-raw", action="store_true", help="skip the raw (argmax) rows")
    parser.add_argument("--no-safe", action="store_true", help="skip the safe-decoding rows")
    parser.add_argument(
        "--no-guided", action="store_true", help="skip the guided safe-decoding rows"
    )
    parser.add_argument("--no-shield", action="store_true", help="skip the shielded rows")
    parser.add_argument("--no-sampled", action="store_true", help="skip the sampled rows")
    parser.add_argument("--no-sampled-shield", action="store_true",
                        help="skip the sampled rows behind the shield")  # fmt: skip
    parser.add_argument("--sampled-model", default=None,
                        help="checkpoint of the sampled rows (default: the shipped "
                        "conflict-trained one, ihvin-gat-18-sampled.pt)")  # fmt: skip
    for mode in ("guided", "sampled"):
        parser.add_argument(
            f"--{mode}-options",
            type=json.loads,
            default={},
            metavar="JSON",
            help=f"policy options added to the {mode} mode's, e.g. "
            + ("'{\"stall_noise\": 0.5}'" if mode == "guided" else "'{\"min_prob\": 0.02}'"),
        )
    parser.add_argument("--models", nargs="*", default=[], metavar="LABEL=PATH")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--plot", type=Path, default=None)
    parser.add_argument("--timing-only", action="store_true", help="only the forward times")
    args = parser.parse_args()
    for mode in ("guided", "sampled"):
        extra = getattr(args, f"{mode}_options")
        if not isinstance(extra, dict):
            parser.error(f"--{mode}-options must be a JSON object, got {extra!r}")
        MODES[mode] = {**MODES[mode], **extra}
    MODES["sampled-shield"] = {**SAMPLED_SHIELDED, **args.sampled_options, "shield": True}
    path = args.model or str(shipped_checkpoint())
    beads = [int(b) for b in args.beads.split(",") if b]
    m = machine_info()
    print(f"machine: {m['cpu']}, {m['nproc']} CPUs, Python {m['python']}, {m['date']}")
    print(
        f"model {path}; {args.backend} backend, default task, seeds {args.seed0}.."
        f"{args.seed0 + args.episodes - 1}, expert {args.expert}, workers {args.workers}, "
        f"guided options {MODES['guided']}"
    )
    sampled = None if args.no_sampled and args.no_sampled_shield else (
        args.sampled_model or str(shipped_checkpoint(SHIPPED_SAMPLED)))  # fmt: skip
    if sampled is not None:
        print(f"sampled rows: model {sampled}, options {MODES['sampled']}")
    print(
        f"{'model':22s} {'beads':>5s} {'mode':>14s} {'AR %':>6s} {'SR %':>6s} {'PI %':>6s} "
        f"{'esc.':>4s} {'coll.':>5s} {'expert SR':>9s} {'repl. %':>7s} {'handed':>6s} "
        f"{'dec. ms':>7s} {'paper AR/SR/PI':>16s} {'wall s':>7s} {'PI quartiles %':>16s}"
    )
    skip = {"raw": args.no_raw, "safe": args.no_safe, "guided": args.no_guided,
            "shield": args.no_shield, "sampled": args.no_sampled,
            "sampled-shield": args.no_sampled_shield}  # fmt: skip
    cells = []
    for n in beads:
        cells += [("ihvin-gat", sampled if mode.startswith("sampled") and sampled else path,
                   n, mode)
                  for mode in MODES if not skip[mode]]  # fmt: skip
        for spec in args.models:
            label, _, p = spec.partition("=")
            cells.append((label, p, n, "raw"))
    rows = []
    for label, p, n, mode in [] if args.timing_only else cells:
        row = run_row(label, p, n, mode, args)
        rows.append(row)
        paper = "/".join(f"{v:g}" for v in PAPER[n]) if n in PAPER else "–"
        rate = row["shield_rate"]
        replaced = _pct(rate) if mode not in ("raw", "sampled") else "–"
        print(
            f"{label:22s} {n:5d} {mode:>14s} {_pct(row['AR']):>6s} "
            f"{_pct(row['SR']):>6s} {_pct(row['PI']):>6s} {row['escapes']:4d} "
            f"{row['collisions']:5d} {_pct(row['expert_SR']):>9s} "
            f"{replaced:>7s} {_handed(row):>6s} {row['decision_median_ms']:7.1f} "
            f"{paper:>16s} {row['wall_s']:7.0f} {_quartiles(row['PI_quartiles']):>16s}",
            flush=True,
        )
    timing = {th: forward_times(path, threads=th, sampled=sampled) for th in (1, 2)}
    for th, per_n in timing.items():
        for n, by_mode in per_n.items():
            print(f"forward pass, {n} synthetic beads, {th} thread(s): " + ", ".join(
                f"{mode} best {t['best_ms']:.1f} ms, median {t['median_ms']:.1f} ms"
                for mode, t in by_mode.items()))  # fmt: skip
    acts = act_times(path, 25, threads=2, sampled=sampled)
    for a in acts:
        print(
            f"policy.act ({a['mode']}, {a['steps']} steps), {a['beads']} beads all active "
            f"(real states), 2 threads: best "
            f"{a['best_ms']:.1f} ms, median {a['median_ms']:.1f} ms, p90 {a['p90_ms']:.1f} ms "
            f"({a['calls']} calls)"
        )
    if args.json:
        args.json.write_text(
            json.dumps({"machine": m, "rows": rows, "forward_ms": timing, "act_ms": acts}, indent=2)
        )
    if args.plot:
        plot(rows, args.plot)
        print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
