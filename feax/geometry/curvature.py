"""The one curvature estimator of feax: smoothed, arc-length-parameterised, speed-adaptive bound.

FeaXDrive section 4.2 (`shared/specs/feaxdrive.md` section 4). The curvature regulariser, the
GRPO feasibility reward / comfort check and the violation metrics all call
:func:`curvature_profile`; nothing else in feax computes curvature. Metrics and reports use its
float64 default; the training loss chooses its dtype explicitly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor

# defaults of the authors' code (feaxdrive.md section 4)
BINOMIAL_5 = (1.0, 4.0, 6.0, 4.0, 1.0)
KAPPA_GEO = 0.166  # 1/m, Pacifica minimum turning radius 6.0 m
A_LAT_MAX = 6.0  # m/s^2
EPS_V = 1e-6  # m^2/s^2
EPS_ARC = 1e-6  # m, minimum arc-length increment
EPS_KAPPA = 1e-6  # stabiliser of the curvature denominator
METRIC_DTYPE = torch.float64  # the authors' metric precision; every metric / report path uses it
PHYSICAL_MIN_SPEED_MPS = 0.5  # the physical rate ignores points slower than this
STANDSTILL_PATH_M = 0.5  # an expert moving less than this in 4 s is a standstill scene (reports)


@dataclass
class CurvatureProfile:
    """Per-point curvature, speed and adaptive bound of a batch of trajectories (fp64 or fp32).

    Attributes:
        kappa: (..., H) signed curvature, 1/m (0 at the two end points of the profile).
        speed: (..., H) speed, m/s (0 at the two end points).
        bound: (..., H) adaptive bound min(kappa_geo, a_lat_max / (v^2 + eps_v)), 1/m.
        lateral_acceleration: (..., H) v^2 |kappa|, m/s^2.
        violation: (...) bool, any |kappa_i| > bound_i.
    """

    kappa: Tensor
    speed: Tensor
    bound: Tensor
    lateral_acceleration: Tensor
    violation: Tensor

    @property
    def excess(self) -> Tensor:
        """(..., H) curvature above the bound, relu(|kappa| - bound), 1/m."""
        return torch.relu(self.kappa.abs() - self.bound)

    @property
    def max_abs_kappa(self) -> Tensor:
        """(...) largest |kappa| over the profile, 1/m."""
        return self.kappa.abs().amax(-1)

    def violates(self, min_speed_mps: float = 0.0) -> Tensor:
        """(...) bool: some point at least `min_speed_mps` fast has |kappa_i| > bound_i.

        0 (default) is the paper's definition (`violation`); PHYSICAL_MIN_SPEED_MPS (0.5 m/s)
        gives the physical rate, which ignores the millimetre jitter of a near-standing plan.
        """
        if min_speed_mps <= 0:
            return self.violation
        return ((self.kappa.abs() > self.bound) & (self.speed >= min_speed_mps)).any(-1)


def adaptive_bound(
    speed: Tensor, kappa_geo: float = KAPPA_GEO, a_lat_max: float = A_LAT_MAX, eps_v: float = EPS_V
) -> Tensor:
    """Speed-adaptive curvature bound min(kappa_geo, a_lat_max / (v^2 + eps_v)).

    The geometric limit dominates below v* = sqrt(a_lat_max / kappa_geo) (6.0 m/s with the
    defaults), the lateral-acceleration limit above it.

    Args:
        speed: (...) speeds, m/s.
        kappa_geo: geometric bound, 1/m.
        a_lat_max: maximum lateral acceleration, m/s^2.
        eps_v: stabiliser, m^2/s^2.

    Returns:
        (...) bound, 1/m.

    Example:
        >>> [round(b, 4) for b in adaptive_bound(torch.tensor([0.0, 10.0])).tolist()]
        [0.166, 0.06]
    """
    dynamic = a_lat_max / (speed * speed + eps_v)
    return torch.minimum(dynamic, torch.full_like(dynamic, kappa_geo))


def smooth_positions(xy: Tensor, kernel: Sequence[float] | Tensor | None = BINOMIAL_5) -> Tensor:
    """Fixed 1-D smoothing of positions along the time axis with replicate padding.

    Args:
        xy: (..., H, 2) positions.
        kernel: odd-length taps (normalised to sum 1), or None / a single tap for no smoothing.

    Returns:
        (..., H, 2) smoothed positions.
    """
    if kernel is None:
        return xy
    k = torch.as_tensor(kernel, dtype=xy.dtype, device=xy.device).flatten()
    if k.numel() % 2 != 1:
        raise ValueError(f"smoothing kernel must have an odd number of taps, got {k.numel()}")
    if k.numel() == 1:
        return xy
    k = k / k.sum()
    r = k.numel() // 2
    H = xy.shape[-2]
    # replicate padding as an index clamp: works for any H, even H < number of taps
    idx = torch.arange(-r, H + r, device=xy.device).clamp(0, H - 1)
    padded = xy.index_select(-2, idx)
    out = padded[..., 0:H, :] * k[0]
    for j in range(1, k.numel()):
        out = out + padded[..., j : j + H, :] * k[j]
    return out


def curvature_profile(
    xy: Tensor,
    dt: float = 0.5,
    smoothing: Sequence[float] | Tensor | None = BINOMIAL_5,
    include_current_pose: bool = False,
    kappa_geo: float = KAPPA_GEO,
    a_lat_max: float = A_LAT_MAX,
    eps_v: float = EPS_V,
    eps_arc: float = EPS_ARC,
    eps_kappa: float = EPS_KAPPA,
    dtype: torch.dtype | str = METRIC_DTYPE,
) -> CurvatureProfile:
    """Curvature of planned (or simulated) positions, with per-point speed and adaptive bound.

    Steps (feaxdrive.md section 4, the authors' code): optional t0 pose prepended; binomial
    smoothing with replicate padding; arc-length increments dl = max(|dP|, eps_arc) on the
    smoothed points; at each interior point, with h1 = dl_{i-1} and h2 = dl_i, the chord first
    derivative p' = (P_{i+1} - P_{i-1}) / max(h1 + h2, eps_arc) and the second derivative
    p'' = 2 ((P_{i+1} - P_i) / h2 - (P_i - P_{i-1}) / h1) / max(h1 + h2, eps_arc);
    kappa = (x'y'' - y'x'') / max(x'^2 + y'^2, eps_kappa)^1.5, 0 at the end points; speed
    v_i = (h1 + h2) / (2 dt), 0 at the end points; bound min(kappa_geo, a_lat_max / (v^2 + eps_v)).

    The chord keeps |p'| <= 1 and stays well-conditioned where a neighbour coincides with the
    point (a stop): p' and p'' are then parallel and kappa is 0. (The second-order three-point
    derivative vanishes there, its denominator clamps and rounding noise becomes a huge kappa.)

    Computed in `dtype` with autocast disabled: float64 by default, the precision the authors'
    metric uses, so every metric and report caller gets the same flags whatever the input dtype.
    The training loss passes its own dtype explicitly (`AdaptiveCurvatureRegulariser.dtype`).
    Gradients are finite for degenerate input (coincident points, a stationary trajectory).

    Args:
        xy: (..., H, 2) positions in metres (extra trailing pose dims, e.g. heading, are
            ignored: (..., H, D) with D >= 2 is accepted). H = 8 planned poses at 2 Hz, or e.g.
            41 / 51 simulated states at 10 Hz with dt = 0.1.
        dt: seconds between consecutive points.
        smoothing: kernel taps (default [1, 4, 6, 4, 1] / 16), None for no smoothing.
        include_current_pose: prepend the t0 rear-axle origin (0, 0) before smoothing; the
            returned profile still has H entries, one per input point (the t0 entry is dropped).
        kappa_geo: geometric curvature bound, 1/m.
        a_lat_max: lateral-acceleration limit, m/s^2.
        eps_v: speed stabiliser of the dynamic bound, m^2/s^2.
        eps_arc: minimum arc-length increment (and chord length), m.
        eps_kappa: stabiliser of the curvature denominator.
        dtype: computation dtype, torch.float64 / torch.float32 or "float64" / "float32".

    Returns:
        CurvatureProfile with (..., H) kappa / speed / bound / lateral_acceleration in `dtype`
        and (...) violation.
    """
    if xy.shape[-1] < 2:
        raise ValueError(f"curvature_profile expects (..., H, 2) positions, got shape {tuple(xy.shape)}")
    if dt <= 0:
        raise ValueError(f"dt must be positive, got {dt}")
    dtype = resolve_dtype(dtype)
    with torch.autocast(device_type=xy.device.type, enabled=False):
        p = xy[..., :2].to(dtype)
        if include_current_pose:
            origin = torch.zeros_like(p[..., :1, :])
            p = torch.cat([origin, p], -2)
        n = p.shape[-2]
        if n < 3:
            zeros = torch.zeros(p.shape[:-1], dtype=p.dtype, device=p.device)
            bound = adaptive_bound(zeros, kappa_geo, a_lat_max, eps_v)
            prof = CurvatureProfile(
                zeros, zeros, bound, zeros, torch.zeros(p.shape[:-2], dtype=torch.bool, device=p.device)
            )
            return _drop_first(prof) if include_current_pose else prof
        ps = smooth_positions(p, smoothing)
        d = ps[..., 1:, :] - ps[..., :-1, :]  # (..., n-1, 2)
        # max(|d|, eps) as sqrt(max(|d|^2, eps^2)): no NaN gradient at |d| = 0
        dl = torch.sqrt(torch.clamp((d * d).sum(-1), min=eps_arc * eps_arc))  # (..., n-1)
        h1, h2 = dl[..., :-1], dl[..., 1:]  # (..., n-2): steps before / after interior point i
        back, ahead = d[..., :-1, :], d[..., 1:, :]  # P_i - P_{i-1}, P_{i+1} - P_i
        span = torch.clamp(h1 + h2, min=eps_arc).unsqueeze(-1)
        d1 = (back + ahead) / span  # the chord (P_{i+1} - P_{i-1}) / (h1 + h2)
        d2 = 2.0 * (ahead / h2.unsqueeze(-1) - back / h1.unsqueeze(-1)) / span
        num = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
        speed_sq = torch.clamp((d1 * d1).sum(-1), min=eps_kappa)
        k_int = num / (speed_sq * torch.sqrt(speed_sq))
        v_int = 0.5 * (h1 + h2) / dt
        pad = torch.zeros_like(k_int[..., :1])
        kappa = torch.cat([pad, k_int, pad], -1)
        speed = torch.cat([pad, v_int, pad], -1)
        bound = adaptive_bound(speed, kappa_geo, a_lat_max, eps_v)
        lat = speed * speed * kappa.abs()
        prof = CurvatureProfile(kappa, speed, bound, lat, (kappa.abs() > bound).any(-1))
        return _drop_first(prof) if include_current_pose else prof


def resolve_dtype(dtype: torch.dtype | str) -> torch.dtype:
    """torch.float32 / torch.float64 from a dtype or its name ("float32", "float64", "fp32", "fp64").

    Raises:
        ValueError: for any other dtype (half precision is no curvature precision).
    """
    names = {"float32": torch.float32, "fp32": torch.float32, "float64": torch.float64, "fp64": torch.float64}
    out = names.get(dtype) if isinstance(dtype, str) else dtype
    if out not in (torch.float32, torch.float64):
        raise ValueError(f"curvature dtype must be float32 or float64, got {dtype!r}")
    return out


def _drop_first(p: CurvatureProfile) -> CurvatureProfile:
    """Drop the prepended t0 entry (an end point: kappa 0, so the violation is unchanged)."""
    return CurvatureProfile(
        p.kappa[..., 1:], p.speed[..., 1:], p.bound[..., 1:], p.lateral_acceleration[..., 1:], p.violation
    )


def curvature_loss(
    profile: CurvatureProfile, a_lat_max: float = A_LAT_MAX, lateral_acceleration_term: bool = True
) -> Tensor:
    """Hinge-squared feasibility loss per trajectory (paper eq. L_cur, plus the official code's term).

    L = mean_i relu(|kappa_i| - bound_i)^2 [+ mean_i relu(v_i^2 |kappa_i| - a_lat_max)^2].

    Args:
        profile: output of :func:`curvature_profile`, (..., H).
        a_lat_max: lateral-acceleration limit of the optional second term, m/s^2.
        lateral_acceleration_term: add the lateral-acceleration hinge.

    Returns:
        (...) loss per trajectory.
    """
    loss = (profile.excess**2).mean(-1)
    if lateral_acceleration_term:
        loss = loss + (torch.relu(profile.lateral_acceleration - a_lat_max) ** 2).mean(-1)
    return loss
