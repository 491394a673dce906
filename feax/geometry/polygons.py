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
