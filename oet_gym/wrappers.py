"""Wrappers that record episodes to GIF / MP4 files.

Both draw the snapshot in ``infos[...]["snapshot"]`` with their own
:class:`~oet_gym.render.Renderer`, so the wrapped env needs no ``render_mode`` and its
state is never touched. A file is written when an episode ends (no agent left, or
terminated/truncated for Gymnasium) or when the wrapper is closed mid-episode; its paths go
into the final step's infos under ``"recording"``.

GIF needs only imageio (a core dependency, Pillow plugin). MP4 needs ``imageio-ffmpeg``
(the ``render`` extra); without it, asking for MP4 raises
:class:`gymnasium.error.DependencyNotInstalled` at construction. Pillow merges identical
consecutive GIF frames into one longer frame, so a GIF of an episode where nothing moved
holds fewer frames than steps; MP4 keeps every frame.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from oet_gym.render import DEFAULT_PX_PER_UM, DEFAULT_TRAIL_STEPS, Renderer, Style
from oet_gym.task.snapshot import TaskSnapshot

__all__ = ["GymRecordEpisode", "RecordEpisode", "write_video"]

FORMATS = ("gif", "mp4")


def _check_formats(formats: Sequence[str]) -> tuple[str, ...]:
    out = tuple(f.lower().lstrip(".") for f in formats)
    if not out or any(f not in FORMATS for f in out):
        raise ValueError(f"formats={tuple(formats)!r} is invalid: a non-empty subset of {FORMATS}")
    if "mp4" in out and importlib.util.find_spec("imageio_ffmpeg") is None:
        from gymnasium.error import DependencyNotInstalled

        raise DependencyNotInstalled(
            'MP4 needs imageio-ffmpeg: pip install "oet-gym[render]" (or imageio-ffmpeg), '
            'or record formats=("gif",)'
        )
    return out


def write_video(frames: Sequence[np.ndarray], path: str | Path, fps: float) -> Path:
    """Write ``(H, W, 3)`` uint8 ``frames`` to ``path``; the suffix picks GIF or MP4.

    GIFs loop forever. MP4 is H.264 (yuv420p); frames are padded (edge pixels repeated) to
    multiples of 16 so that no player needs to rescale them.

    Raises:
        ValueError: for no frames, a bad fps or an unknown suffix.
        gymnasium.error.DependencyNotInstalled: for MP4 without imageio-ffmpeg.
    """
    import imageio.v3 as iio

    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        raise ValueError(f"path={str(path)!r} needs a .gif or .mp4 suffix")
    _check_formats((fmt,))
    if not frames:
        raise ValueError(f"no frames to write to {path}")
    if not fps > 0:
        raise ValueError(f"fps={fps} must be > 0")
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "gif":
        iio.imwrite(path, np.stack(frames), duration=round(1000.0 / fps), loop=0)
    else:
        h, w = frames[0].shape[:2]
        pad = ((0, -h % 16), (0, -w % 16), (0, 0))
        stack = np.stack([np.pad(f, pad, mode="edge") for f in frames])
        iio.imwrite(path, stack, plugin="FFMPEG", fps=fps, codec="libx264", pixelformat="yuv420p")
    return path


class _Recorder:
    """The frames of the current episode and where they go."""

    def __init__(
        self,
        config: Any,
        folder: str | Path,
        name_prefix: str,
        formats: Sequence[str],
        fps: float,
        episode_trigger: Callable[[int], bool] | None,
        renderer_kwargs: dict[str, Any],
    ) -> None:
        self.formats = _check_formats(formats)
        if not fps > 0:
            raise ValueError(f"fps={fps} must be > 0")
        self.folder = Path(folder)
        self.name_prefix = name_prefix
        self.fps = fps
        self.trigger = episode_trigger
        self.renderer = Renderer(config, "rgb_array", **renderer_kwargs)
        self.frames: list[np.ndarray] = []
        self.episode = -1
        self.recording = False
        #: Every file written, in order.
        self.written: list[Path] = []

    def start(self, snapshot: TaskSnapshot) -> None:
        self.finish()
        self.episode += 1
        self.recording = self.trigger is None or bool(self.trigger(self.episode))
        self.add(snapshot)

    def add(self, snapshot: TaskSnapshot) -> None:
        if self.recording:
            self.frames.append(self.renderer.frame(snapshot))

    def finish(self) -> list[Path]:
        """Write the current episode's files (if any frames) and forget them."""
        if not self.frames:
            return []
        stem = self.folder / f"{self.name_prefix}-{self.episode:04d}"
        paths = [
            write_video(self.frames, stem.with_suffix(f".{f}"), self.fps) for f in self.formats
        ]
        self.frames = []
        self.written.extend(paths)
        return paths


class RecordEpisode(BaseParallelWrapper):
    """Records episodes of a PettingZoo parallel env to ``{folder}/{prefix}-{k:04d}.gif|mp4``.

    Example::

        env = RecordEpisode(oet_gym.parallel_env(), "videos", formats=("gif", "mp4"))
        run_episode(env, make_policy("cbs"), seed=0)   # writes videos/episode-0000.gif/.mp4
        env.written                                     # [Path(...gif), Path(...mp4)]

    Args:
        env: A parallel OET env (any env whose infos carry ``"snapshot"``).
        folder: Output folder (created when the first file is written).
        name_prefix: File name prefix.
        formats: Any of ``"gif"``, ``"mp4"``.
        fps: Frames per second of the files (default: the env's ``render_fps``, 4, twice the
            real speed of the default 0.5 s control period).
        style: ``"schematic"`` or ``"microscope"``.
        px_per_um: Scale of the frames.
        trail_steps: Length of the fading trails (schematic).
        episode_trigger: ``trigger(episode_index) -> bool``, which episodes to record
            (default: all).

    Raises:
        ValueError: for unknown formats or style, or a bad fps.
        gymnasium.error.DependencyNotInstalled: for MP4 without imageio-ffmpeg.
    """

    def __init__(
        self,
        env: Any,
        folder: str | Path,
        *,
        name_prefix: str = "episode",
        formats: Sequence[str] = ("gif",),
        fps: float | None = None,
        style: Style = "schematic",
        px_per_um: float = DEFAULT_PX_PER_UM,
        trail_steps: int = DEFAULT_TRAIL_STEPS,
        episode_trigger: Callable[[int], bool] | None = None,
    ) -> None:
        """Wrap ``env`` (see the class docstring)."""
        super().__init__(env)
        self.recorder = _Recorder(
            env.unwrapped.config,
            folder,
            name_prefix,
            formats,
            float(fps if fps is not None else env.metadata.get("render_fps", 4)),
            episode_trigger,
            {"style": style, "px_per_um": px_per_um, "trail_steps": trail_steps},
        )

    @property
    def written(self) -> list[Path]:
        """Every file written so far."""
        return self.recorder.written

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[Any, Any], dict[Any, dict[str, Any]]]:
        """Reset the env and start recording a new episode (writing the previous one)."""
        obs, infos = self.env.reset(seed=seed, options=options)
        self.recorder.start(self.env.unwrapped.snapshot)
        return obs, infos

    def step(self, actions: dict[Any, Any]) -> tuple[Any, Any, Any, Any, dict[Any, dict[str, Any]]]:
        """Step the env, record the frame, write the files when no agent is left."""
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        self.recorder.add(self.env.unwrapped.snapshot)
        if not self.env.agents:
            paths = self.recorder.finish()
            if paths:
                for info in infos.values():
                    info["recording"] = paths
        return obs, rewards, terms, truncs, infos

    def close(self) -> None:
        """Write an unfinished episode, then close the env."""
        self.recorder.finish()
        self.env.close()


class GymRecordEpisode(gymnasium.Wrapper):
    """:class:`RecordEpisode` for the Gymnasium envs (``OET-v0``, ``OETSingle-v0``).

    Same arguments; the files are written when ``terminated or truncated``, and their paths
    go into that step's ``info["recording"]``.
    """

    def __init__(
        self,
        env: gymnasium.Env,
        folder: str | Path,
        *,
        name_prefix: str = "episode",
        formats: Sequence[str] = ("gif",),
        fps: float | None = None,
        style: Style = "schematic",
        px_per_um: float = DEFAULT_PX_PER_UM,
        trail_steps: int = DEFAULT_TRAIL_STEPS,
        episode_trigger: Callable[[int], bool] | None = None,
    ) -> None:
        """Wrap ``env`` (see :class:`RecordEpisode`)."""
        super().__init__(env)
        self.recorder = _Recorder(
            env.unwrapped.config,  # type: ignore[attr-defined]
            folder,
            name_prefix,
            formats,
            float(fps if fps is not None else env.metadata.get("render_fps", 4)),
            episode_trigger,
            {"style": style, "px_per_um": px_per_um, "trail_steps": trail_steps},
        )

    @property
    def written(self) -> list[Path]:
        """Every file written so far."""
        return self.recorder.written

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset the env and start recording a new episode (writing the previous one)."""
        obs, info = self.env.reset(**kwargs)
        self.recorder.start(info["snapshot"])
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        """Step the env, record the frame, write the files at the episode's end."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.recorder.add(info["snapshot"])
        if terminated or truncated:
            paths = self.recorder.finish()
            if paths:
                info["recording"] = paths
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        """Write an unfinished episode, then close the env."""
        self.recorder.finish()
        super().close()
