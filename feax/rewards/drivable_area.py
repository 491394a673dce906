"""DrivableAreaReward: how much of the planned ego footprint stays on the drivable area.

Footprint corners (Pacifica box at each planned pose) are tested against the scene's drivable
polygons (ROADBLOCK, INTERSECTION, CARPARK_AREA) with the strict crossing-number test, the
same rule as the PDM drivable-area compliance, on the planned poses rather than the simulation.
"""
from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from feax.geometry.boxes import ego_footprint
from feax.geometry.polygons import points_in_polygons
from feax.rewards.base import REWARDS, Reward
from feax.types import PolygonType, SceneBatch


def drivable_corner_mask(trajectories: Tensor, batch: SceneBatch) -> Tensor:
    """Which footprint corners lie strictly inside some drivable polygon.

    Args:
        trajectories: (B, G, H, 3) rear-axle poses, metres / radians.
        batch: the B scenes.

    Returns:
        (B, G, H, 4) bool.
    """
    B, G, H, _ = trajectories.shape
    corners = ego_footprint(trajectories.float())  # (B, G, H, 4, 2)
    drivable = torch.zeros_like(batch.polygon_mask)
    for code in PolygonType.DRIVABLE:
        drivable |= batch.polygon_types == code
    drivable &= batch.polygon_mask
    inside = points_in_polygons(corners.reshape(B, G * H * 4, 2), batch.polygons.float(), drivable)  # (B, M, P)
    return inside.any(-1).reshape(B, G, H, 4)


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
        inside = drivable_corner_mask(trajectories, batch)  # (B, G, H, 4)
        all_in = inside.flatten(2).all(-1)
        self.diagnostics = {"violation": (~all_in).to(trajectories.dtype)}
        if self.mode == "binary":
            return all_in.to(trajectories.dtype)
        return inside.flatten(2).float().mean(-1).to(trajectories.dtype)
