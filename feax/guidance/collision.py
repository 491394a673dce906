"""Collision guidance: a soft barrier on the signed distance between the ego box and the other
objects' boxes at the planned times.

Not in the paper: a second operator that shares the drivable-area barrier and the planner-side
update (`feax.guidance.update.guide`), to show that operators sum. Object boxes come either from
the scene's logged futures (`agent_boxes` at 10 Hz, read at the planned pose times: an oracle,
for experiments), or from a constant-velocity forecast of the t0 boxes (what a planner may know
at t0, as PDM-Closed and the forecast selector use it: fair in evaluation).
"""

from __future__ import annotations

from typing import Literal, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from feax.geometry.boxes import box_corners
from feax.guidance.base import GUIDANCE, GuidanceContext, GuidanceOperator
from feax.guidance.update import GuidanceSchedule
from feax.scoring.simulator import DT as SIM_DT
from feax.scoring.simulator import StateIndex, track_plans
from feax.types import AGENT_DT, PACIFICA, POSE_DT, SceneBatch

Trigger = Literal["always", "near", "overlap"]
Forecast = Literal["logged", "constant_velocity"]


def _axes(heading: Tensor) -> Tensor:
    """(...) -> (..., 2, 2): the box's forward and left unit axes."""
    c, s = torch.cos(heading), torch.sin(heading)
    return torch.stack([torch.stack([c, s], -1), torch.stack([-s, c], -1)], -2)


def _point_box_distance(points: Tensor, center: Tensor, heading: Tensor, half: Tensor) -> Tensor:
    """Unsigned distance of points to a box (0 inside). points (..., K, 2); center (..., 2);
    heading (...); half (..., 2) half length / width. Returns (..., K)."""
    axes = _axes(heading)  # (..., 2, 2)
    rel = points - center.unsqueeze(-2)
    local = torch.einsum("...kd,...ad->...ka", rel, axes)  # (..., K, 2) along forward / left
    q = torch.relu(local.abs() - half.unsqueeze(-2))
    # sqrt(max(., tiny)): zero (not NaN) gradient for points inside the box
    return torch.sqrt(torch.clamp((q * q).sum(-1), min=1e-12))


def signed_box_distance(box_a: Tensor, box_b: Tensor) -> Tensor:
    """Signed distance between oriented boxes: separation when apart, minus the penetration depth
    (the minimum translation distance, by the separating-axis theorem) when they overlap.

    For separated convex polygons the closest pair always involves a vertex, so the separation is
    the smallest vertex-to-box distance either way; when they overlap, the largest (negative)
    gap of the projections over the 4 box axes is the penetration depth.

    Args:
        box_a, box_b: (..., 5) boxes (x, y, heading, length, width) of their centres, metres;
            broadcastable.

    Returns:
        (...) metres; differentiable almost everywhere, NaN-free gradients.
    """
    box_a, box_b = torch.broadcast_tensors(box_a, box_b)
    ca, ha, sa = box_a[..., :2], box_a[..., 2], box_a[..., 3:5] / 2
    cb, hb, sb = box_b[..., :2], box_b[..., 2], box_b[..., 3:5] / 2
    pa = box_corners(ca, ha, box_a[..., 3], box_a[..., 4])  # (..., 4, 2)
    pb = box_corners(cb, hb, box_b[..., 3], box_b[..., 4])
    axes = torch.cat([_axes(ha), _axes(hb)], -2)  # (..., 4, 2)
    proj_a = torch.einsum("...kd,...ad->...ak", pa, axes)  # (..., 4 axes, 4 corners)
    proj_b = torch.einsum("...kd,...ad->...ak", pb, axes)
    gap = torch.maximum(proj_b.amin(-1) - proj_a.amax(-1), proj_a.amin(-1) - proj_b.amax(-1))
    sat = gap.amax(-1)  # > 0: separated along some axis
    apart = torch.minimum(_point_box_distance(pa, cb, hb, sb).amin(-1), _point_box_distance(pb, ca, ha, sa).amin(-1))
    return torch.where(sat > 0, apart, sat)


def ego_boxes(
    x0: Tensor, lookahead_s: Sequence[float] = (), pose_dt: float = POSE_DT, speed: Tensor | None = None
) -> Tensor:
    """The ego footprint at each planned pose, then at each look-ahead.

    Args:
        x0: (N, H, 3) rear-axle poses (x, y, heading) at t = pose_dt .. H * pose_dt, metres /
            radians, in the t0 frame (whose origin is the t0 pose).
        lookahead_s: extra times tau (s): each pose's box also moved forward along its heading by
            v * tau, v the plan's speed into that pose (from the pose before it), as the PDM
            score's TTC projects the ego.
        speed: optional (N, H) speed at each pose, m/s, used for v instead (e.g. a simulated
            state's).

    Returns:
        (N, H * (1 + len(lookahead_s)), 5) float32 boxes (centre x, y, heading, length, width).
    """
    x0 = x0.float()
    N, H = x0.shape[:2]
    heading = x0[..., 2]
    forward = torch.stack([torch.cos(heading), torch.sin(heading)], -1)  # (N, H, 2)
    center = x0[..., :2] + PACIFICA.rear_axle_to_center * forward
    if lookahead_s:
        if speed is None:
            prev = torch.cat([torch.zeros_like(x0[:, :1, :2]), x0[:, :-1, :2]], 1)
            speed = torch.linalg.vector_norm(x0[..., :2] - prev, dim=-1) / pose_dt  # (N, H)
        speed = speed.float()
        taus = (0.0,) + tuple(lookahead_s)
        center = torch.cat([center + (tau * speed)[..., None] * forward for tau in taus], 1)
        heading = heading.repeat(1, len(taus))
    K = center.shape[1]
    size = center.new_tensor([PACIFICA.length, PACIFICA.width]).expand(N, K, 2)
    return torch.cat([center, heading[..., None], size], -1)


def interpolate_poses(x0: Tensor, substeps: int) -> Tensor:
    """The planned poses at `substeps` times the rate, linear from the t0 pose (the origin).

    What the simulator tracks between two planned poses (the PDM score interpolates the plan
    linearly to 10 Hz), so a cost on these poses sees the states the scorer checks: at 2 Hz, a
    crossing car moves about 5 m between two poses and slips between them.

    Args:
        x0: (N, H, 3) rear-axle poses at t = dt .. H * dt, metres / radians, t0 frame.
        substeps: poses per planned interval (1: x0 itself).

    Returns:
        (N, H * substeps, 3) poses at t = dt / substeps .. H * dt, every substeps-th one a
        planned pose; headings along the shorter turn between neighbours (not wrapped).
    """
    if substeps == 1:
        return x0
    N, H, _ = x0.shape
    prev = torch.cat([torch.zeros_like(x0[:, :1]), x0[:, :-1]], 1)
    # counted back from each planned pose, so that the last substep is that pose exactly
    back = 1 - torch.arange(1, substeps + 1, dtype=x0.dtype, device=x0.device) / substeps  # (S,)
    xy = x0[:, :, None, :2] - back[:, None] * (x0[:, :, None, :2] - prev[:, :, None, :2])  # (N, H, S, 2)
    turn = torch.atan2(torch.sin(x0[..., 2] - prev[..., 2]), torch.cos(x0[..., 2] - prev[..., 2]))
    heading = x0[..., 2, None] - back * turn[..., None]  # (N, H, S)
    return torch.cat([xy, heading[..., None]], -1).reshape(N, H * substeps, 3)


def tracked_states(x0: Tensor, batch: SceneBatch, scene_index: Tensor) -> Tensor:
    """The simulated states the PDM score reaches from the plans, differentiably.

    Args:
        x0: (N, H, 3) poses at 0.5 s spacing (the simulator's planned knots), metres / radians.
        batch, scene_index: the scenes (their t0 velocity and acceleration) and (N,) the row of
            each plan.

    Returns:
        (N, 41, 11) states (`StateIndex` layout) at t = 0 .. 4.0 s, 0.1 s apart.
    """
    idx = scene_index.to(batch.ego_velocity.device)
    velocity = batch.ego_velocity.index_select(0, idx).to(x0.device, x0.dtype)
    acceleration = batch.ego_acceleration.index_select(0, idx).to(x0.device, x0.dtype)
    return track_plans(x0, velocity, acceleration)


def tracked_poses(x0: Tensor, batch: SceneBatch, scene_index: Tensor) -> tuple[Tensor, Tensor]:
    """The states the PDM score's simulator reaches when it tracks the plan, differentiably.

    The plan is interpolated to the 41 tracking-reference poses and tracked by the LQR
    controller on the kinematic bicycle model from each scene's t0 velocity and acceleration
    (`feax.scoring.simulator`, pdms.md section 4): the states NC and TTC are scored on, which
    lag or overshoot a plan that brakes or swerves hard.

    Args:
        x0: (N, H, 3) poses at 0.5 s spacing (the simulator's planned knots), metres / radians.
        batch, scene_index: the scenes and (N,) the row of each plan.

    Returns:
        (N, 40, 3) rear-axle poses at t = 0.1 .. 4.0 s and (N, 40) speed, m/s.
    """
    states = tracked_states(x0, batch, scene_index)[:, 1:]
    return states[..., :3], states[..., StateIndex.VELOCITY_X].abs()  # |v|: v_y is 0 in the model


def object_boxes(
    batch: SceneBatch,
    scene_index: Tensor,
    num_poses: int,
    forecast: Forecast = "logged",
    lookahead_s: Sequence[float] = (),
    agent_types: Sequence[int] | None = None,
    pose_dt: float = POSE_DT,
    agent_dt: float = AGENT_DT,
) -> tuple[Tensor, Tensor]:
    """The scene's object boxes at the times `ego_boxes` places the ego.

    Args:
        batch: the scenes; scene_index: (N,) int64, the row of `batch` of each trajectory.
        num_poses: H; forecast: "logged" (the recorded boxes at each time) or
            "constant_velocity" (the t0 box moved by its t0 velocity, heading kept; objects
            present at t0 only); lookahead_s, pose_dt: as `ego_boxes`; agent_types: type codes
            to keep (None: all); agent_dt: seconds between the logged boxes.

    Returns:
        boxes (N, K, A, 5) float32 and valid (N, K, A) bool, K = H * (1 + len(lookahead_s)).
    """
    idx = scene_index.to(batch.agent_boxes.device)
    N, H = len(idx), num_poses
    T = batch.agent_boxes.shape[1]
    taus = (0.0,) + tuple(lookahead_s)
    times = torch.cat([torch.arange(1, H + 1, dtype=torch.float64) * pose_dt + tau for tau in taus])  # (K,)
    dev = batch.agent_boxes.device
    if forecast == "logged":
        steps = torch.round(times / agent_dt).long().clamp(max=T - 1).to(dev)
        boxes = batch.agent_boxes.index_select(1, steps).index_select(0, idx).float()  # (N, K, A, 5)
        valid = batch.agent_valid.index_select(1, steps).index_select(0, idx)
    else:
        t = times.to(device=dev, dtype=torch.float32)
        box0 = batch.agent_boxes[:, 0].index_select(0, idx).float()  # (N, A, 5)
        vel = batch.agent_velocity.index_select(0, idx).float()  # (N, A, 2)
        boxes = box0[:, None].repeat(1, len(t), 1, 1)
        boxes[..., :2] = boxes[..., :2] + t[None, :, None, None] * vel[:, None]
        valid = batch.agent_valid[:, 0].index_select(0, idx)[:, None, :].expand(N, len(t), -1)
    valid = valid & batch.agent_mask.index_select(0, idx)[:, None, :]
    if agent_types is not None:
        keep = torch.isin(batch.agent_types, torch.tensor(agent_types, device=dev))
        valid = valid & keep.index_select(0, idx)[:, None, :]
    return boxes, valid


def object_distances(
    x0: Tensor,
    batch: SceneBatch,
    scene_index: Tensor,
    forecast: Forecast = "logged",
    lookahead_s: Sequence[float] = (),
    agent_types: Sequence[int] | None = None,
    pose_dt: float = POSE_DT,
    agent_dt: float = AGENT_DT,
) -> tuple[Tensor, Tensor]:
    """Signed distances between `ego_boxes` of the planned poses and `object_boxes` (every pair).

    Args:
        x0: (N, H, 3) poses; the others as `ego_boxes` and `object_boxes`.

    Returns:
        d (N, K, A) metres (negative: penetration depth) and valid (N, K, A), K = H * (1 +
        len(lookahead_s)): the planned poses first, then each look-ahead's H poses.
    """
    boxes, valid = object_boxes(batch, scene_index, x0.shape[1], forecast, lookahead_s, agent_types, pose_dt, agent_dt)
    ego = ego_boxes(x0, lookahead_s, pose_dt).to(boxes.device)
    return signed_box_distance(ego.unsqueeze(2), boxes), valid


def close_pairs(ego: Tensor, boxes: Tensor, valid: Tensor, bound: float) -> tuple[Tensor, Tensor, Tensor]:
    """Indices of the valid ego-object pairs that can be closer than `bound`.

    A pair whose circumscribed circles are farther apart than `bound` has a signed box distance
    above it, so only the returned pairs need the exact distance.

    Args:
        ego: (N, K, 5) ego boxes; boxes: (N, K, A, 5) object boxes; valid: (N, K, A) bool;
        bound: metres.

    Returns:
        n, k, a: (E,) int64 indices of the candidate pairs.
    """
    reach = 0.5 * torch.hypot(boxes[..., 3], boxes[..., 4]) + 0.5 * torch.hypot(ego[..., 3], ego[..., 4])[..., None]
    gap = torch.linalg.vector_norm(boxes[..., :2] - ego[:, :, None, :2].detach(), dim=-1) - reach.detach()
    n, k, a = torch.nonzero(valid & (gap < bound), as_tuple=True)
    return n, k, a


@GUIDANCE.register
class CollisionGuidance(GuidanceOperator):
    """Pushes the ego box away from other objects' boxes at the planned times.

    Cost per trajectory: mean over the H poses (or their interpolation, `substeps`, and the
    look-aheads of either, `lookahead_s`) of the sum
    over objects of softplus((margin_m - d) / temperature_m), with d the signed box distance
    between the ego footprint and the object's box at that pose's time (objects absent at that
    time ignored).

    Args:
        weight: multiplier of the cost when operators are summed.
        margin_m: desired clearance, metres.
        temperature_m: softplus temperature, metres.
        trigger: which samples are guided: "always"; "near" (some box closer than margin_m);
            "overlap" (some box overlapping, d < 0).
        agent_types: object type codes to avoid (default: all; see `feax.types.AgentType`).
        pose_dt: seconds between planned poses (the first at pose_dt).
        agent_dt: seconds between the objects' future boxes (the first at 0).
        forecast: where the objects are at the planned times: "logged" (their recorded futures:
            an oracle) or "constant_velocity" (the t0 box moved by its t0 velocity, heading
            kept; objects present at t0 only).
        lookahead_s: extra look-ahead times tau (seconds) in the manner of the PDM score's TTC:
            the ego box at each planned pose is also moved forward along its heading by
            v * tau (v: the plan's speed into that pose, from the step before it) and compared
            with the objects at the pose's time + tau. Empty (default): the planned poses only.
        substeps: the cost is taken on the plan interpolated linearly to this many poses per
            planned interval, from the t0 pose (`interpolate_poses`; 5 gives the scorer's 10 Hz
            at 2 Hz plans); 1 (default): the planned poses only.
        tracked: take the cost on the states the PDM score's simulator reaches from the plan
            (`tracked_poses`: 10 Hz, the look-aheads with the simulated speed), differentiated
            through the tracker; the plan must have the simulator's 0.5 s spacing. Excludes
            `substeps`.
        schedule: this operator's own update schedule (`GuidanceSchedule`); None (default):
            the planner's, jointly with the other operators.
    """

    def __init__(
        self,
        weight: float = 1.0,
        margin_m: float = 0.5,
        temperature_m: float = 0.2,
        trigger: Trigger = "near",
        agent_types: Sequence[int] | None = None,
        pose_dt: float = POSE_DT,
        agent_dt: float = AGENT_DT,
        forecast: Forecast = "logged",
        lookahead_s: Sequence[float] = (),
        substeps: int = 1,
        tracked: bool = False,
        schedule: GuidanceSchedule | None = None,
    ) -> None:
        super().__init__(weight, schedule)
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"CollisionGuidance.substeps must be a positive integer, got {substeps}")
        if tracked and substeps != 1:
            raise ValueError("CollisionGuidance: tracked states are at 10 Hz already; leave substeps at 1")
        if tracked and abs(pose_dt - POSE_DT) > 1e-9:
            raise ValueError(f"CollisionGuidance: tracked needs the simulator's pose_dt {POSE_DT} s, got {pose_dt}")
        self.substeps = int(substeps)
        self.tracked = bool(tracked)
        self.lookahead_s = tuple(float(t) for t in lookahead_s)
        if any(not t > 0 for t in self.lookahead_s):
            raise ValueError(f"CollisionGuidance.lookahead_s must hold positive times, got {list(lookahead_s)}")
        if forecast not in ("logged", "constant_velocity"):
            raise ValueError(f"CollisionGuidance.forecast must be 'logged' or 'constant_velocity', got {forecast!r}")
        self.forecast = forecast
        if trigger not in ("always", "near", "overlap"):
            raise ValueError(f"CollisionGuidance.trigger must be 'always', 'near' or 'overlap', got {trigger!r}")
        if not temperature_m > 0:
            raise ValueError(f"CollisionGuidance.temperature_m must be positive, got {temperature_m}")
        self.margin_m = float(margin_m)
        self.temperature_m = float(temperature_m)
        self.trigger = trigger
        self.agent_types = None if agent_types is None else [int(t) for t in agent_types]
        self.pose_dt = float(pose_dt)
        self.agent_dt = float(agent_dt)

    @property
    def _dt(self) -> float:
        """Seconds between the poses the cost is taken on."""
        return SIM_DT if self.tracked else self.pose_dt / self.substeps

    def distances(self, x0: Tensor, context: GuidanceContext) -> tuple[Tensor, Tensor]:
        """`object_distances` of the planned poses with this operator's settings.

        Args:
            x0: (N, H, 3) poses, metres / radians.

        Returns:
            d (N, H * (1 + len(lookahead_s)), A) metres and valid of the same shape.
        """
        return object_distances(
            x0,
            context.batch,
            context.scene_index,
            forecast=self.forecast,
            lookahead_s=self.lookahead_s,
            agent_types=self.agent_types,
            pose_dt=self.pose_dt,
            agent_dt=self.agent_dt,
        )

    def _object_boxes(self, context: GuidanceContext, num_poses: int) -> tuple[Tensor, Tensor]:
        """`object_boxes` with this operator's settings, built once per sampling call: they depend
        on the scenes only, not on the plan, and `cost` runs on every inner guidance step."""
        key = (
            f"CollisionGuidance/boxes/{self.forecast}/{self.lookahead_s}/{self.agent_types}/"
            f"{self._dt}/{self.agent_dt}/{num_poses}"
        )
        if key not in context.cache:
            context.cache[key] = object_boxes(
                context.batch,
                context.scene_index,
                num_poses,
                self.forecast,
                self.lookahead_s,
                self.agent_types,
                self._dt,
                self.agent_dt,
            )
        return context.cache[key]

    def cost(self, x0: Tensor, context: GuidanceContext) -> Tensor:
        """(N, H, 3) poses -> (N,) barrier cost; 0 for samples the trigger excludes."""
        speed = None
        if self.tracked:
            poses, speed = tracked_poses(x0, context.batch, context.scene_index)
        else:
            poses = interpolate_poses(x0, self.substeps)
        boxes, valid = self._object_boxes(context, poses.shape[1])
        ego = ego_boxes(poses, self.lookahead_s, self._dt, speed).to(boxes.device)  # (N, K, 5)
        N, A = x0.shape[0], boxes.shape[2]
        zero = (x0 * 0).sum((1, 2))  # keeps the graph, zero gradient
        if A == 0:
            return zero
        rows = torch.arange(N, device=boxes.device)
        if self.trigger != "always":
            # Which samples the trigger selects needs the distances of the close pairs only: a
            # pair whose circumscribed circles are farther apart than the bound cannot be under
            # it. The energy is then summed over every pair of the selected samples, exactly as
            # over all samples (the others cost 0), at a fraction of the pairs.
            bound = self.margin_m if self.trigger == "near" else 0.0
            n, k, a = close_pairs(ego, boxes, valid, bound)
            with torch.no_grad():
                d_close = signed_box_distance(ego[n, k].detach(), boxes[n, k, a])
            rows = torch.unique(n[d_close < bound])
            if rows.numel() == 0:
                return zero
        d = signed_box_distance(ego[rows].unsqueeze(2), boxes[rows])  # (R, K, A)
        barrier = F.softplus((self.margin_m - d) / self.temperature_m) * valid[rows]
        energy = barrier.sum(-1).mean(-1)  # mean over the poses and their look-aheads
        return zero.index_add(0, rows, energy.to(zero.dtype))
