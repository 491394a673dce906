"""The NAVSIM v1 PDM score, batched over (scenes, proposals): `PDMScorer` and `PDMResult`.

`shared/specs/pdms.md` sections 1, 5-9 and 15. Each scene's PDM-Closed reference is simulated
and scored next to its G proposals (K = G + 1 trajectories per scene, the reference first), and
EP is normalised per (reference, proposal) pair, exactly as navsim scores the pair
[reference, agent]. All scenes of a batch may differ in polygon, agent and centerline counts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, Mapping

import torch
from torch import Tensor

from feax.geometry.boxes import boxes_overlap, segment_box_intersects
from feax.geometry.polygons import PolygonIndex, compact_mask
from feax.geometry.polyline import project_to_polyline
from feax.scoring.comfort import comfort_checks
from feax.scoring.simulator import (
    NUM_STATES,
    StateIndex,
    initial_states,
    pdm_closed_reference_poses,
    proposal_reference_poses,
    simulate,
)
from feax.types import NUM_POSES, PACIFICA, AgentType, PolygonType, SceneBatch

# --------------------------------------------------------------------------------------------
# Constants (pdms.md)
# --------------------------------------------------------------------------------------------
V1_WEIGHTS = {"ep": 5.0, "ttc": 5.0, "comfort": 2.0, "ddc": 0.0}
STOPPED_SPEED = 0.05  # m/s: stopped ego / stopped track (NC)
TTC_MIN_SPEED = 0.005  # m/s: TTC skips hits below this ego speed
TTC_OFFSETS = (0, 3, 6, 9)  # steps of 0.1 s
BEHIND_ANGLE = math.radians(150.0)
AHEAD_ANGLE = math.radians(30.0)
PROGRESS_THRESHOLD = 5.0  # m
DDC_HORIZON = 10  # steps (1.0 s)
DDC_COMPLIANT, DDC_PARTIAL = 2.0, 6.0  # m
EGO_HALF_LENGTH = PACIFICA.half_length
EGO_HALF_WIDTH = PACIFICA.half_width
REAR_AXLE_TO_CENTER = PACIFICA.rear_axle_to_center
SUBSCORES = ("nc", "dac", "ddc", "ttc", "ep", "comfort")


@dataclass
class PDMResult:
    """Scores of G proposals in each of B scenes (float tensors in the scorer's dtype).

    Attributes:
        nc, dac, ddc, ttc, ep, comfort, pdms: (B, G) subscores and the aggregate.
        progress_m: (B, G) raw centerline progress of the box centre, metres (before NC/DAC
            masking and normalisation).
        states: (B, G, 41, 11) simulated states (`StateIndex` layout), t0 rear-axle frame.
        failed: (B, G) bool: non-finite proposals scored 0 under ``nan_policy="fail"``.
        multiple_lanes, non_drivable: (B, G, 41) bool ego-area flags.
        at_fault_collision: (B, G) bool: an at-fault collision was counted (NC < 1).
        reference: the same fields for the PDM-Closed reference, shaped (B, 1) / (B, 1, 41, 11).
        weights: the weights used to aggregate.
    """

    nc: Tensor
    dac: Tensor
    ddc: Tensor
    ttc: Tensor
    ep: Tensor
    comfort: Tensor
    pdms: Tensor
    progress_m: Tensor
    states: Tensor
    failed: Tensor
    multiple_lanes: Tensor
    non_drivable: Tensor
    at_fault_collision: Tensor
    reference: "PDMResult | None" = None
    weights: dict[str, float] = field(default_factory=lambda: dict(V1_WEIGHTS))

    def subscores(self) -> dict[str, Tensor]:
        """name -> (B, G) tensor for nc, dac, ddc, ttc, ep, comfort, pdms, progress_m."""
        return {k: getattr(self, k) for k in (*SUBSCORES, "pdms", "progress_m")}


# --------------------------------------------------------------------------------------------
# Aggregation (pdms.md 1.1 and 7.2)
# --------------------------------------------------------------------------------------------
def normalise_progress(raw: Tensor, multiplier: Tensor, raw_ref: Tensor, multiplier_ref: Tensor) -> Tensor:
    """EP per (reference, proposal) pair.

    Args:
        raw: (..., G) raw progress, m; multiplier: (..., G) NC * DAC of the proposals.
        raw_ref, multiplier_ref: (..., 1) the same for the reference.

    Returns:
        (..., G) EP in [0, 1]: masked / max(masked, masked_ref) when that max exceeds 5 m,
        else 1 where the multiplier is non-zero and 0 where it is zero.
    """
    masked = raw * multiplier
    best = torch.maximum(masked, raw_ref * multiplier_ref)
    safe = torch.where(best > PROGRESS_THRESHOLD, best, torch.ones_like(best))
    small = (multiplier != 0).to(raw.dtype)
    return torch.where(best > PROGRESS_THRESHOLD, masked / safe, small)


def aggregate(
    nc: Tensor, dac: Tensor, ddc: Tensor, ttc: Tensor, ep: Tensor, comfort: Tensor, weights: Mapping[str, float] = V1_WEIGHTS
) -> Tensor:
    """The v1 aggregation: NC * DAC * (weighted mean of EP, TTC, C, DDC).

    Args:
        nc, dac, ddc, ttc, ep, comfort: (...) subscores; weights: keys ep, ttc, comfort, ddc.

    Returns:
        (...) PDMS.
    """
    w = {k: float(weights.get(k, 0.0)) for k in ("ep", "ttc", "comfort", "ddc")}
    total = sum(w.values())
    if total <= 0:
        raise ValueError(f"PDM weights must have a positive sum, got {dict(weights)}")
    weighted = w["ep"] * ep + w["ttc"] * ttc + w["comfort"] * comfort
    if w["ddc"]:
        weighted = weighted + w["ddc"] * ddc
    return nc * dac * weighted / total


# --------------------------------------------------------------------------------------------
# Metrics on simulated states: (B, K, 41, 11) -> (B, K) subscores
# --------------------------------------------------------------------------------------------
def _rel_angle(ego_xy: Tensor, cos_h: Tensor, sin_h: Tensor, obj_xy: Tensor) -> Tensor:
    """nuplan ``get_agent_relative_angle``: arccos of unit heading . unit displacement (NaN at 0)."""
    dx = obj_xy[..., 0] - ego_xy[..., 0]
    dy = obj_xy[..., 1] - ego_xy[..., 1]
    norm_d = torch.hypot(dx, dy)
    norm_h = torch.hypot(cos_h, sin_h)
    return torch.arccos((cos_h / norm_h) * (dx / norm_d) + (sin_h / norm_h) * (dy / norm_d))


def ego_area_flags(batch: SceneBatch, states: Tensor) -> dict[str, Tensor]:
    """Ego-area flags of pdms.md section 5 on every simulated state.

    Args:
        batch: B scenes (polygons in any dtype); states: (B, K, 41, 11).

    Returns:
        dict of (B, K, 41) bool: multiple_lanes, non_drivable, oncoming, in_intersection
        (the rear axle strictly inside an INTERSECTION polygon).
    """
    B, K, T, _ = states.shape
    dtype = states.dtype
    x, y, th = states[..., 0], states[..., 1], states[..., 2]
    c, s = torch.cos(th), torch.sin(th)
    cx, cy = x + REAR_AXLE_TO_CENTER * c, y + REAR_AXLE_TO_CENTER * s
    fx, fy = EGO_HALF_LENGTH * c, EGO_HALF_LENGTH * s
    lx, ly = -EGO_HALF_WIDTH * s, EGO_HALF_WIDTH * c
    # corners FL, RL, RR, FR: (B, K * T * 4, 2)
    px = torch.stack([cx + fx + lx, cx - fx + lx, cx - fx - lx, cx + fx - lx], -1)
    py = torch.stack([cy + fy + ly, cy - fy + ly, cy - fy - ly, cy + fy - ly], -1)
    polys = batch.polygons.to(dtype)
    types = batch.polygon_types
    corner_pts = torch.stack([px, py], -1).reshape(B, K * T * 4, 2)
    # the footprint corners bound every query point (centre, rear axle)
    index = PolygonIndex(polys, torch.where(batch.polygon_mask, batch.polygon_num_vertices, 0), region=(corner_pts.amin(1), corner_pts.amax(1)))
    corners, pidx = index.contains(corner_pts, batch.polygon_mask)
    corners = corners.reshape(B, K, T, 4, -1)
    ctype = torch.where(pidx >= 0, torch.gather(types, 1, pidx.clamp(min=0)), torch.full_like(pidx, -1))[:, None, None, None, :]
    lane = (ctype == PolygonType.LANE) | (ctype == PolygonType.LANE_CONNECTOR)
    drivable = (ctype == PolygonType.ROADBLOCK) | (ctype == PolygonType.INTERSECTION) | (ctype == PolygonType.CARPARK_AREA)
    lane_corner = corners & lane
    n_lanes_touched = lane_corner.any(-2).sum(-1)
    any_full_lane = lane_corner.all(-2).any(-1)
    multiple = (n_lanes_touched > 1) & ~any_full_lane
    non_drivable = ~(corners & drivable).any(-1).all(-1)
    # centre against the route's lanes only, rear axle against intersections only
    centre = torch.stack([cx, cy], -1).reshape(B, K * T, 2)
    on_route = batch.polygon_on_route & batch.polygon_mask
    oncoming = ~index.contains(centre, on_route)[0].any(-1).reshape(B, K, T)
    inter = (types == PolygonType.INTERSECTION) & batch.polygon_mask
    rear = torch.stack([x, y], -1).reshape(B, K * T, 2)
    in_inter = index.contains(rear, inter)[0].any(-1).reshape(B, K, T)
    return {"multiple_lanes": multiple, "non_drivable": non_drivable, "oncoming": oncoming, "in_intersection": in_inter}


def _first_unignored(atfault: Tensor, notfault: Tensor, dim: int) -> Tensor:
    """Events that count: at-fault with no earlier not-at-fault event of the same token.

    Args:
        atfault, notfault: (..., E, ..., N) bool along the ordered event axis `dim`.
    """
    earlier = torch.cumsum(notfault.to(torch.int32), dim) - notfault.to(torch.int32)
    return atfault & (earlier == 0)


def no_at_fault_collision(batch: SceneBatch, states: Tensor, flags: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
    """NC of pdms.md section 6, evaluated densely on every (trajectory, step, agent).

    The readable reference of `collision_metrics` (which the scorer uses): the tests check
    that both agree.

    Args:
        batch: B scenes; states: (B, K, 41, 11); flags: from `ego_area_flags`.

    Returns:
        (B, K) NC in {0, 0.5, 1} and (B, K) bool "an at-fault collision counted".
    """
    B, K, T, _ = states.shape
    dtype = states.dtype
    boxes = batch.agent_boxes[:, :T].to(dtype)  # (B, T, N, 5)
    N = boxes.shape[2]
    if N == 0:
        z = states.new_ones(B, K)
        return z, torch.zeros(B, K, dtype=torch.bool, device=states.device)
    valid = (batch.agent_valid[:, :T] & batch.agent_mask[:, None, :])[:, None, :, :]  # (B, 1, T, N)
    x, y, th = states[..., 0, None], states[..., 1, None], states[..., 2, None]  # (B, K, T, 1)
    c, s = torch.cos(th), torch.sin(th)
    center = torch.stack([x + REAR_AXLE_TO_CENTER * c, y + REAR_AXLE_TO_CENTER * s], -1)
    a_xy = boxes[:, None, :, :, :2]  # (B, 1, T, N, 2)
    a_th = boxes[:, None, :, :, 2]
    a_hl, a_hw = boxes[:, None, :, :, 3] / 2, boxes[:, None, :, :, 4] / 2
    hit = boxes_overlap(center, th, EGO_HALF_LENGTH, EGO_HALF_WIDTH, a_xy, a_th, a_hl, a_hw) & valid
    speed = torch.hypot(states[..., StateIndex.VELOCITY_X], states[..., StateIndex.VELOCITY_Y])[..., None]
    stopped_ego = speed <= STOPPED_SPEED
    types = batch.agent_types
    is_agent = (types == AgentType.VEHICLE) | (types == AgentType.PEDESTRIAN) | (types == AgentType.BICYCLE)
    first_speed = torch.hypot(batch.agent_velocity[..., 0].to(dtype), batch.agent_velocity[..., 1].to(dtype))
    stopped_track = (~is_agent | (first_speed <= STOPPED_SPEED))[:, None, None, :]
    angle = _rel_angle(torch.stack([x, y], -1), c, s, a_xy)
    rear = angle > BEHIND_ANGLE
    fl = center + torch.stack([EGO_HALF_LENGTH * c - EGO_HALF_WIDTH * s, EGO_HALF_LENGTH * s + EGO_HALF_WIDTH * c], -1)
    fr = center + torch.stack([EGO_HALF_LENGTH * c + EGO_HALF_WIDTH * s, EGO_HALF_LENGTH * s - EGO_HALF_WIDTH * c], -1)
    front = segment_box_intersects(fl, fr, a_xy, a_th, a_hl, a_hw)
    lateral_fault = (flags["multiple_lanes"] | flags["non_drivable"])[..., None]
    # classification order: stopped ego, stopped track, active rear, active front, lateral
    active = ~stopped_ego & ~stopped_track
    atfault = hit & ~stopped_ego & (stopped_track | (active & ~rear & (front | lateral_fault)))
    notfault = hit & ~atfault
    counted = _first_unignored(atfault, notfault, dim=2)  # (B, K, T, N)
    value = torch.where(is_agent, 0.0, 0.5).to(dtype)[:, None, None, :]
    nc = torch.where(counted, value, torch.ones_like(value)).amin(dim=(2, 3))
    return nc, counted.any(3).any(2)


def time_to_collision(batch: SceneBatch, states: Tensor, flags: dict[str, Tensor]) -> Tensor:
    """TTC of pdms.md section 8, densely: (B, K, 41, 11) -> (B, K) in {0, 1}.

    The readable reference of `collision_metrics` (which the scorer uses).
    """
    B, K, T, _ = states.shape
    dtype = states.dtype
    N = batch.agent_boxes.shape[2]
    if N == 0:
        return states.new_ones(B, K)
    S = len(TTC_OFFSETS)
    t_idx = torch.arange(T, device=states.device)[:, None] + torch.tensor(TTC_OFFSETS, device=states.device)[None, :]  # (T, S)
    boxes = batch.agent_boxes.to(dtype)[:, t_idx]  # (B, T, S, N, 5)
    valid = (batch.agent_valid[:, t_idx] & batch.agent_mask[:, None, None, :])[:, None]  # (B, 1, T, S, N)
    x, y, th = states[..., 0], states[..., 1], states[..., 2]
    c, s = torch.cos(th), torch.sin(th)
    speed = torch.hypot(states[..., StateIndex.VELOCITY_X], states[..., StateIndex.VELOCITY_Y])
    dt = torch.tensor([0.1 * o for o in TTC_OFFSETS], dtype=dtype, device=states.device)
    shift = speed[..., None] * dt  # (B, K, T, S)
    cx = (x + REAR_AXLE_TO_CENTER * c)[..., None] + shift * c[..., None]
    cy = (y + REAR_AXLE_TO_CENTER * s)[..., None] + shift * s[..., None]
    center = torch.stack([cx, cy], -1)[..., None, :]  # (B, K, T, S, 1, 2)
    a_xy = boxes[:, None, ..., :2]  # (B, 1, T, S, N, 2)
    hit = boxes_overlap(center, th[..., None, None], EGO_HALF_LENGTH, EGO_HALF_WIDTH, a_xy, boxes[:, None, ..., 2], boxes[:, None, ..., 3] / 2, boxes[:, None, ..., 4] / 2)
    hit = hit & valid & (speed >= TTC_MIN_SPEED)[..., None, None]
    rear_xy = torch.stack([x, y], -1)[..., None, None, :]
    angle = _rel_angle(rear_xy, c[..., None, None], s[..., None, None], a_xy)
    ahead = angle < AHEAD_ANGLE
    behind = angle > BEHIND_ANGLE
    area = (flags["multiple_lanes"] | flags["non_drivable"] | flags["in_intersection"])[..., None, None]
    atfault = hit & (ahead | (area & ~behind))
    notfault = hit & ~atfault
    counted = _first_unignored(atfault.reshape(B, K, T * S, -1), notfault.reshape(B, K, T * S, -1), dim=2)
    return torch.where(counted.any(-1).any(-1), 0.0, 1.0).to(dtype)


EGO_RADIUS = math.hypot(EGO_HALF_LENGTH, EGO_HALF_WIDTH)  # circumradius of the ego box


def collision_metrics(batch: SceneBatch, states: Tensor, flags: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
    """NC (section 6) and TTC (section 8) together, evaluated only where boxes can touch.

    Same semantics as `no_at_fault_collision` and `time_to_collision` (the dense, readable
    versions, kept as the reference the tests compare with): a scene-level box filter drops
    agents that never come near the ego's (projected) centres, a circumcircle test picks the
    (trajectory, step, offset, agent) tuples that may overlap, and only those get the exact
    separating-axis test and the at-fault classification. The sequential ignore-sets then run
    on dense event tensors over the remaining agents.

    Args:
        batch: B scenes; states: (B, K, 41, 11); flags: from `ego_area_flags`.

    Returns:
        (B, K) NC, (B, K) bool at-fault collision counted, (B, K) TTC.
    """
    B, K, T, _ = states.shape
    dtype, dev = states.dtype, states.device
    ones = states.new_ones(B, K)
    no_fault = torch.zeros(B, K, dtype=torch.bool, device=dev)
    if batch.agent_boxes.shape[2] == 0:
        return ones, no_fault, ones.clone()
    S = len(TTC_OFFSETS)
    offs = torch.tensor(TTC_OFFSETS, device=dev)
    x, y, th = states[..., 0], states[..., 1], states[..., 2]
    c, s = torch.cos(th), torch.sin(th)
    speed = torch.hypot(states[..., StateIndex.VELOCITY_X], states[..., StateIndex.VELOCITY_Y])
    shift = speed[..., None] * torch.tensor([0.1 * o for o in TTC_OFFSETS], dtype=dtype, device=dev)  # (B, K, T, S)
    pcx = (x + REAR_AXLE_TO_CENTER * c)[..., None] + shift * c[..., None]
    pcy = (y + REAR_AXLE_TO_CENTER * s)[..., None] + shift * s[..., None]
    # -- scene-level filter: agents whose centre ever comes near the box of all ego centres
    boxes_all = batch.agent_boxes.to(dtype)
    valid_all = batch.agent_valid & batch.agent_mask[:, None, :]
    horizon = T + TTC_OFFSETS[-1]
    r_all = 0.5 * torch.hypot(boxes_all[:, :horizon, :, 3], boxes_all[:, :horizon, :, 4])
    lo_x, hi_x = pcx.flatten(1).amin(1), pcx.flatten(1).amax(1)
    lo_y, hi_y = pcy.flatten(1).amin(1), pcy.flatten(1).amax(1)
    reach = r_all + EGO_RADIUS + 1e-6
    ax_, ay_ = boxes_all[:, :horizon, :, 0], boxes_all[:, :horizon, :, 1]
    near = (ax_ >= lo_x[:, None, None] - reach) & (ax_ <= hi_x[:, None, None] + reach)
    near = near & (ay_ >= lo_y[:, None, None] - reach) & (ay_ <= hi_y[:, None, None] + reach)
    near = (near & valid_all[:, :horizon]).any(1)  # (B, N)
    aidx, avalid = compact_mask(near)
    Nc = aidx.shape[1]
    if Nc == 0:
        return ones, no_fault, ones.clone()
    gi = aidx[:, None, :].expand(B, boxes_all.shape[1], Nc)
    boxes = torch.gather(boxes_all, 2, gi[..., None].expand(-1, -1, -1, 5))  # (B, 51, Nc, 5)
    valid = torch.gather(valid_all, 2, gi) & avalid[:, None, :]
    types = torch.gather(batch.agent_types, 1, aidx)
    vel = torch.gather(batch.agent_velocity.to(dtype), 1, aidx[..., None].expand(-1, -1, 2))
    is_agent = (types == AgentType.VEHICLE) | (types == AgentType.PEDESTRIAN) | (types == AgentType.BICYCLE)
    stopped_track = ~is_agent | (torch.hypot(vel[..., 0], vel[..., 1]) <= STOPPED_SPEED)  # (B, Nc)
    # -- candidates: agents near the box of the K (projected) centres at (t, offset), then
    # each proposal's circumcircle test
    t_idx = torch.arange(T, device=dev)[:, None] + offs[None, :]  # (T, S)
    bts = boxes[:, t_idx]  # (B, T, S, Nc, 5)
    rad = 0.5 * torch.hypot(bts[..., 3], bts[..., 4]) + EGO_RADIUS + 1e-6
    ax_t, ay_t = bts[..., 0], bts[..., 1]
    lo_x, hi_x = pcx.amin(1)[..., None], pcx.amax(1)[..., None]  # (B, T, S, 1)
    lo_y, hi_y = pcy.amin(1)[..., None], pcy.amax(1)[..., None]
    cand1 = (ax_t >= lo_x - rad) & (ax_t <= hi_x + rad) & (ay_t >= lo_y - rad) & (ay_t <= hi_y + rad) & valid[:, t_idx]
    b1, t1, o1, n1 = torch.nonzero(cand1, as_tuple=True)
    if b1.numel() == 0:
        return ones, no_fault, ones.clone()
    L = b1.numel()
    b, t, o, n = (v.repeat_interleave(K) for v in (b1, t1, o1, n1))
    k = torch.arange(K, device=dev).repeat(L)
    dx = pcx[b, k, t, o] - ax_t[b, t, o, n]
    dy = pcy[b, k, t, o] - ay_t[b, t, o, n]
    r = rad[b, t, o, n]
    close = dx * dx + dy * dy <= r * r
    b, k, t, o, n = b[close], k[close], t[close], o[close], n[close]
    if b.numel() == 0:
        return ones, no_fault, ones.clone()
    ta = t + offs[o]  # agent step
    ab = boxes[b, ta, n]  # (E, 5)
    a_xy, a_th, a_hl, a_hw = ab[:, :2], ab[:, 2], ab[:, 3] / 2, ab[:, 4] / 2
    e_th = th[b, k, t]
    ctr = torch.stack([pcx[b, k, t, o], pcy[b, k, t, o]], -1)
    hit = boxes_overlap(ctr, e_th, EGO_HALF_LENGTH, EGO_HALF_WIDTH, a_xy, a_th, a_hl, a_hw)
    b, k, t, o, n, ta = (v[hit] for v in (b, k, t, o, n, ta))
    a_xy, a_th, a_hl, a_hw, e_th, ctr = a_xy[hit], a_th[hit], a_hl[hit], a_hw[hit], e_th[hit], ctr[hit]
    ec, es = c[b, k, t], s[b, k, t]
    rear_xy = torch.stack([x[b, k, t], y[b, k, t]], -1)
    angle = _rel_angle(rear_xy, ec, es, a_xy)
    sp = speed[b, k, t]
    # -- NC on the unprojected hits (offset 0)
    z = o == 0
    fl = ctr + torch.stack([EGO_HALF_LENGTH * ec - EGO_HALF_WIDTH * es, EGO_HALF_LENGTH * es + EGO_HALF_WIDTH * ec], -1)
    fr = ctr + torch.stack([EGO_HALF_LENGTH * ec + EGO_HALF_WIDTH * es, EGO_HALF_LENGTH * es - EGO_HALF_WIDTH * ec], -1)
    front = segment_box_intersects(fl, fr, a_xy, a_th, a_hl, a_hw)
    lateral = (flags["multiple_lanes"] | flags["non_drivable"])[b, k, t]
    st_ego = sp <= STOPPED_SPEED
    st_track = stopped_track[b, n]
    rear = angle > BEHIND_ANGLE
    nc_fault = z & ~st_ego & (st_track | (~st_track & ~rear & (front | lateral)))
    nc_ok = z & ~nc_fault
    # ignore-sets, sparsely: an at-fault event counts iff its order is before the token's
    # first not-at-fault event (one event per token and order)
    token = (b * K + k) * Nc + n
    big = torch.iinfo(torch.long).max

    def counted(order: Tensor, fault: Tensor, ok: Tensor) -> Tensor:
        first_ok = torch.full((B * K * Nc,), big, dtype=torch.long, device=dev)
        first_ok.scatter_reduce_(0, token[ok], order[ok], reduce="amin")
        return fault & (order < first_ok[token])

    nc_count = counted(t, nc_fault, nc_ok)
    value = torch.where(is_agent, 0.0, 0.5).to(dtype)[b, n]
    nc = torch.ones(B * K, dtype=dtype, device=dev)
    nc.scatter_reduce_(0, (b * K + k)[nc_count], value[nc_count], reduce="amin")
    nc = nc.reshape(B, K)
    at_fault = torch.zeros(B * K, dtype=torch.bool, device=dev)
    at_fault[(b * K + k)[nc_count]] = True
    # -- TTC on all offsets, events ordered by (t, offset)
    moving = sp >= TTC_MIN_SPEED
    area = (flags["multiple_lanes"] | flags["non_drivable"] | flags["in_intersection"])[b, k, t]
    ttc_fault = moving & ((angle < AHEAD_ANGLE) | (area & ~(angle > BEHIND_ANGLE)))
    ttc_ok = moving & ~ttc_fault
    ttc_count = counted(t * S + o, ttc_fault, ttc_ok)
    ttc = torch.ones(B * K, dtype=dtype, device=dev)
    ttc[(b * K + k)[ttc_count]] = 0.0
    return nc, at_fault.reshape(B, K), ttc.reshape(B, K)


def driving_direction_compliance(states: Tensor, oncoming: Tensor) -> Tensor:
    """DDC of pdms.md 7.3 (weight 0 in v1): (B, K, 41, 11), (B, K, 41) bool -> (B, K)."""
    th = states[..., 2]
    cx = states[..., 0] + REAR_AXLE_TO_CENTER * torch.cos(th)
    cy = states[..., 1] + REAR_AXLE_TO_CENTER * torch.sin(th)
    d = torch.hypot(cx[..., 1:] - cx[..., :-1], cy[..., 1:] - cy[..., :-1])
    d = torch.cat([torch.zeros_like(d[..., :1]), d], -1)
    d = torch.where(oncoming, d, torch.zeros_like(d))
    csum = torch.cumsum(d, -1)
    lagged = torch.cat([torch.zeros_like(csum[..., : DDC_HORIZON + 1]), csum[..., : -(DDC_HORIZON + 1)]], -1)
    window = (csum - lagged).amax(-1)
    one = torch.ones_like(window)
    return torch.where(window < DDC_COMPLIANT, one, torch.where(window < DDC_PARTIAL, 0.5 * one, 0.0 * one))


def raw_progress(batch: SceneBatch, states: Tensor) -> Tensor:
    """Centre progress along the centerline, max(0, proj(c_40) - proj(c_0)): (B, K, 41, 11) -> (B, K) m."""
    B, K = states.shape[:2]
    ends = states[:, :, [0, -1]]  # (B, K, 2, 11)
    th = ends[..., 2]
    c = torch.stack([ends[..., 0] + REAR_AXLE_TO_CENTER * torch.cos(th), ends[..., 1] + REAR_AXLE_TO_CENTER * torch.sin(th)], -1)
    proj = project_to_polyline(c.reshape(B, K * 2, 2), batch.centerline[..., :2].to(states.dtype), batch.centerline_mask).arc_length
    proj = proj.reshape(B, K, 2)
    return torch.clamp(proj[..., 1] - proj[..., 0], min=0.0)


def score_states(batch: SceneBatch, states: Tensor) -> dict[str, Tensor]:
    """Every per-trajectory metric on simulated states (no EP normalisation).

    Args:
        batch: B scenes; states: (B, K, 41, 11).

    Returns:
        dict of (B, K) tensors nc, dac, ddc, ttc, comfort, progress_m, at_fault_collision,
        plus (B, K, 41) flags multiple_lanes, non_drivable.
    """
    flags = ego_area_flags(batch, states)
    nc, at_fault, ttc = collision_metrics(batch, states, flags)
    one = torch.ones_like(nc)
    return {
        "nc": nc,
        "dac": torch.where(flags["non_drivable"].any(-1), 0.0 * one, one),
        "ddc": driving_direction_compliance(states, flags["oncoming"]),
        "ttc": ttc,
        "comfort": comfort_checks(states).all(-1).to(states.dtype),
        "progress_m": raw_progress(batch, states),
        "at_fault_collision": at_fault,
        "multiple_lanes": flags["multiple_lanes"],
        "non_drivable": flags["non_drivable"],
    }


# --------------------------------------------------------------------------------------------
# The scorer
# --------------------------------------------------------------------------------------------
class PDMScorer:
    """Batched NAVSIM v1 PDM scorer.

    Args:
        dtype: "float64" (default, the reference precision) or "float32".
        weights: weighted terms, keys ep, ttc, comfort, ddc (v1: 5, 5, 2, 0). The GRPO
            training scorer uses e.g. {"ep": 10, "ttc": 5, "comfort": 10}.
        nan_policy: "raise": a non-finite proposal raises ValueError naming the scene token;
            "fail": it is scored 0 on every subscore and flagged in ``PDMResult.failed``.
        device: where to compute (default: the batch's device).
        chunk_scenes: larger batches are scored this many scenes at a time (the sparse
            intermediates of bigger chunks fall out of the CPU caches; results are the same).
    """

    def __init__(
        self,
        dtype: Literal["float64", "float32"] = "float64",
        weights: Mapping[str, float] | None = None,
        nan_policy: Literal["raise", "fail"] = "raise",
        device: str | None = None,
        chunk_scenes: int = 32,
    ) -> None:
        if dtype not in ("float64", "float32"):
            raise ValueError(f"PDMScorer: dtype must be 'float64' or 'float32', got {dtype!r}")
        if nan_policy not in ("raise", "fail"):
            raise ValueError(f"PDMScorer: nan_policy must be 'raise' or 'fail', got {nan_policy!r}")
        self.dtype = getattr(torch, dtype)
        self.weights = dict(V1_WEIGHTS if weights is None else weights)
        unknown = set(self.weights) - set(V1_WEIGHTS)
        if unknown:
            raise ValueError(f"PDMScorer: unknown weight keys {sorted(unknown)}; valid: {list(V1_WEIGHTS)}")
        aggregate(*(torch.zeros(1),) * 6, weights=self.weights)  # validates the sum
        self.nan_policy = nan_policy
        self.device = None if device is None else torch.device(device)
        if chunk_scenes < 1:
            raise ValueError(f"PDMScorer: chunk_scenes must be >= 1, got {chunk_scenes}")
        self.chunk_scenes = int(chunk_scenes)

    # ---------------------------------------------------------------- inputs
    def _check(self, batch: SceneBatch, trajectories: Tensor) -> Tensor:
        if not isinstance(trajectories, Tensor):
            trajectories = torch.as_tensor(trajectories)
        B = len(batch)
        if trajectories.ndim != 4 or trajectories.shape[0] != B or trajectories.shape[3] != 3 or trajectories.shape[2] < 1:
            raise ValueError(
                f"PDMScorer.score: trajectories must be (B={B}, G, H, 3) poses (x, y, heading) at 0.5 s steps, "
                f"got shape {tuple(trajectories.shape)}"
            )
        if trajectories.shape[2] != NUM_POSES:
            raise ValueError(f"PDMScorer.score: expected {NUM_POSES} poses per proposal (t = 0.5 .. 4.0 s), got {trajectories.shape[2]}")
        return trajectories

    def reference_poses(self, batch: SceneBatch) -> Tensor:
        """(B, 51, 3) PDM-Closed poses: the scene's, or computed now where it has none."""
        ref = batch.reference_trajectory
        missing = ~batch.has_reference.bool()
        if bool(missing.any()):
            from feax.scoring.pdm_closed import pdm_closed_trajectory

            idx = torch.nonzero(missing).flatten()
            sub = batch.select(idx)
            computed = pdm_closed_trajectory(sub).to(ref.dtype).to(ref.device)
            ref = ref.clone()
            ref[idx] = computed
        return ref

    # ---------------------------------------------------------------- simulation
    def simulate(self, batch: SceneBatch, trajectories: Tensor, reference: Tensor | None = None) -> Tensor:
        """Simulate the reference and the proposals.

        Args:
            batch: B scenes; trajectories: (B, G, 8, 3); reference: optional (B, 51, 3).

        Returns:
            (B, 1 + G, 41, 11) states, the PDM-Closed reference first.
        """
        dev = self.device or batch.device
        B, G = trajectories.shape[:2]
        ref = self.reference_poses(batch) if reference is None else reference
        ref41 = pdm_closed_reference_poses(ref.to(dev, self.dtype))  # (B, 41, 3)
        prop41 = proposal_reference_poses(trajectories.to(dev, self.dtype).reshape(B * G, NUM_POSES, 3)).reshape(B, G, NUM_STATES, 3)
        poses = torch.cat([ref41[:, None], prop41], 1).reshape(B * (G + 1), NUM_STATES, 3)
        s0 = initial_states(batch.ego_velocity.to(dev, self.dtype), batch.ego_acceleration.to(dev, self.dtype))
        s0 = s0.repeat_interleave(G + 1, 0)
        return simulate(s0, poses).reshape(B, G + 1, NUM_STATES, StateIndex.SIZE)

    # ---------------------------------------------------------------- scoring
    def score(self, batch: SceneBatch, trajectories: Tensor, extra_comfort: Tensor | None = None) -> PDMResult:
        """Score G proposals per scene.

        Args:
            batch: B scenes.
            trajectories: (B, G, 8, 3) poses (x, y, heading) at t = 0.5 .. 4.0 s in each
                scene's t0 rear-axle frame, metres / radians.
            extra_comfort: optional (B, G) bool ANDed into comfort before aggregation (e.g.
                the GRPO training scorer's curvature check).

        Returns:
            PDMResult with (B, G) scores; ``result.reference`` holds the reference's.
        """
        trajectories = self._check(batch, trajectories)
        B, G = trajectories.shape[:2]
        if extra_comfort is not None and tuple(extra_comfort.shape) != (B, G):
            raise ValueError(f"PDMScorer.score: extra_comfort must be (B, G) = {(B, G)}, got {tuple(extra_comfort.shape)}")
        dev = self.device or batch.device
        finite = torch.isfinite(trajectories).flatten(2).all(-1)  # (B, G)
        if not bool(finite.all()):
            bad = torch.nonzero(~finite)
            if self.nan_policy == "raise":
                b, g = bad[0].tolist()
                raise ValueError(
                    f"PDMScorer.score: proposal {g} of scene token {batch.tokens[b]!r} has non-finite values "
                    f"({len(bad)} such proposal(s) in the batch); use nan_policy='fail' to score them 0"
                )
            trajectories = torch.where(finite[..., None, None], trajectories, torch.zeros_like(trajectories))
        sbatch = batch if dev == batch.device else batch.to(device=dev)
        # the simulation amortises per-op overhead over the whole batch; the metrics run per
        # chunk of scenes so that their sparse intermediates stay in cache
        states = self.simulate(sbatch, trajectories)
        if B <= self.chunk_scenes:
            m = score_states(sbatch, states)
        else:
            parts = [score_states(sbatch.select(slice(i, i + self.chunk_scenes)), states[i : i + self.chunk_scenes]) for i in range(0, B, self.chunk_scenes)]
            m = {k: torch.cat([p[k] for p in parts], 0) for k in parts[0]}
        ref = {k: v[:, :1] for k, v in m.items()}
        prop = {k: v[:, 1:] for k, v in m.items()}
        mult = prop["nc"] * prop["dac"]
        ep = normalise_progress(prop["progress_m"], mult, ref["progress_m"], ref["nc"] * ref["dac"])
        ep_ref = normalise_progress(ref["progress_m"], ref["nc"] * ref["dac"], ref["progress_m"], ref["nc"] * ref["dac"])
        comfort = prop["comfort"]
        if extra_comfort is not None:
            comfort = comfort * extra_comfort.to(dev).to(comfort.dtype)
        failed = ~finite.to(dev)
        out = {k: prop[k] for k in ("nc", "dac", "ddc", "ttc")}
        out["ep"] = ep
        out["comfort"] = comfort
        if bool(failed.any()):
            for k in out:
                out[k] = torch.where(failed, torch.zeros_like(out[k]), out[k])
        pdms = aggregate(out["nc"], out["dac"], out["ddc"], out["ttc"], out["ep"], out["comfort"], self.weights)
        reference = PDMResult(
            nc=ref["nc"], dac=ref["dac"], ddc=ref["ddc"], ttc=ref["ttc"], ep=ep_ref, comfort=ref["comfort"],
            pdms=aggregate(ref["nc"], ref["dac"], ref["ddc"], ref["ttc"], ep_ref, ref["comfort"], self.weights),
            progress_m=ref["progress_m"], states=states[:, :1], failed=torch.zeros_like(failed[:, :1]),
            multiple_lanes=ref["multiple_lanes"], non_drivable=ref["non_drivable"],
            at_fault_collision=ref["at_fault_collision"], weights=dict(self.weights),
        )
        return PDMResult(
            **out, pdms=pdms, progress_m=prop["progress_m"], states=states[:, 1:], failed=failed,
            multiple_lanes=prop["multiple_lanes"], non_drivable=prop["non_drivable"],
            at_fault_collision=prop["at_fault_collision"] & ~failed, reference=reference, weights=dict(self.weights),
        )

    __call__ = score
