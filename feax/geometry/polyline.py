"""Projection of points onto padded, batched polylines (shapely `LineString.project` semantics)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class PolylineProjection:
    """Closest points of queries on a polyline.

    Attributes:
        arc_length: (B, M) distance along the polyline to the closest point, metres.
        lateral: (B, M) signed distance to it, positive to the left of the direction of travel.
        distance: (B, M) unsigned distance, metres.
        tangent: (B, M) heading of the closest segment, radians.
        segment: (B, M) int64 index of the closest segment.
    """

    arc_length: Tensor
    lateral: Tensor
    distance: Tensor
    tangent: Tensor
    segment: Tensor


def project_to_polyline(points: Tensor, polyline: Tensor, mask: Tensor | None = None) -> PolylineProjection:
    """Project points onto polylines; per segment the parameter is clamped to [0, 1] and the
    segment of minimum distance wins, the first one on ties (as `LineString.project`).

    Args:
        points: (B, M, 2) query points.
        polyline: (B, L, 2) vertices, padded at the end (L < 2: no segment, arc length 0).
        mask: (B, L) bool valid vertices; a segment is valid when both ends are.

    Returns:
        PolylineProjection of (B, M) tensors; on a polyline without a valid segment: arc
        length and lateral 0, distance inf. Differentiable in `points` almost everywhere.
    """
    if polyline.shape[1] < 2:  # no segment at all (a scene without a route): one masked segment
        B = polyline.shape[0]
        base = polyline[:, :1] if polyline.shape[1] else polyline.new_zeros(B, 1, polyline.shape[2])
        polyline = torch.cat([base, base], 1)
        mask = torch.zeros(B, 2, dtype=torch.bool, device=polyline.device)
    a, b = polyline[:, :-1], polyline[:, 1:]  # (B, L-1, 2)
    seg = b - a
    # the (B, M, L-1) work in x / y components: the same operations as on stacked pairs, without
    # the size-2 reductions, which cost more than the arithmetic
    ax, ay, sx, sy = a[..., 0], a[..., 1], seg[..., 0], seg[..., 1]
    seg_len2 = sx * sx + sy * sy  # (B, L-1)
    seg_len = seg_len2.clamp_min(0).sqrt()
    px, py = points[..., 0, None], points[..., 1, None]  # (B, M, 1)
    ax_, ay_, sx_, sy_ = ax[:, None], ay[:, None], sx[:, None], sy[:, None]
    t = ((px - ax_) * sx_ + (py - ay_) * sy_) / seg_len2.clamp_min(1e-18)[:, None]
    t = torch.where(seg_len2[:, None] > 0, t.clamp(0, 1), torch.zeros_like(t))
    dx = px - (ax_ + t * sx_)
    dy = py - (ay_ + t * sy_)
    d2 = dx * dx + dy * dy  # (B, M, L-1)
    if mask is not None:
        valid = mask[:, :-1] & mask[:, 1:]
        d2 = torch.where(valid[:, None], d2, torch.full_like(d2, float("inf")))
    idx = d2.argmin(-1)  # first index on ties
    cum = torch.cat([torch.zeros_like(seg_len[:, :1]), seg_len.cumsum(-1)[:, :-1]], -1)  # (B, L-1)
    g = idx.unsqueeze(-1)
    t_sel = t.gather(-1, g).squeeze(-1)
    arc = cum.gather(1, idx) + t_sel * seg_len.gather(1, idx)
    seg_sel = seg.gather(1, idx.unsqueeze(-1).expand(*idx.shape, 2))  # (B, M, 2)
    a_sel = a.gather(1, idx.unsqueeze(-1).expand(*idx.shape, 2))
    rel_sel = points - a_sel
    cross = seg_sel[..., 0] * rel_sel[..., 1] - seg_sel[..., 1] * rel_sel[..., 0]
    d2_sel = d2.gather(-1, g).squeeze(-1)
    # sqrt has an infinite derivative at 0 (a point on the line): keep gradients finite
    dist = torch.where(d2_sel > 1e-18, d2_sel.clamp_min(1e-18).sqrt(), torch.zeros_like(d2_sel))
    lateral = torch.sign(cross) * dist
    tangent = torch.atan2(seg_sel[..., 1], seg_sel[..., 0])
    if mask is not None:  # a polyline of fewer than 2 valid vertices has no segment: arc length 0
        has_segment = (mask[:, :-1] & mask[:, 1:]).any(-1, keepdim=True)
        arc = torch.where(has_segment, arc, torch.zeros_like(arc))
        lateral = torch.where(has_segment, lateral, torch.zeros_like(lateral))  # not sign(0) * inf = NaN
    return PolylineProjection(arc_length=arc, lateral=lateral, distance=dist, tangent=tangent, segment=idx)


_DENSE_PAIRS = 100_000


def polyline_arc_length(
    points: Tensor, polyline: Tensor, mask: Tensor | None = None, chunk: int = 16, dense_pairs: int = _DENSE_PAIRS
) -> Tensor:
    """``project_to_polyline(points, polyline, mask).arc_length``, bit for bit, from the segments
    near each point only.

    The segments are grouped in chunks of `chunk` with bounding boxes: a chunk whose box is
    farther from the point than the farthest corner of the nearest box (an upper bound of the
    closest distance) holds no closest segment and is skipped; the kept segments get the same
    element-wise formulas as `project_to_polyline` and the first segment of minimum distance
    wins, so the result is the dense one's. Non-finite points take the dense path.

    Args:
        points: (B, M, 2); polyline: (B, L, 2) padded at the end; mask: (B, L) bool valid vertices.
        chunk: segments per box; dense_pairs: at most this many (point, segment) pairs are
            evaluated densely (`project_to_polyline`), where that is cheaper.

    Returns:
        (B, M) arc length, metres (0 on a polyline without a valid segment).
    """
    B, M, _ = points.shape
    L = polyline.shape[1]
    # below about 1e5 (point, segment) pairs the dense evaluation costs less than the pruning
    if L < 2 or B * M * (L - 1) <= dense_pairs or M == 0 or not bool(torch.isfinite(points).all()):
        return project_to_polyline(points, polyline, mask).arc_length
    dev, dtype = points.device, points.dtype
    S = L - 1
    a, b = polyline[:, :-1], polyline[:, 1:]
    seg = b - a
    ax, ay, sx, sy = a[..., 0], a[..., 1], seg[..., 0], seg[..., 1]
    seg_len2 = sx * sx + sy * sy  # (B, S)
    seg_len = seg_len2.clamp_min(0).sqrt()
    valid = torch.ones(B, S, dtype=torch.bool, device=dev) if mask is None else mask[:, :-1] & mask[:, 1:]  # (B, S)
    pad = (-S) % chunk
    NC = (S + pad) // chunk
    inf = torch.full((B, pad), float("inf"), dtype=dtype, device=dev)

    def bound(v: Tensor, lo: bool) -> Tensor:  # (B, S) -> (B, NC) chunk min / max over valid segments
        fill = float("inf") if lo else float("-inf")
        v = torch.cat([torch.where(valid, v, torch.full_like(v, fill)), inf if lo else -inf], 1).reshape(B, NC, chunk)
        return v.amin(-1) if lo else v.amax(-1)

    bx, by = b[..., 0], b[..., 1]
    x_lo, x_hi = bound(torch.minimum(ax, bx), True), bound(torch.maximum(ax, bx), False)
    y_lo, y_hi = bound(torch.minimum(ay, by), True), bound(torch.maximum(ay, by), False)
    px, py = points[..., 0, None], points[..., 1, None]  # (B, M, 1)
    xl, xh, yl, yh = x_lo[:, None], x_hi[:, None], y_lo[:, None], y_hi[:, None]
    gx = torch.clamp(torch.maximum(xl - px, px - xh), min=0)
    gy = torch.clamp(torch.maximum(yl - py, py - yh), min=0)
    lb = gx * gx + gy * gy  # (B, M, NC); inf for chunks without a valid segment
    fx = torch.maximum((px - xl).abs(), (px - xh).abs())
    fy = torch.maximum((py - yl).abs(), (py - yh).abs())
    ub = (fx * fx + fy * fy).amin(-1, keepdim=True)  # every segment point of a box is this close
    # the margin (1e-6 m on the distance) is far above the rounding of either bound
    keep = lb <= (ub.sqrt() + 1e-6) ** 2
    qi, ci = torch.nonzero(keep.reshape(B * M, NC), as_tuple=True)
    qi = qi.repeat_interleave(chunk)
    si = (ci[:, None] * chunk + torch.arange(chunk, device=dev)).flatten()
    bi = torch.div(qi, M, rounding_mode="floor")
    real = si < S
    qi, si, bi = qi[real], si[real], bi[real]
    real = valid[bi, si]
    qi, si, bi = qi[real], si[real], bi[real]
    has_segment = valid.any(-1)  # (B,)
    pts = points.reshape(B * M, 2)

    def dist2(q: Tensor, bb: Tensor, s: Tensor) -> tuple[Tensor, Tensor]:
        p_x, p_y = pts[q, 0], pts[q, 1]
        a_x, a_y, s_x, s_y, l2 = ax[bb, s], ay[bb, s], sx[bb, s], sy[bb, s], seg_len2[bb, s]
        t = ((p_x - a_x) * s_x + (p_y - a_y) * s_y) / l2.clamp_min(1e-18)
        t = torch.where(l2 > 0, t.clamp(0, 1), torch.zeros_like(t))
        dx = p_x - (a_x + t * s_x)
        dy = p_y - (a_y + t * s_y)
        return dx * dx + dy * dy, t

    d2, _ = dist2(qi, bi, si)
    best = torch.full((B * M,), float("inf"), dtype=dtype, device=dev).scatter_reduce(0, qi, d2, reduce="amin")
    on = d2 == best[qi]
    first = torch.full((B * M,), S, dtype=torch.long, device=dev).scatter_reduce(0, qi[on], si[on], reduce="amin")
    first = first.clamp(max=S - 1)  # points of scenes without a valid segment (arc 0 below)
    q_all = torch.arange(B * M, device=dev)
    b_all = torch.div(q_all, M, rounding_mode="floor")
    _, t_sel = dist2(q_all, b_all, first)
    cum = torch.cat([torch.zeros_like(seg_len[:, :1]), seg_len.cumsum(-1)[:, :-1]], -1)  # (B, S)
    arc = cum[b_all, first] + t_sel * seg_len[b_all, first]
    arc = torch.where(has_segment[b_all], arc, torch.zeros_like(arc))
    return arc.reshape(B, M)
