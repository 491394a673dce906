"""CurvatureFeasibilityReward: the FA-GRPO feasibility preference R_fea (paper section 4.4).

It uses the one curvature estimator of feax (`feax.geometry.curvature`, the paper's section 4.2)
on the planned poses: a trajectory is feasible when every |kappa_i| <= kappa_adp_i.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from feax.geometry.curvature import A_LAT_MAX, KAPPA_GEO, curvature_profile
from feax.rewards.base import REWARDS, Reward
from feax.types import POSE_DT, SceneBatch


@REWARDS.register
class CurvatureFeasibilityReward(Reward):
    """1 for a curvature-feasible trajectory; 0 (binary) or a linear fall-off (graded) otherwise.

    Graded: r = clamp(1 - max_i (|kappa_i| / kappa_adp_i - 1)_+ / tolerance, 0, 1), so a
    trajectory whose worst point exceeds its bound by the fraction `tolerance` gets 0 and a
    near-feasible one keeps most of the reward (a denser signal than binary in small groups).

    Args:
        weight: lambda_fea in r = R_task + lambda_fea R_fea.
        mode: "binary" or "graded".
        tolerance: relative excess over the bound at which the graded reward reaches 0.
        include_current_pose: prepend the t0 pose before estimating (default off, as the authors).
        kappa_geo: geometric bound, 1/m (Pacifica: 0.166).
        a_lat_max: lateral-acceleration limit of the speed-adaptive bound, m/s^2.
        dt: seconds between planned poses.
        min_speed_mps: points slower than this are not checked (0: every point, the paper's
            definition). At near-zero speed, centimetre wiggles of the smoothed positions give
            |kappa| far above kappa_geo, so most stopped or creeping plans (and, with the
            sampling noise of a stochastic rollout, most low-speed rollouts) count as violations.

    Diagnostics: ``violation`` (B, G) 0/1, ``max_excess_ratio`` (B, G) max_i |kappa_i| / kappa_adp_i.
    """

    def __init__(
        self,
        weight: float = 1.0,
        mode: Literal["binary", "graded"] = "binary",
        tolerance: float = 1.0,
        include_current_pose: bool = False,
        kappa_geo: float = KAPPA_GEO,
        a_lat_max: float = A_LAT_MAX,
        dt: float = POSE_DT,
        min_speed_mps: float = 0.0,
    ) -> None:
        super().__init__(weight)
        if mode not in ("binary", "graded"):
            raise ValueError(f"CurvatureFeasibilityReward mode must be 'binary' or 'graded', got {mode!r}")
        if not tolerance > 0:
            raise ValueError(f"CurvatureFeasibilityReward tolerance must be > 0, got {tolerance}")
        self.mode = mode
        self.tolerance = float(tolerance)
        self.include_current_pose = include_current_pose
        self.kappa_geo = float(kappa_geo)
        self.a_lat_max = float(a_lat_max)
        self.dt = float(dt)
        self.min_speed_mps = float(min_speed_mps)

    @torch.no_grad()
    def forward(self, trajectories: Tensor, batch: SceneBatch) -> Tensor:
        prof = curvature_profile(
            trajectories[..., :2],
            dt=self.dt,
            include_current_pose=self.include_current_pose,
            kappa_geo=self.kappa_geo,
            a_lat_max=self.a_lat_max,
        )
        checked = prof.speed >= self.min_speed_mps  # (B, G, H)
        ratio = torch.where(checked, prof.kappa.abs() / prof.bound, torch.zeros_like(prof.kappa)).amax(-1)  # (B, G)
        violating = ((prof.kappa.abs() > prof.bound) & checked).any(-1)
        violation = violating.to(trajectories.dtype)
        self.diagnostics = {"violation": violation, "max_excess_ratio": ratio}
        if self.mode == "binary":
            return 1.0 - violation
        graded = (1.0 - (ratio - 1.0).clamp(min=0.0) / self.tolerance).clamp(0.0, 1.0)
        # the strict-inequality violation flag decides feasibility, so r = 1 exactly when feasible
        return torch.where(violating, graded, torch.ones_like(graded)).to(trajectories.dtype)
