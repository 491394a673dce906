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
