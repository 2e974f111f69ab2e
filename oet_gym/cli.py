"""The ``oet`` command line.

``oet demo`` (the main job), ``oet run``, ``oet patterns``, ``oet eval`` and
``oet calibrate``, ``oet dataset`` (the expert data set), ``oet train`` (IHVIN-GAT by
imitation) and ``oet train-rl`` (the RL baselines).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def _episode_job(
    parser: argparse.ArgumentParser,
    config: Any,
    policy_name: str,
    seed: int,
    out: Path,
    *,
    style: str = "rgb_array",
    formats: tuple[str, ...] = ("gif",),
    speed: float = 2.0,
    quiet: bool = False,
    label: str = "episode",
) -> int:
    """Run one episode; write the animation, the final frame, the two plots and metrics."""
    import imageio.v3 as iio
    from tqdm import tqdm

    import oet_gym
    from oet_agents import make_policy, run_episode
    from oet_gym.plots import TrajectoryRecorder, plot_distance_to_goal, plot_trajectories
    from oet_gym.render import render_microscope, render_rgb
    from oet_gym.wrappers import write_video

    try:
        policy = make_policy(policy_name)
    except ValueError as exc:
        parser.error(f"argument --policy: {exc}")
    out.mkdir(parents=True, exist_ok=True)
    env = oet_gym.parallel_env(config)
    cfg = env.config
    frames: list[Any] = []
    trail: list[Any] = []
    recorder = TrajectoryRecorder(cfg.control_period_s)
    bar = tqdm(total=cfg.max_steps, desc=label, unit="step", disable=quiet)

    def record(snapshot: oet_gym.TaskSnapshot) -> None:
        recorder(snapshot)
        if style == "microscope":
            frames.append(render_microscope(cfg, snapshot))
        else:
            frames.append(render_rgb(cfg, snapshot, trail=trail[-10:]))
            trail.append(snapshot.bead_positions_um)
        bar.update(1 if snapshot.step else 0)

    metrics = run_episode(env, policy, seed=seed, on_step=record)
    bar.close()
    env.close()
    fps = speed / cfg.control_period_s
    written = [write_video(frames, out / f"episode.{fmt}", fps) for fmt in formats]
    final = out / "final.png"
    iio.imwrite(final, frames[-1])
    plots = [out / "trajectories.png", out / "distance_to_goal.png"]
    plot_trajectories(recorder, plots[0])
    plot_distance_to_goal(recorder, plots[1], control_period_s=cfg.control_period_s)
    (out / "metrics.json").write_text(json.dumps(metrics.to_dict(), indent=2))
    counts = ", ".join(
        f"{n} × {t}" for t, n in zip(cfg.type_names, cfg.bead_counts, strict=True) if n
    )
    print(
        f"pattern={cfg.pattern} backend={cfg.backend} policy={policy_name} seed={seed} "
        f"beads={cfg.n_beads} ({counts})"
    )
    print(metrics.summary())
    stats = getattr(policy, "stats", None)
    if callable(stats):
        st = stats()
        print(
            f"shield: {int(st['actions_replaced'])} of {int(st['actions_total'])} actions "
            f"replaced by the expert ({100 * st['shield_rate']:.1f} %), "
            f"{int(st.get('beads_handed_over', 0))} stalled beads handed over"
        )
    files = [*written, final, *plots, out / "metrics.json"]
    print(f"wrote {', '.join(str(f) for f in files)} ({len(frames)} frames)")
    return 0


def _config_or_error(parser: argparse.ArgumentParser, **fields: Any) -> Any:
    import oet_gym

    try:
        return oet_gym.make_config(**{k: v for k, v in fields.items() if v is not None})
    except ValueError as exc:
        option = {
            "pattern": "--pattern",
            "bead_counts": "--beads",
            "backend": "--backend",
            "max_steps": "--max-steps",
        }
        field = next((k for k in option if str(exc).startswith(k) or f"{k}=" in str(exc)), None)
        if str(exc).startswith("pattern"):
            field = "pattern"
        parser.error(f"argument {option[field]}: {exc}" if field else str(exc))


def _demo(args: argparse.Namespace) -> int:
    from oet_gym.patterns import pattern_config

    config = pattern_config(args.pattern, backend=args.backend, max_steps=args.max_steps)
    return _episode_job(
        args.parser,
        config,
        args.policy,
        args.seed,
        Path(args.out),
        speed=args.speed,
        quiet=args.quiet,
        label="demo episode",
    )


def _run(args: argparse.Namespace) -> int:
    from oet_gym.patterns import PATTERNS, pattern_config

    parser: argparse.ArgumentParser = args.parser
    if args.beads is None and args.pattern in PATTERNS and PATTERNS[args.pattern].default_counts:
        try:
            config = pattern_config(args.pattern, backend=args.backend, max_steps=args.max_steps)
        except ValueError as exc:
            parser.error(f"argument --pattern: {exc}")
    else:
        config = _config_or_error(
            parser,
            pattern=args.pattern,
            bead_counts=args.beads,
            backend=args.backend,
            max_steps=args.max_steps,
        )
    return _episode_job(
        parser,
        config,
        args.policy,
        args.seed,
        Path(args.out),
        style=args.style,
        formats=tuple(args.format),
        speed=args.speed,
        quiet=args.quiet,
        label=f"run {args.pattern}",
    )


def _patterns(args: argparse.Namespace) -> int:
    import imageio.v3 as iio

    from oet_gym.pattern_io import preview
    from oet_gym.patterns import PATTERNS

    out = Path(args.preview) if args.preview else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    for name, pattern in sorted(PATTERNS.items()):
        print(f"{name:10s} {pattern.summary}")
        print(f"{'':10s} counts: {pattern.counts}")
        if out is not None:
            path = out / f"{name}.png"
            iio.imwrite(path, preview(name, scale=args.scale))
            print(f"{'':10s} preview: {path}")
    return 0


def _int_list(text: str, *, lo: int = 0) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of integers (e.g. 1,2,3)"
        ) from None
    if any(v < lo for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: every value must be >= {lo}")
    return values


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is invalid: must be >= 1")
    return value


def _grid(text: str) -> tuple[int, int]:
    values = _int_list(text, lo=1)
    if len(values) != 2:
        raise argparse.ArgumentTypeError(f"{text!r} is not ROWS,COLS (e.g. 32,32)")
    return (values[0], values[1])


#: Config fields set by ``oet eval`` options, for naming the option in config errors.
_EVAL_OPTIONS = {
    "bead_counts": "--beads",
    "bead_types": "--beads",
    "grid_shape": "--grid",
    "max_steps": "--max-steps",
    "backend": "--backend",
    "pattern": "--pattern",
}


def _eval(args: argparse.Namespace) -> int:
    import oet_gym
    from oet_agents import evaluate, make_policy

    parser: argparse.ArgumentParser = args.parser
    config: dict[str, Any] = {}
    for key, value in (
        ("bead_counts", args.beads),
        ("grid_shape", args.grid),
        ("max_steps", args.max_steps),
        ("backend", args.backend),
        ("pattern", args.pattern),
    ):
        if value is not None:
            config[key] = value
    try:
        oet_gym.make_config(**config)
    except ValueError as exc:
        field = next((k for k in _EVAL_OPTIONS if str(exc).startswith(k)), None)
        where = f"argument {_EVAL_OPTIONS[field]}: " if field else ""
        parser.error(f"{where}{exc}")
    for option, name in (("--policy", args.policy), ("--expert", args.expert)):
        if name is not None:
            try:
                make_policy(name)
            except ValueError as exc:
                parser.error(f"argument {option}: {exc}")
    result = evaluate(
        args.policy,
        config,
        episodes=args.episodes,
        seeds=list(args.seeds) if args.seeds is not None else None,
        expert=args.expert,
        workers=args.workers,
        progress=not args.quiet,
    )
    print(result.table(per_episode=args.per_episode))
    if args.out:
        print(f"wrote {result.to_json(args.out)}")
    return 0


def _add_eval(sub: argparse._SubParsersAction) -> None:
    ev = sub.add_parser(
        "eval",
        help="evaluate a policy over seeded episodes (SR, PI, AR, makespan, ...)",
        description="Evaluate a policy over seeded episodes and print the paper's metrics "
        "(success rate, path increase, accuracy rate) with makespan, sum of costs, "
        "escapes, collisions and decision time; write every episode to JSON. PI and AR need "
        "an expert, e.g. `--expert cbs`. See docs/evaluation.md.",
    )
    ev.add_argument(
        "--policy", required=True, help="policy to evaluate (e.g. greedy, cbs, or a .pt file)"
    )
    ev.add_argument(
        "--expert",
        default=None,
        help="reference policy for PI and AR, e.g. cbs (default: none; PI and AR not computed)",
    )
    seeds = ev.add_mutually_exclusive_group()
    seeds.add_argument(
        "--episodes", type=_positive_int, default=None, help="run seeds 0..N-1 (default: 10)"
    )
    seeds.add_argument(
        "--seeds", type=_int_list, default=None, help="explicit seeds, comma-separated: 1,2,3"
    )
    ev.add_argument(
        "--workers", type=_positive_int, default=1, help="worker processes (default: 1)"
    )
    ev.add_argument(
        "--beads",
        type=_int_list,
        default=None,
        metavar="COUNTS",
        help="beads per type, comma-separated, e.g. 6,6,6 (default: the config's)",
    )
    ev.add_argument(
        "--backend",
        default=None,
        choices=["kinematic", "physics"],
        help="world model (default: the config's, physics)",
    )
    ev.add_argument("--pattern", default=None, help="goal pattern (default: random)")
    ev.add_argument(
        "--grid", type=_grid, default=None, metavar="ROWS,COLS", help="grid (default: 32,32)"
    )
    ev.add_argument("--max-steps", type=_positive_int, default=None, help="step limit")
    ev.add_argument(
        "--out",
        default="oet-out/eval.json",
        help="JSON file for the results (default: oet-out/eval.json; '' to skip)",
    )
    ev.add_argument("--per-episode", action="store_true", help="also print one row per episode")
    ev.add_argument("--quiet", action="store_true", help="no progress bar")
    ev.set_defaults(func=_eval, parser=ev)


def _dataset(args: argparse.Namespace) -> int:
    from oet_agents.dataset import DatasetError
    from oet_agents.dataset_generate import GenerationSpec, TaskSampler, generate

    parser: argparse.ArgumentParser = args.parser
    impurities = args.impurities
    if len(impurities) not in (1, 2) or impurities[0] > impurities[-1]:
        parser.error(f"argument --impurities: {impurities} is not K or LOW,HIGH with LOW <= HIGH")
    try:
        sampler = TaskSampler(
            bead_counts=tuple(args.beads),
            impurities=(impurities[0], impurities[-1]),
            patterns=tuple(args.pattern),
            backend=args.backend,
            grid_shape=args.grid,
            max_steps=args.max_steps,
        )
        sampler.check()
        spec = GenerationSpec(
            sampler=sampler,
            policy=args.policy,
            seed=args.seed,
            cases={"train": args.train, "val": args.val, "test": args.test},
            shard_size=args.shard_size,
        )
    except ValueError as exc:
        field = next((k for k in _DATASET_OPTIONS if str(exc).startswith(k)), None)
        parser.error(f"argument {_DATASET_OPTIONS[field]}: {exc}" if field else str(exc))
    try:
        report = generate(
            args.out, spec, workers=args.workers, ray_address=args.ray, progress=not args.quiet
        )
    except DatasetError as exc:
        print(f"oet dataset: error: {exc}", file=sys.stderr)
        return 2
    samples = ", ".join(f"{s} {n}" for s, n in report.samples.items())
    rate = sum(report.samples.values()) / report.seconds if report.made else 0.0
    print(
        f"wrote {len(report.made)} shards, kept {len(report.skipped)} finished ones in "
        f"{report.root} ({report.seconds:.1f} s); samples: {samples}"
        + (f"; {rate:.0f} samples/s" if report.made else "")
    )
    if report.timeouts:
        print(
            f"note: {report.timeouts} planning calls hit the expert's time limit; those "
            "episodes depend on the machine's speed (see case_timeouts in the shards)"
        )
    return 0


#: Sampler and spec fields set by ``oet dataset`` options, for naming the option in errors.
_DATASET_OPTIONS = {
    "bead_counts": "--beads",
    "impurit": "--impurities",
    "pattern": "--pattern",
    "backend": "--backend",
    "grid_shape": "--grid",
    "max_steps": "--max-steps",
    "policy": "--policy",
    "seed": "--seed",
    "shard_size": "--shard-size",
    "cases": "--train/--val/--test",
}


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} is invalid: must be >= 0")
    return value


def _add_dataset(sub: argparse._SubParsersAction) -> None:
    ds = sub.add_parser(
        "dataset",
        help="roll the expert out on sampled tasks and write the imitation data set",
        description="Roll the expert out on sampled tasks and write its decisions "
        "(observations, graph inputs, expert actions) as shards plus manifest.json to --out. "
        "The defaults are the paper's split: 1000 train / 150 val / 350 test cases of 18 beads "
        "(6 of each type) on random patterns. Re-running the same command resumes: finished "
        "shards are kept, the rest are made again. See docs/dataset.md.",
    )
    ds.add_argument("--out", required=True, metavar="DIR", help="data set folder")
    ds.add_argument("--train", type=_non_negative_int, default=1000, help="training cases")
    ds.add_argument("--val", type=_non_negative_int, default=150, help="validation cases")
    ds.add_argument("--test", type=_non_negative_int, default=350, help="test cases")
    ds.add_argument("--shard-size", type=_positive_int, default=25, help="cases per shard")
    ds.add_argument(
        "--workers", type=_positive_int, default=1, help="local worker processes (default: 1)"
    )
    ds.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run the shards as Ray tasks on this cluster ('local' starts one; needs [ray])",
    )
    ds.add_argument(
        "--policy", default="cbs", choices=["cbs", "ecbs", "pa"], help="expert (default: cbs)"
    )
    ds.add_argument(
        "--beads",
        type=_int_list,
        nargs="+",
        default=[(6, 6, 6)],
        metavar="COUNTS",
        help="beads per type, e.g. 6,6,6 (default); several choices are drawn uniformly",
    )
    ds.add_argument(
        "--pattern",
        nargs="+",
        default=["random"],
        help="goal patterns drawn uniformly per case (default: random)",
    )
    ds.add_argument(
        "--impurities",
        type=_int_list,
        default=(0,),
        metavar="K",
        help="impurities per case: K, or LOW,HIGH drawn uniformly (default: 0)",
    )
    ds.add_argument(
        "--backend", default="physics", choices=["physics", "kinematic"], help="world model"
    )
    ds.add_argument(
        "--grid", type=_grid, default=(32, 32), metavar="ROWS,COLS", help="grid (default: 32,32)"
    )
    ds.add_argument("--max-steps", type=_positive_int, default=200, help="step limit")
    ds.add_argument("--seed", type=_non_negative_int, default=0, help="base seed (default: 0)")
    ds.add_argument("--quiet", action="store_true", help="no progress bar")
    ds.set_defaults(func=_dataset, parser=ds)


def _train(args: argparse.Namespace) -> int:
    import json

    from oet_agents.ihvin.train import TrainConfig, TrainError, train

    parser: argparse.ArgumentParser = args.parser
    try:
        model = json.loads(args.model) if args.model else {}
    except json.JSONDecodeError as exc:
        parser.error(f"argument --model: not a JSON object ({exc})")
    if not isinstance(model, dict):
        parser.error("argument --model: not a JSON object")
    try:
        config = TrainConfig(
            data=args.data,
            out=args.out,
            epochs=args.epochs,
            batch_size=args.batch_size,
            lr=args.lr,
            seed=args.seed,
            augment=not args.no_augment,
            val_cases=args.val_cases,
            dagger_rounds=args.dagger_rounds,
            dagger_cases=args.dagger_cases,
            expert=args.expert,
            dagger_time_limit_s=args.dagger_time_limit,
            dagger_max_steps=args.dagger_max_steps,
            max_scenes=args.max_scenes,
            epoch_scenes=args.epoch_scenes,
            val_scenes=args.val_scenes,
            model=model,
            init=args.init,
            init_buffers=tuple(args.init_buffer or ()),
            lr_schedule=args.lr_schedule,
            lr_min=args.lr_min,
            targets=args.targets,
            unsafe_weight=args.unsafe_weight,
            mask_logits=args.mask_logits,
            conflict_weight=args.conflict_weight,
            rollout_decode=args.rollout_decode,
            rollout_min_prob=args.rollout_min_prob,
            rollout_hold_sealing=args.rollout_hold_sealing,
            rollout_make_way=args.rollout_make_way,
            rollout_let_pass=args.rollout_let_pass,
            rollout_unblock=args.rollout_unblock,
            rollout_workspace_paths=args.rollout_workspace_paths,
            rollout_safe_draws=args.rollout_safe_draws,
            rollout_detour_after=args.rollout_detour_after,
            rollout_yield_arrivals=args.rollout_yield_arrivals,
            rollout_detour_routes=args.rollout_detour_routes,
            progress=not args.quiet,
        )
    except TrainError as exc:
        parser.error(str(exc))
    try:
        result = train(config, resume=args.resume)
    except (TrainError, ValueError) as exc:
        print(f"oet train: error: {exc}", file=sys.stderr)
        return 2
    best = result.best
    if best is not None:
        print(
            f"best epoch {best['epoch']}: val success {best['val_success']:.2f}, "
            f"val loss {best['val_loss']:.4f}; model in {args.out}/best.pt"
        )
    return 0


def _add_train(sub: argparse._SubParsersAction) -> None:
    tr = sub.add_parser(
        "train",
        help="train IHVIN-GAT by imitation of an expert data set (oet dataset)",
        description="Train IHVIN-GAT on an expert data set: cross-entropy on the expert "
        "actions, Adam, the 8 dihedral symmetries as augmentation, optional DAgger rounds; "
        "validation by rollout success. Writes last.pt (resumable training state) and "
        "best.pt (best model) to --out. See docs/ihvin_gat.md.",
    )
    tr.add_argument("--data", required=True, metavar="DIR", help="data set folder")
    tr.add_argument("--out", required=True, metavar="DIR", help="checkpoint folder")
    tr.add_argument("--epochs", type=_positive_int, default=10, help="epochs (default: 10)")
    tr.add_argument(
        "--batch-size", type=_positive_int, default=64, help="scenes (env steps) per batch"
    )
    tr.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default: 1e-3)")
    tr.add_argument("--seed", type=_non_negative_int, default=0, help="seed (default: 0)")
    tr.add_argument("--no-augment", action="store_true", help="no dihedral augmentation")
    tr.add_argument(
        "--val-cases", type=_non_negative_int, default=5, help="validation rollouts per epoch"
    )
    tr.add_argument(
        "--dagger-rounds", type=_non_negative_int, default=0, help="DAgger rounds (default: 0)"
    )
    tr.add_argument(
        "--dagger-cases", type=_positive_int, default=4, help="rollouts per DAgger round"
    )
    tr.add_argument(
        "--max-scenes", type=_positive_int, default=None, help="use at most N training scenes"
    )
    tr.add_argument(
        "--epoch-scenes",
        type=_positive_int,
        default=None,
        help="scenes per epoch, drawn afresh each epoch (default: all, one full pass)",
    )
    tr.add_argument(
        "--val-scenes",
        type=_positive_int,
        default=None,
        help="validation loss on the first N validation scenes (default: all)",
    )
    tr.add_argument(
        "--model",
        default=None,
        metavar="JSON",
        help="IHVINGATConfig fields as a JSON object, e.g. '{\"node_dim\": 64}'",
    )
    tr.add_argument(
        "--expert",
        default="ecbs",
        metavar="NAME",
        help="expert that relabels DAgger states (make_policy name, default: ecbs)",
    )
    tr.add_argument(
        "--dagger-time-limit",
        type=float,
        default=1.0,
        metavar="S",
        help="the expert's time limit per relabelled DAgger step (default: 1.0 s)",
    )
    tr.add_argument(
        "--dagger-max-steps",
        type=_positive_int,
        default=60,
        help="cut DAgger rollouts after N steps (default: 60)",
    )
    tr.add_argument(
        "--init",
        default=None,
        metavar="PT",
        help="start from this model file (a best.pt or shipped checkpoint) instead of a "
        "fresh initialisation",
    )
    tr.add_argument(
        "--init-buffer",
        action="append",
        default=None,
        metavar="LAST_PT",
        help="start the DAgger buffer with that of an earlier run's last.pt (repeatable)",
    )
    tr.add_argument(
        "--lr-schedule",
        choices=("constant", "cosine"),
        default="constant",
        help="learning rate schedule (default: constant; cosine decays to --lr-min)",
    )
    tr.add_argument(
        "--lr-min", type=float, default=0.0, help="final learning rate of the cosine schedule"
    )
    tr.add_argument(
        "--targets",
        choices=("expert", "safe-ties"),
        default="expert",
        help="expert: cross-entropy of the expert's action (default); safe-ties: likelihood "
        "of the expert's move or a move of equal path cost that keeps r_s",
    )
    tr.add_argument(
        "--unsafe-weight",
        type=float,
        default=0.0,
        help="weight of the penalty -log(1 - P(moves inside r_s of another bead's expert "
        "move)) (default 0)",
    )
    tr.add_argument(
        "--conflict-weight",
        type=float,
        default=0.0,
        help="weight of the expected pairs of beads whose moves, drawn from the model's own "
        "masked policies, come inside r_s, per bead (default 0)",
    )
    tr.add_argument(
        "--rollout-decode",
        choices=("argmax", "sample"),
        default="argmax",
        help="the raw policy of the validation and DAgger rollouts: argmax (default) or "
        "sample (each bead draws its move from its masked softmax)",
    )
    tr.add_argument(
        "--rollout-min-prob",
        type=float,
        default=0.0,
        metavar="P",
        help="with --rollout-decode sample: the rollouts draw only among moves at least "
        "this likely (default 0: all)",
    )
    tr.add_argument(
        "--rollout-hold-sealing",
        action="store_true",
        help="the rollouts hold back arrivals that wall another bead off from its goals",
    )
    tr.add_argument(
        "--rollout-make-way",
        type=int,
        default=0,
        metavar="STEPS",
        help="with --rollout-hold-sealing: a held bead makes way for the bead it would wall "
        "in, for up to STEPS steps (default 0: no)",
    )
    tr.add_argument(
        "--rollout-let-pass",
        action="store_true",
        help="with --rollout-make-way: the bead made way for takes its static path once the "
        "other stands clear",
    )
    tr.add_argument(
        "--rollout-unblock",
        type=int,
        default=0,
        metavar="STEPS",
        help="with --rollout-make-way: the beads in the way of a bead stalled for STEPS "
        "steps make way for it (default 0: no)",
    )
    tr.add_argument(
        "--rollout-workspace-paths",
        action="store_true",
        help="the rollouts' path features see the whole workspace's static map",
    )
    tr.add_argument(
        "--rollout-safe-draws",
        action="store_true",
        help="with --rollout-decode sample: the rollouts' draws keep r_s between the beads",
    )
    tr.add_argument(
        "--rollout-detour-after",
        type=int,
        default=0,
        metavar="STEPS",
        help="the rollouts' beads leave their shortest static paths only after STEPS steps "
        "without progress with those moves blocked (default 0: no such limit)",
    )
    tr.add_argument(
        "--rollout-yield-arrivals",
        type=int,
        default=0,
        metavar="CELLS",
        help="with --rollout-make-way: an arrival that would make another bead's static "
        "path CELLS longer waits and makes way for it (default 0: no)",
    )
    tr.add_argument(
        "--rollout-detour-routes",
        action="store_true",
        help="with --rollout-detour-after: a stuck bead's detours only along a shortest way "
        "round the standing beads",
    )
    tr.add_argument(
        "--mask-logits",
        action="store_true",
        help="train on the logits masked by the policy's action mask",
    )
    tr.add_argument("--resume", action="store_true", help="continue from --out/last.pt")
    tr.add_argument("--quiet", action="store_true", help="no progress bars")
    tr.set_defaults(func=_train, parser=tr)


def _train_rl(args: argparse.Namespace) -> int:
    from oet_agents.rl.config import RLTrainConfig
    from oet_agents.rl.train import RLTrainError, train_rl

    parser: argparse.ArgumentParser = args.parser
    data: dict[str, Any] = {}
    if args.config:
        try:
            data = json.loads(Path(args.config).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            parser.error(f"argument --config: {exc}")
    for key in ("algo", "env", "timesteps", "out", "n_envs", "seed", "eval_episodes"):
        value = getattr(args, key)
        if value is not None:
            data[key] = value
    if args.checkpoint_every is not None:
        data["checkpoint_every"] = args.checkpoint_every
    env_config = dict(data.get("env_config") or RLTrainConfig().env_config)
    for key, value in (
        ("bead_counts", args.beads),
        ("grid_shape", args.grid),
        ("max_steps", args.max_steps),
        ("backend", args.backend),
    ):
        if value is not None:
            env_config[key] = value
    data["env_config"] = env_config
    for option, key in (("--rewards", "rewards"), ("--curriculum", "curriculum")):
        text = getattr(args, key)
        if text:
            try:
                data[key] = json.loads(text)
            except json.JSONDecodeError as exc:
                parser.error(f"argument {option}: not JSON ({exc})")
    if args.quiet:
        data["progress"] = False
    try:
        config = RLTrainConfig.from_dict(data)
    except (ValueError, TypeError) as exc:
        parser.error(str(exc))
    try:
        result = train_rl(config, resume=args.resume)
    except RLTrainError as exc:
        print(f"oet train-rl: error: {exc}", file=sys.stderr)
        return 2
    best = "" if result.best_success is None else f"; best eval SR {result.best_success:.2f}"
    print(f"trained {result.timesteps} timesteps{best}; policy in {config.out}/policy.pt")
    return 0


def _add_train_rl(sub: argparse._SubParsersAction) -> None:
    tr = sub.add_parser(
        "train-rl",
        help="train an RL baseline (PPO, MaskablePPO, DQN; needs the [rl] extra)",
        description="Train a Stable-Baselines3 baseline: PPO or MaskablePPO with one policy "
        "shared by every bead of the PettingZoo env (--env parallel), or DQN / PPO on "
        "OETSingle-v0. Logs a progress line per checkpoint; writes last.zip (resumable), "
        "policy.pt (for make_policy / oet eval), best_policy.pt and progress.jsonl to --out. "
        "See docs/rl.md.",
    )
    tr.add_argument("--algo", default=None, choices=["ppo", "maskable-ppo", "dqn"])
    tr.add_argument(
        "--env", default=None, choices=["parallel", "OETSingle-v0"], help="(default: parallel)"
    )
    tr.add_argument("--timesteps", type=_positive_int, default=None, help="total timesteps")
    tr.add_argument("--out", default=None, metavar="DIR", help="run folder (default: runs/rl)")
    tr.add_argument("--config", default=None, metavar="JSON", help="a file of RLTrainConfig fields")
    tr.add_argument(
        "--beads", type=_int_list, default=None, metavar="COUNTS", help="beads per type"
    )
    tr.add_argument("--grid", type=_grid, default=None, metavar="ROWS,COLS", help="grid")
    tr.add_argument("--max-steps", type=_positive_int, default=None, help="step limit")
    tr.add_argument("--backend", default=None, choices=["kinematic", "physics"])
    tr.add_argument(
        "--rewards", default=None, metavar="JSON", help="reward shaping, e.g. '{\"progress\": 0.2}'"
    )
    tr.add_argument(
        "--curriculum",
        default=None,
        metavar="JSON",
        help='stages, e.g. \'[{"until": 100000, "bead_counts": [1, 0, 1]}]\'',
    )
    tr.add_argument("--n-envs", type=_positive_int, default=None, help="env copies")
    tr.add_argument("--seed", type=_non_negative_int, default=None, help="seed")
    tr.add_argument(
        "--checkpoint-every", type=_positive_int, default=None, help="timesteps per checkpoint"
    )
    tr.add_argument(
        "--eval-episodes",
        type=_non_negative_int,
        default=None,
        help="rollout episodes evaluated at each checkpoint",
    )
    tr.add_argument("--resume", action="store_true", help="continue the run in --out")
    tr.add_argument("--quiet", action="store_true", help="no progress lines")
    tr.set_defaults(func=_train_rl, parser=tr)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``oet``."""
    parser = argparse.ArgumentParser(
        prog="oet", description="Optoelectronic-tweezers micromanipulation gym."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser(
        "demo",
        help="the main job: the pinwheel micropattern with IHVIN-GAT, metrics and pictures",
        description="Run the default micropattern episode: the pinwheel pattern (paper "
        "Fig. 9a: 8 × 20 µm and 12 × 10 µm beads) on the physics simulator, driven by the "
        "learned IHVIN-GAT policy shipped with the package (its sampled, conflict-trained "
        "checkpoint) behind the Algorithm 1 shield "
        "(the CBS expert repairs unsafe actions and takes over stalled beads); print a "
        "metrics summary and write the animation, the final frame, "
        "the trajectory plot (Fig. 8b), the distance-to-goal plot (Fig. 8c) and the metrics "
        "JSON to the output folder.",
    )
    demo.add_argument("--pattern", default="pinwheel", help="named pattern (default: pinwheel)")
    demo.add_argument(
        "--backend", default="physics", choices=["physics", "kinematic"], help="world model"
    )
    demo.add_argument(
        "--policy",
        default="ihvin-gat-sampled-shielded",
        help="policy name or .pt checkpoint (default: ihvin-gat-sampled-shielded; "
        "ihvin-gat-shielded: the argmax policy behind the shield; cbs: the expert)",
    )
    demo.add_argument("--seed", type=int, default=0, help="episode seed")
    demo.add_argument("--max-steps", type=_positive_int, default=120, help="step limit")
    demo.add_argument("--speed", type=float, default=2.0, help="animation speed-up over real time")
    demo.add_argument("--out", default="oet-out", help="output folder (default: oet-out)")
    demo.add_argument("--quiet", action="store_true", help="no progress bar")
    demo.set_defaults(func=_demo, parser=demo)
    run = sub.add_parser(
        "run",
        help="run one episode of a pattern with a policy and write its pictures",
        description="Run one episode: a named pattern or a pattern file (.json/.png, see "
        "docs/patterns.md), a policy by name, one seed; write the animation, the final "
        "frame, the two plots and the metrics to --out.",
    )
    run.add_argument("--pattern", default="random", help="pattern name or .json/.png file")
    run.add_argument("--policy", default="cbs", help="policy name (default: cbs)")
    run.add_argument("--seed", type=int, default=0, help="episode seed")
    run.add_argument(
        "--beads",
        type=_int_list,
        default=None,
        metavar="COUNTS",
        help="beads per type, e.g. 6,6,6 (default: the pattern's default counts)",
    )
    run.add_argument(
        "--backend", default="physics", choices=["physics", "kinematic"], help="world model"
    )
    run.add_argument("--max-steps", type=_positive_int, default=200, help="step limit")
    run.add_argument(
        "--style", default="rgb_array", choices=["rgb_array", "microscope"], help="picture style"
    )
    run.add_argument(
        "--format",
        nargs="+",
        default=["gif"],
        choices=["gif", "mp4"],
        help="animation formats (mp4 needs the [render] extra)",
    )
    run.add_argument("--speed", type=float, default=2.0, help="animation speed-up over real time")
    run.add_argument("--out", default="oet-out/run", help="output folder (default: oet-out/run)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=_run, parser=run)
    pat = sub.add_parser(
        "patterns",
        help="list the named patterns (with --preview DIR: a picture of each)",
        description="List the named goal patterns with the bead counts they support; with "
        "--preview, write a preview image of each pattern's goals.",
    )
    pat.add_argument("--preview", default=None, metavar="DIR", help="write DIR/NAME.png")
    pat.add_argument("--scale", type=_positive_int, default=8, help="pixels per cell")
    pat.set_defaults(func=_patterns)
    cal = sub.add_parser(
        "calibrate",
        help="rerun the safe-distance calibration (paper Fig. 2)",
        description="Rerun the interaction-safe distance calibration; "
        "arguments after 'calibrate' go to `python -m oet_gym.calibration` (see --help).",
        add_help=False,
    )
    cal.add_argument("rest", nargs=argparse.REMAINDER)
    _add_eval(sub)
    _add_dataset(sub)
    _add_train(sub)
    _add_train_rl(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``oet``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["calibrate"]:
        from oet_gym.calibration import main as calibrate_main

        return int(calibrate_main(argv[1:], prog="oet calibrate") or 0)
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
