"""PettingZoo ``ParallelEnv`` over the OET task: one agent per bead."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from oet_gym.actions import N_ACTIONS
from oet_gym.config import OETConfig
from oet_gym.envs.common import (
    MASK_ARRAYS,
    RENDER_MODES,
    CellArrays,
    build_task,
    check_action,
    make_renderer,
    observation_dict_space,
)
from oet_gym.task import ACTIVE, TaskStep
from oet_gym.types import AgentID

__all__ = ["OETParallelEnv", "parallel_env"]


class OETParallelEnv(ParallelEnv):
    """Parallel manipulation of heterogeneous beads with optoelectronic tweezers.

    ## Description
    Beads of several sizes (default 10, 15 and 20 µm polystyrene) sit in ring-shaped
    virtual electrodes on a grid workspace (default 32 × 32 cells of 10 µm). Each control
    period (0.5 s) every bead's ring moves by at most one cell, dragging its bead. Beads
    must reach goals of their type (assigned within each type by periodic Kuhn–Munkres
    matching) without two rings coming closer than the interaction-safe distance of their
    pair of types, in which case a bead escapes its trap. This is the task of the paper
    "IHVIN-GAT-Based Path Planning for Parallel and Independent Manipulation of
    Heterogeneous Microtargets via OETs in Unstructured Environments" (Sec. II–III).

    ## Agents
    One per bead, ``f"{type_name}_{j}"`` (``ps10_0`` … ``ps20_5``), fixed per episode in
    ``possible_agents``. An agent leaves ``agents`` when it terminates (arrival, escape,
    collision) or is truncated.

    ## Action Space
    ``Discrete(9)``: ``0 STOP, 1 UP, 2 DOWN, 3 LEFT, 4 RIGHT, 5 UP_LEFT, 6 UP_RIGHT,
    7 DOWN_LEFT, 8 DOWN_RIGHT`` (:mod:`oet_gym.actions`; UP is row − 1).

    ## Observation Space
    ``Dict``: ``maps`` float32 ``(3, H, W)`` target-centred channels (own position, goal —
    projected onto the patch edge when outside —, occupancy with padding 1 and the other
    beads drawn with the type-pair footprint r_s); ``position`` and ``goal`` float32
    ``(row, col)``; ``bead_type`` ``Discrete(n_types)``; ``action_mask`` ``MultiBinary(9)``
    (1 = the move stays in the workspace and enters no occupied cell; STOP always 1). The
    mask is also in ``infos[agent]["action_mask"]`` (the same object). ``maps`` is a fresh
    array every step; ``position``, ``goal`` and ``action_mask`` are read-only arrays shared
    between steps and agents.

    ## Rewards
    Per agent and step: ``-step_cost + progress·(cells gained towards the goal)
    + arrival·[arrived] + failure·[escaped or collided]`` (``RewardConfig``; defaults
    0.01, 0.1, 1, −1).

    ## Starting State
    Random feasible starts (pairwise at least r_s apart) unless ``starts_um`` is given;
    goals from ``pattern`` (default ``"random"``) or ``goals_um``.

    ## Episode End
    An agent terminates on arrival (it then stays as a fixed obstacle) or on failure;
    ``infos[agent]["event"]`` is ``"arrived"``, ``"escape"``, ``"collision"`` or ``"none"``.
    All remaining agents are truncated after ``max_steps`` (default 200).

    ## Arguments
    ``parallel_env(config=None, render_mode=None, **overrides)``: any :class:`OETConfig`
    field as a keyword (``bead_counts=(4, 4, 4)``, ``backend="kinematic"``, ``physics={...}``);
    unknown keys raise ``ValueError``. ``render_mode``: ``"rgb_array"`` (schematic frames),
    ``"microscope"`` (camera-style frames), ``"ansi"`` (text) or ``"human"`` (a pygame window,
    drawn at every reset and step); see :class:`oet_gym.render.Renderer`.

    ## Version History
    * v0: initial release.
    """

    metadata = {  # noqa: RUF012 - PettingZoo convention
        "name": "oet_v0",
        "render_modes": list(RENDER_MODES),
        "render_fps": 4,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        config: OETConfig | dict[str, Any] | None = None,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        """Build the env from a config and/or keyword overrides (see the class docstring)."""
        self.config, self.task = build_task(config, render_mode, overrides)
        self.backend = self.task.backend
        self.render_mode = render_mode
        self._renderer = make_renderer(self.config, render_mode)
        self.possible_agents: list[AgentID] = list(self.config.agent_ids)
        self.agents: list[AgentID] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._obs_space = observation_dict_space(self.config)
        self._act_space = spaces.Discrete(N_ACTIONS)
        self._obs_spaces = {a: self._obs_space for a in self.possible_agents}
        self._act_spaces = {a: self._act_space for a in self.possible_agents}
        self.observation_spaces = self._obs_spaces
        self.action_spaces = self._act_spaces
        self._np_random: np.random.Generator | None = None
        self._last: TaskStep | None = None
        self._types = list(self.config.agent_types)
        self._cell_arrays = CellArrays(self.config.grid_shape[1])
        self._goal_keys: tuple[np.ndarray | None, list[int]] = (None, [])

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: AgentID) -> spaces.Space:
        """The observation space of ``agent`` (the same object every call)."""
        return self._obs_spaces[agent]

    def action_space(self, agent: AgentID) -> spaces.Space:
        """The action space of ``agent`` (the same object every call)."""
        return self._act_spaces[agent]

    @property
    def np_random(self) -> np.random.Generator:
        """The env's random generator (seeded on the first ``reset``)."""
        if self._np_random is None:
            self._np_random, _ = seeding.np_random()
        return self._np_random

    # ------------------------------------------------------------------ API
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[AgentID, Any], dict[AgentID, dict[str, Any]]]:
        """Start an episode; ``seed`` reseeds the env's generator."""
        if seed is not None or self._np_random is None:
            self._np_random, _ = seeding.np_random(seed)
        result = self.task.reset(self.np_random)
        self._last = result
        if self._renderer is not None:
            self._renderer.update(result.snapshot)
        self.agents = list(self.possible_agents)
        return self._pack(result, self.agents)

    def step(
        self, actions: dict[AgentID, Any]
    ) -> tuple[
        dict[AgentID, Any],
        dict[AgentID, float],
        dict[AgentID, bool],
        dict[AgentID, bool],
        dict[AgentID, dict[str, Any]],
    ]:
        """Move every active agent's trap by its action (missing agents STOP).

        Raises:
            RuntimeError: before ``reset`` or after the episode has ended.
            ValueError: for an unknown agent id or an invalid action (nothing changes).
        """
        if self._last is None:
            raise RuntimeError("step() called before reset()")
        if not self.agents:
            raise RuntimeError(
                "step() called after the episode ended (no agents left); call reset()"
            )
        if not isinstance(actions, dict):
            raise ValueError(
                f"actions must be a dict {{agent_id: action}}, got {type(actions).__name__}"
            )
        index = self._index
        joint = [0] * len(self.possible_agents)
        for agent, action in actions.items():
            i = index.get(agent)
            if i is None:
                raise ValueError(f"unknown agent id {agent!r}; agents are {self.possible_agents}")
            if type(action) is not int or not 0 <= action < N_ACTIONS:
                action = check_action(action, agent)  # plain ints in range need no call
            joint[i] = action
        acting = self.agents
        result = self.task.step(np.array(joint, dtype=np.int64), self.np_random)
        self._last = result
        if self._renderer is not None:
            self._renderer.update(result.snapshot)
        obs, infos = self._pack(result, acting)
        reward_list = result.rewards.tolist()
        terminated = result.terminated.tolist()
        truncated = result.truncated
        rewards = {}
        terminations = {}
        truncations = {}
        for a in acting:
            i = index[a]
            rewards[a] = reward_list[i]
            terminations[a] = term = terminated[i]
            truncations[a] = truncated and not term
        if truncated:
            self.agents = []
        else:
            status = result.snapshot.status.tolist()
            self.agents = [a for a in acting if status[index[a]] == ACTIVE]
        return obs, rewards, terminations, truncations, infos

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

    def state(self) -> np.ndarray:
        """Global state: ``(N, 3, H, W)`` maps of every bead (target-centred)."""
        if self._last is None:
            raise RuntimeError("state() called before reset()")
        return self._last.maps.copy()

    @property
    def snapshot(self):
        """The latest :class:`~oet_gym.task.snapshot.TaskSnapshot` (read-only)."""
        return None if self._last is None else self._last.snapshot

    # ------------------------------------------------------------------ packing
    def _pack(
        self, result: TaskStep, agents: list[AgentID]
    ) -> tuple[dict[AgentID, dict[str, Any]], dict[AgentID, dict[str, Any]]]:
        """Observations and infos of ``agents``.

        Maps are row views of the step's fresh array; positions, goals and masks are
        read-only arrays shared between steps, agents, and observations and infos.
        """
        snap = result.snapshot
        cell_arrays = self._cell_arrays
        positions = cell_arrays.keys_of(snap.cells)
        if self._goal_keys[0] is not snap.goals:  # goals change only with the assignment
            self._goal_keys = (snap.goals, cell_arrays.keys_of(snap.goals))
        goals = self._goal_keys[1]
        maps = list(result.maps)
        masks = result.mask_codes.tolist()
        invalid = result.invalid_action.tolist()
        events = result.events
        types = self._types
        index = self._index
        obs = {}
        infos = {}
        for a in agents:
            i = index[a]
            mask = MASK_ARRAYS[masks[i]]
            obs[a] = {
                "maps": maps[i],
                "position": cell_arrays[positions[i]],
                "goal": cell_arrays[goals[i]],
                "bead_type": types[i],
                "action_mask": mask,
            }
            infos[a] = {
                "event": events[i],
                "action_mask": mask,
                "invalid_action": invalid[i],
                "snapshot": snap,
            }
        return obs, infos


def parallel_env(
    config: OETConfig | dict[str, Any] | None = None,
    render_mode: str | None = None,
    **overrides: Any,
) -> OETParallelEnv:
    """The PettingZoo ParallelEnv (see :class:`OETParallelEnv`)."""
    return OETParallelEnv(config, render_mode=render_mode, **overrides)
