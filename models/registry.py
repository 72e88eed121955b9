"""Policy families by registry name (`PolicyConfig.architecture`), LeRobot-style: training,
checkpoints and evaluation build a model through `build_policy` and never name a class."""

from __future__ import annotations

from collections.abc import Callable

from torch import nn

from models.config import PolicyConfig
from models.conv_bc import ConvBCPolicy
from models.policy import ArpsPolicy

POLICIES: dict[str, Callable[..., nn.Module]] = {"arps": ArpsPolicy, "conv_bc": ConvBCPolicy}


def build_policy(cfg: PolicyConfig, inference_only: bool = False) -> nn.Module:
    """The model of `cfg.architecture`; `inference_only` builds only what inference runs."""
    return POLICIES[cfg.architecture](cfg, inference_only=inference_only)
