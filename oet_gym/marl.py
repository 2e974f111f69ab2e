"""The shapes third-party RL libraries want, as one documented wrapper over the parallel env.

The parallel env's observation is a ``Dict`` (maps, position, goal, bead type, action mask)
and its infos carry a :class:`~oet_gym.task.snapshot.TaskSnapshot` object and an event
name. Most MARL libraries need something plainer; :class:`MARLWrapper` gives it without
changing the task:

- ``observation="flat"``: one float32 vector per agent, :func:`flatten_observation`
  (maps, position and goal scaled to [0, 1], one-hot bead type, then the 9 action-mask
  entries last) — for MLP policies (SB3 through SuperSuit);
- ``observation="masked"``: ``Dict({observation_key: <the flat vector without the mask>,
  "action_mask": MultiBinary(9)})`` — the "mask inside the observation" convention of
  PettingZoo's classic games, read by Tianshou (key ``"observation"``), TorchRL (any key)
  and RLlib's action-masking modules (key ``"observations"``);
- ``observation="dict"``: the env's own observation;
- ``infos`` always numeric (``event`` as :data:`EVENT_CODES`, ``invalid_action`` and
  ``finished`` as 0/1): the snapshot and the event name do not fit tensor libraries;
- ``fixed_agents=True``: the agent set stays fixed for the whole episode ("black death"):
  an agent that finishes early stays in ``agents`` with a zero observation, an action mask
  that allows only STOP, reward 0 and ``terminated=False`` until the episode ends; then
  every agent is reported terminated (all beads done) or truncated (step limit) together.
  SuperSuit's vector conversion and RLlib's ``"__all__"`` flags need this.

:data:`LIBRARY_SHAPES` lists the options each library is used with (``docs/rl.md``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.wrappers import BaseParallelWrapper

from oet_gym.actions import N_ACTIONS
from oet_gym.config import OETConfig
from oet_gym.task.occupancy import N_CHANNELS
from oet_gym.types import AgentID

__all__ = [
    "EVENT_CODES",
    "LIBRARY_SHAPES",
    "MARLWrapper",
    "flat_observation_size",
    "flat_observation_space",
    "flatten_observation",
    "marl_env",
]

#: ``infos[agent]["event"]`` of :class:`MARLWrapper` as an integer.
EVENT_CODES = {"none": 0, "arrived": 1, "escape": 2, "collision": 3}

ObservationShape = Literal["flat", "masked", "dict"]

#: The wrapper options each library is used with (examples/marl/ and tests/test_marl_libs.py).
LIBRARY_SHAPES: dict[str, dict[str, Any]] = {
    "sb3": {"observation": "flat", "fixed_agents": True},
    "torchrl": {"observation": "masked", "fixed_agents": False},
    "rllib": {"observation": "masked", "observation_key": "observations", "fixed_agents": True},
    "tianshou": {"observation": "masked", "fixed_agents": False},
}

_STOP_ONLY = np.zeros(N_ACTIONS, dtype=np.int8)
_STOP_ONLY[0] = 1
_STOP_ONLY.setflags(write=False)


def flat_observation_size(config: OETConfig, *, mask: bool = True) -> int:
    """Length of :func:`flatten_observation`'s vector for ``config``."""
    h, w = config.grid_shape
    return N_CHANNELS * h * w + 4 + config.n_types + (N_ACTIONS if mask else 0)


def flat_observation_space(config: OETConfig, *, mask: bool = True) -> spaces.Box:
    """The float32 ``Box`` of :func:`flatten_observation` (every entry in [0, 1])."""
    n = flat_observation_size(config, mask=mask)
    return spaces.Box(0.0, 1.0, (n,), np.float32)


def flatten_observation(
    obs: Mapping[str, Any], config: OETConfig, *, mask: bool = True, out: np.ndarray | None = None
) -> np.ndarray:
    """One agent's observation dict as a float32 vector.

    Layout: ``maps`` (3·H·W, C order), ``position`` and ``goal`` (row / (H−1),
    col / (W−1)), one-hot ``bead_type`` (n_types), then (``mask=True``) the 9 entries of
    ``action_mask``.
    """
    h, w = config.grid_shape
    size = flat_observation_size(config, mask=mask)
    vec = np.empty(size, np.float32) if out is None else out
    k = N_CHANNELS * h * w
    vec[:k] = np.asarray(obs["maps"], np.float32).reshape(-1)
    scale = np.array([max(h - 1, 1), max(w - 1, 1)], np.float32)
    vec[k : k + 2] = np.asarray(obs["position"], np.float32) / scale
    vec[k + 2 : k + 4] = np.asarray(obs["goal"], np.float32) / scale
    t = k + 4
    vec[t : t + config.n_types] = 0.0
    vec[t + int(obs["bead_type"])] = 1.0
    if mask:
        vec[t + config.n_types :] = obs["action_mask"]
    return vec


class MARLWrapper(BaseParallelWrapper):
    """The OET parallel env in the shape a MARL library needs (see the module docstring).

    Args:
        env: An :class:`~oet_gym.envs.parallel.OETParallelEnv` (or a wrapper of one).
        observation: ``"flat"``, ``"masked"`` or ``"dict"``.
        observation_key: The key of the vector in ``"masked"`` observations.
        fixed_agents: Keep every agent until the episode ends (zero observation, STOP-only
            mask, reward 0 once it has finished).

    Raises:
        ValueError: for an unknown ``observation``.
    """

    def __init__(
        self,
        env: Any,
        *,
        observation: ObservationShape = "flat",
        observation_key: str = "observation",
        fixed_agents: bool = False,
    ) -> None:
        """Wrap ``env`` (see the class docstring)."""
        super().__init__(env)
        if observation not in ("flat", "masked", "dict"):
            raise ValueError(
                f"observation={observation!r} is invalid: allowed 'flat', 'masked' or 'dict'"
            )
        self.shape = observation
        self.observation_key = observation_key
        self.fixed_agents = fixed_agents
        self.config: OETConfig = env.unwrapped.config
        if observation == "flat":
            space: spaces.Space = flat_observation_space(self.config)
        elif observation == "masked":
            space = spaces.Dict(
                {
                    observation_key: flat_observation_space(self.config, mask=False),
                    "action_mask": spaces.MultiBinary(N_ACTIONS),
                }
            )
        else:
            space = env.observation_space(env.possible_agents[0])
        self._space = space
        self._spaces = {a: space for a in env.possible_agents}
        self.observation_spaces = self._spaces
        self.agents: list[AgentID] = []
        self._finished: set[AgentID] = set()

    def observation_space(self, agent: AgentID) -> spaces.Space:
        """The (shared) observation space of every agent."""
        return self._spaces[agent]

    def action_space(self, agent: AgentID) -> spaces.Space:
        """``Discrete(9)``."""
        return self.env.action_space(agent)

    # ------------------------------------------------------------------ API
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[AgentID, Any], dict[AgentID, dict[str, Any]]]:
        """Reset the env; observations and infos of every agent present."""
        obs, infos = self.env.reset(seed=seed, options=options)
        self._finished = set()
        present = list(self.env.agents)
        if self.fixed_agents:
            self._finished = {a for a in self.possible_agents if a not in obs}
            present = list(self.possible_agents)
        self.agents = present
        return self._convert(obs, infos, present)

    def step(
        self, actions: dict[AgentID, Any]
    ) -> tuple[
        dict[AgentID, Any],
        dict[AgentID, float],
        dict[AgentID, bool],
        dict[AgentID, bool],
        dict[AgentID, dict[str, Any]],
    ]:
        """Step the env with the actions of the agents still in it (others are ignored)."""
        inner = set(self.env.agents)
        obs, rewards, terms, truncs, infos = self.env.step(
            {a: u for a, u in actions.items() if a in inner}
        )
        acting = list(self.agents)
        if not self.fixed_agents:
            self.agents = list(self.env.agents)
            out_obs, out_infos = self._convert(obs, infos, list(obs))
            return out_obs, rewards, terms, truncs, out_infos
        ended = not self.env.agents
        truncated = ended and any(truncs.values())
        self._finished |= {a for a in acting if terms.get(a, False) or truncs.get(a, False)}
        out_obs, out_infos = self._convert(obs, infos, acting)
        out_rewards = {a: float(rewards.get(a, 0.0)) for a in acting}
        out_terms = {a: ended and not truncated for a in acting}
        out_truncs = {a: truncated for a in acting}
        self.agents = [] if ended else acting
        return out_obs, out_rewards, out_terms, out_truncs, out_infos  # type: ignore[return-value]

    # ------------------------------------------------------------------ packing
    def _convert(
        self,
        obs: Mapping[AgentID, Any],
        infos: Mapping[AgentID, Mapping[str, Any]],
        agents: list[AgentID],
    ) -> tuple[dict[AgentID, Any], dict[AgentID, dict[str, Any]]]:
        out_obs: dict[AgentID, Any] = {}
        out_infos: dict[AgentID, dict[str, Any]] = {}
        for a in agents:
            if a in obs:
                out_obs[a] = self._observation(obs[a])
                info = infos[a]
                out_infos[a] = {
                    "event": EVENT_CODES[info["event"]],
                    "invalid_action": int(info["invalid_action"]),
                    "finished": int(a in self._finished),
                }
            else:
                out_obs[a] = self._dead_observation()
                out_infos[a] = {"event": 0, "invalid_action": 0, "finished": 1}
        return out_obs, out_infos

    def _observation(self, obs: Mapping[str, Any]) -> Any:
        if self.shape == "flat":
            return flatten_observation(obs, self.config)
        if self.shape == "masked":
            return {
                self.observation_key: flatten_observation(obs, self.config, mask=False),
                "action_mask": np.asarray(obs["action_mask"], np.int8),
            }
        return obs

    def _dead_observation(self) -> Any:
        if self.shape == "flat":
            vec = np.zeros(flat_observation_size(self.config), np.float32)
            vec[-N_ACTIONS:] = _STOP_ONLY
            return vec
        if self.shape == "masked":
            n = flat_observation_size(self.config, mask=False)
            return {self.observation_key: np.zeros(n, np.float32), "action_mask": _STOP_ONLY}
        zero: dict[str, Any] = {
            k: np.zeros(s.shape, s.dtype)
            for k, s in self._space.items()  # type: ignore[attr-defined]
        }
        zero["bead_type"] = 0
        zero["action_mask"] = _STOP_ONLY
        return zero


def marl_env(
    library: str | None = None,
    config: OETConfig | dict[str, Any] | None = None,
    **overrides: Any,
) -> MARLWrapper:
    """A parallel env wrapped in the shape ``library`` needs (:data:`LIBRARY_SHAPES`).

    Args:
        library: ``"sb3"``, ``"torchrl"``, ``"rllib"``, ``"tianshou"``, or None for the
            defaults of :class:`MARLWrapper` (flat, variable agent set).
        config: The env config (as :func:`oet_gym.parallel_env`).
        **overrides: Config fields.

    Raises:
        ValueError: for an unknown library or config field.
    """
    from oet_gym.envs.parallel import OETParallelEnv

    if library is not None and library not in LIBRARY_SHAPES:
        raise ValueError(f"library={library!r} is invalid: allowed {sorted(LIBRARY_SHAPES)}")
    options = LIBRARY_SHAPES[library] if library else {}
    return MARLWrapper(OETParallelEnv(config, **overrides), **options)
