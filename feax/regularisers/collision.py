"""Collision regulariser (not in the paper): the predicted plan may not come closer to the logged
objects than the expert did.

The imitation loss treats a 1 m error beside a parked car like a 1 m error in open road; the PDM
score does not (an at-fault collision zeroes the scene, and most of the trained planner's zero
scores are collisions; `docs/planner.md`). This term adds the missing signal in training, where
the objects' logged futures are known (an oracle at test time, legitimate for a training loss):

    L_col = mean_b mean_k sum_a relu(min(margin_m, d_exp[b, k, a]) - d_pred[b, k, a])^2

with d the signed box distance between the ego footprint and object a at pose k
(`feax.guidance.collision`: the boxes and the distance `CollisionGuidance` uses), optionally
at TTC-style look-aheads. Clamping at the expert's own distance means the expert's future costs
exactly 0: the term never pulls the model away from what it imitates, only away from objects the
expert kept clear of.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from feax.guidance.collision import close_pairs, ego_boxes, object_boxes, signed_box_distance
from feax.regularisers.base import REGULARISERS, Regulariser
from feax.types import SceneBatch


@REGULARISERS.register
class CollisionRegulariser(Regulariser):
    """Hinge-squared intrusion of the predicted ego box towards the logged objects, relative to
    the expert's clearance.

    Args:
        weight: loss weight the planner applies (the loss is in m^2).
        margin_m: clearance (m) below which a pose-object pair counts, unless the expert was
            closer (then the expert's distance is the bound).
        lookahead_s: TTC-style look-aheads (s), see `feax.guidance.collision.ego_boxes`; () = the
            poses only.
        agent_types: object type codes to keep (None: all).
    """

    def __init__(
        self,
        weight: float = 0.01,
        margin_m: float = 0.5,
        lookahead_s: Sequence[float] = (),
        agent_types: Sequence[int] | None = None,
    ) -> None:
        super().__init__(weight)
        if not margin_m >= 0:
            raise ValueError(f"CollisionRegulariser.margin_m must be >= 0, got {margin_m}")
        self.margin_m = float(margin_m)
        self.lookahead_s = tuple(float(t) for t in lookahead_s)
        if any(not t > 0 for t in self.lookahead_s):
            raise ValueError(f"CollisionRegulariser.lookahead_s must hold positive times, got {list(lookahead_s)}")
        self.agent_types = None if agent_types is None else [int(t) for t in agent_types]

    def per_sample(self, x0: Tensor, batch: SceneBatch) -> Tensor:
        """(B, H, 3) predicted poses (metres / radians) -> (B,) loss per scene, m^2."""
        B, H = x0.shape[:2]
        idx = torch.arange(B, device=x0.device)
        boxes, valid = object_boxes(batch, idx, H, "logged", self.lookahead_s, self.agent_types)  # (B, K, A, 5)
        pred = ego_boxes(x0, self.lookahead_s)  # (B, K, 5)
        K = pred.shape[1]
        # exact distances only for the pairs that can come within the margin: the others cost 0
        # (most of the B x K x A pairs)
        b, k, a = close_pairs(pred, boxes, valid, self.margin_m)
        if b.numel() == 0:
            return (x0 * 0).sum((1, 2))
        d = signed_box_distance(pred[b, k], boxes[b, k, a])
        with torch.no_grad():
            d_exp = signed_box_distance(ego_boxes(batch.expert_future, self.lookahead_s)[b, k], boxes[b, k, a])
        intrusion = torch.relu(torch.clamp(d_exp, max=self.margin_m) - d)
        out = torch.zeros(B, dtype=intrusion.dtype, device=x0.device).index_add(0, b, intrusion * intrusion)
        return (out / K).to(x0.dtype)

    def forward(self, x0: Tensor, batch: SceneBatch) -> Tensor:
        """Unweighted L_col averaged over the batch (m^2)."""
        return self.per_sample(x0, batch).mean()
