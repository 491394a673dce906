"""Displacement of plans from the expert: ADE, FDE (m) and the mean heading error (rad)."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric

from feax.geometry.se2 import wrap_angle
from feax.types import SceneBatch

__all__ = ["DisplacementError"]


class DisplacementError(Metric):
    """Average and final displacement error to the expert (m), and the mean heading error (rad).

    compute() returns {"ade": ..., "fde": ..., "heading_error": ...}.
    """

    higher_is_better = False
    full_state_update = False
    ade_sum: Tensor  # () float64 states
    fde_sum: Tensor
    heading_sum: Tensor
    count: Tensor

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("ade_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("fde_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("heading_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, trajectories: Tensor, batch: SceneBatch) -> None:
        """trajectories: (B, H, 3) metres / radians."""
        gt = batch.expert_future.to(trajectories)
        d = (trajectories[..., :2] - gt[..., :2]).norm(dim=-1)  # (B, H)
        dh = wrap_angle(trajectories[..., 2] - gt[..., 2])
        self.ade_sum += d.mean(-1).double().sum()
        self.fde_sum += d[:, -1].double().sum()
        self.heading_sum += dh.abs().mean(-1).double().sum()
        self.count += d.shape[0]

    def compute(self) -> dict[str, Tensor]:
        n = self.count.clamp(min=1)
        return {
            "ade": (self.ade_sum / n).float(),
            "fde": (self.fde_sum / n).float(),
            "heading_error": (self.heading_sum / n).float(),
        }
