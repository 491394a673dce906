"""Trajectory-space feasibility metrics of FeaXDrive: curvature and drivable-area violation rates,
and violation counts by t0 speed bucket (paper section 5, `shared/specs/feaxdrive.md` section 4).

The figures (violation of curvature, of the drivable area, speed buckets, which plans count) are
defined once in `feax.metrics.functional` (re-exported here); the run reports use the same
functions. Rates are over valid (finite) plans. All states are sums, so DDP sync and
`merge_state` are exact.
"""

from __future__ import annotations

from typing import Any, Sequence

import torch
from torch import Tensor
from torchmetrics import Metric

from feax.metrics.functional import (
    SPEED_EDGES_MPS,
    bucket_counts,
    check_speed_edges,
    curvature_flags,
    curvature_violation,
    drivable_corners_inside,
    drivable_violation,
    feasibility_bucket,
    feasibility_bucket_labels,
    rate,
    speed_bucket_index,
    speed_bucket_labels,
    t0_speed,
    valid_plans,
)
from feax.types import POSE_DT, SceneBatch

SPEED_BUCKETS_MPS = SPEED_EDGES_MPS  # bucket edges: [0, 2) and [2, inf) m/s, as the paper reports

__all__ = [
    "CurvatureViolationRate",
    "DrivableAreaViolationRate",
    "FeasibilityByBucket",
    "ViolationCountsBySpeed",
    "ViolationsBySpeed",
    "curvature_violation",
    "drivable_corners_inside",
    "drivable_violation",
    "speed_bucket",
]


def speed_bucket(batch: SceneBatch, edges: Sequence[float] = SPEED_BUCKETS_MPS) -> Tensor:
    """(B,) int64 bucket of each scene's t0 ego speed |ego_velocity| (bucket k: edges[k-1] <= v < edges[k])."""
    return speed_bucket_index(t0_speed(batch), edges)


def _per_plan(values: Tensor, trajectories: Tensor) -> Tensor:
    """Broadcast a (B,) per-scene tensor to the plans' leading shape (B,) or (B, G), flattened."""
    if trajectories.ndim == 4:
        values = values[:, None].expand(trajectories.shape[:2])
    return values.reshape(-1)


def _finite(trajectories: Tensor, ok: Tensor) -> Tensor:
    """Non-finite plans replaced by zeros (they are not counted; the polygon test needs numbers)."""
    return torch.where(ok[..., None, None], trajectories, torch.zeros_like(trajectories))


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
    violations: Tensor  # () int64 states
    total: Tensor

    def __init__(self, dt: float = POSE_DT, include_current_pose: bool = False, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.dt = dt
        self.include_current_pose = include_current_pose
        self.add_state("violations", torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("total", torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, trajectories: Tensor, batch: SceneBatch | None = None) -> None:
        """trajectories: (B, 8, 3) or (B, G, 8, 3) poses, metres; batch is not needed."""
        _check(trajectories)
        ok = valid_plans(trajectories)
        v = curvature_violation(trajectories, self.dt, include_current_pose=self.include_current_pose) & ok
        self.violations += v.sum()
        self.total += ok.sum()

    def compute(self) -> Tensor:
        return rate(self.violations, self.total).float()


class DrivableAreaViolationRate(Metric):
    """Share of plans with a footprint corner off the drivable area at some planned pose.

    Example:
        >>> from feax.data.batch import collate_scenes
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
    violations: Tensor  # () int64 states
    total: Tensor

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("violations", torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("total", torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, trajectories: Tensor, batch: SceneBatch) -> None:
        """trajectories: (B, 8, 3) or (B, G, 8, 3) poses, metres; batch: the B scenes."""
        _check(trajectories)
        ok = valid_plans(trajectories)
        v = drivable_violation(_finite(trajectories, ok), batch).to(ok.device) & ok
        self.violations += v.sum()
        self.total += ok.sum()

    def compute(self) -> Tensor:
        return rate(self.violations, self.total).float()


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
    curvature: Tensor  # (num_buckets,) int64 states
    drivable: Tensor
    plans: Tensor

    def __init__(self, edges: Sequence[float] = SPEED_BUCKETS_MPS, dt: float = POSE_DT, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        try:
            self.edges = check_speed_edges(edges)
        except ValueError:
            raise ValueError(f"ViolationsBySpeed.edges must be increasing positive speeds, got {edges}") from None
        self.dt = dt
        n = len(self.edges) + 1
        for name in ("curvature", "drivable", "plans"):
            self.add_state(name, torch.zeros(n, dtype=torch.long), dist_reduce_fx="sum")

    @property
    def bucket_names(self) -> list[str]:
        return speed_bucket_labels(self.edges)

    def update(self, trajectories: Tensor, batch: SceneBatch) -> None:
        """trajectories: (B, 8, 3) or (B, G, 8, 3) poses, metres; batch: the B scenes."""
        _check(trajectories)
        bucket = _per_plan(speed_bucket(batch, self.edges), trajectories)
        n = len(self.edges) + 1
        ok = valid_plans(trajectories).reshape(-1).to(bucket.device)
        curv = curvature_violation(trajectories, self.dt).reshape(-1).to(bucket.device) & ok
        drv = (
            drivable_violation(_finite(trajectories, valid_plans(trajectories)), batch).reshape(-1).to(bucket.device)
            & ok
        )
        self.curvature += bucket_counts(bucket, curv, n)
        self.drivable += bucket_counts(bucket, drv, n)
        self.plans += bucket_counts(bucket, ok, n)

    def compute(self) -> dict[str, Tensor]:
        return {"curvature": self.curvature.clone(), "drivable": self.drivable.clone(), "plans": self.plans.clone()}


class ViolationCountsBySpeed(ViolationsBySpeed):
    """Curvature / drivable-area violation rates per t0 ego-speed bucket (0-2 and >= 2 m/s), as scalars
    (for ``self.log_dict``).

    compute() returns e.g. {"curvature_violation_rate_0-2mps", "curvature_violation_rate_ge2mps",
    "drivable_violation_rate_0-2mps", ..., "plans_0-2mps", "plans_ge2mps"}; an empty bucket's
    rates are NaN.
    """

    def compute(self) -> dict[str, Tensor]:
        counts = super().compute()
        out: dict[str, Tensor] = {}
        for i, name in enumerate(self.bucket_names):
            tag = name.replace(" m/s", "mps").replace(">=", "ge")
            out[f"curvature_violation_rate_{tag}"] = rate(counts["curvature"][i], counts["plans"][i]).float()
            out[f"drivable_violation_rate_{tag}"] = rate(counts["drivable"][i], counts["plans"][i]).float()
            out[f"plans_{tag}"] = counts["plans"][i].float()
        return out


def bucket_tag(label: str) -> str:
    """Metric-key form of a bucket label: "standstill", "0-2mps", "ge2mps"."""
    return label.replace(" m/s", "mps").replace(">=", "ge")


class FeasibilityByBucket(Metric):
    """The four feasibility numbers per bucket: standstill, 0-2 m/s, >= 2 m/s (and all scenes).

    Buckets are `feax.metrics.functional.feasibility_bucket` (standstill: the expert moves less
    than 0.5 m in 4 s; the other scenes by t0 speed). Per bucket, over valid plans: the faithful
    curvature-violation rate (the paper's one 0/1 flag per plan), the physical rate (points
    slower than 0.5 m/s ignored), the expert's own faithful (and physical) rate through the same
    estimator, and the drivable-area violation rate. Sum states (DDP-exact).

    Args:
        edges: t0 speed edges of the moving scenes, m/s (default (2.0,)).
        dt: seconds between planned poses.

    `compute()` returns scalars keyed ``feasibility/<tag>/<figure>`` with tag in standstill,
    0-2mps, ge2mps, all and figure in faithful, physical, expert, expert_physical, drivable
    (rates in [0, 1], NaN for an empty bucket) and scenes (count).

    Example:
        >>> from feax.data.batch import collate_scenes
        >>> from feax.testing import straight_road_scene
        >>> batch = collate_scenes([straight_road_scene()])
        >>> m = FeasibilityByBucket()
        >>> m.update(batch.expert_future, batch)
        >>> out = m.compute()
        >>> [out[f"feasibility/all/{k}"].item() for k in ("scenes", "faithful", "physical", "expert", "drivable")]
        [1.0, 0.0, 0.0, 0.0, 0.0]
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False
    FIGURES = ("faithful", "physical", "expert", "expert_physical", "drivable")
    scenes: Tensor  # (num_buckets,) int64 states: valid plans, then one per figure
    faithful: Tensor
    physical: Tensor
    expert: Tensor
    expert_physical: Tensor
    drivable: Tensor

    def __init__(self, edges: Sequence[float] = SPEED_BUCKETS_MPS, dt: float = POSE_DT, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        try:
            self.edges = check_speed_edges(edges)
        except ValueError:
            raise ValueError(f"FeasibilityByBucket.edges must be increasing positive speeds, got {edges}") from None
        self.dt = dt
        n = len(self.edges) + 2
        for name in ("scenes", *self.FIGURES):
            self.add_state(name, torch.zeros(n, dtype=torch.long), dist_reduce_fx="sum")

    @property
    def bucket_names(self) -> list[str]:
        return feasibility_bucket_labels(self.edges)

    def update(self, trajectories: Tensor, batch: SceneBatch) -> None:
        """trajectories: (B, 8, 3) or (B, G, 8, 3) poses, metres; batch: the B scenes."""
        _check(trajectories)
        n = len(self.edges) + 2
        bucket = feasibility_bucket(batch, self.edges)
        ok_b = valid_plans(trajectories)
        ok = ok_b.reshape(-1).to(bucket.device)
        plan_bucket = _per_plan(bucket, trajectories)
        faithful, physical = curvature_flags(trajectories, self.dt)
        exp_faithful, exp_physical = curvature_flags(batch.expert_future, self.dt)
        drv = drivable_violation(_finite(trajectories, ok_b), batch)
        flags = {
            "faithful": faithful,
            "physical": physical,
            "expert": _per_plan(exp_faithful.to(bucket.device), trajectories),
            "expert_physical": _per_plan(exp_physical.to(bucket.device), trajectories),
            "drivable": drv,
        }
        self.scenes += bucket_counts(plan_bucket, ok, n)
        for name, f in flags.items():
            getattr(self, name).add_(bucket_counts(plan_bucket, f.reshape(-1).to(bucket.device) & ok, n))

    def compute(self) -> dict[str, Tensor]:
        out: dict[str, Tensor] = {}
        tags = [bucket_tag(b) for b in self.bucket_names]
        # per bucket, then "all" (the sums over the buckets)
        columns = [(tag, lambda t, i=i: t[i]) for i, tag in enumerate(tags)] + [("all", lambda t: t.sum())]
        for tag, pick in columns:
            n = pick(self.scenes)
            out[f"feasibility/{tag}/scenes"] = n.float()
            for name in self.FIGURES:
                out[f"feasibility/{tag}/{name}"] = rate(pick(getattr(self, name)), n).float()
        return out
