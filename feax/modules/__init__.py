"""LightningModules: the imitation-learning stage (and, later, GRPO post-training)."""
from feax.modules.il import ILModule

__all__ = ["ILModule"]
