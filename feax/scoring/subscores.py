"""The NAVSIM v1 subscores on simulated states and their aggregation (`shared/specs/pdms.md`).

Pure tensor functions over (B, G, 41, 11) simulated states (G trajectories per scene: the
reference and the proposals) (`feax.scoring.simulator.StateIndex`
layout): ego-area flags, NC, TTC, DAC, DDC, raw progress and comfort, `score_states` over all
of them, EP normalisation and the weighted aggregate. `feax.scoring.pdm.PDMScorer` and the
PDM-Closed reference planner (`feax.scoring.pdm_closed`) both score with these.
"""

from __future__ import annotations

import math
from typing import Mapping

import torch
from torch import Tensor

from feax.geometry.boxes import boxes_overlap, segment_box_intersects
from feax.geometry.polygons import PolygonIndex, compact_mask
from feax.geometry.polyline import polyline_arc_length
from feax.scoring.comfort import comfort_checks
from feax.scoring.simulator import StateIndex
from feax.types import PACIFICA, AgentType, PolygonType, SceneBatch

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
    nc: Tensor,
    dac: Tensor,
    ddc: Tensor,
    ttc: Tensor,
    ep: Tensor,
    comfort: Tensor,
    weights: Mapping[str, float] = V1_WEIGHTS,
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
# Metrics on simulated states: (B, G, 41, 11) -> (B, G) subscores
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
        batch: B scenes (polygons in any dtype); states: (B, G, 41, 11).

    Returns:
        dict of (B, G, 41) bool: multiple_lanes, non_drivable, oncoming, in_intersection
        (the rear axle strictly inside an INTERSECTION polygon).
    """
    B, G, T, _ = states.shape
    dtype = states.dtype
    x, y, th = states[..., 0], states[..., 1], states[..., 2]
    c, s = torch.cos(th), torch.sin(th)
    cx, cy = x + REAR_AXLE_TO_CENTER * c, y + REAR_AXLE_TO_CENTER * s
    fx, fy = EGO_HALF_LENGTH * c, EGO_HALF_LENGTH * s
    lx, ly = -EGO_HALF_WIDTH * s, EGO_HALF_WIDTH * c
    # corners FL, RL, RR, FR: (B, G * T * 4, 2)
    px = torch.stack([cx + fx + lx, cx - fx + lx, cx - fx - lx, cx + fx - lx], -1)
    py = torch.stack([cy + fy + ly, cy - fy + ly, cy - fy - ly, cy + fy - ly], -1)
    polys = batch.polygons.to(dtype)
    types = batch.polygon_types
    corner_pts = torch.stack([px, py], -1).reshape(B, G * T * 4, 2)
    # the footprint corners bound every query point (centre, rear axle); 0.5 m cells leave fewer
    # pairs to the exact test than 1 m ones and were faster on PDM-Closed's proposals (equal on
    # the dense bench)
    index = PolygonIndex(
        polys,
        torch.where(batch.polygon_mask, batch.polygon_num_vertices, 0),
        region=(corner_pts.amin(1), corner_pts.amax(1)),
        grid_cell=0.5,
    )
    corners, pidx = index.contains(corner_pts, batch.polygon_mask)
    corners = corners.reshape(B, G, T, 4, -1)
    ctype = torch.where(pidx >= 0, torch.gather(types, 1, pidx.clamp(min=0)), torch.full_like(pidx, -1))[
        :, None, None, None, :
    ]
    lane = (ctype == PolygonType.LANE) | (ctype == PolygonType.LANE_CONNECTOR)
    drivable = (
        (ctype == PolygonType.ROADBLOCK) | (ctype == PolygonType.INTERSECTION) | (ctype == PolygonType.CARPARK_AREA)
    )
    lane_corner = corners & lane
    n_lanes_touched = lane_corner.any(-2).sum(-1)
    any_full_lane = lane_corner.all(-2).any(-1)
    multiple = (n_lanes_touched > 1) & ~any_full_lane
    non_drivable = ~(corners & drivable).any(-1).all(-1)
    # centre against the route's lanes only, rear axle against intersections only
    centre = torch.stack([cx, cy], -1).reshape(B, G * T, 2)
    on_route = batch.polygon_on_route & batch.polygon_mask
    oncoming = ~index.contains(centre, on_route)[0].any(-1).reshape(B, G, T)
    inter = (types == PolygonType.INTERSECTION) & batch.polygon_mask
    rear = torch.stack([x, y], -1).reshape(B, G * T, 2)
    in_inter = index.contains(rear, inter)[0].any(-1).reshape(B, G, T)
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
        batch: B scenes; states: (B, G, 41, 11); flags: from `ego_area_flags`.

    Returns:
        (B, G) NC in {0, 0.5, 1} and (B, G) bool "an at-fault collision counted".
    """
    B, G, T, _ = states.shape
    dtype = states.dtype
    boxes = batch.agent_boxes[:, :T].to(dtype)  # (B, T, N, 5)
    N = boxes.shape[2]
    if N == 0:
        z = states.new_ones(B, G)
        return z, torch.zeros(B, G, dtype=torch.bool, device=states.device)
    valid = (batch.agent_valid[:, :T] & batch.agent_mask[:, None, :])[:, None, :, :]  # (B, 1, T, N)
    x, y, th = states[..., 0, None], states[..., 1, None], states[..., 2, None]  # (B, G, T, 1)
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
    counted = _first_unignored(atfault, notfault, dim=2)  # (B, G, T, N)
    value = torch.where(is_agent, 0.0, 0.5).to(dtype)[:, None, None, :]
    nc = torch.where(counted, value, torch.ones_like(value)).amin(dim=(2, 3))
    return nc, counted.any(3).any(2)


def time_to_collision(batch: SceneBatch, states: Tensor, flags: dict[str, Tensor]) -> Tensor:
    """TTC of pdms.md section 8, densely: (B, G, 41, 11) -> (B, G) in {0, 1}.

    The readable reference of `collision_metrics` (which the scorer uses).
    """
    B, G, T, _ = states.shape
    dtype = states.dtype
    N = batch.agent_boxes.shape[2]
    if N == 0:
        return states.new_ones(B, G)
    S = len(TTC_OFFSETS)
    t_idx = (
        torch.arange(T, device=states.device)[:, None] + torch.tensor(TTC_OFFSETS, device=states.device)[None, :]
    )  # (T, S)
    boxes = batch.agent_boxes.to(dtype)[:, t_idx]  # (B, T, S, N, 5)
    valid = (batch.agent_valid[:, t_idx] & batch.agent_mask[:, None, None, :])[:, None]  # (B, 1, T, S, N)
    x, y, th = states[..., 0], states[..., 1], states[..., 2]
    c, s = torch.cos(th), torch.sin(th)
    speed = torch.hypot(states[..., StateIndex.VELOCITY_X], states[..., StateIndex.VELOCITY_Y])
    dt = torch.tensor([0.1 * o for o in TTC_OFFSETS], dtype=dtype, device=states.device)
    shift = speed[..., None] * dt  # (B, G, T, O): O = len(TTC_OFFSETS)
    cx = (x + REAR_AXLE_TO_CENTER * c)[..., None] + shift * c[..., None]
    cy = (y + REAR_AXLE_TO_CENTER * s)[..., None] + shift * s[..., None]
    center = torch.stack([cx, cy], -1)[..., None, :]  # (B, G, T, O, 1, 2)
    a_xy = boxes[:, None, ..., :2]  # (B, 1, T, O, N, 2)
    hit = boxes_overlap(
        center,
        th[..., None, None],
        EGO_HALF_LENGTH,
        EGO_HALF_WIDTH,
        a_xy,
        boxes[:, None, ..., 2],
        boxes[:, None, ..., 3] / 2,
        boxes[:, None, ..., 4] / 2,
    )
    hit = hit & valid & (speed >= TTC_MIN_SPEED)[..., None, None]
    rear_xy = torch.stack([x, y], -1)[..., None, None, :]
    angle = _rel_angle(rear_xy, c[..., None, None], s[..., None, None], a_xy)
    ahead = angle < AHEAD_ANGLE
    behind = angle > BEHIND_ANGLE
    area = (flags["multiple_lanes"] | flags["non_drivable"] | flags["in_intersection"])[..., None, None]
    atfault = hit & (ahead | (area & ~behind))
    notfault = hit & ~atfault
    counted = _first_unignored(atfault.reshape(B, G, T * S, -1), notfault.reshape(B, G, T * S, -1), dim=2)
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
        batch: B scenes; states: (B, G, 41, 11); flags: from `ego_area_flags`.

    Returns:
        (B, G) NC, (B, G) bool at-fault collision counted, (B, G) TTC.
    """
    B, G, T, _ = states.shape
    dtype, dev = states.dtype, states.device
    ones = states.new_ones(B, G)
    no_fault = torch.zeros(B, G, dtype=torch.bool, device=dev)
    if batch.agent_boxes.shape[2] == 0:
        return ones, no_fault, ones.clone()
    S = len(TTC_OFFSETS)
    offs = torch.tensor(TTC_OFFSETS, device=dev)
    x, y, th = states[..., 0], states[..., 1], states[..., 2]
    c, s = torch.cos(th), torch.sin(th)
    speed = torch.hypot(states[..., StateIndex.VELOCITY_X], states[..., StateIndex.VELOCITY_Y])
    shift = speed[..., None] * torch.tensor(
        [0.1 * o for o in TTC_OFFSETS], dtype=dtype, device=dev
    )  # (B, G, T, O): O = len(TTC_OFFSETS)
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
    # -- candidates: agents near the box of the G (projected) centres at (t, offset), then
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
    b, t, o, n = (v.repeat_interleave(G) for v in (b1, t1, o1, n1))
    k = torch.arange(G, device=dev).repeat(L)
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
    token = (b * G + k) * Nc + n
    big = torch.iinfo(torch.long).max

    def counted(order: Tensor, fault: Tensor, ok: Tensor) -> Tensor:
        first_ok = torch.full((B * G * Nc,), big, dtype=torch.long, device=dev)
        first_ok.scatter_reduce_(0, token[ok], order[ok], reduce="amin")
        return fault & (order < first_ok[token])

    nc_count = counted(t, nc_fault, nc_ok)
    value = torch.where(is_agent, 0.0, 0.5).to(dtype)[b, n]
    nc = torch.ones(B * G, dtype=dtype, device=dev)
    nc.scatter_reduce_(0, (b * G + k)[nc_count], value[nc_count], reduce="amin")
    nc = nc.reshape(B, G)
    at_fault = torch.zeros(B * G, dtype=torch.bool, device=dev)
    at_fault[(b * G + k)[nc_count]] = True
    # -- TTC on all offsets, events ordered by (t, offset)
    moving = sp >= TTC_MIN_SPEED
    area = (flags["multiple_lanes"] | flags["non_drivable"] | flags["in_intersection"])[b, k, t]
    ttc_fault = moving & ((angle < AHEAD_ANGLE) | (area & ~(angle > BEHIND_ANGLE)))
    ttc_ok = moving & ~ttc_fault
    ttc_count = counted(t * S + o, ttc_fault, ttc_ok)
    ttc = torch.ones(B * G, dtype=dtype, device=dev)
    ttc[(b * G + k)[ttc_count]] = 0.0
    return nc, at_fault.reshape(B, G), ttc.reshape(B, G)


def driving_direction_compliance(states: Tensor, oncoming: Tensor) -> Tensor:
    """DDC of pdms.md 7.3 (weight 0 in v1): (B, G, 41, 11), (B, G, 41) bool -> (B, G)."""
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
    """Centre progress along the centerline, max(0, proj(c_40) - proj(c_0)): (B, G, 41, 11) -> (B, G) m."""
    B, G = states.shape[:2]
    ends = states[:, :, [0, -1]]  # (B, G, 2, 11)
    th = ends[..., 2]
    c = torch.stack(
        [ends[..., 0] + REAR_AXLE_TO_CENTER * torch.cos(th), ends[..., 1] + REAR_AXLE_TO_CENTER * torch.sin(th)], -1
    )
    proj = polyline_arc_length(
        c.reshape(B, G * 2, 2), batch.centerline[..., :2].to(states.dtype), batch.centerline_mask
    )
    proj = proj.reshape(B, G, 2)
    return torch.clamp(proj[..., 1] - proj[..., 0], min=0.0)


def score_states(batch: SceneBatch, states: Tensor) -> dict[str, Tensor]:
    """Every per-trajectory metric on simulated states (no EP normalisation).

    Args:
        batch: B scenes; states: (B, G, 41, 11).

    Returns:
        dict of (B, G) tensors nc, dac, ddc, ttc, comfort, progress_m, at_fault_collision,
        plus (B, G, 41) flags multiple_lanes, non_drivable.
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
