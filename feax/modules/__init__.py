"""LightningModules: the imitation-learning stage and GRPO post-training."""
from feax.modules.il import ILModule
from feax.modules.grpo import GRPOModule

__all__ = ["ILModule", "GRPOModule"]
