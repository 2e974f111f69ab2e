"""Pieces shared by the env adapters: spaces, action checks, rendering dispatch."""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
from gymnasium import spaces

from oet_gym.actions import N_ACTIONS
from oet_gym.backends import make_backend
from oet_gym.config import OETConfig, make_config
from oet_gym.render import RENDER_MODES, Renderer, render_ansi, render_microscope, render_rgb
from oet_gym.task.core import OETTask
from oet_gym.task.occupancy import N_CHANNELS
from oet_gym.task.snapshot import TaskSnapshot


def observation_dict_space(config: OETConfig) -> spaces.Dict:
    """The per-agent observation space (see :class:`oet_gym.envs.parallel.OETParallelEnv`)."""
    h, w = config.grid_shape
    hi = np.array([h - 1, w - 1], dtype=np.float32)
    return spaces.Dict(
        {
            "maps": spaces.Box(0.0, 1.0, (N_CHANNELS, h, w), np.float32),
            "position": spaces.Box(np.zeros(2, np.float32), hi, dtype=np.float32),
            "goal": spaces.Box(np.zeros(2, np.float32), hi, dtype=np.float32),
            "bead_type": spaces.Discrete(config.n_types),
            "action_mask": spaces.MultiBinary(N_ACTIONS),
        }
    )


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


#: Every action mask as a read-only int8 array, indexed by its bits (bit ``a`` = action
#: ``a`` allowed; :attr:`oet_gym.task.core.TaskStep.mask_codes`). Observations share them.
MASK_ARRAYS = tuple(
    _frozen(np.array([(code >> a) & 1 for a in range(N_ACTIONS)], dtype=np.int8))
    for code in range(1 << N_ACTIONS)
)


class CellArrays(dict):
    """Read-only float32 ``(row, col)`` arrays by flat cell index ``row * cols + col``.

    Made on first use and shared by every observation that names the cell.
    """

    def __init__(self, cols: int) -> None:
        """An empty table for a grid of ``cols`` columns."""
        super().__init__()
        self.cols = cols
        self.weights = np.array([cols, 1], dtype=np.int64)

    def __missing__(self, key: int) -> np.ndarray:
        """Make, keep and return the array of cell ``key``."""
        arr = _frozen(np.array(divmod(key, self.cols), dtype=np.float32))
        self[key] = arr
        return arr

    def keys_of(self, cells: np.ndarray) -> list[int]:
        """Flat indices of ``(N, 2)`` cells, as a list."""
        return (cells @ self.weights).tolist()


_FAST_INT = (int, np.int64, np.int32)


def build_task(
    config: OETConfig | dict[str, Any] | None, render_mode: str | None, overrides: dict[str, Any]
) -> tuple[OETConfig, OETTask]:
    """The validated config and the task (over its backend) that every env adapter wraps.

    Raises:
        ValueError: for an invalid config or render mode.
    """
    cfg = make_config(config, **overrides)
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(
            f"render_mode={render_mode!r} is invalid: allowed {list(RENDER_MODES)} or None"
        )
    return cfg, OETTask(cfg, make_backend(cfg))


def check_action(action: Any, who: str) -> int:
    """Return ``action`` as an int in ``[0, 9)`` or raise ValueError naming ``who``."""
    if type(action) in _FAST_INT and 0 <= action < N_ACTIONS:
        return int(action)
    value = action
    if isinstance(value, np.ndarray):
        if value.shape not in ((), (1,)):
            raise ValueError(
                f"action for {who} must be a single integer, got an array of shape {value.shape}"
            )
        value = value.reshape(()).item()
    if isinstance(value, bool | np.bool_):
        raise ValueError(
            f"action for {who} must be an integer in [0, {N_ACTIONS}), got the bool {action!r}"
        )
    if not isinstance(value, numbers.Integral):
        if isinstance(value, numbers.Real) and float(value).is_integer():
            value = int(float(value))
        else:
            raise ValueError(
                f"action for {who} must be an integer in [0, {N_ACTIONS}), got {action!r}"
            )
    value = int(value)
    if not 0 <= value < N_ACTIONS:
        raise ValueError(f"action for {who} must be an integer in [0, {N_ACTIONS}), got {value}")
    return value


def render_frame(mode: str, config: OETConfig, snapshot: TaskSnapshot) -> np.ndarray | str:
    """One frame of ``snapshot`` in ``mode`` without trails or window (``human``: RGB)."""
    if mode == "ansi":
        return render_ansi(snapshot)
    if mode == "microscope":
        return render_microscope(config, snapshot)
    return render_rgb(config, snapshot)


def make_renderer(config: OETConfig, render_mode: str | None) -> Renderer | None:
    """The env's :class:`~oet_gym.render.Renderer` for ``render_mode`` (None for None)."""
    return None if render_mode is None else Renderer(config, render_mode)
