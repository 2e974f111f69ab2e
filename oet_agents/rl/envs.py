"""Training envs for Stable-Baselines3: parameter sharing on the parallel env, the single env.

Parallel env (every bead a sample of one shared policy), the SuperSuit route with two
workarounds (``docs/rl.md``):

1. :class:`~oet_gym.marl.MARLWrapper` (``observation="flat", fixed_agents=True``) instead of
   ``supersuit.black_death_v3``: SuperSuit 3.11's black-death wrapper decides the episode
   end with ``terminations & truncations`` (never true when an agent is either terminated or
   truncated), so episodes never end (fixed upstream in SuperSuit PR #265, unreleased);
2. ``supersuit.pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1(base_class="gymnasium")``
   and our :class:`SB3VecEnv` instead of ``base_class="stable_baselines3"``: SuperSuit's SB3
   adapter drops the truncation flag (so SB3 cannot bootstrap at the step limit), cannot be
   seeded, and has no per-bead ``action_masks`` for MaskablePPO.

The curriculum (:class:`CurriculumParallelEnv`, :class:`SingleRLEnv`) switches the env
config at reset by the trained timesteps, counted in the env itself (every env step is
``timesteps_per_step`` timesteps of the whole vector env), so it needs no shared state.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from stable_baselines3.common.vec_env import VecEnv

import oet_gym
from oet_agents.rl.config import CurriculumStage, RLTrainConfig
from oet_gym.actions import N_ACTIONS
from oet_gym.envs.gym_envs import OETSingleEnv
from oet_gym.envs.parallel import OETParallelEnv
from oet_gym.marl import EVENT_CODES, MARLWrapper, flat_observation_space, flatten_observation

__all__ = [
    "CurriculumParallelEnv",
    "SB3VecEnv",
    "SingleRLEnv",
    "make_parallel_vec_env",
    "make_single_vec_env",
    "make_vec_env",
]


class _Stages:
    """The env of each curriculum stage, built on first use, and the timestep counter."""

    def __init__(self, config: RLTrainConfig, timesteps_per_step: int, start: int) -> None:
        self.config = config
        self.timesteps_per_step = timesteps_per_step
        self.timesteps = start
        self._envs: dict[int, Any] = {}

    def current(self, build: Any) -> Any:
        stage = self.config.stage_at(self.timesteps)
        key = -1 if stage is None else self.config.curriculum.index(stage)
        if key not in self._envs:
            self._envs[key] = build(self.config.task_config(stage))
        return self._envs[key]

    def close(self) -> None:
        for env in self._envs.values():
            env.close()


class CurriculumParallelEnv(ParallelEnv):
    """The parallel env whose config follows the curriculum; the agent set is the full task's.

    Agents of the full task that a stage does not have are simply absent from ``agents``
    (with :class:`~oet_gym.marl.MARLWrapper` ``fixed_agents=True`` they are finished from
    the start).
    """

    metadata = {"name": "oet_curriculum_v0", "render_modes": [], "is_parallelizable": True}  # noqa: RUF012

    def __init__(
        self, config: RLTrainConfig, *, timesteps_per_step: int = 1, start_timesteps: int = 0
    ) -> None:
        """Build the full task's env (for the spaces) and the stage counter."""
        self.full = OETParallelEnv(config.task_config())
        self.config = self.full.config
        self.render_mode = None
        self.possible_agents = list(self.full.possible_agents)
        self._stages = _Stages(config, timesteps_per_step, start_timesteps)
        self._env: Any = None
        self._np_random: np.random.Generator | None = None

    @property
    def agents(self) -> list[str]:  # type: ignore[override]
        """The agents still in the episode."""
        return [] if self._env is None else list(self._env.agents)

    @agents.setter
    def agents(self, value: list[str]) -> None:
        pass  # set by ParallelEnv's defaults; the stage env owns the agent list

    @property
    def timesteps(self) -> int:
        """Timesteps counted so far (drives the curriculum)."""
        return self._stages.timesteps

    def observation_space(self, agent: str) -> spaces.Space:
        """The full task's observation space (the same for every stage)."""
        return self.full.observation_space(agent)

    def action_space(self, agent: str) -> spaces.Space:
        """``Discrete(9)``."""
        return self.full.action_space(agent)

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Reset the env of the current stage (seeded from this env's generator)."""
        if seed is not None or self._np_random is None:
            self._np_random, _ = seeding.np_random(seed)
        full = self.full

        def build(cfg: dict[str, Any]) -> OETParallelEnv:
            return full if cfg == self._stages.config.task_config() else OETParallelEnv(cfg)

        self._env = self._stages.current(build)
        return self._env.reset(seed=int(self._np_random.integers(2**31)))  # type: ignore[no-any-return]

    def step(self, actions: dict[str, Any]) -> Any:
        """Step the stage env; count the timesteps."""
        self._stages.timesteps += self._stages.timesteps_per_step
        return self._env.step(actions)

    def close(self) -> None:
        """Close every stage env."""
        self._stages.close()
        self.full.close()


class SB3VecEnv(VecEnv):
    """An SB3 ``VecEnv`` over a Gymnasium-style vector env whose sub-envs are beads.

    ``action_masks()`` (for MaskablePPO) reads the last 9 entries of each flat observation.
    ``infos[i]["TimeLimit.truncated"]`` carries the truncation flag so SB3 bootstraps the
    value at the step limit; ``infos[i]["is_success"]`` (at the episode's end) says whether
    that bead arrived, so SB3's ``rollout/success_rate`` is the beads' arrival rate.
    """

    def __init__(self, venv: Any) -> None:
        """Adapt ``venv`` (SuperSuit's concatenated vector env)."""
        self.venv = venv
        super().__init__(venv.num_envs, venv.observation_space, venv.action_space)
        self._actions: np.ndarray | None = None
        self._obs: np.ndarray | None = None
        self._arrived = np.zeros(venv.num_envs, bool)

    def reset(self) -> np.ndarray:
        """Reset every copy (with the seed given to :meth:`seed`, once)."""
        seed = self._seeds[0]
        obs, infos = self.venv.reset(seed=seed) if seed is not None else self.venv.reset()
        self._reset_seeds()
        self.reset_infos = list(infos)
        self._obs = np.asarray(obs)
        return self._obs

    def step_async(self, actions: np.ndarray) -> None:
        """Remember the actions (one per bead slot)."""
        self._actions = actions

    def step_wait(self) -> Any:
        """Step every copy; copies whose episode ended are reset by SuperSuit."""
        obs, rewards, terms, truncs, infos = self.venv.step(self._actions)
        infos = list(infos)
        dones = np.logical_or(terms, truncs)
        for i, info in enumerate(infos):
            self._arrived[i] |= info.get("event") == EVENT_CODES["arrived"]
            if dones[i]:
                info["is_success"] = bool(self._arrived[i])  # this bead arrived
                self._arrived[i] = False
            if truncs[i] and not terms[i]:
                info["TimeLimit.truncated"] = True
        self._obs = np.asarray(obs)
        return self._obs, np.asarray(rewards, np.float32), dones, infos

    def action_masks(self) -> np.ndarray:
        """``(num_envs, 9)`` bool masks of the current observations."""
        if self._obs is None:
            raise RuntimeError("action_masks() called before reset()")
        return self._obs[:, -N_ACTIONS:] > 0.5

    def close(self) -> None:
        """Close the vector env."""
        self.venv.close()

    def has_attr(self, attr_name: str) -> bool:
        """Only ``action_masks`` is offered."""
        return attr_name == "action_masks"

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """``render_mode`` only (None)."""
        if attr_name == "render_mode":
            return [None] * self.num_envs
        raise AttributeError(attr_name)

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """Not supported."""
        raise AttributeError(attr_name)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> Any:
        """``action_masks`` per bead slot (what sb3-contrib's ``get_action_masks`` calls)."""
        if method_name == "action_masks":
            return list(self.action_masks())
        raise AttributeError(method_name)

    def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
        """No Gymnasium wrappers inside."""
        return [False] * self.num_envs


def make_parallel_vec_env(config: RLTrainConfig, *, start_timesteps: int = 0) -> SB3VecEnv:
    """``n_envs`` copies of the parallel env, every bead a sub-env (parameter sharing)."""
    import supersuit as ss

    n_beads = oet_gym.make_config(**config.task_config()).n_beads
    per_step = n_beads * config.n_envs
    par = MARLWrapper(
        CurriculumParallelEnv(config, timesteps_per_step=per_step, start_timesteps=start_timesteps),
        observation="flat",
        fixed_agents=True,
    )
    vec = ss.pettingzoo_env_to_vec_env_v1(par)
    vec = ss.concat_vec_envs_v1(vec, config.n_envs, num_cpus=0, base_class="gymnasium")
    return SB3VecEnv(vec)


class SingleRLEnv(gym.Env):
    """``OETSingle-v0`` following the curriculum, with flat observations.

    ``action_masks()`` gives the current mask (MaskablePPO); ``info["is_success"]`` is set
    when the episode ends (SB3 logs ``rollout/success_rate`` from it).
    """

    metadata = {"render_modes": []}  # noqa: RUF012

    def __init__(
        self, config: RLTrainConfig, *, timesteps_per_step: int = 1, start_timesteps: int = 0
    ) -> None:
        """Build the full task's env (for the spaces) and the stage counter."""
        self.full = OETSingleEnv(config.task_config())
        self.config = self.full.config
        self.observation_space = flat_observation_space(self.config)
        self.action_space = spaces.Discrete(N_ACTIONS)
        self._stages = _Stages(config, timesteps_per_step, start_timesteps)
        self._env: OETSingleEnv = self.full
        self._mask = np.ones(N_ACTIONS, bool)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env of the current stage."""
        super().reset(seed=seed)
        full_cfg = self._stages.config.task_config()
        self._env = self._stages.current(
            lambda cfg: self.full if cfg == full_cfg else OETSingleEnv(cfg)
        )
        obs, info = self._env.reset(seed=int(self.np_random.integers(2**31)))
        return self._flat(obs), self._info(info, False)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Step the controlled bead."""
        self._stages.timesteps += self._stages.timesteps_per_step
        obs, reward, term, trunc, info = self._env.step(int(action))
        return self._flat(obs), reward, term, trunc, self._info(info, term or trunc)

    def action_masks(self) -> np.ndarray:
        """The current action mask (bool, 9)."""
        return self._mask

    def close(self) -> None:
        """Close every stage env."""
        self._stages.close()
        self.full.close()

    def _flat(self, obs: dict[str, Any]) -> np.ndarray:
        self._mask = np.asarray(obs["action_mask"]) > 0
        return flatten_observation(obs, self.config)

    @staticmethod
    def _info(info: dict[str, Any], done: bool) -> dict[str, Any]:
        out = {"event": EVENT_CODES[info["event"]]}
        if done:
            out["is_success"] = info["event"] == "arrived"
        return out


def make_single_vec_env(config: RLTrainConfig, *, start_timesteps: int = 0) -> VecEnv:
    """``n_envs`` copies of :class:`SingleRLEnv` in an SB3 ``DummyVecEnv`` (with Monitor)."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    def one() -> gym.Env:
        return Monitor(
            SingleRLEnv(config, timesteps_per_step=config.n_envs, start_timesteps=start_timesteps),
            info_keywords=("is_success",),
        )

    fns: Sequence[Any] = [one] * config.n_envs
    return DummyVecEnv(list(fns))


def make_vec_env(config: RLTrainConfig, *, start_timesteps: int = 0) -> VecEnv:
    """The SB3 vector env of ``config.env``."""
    if config.env == "parallel":
        return make_parallel_vec_env(config, start_timesteps=start_timesteps)
    return make_single_vec_env(config, start_timesteps=start_timesteps)


def stage_label(stage: CurriculumStage | None) -> str:
    """Short text for the progress log."""
    if stage is None:
        return "full task"
    parts = []
    if stage.bead_counts is not None:
        parts.append(f"beads {','.join(map(str, stage.bead_counts))}")
    if stage.impurity_count is not None:
        parts.append(f"impurities {stage.impurity_count}")
    return " ".join(parts) or "full task"
