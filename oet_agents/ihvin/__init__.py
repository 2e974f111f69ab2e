"""IHVIN-GAT: the paper's learned decentralised planner (Sec. III-C, III-D).

Importing this subpackage imports torch; :mod:`oet_agents` itself does not.

>>> from oet_agents.ihvin import IHVINGAT, IHVINGATConfig, inputs_from_env
>>> model = IHVINGAT(IHVINGATConfig(variant="ihvin-gat"))
"""

from oet_agents.ihvin.config import (
    GRAPH_VARIANTS,
    SINGLE_TARGET_VARIANTS,
    VARIANTS,
    IHVINGATConfig,
)
from oet_agents.ihvin.inputs import INPUT_KEYS, inputs_from_env, pad_scenes
from oet_agents.ihvin.model import CHECKPOINT_FORMAT, IHVINGAT, CheckpointError

__all__ = [
    "CHECKPOINT_FORMAT",
    "GRAPH_VARIANTS",
    "IHVINGAT",
    "INPUT_KEYS",
    "SINGLE_TARGET_VARIANTS",
    "VARIANTS",
    "CheckpointError",
    "IHVINGATConfig",
    "inputs_from_env",
    "pad_scenes",
]
