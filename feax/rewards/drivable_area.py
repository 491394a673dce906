"""DrivableAreaReward: how much of the planned ego footprint stays on the drivable area.

Footprint corners (Pacifica box at each planned pose) are tested against the scene's drivable
polygons (ROADBLOCK, INTERSECTION, CARPARK_AREA) with the strict crossing-number test, the
same rule as the PDM drivable-area compliance, on the planned poses rather than the simulation.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from feax.metrics.functional import drivable_corners_inside
from feax.rewards.base import REWARDS, Reward
from feax.types import SceneBatch


@REWARDS.register
class DrivableAreaReward(Reward):
    """1 when every footprint corner of every planned pose is on the drivable area.

    Args:
        weight: multiplier in the summed reward.
        mode: "binary" (all corners inside, else 0) or "fraction" (share of corners inside).

    Diagnostics: ``violation`` (B, G) 0/1 (some corner off the drivable area).
    """

    def __init__(self, weight: float = 1.0, mode: Literal["binary", "fraction"] = "binary") -> None:
        super().__init__(weight)
        if mode not in ("binary", "fraction"):
            raise ValueError(f"DrivableAreaReward mode must be 'binary' or 'fraction', got {mode!r}")
        self.mode = mode

    @torch.no_grad()
    def forward(self, trajectories: Tensor, batch: SceneBatch) -> Tensor:
        inside = drivable_corners_inside(trajectories, batch)  # (B, G, H, 4), the violation metric's own test
        all_in = inside.flatten(2).all(-1)
        self.diagnostics = {"violation": (~all_in).to(trajectories.dtype)}
        if self.mode == "binary":
            return all_in.to(trajectories.dtype)
        return inside.flatten(2).float().mean(-1).to(trajectories.dtype)
