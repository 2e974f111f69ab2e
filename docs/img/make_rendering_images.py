"""Make the pictures of ``docs/rendering.md`` (run from the repository root).

``python docs/img/make_rendering_images.py`` writes ``docs/img/render_*.png`` and
``docs/img/episode.gif``: one episode of the greedy baseline on the default workspace with
the ring pattern, the physics backend and a few impurities, seed 0.
"""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio

import oet_gym
from oet_agents import GreedyPolicy, run_episode
from oet_gym.plots import TrajectoryRecorder, plot_distance_to_goal, plot_trajectories
from oet_gym.render import Renderer
from oet_gym.wrappers import RecordEpisode

OUT = Path(__file__).parent
FRAME_STEP = 12


def main() -> None:
    """Run the episode once, saving frames, the GIF and the plots."""
    env = RecordEpisode(
        oet_gym.parallel_env(
            pattern="ring",
            bead_counts=(4, 4, 4),
            max_steps=40,
            disturbances={"impurity_count": 6},
        ),
        OUT,
        px_per_um=1.0,
        fps=8,
    )
    config = env.unwrapped.config
    schematic = Renderer(config, "rgb_array")
    microscope = Renderer(config, "microscope")
    recorder = TrajectoryRecorder(control_period_s=config.control_period_s)

    def on_step(snapshot: oet_gym.TaskSnapshot) -> None:
        recorder(snapshot)
        schematic.observe(snapshot)
        if snapshot.step == FRAME_STEP:
            iio.imwrite(OUT / "render_rgb_array.png", schematic.frame(snapshot))
            iio.imwrite(OUT / "render_microscope.png", microscope.frame(snapshot))

    metrics = run_episode(env, GreedyPolicy(), seed=0, on_step=on_step)
    env.close()
    gif = env.written[0]
    gif.replace(OUT / "episode.gif")
    plot_trajectories(recorder, OUT / "render_trajectories.png")
    plot_distance_to_goal(recorder, OUT / "render_distance_to_goal.png")
    print(metrics.summary())


if __name__ == "__main__":
    main()
