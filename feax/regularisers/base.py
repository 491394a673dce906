"""Training regularisers on the predicted clean trajectory (metres)."""

from __future__ import annotations

from abc import ABC, abstractmethod

from torch import Tensor, nn

from feax.registry import new_registry
from feax.types import SceneBatch


class Regulariser(nn.Module, ABC):
    """A scalar training loss on x0_hat; the planner adds ``weight * forward(...)``.

    Args:
        weight: loss weight (lambda in the paper).
    """

    def __init__(self, weight: float = 1.0) -> None:
        super().__init__()
        self.weight = float(weight)

    def bind_normalizer(self, normalizer: object) -> None:
        """Called by `DiffusionPlanner` with its `TrajectoryNormalizer` (default: ignored).

        A regulariser that needs the normalised scale (e.g. the curvature regulariser's bf16
        path) keeps a plain reference; it must not become a submodule (the state dict stays).
        """

    @abstractmethod
    def forward(self, x0: Tensor, batch: SceneBatch) -> Tensor:
        """Loss value.

        Args:
            x0: (B, H, 3) de-normalised, clamped predicted poses, metres / radians.
            batch: the scenes (for speed, map, ...).

        Returns:
            () scalar loss (unweighted; the planner applies `weight`).
        """


REGULARISERS = new_registry("regularisers", Regulariser)
