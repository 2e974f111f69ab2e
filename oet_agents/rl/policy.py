"""A trained SB3 model behind the :class:`~oet_agents.policy.Policy` API.

:class:`SB3Policy` runs the network of a PPO, MaskablePPO or DQN model on every agent of a
step (the parallel env's per-agent observation dicts, flattened with
:func:`oet_gym.marl.flatten_observation`) and picks the best action that the agent's action
mask allows (STOP always allowed). The same object runs on ``OETSingle-v0``'s observation
(one agent) and on the parallel env (every bead, decentralised, one shared network).

Save and load follow the project's rule (DESIGN §3): one ``.pt`` file holding a JSON config
(algorithm, spaces, network sizes) and the network's ``state_dict``, read back with
``torch.load(weights_only=True)`` and rebuilt from the config — not SB3's pickled zip (that
is kept only to resume training).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from oet_gym.actions import N_ACTIONS
from oet_gym.marl import flat_observation_size, flatten_observation
from oet_gym.types import AgentID

__all__ = ["FORMAT", "SB3Policy", "is_sb3_policy_file", "make_sb3_policy"]

#: ``format`` entry of an exported policy file.
FORMAT = "oet-sb3-policy"
_VERSION = 1


class _FlatLayout:
    """The parts of the env config that :func:`flatten_observation` needs."""

    def __init__(self, grid_shape: tuple[int, int], n_types: int) -> None:
        self.grid_shape = (int(grid_shape[0]), int(grid_shape[1]))
        self.n_types = int(n_types)


def _policy_class(algo: str) -> Any:
    if algo == "ppo":
        from stable_baselines3.common.policies import ActorCriticPolicy

        return ActorCriticPolicy
    if algo == "maskable-ppo":
        from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy

        return MaskableActorCriticPolicy
    if algo == "dqn":
        from stable_baselines3.dqn.policies import DQNPolicy

        return DQNPolicy
    raise ValueError(f"algo={algo!r} is invalid: allowed 'ppo', 'maskable-ppo' or 'dqn'")


def _build_network(meta: Mapping[str, Any]) -> Any:
    from gymnasium import spaces

    obs_space = spaces.Box(0.0, 1.0, (int(meta["obs_size"]),), np.float32)
    act_space = spaces.Discrete(N_ACTIONS)
    cls = _policy_class(meta["algo"])
    arch = [int(n) for n in meta["net_arch"]]
    kwargs: dict[str, Any] = {"net_arch": arch}
    if meta["algo"] != "dqn":
        kwargs["net_arch"] = {"pi": arch, "vf": arch}
    net = cls(obs_space, act_space, lambda _: 0.0, **kwargs)
    return net.eval()


class SB3Policy:
    """Greedy (or sampled) decentralised policy of a trained SB3 network.

    Args:
        network: The SB3 policy network (``model.policy``).
        algo: ``"ppo"``, ``"maskable-ppo"`` or ``"dqn"``.
        grid_shape: Grid of the training task (the observation layout depends on it).
        n_types: Number of bead types of the training task.
        net_arch: Hidden layer sizes (for saving).
        deterministic: Argmax over the masked logits / Q-values (True), or sample the
            masked softmax with the policy's own generator (PPO only).
        mask: Apply the env's action mask (True) or let the network choose freely.
        seed: Seed of the sampling generator.
    """

    def __init__(
        self,
        network: Any,
        algo: str,
        grid_shape: tuple[int, int],
        n_types: int,
        net_arch: tuple[int, ...] | list[int],
        *,
        deterministic: bool = True,
        mask: bool = True,
        seed: int | None = None,
    ) -> None:
        """Wrap ``network`` (put in eval mode; not copied)."""
        _policy_class(algo)
        self.network = network.eval()
        self.algo = algo
        self.layout = _FlatLayout(grid_shape, n_types)
        self.net_arch = tuple(int(n) for n in net_arch)
        self.deterministic = deterministic
        self.mask = mask
        self.rng = np.random.default_rng(seed)

    @classmethod
    def from_model(cls, model: Any, algo: str, **kwargs: Any) -> SB3Policy:
        """The policy of an SB3 model trained on flat observations (``oet train-rl``)."""
        size = int(model.observation_space.shape[0])
        grid, n_types = kwargs.pop("grid_shape"), kwargs.pop("n_types")
        if size != flat_observation_size(_FlatLayout(grid, n_types)):  # type: ignore[arg-type]
            raise ValueError(
                f"the model's observations have {size} entries, not those of a "
                f"{grid[0]}x{grid[1]} grid with {n_types} bead types"
            )
        net_arch = kwargs.pop("net_arch")
        return cls(model.policy, algo, grid, n_types, net_arch, **kwargs)

    # ------------------------------------------------------------------ Policy API
    def reset(self, seed: int | None = None) -> None:
        """Reseed the sampling generator (no episode state)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    @torch.no_grad()
    def act(
        self, observations: Mapping[AgentID, Any], infos: Mapping[AgentID, Mapping[str, Any]]
    ) -> dict[AgentID, int]:
        """An action (0-8) for every agent in ``observations``."""
        agents = list(observations)
        if not agents:
            return {}
        layout = self.layout
        batch = np.stack(
            [flatten_observation(observations[a], layout) for a in agents]  # type: ignore[arg-type]
        )
        scores = self.scores(batch)
        if self.mask:
            allowed = batch[:, -N_ACTIONS:] > 0.5
            allowed[:, 0] = True
            scores = np.where(allowed, scores, -np.inf)
        if self.deterministic or self.algo == "dqn":
            choice = scores.argmax(axis=1)
        else:
            p = np.exp(scores - scores.max(axis=1, keepdims=True))
            p /= p.sum(axis=1, keepdims=True)
            choice = np.array([self.rng.choice(N_ACTIONS, p=row) for row in p])
        return {a: int(u) for a, u in zip(agents, choice.tolist(), strict=True)}

    @torch.no_grad()
    def scores(self, batch: np.ndarray) -> np.ndarray:
        """Action logits (PPO) or Q-values (DQN), ``(B, 9)``, of flat observations."""
        obs = torch.as_tensor(batch, dtype=torch.float32)
        if self.algo == "dqn":
            out = self.network.q_net(obs)
        else:
            out = self.network.get_distribution(obs).distribution.logits
        return out.detach().numpy().astype(np.float64)  # type: ignore[no-any-return]

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """SB3-style ``predict`` over flat observations ``(B, F)`` (masked argmax)."""
        batch = np.atleast_2d(np.asarray(observation, np.float32))
        scores = self.scores(batch)
        if self.mask:
            allowed = batch[:, -N_ACTIONS:] > 0.5
            allowed[:, 0] = True
            scores = np.where(allowed, scores, -np.inf)
        return scores.argmax(axis=1), state

    # ------------------------------------------------------------------ files
    def config(self) -> dict[str, Any]:
        """The JSON config saved beside the weights."""
        return {
            "format": FORMAT,
            "version": _VERSION,
            "algo": self.algo,
            "grid_shape": list(self.layout.grid_shape),
            "n_types": self.layout.n_types,
            "obs_size": flat_observation_size(self.layout),  # type: ignore[arg-type]
            "net_arch": list(self.net_arch),
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write config JSON + ``state_dict`` to ``path`` (a ``.pt`` file); return it."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        state = {k: v.detach().cpu() for k, v in self.network.state_dict().items()}
        tmp = path.with_suffix(path.suffix + ".tmp")
        torch.save({"config": json.dumps(self.config()), "state_dict": state}, tmp)
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str], **kwargs: Any) -> SB3Policy:
        """Rebuild the policy saved by :meth:`save` (``weights_only=True``).

        Raises:
            ValueError: if the file is not an exported SB3 policy.
        """
        data = torch.load(path, map_location="cpu", weights_only=True)
        meta = _meta(data, path)
        net = _build_network(meta)
        net.load_state_dict(data["state_dict"])
        return cls(
            net,
            meta["algo"],
            tuple(meta["grid_shape"]),
            meta["n_types"],
            meta["net_arch"],
            **kwargs,
        )


def _meta(data: Any, path: Any) -> dict[str, Any]:
    if not isinstance(data, dict) or "config" not in data or "state_dict" not in data:
        raise ValueError(f"{path} is not an exported SB3 policy (oet train-rl's policy.pt)")
    meta = json.loads(data["config"])
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path} is not an exported SB3 policy (format {meta.get('format')!r})")
    if meta.get("version") != _VERSION:
        raise ValueError(f"{path}: unsupported policy file version {meta.get('version')!r}")
    return meta  # type: ignore[no-any-return]


def is_sb3_policy_file(path: str | os.PathLike[str]) -> bool:
    """True if ``path`` is a policy file written by :meth:`SB3Policy.save`."""
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
        _meta(data, path)
    except Exception:
        return False
    return True


def make_sb3_policy(
    algo: str | None = None, path: str | os.PathLike[str] | None = None, **kwargs: Any
) -> SB3Policy:
    """The factory behind ``make_policy("ppo" | "maskable-ppo" | "dqn", path=...)``.

    Raises:
        ValueError: without ``path``, for a missing file, or a file of another algorithm.
    """
    if path is None:
        raise ValueError(
            f"make_policy({algo!r}) needs path=... : a policy.pt written by oet train-rl"
        )
    if not Path(path).is_file():
        raise ValueError(f"policy file {str(path)!r} does not exist")
    policy = SB3Policy.load(path, **kwargs)
    if algo is not None and policy.algo != algo:
        raise ValueError(f"{path} holds a {policy.algo!r} policy, not {algo!r}")
    return policy
