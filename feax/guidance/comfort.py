"""Comfort guidance: the PDM score's comfort bounds on the states its tracker reaches from the plan.

Not in the paper. The PDM score checks comfort on the simulated states (pdms.md section 9):
six Savitzky-Golay filtered signals (longitudinal / lateral acceleration, jerk magnitude,
longitudinal jerk, yaw acceleration, yaw rate) within fixed bounds. A plan that collision
guidance makes brake hard is tracked into a deceleration past -4.05 m/s^2, mostly in the first
second. This operator takes the hinge-squared excess of those signals over tightened bounds,
through the scorer's own filters (`feax.scoring.comfort.comfort_signals`) and its
differentiable tracker (`feax.guidance.collision.tracked_states`).
"""

from __future__ import annotations

import torch
from torch import Tensor

from feax.guidance.base import GUIDANCE, GuidanceContext, GuidanceOperator
from feax.guidance.collision import tracked_states
from feax.guidance.update import GuidanceSchedule
from feax.scoring.comfort import COMFORT_BOUNDS, comfort_signals


@GUIDANCE.register
class ComfortGuidance(GuidanceOperator):
    """Hinge-squared excess of the tracked states' comfort signals over (1 - margin) x the v1 bounds.

    Cost per trajectory: sum over the six signals of mean_t (relu(s_t - (1 - margin) hi) +
    relu((1 - margin) lo - s_t))^2 / span^2, with span = hi - lo (so accelerations, jerks and
    yaw rates weigh alike). Samples inside the tightened bounds cost 0 and do not move.

    Args:
        weight: multiplier of the cost when operators are summed.
        margin: relative tightening of every bound, in [0, 1) (the update moves by fixed steps).
        schedule: this operator's own update schedule; None (default) shares the planner's.
    """

    def __init__(self, weight: float = 1.0, margin: float = 0.05, schedule: GuidanceSchedule | None = None) -> None:
        super().__init__(weight, schedule)
        if not 0.0 <= margin < 1.0:
            raise ValueError(f"ComfortGuidance.margin must be in [0, 1), got {margin}")
        self.margin = float(margin)

    def cost(self, x0: Tensor, context: GuidanceContext) -> Tensor:
        """Per-trajectory comfort excess, 0 for samples inside the tightened bounds.

        Args:
            x0: (N, 8, 3) poses at 0.5 s spacing, metres / radians.
            context: scenes (t0 velocity and acceleration) and (N,) scene_index.

        Returns:
            (N,) cost, dimensionless.
        """
        states = tracked_states(x0, context.batch, context.scene_index)
        signals = comfort_signals(states, rounded=False)  # (N, 6, 41)
        bounds = torch.tensor(COMFORT_BOUNDS, dtype=signals.dtype, device=signals.device)  # (6, 2)
        lo, hi = (1.0 - self.margin) * bounds[:, :1], (1.0 - self.margin) * bounds[:, 1:]
        excess = torch.relu(signals - hi) + torch.relu(lo - signals)
        span = bounds[:, 1:] - bounds[:, :1]
        return ((excess / span) ** 2).mean(-1).sum(-1)
