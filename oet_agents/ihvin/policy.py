"""A minimal greedy policy around an :class:`~oet_agents.ihvin.model.IHVINGAT` model.

``IHVINGATPolicy(model).act(observations, infos)`` runs one forward pass over the active
beads of the step (the same nodes as a training sample: beads the snapshot marks active)
and picks, per bead, the most likely action among those its action mask allows. Beads that
are no longer active (the parallel env hands over their final observation) get STOP.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from oet_agents.ihvin.inputs import inputs_from_env
from oet_agents.ihvin.model import IHVINGAT
from oet_agents.policy import snapshot_of
from oet_gym.types import AgentID

__all__ = ["IHVINGATPolicy", "make_ihvin_gat", "shipped_checkpoint", "shipped_model_card"]

_ACTIVE = 0

#: File name (in ``oet_agents/checkpoints/``) of the checkpoint that ships with the package.
SHIPPED = "ihvin-gat-18.pt"


def shipped_checkpoint() -> Path:
    """Path of the IHVIN-GAT checkpoint shipped inside the package (trained on 18 beads).

    Its model card (data, command, wall time, metrics) is :func:`shipped_model_card`.

    Raises:
        FileNotFoundError: if the installed package lacks the file.
    """
    path = Path(__file__).resolve().parents[1] / "checkpoints" / SHIPPED
    if not path.is_file():
        raise FileNotFoundError(f"the shipped checkpoint {path} is missing from the install")
    return path


def shipped_model_card() -> dict[str, Any]:
    """The shipped checkpoint's model card (``ihvin-gat-18.json`` next to it)."""
    return dict(json.loads(shipped_checkpoint().with_suffix(".json").read_text("utf-8")))


class IHVINGATPolicy:
    """Greedy (argmax over the masked logits) decentralised policy of a trained model."""

    def __init__(self, model: IHVINGAT, jit: bool = True) -> None:
        """Wrap ``model`` (put in eval mode; it is not copied).

        Args:
            model: The trained model.
            jit: Run the per-bead branches as frozen TorchScript graphs
                (:meth:`IHVINGAT.compile_for_inference`, same actions, about 1.5 times
                faster on CPU; built at the first :meth:`act`, so a pickled policy
                rebuilds them in its worker process).
        """
        self.model = model.eval()
        self.jit = jit  # set to False if compiling fails on this platform

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> IHVINGATPolicy:
        """The policy of a checkpoint written by :meth:`IHVINGAT.save`."""
        return cls(IHVINGAT.load(path))

    def reset(self, seed: int | None = None) -> None:
        """No episode state; the policy is deterministic."""

    @torch.no_grad()
    def act(
        self, observations: Mapping[AgentID, Any], infos: Mapping[AgentID, Mapping[str, Any]]
    ) -> dict[AgentID, int]:
        """An action (0-8) for every agent in ``observations``.

        Raises:
            ValueError: if the infos carry no snapshot.
        """
        agents = list(observations)
        if not agents:
            return {}
        snapshot = snapshot_of(infos, agents[0])
        active = [a for a in agents if int(snapshot.status[snapshot.index(a)]) == _ACTIVE]
        actions: dict[AgentID, int] = {a: 0 for a in agents}
        if not active:
            return actions
        if self.jit and self.model._inference is None:
            self.jit = self.model.compile_for_inference()  # False: stay eager from now on
        if self.model.training:  # eval() walks every submodule, a cost on every step
            self.model.eval()
        inputs = inputs_from_env({a: observations[a] for a in active}, infos)
        logits = self.model(**inputs)[0]
        masks = np.stack(
            [
                np.asarray(infos[a].get("action_mask", observations[a]["action_mask"]))
                for a in active
            ]
        )
        allowed = torch.from_numpy(masks.astype(bool))
        allowed[:, 0] = True  # STOP is always allowed
        logits = logits.masked_fill(~allowed, float("-inf"))
        for a, action in zip(active, logits.argmax(dim=-1).tolist(), strict=True):
            actions[a] = int(action)
        return actions


def make_ihvin_gat(
    path: str | os.PathLike[str] | None = None,
    shield: bool = False,
    expert: str = "cbs",
    **expert_kwargs: Any,
) -> Any:
    """``make_policy("ihvin-gat", path=..., shield=...)``: a trained checkpoint's policy.

    Args:
        path: A checkpoint written by ``oet train`` (``best.pt``) or :meth:`IHVINGAT.save`;
            None: the checkpoint shipped with the package (:func:`shipped_checkpoint`,
            trained on the paper's 18-bead data set; its card: :func:`shipped_model_card`).
        shield: Wrap the policy in the Algorithm 1 shield
            (:class:`oet_agents.shield.ShieldedPolicy`) with ``expert`` as the repair.
        expert: The shield's expert.
        **expert_kwargs: Passed to the expert.

    Raises:
        oet_agents.ihvin.model.CheckpointError: for a file that is not a loadable checkpoint
            of this architecture (the message names the mismatch).
    """
    policy = IHVINGATPolicy.load(shipped_checkpoint() if path is None else path)
    if not shield:
        return policy
    from oet_agents.shield import ShieldedPolicy

    return ShieldedPolicy(policy, expert=expert, **expert_kwargs)
