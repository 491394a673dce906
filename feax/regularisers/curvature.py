"""Adaptive curvature regulariser: hinge-squared excess of |kappa| over the speed-adaptive bound.

FeaXDrive section 4.2 (`shared/specs/feaxdrive.md` section 4, step 7): L_cur = mean_i
relu(|kappa_i| - kappa_adp_i)^2, plus the official code's lateral-acceleration hinge
mean_i relu(v_i^2 |kappa_i| - a_lat_max)^2, on the de-normalised clamped x0_hat, with the one
estimator of feax (the chord first derivative) in an explicitly chosen dtype.
"""

from __future__ import annotations

from typing import Literal, Sequence

import torch
from torch import Tensor

from feax.geometry.curvature import A_LAT_MAX, BINOMIAL_5, EPS_V, KAPPA_GEO, curvature_loss, curvature_profile
from feax.regularisers.base import REGULARISERS, Regulariser
from feax.types import POSE_DT, SceneBatch


@REGULARISERS.register
class AdaptiveCurvatureRegulariser(Regulariser):
    """Penalises curvature above min(kappa_geo, a_lat_max / (v^2 + eps_v)) (lambda_cur = 0.01).

    Args:
        weight: lambda_cur, the loss weight the planner applies.
        kappa_geo: geometric curvature bound, 1/m (Pacifica: 1 / 6.0 m).
        a_lat_max: lateral-acceleration limit, m/s^2.
        eps_v: stabiliser of the dynamic bound, m^2/s^2.
        lateral_acceleration_term: add mean relu(v^2 |kappa| - a_lat_max)^2 (the official code).
        smoothing: smoothing kernel taps (default binomial [1, 4, 6, 4, 1]); null for none.
        include_current_pose: prepend the t0 pose before estimating curvature.
        dt: seconds between planned poses.
        min_speed_mps: ignore points slower than this (m/s). 0 (default) is the paper's form.
            Near-standstill plans have centimetre steps whose curvature is enormous, so on data
            with many stops the paper form can dominate the x0 loss (see docs/planner.md).
        max_excess: cap of the per-point curvature excess (1/m) and lateral-acceleration
            excess (m/s^2) before squaring; None (default) is the paper's form.
        dtype: precision of the curvature computation, "float32" (default) or "float64" (the
            metric's precision). Positions arrive in fp32 from the planner either way.
        straight_through_bf16: the authors' precision path. Their loss sees the bf16 decoder
            output of bf16-mixed training, de-normalised: the *normalised* x0 on the bf16 grid
            (about 0.13 m near the ego for NAVSIM's x range), where an accurate standstill
            prediction becomes exactly coincident points, whose curvature and gradient are 0.
            With this option the positions are normalised with the planner's normaliser
            (bound by `bind_normalizer`; `DiffusionPlanner` does it), rounded to bf16,
            de-normalised, and the gradient passes straight through (identity). Off by
            default (the exact fp32 positions).
    """

    def __init__(
        self,
        weight: float = 0.01,
        kappa_geo: float = KAPPA_GEO,
        a_lat_max: float = A_LAT_MAX,
        eps_v: float = EPS_V,
        lateral_acceleration_term: bool = True,
        smoothing: Sequence[float] | None = BINOMIAL_5,
        include_current_pose: bool = False,
        dt: float = POSE_DT,
        min_speed_mps: float = 0.0,
        max_excess: float | None = None,
        dtype: Literal["float32", "float64"] = "float32",
        straight_through_bf16: bool = False,
    ) -> None:
        super().__init__(weight)
        self.kappa_geo = float(kappa_geo)
        self.a_lat_max = float(a_lat_max)
        self.eps_v = float(eps_v)
        self.lateral_acceleration_term = bool(lateral_acceleration_term)
        self.smoothing = None if smoothing is None else tuple(float(k) for k in smoothing)
        self.include_current_pose = bool(include_current_pose)
        self.dt = float(dt)
        self.min_speed_mps = float(min_speed_mps)
        self.max_excess = None if max_excess is None else float(max_excess)
        if dtype not in ("float32", "float64"):
            raise ValueError(f"AdaptiveCurvatureRegulariser dtype must be 'float32' or 'float64', got {dtype!r}")
        self.dtype = dtype
        self.straight_through_bf16 = bool(straight_through_bf16)
        self._normalizer: object | None = None

    def bind_normalizer(self, normalizer: object) -> None:
        """Give the regulariser the planner's `TrajectoryNormalizer` (for `straight_through_bf16`).

        Held as a plain reference, not a submodule, so the state dict is unchanged.
        """
        object.__setattr__(self, "_normalizer", normalizer)

    def bf16_positions(self, x0: Tensor) -> Tensor:
        """(..., H, 3) poses in metres -> the same with xy on the normalised bf16 grid (straight-through).

        Raises:
            RuntimeError: no normaliser bound.
        """
        norm = self._normalizer
        if norm is None:
            raise RuntimeError(
                "AdaptiveCurvatureRegulariser(straight_through_bf16=true) needs the planner's normaliser: "
                "use it inside DiffusionPlanner, or call bind_normalizer(normalizer) first"
            )
        rounded = norm.denormalize(norm.normalize(x0.float()).to(torch.bfloat16).float()).to(x0.dtype)  # type: ignore[attr-defined]
        # forward: the rounded poses; backward: the identity
        return x0 + (rounded - x0).detach()

    def forward(self, x0: Tensor, batch: SceneBatch | None = None) -> Tensor:
        """Unweighted L_cur averaged over the batch.

        Args:
            x0: (B, H, 3) (or (..., H, >=2); (..., H, 3) with straight_through_bf16) predicted
                poses, metres / radians.
            batch: unused (the bound depends on the trajectory's own speed).

        Returns:
            () fp32 scalar.
        """
        xy = (self.bf16_positions(x0) if self.straight_through_bf16 else x0)[..., :2]
        profile = curvature_profile(
            xy,
            dt=self.dt,
            smoothing=self.smoothing,
            include_current_pose=self.include_current_pose,
            kappa_geo=self.kappa_geo,
            a_lat_max=self.a_lat_max,
            eps_v=self.eps_v,
            dtype=self.dtype,
        )
        if self.min_speed_mps <= 0 and self.max_excess is None:
            return curvature_loss(profile, self.a_lat_max, self.lateral_acceleration_term).mean().float()
        keep = (profile.speed >= self.min_speed_mps).to(profile.excess.dtype)
        excess = profile.excess
        lat = torch.relu(profile.lateral_acceleration - self.a_lat_max)
        if self.max_excess is not None:
            excess, lat = excess.clamp_max(self.max_excess), lat.clamp_max(self.max_excess)
        loss = (keep * excess**2).mean(-1)
        if self.lateral_acceleration_term:
            loss = loss + (keep * lat**2).mean(-1)
        return loss.mean().float()
