"""The one policy protocol of the project and the policy registry.

Every policy reads only ``(observations, infos)`` — the per-agent observation dicts and the
infos that carry the read-only :class:`~oet_gym.task.snapshot.TaskSnapshot` — never the env
object, so the same policy object runs on the simulator and on the rig.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from oet_gym.task.snapshot import TaskSnapshot
from oet_gym.types import AgentID

__all__ = ["BasePolicy", "Policy", "make_policy", "register_policy"]


@runtime_checkable
class Policy(Protocol):
    """What every policy offers (DESIGN §3)."""

    def reset(self, seed: int | None = None) -> None:
        """Forget episode state; reseed the policy's own generator."""
        ...

    def act(
        self, observations: Mapping[AgentID, Any], infos: Mapping[AgentID, Mapping[str, Any]]
    ) -> dict[AgentID, int]:
        """Choose an action (0–8) for every agent in ``observations``."""
        ...


def snapshot_of(infos: Mapping[AgentID, Mapping[str, Any]], agent: AgentID) -> TaskSnapshot:
    """The step's :class:`TaskSnapshot` from ``infos[agent]``.

    Raises:
        ValueError: if the infos carry no snapshot.
    """
    try:
        return infos[agent]["snapshot"]  # type: ignore[no-any-return]
    except (KeyError, TypeError):
        raise ValueError(
            "infos[agent]['snapshot'] is missing: pass the infos returned by the env"
        ) from None


class BasePolicy(ABC):
    """Plumbing shared by the policies: seeding, snapshot extraction, output checking.

    Subclasses implement :meth:`_act` over the snapshot and the agents to move.
    """

    def __init__(self, seed: int | None = None) -> None:
        """Create the policy with its own generator."""
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        """Reseed (if ``seed`` is given) and clear episode state."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(
        self, observations: Mapping[AgentID, Any], infos: Mapping[AgentID, Mapping[str, Any]]
    ) -> dict[AgentID, int]:
        """Actions for every agent in ``observations``.

        Raises:
            ValueError: if the infos carry no snapshot.
        """
        agents = list(observations)
        if not agents:
            return {}
        snapshot = snapshot_of(infos, agents[0])
        masks = {
            a: np.asarray(infos[a].get("action_mask", observations[a]["action_mask"]))
            for a in agents
        }
        actions = self._act(snapshot, agents, masks)
        return {a: int(actions[a]) for a in agents}

    @abstractmethod
    def _act(
        self, snapshot: TaskSnapshot, agents: list[AgentID], masks: dict[AgentID, np.ndarray]
    ) -> dict[AgentID, int]:
        """Choose the actions (see :meth:`act`)."""


_REGISTRY: dict[str, Callable[..., Policy]] = {}
#: RL baselines of ``oet train-rl`` (``oet_agents.rl``), loaded with ``path=``.
_RL_NAMES = ("ppo", "maskable-ppo", "dqn")
#: The shipped IHVIN-GAT models: raw (argmax), with the safe decoding (alone, or guided by
#: the static shortest paths), behind the shield; the conflict-trained one sampled.
_IHVIN_NAMES = ("ihvin-gat", "ihvin-gat-safe", "ihvin-gat-guided", "ihvin-gat-shielded",
                "ihvin-gat-sampled", "ihvin-gat-sampled-shielded")  # fmt: skip


def _is_rl_export(path: str) -> bool:
    """True for an ``oet train-rl`` policy file (False if the ``rl`` extra is missing)."""
    try:
        from oet_agents.rl.policy import is_sb3_policy_file
    except ImportError:
        return False
    return is_sb3_policy_file(path)


def register_policy(name: str, factory: Callable[..., Policy]) -> None:
    """Make ``make_policy(name, **kwargs)`` call ``factory(**kwargs)``."""
    _REGISTRY[name] = factory


def make_policy(name_or_path: str, **kwargs: Any) -> Policy:
    """Build a policy by registered name (``"cbs"``, ``"ecbs"``, ``"pa"``, ``"greedy"``, …).

    A path to a ``.pt`` checkpoint (``oet train``'s ``best.pt``) builds the IHVIN-GAT policy
    of that checkpoint (``make_policy("ihvin-gat", path=...)``), or the RL policy of an
    ``oet train-rl`` export (``policy.pt``; ``make_policy("ppo", path=...)``, also
    ``"maskable-ppo"`` and ``"dqn"``; needs the ``rl`` extra). ``"ihvin-gat-safe"`` is
    ``make_policy("ihvin-gat", decode="safe")`` (conflict-free decoding without an
    expert), ``"ihvin-gat-guided"`` the same with the shortest-path prior and yielding
    (``decode="safe", **GUIDED``, :data:`oet_agents.ihvin.policy.GUIDED`),
    ``"ihvin-gat-shielded"`` ``make_policy("ihvin-gat", shield=True)``, and
    ``"ihvin-gat-sampled"`` the second shipped checkpoint
    (:data:`oet_agents.ihvin.policy.SHIPPED_SAMPLED`) with ``decode="sample"`` among the
    moves at least 5 % likely, its arrivals that would wall another bead off from its
    goals drawn again and such a bead stepping off the other's way, the path features
    over the whole workspace, its draws kept r_s apart, its detours kept for a bead
    that is stuck and its arrivals in another bead's way held until that bead has passed
    (:data:`oet_agents.ihvin.policy.SAMPLED`): the raw policy with the fewest losses and
    the shortest paths. ``"ihvin-gat-sampled-shielded"`` is that policy behind the
    Algorithm 1 shield (``shield=True``: unsafe moves repaired by the expert, beads stalled
    for ``patience`` steps handed to it), with the options its Table II rows were measured
    with (:data:`oet_agents.ihvin.policy.SAMPLED_SHIELDED`: ``unblock`` 20).

    Raises:
        ValueError: for an unknown name (the message lists the known ones), or a checkpoint
            that cannot be loaded.
    """
    from oet_agents import baselines, expert, shield  # noqa: F401 - registers the built-ins

    if str(name_or_path).endswith(".pt"):
        from oet_agents.ihvin.policy import make_ihvin_gat

        if not Path(name_or_path).is_file():
            raise ValueError(f"checkpoint {name_or_path!r} does not exist")
        if _is_rl_export(name_or_path):
            from oet_agents.rl.policy import make_sb3_policy

            return make_sb3_policy(path=name_or_path, **kwargs)
        return make_ihvin_gat(path=name_or_path, **kwargs)  # type: ignore[no-any-return]
    if name_or_path in _RL_NAMES:
        from oet_agents.rl.policy import make_sb3_policy

        return make_sb3_policy(name_or_path, **kwargs)
    if name_or_path in _IHVIN_NAMES:
        from oet_agents.ihvin.policy import make_ihvin_gat

        if name_or_path == "ihvin-gat-shielded":
            kwargs = {"shield": True, **kwargs}
        elif name_or_path == "ihvin-gat-safe":
            kwargs = {"decode": "safe", **kwargs}
        elif name_or_path == "ihvin-gat-guided":
            from oet_agents.ihvin.policy import GUIDED

            kwargs = {"decode": "safe", **GUIDED, **kwargs}
        elif name_or_path.startswith("ihvin-gat-sampled"):
            from oet_agents.ihvin.policy import (
                SAMPLED,
                SAMPLED_SHIELDED,
                SHIPPED_SAMPLED,
                shipped_checkpoint,
            )

            shielded = name_or_path == "ihvin-gat-sampled-shielded"
            base = {**SAMPLED_SHIELDED, "shield": True} if shielded else SAMPLED
            kwargs = {**base, "path": shipped_checkpoint(SHIPPED_SAMPLED), **kwargs}
        return make_ihvin_gat(**kwargs)  # type: ignore[no-any-return]
    try:
        factory = _REGISTRY[name_or_path]
    except KeyError:
        known = sorted([*_REGISTRY, *_IHVIN_NAMES, *_RL_NAMES])
        raise ValueError(
            f"unknown policy {name_or_path!r}: known policies are {known} "
            "(or a path to a .pt checkpoint)"
        ) from None
    return factory(**kwargs)
