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


def _edge_chunks(polygons: Tensor, chunk: int) -> tuple[Tensor, Tensor]:
    """Split padded rings into chunks of `chunk` edges with their bounding boxes.

    Returns:
        edges: (B, P, C, chunk, 4) edge end points (ax, ay, bx, by);
        boxes: (B, P, C, 4) chunk bounds (xmin, xmax, ymin, ymax).
    """
    B, P, V, _ = polygons.shape
    pad = (-V) % chunk
    if pad:  # more copies of the first vertex: zero-length edges that never cross a ray
        polygons = torch.cat([polygons, polygons[:, :, :1].expand(B, P, pad, 2)], 2)
    nxt = torch.roll(polygons, shifts=-1, dims=-2)
    edges = torch.cat([polygons, nxt], -1).reshape(B, P, -1, chunk, 4)
    xs = edges[..., [0, 2]].flatten(-2)
    ys = edges[..., [1, 3]].flatten(-2)
    boxes = torch.stack([xs.amin(-1), xs.amax(-1), ys.amin(-1), ys.amax(-1)], -1)
    return edges, boxes


def compact_mask(mask: Tensor) -> tuple[Tensor, Tensor]:
    """Per row, the indices of the True entries first (stable), cut to the longest row.

    Args:
        mask: (B, P) bool.

    Returns:
        idx (B, Pc) int64 and valid (B, Pc) bool, Pc = max row count (at least 0).
    """
    order = torch.argsort((~mask).to(torch.int8), dim=1, stable=True)
    n = int(mask.sum(1).max()) if mask.numel() else 0
    idx = order[:, :n]
    return idx, torch.gather(mask, 1, idx)


def points_in_polygons_sparse(
    points: Tensor, polygons: Tensor, polygon_mask: Tensor | None = None, chunk: int = 4, compact: bool = False
) -> Tensor | tuple[Tensor, Tensor]:
    """`points_in_polygons` with the same semantics, computed only where it can be true.

    A point can be strictly inside a polygon only if it is strictly inside the polygon's
    bounding box. Polygons whose box misses the box of all of a scene's points are dropped
    first; of a candidate polygon's edges only chunks whose box reaches the point's rightward
    ray (or touches the point, for the boundary test) can change the answer. The
    crossing-number and on-edge tests then run on those (point, edge chunk) pairs alone, so
    the cost follows the local geometry instead of P x V.

    Args:
        points: (B, M, 2); polygons: (B, P, V, 2) padded rings; polygon_mask: (B, P) bool.
        chunk: edges per bounding-box chunk.
        compact: return only the polygons that can contain a point, with their indices.

    Returns:
        (B, M, P) bool, strict interior; with `compact`, (B, M, Pc) bool and (B, Pc) int64
        polygon indices (-1 for padding columns, which are all False).
    """
    B, M, _ = points.shape
    P = polygons.shape[1]
    if P == 0 or M == 0:
        out = torch.zeros(B, M, P, dtype=torch.bool, device=points.device)
        return (out, torch.zeros(B, P, dtype=torch.long, device=points.device)) if compact else out
    pmin_all = polygons.amin(2)  # (B, P, 2)
    pmax_all = polygons.amax(2)
    qmin = points.amin(1)[:, None]  # (B, 1, 2)
    qmax = points.amax(1)[:, None]
    near = ((pmin_all < qmax) & (pmax_all > qmin)).all(-1)
    if polygon_mask is not None:
        near = near & polygon_mask
    pidx, pvalid = compact_mask(near)  # (B, Pc)
    Pc = pidx.shape[1]
    res = torch.zeros(B, M, Pc, dtype=torch.bool, device=points.device)

    def finish(res: Tensor):
        if compact:
            return res, torch.where(pvalid, pidx, torch.full_like(pidx, -1))
        out = torch.zeros(B, M, P, dtype=torch.bool, device=points.device)
        out.scatter_(2, pidx[:, None, :].expand(B, M, Pc), res)
        return out

    if Pc == 0:
        return finish(res)
    sub = torch.gather(polygons, 1, pidx[:, :, None, None].expand(-1, -1, polygons.shape[2], 2))
    edges, cboxes = _edge_chunks(sub, chunk)
    pmin = torch.gather(pmin_all, 1, pidx[..., None].expand(-1, -1, 2))
    pmax = torch.gather(pmax_all, 1, pidx[..., None].expand(-1, -1, 2))
    px, py = points[..., 0, None], points[..., 1, None]  # (B, M, 1)
    cand = (px > pmin[:, None, :, 0]) & (px < pmax[:, None, :, 0]) & (py > pmin[:, None, :, 1]) & (py < pmax[:, None, :, 1])
    cand = cand & pvalid[:, None, :]
    b, m, p = torch.nonzero(cand, as_tuple=True)
    if b.numel() == 0:
        return finish(res)
    qx, qy = points[b, m, 0], points[b, m, 1]  # (n,)
    cb = cboxes[b, p]  # (n, C, 4)
    hit = (cb[..., 3] >= qy[:, None]) & (cb[..., 2] <= qy[:, None]) & (cb[..., 1] >= qx[:, None])
    pair, ci = torch.nonzero(hit, as_tuple=True)
    e = edges[b[pair], p[pair], ci]  # (k, chunk, 4)
    ax, ay, bx, by = e.unbind(-1)
    x, y = qx[pair, None], qy[pair, None]
    straddle = (ay > y) != (by > y)
    dy = by - ay
    safe_dy = torch.where(dy == 0, torch.ones_like(dy), dy)
    x_cross = ax + (y - ay) * (bx - ax) / safe_dy
    crossings = (straddle & (x < x_cross)).sum(-1)
    cross = (bx - ax) * (y - ay) - (by - ay) * (x - ax)
    within = (x >= torch.minimum(ax, bx)) & (x <= torch.maximum(ax, bx)) & (y >= torch.minimum(ay, by)) & (y <= torch.maximum(ay, by))
    on_edge = ((cross == 0) & within).any(-1)
    n = b.numel()
    count = torch.zeros(n, dtype=torch.long, device=points.device).index_add_(0, pair, crossings)
    boundary = torch.zeros(n, dtype=torch.long, device=points.device).index_add_(0, pair, on_edge.long())
    res[b, m, p] = (count % 2 == 1) & (boundary == 0)
    return finish(res)
