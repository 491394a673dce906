"""Curvature guidance: the adaptive curvature bound of the regulariser, applied at sampling time.

Not in the paper (its reverse-process guidance is drivable-area only). The trained planner's
plans that break the bound do so mostly at 1-3 m/s, turning tighter than the Pacifica's 6 m
radius (|kappa| 0.2-0.3 1/m against kappa_geo 0.166); this operator bends those samples back
under the bound on the last sampler step, with the one curvature estimator of feax
(`feax.geometry.curvature`) and the planner-side update of every operator
(`feax.guidance.update.guide`) under a schedule of its own (many small steps). With
min_speed_mps 0 and smaller steps it also straightens the jitter of plans near a stop, which
the paper's (faithful) flag counts. Feasible samples get zero cost and zero gradient.
"""

from __future__ import annotations

import torch
from torch import Tensor

from feax.geometry.curvature import A_LAT_MAX, KAPPA_GEO, PHYSICAL_MIN_SPEED_MPS, curvature_profile
from feax.guidance.base import GUIDANCE, GuidanceContext, GuidanceOperator
from feax.guidance.update import GuidanceSchedule
from feax.types import POSE_DT

# The last sampler step only, ten steps of 0.01 (normalised): the plans that break the bound need
# centimetres, not the drivable-area operator's single step of 0.05 (about 1-2 m here).
DEFAULT_SCHEDULE = GuidanceSchedule(num_guided_steps=1, step_size=0.01, inner_iterations=10)


@GUIDANCE.register
class CurvatureGuidance(GuidanceOperator):
    """Hinge-squared excess of |kappa| over a tightened adaptive bound, on the planned poses.

    Cost per trajectory: mean_i keep_i relu(|kappa_i| - (1 - margin) kappa_adp_i)^2 with
    kappa_adp_i = min(kappa_geo, a_lat_max / v_i^2), keep_i = [v_i >= min_speed_mps]. The
    margin aims the update under the bound (the update moves by a fixed step, so aiming at the
    bound itself would leave half the samples just above it).

    Args:
        weight: multiplier of the cost when operators are summed. With its own schedule (the
            default) the operator is guided alone and the per-sample normalisation of the
            update makes the weight irrelevant; with schedule None it is summed with the
            operators sharing the planner's schedule, and the weight sets which direction wins
            where both are active.
        margin: relative tightening of the bound, in [0, 1).
        min_speed_mps: points slower than this are left alone (m/s). The default 0.5 m/s is the
            physical rate's threshold. 0 bends the centimetre jitter of a plan near a stop too,
            which only small steps do without rewriting the stop (planner/feaxdrive_il.yaml runs
            such a pass, steps of 0.0002, before the physical one; in steps of 0.01 it turns
            slow plans into real turns).
        kappa_geo: geometric bound, 1/m.
        a_lat_max: lateral-acceleration limit of the bound, m/s^2.
        dt: seconds between planned poses.
        schedule: this operator's own update schedule (default: the last sampler step, 10
            inner steps of 0.01); None to share the planner's schedule and update.
    """

    def __init__(
        self,
        weight: float = 1.0,
        margin: float = 0.1,
        min_speed_mps: float = PHYSICAL_MIN_SPEED_MPS,
        kappa_geo: float = KAPPA_GEO,
        a_lat_max: float = A_LAT_MAX,
        dt: float = POSE_DT,
        schedule: GuidanceSchedule | None = DEFAULT_SCHEDULE,
    ) -> None:
        super().__init__(weight, schedule)
        if not 0.0 <= margin < 1.0:
            raise ValueError(f"CurvatureGuidance.margin must be in [0, 1), got {margin}")
        if min_speed_mps < 0:
            raise ValueError(f"CurvatureGuidance.min_speed_mps must be >= 0, got {min_speed_mps}")
        self.margin = float(margin)
        self.min_speed_mps = float(min_speed_mps)
        self.kappa_geo = float(kappa_geo)
        self.a_lat_max = float(a_lat_max)
        self.dt = float(dt)

    def cost(self, x0: Tensor, context: GuidanceContext) -> Tensor:
        """Per-trajectory excess cost, 0 for samples under the tightened bound.

        Args:
            x0: (N, H, 3) poses, metres / radians.
            context: unused (the bound depends on the trajectory's own speed).

        Returns:
            (N,) cost, (1/m)^2.
        """
        profile = curvature_profile(
            x0[..., :2], dt=self.dt, kappa_geo=self.kappa_geo, a_lat_max=self.a_lat_max, dtype=torch.float32
        )
        keep = (profile.speed >= self.min_speed_mps).to(profile.kappa.dtype)
        excess = torch.relu(profile.kappa.abs() - (1.0 - self.margin) * profile.bound)
        return (keep * excess * excess).mean(-1).to(x0.dtype)
