"""Vector envs of ``OET-v0`` and ``OETSingle-v0``: N tasks stepped in one process.

``gymnasium.make_vec("OET-v0", num_envs=8)`` builds :class:`OETVectorEnv` (the ids'
``vector_entry_point``); ``vectorization_mode="sync"`` / ``"async"`` still give Gymnasium's
``SyncVectorEnv`` / ``AsyncVectorEnv`` over the single envs.

What makes it faster than ``SyncVectorEnv`` (``benchmarks/rl_throughput.py``): the tasks
are stepped directly (one range check of the whole action batch instead of one per bead,
no env-checker wrappers) and their results are written into preallocated batch arrays; the
info dict holds only arrays (event codes, invalid actions; the snapshots are in
:attr:`OETVectorEnv.snapshots`) instead of Gymnasium's per-key object arrays. The task
logic itself stays per env: its kernels work on one world at a time.

Observations, rewards, terminations and truncations equal those of the single envs given
the same seeds (sub-env ``i`` is reset with ``seed + i``) and actions. Autoreset is
Gymnasium's default ``NEXT_STEP`` mode: the step after an episode ends resets that sub-env
(its action is ignored, reward 0).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from oet_gym.actions import N_ACTIONS
from oet_gym.config import OETConfig
from oet_gym.envs.gym_envs import OETEnv, OETSingleEnv
from oet_gym.task import ACTIVE, TaskStep

__all__ = ["OETSingleVectorEnv", "OETVectorEnv"]

_EVENT_CODES = {"none": 0, "arrived": 1, "escape": 2, "collision": 3}


class OETVectorEnv(VectorEnv):
    """``num_envs`` copies of ``OET-v0`` (all beads, joint action) in one process.

    ``info``: ``"event"`` ``(num_envs, N)`` int8 codes (0 none, 1 arrived, 2 escape,
    3 collision) and ``"invalid_action"`` ``(num_envs, N)`` bool, each with its ``"_key"``
    mask (all True).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}  # noqa: RUF012
    _single_cls: type = OETEnv
    _obs: dict[str, np.ndarray]
    _events: np.ndarray
    _invalid: np.ndarray
    _index: np.ndarray

    def __init__(
        self,
        num_envs: int,
        config: OETConfig | dict[str, Any] | None = None,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        """Build ``num_envs`` tasks of one config (``render_mode`` must be None).

        Raises:
            ValueError: for ``num_envs < 1``, a render mode, or an invalid config.
        """
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r} is invalid: allowed an integer >= 1")
        if render_mode is not None:
            raise ValueError(
                "the vector env does not render: use vectorization_mode='sync' for render_mode"
            )
        self.envs = [self._single_cls(config, **overrides) for _ in range(num_envs)]
        first = self.envs[0]
        self.config: OETConfig = first.config
        self.num_envs = num_envs
        self.render_mode = None
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._tasks = [e.task for e in self.envs]
        self._rngs: list[np.random.Generator | None] = [None] * num_envs
        self._last: list[TaskStep | None] = [None] * num_envs
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._alloc()

    # ------------------------------------------------------------------ buffers
    def _alloc(self) -> None:
        n, cfg = self.num_envs, self.config
        b = cfg.n_beads
        h, w = cfg.grid_shape
        self._obs = {
            "maps": np.zeros((n, b, 3, h, w), np.float32),
            "position": np.zeros((n, b, 2), np.float32),
            "goal": np.zeros((n, b, 2), np.float32),
            "bead_type": np.zeros((n, b), np.int64),
            "action_mask": np.zeros((n, b, N_ACTIONS), np.int8),
            "active": np.zeros((n, b), np.int8),
        }
        self._events = np.zeros((n, b), np.int8)
        self._invalid = np.zeros((n, b), bool)

    def _write(self, i: int, r: TaskStep) -> None:
        s, o = r.snapshot, self._obs
        o["maps"][i] = r.maps
        o["position"][i] = s.cells
        o["goal"][i] = s.goals
        o["bead_type"][i] = s.agent_types
        o["action_mask"][i] = r.action_mask
        o["active"][i] = s.status == ACTIVE
        self._events[i] = [_EVENT_CODES[e] for e in r.events]
        self._invalid[i] = r.invalid_action

    def _observations(self) -> dict[str, np.ndarray]:
        return {k: v.copy() for k, v in self._obs.items()}

    def _infos(self) -> dict[str, Any]:
        every = np.ones(self.num_envs, dtype=bool)
        return {
            "event": self._events.copy(),
            "_event": every,
            "invalid_action": self._invalid.copy(),
            "_invalid_action": every.copy(),
        }

    # ------------------------------------------------------------------ API
    @property
    def snapshots(self) -> list[Any]:
        """The latest :class:`~oet_gym.task.snapshot.TaskSnapshot` of every sub-env."""
        return [None if r is None else r.snapshot for r in self._last]

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Reset every sub-env (sub-env ``i`` with ``seed + i``, or ``seed[i]``)."""
        if seed is None or isinstance(seed, int):
            seeds: list[int | None] = [
                None if seed is None else seed + i for i in range(self.num_envs)
            ]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed has {len(seeds)} entries, not num_envs={self.num_envs}")
        for i, s in enumerate(seeds):
            self._reset_one(i, s)
        self._autoreset[:] = False
        return self._observations(), self._infos()

    def _reset_one(self, i: int, seed: int | None) -> None:
        if seed is not None or self._rngs[i] is None:
            self._rngs[i], _ = seeding.np_random(seed)
        r = self._tasks[i].reset(self._rngs[i])
        self._after_reset(i)
        self._last[i] = r
        self._write(i, r)

    def _after_reset(self, i: int) -> None:
        """Hook for the single-bead env (draws the controlled bead)."""

    def step(
        self, actions: Any
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env (reset those whose episode ended at the previous step).

        Raises:
            RuntimeError: before ``reset``.
            ValueError: for actions of the wrong shape, type or range (nothing changes).
        """
        if self._last[0] is None:
            raise RuntimeError("step() called before reset()")
        joint = self._joint_actions(actions)
        rewards = np.zeros(self.num_envs, np.float64)
        terminated = np.zeros(self.num_envs, bool)
        truncated = np.zeros(self.num_envs, bool)
        for i in range(self.num_envs):
            if self._autoreset[i]:
                self._reset_one(i, None)
                continue
            r = self._tasks[i].step(joint[i], self._rngs[i])
            self._last[i] = r
            self._write(i, r)
            rewards[i], terminated[i], truncated[i] = self._outcome(i, r)
        self._autoreset = terminated | truncated
        return self._observations(), rewards, terminated, truncated, self._infos()

    def _joint_actions(self, actions: Any) -> np.ndarray:
        arr = np.asarray(actions)
        shape = (self.num_envs, self.config.n_beads)
        if arr.shape != shape:
            raise ValueError(f"actions must have shape {shape} (env, bead), got {arr.shape}")
        return _checked(arr)

    def _outcome(self, i: int, r: TaskStep) -> tuple[float, bool, bool]:
        term = not (r.snapshot.status == ACTIVE).any()
        return float(r.rewards.sum()), term, bool(r.truncated and not term)

    def close_extras(self, **kwargs: Any) -> None:
        """Release every backend."""
        for e in self.envs:
            e.close()


class OETSingleVectorEnv(OETVectorEnv):
    """``num_envs`` copies of ``OETSingle-v0`` (one controlled bead each) in one process.

    ``info``: ``"event"`` ``(num_envs,)`` int8 code of the controlled bead, ``"agent_index"``
    ``(num_envs,)`` its index, ``"invalid_action"`` ``(num_envs,)`` bool.
    """

    _single_cls = OETSingleEnv

    def _alloc(self) -> None:
        n, cfg = self.num_envs, self.config
        h, w = cfg.grid_shape
        self._obs = {
            "maps": np.zeros((n, 3, h, w), np.float32),
            "position": np.zeros((n, 2), np.float32),
            "goal": np.zeros((n, 2), np.float32),
            "bead_type": np.zeros(n, np.int64),
            "action_mask": np.zeros((n, N_ACTIONS), np.int8),
        }
        self._index = np.zeros(n, np.int64)
        self._events = np.zeros(n, np.int8)
        self._invalid = np.zeros(n, bool)

    def _after_reset(self, i: int) -> None:
        # as OETSingleEnv.reset: the controlled bead is drawn after the task's reset
        rng = self._rngs[i]
        if rng is None:  # pragma: no cover - _reset_one sets it first
            raise RuntimeError("sub-env reset without a generator")
        self._index[i] = int(rng.integers(self.config.n_beads))

    def _write(self, i: int, r: TaskStep) -> None:
        s, o, k = r.snapshot, self._obs, int(self._index[i])
        o["maps"][i] = r.maps[k]
        o["position"][i] = s.cells[k]
        o["goal"][i] = s.goals[k]
        o["bead_type"][i] = s.agent_types[k]
        o["action_mask"][i] = r.action_mask[k]
        self._events[i] = _EVENT_CODES[r.events[k]]
        self._invalid[i] = r.invalid_action[k]

    def _infos(self) -> dict[str, Any]:
        info = super()._infos()
        info["agent_index"] = self._index.copy()
        info["_agent_index"] = np.ones(self.num_envs, dtype=bool)
        return info

    def _joint_actions(self, actions: Any) -> np.ndarray:
        arr = np.asarray(actions)
        if arr.shape != (self.num_envs,):
            raise ValueError(f"actions must have shape ({self.num_envs},), got {arr.shape}")
        arr = _checked(arr)
        joint = np.zeros((self.num_envs, self.config.n_beads), np.int64)
        joint[np.arange(self.num_envs), self._index] = arr
        return joint

    def _outcome(self, i: int, r: TaskStep) -> tuple[float, bool, bool]:
        k = int(self._index[i])
        term = bool(r.snapshot.status[k] != ACTIVE)
        return float(r.rewards[k]), term, bool(r.truncated and not term)


def _checked(arr: np.ndarray) -> np.ndarray:
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        if np.issubdtype(arr.dtype, np.floating) and np.all(np.mod(arr, 1) == 0):
            arr = arr.astype(np.int64)
        else:
            raise ValueError(f"actions must be integers in [0, {N_ACTIONS}), got {arr.dtype}")
    if arr.size and (arr.min() < 0 or arr.max() >= N_ACTIONS):
        raise ValueError(f"actions must be integers in [0, {N_ACTIONS}), got {arr.tolist()}")
    return arr.astype(np.int64, copy=False)
