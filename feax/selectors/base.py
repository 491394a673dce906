"""Candidate selectors: score N sampled plans per scene at inference so the best can be kept.

A selector sees only what a planner may see at t0 (the scene's map, route, ego state and t0
agents), never the logged futures. The built-in one scores each candidate with the PDM scorer
against a constant-velocity forecast; a learned scorer subclasses the same base.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from torch import Tensor, nn

from feax.registry import new_registry
from feax.types import SceneBatch


class Selector(nn.Module, ABC):
    """Scores candidate trajectories; higher is better."""

    @abstractmethod
    def forward(self, trajectories: Tensor, batch: SceneBatch) -> Tensor:
        """Score candidates.

        Args:
            trajectories: (B, G, H, 3) candidate poses (x, y, heading) at t = 0.5 .. 4.0 s,
                metres / radians, t0 rear-axle frame.
            batch: the B scenes (t0 information only may be used).

        Returns:
            (B, G) float scores, higher is better.
        """


def select_best(trajectories: Tensor, scores: Tensor) -> Tensor:
    """Candidates reordered by descending score (stable: the earlier sample wins ties), so index 0 is the pick.

    Args:
        trajectories: (B, G, H, 3); scores: (B, G).

    Returns:
        (B, G, H, 3).
    """
    order = torch.sort(scores, dim=1, descending=True, stable=True).indices
    return trajectories.gather(1, order[:, :, None, None].expand_as(trajectories))


SELECTORS = new_registry("selectors", Selector)
