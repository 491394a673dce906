"""Progress-with-comfort reward: normalised route progress minus a jerk penalty."""

from __future__ import annotations

import torch
from torch import Tensor

from feax.geometry.polyline import project_to_polyline
from feax.rewards import REWARDS, Reward
from feax.types import POSE_DT, SceneBatch


@REWARDS.register
class ProgressComfortReward(Reward):
    """r = progress / max progress in the group - comfort_weight * jerk excess.

    Progress is the arc length along the route centerline from the t0 pose to the last planned
    pose (negative progress counts as 0). The group maximum normalises it, as NAVSIM's EP does,
    unless it is below `min_progress_m`, where every non-reversing plan gets 1. Longitudinal
    jerk comes from second differences of the planned speed (poses at 2 Hz, m/s^3).

    Args:
        weight: multiplier in the summed reward.
        jerk_limit: comfortable |jerk| in m/s^3 (NAVSIM's longitudinal bound is 4.13).
        comfort_weight: penalty per unit of relative jerk excess.
        min_progress_m: below this group maximum, progress is not normalised (m).
    """

    def __init__(
        self, weight: float = 1.0, jerk_limit: float = 4.13, comfort_weight: float = 0.5, min_progress_m: float = 5.0
    ) -> None:
        super().__init__(weight)
        self.jerk_limit = jerk_limit
        self.comfort_weight = comfort_weight
        self.min_progress_m = min_progress_m

    @torch.no_grad()
    def forward(self, trajectories: Tensor, batch: SceneBatch) -> Tensor:
        """(B, G, H, 3) metres -> (B, G)."""
        B, G, H, _ = trajectories.shape
        line = batch.centerline[..., :2].to(trajectories.dtype)
        pts = torch.cat([torch.zeros_like(trajectories[:, :, :1, :2]), trajectories[:, :, -1:, :2]], 2)  # t0 and end
        proj = project_to_polyline(pts.reshape(B, G * 2, 2), line, batch.centerline_mask).arc_length.view(B, G, 2)
        progress = (proj[..., 1] - proj[..., 0]).clamp_min(0)
        best = progress.max(-1, keepdim=True).values
        norm = torch.where(best > self.min_progress_m, progress / best.clamp_min(1e-6), torch.ones_like(progress))
        xy = torch.cat([torch.zeros_like(trajectories[:, :, :1, :2]), trajectories[..., :2]], 2)
        speed = (xy[:, :, 1:] - xy[:, :, :-1]).norm(dim=-1) / POSE_DT  # (B, G, H)
        v0 = batch.ego_velocity[:, None, None, 0].to(speed)
        speed = torch.cat([v0.expand(B, G, 1), speed], -1)
        jerk = torch.diff(speed, n=2, dim=-1) / POSE_DT**2
        excess = (jerk.abs() - self.jerk_limit).clamp_min(0) / self.jerk_limit
        return norm - self.comfort_weight * excess.mean(-1)
