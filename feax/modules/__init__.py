"""LightningModules: the imitation-learning stage and GRPO post-training."""

from feax.modules.grpo import GRPOModule
from feax.modules.il import ILModule

__all__ = ["ILModule", "GRPOModule"]
