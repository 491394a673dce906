"""Rewards for GRPO post-training: per-trajectory scalars, summed with weights from YAML."""

from __future__ import annotations

from abc import ABC, abstractmethod

from torch import Tensor, nn

from feax.registry import new_registry
from feax.types import SceneBatch


class Reward(nn.Module, ABC):
    """Score of each sampled trajectory of each scene; higher is better.

    A reward may record extra per-trajectory diagnostics of its last call (e.g. the PDMS
    subscores) in ``self.diagnostics``, name -> (B, G) tensor; the GRPO module logs their means
    (``reward/<ClassName>/<name>``) next to the reward's own mean and std, so reward hacking shows.

    Args:
        weight: multiplier in the summed reward.
    """

    higher_is_better: bool = True

    def __init__(self, weight: float = 1.0) -> None:
        super().__init__()
        self.weight = float(weight)
        self.diagnostics: dict[str, Tensor] = {}

    @abstractmethod
    def forward(self, trajectories: Tensor, batch: SceneBatch) -> Tensor:
        """Reward values.

        Args:
            trajectories: (B, G, H, 3) poses in each scene's t0 rear-axle frame, metres / radians.
            batch: the B scenes.

        Returns:
            (B, G) rewards (unweighted; the module applies `weight`). No gradient is needed.
        """


REWARDS = new_registry("rewards", Reward)
