"""The ``oet`` command line.

``oet demo`` and ``oet calibrate``; more subcommands come with the planner, dataset and
training issues.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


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
    demo.add_argument("--policy", default="greedy", help="policy name (default: greedy)")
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
