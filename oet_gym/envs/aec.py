"""The AEC (turn-based) view of the parallel env, via PettingZoo's own conversion."""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.conversions import parallel_to_aec
from pettingzoo.utils.env import AECEnv

from oet_gym.config import OETConfig
from oet_gym.envs.parallel import OETParallelEnv

__all__ = ["env"]


def env(
    config: OETConfig | dict[str, Any] | None = None,
    render_mode: str | None = None,
    **overrides: Any,
) -> AECEnv:
    """The PettingZoo AEC env: agents act in turn, the joint step runs after the last one.

    Built with :func:`pettingzoo.utils.conversions.parallel_to_aec` over
    :class:`~oet_gym.envs.parallel.OETParallelEnv` (same spaces, rewards and infos).
    """
    return parallel_to_aec(OETParallelEnv(config, render_mode=render_mode, **overrides))
