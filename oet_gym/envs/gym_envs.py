"""Gymnasium envs: ``OET-v0`` (all beads, centralised) and ``OETSingle-v0`` (one bead)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from oet_gym.actions import N_ACTIONS
from oet_gym.config import OETConfig
from oet_gym.envs.common import (
    RENDER_MODES,
    build_task,
    check_action,
    make_renderer,
    observation_dict_space,
)
from oet_gym.task import ACTIVE, TaskStep
from oet_gym.task.occupancy import N_CHANNELS

__all__ = ["OETEnv", "OETSingleEnv"]

_METADATA: dict[str, Any] = {"render_modes": list(RENDER_MODES), "render_fps": 4}


class _TaskEnv(gym.Env):
    """Shared set-up of the Gymnasium adapters."""

    metadata = _METADATA

    def __init__(
        self,
        config: OETConfig | dict[str, Any] | None,
        render_mode: str | None,
        overrides: dict[str, Any],
    ) -> None:
        self.config, self.task = build_task(config, render_mode, overrides)
        self.backend = self.task.backend
        self.render_mode = render_mode
        self._renderer = make_renderer(self.config, render_mode)
        self._last: TaskStep | None = None
        self._done = True

    def render(self) -> np.ndarray | str | None:
        """The current state as a frame, text, or in the window (:class:`~oet_gym.render.Renderer`).

        ``rgb_array`` and ``microscope``: an RGB frame; ``ansi``: a text grid; ``human``:
        drawn in the window, returns None.
        """
        if self._renderer is None or self._last is None:
            return None
        return self._renderer.render(self._last.snapshot)

    def close(self) -> None:
        """Release the backend and close the window."""
        if self._renderer is not None:
            self._renderer.close()
        self.backend.close()

    def _shown(self, result: TaskStep) -> TaskStep:
        """Hand ``result``'s snapshot to the renderer (trails; the window in human mode)."""
        if self._renderer is not None:
            self._renderer.update(result.snapshot)
        return result

    def _check_running(self) -> None:
        if self._last is None:
            raise RuntimeError("step() called before reset()")
        if self._done:
            raise RuntimeError("step() called after the episode ended; call reset()")


class OETEnv(_TaskEnv):
    """All beads of an OET task controlled jointly (centralised).

    ## Description
    The task of :class:`oet_gym.envs.parallel.OETParallelEnv` with one joint action.

    ## Action Space
    ``MultiDiscrete([9] * N)``: one action (:mod:`oet_gym.actions`) per bead in agent
    order; entries of beads that are done are ignored.

    ## Observation Space
    ``Dict`` of per-bead arrays stacked in agent order: ``maps`` ``(N, 3, H, W)``,
    ``position`` / ``goal`` ``(N, 2)`` float32 cells, ``bead_type``
    ``MultiDiscrete([n_types] * N)``, ``action_mask`` ``MultiBinary((N, 9))``, ``active``
    ``MultiBinary(N)``.

    ## Rewards
    The sum of the per-bead rewards.

    ## Starting State
    As the parallel env.

    ## Episode End
    Terminated when no bead is active; truncated after ``max_steps``. ``info["events"]``
    lists every bead's event of the step; ``info["snapshot"]`` is the TaskSnapshot.

    ## Arguments
    ``gymnasium.make("OET-v0", **config_fields)``; ``render_mode`` ``"rgb_array"``,
    ``"microscope"``, ``"ansi"`` or ``"human"`` (see :class:`oet_gym.render.Renderer`).

    ## Version History
    * v0: initial release.
    """

    def __init__(
        self,
        config: OETConfig | dict[str, Any] | None = None,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        """Build the env (see the class docstring)."""
        super().__init__(config, render_mode, overrides)
        n = self.config.n_beads
        h, w = self.config.grid_shape
        hi = np.tile(np.array([h - 1, w - 1], dtype=np.float32), (n, 1))
        self.observation_space = spaces.Dict(
            {
                "maps": spaces.Box(0.0, 1.0, (n, N_CHANNELS, h, w), np.float32),
                "position": spaces.Box(np.zeros_like(hi), hi, dtype=np.float32),
                "goal": spaces.Box(np.zeros_like(hi), hi, dtype=np.float32),
                "bead_type": spaces.MultiDiscrete([self.config.n_types] * n),
                "action_mask": spaces.MultiBinary((n, N_ACTIONS)),
                "active": spaces.MultiBinary(n),
            }
        )
        self.action_space = spaces.MultiDiscrete([N_ACTIONS] * n)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start an episode."""
        super().reset(seed=seed)
        self._last = self._shown(self.task.reset(self.np_random))
        self._done = False
        return self._obs(self._last), self._info(self._last)

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Apply one joint action.

        Raises:
            RuntimeError: before ``reset`` or after the episode ended.
            ValueError: for an action of the wrong shape or out of range (nothing changes).
        """
        self._check_running()
        n = self.config.n_beads
        if isinstance(action, np.ndarray):
            shape, items = action.shape, list(action.reshape(-1)) if action.ndim == 1 else []
        elif isinstance(action, list | tuple):
            shape, items = (len(action),), list(action)
        else:
            raise ValueError(
                f"action must have shape ({n},) (one int per bead), "
                f"got {type(action).__name__} {action!r}"
            )
        if shape != (n,):
            raise ValueError(f"action must have shape ({n},) (one per bead), got {shape}")
        joint = np.array(
            [check_action(a, self.config.agent_ids[i]) for i, a in enumerate(items)], dtype=np.int64
        )
        result = self._shown(self.task.step(joint, self.np_random))
        self._last = result
        active = result.snapshot.status == ACTIVE
        terminated = not active.any()
        truncated = bool(result.truncated and not terminated)
        self._done = terminated or truncated
        return (
            self._obs(result),
            float(result.rewards.sum()),
            terminated,
            truncated,
            self._info(result),
        )

    def _obs(self, r: TaskStep) -> dict[str, np.ndarray]:
        s = r.snapshot
        return {
            "maps": r.maps,
            "position": s.cells.astype(np.float32),
            "goal": s.goals.astype(np.float32),
            "bead_type": s.agent_types.astype(np.int64),
            "action_mask": r.action_mask,
            "active": (s.status == ACTIVE).astype(np.int8),
        }

    def _info(self, r: TaskStep) -> dict[str, Any]:
        return {
            "events": r.events,
            "action_mask": r.action_mask,
            "invalid_action": r.invalid_action,
            "snapshot": r.snapshot,
        }


class OETSingleEnv(_TaskEnv):
    """One bead plans among the others, which are held still (the paper's single-target task).

    ## Description
    At every reset one bead is drawn at random (from the env's generator) to be
    controlled; every other bead keeps its trap still and acts as an obstacle
    (Fig. 7a–c of the paper).

    ## Action Space
    ``Discrete(9)`` (:mod:`oet_gym.actions`).

    ## Observation Space
    The per-agent ``Dict`` of the parallel env for the controlled bead.

    ## Rewards
    The controlled bead's reward.

    ## Starting State
    As the parallel env; ``info["agent"]`` names the controlled bead.

    ## Episode End
    Terminated when the controlled bead arrives, escapes or collides
    (``info["event"]``); truncated after ``max_steps``.

    ## Arguments
    ``gymnasium.make("OETSingle-v0", **config_fields)``; ``render_mode`` ``"rgb_array"``,
    ``"microscope"``, ``"ansi"`` or ``"human"`` (see :class:`oet_gym.render.Renderer`).

    ## Version History
    * v0: initial release.
    """

    def __init__(
        self,
        config: OETConfig | dict[str, Any] | None = None,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        """Build the env (see the class docstring)."""
        super().__init__(config, render_mode, overrides)
        self.observation_space = observation_dict_space(self.config)
        self.action_space = spaces.Discrete(N_ACTIONS)
        self.agent_index = 0

    @property
    def agent(self) -> str:
        """Id of the controlled bead."""
        return self.config.agent_ids[self.agent_index]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start an episode and draw the controlled bead."""
        super().reset(seed=seed)
        self._last = self._shown(self.task.reset(self.np_random))
        self.agent_index = int(self.np_random.integers(self.config.n_beads))
        self._done = False
        return self._obs(self._last), self._info(self._last)

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Move the controlled bead; the others STOP.

        Raises:
            RuntimeError: before ``reset`` or after the episode ended.
            ValueError: for an invalid action (nothing changes).
        """
        self._check_running()
        joint = np.zeros(self.config.n_beads, dtype=np.int64)
        joint[self.agent_index] = check_action(action, self.agent)
        result = self._shown(self.task.step(joint, self.np_random))
        self._last = result
        i = self.agent_index
        terminated = bool(result.snapshot.status[i] != ACTIVE)
        truncated = bool(result.truncated and not terminated)
        self._done = terminated or truncated
        return (
            self._obs(result),
            float(result.rewards[i]),
            terminated,
            truncated,
            self._info(result),
        )

    def _obs(self, r: TaskStep) -> dict[str, Any]:
        s, i = r.snapshot, self.agent_index
        return {
            "maps": r.maps[i],
            "position": s.cells[i].astype(np.float32),
            "goal": s.goals[i].astype(np.float32),
            "bead_type": int(s.agent_types[i]),
            "action_mask": r.action_mask[i],
        }

    def _info(self, r: TaskStep) -> dict[str, Any]:
        i = self.agent_index
        return {
            "agent": self.agent,
            "event": r.events[i],
            "action_mask": r.action_mask[i],
            "invalid_action": bool(r.invalid_action[i]),
            "snapshot": r.snapshot,
        }
