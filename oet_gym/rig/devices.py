"""Device protocols of the rig and their drivers: camera, projector, stage.

Protocols (what :class:`~oet_gym.rig.backend.RigBackend` needs):

* :class:`Camera`: ``grab() -> Frame`` (an image and the time it was taken);
* :class:`Projector`: ``show(image)`` and ``blank()``, with its ``resolution``;
* :class:`Stage` (optional): ``move_to(xyz)`` and ``position()``, µm.

Drivers: :class:`OpenCVCamera` (``cv2.VideoCapture`` on a device index or a video file),
:class:`ReplayCamera` (recorded frames from memory or an ``.npz`` file),
:class:`PygameProjector` (a borderless full-screen window on a chosen display) and
:class:`NullStage`. Every device releases its hardware in ``close()`` and is a context
manager. The simulated devices are in :mod:`oet_gym.rig.simulated`.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "Camera",
    "CameraError",
    "Frame",
    "NullStage",
    "OpenCVCamera",
    "Projector",
    "PygameProjector",
    "ReplayCamera",
    "Stage",
    "check_frame",
    "save_frames",
]


class CameraError(RuntimeError):
    """The camera did not deliver a frame (timeout, unplugged, end of a recording)."""


@dataclass(frozen=True)
class Frame:
    """One camera image.

    Attributes:
        image: ``(H, W)`` grayscale or ``(H, W, 3)`` BGR image, uint8 or uint16.
        timestamp_s: When it was taken, s (monotonic clock on hardware, world time in
            simulation).
        index: Frame counter of the camera (consecutive unless frames were dropped).
    """

    image: np.ndarray
    timestamp_s: float
    index: int


def check_frame(image: object, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Return ``image`` as an ndarray if it is a usable camera frame, else raise.

    Args:
        image: The frame's pixels.
        shape: Expected ``(H, W)``, if known (e.g. the calibration's camera size).

    Raises:
        ValueError: naming what is wrong (type, dtype, dimensions, size).
    """
    if not isinstance(image, np.ndarray):
        raise ValueError(f"camera frame must be a numpy array, got {type(image).__name__}")
    if image.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"camera frame must be uint8 or uint16, got dtype {image.dtype}")
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] in (1, 3))):
        raise ValueError(
            f"camera frame must be (H, W) grayscale or (H, W, 3) BGR, got shape {image.shape}"
        )
    if image.shape[0] < 16 or image.shape[1] < 16:
        raise ValueError(f"camera frame of shape {image.shape} is too small (min 16×16)")
    if shape is not None and image.shape[:2] != tuple(shape):
        raise ValueError(
            f"camera frame is {image.shape[1]}×{image.shape[0]} px but the calibration is for "
            f"{shape[1]}×{shape[0]} px"
        )
    return image


@runtime_checkable
class Camera(Protocol):
    """A source of frames."""

    def grab(self) -> Frame:
        """The next frame.

        Raises:
            CameraError: if no frame came (the rig treats this as a dropped frame).
        """
        ...

    def close(self) -> None:
        """Release the device."""
        ...


@runtime_checkable
class Projector(Protocol):
    """Shows images on the chip (through the DMD and the objective)."""

    #: ``(width, height)`` in projector pixels.
    resolution: tuple[int, int]

    def show(self, image: np.ndarray) -> None:
        """Display ``image`` (``(height, width)`` uint8, 0 dark … 255 lit)."""
        ...

    def blank(self) -> None:
        """Switch all light off."""
        ...

    def close(self) -> None:
        """Blank and release the device."""
        ...


@runtime_checkable
class Stage(Protocol):
    """A motorised three-axis stage carrying the chip."""

    def move_to(self, position_um: Sequence[float]) -> None:
        """Move to ``(x, y, z)`` µm (blocking)."""
        ...

    def position(self) -> tuple[float, float, float]:
        """Current ``(x, y, z)`` µm."""
        ...

    def close(self) -> None:
        """Release the device."""
        ...


class _Closing:
    """``with`` support: ``__exit__`` calls ``close()``."""

    def close(self) -> None:  # pragma: no cover - overridden
        """Release the device."""

    def __enter__(self) -> Any:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class OpenCVCamera(_Closing):
    """A camera (device index) or a video file through ``cv2.VideoCapture``.

    Args:
        source: Device index (``0`` for the first camera) or path of a video file.
        width: Requested frame width in pixels (devices only; None keeps the default).
        height: Requested frame height.
        fps: Requested frame rate (devices only).
        grayscale: Return ``(H, W)`` grayscale frames instead of BGR.

    Raises:
        CameraError: if the device or file cannot be opened.
    """

    def __init__(
        self,
        source: int | str | os.PathLike[str] = 0,
        *,
        width: int | None = None,
        height: int | None = None,
        fps: float | None = None,
        grayscale: bool = True,
    ) -> None:
        import cv2

        self._cv2 = cv2
        self.source = source
        src = source if isinstance(source, int) else os.fspath(source)
        self._cap = cv2.VideoCapture(src)
        if not self._cap.isOpened():
            self._cap.release()
            raise CameraError(f"OpenCVCamera: cannot open {source!r}")
        if width is not None:
            self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height is not None:
            self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        if fps is not None:
            self._cap.set(cv2.CAP_PROP_FPS, fps)
        self.grayscale = grayscale
        self._index = 0
        self._open = True

    @property
    def fps(self) -> float:
        """The frame rate the device or file reports (0 when unknown)."""
        return float(self._cap.get(self._cv2.CAP_PROP_FPS)) if self._open else 0.0

    def grab(self) -> Frame:
        """The next frame (monotonic timestamp).

        Raises:
            CameraError: when closed, at the end of a file, or when the device fails.
        """
        if not self._open:
            raise CameraError("OpenCVCamera: grab() after close()")
        ok, image = self._cap.read()
        stamp = time.monotonic()
        if not ok or image is None:
            raise CameraError(f"OpenCVCamera: no frame from {self.source!r}")
        if self.grayscale and image.ndim == 3:
            image = self._cv2.cvtColor(image, self._cv2.COLOR_BGR2GRAY)
        self._index += 1
        return Frame(image, stamp, self._index - 1)

    def close(self) -> None:
        """Release the capture (idempotent)."""
        if self._open:
            self._cap.release()
            self._open = False


class ReplayCamera(_Closing):
    """Plays recorded frames (from memory or a :func:`save_frames` ``.npz`` file).

    Args:
        frames: A sequence of images, or the path of an ``.npz`` with ``frames``
            (``(T, H, W)`` or ``(T, H, W, 3)``) and optionally ``timestamps_s``.
        timestamps_s: One time per frame (default ``index / fps``).
        fps: Frame rate for the default timestamps.
        loop: Start again after the last frame instead of raising :class:`CameraError`.
        realtime: Wait (monotonic clock) so frames come no faster than ``fps``.

    Raises:
        ValueError: on no frames, frames that are not valid camera images
            (:func:`check_frame`), frames of different shapes, or a timestamp count that
            differs from the frame count.
    """

    def __init__(
        self,
        frames: Sequence[np.ndarray] | np.ndarray | str | os.PathLike[str],
        *,
        timestamps_s: Sequence[float] | None = None,
        fps: float = 30.0,
        loop: bool = False,
        realtime: bool = False,
    ) -> None:
        if isinstance(frames, str | os.PathLike):
            path = Path(frames)
            with np.load(path) as data:
                if "frames" not in data:
                    raise ValueError(f"{path}: no 'frames' array (written by save_frames?)")
                stack = data["frames"]
                if timestamps_s is None and "timestamps_s" in data:
                    timestamps_s = data["timestamps_s"].tolist()
            frames = list(stack)
        images = [check_frame(np.asarray(f)) for f in frames]
        if not images:
            raise ValueError("ReplayCamera needs at least one frame")
        if any(f.shape != images[0].shape for f in images):
            raise ValueError("ReplayCamera: all frames must have the same shape")
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        if timestamps_s is None:
            stamps = [i / fps for i in range(len(images))]
        else:
            stamps = [float(t) for t in timestamps_s]
            if len(stamps) != len(images):
                raise ValueError(f"{len(stamps)} timestamps for {len(images)} frames")
        self.frames = images
        self.timestamps_s = stamps
        self.fps = fps
        self.loop = loop
        self.realtime = realtime
        self._next = 0
        self._start: float | None = None
        self._closed = False

    def __len__(self) -> int:
        return len(self.frames)

    def grab(self) -> Frame:
        """The next recorded frame.

        Raises:
            CameraError: after the last frame (unless ``loop``) or after ``close()``.
        """
        if self._closed:
            raise CameraError("ReplayCamera: grab() after close()")
        n = len(self.frames)
        if self._next >= n and not self.loop:
            raise CameraError(f"ReplayCamera: end of the recording ({n} frames)")
        i = self._next % n
        lap = self._next // n
        period = self.timestamps_s[-1] - self.timestamps_s[0] + 1.0 / self.fps
        stamp = self.timestamps_s[i] + lap * period
        if self.realtime:
            now = time.monotonic()
            if self._start is None:
                self._start = now - stamp
            wait = self._start + stamp - now
            if wait > 0:
                time.sleep(wait)
        self._next += 1
        return Frame(self.frames[i], stamp, self._next - 1)

    def close(self) -> None:
        """Stop playing."""
        self._closed = True


def save_frames(
    path: str | os.PathLike[str], frames: Sequence[Frame] | Sequence[np.ndarray]
) -> Path:
    """Write frames to an ``.npz`` that :class:`ReplayCamera` plays back.

    Raises:
        ValueError: on no frames or invalid images.
    """
    if not frames:
        raise ValueError("save_frames: no frames")
    images, stamps = [], []
    for i, f in enumerate(frames):
        if isinstance(f, Frame):
            images.append(check_frame(f.image))
            stamps.append(f.timestamp_s)
        else:
            images.append(check_frame(np.asarray(f)))
            stamps.append(float(i))
    out = Path(path)
    np.savez_compressed(out, frames=np.stack(images), timestamps_s=np.array(stamps))
    return out if out.suffix == ".npz" else out.with_suffix(out.suffix + ".npz")


class PygameProjector(_Closing):
    """The projector as a borderless full-screen pygame window on a chosen display.

    The DMD projector is an extra monitor of the computer; images are shown 1:1 (no
    scaling), grey levels as given. Opened on construction, blanked and closed by
    :meth:`close`.

    Args:
        display: Index of the display (monitor) to use.
        resolution: ``(width, height)`` of the projector; default the display's size.
        fullscreen: Borderless full-screen window (False: an ordinary window, for testing
            on a desktop).

    Raises:
        RuntimeError: if pygame is missing or the window cannot be opened.
    """

    def __init__(
        self,
        display: int = 1,
        *,
        resolution: tuple[int, int] | None = None,
        fullscreen: bool = True,
    ) -> None:
        try:
            os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
            import pygame
        except ImportError as err:
            raise RuntimeError(
                "PygameProjector needs pygame: pip install 'oet-gym[render]'"
            ) from err
        self._pg = pygame
        try:
            pygame.display.init()
            n_displays = pygame.display.get_num_displays()
            if not 0 <= display < n_displays:
                raise RuntimeError(f"display={display} but there are {n_displays} display(s)")
            if resolution is None:
                resolution = tuple(pygame.display.get_desktop_sizes()[display])  # type: ignore[assignment]
            assert resolution is not None
            flags = pygame.NOFRAME | (pygame.FULLSCREEN if fullscreen else 0)
            self._screen = pygame.display.set_mode(resolution, flags, display=display)
        except pygame.error as err:
            pygame.display.quit()
            raise RuntimeError(f"PygameProjector: cannot open display {display}: {err}") from err
        pygame.mouse.set_visible(False)
        self.resolution = (int(resolution[0]), int(resolution[1]))
        self.display = display
        self._open = True
        self.blank()

    def show(self, image: np.ndarray) -> None:
        """Show a ``(height, width)`` uint8 image.

        Raises:
            ValueError: on a wrong shape or dtype.
            RuntimeError: after ``close()``.
        """
        if not self._open:
            raise RuntimeError("PygameProjector: show() after close()")
        w, h = self.resolution
        if not isinstance(image, np.ndarray) or image.shape != (h, w) or image.dtype != np.uint8:
            got = image.shape if isinstance(image, np.ndarray) else type(image).__name__
            raise ValueError(f"projector image must be ({h}, {w}) uint8, got {got}")
        rgb = np.repeat(image.T[..., None], 3, axis=2)
        self._pg.surfarray.blit_array(self._screen, rgb)
        self._pg.event.pump()
        self._pg.display.flip()

    def blank(self) -> None:
        """All pixels black."""
        if self._open:
            self._screen.fill((0, 0, 0))
            self._pg.display.flip()

    def close(self) -> None:
        """Blank, then close the window (idempotent)."""
        if self._open:
            self.blank()
            self._pg.display.quit()
            self._open = False


class NullStage(_Closing):
    """A stage that does not exist: remembers the commanded position, moves nothing."""

    def __init__(self) -> None:
        self._position = (0.0, 0.0, 0.0)

    def move_to(self, position_um: Sequence[float]) -> None:
        """Record the position.

        Raises:
            ValueError: unless three finite numbers are given.
        """
        p = np.asarray(position_um, dtype=np.float64)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ValueError(f"stage position must be 3 finite numbers (x, y, z) µm, got {p}")
        self._position = (float(p[0]), float(p[1]), float(p[2]))

    def position(self) -> tuple[float, float, float]:
        """The last commanded position."""
        return self._position

    def close(self) -> None:
        """Nothing to release."""
