"""Vector (VectorNet-style) elements of a scene: map pieces, route pieces and t0 agents, batched torch.

Every map polygon outline (ROADBLOCK / INTERSECTION / CARPARK_AREA edges, LANE / LANE_CONNECTOR
boundaries, route lanes marked) and the route centerline is resampled by arc length at
`point_spacing_m` and cut into pieces of `points_per_piece` points (consecutive pieces share an
end point). Each piece and each agent valid at t0 becomes one element; the nearest ones (by
distance to the ego rear axle) are kept, sorted by that distance, so the output does not depend
on the order of the input polygons or agents. Only t0 information is used (box, velocity,
type); nothing from the agents' future.

All work is tensor operations over the padded `SceneBatch` (no loop over scenes), so the
encoder featurises on the fly, on whatever device the batch is on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from feax.geometry.se2 import box_corners
from feax.types import AgentType, PolygonType, SceneBatch

# element type ids (the encoder's type embedding): map outlines by polygon type, route lanes
# split off, the route centerline, then one id per agent type
MAP_ELEMENT_TYPES = (
    "roadblock_edge",
    "intersection_edge",
    "carpark_edge",
    "lane_boundary",
    "lane_connector_boundary",
    "route_lane_boundary",
    "route_lane_connector_boundary",
    "route_centerline",
)
ROUTE_CENTERLINE_TYPE = MAP_ELEMENT_TYPES.index("route_centerline")
AGENT_TYPE_OFFSET = len(MAP_ELEMENT_TYPES)
NUM_ELEMENT_TYPES = AGENT_TYPE_OFFSET + len(AgentType.NAMES)

POINT_FEATURES = 6  # x / s, y / s, tangent (cos, sin), x and y relative to the piece centre / half piece length
AGENT_FEATURES = 25  # see `agent_features`
AGENT_FORECAST_S = (1.0, 2.0, 3.0, 4.0)


@dataclass
class VectorElements:
    """Padded vector elements of a batch (the encoder's input).

    Attributes:
        map_points: (B, M, Q, 6) point features of the kept map and route pieces; a piece
            shorter than Q points repeats its last point (so a max over points needs no mask).
        map_point_mask: (B, M, Q) bool, real (not repeated) points.
        map_types: (B, M) int64 element type ids (`MAP_ELEMENT_TYPES`), 0 for padding.
        map_centre: (B, M, 4) piece centre / s (2) and mean tangent (2).
        map_mask: (B, M) bool, real pieces.
        agent_features: (B, A, 25) features of the kept agents (`agent_features`).
        agent_types: (B, A) int64 element type ids (AGENT_TYPE_OFFSET + agent type), 0 for padding.
        agent_mask: (B, A) bool, real agents.
    """

    map_points: Tensor
    map_point_mask: Tensor
    map_types: Tensor
    map_centre: Tensor
    map_mask: Tensor
    agent_features: Tensor
    agent_types: Tensor
    agent_mask: Tensor


# --------------------------------------------------------------------------------------------
# resampling of padded polylines
# --------------------------------------------------------------------------------------------
@dataclass
class PolylineTable:
    """Padded polylines prepared for sampling by arc length (B scenes, P polylines of V vertices).

    Attributes:
        vertices: (B, P, V, 2) vertices with padding rows replaced so padded edges have length 0.
        edges: (B, P, V, 2) edge vectors (edge i starts at vertex i).
        edge_length: (B, P, V) metres.
        edge_end: (B, P, V) arc length at the end of each edge, metres.
        length: (B, P) total length, metres (0: no polyline).
        num_samples: (B, P) int64 samples n = ceil(length / spacing) + 1 (0 for no polyline).
        step: (B, P) distance between samples, metres (at most the spacing).
        num_pieces: (B, P) int64 pieces ceil((n - 1) / (Q - 1)).
    """

    vertices: Tensor
    edges: Tensor
    edge_length: Tensor
    edge_end: Tensor
    length: Tensor
    num_samples: Tensor
    step: Tensor
    num_pieces: Tensor


def polyline_table(
    vertices: Tensor, num_vertices: Tensor, closed: bool, spacing_m: float, points_per_piece: int
) -> PolylineTable:
    """Prepare padded polylines for arc-length sampling in pieces.

    A polyline of length l gets n = ceil(l / spacing_m) + 1 equally spaced samples (a closed
    ring's last sample is its first vertex again); piece j holds samples j (Q - 1) ... j (Q - 1)
    + Q - 1, so neighbouring pieces share an end point.

    Args:
        vertices: (B, P, V, 2) vertices, padded rows beyond `num_vertices` (any values).
        num_vertices: (B, P) int64 real vertex counts (rings need 3, open polylines 2).
        closed: rings (an edge from the last vertex back to the first) or open polylines.
        spacing_m: largest distance between samples, metres.
        points_per_piece: Q >= 2.
    """
    if points_per_piece < 2:
        raise ValueError(f"points_per_piece must be >= 2, got {points_per_piece}")
    if spacing_m <= 0:
        raise ValueError(f"point_spacing_m must be > 0, got {spacing_m}")
    B, P, V, _ = vertices.shape
    idx = torch.arange(V, device=vertices.device)
    nv = num_vertices.clamp(min=0)
    last = (nv - 1).clamp(min=0)[..., None]  # (B, P, 1)
    fill = vertices[:, :, :1] if closed else vertices.gather(2, last[..., None].expand(B, P, 1, 2))
    v = torch.where((idx[None, None] < nv[..., None])[..., None], vertices, fill)
    nxt = torch.roll(v, -1, 2) if closed else torch.cat([v[:, :, 1:], v[:, :, -1:]], 2)
    seg = nxt - v
    seg_len = seg.norm(dim=-1)
    enough = (nv >= 3) if closed else (nv >= 2)
    seg_len = seg_len * enough[..., None].to(seg_len.dtype)
    ends = seg_len.cumsum(-1)
    length = ends[..., -1]
    n = torch.where(length > 0, torch.ceil(length / spacing_m).long() + 1, torch.zeros_like(nv))
    step = length / (n - 1).clamp(min=1).to(length.dtype)
    Q = points_per_piece
    pieces = torch.where(n > 1, (n - 2) // (Q - 1) + 1, torch.zeros_like(n))
    return PolylineTable(v, seg, seg_len, ends, length, n, step, pieces)


def _take(x: Tensor, index: Tensor) -> Tensor:
    """x (B, K, *F) indexed per scene by index (B, *I) -> (B, *I, *F)."""
    B, K = x.shape[:2]
    flat = index + K * torch.arange(B, device=index.device).reshape(B, *([1] * (index.ndim - 1)))
    return x.reshape(B * K, *x.shape[2:])[flat]


def sample_polylines(table: PolylineTable, row: Tensor, s: Tensor) -> tuple[Tensor, Tensor]:
    """Points and unit tangents of polyline `row` at arc length s (clamped to its length).

    Args:
        table: B scenes of P polylines.
        row: (B, *K) int64 polyline index per query.
        s: (B, *K) arc lengths, metres.

    Returns:
        points (B, *K, 2) and tangents (B, *K, 2) (zero on a polyline of length 0).
    """
    B, P, V = table.edge_length.shape
    s = torch.minimum(s, _take(table.length, row))
    # one sorted sequence per scene: row p's edge ends shifted by p * W (W > every length), so a
    # single searchsorted finds the edge of every (row, s) query
    W = float(table.length.max()) + 1.0 if table.length.numel() else 1.0
    shift = torch.arange(P, device=s.device, dtype=torch.float64)[None, :, None] * W
    flat_ends = (table.edge_end.double() + shift).reshape(B, P * V)
    q = (s.double() + row.double() * W).reshape(B, -1)
    e = torch.searchsorted(flat_ends, q, right=False).reshape(row.shape)  # first edge ending at or after s
    e = torch.minimum(torch.maximum(e, row * V), row * V + V - 1)
    L = _take(table.edge_length.reshape(B, P * V), e)
    end = _take(table.edge_end.reshape(B, P * V), e)
    t = ((s - (end - L)) / L.clamp(min=1e-9)).clamp(0, 1)
    d = _take(table.edges.reshape(B, P * V, 2), e)
    pts = _take(table.vertices.reshape(B, P * V, 2), e) + t[..., None] * d
    tan = d / L.clamp(min=1e-9)[..., None] * (L > 0)[..., None].to(d.dtype)
    return pts, tan


def piece_samples(table: PolylineTable, row: Tensor, piece: Tensor, points_per_piece: int) -> tuple[Tensor, Tensor]:
    """Arc lengths (B, M, Q) of the samples of piece `piece` (B, M) of polyline `row` (B, M), and their mask."""
    Q = points_per_piece
    k = piece[..., None] * (Q - 1) + torch.arange(Q, device=piece.device)  # (B, M, Q)
    n = _take(table.num_samples, row)[..., None]
    mask = (k < n) & (n > 1) & (piece[..., None] < _take(table.num_pieces, row)[..., None])
    # samples past the end repeat the last one, so a max over a piece's points needs no mask
    k = torch.minimum(k, (n - 1).clamp(min=0))
    return k.to(table.step.dtype) * _take(table.step, row)[..., None], mask


def _ring_orientation(vertices: Tensor, num_vertices: Tensor) -> Tensor:
    """(B, P) +1 for counter-clockwise rings (interior on the left of travel), -1 otherwise."""
    V = vertices.shape[2]
    real = torch.arange(V, device=vertices.device)[None, None] < num_vertices[..., None]
    v = torch.where(real[..., None], vertices, vertices[:, :, :1])
    w = torch.roll(v, -1, 2)
    area2 = (v[..., 0] * w[..., 1] - w[..., 0] * v[..., 1]).sum(-1)
    return torch.where(area2 < 0, -torch.ones_like(area2), torch.ones_like(area2))


def _keep_nearest(distance: Tensor, valid: Tensor, k: int, ties: tuple[Tensor, ...] = ()) -> tuple[Tensor, Tensor]:
    """Indices (B, k) of the k nearest valid items, nearest first, and their mask.

    Equal distances are ordered by the `ties` keys (B, K) in turn (e.g. type, x, y), so the
    result does not depend on the order of the input items unless they are identical.
    """
    d = torch.where(valid, distance, torch.full_like(distance, math.inf))
    order = torch.arange(d.shape[1], device=d.device).expand_as(d)
    for key in (*reversed(ties), d):  # least significant first, each sort stable
        order = order.gather(1, torch.sort(key.gather(1, order), dim=1, stable=True).indices)
    k_eff = min(k, d.shape[1])
    order = order[:, :k_eff]
    keep = valid.gather(1, order)
    if k_eff < k:  # fewer candidates than slots: pad with index 0, masked
        pad = k - k_eff
        order = torch.cat([order, torch.zeros(order.shape[0], pad, dtype=order.dtype, device=order.device)], 1)
        keep = torch.cat([keep, torch.zeros(keep.shape[0], pad, dtype=torch.bool, device=keep.device)], 1)
    return order, keep


def _piece_features(
    pts: Tensor, tan: Tensor, mask: Tensor, position_scale_m: float, piece_scale_m: float
) -> tuple[Tensor, Tensor]:
    """Point features (..., Q, 6) and piece centre + mean tangent (..., 4) of pieces (..., Q, 2)."""
    m = mask[..., None].to(pts.dtype)
    cnt = m.sum(-2).clamp(min=1)
    centre = (pts * m).sum(-2) / cnt  # (..., 2)
    mean_tan = (tan * m).sum(-2)
    mean_tan = mean_tan / mean_tan.norm(dim=-1, keepdim=True).clamp(min=1e-6)
    local = (pts - centre[..., None, :]) / piece_scale_m
    feats = torch.cat([pts / position_scale_m, tan, local], -1)
    return feats, torch.cat([centre / position_scale_m, mean_tan], -1)


# --------------------------------------------------------------------------------------------
# agents
# --------------------------------------------------------------------------------------------
def agent_features(
    boxes: Tensor, velocity: Tensor, position_scale_m: float, velocity_scale_mps: float = 10.0
) -> Tensor:
    """Features of t0 agent boxes.

    Args:
        boxes: (..., 5) (x, y, heading, length, width) at t0, metres / radians.
        velocity: (..., 2) (v_x, v_y) in the t0 ego frame, m/s.
        position_scale_m: positions are divided by it; velocity_scale_mps: velocities by it.

    Returns:
        (..., 25): x, y (2), cos / sin heading (2), length, width / 5 m (2), v_x, v_y, speed (3),
        the four corners FL, RL, RR, FR (8) and the constant-velocity centre at 1, 2, 3, 4 s (8).
    """
    xy, h = boxes[..., :2], boxes[..., 2]
    corners = box_corners(xy, h, boxes[..., 3], boxes[..., 4])  # (..., 4, 2)
    fc = torch.stack([xy + velocity * t for t in AGENT_FORECAST_S], -2)  # (..., 4, 2)
    speed = velocity.norm(dim=-1, keepdim=True)
    return torch.cat(
        [
            xy / position_scale_m,
            torch.stack([torch.cos(h), torch.sin(h)], -1),
            boxes[..., 3:5] / 5.0,
            velocity / velocity_scale_mps,
            speed / velocity_scale_mps,
            corners.flatten(-2) / position_scale_m,
            fc.flatten(-2) / position_scale_m,
        ],
        -1,
    )


# --------------------------------------------------------------------------------------------
# the batch featuriser
# --------------------------------------------------------------------------------------------
def vector_elements(
    batch: SceneBatch,
    max_map_elements: int = 96,
    max_route_elements: int = 12,
    max_agents: int = 32,
    point_spacing_m: float = 2.0,
    points_per_piece: int = 8,
    max_distance_m: float = 80.0,
    position_scale_m: float = 30.0,
) -> VectorElements:
    """Vector elements of a batch: the nearest route pieces, map pieces and t0 agents.

    Args:
        batch: B scenes (polygons, route, centerline, t0 agents).
        max_map_elements: kept polygon-outline pieces per scene (nearest first).
        max_route_elements: kept route-centerline pieces per scene.
        max_agents: kept agents per scene (valid at t0).
        point_spacing_m: resampling spacing along outlines and the centerline, metres.
        points_per_piece: Q points per piece (a piece spans (Q - 1) * spacing metres).
        max_distance_m: elements farther than this from the rear axle are dropped.
        position_scale_m: positions are divided by it in every feature.

    Returns:
        `VectorElements` with M = max_route_elements + max_map_elements map slots (route first)
        and A = max_agents agent slots; the slots of each group are sorted by distance.
    """
    dev = batch.device
    f32 = torch.float32
    Q = points_per_piece
    piece_scale = (Q - 1) * point_spacing_m / 2
    B = batch.batch_size

    def nearest_pieces(
        table: PolylineTable, k: int, tie_type: Tensor, orient: Tensor
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        # stage 1: one sample per piece (its middle) ranks the pieces; stage 2 samples only the kept ones
        P = table.length.shape[1]
        J = max(1, int(table.num_pieces.max())) if table.num_pieces.numel() else 1
        j = torch.arange(J, device=dev)
        mid = (j * (Q - 1) + (Q - 1) / 2).to(f32)[None, None] * table.step[..., None]  # (B, P, J)
        rows = torch.arange(P, device=dev)[None, :, None].expand(B, P, J)
        mid_pts, mid_tan = sample_polylines(table, rows, mid)
        mid_tan = mid_tan * orient[..., None, None]  # oriented, so a ring's direction cannot reorder ties
        dist = mid_pts.norm(dim=-1).reshape(B, P * J)
        valid = (j[None, None] < table.num_pieces[..., None]).reshape(B, P * J) & (dist <= max_distance_m)
        ties = (tie_type.reshape(B, P * J).to(f32),) + tuple(
            x.reshape(B, P * J) for x in (mid_pts[..., 0], mid_pts[..., 1], mid_tan[..., 0], mid_tan[..., 1])
        )
        order, keep = _keep_nearest(dist, valid, k, ties)
        row, piece = order // J, order % J
        s, pmask = piece_samples(table, row, piece, Q)
        pts, tan = sample_polylines(table, row[..., None].expand_as(s), s)
        return pts, tan * orient.gather(1, row)[..., None, None], pmask & keep[..., None], keep, row

    # ---- polygon outlines (tangents oriented: interior on the left) and the route centerline
    polys = batch.polygons.to(f32)
    nv = torch.where(batch.polygon_mask, batch.polygon_num_vertices, torch.zeros_like(batch.polygon_num_vertices))
    table = polyline_table(polys, nv, True, point_spacing_m, Q)
    ptype = batch.polygon_types.clamp(min=0)
    route = batch.polygon_on_route & batch.polygon_mask
    lane_route = MAP_ELEMENT_TYPES.index("route_lane_boundary")
    conn_route = MAP_ELEMENT_TYPES.index("route_lane_connector_boundary")
    etype = torch.where(route & (ptype == PolygonType.LANE), torch.full_like(ptype, lane_route), ptype)
    etype = torch.where(route & (ptype == PolygonType.LANE_CONNECTOR), torch.full_like(ptype, conn_route), etype)
    orient = _ring_orientation(polys, nv)
    J = max(1, int(table.num_pieces.max())) if table.num_pieces.numel() else 1
    mp, mt, mm, mkeep, mrow = nearest_pieces(
        table, max_map_elements, etype[..., None].expand(B, etype.shape[1], J), orient
    )
    mtype = etype.gather(1, mrow)

    cl_table = polyline_table(
        batch.centerline[..., :2].to(f32)[:, None], batch.centerline_mask.sum(-1)[:, None], False, point_spacing_m, Q
    )
    Jc = max(1, int(cl_table.num_pieces.max()))
    rp, rt, rm, rkeep, _ = nearest_pieces(
        cl_table, max_route_elements, torch.zeros(B, 1, Jc, device=dev), torch.ones(B, 1, device=dev)
    )

    points = torch.cat([rp, mp], 1)
    point_mask = torch.cat([rm, mm], 1)
    map_mask = torch.cat([rkeep, mkeep], 1)
    types = torch.cat([torch.full_like(rkeep, ROUTE_CENTERLINE_TYPE, dtype=torch.long), mtype], 1)
    types = torch.where(map_mask, types, torch.zeros_like(types))
    feats, centre = _piece_features(points, torch.cat([rt, mt], 1), point_mask, position_scale_m, piece_scale)
    centre = centre * map_mask[..., None].to(f32)

    # ---- agents at t0
    boxes0 = batch.agent_boxes[:, 0].to(f32)  # (B, N, 5)
    avalid = batch.agent_mask & batch.agent_valid[:, 0] & (batch.agent_types >= 0)
    adist = boxes0[..., :2].norm(dim=-1)
    ties = (batch.agent_types.to(f32), boxes0[..., 0], boxes0[..., 1], boxes0[..., 2])
    aorder, akeep = _keep_nearest(adist, avalid & (adist <= max_distance_m), max_agents, ties)
    if boxes0.shape[1] == 0:  # no agent slot in the whole batch
        afeat = torch.zeros(B, max_agents, AGENT_FEATURES, device=dev)
        atype = torch.zeros(B, max_agents, dtype=torch.long, device=dev)
    else:
        afeat = agent_features(_take(boxes0, aorder), _take(batch.agent_velocity.to(f32), aorder), position_scale_m)
        afeat = afeat * akeep[..., None].to(f32)
        atype = torch.where(
            akeep, batch.agent_types.gather(1, aorder).clamp(min=0) + AGENT_TYPE_OFFSET, torch.zeros_like(aorder)
        )
    return VectorElements(feats, point_mask, types, centre, map_mask, afeat, atype, akeep)
