"""Trajectory-space feasibility metrics of FeaXDrive: curvature and drivable-area violation rates,
and violation counts by t0 speed bucket (paper section 5, `shared/specs/feaxdrive.md` section 4).

A plan *violates curvature* when any |kappa_i| exceeds the speed-adaptive bound (the shared
estimator `feax.geometry.curvature.curvature_profile`, default settings, on the 8 planned
poses); it *violates the drivable area* when any footprint corner at any planned pose lies
outside every ROADBLOCK / INTERSECTION / CARPARK_AREA polygon (exact strict polygon test, not
the raster). All states are sums, so DDP sync and `merge_state` are exact.
"""
from __future__ import annotations

from typing import Any, Sequence

import torch
from torch import Tensor
from torchmetrics import Metric

from feax.geometry.boxes import ego_footprint
from feax.geometry.curvature import curvature_profile
from feax.geometry.polygons import points_in_polygons
from feax.types import POSE_DT, PolygonType, SceneBatch

SPEED_BUCKETS_MPS = (2.0,)  # bucket edges: [0, 2) and [2, inf) m/s, as the paper reports


# --------------------------------------------------------------------------------------------
# functional
# --------------------------------------------------------------------------------------------
def curvature_violation(trajectories: Tensor, dt: float = POSE_DT, **estimator: Any) -> Tensor:
    """Whether each plan breaks the speed-adaptive curvature bound.

    Args:
        trajectories: (..., H, 3) poses, metres / radians.
        dt: seconds between poses.
        **estimator: further `curvature_profile` options (smoothing, include_current_pose, ...).

    Returns:
        (...) bool.

    Example:
        >>> t = torch.arange(1, 9.0) * 0.5
        >>> straight = torch.stack([10 * t, 0 * t, 0 * t], -1)
        >>> curvature_violation(straight).item()
        False
    """
    return curvature_profile(trajectories.detach(), dt=dt, **estimator).violation


def drivable_corners_inside(trajectories: Tensor, batch: SceneBatch) -> Tensor:
    """Which Pacifica footprint corners lie strictly inside some drivable polygon.

    Args:
        trajectories: (B, H, 3) or (B, G, H, 3) rear-axle poses, metres / radians.
        batch: the B scenes.

    Returns:
        (B, H, 4) or (B, G, H, 4) bool (corners FL, RL, RR, FR).
    """
    lead = trajectories.shape[:-2]
    B, H = trajectories.shape[0], trajectories.shape[-2]
    if B != len(batch):
        raise ValueError(f"trajectories hold {B} scenes but the batch has {len(batch)}")
    corners = ego_footprint(trajectories.detach().float())  # (..., H, 4, 2)
    drivable = batch.polygon_mask & torch.isin(batch.polygon_types, torch.tensor(PolygonType.DRIVABLE, device=batch.polygon_types.device))
    # test against the drivable polygons only (lanes usually outnumber them), trimmed to their
    # longest ring: padded rows repeat their first vertex, so a shorter V keeps every ring exact
    P = max(int(drivable.sum(1).max()), 1)
    order = torch.argsort((~drivable).to(torch.int8), dim=1, stable=True)[:, :P]  # drivable first
    keep = torch.gather(drivable, 1, order)
    V = max(int((batch.polygon_num_vertices * drivable).max()), 3)
    polys = torch.gather(batch.polygons, 1, order[:, :, None, None].expand(-1, -1, batch.polygons.shape[2], 2))[:, :, :V]
    inside = points_in_polygons(corners.reshape(B, -1, 2), polys.float(), keep).any(-1)
    return inside.reshape(*lead, H, 4)


def drivable_violation(trajectories: Tensor, batch: SceneBatch) -> Tensor:
    """(B, H, 3) / (B, G, H, 3) plans -> (B,) / (B, G) bool: some corner leaves the drivable area."""
    return ~drivable_corners_inside(trajectories, batch).flatten(-2).all(-1)


def speed_bucket(batch: SceneBatch, edges: Sequence[float] = SPEED_BUCKETS_MPS) -> Tensor:
    """(B,) int64 bucket of each scene's t0 ego speed |ego_velocity| (bucket k: edges[k-1] <= v < edges[k])."""
    speed = batch.ego_velocity.float().norm(dim=-1)
    return torch.bucketize(speed, torch.tensor(list(edges), device=speed.device), right=True)


def _per_plan(values: Tensor, trajectories: Tensor) -> Tensor:
    """Broadcast a (B,) per-scene tensor to the plans' leading shape (B,) or (B, G), flattened."""
    if trajectories.ndim == 4:
        values = values[:, None].expand(trajectories.shape[:2])
    return values.reshape(-1)


def _check(trajectories: Tensor) -> None:
    if trajectories.ndim not in (3, 4) or trajectories.shape[-1] < 2:
        raise ValueError(f"expected trajectories (B, H, 3) or (B, G, H, 3), got shape {tuple(trajectories.shape)}")


# --------------------------------------------------------------------------------------------
# torchmetrics
# --------------------------------------------------------------------------------------------
class CurvatureViolationRate(Metric):
    """Share of plans whose curvature exceeds the speed-adaptive bound somewhere.

    Args:
        dt: seconds between planned poses.
        include_current_pose: estimator option (default off, as the authors').

    Example:
        >>> m = CurvatureViolationRate()
        >>> t = torch.arange(1, 9.0) * 0.5
        >>> straight = torch.stack([10 * t, 0 * t, 0 * t], -1)
        >>> hairpin = torch.stack([3 * torch.sin(t), 3 * (1 - torch.cos(t)), t], -1)  # R = 3 m
        >>> m.update(torch.stack([straight, hairpin]))
        >>> m.compute().item()
        0.5
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, dt: float = POSE_DT, include_current_pose: bool = False, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.dt = dt
        self.include_current_pose = include_current_pose
        self.add_state("violations", torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("total", torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, trajectories: Tensor, batch: SceneBatch | None = None) -> None:
        """trajectories: (B, 8, 3) or (B, G, 8, 3) poses, metres; batch is not needed."""
        _check(trajectories)
        v = curvature_violation(trajectories, self.dt, include_current_pose=self.include_current_pose)
        self.violations += v.sum()
        self.total += v.numel()

    def compute(self) -> Tensor:
        return self.violations.float() / self.total.clamp_min(1)


class DrivableAreaViolationRate(Metric):
    """Share of plans with a footprint corner off the drivable area at some planned pose.

    Example:
        >>> from feax.data.scene import collate_scenes
        >>> from feax.testing import straight_road_scene
        >>> batch = collate_scenes([straight_road_scene(), straight_road_scene("b")])
        >>> t = torch.arange(1, 9.0) * 0.5
        >>> plans = torch.stack([torch.stack([10 * t, 0 * t, 0 * t], -1), torch.stack([10 * t, -t, 0 * t], -1)])
        >>> m = DrivableAreaViolationRate()
        >>> m.update(plans, batch)
        >>> m.compute().item()
        0.5
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("violations", torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("total", torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, trajectories: Tensor, batch: SceneBatch) -> None:
        """trajectories: (B, 8, 3) or (B, G, 8, 3) poses, metres; batch: the B scenes."""
        _check(trajectories)
        v = drivable_violation(trajectories, batch)
        self.violations += v.sum()
        self.total += v.numel()

    def compute(self) -> Tensor:
        return self.violations.float() / self.total.clamp_min(1)


class ViolationsBySpeed(Metric):
    """Curvature and drivable-area violation counts per t0 ego-speed bucket (paper figures).

    Args:
        edges: bucket edges in m/s (default (2.0,): buckets 0-2 and >= 2 m/s).
        dt: seconds between planned poses.

    `compute()` returns a dict of (num_buckets,) int64 tensors: ``curvature``, ``drivable`` (plans
    violating) and ``plans`` (plans seen); `bucket_names` labels them.
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, edges: Sequence[float] = SPEED_BUCKETS_MPS, dt: float = POSE_DT, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.edges = tuple(float(e) for e in edges)
        if list(self.edges) != sorted(self.edges) or any(e <= 0 for e in self.edges):
            raise ValueError(f"ViolationsBySpeed.edges must be increasing positive speeds, got {edges}")
        self.dt = dt
        n = len(self.edges) + 1
        for name in ("curvature", "drivable", "plans"):
            self.add_state(name, torch.zeros(n, dtype=torch.long), dist_reduce_fx="sum")

    @property
    def bucket_names(self) -> list[str]:
        lo = (0.0,) + self.edges
        return [f"{a:g}-{b:g} m/s" for a, b in zip(lo, self.edges)] + [f">={lo[-1]:g} m/s"]

    def update(self, trajectories: Tensor, batch: SceneBatch) -> None:
        """trajectories: (B, 8, 3) or (B, G, 8, 3) poses, metres; batch: the B scenes."""
        _check(trajectories)
        bucket = _per_plan(speed_bucket(batch, self.edges), trajectories)
        n = len(self.edges) + 1
        curv = curvature_violation(trajectories, self.dt).reshape(-1).long()
        drv = drivable_violation(trajectories, batch).reshape(-1).long()
        zeros = torch.zeros(n, dtype=torch.long, device=bucket.device)
        self.curvature += zeros.index_add(0, bucket, curv)
        self.drivable += zeros.index_add(0, bucket, drv)
        self.plans += torch.bincount(bucket, minlength=n)

    def compute(self) -> dict[str, Tensor]:
        return {"curvature": self.curvature.clone(), "drivable": self.drivable.clone(), "plans": self.plans.clone()}
