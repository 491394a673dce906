"""Polygons: strict point-in-polygon (shapely `contains` semantics) on padded, batched rings."""
from __future__ import annotations

import torch
from torch import Tensor


def points_in_polygons(points: Tensor, polygons: Tensor, polygon_mask: Tensor | None = None) -> Tensor:
    """Crossing-number test of many points against many padded polygon rings.

    Padded vertices must repeat a vertex of the ring (as `collate_scenes` does), so that a
    padded row read as a closed ring of V vertices is the original ring.

    Args:
        points: (B, M, 2) query points.
        polygons: (B, P, V, 2) rings (open: first vertex not repeated).
        polygon_mask: (B, P) bool, False for padding polygons (never contain anything).

    Returns:
        (B, M, P) bool: point m strictly inside polygon p (points on an edge count as outside).
    """
    a = polygons.unsqueeze(1)  # (B, 1, P, V, 2)
    b = torch.roll(polygons, shifts=-1, dims=-2).unsqueeze(1)
    p = points[:, :, None, None, :]  # (B, M, 1, 1, 2)
    ax, ay, bx, by = a[..., 0], a[..., 1], b[..., 0], b[..., 1]
    px, py = p[..., 0], p[..., 1]
    straddle = (ay > py) != (by > py)
    dy = by - ay
    safe_dy = torch.where(dy == 0, torch.ones_like(dy), dy)
    x_cross = ax + (py - ay) * (bx - ax) / safe_dy
    crossing = straddle & (px < x_cross)
    inside = (crossing.sum(-1) % 2) == 1  # (B, M, P)
    # boundary: point on a segment (collinear and within the segment's bounding box)
    cross = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    within = (px >= torch.minimum(ax, bx)) & (px <= torch.maximum(ax, bx)) & (py >= torch.minimum(ay, by)) & (py <= torch.maximum(ay, by))
    on_edge = ((cross == 0) & within).any(-1)
    inside = inside & ~on_edge
    if polygon_mask is not None:
        inside = inside & polygon_mask[:, None, :]
    return inside


def project_to_polyline(points: Tensor, polyline: Tensor, mask: Tensor | None = None) -> Tensor:
    """Arc length of the closest point on a polyline (shapely ``LineString.project``).

    Per segment the projection parameter is clamped to [0, 1]; the segment of minimum distance
    wins, the first one on ties.

    Args:
        points: (B, Q, 2) query points.
        polyline: (B, L, 2) vertices in order (padding after the last valid vertex).
        mask: (B, L) bool of valid vertices (a prefix); None: all valid.

    Returns:
        (B, Q) arc length from the first vertex, metres (0 for a polyline of fewer than 2
        valid vertices).
    """
    a = polyline[:, :-1]  # (B, L-1, 2)
    seg = polyline[:, 1:] - a
    seg_len2 = (seg * seg).sum(-1)  # (B, L-1)
    seg_len = seg_len2.sqrt()
    start = torch.cat([seg_len.new_zeros(seg_len.shape[0], 1), torch.cumsum(seg_len, 1)[:, :-1]], 1)
    rel = points[:, :, None, :] - a[:, None]  # (B, Q, L-1, 2)
    safe = torch.where(seg_len2 > 0, seg_len2, torch.ones_like(seg_len2))
    t = ((rel * seg[:, None]).sum(-1) / safe[:, None]).clamp(0.0, 1.0)
    t = torch.where(seg_len2[:, None] > 0, t, torch.zeros_like(t))
    closest = rel - t[..., None] * seg[:, None]
    dist2 = (closest * closest).sum(-1)
    if mask is not None:
        seg_ok = mask[:, 1:] & mask[:, :-1]
        dist2 = torch.where(seg_ok[:, None], dist2, torch.full_like(dist2, float("inf")))
    if dist2.shape[-1] == 0:
        return points.new_zeros(points.shape[:2])
    idx = dist2.argmin(-1, keepdim=True)  # first minimum
    along = torch.gather(start[:, None].expand_as(t), -1, idx) + torch.gather(t * seg_len[:, None], -1, idx)
    out = along.squeeze(-1)
    if mask is not None:
        out = torch.where(mask.sum(1, keepdim=True) >= 2, out, torch.zeros_like(out))
    return out
