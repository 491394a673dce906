"""Lane-centre keeping guidance: a softplus barrier on the lateral offset from the centerline."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from feax.geometry.polyline import project_to_polyline
from feax.guidance import GUIDANCE, GuidanceContext, GuidanceOperator


@GUIDANCE.register
class LaneCentreGuidance(GuidanceOperator):
    """Penalises planned rear-axle positions more than `tolerance_m` from the route centerline.

    Args:
        weight: multiplier when summed with other operators.
        tolerance_m: lateral offset (m) that costs (almost) nothing.
        beta_m: softness of the barrier (m).
        heading_weight: weight of the heading misalignment term (1 - cos of the error).
    """

    def __init__(
        self, weight: float = 1.0, tolerance_m: float = 0.5, beta_m: float = 0.2, heading_weight: float = 0.5
    ) -> None:
        super().__init__(weight)
        self.tolerance_m = tolerance_m
        self.beta_m = beta_m
        self.heading_weight = heading_weight

    def cost(self, x0: Tensor, context: GuidanceContext) -> Tensor:
        """(B*G, H, 3) metres -> (B*G,) mean barrier over the H poses."""
        batch = context.batch
        line = batch.centerline[context.scene_index, :, :2].to(x0.dtype)  # (BG, L, 2)
        mask = batch.centerline_mask[context.scene_index]
        proj = project_to_polyline(x0[..., :2], line, mask)
        lateral = F.softplus((proj.distance - self.tolerance_m) / self.beta_m) * self.beta_m
        heading = 1.0 - torch.cos(x0[..., 2] - proj.tangent)
        return (lateral + self.heading_weight * heading).mean(-1)
