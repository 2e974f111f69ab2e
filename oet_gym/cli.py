"""The ``oet`` command line.

``oet demo``, ``oet calibrate`` and ``oet eval``; more subcommands come with the planner,
dataset and training issues.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def _demo(args: argparse.Namespace) -> int:
    import imageio.v3 as iio
    from tqdm import tqdm

    import oet_gym
    from oet_agents import make_policy, run_episode
    from oet_gym.render import render_rgb

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = oet_gym.parallel_env(pattern=args.pattern, backend=args.backend, max_steps=args.max_steps)
    policy = make_policy(args.policy)
    frames = []
    bar = tqdm(total=env.config.max_steps, desc="demo episode", unit="step", disable=args.quiet)

    def record(snapshot: oet_gym.TaskSnapshot) -> None:
        frames.append(render_rgb(env.config, snapshot, px_per_um=1.0))
        bar.update(1 if snapshot.step else 0)

    metrics = run_episode(env, policy, seed=args.seed, on_step=record)
    bar.close()
    gif = out / "episode.gif"
    iio.imwrite(gif, frames, duration=int(1000 * env.config.control_period_s / args.speed), loop=0)
    (out / "metrics.json").write_text(json.dumps(metrics.to_dict(), indent=2))
    print(
        f"pattern={args.pattern} backend={args.backend} policy={args.policy} seed={args.seed} "
        f"beads={env.config.n_beads}"
    )
    print(metrics.summary())
    print(f"wrote {gif} ({len(frames)} frames) and {out / 'metrics.json'}")
    env.close()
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
        "an expert: the intended use is `--expert cbs` once the planners are registered. "
        "See docs/evaluation.md.",
    )
    ev.add_argument("--policy", required=True, help="policy to evaluate (e.g. greedy, random)")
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


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``oet``."""
    parser = argparse.ArgumentParser(
        prog="oet", description="Optoelectronic-tweezers micromanipulation gym."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser(
        "demo",
        help="run a micropattern episode, print metrics, write an animation",
        description="Run a default micropattern episode on the simulator, print a metrics "
        "summary and write an animated GIF and metrics JSON.",
    )
    demo.add_argument("--pattern", default="ring", help="goal pattern (default: ring)")
    demo.add_argument(
        "--backend", default="physics", choices=["physics", "kinematic"], help="world model"
    )
    demo.add_argument(
        "--policy", default="cbs", help="policy name (default: cbs, the planning expert)"
    )
    demo.add_argument("--seed", type=int, default=0, help="episode seed")
    demo.add_argument("--max-steps", type=int, default=120, help="step limit")
    demo.add_argument("--speed", type=float, default=2.0, help="animation speed-up over real time")
    demo.add_argument("--out", default="oet-out", help="output folder")
    demo.add_argument("--quiet", action="store_true", help="no progress bar")
    demo.set_defaults(func=_demo)
    cal = sub.add_parser(
        "calibrate",
        help="rerun the safe-distance calibration (paper Fig. 2)",
        description="Rerun the interaction-safe distance calibration; "
        "arguments after 'calibrate' go to `python -m oet_gym.calibration` (see --help).",
        add_help=False,
    )
    cal.add_argument("rest", nargs=argparse.REMAINDER)
    _add_eval(sub)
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
