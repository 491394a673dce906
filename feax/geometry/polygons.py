"""Polygons: strict point-in-polygon (shapely `contains` semantics) on padded, batched rings."""

from __future__ import annotations

from typing import Literal, overload

import torch
from torch import Tensor

from feax.geometry.polygon_grid import GRID_MARGIN, _rows, build_grid  # noqa: F401  (GRID_MARGIN: documented here)

_DENSE_LIMIT = 200_000  # M * P * V above which the bounding-box-pruned version is used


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
    if points.shape[1] * polygons.shape[1] * polygons.shape[2] > _DENSE_LIMIT:
        return points_in_polygons_sparse(points, polygons, polygon_mask)  # same answer, local cost
    return points_in_polygons_dense(points, polygons, polygon_mask)


def points_in_polygons_dense(points: Tensor, polygons: Tensor, polygon_mask: Tensor | None = None) -> Tensor:
    """`points_in_polygons` evaluated on every (point, polygon, edge): (B, M, P) bool."""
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
    within = (
        (px >= torch.minimum(ax, bx))
        & (px <= torch.maximum(ax, bx))
        & (py >= torch.minimum(ay, by))
        & (py <= torch.maximum(ay, by))
    )
    on_edge = ((cross == 0) & within).any(-1)
    inside = inside & ~on_edge
    if polygon_mask is not None:
        inside = inside & polygon_mask[:, None, :]
    return inside


def _edge_chunks(polygons: Tensor, chunk: int) -> tuple[Tensor, Tensor]:
    """Split padded rings into chunks of `chunk` edges with their bounding boxes.

    Returns:
        edges: (B, P, C, chunk, 4) edge end points (ax, ay, bx, by);
        boxes: (B, P, C, 4) chunk bounds (xmin, xmax, ymin, ymax).
    """
    B, P, V, _ = polygons.shape
    pad = (-V) % chunk
    if pad and V:  # more copies of the first vertex: zero-length edges that never cross a ray
        polygons = torch.cat([polygons, polygons[:, :, :1].expand(B, P, pad, 2)], 2)
    nxt = torch.roll(polygons, shifts=-1, dims=-2)
    # the chunk count is explicit: with no polygon (P = 0, e.g. none near the query region) a
    # -1 in the reshape would be ambiguous
    edges = torch.cat([polygons, nxt], -1).reshape(B, P, polygons.shape[2] // chunk, chunk, 4)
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


@overload
def points_in_polygons_sparse(
    points: Tensor,
    polygons: Tensor,
    polygon_mask: Tensor | None = None,
    chunk: int = 4,
    compact: Literal[False] = False,
) -> Tensor: ...


@overload
def points_in_polygons_sparse(
    points: Tensor, polygons: Tensor, polygon_mask: Tensor | None = None, chunk: int = 4, *, compact: Literal[True]
) -> tuple[Tensor, Tensor]: ...


def points_in_polygons_sparse(
    points: Tensor, polygons: Tensor, polygon_mask: Tensor | None = None, chunk: int = 4, compact: bool = False
) -> Tensor | tuple[Tensor, Tensor]:
    """`points_in_polygons` with the same semantics, computed only where it can be true.

    A point can be strictly inside a polygon only if it is strictly inside the polygon's
    bounding box; of that polygon's edges only chunks whose box reaches the point's rightward
    ray (or holds the point, for the boundary test) can change the answer. The crossing-number
    and on-edge tests run on those (point, edge chunk) pairs alone (`PolygonIndex`), so the
    cost follows the local geometry instead of P x V.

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
        return (out, torch.zeros(B, 0, dtype=torch.long, device=points.device)) if compact else out
    res, cols = PolygonIndex(polygons, chunk=chunk).contains(points, polygon_mask)
    if compact:
        return res, cols
    out = torch.zeros(B, M, P + 1, dtype=torch.bool, device=points.device)
    out.scatter_(2, torch.where(cols >= 0, cols, P)[:, None, :].expand(B, M, -1), res)
    return out[..., :P]


class PolygonIndex:
    """Padded polygon rings prepared once for many strict point-in-polygon queries.

    Holds each ring's bounding box and its edges in chunks of `chunk` consecutive edges with
    their bounding boxes, flattened so that a query gathers only the chunks that exist (a
    ring of n vertices has ceil(n / chunk) of them, whatever the padding). With `region`,
    only the polygons whose box meets the scene's region are kept (queries outside the region
    are not allowed then).

    Args:
        polygons: (B, P, V, 2) rings padded by repeating their first vertex.
        num_vertices: (B, P) vertex counts (0 for padding polygons); None: all V.
        region: optional ((B, 2) lower, (B, 2) upper) corner of a box holding every later
            query point.
        chunk: edges per chunk.
        bands: horizontal bands per polygon; a query at height y visits only the chunks whose
            y-range meets y's band (the rightward ray can only cross those).
        convex_max: convex rings with at most this many vertices use the direct test
            (strictly left of every edge), which needs no boundary pass.
        grid_cell: with `region`, the side (m) of the cells of a per-scene grid over the region
            that decides most (point, polygon) pairs without the exact test (0: no grid); the
            cells grow where the region would need more than `grid_max` per axis.
        grid_max: most cells per axis and scene.

    The grid (`_build_grid`) stores for every (cell, polygon) whether the closed cell, grown
    by `GRID_MARGIN`, meets an edge of the polygon ("boundary") and otherwise whether it lies
    inside (the crossing parity at the cell centre, from a scanline per cell row). A point in
    a cell that meets no edge is at least `GRID_MARGIN` from every edge, so its strict
    crossing-number test has a single answer, the cell's: only pairs in boundary cells run the
    exact test, and every result is the one the exact test gives.
    """

    def __init__(
        self,
        polygons: Tensor,
        num_vertices: Tensor | None = None,
        region: tuple[Tensor, Tensor] | None = None,
        chunk: int = 4,
        bands: int = 8,
        convex_max: int = 12,
        grid_cell: float = 1.0,
        grid_max: int = 256,
    ) -> None:
        B, P, V, _ = polygons.shape
        self.P = P
        self.chunk = chunk
        nv = (
            torch.full((B, P), V, dtype=torch.long, device=polygons.device)
            if num_vertices is None
            else num_vertices.long()
        )
        pmin, pmax = polygons.amin(2), polygons.amax(2)  # (B, P, 2)
        if region is not None:
            keep = ((pmin <= region[1][:, None]) & (pmax >= region[0][:, None])).all(-1) & (nv > 0)
            self.cols, valid = compact_mask(keep)  # (B, Pk) original polygon index per column
            polygons = torch.gather(polygons, 1, self.cols[:, :, None, None].expand(-1, -1, V, 2))
            pmin = torch.gather(pmin, 1, self.cols[..., None].expand(-1, -1, 2))
            pmax = torch.gather(pmax, 1, self.cols[..., None].expand(-1, -1, 2))
            nv = torch.where(valid, torch.gather(nv, 1, self.cols), torch.zeros_like(self.cols))
        else:
            self.cols = torch.arange(P, device=polygons.device).expand(B, P)
        self.shape: tuple[int, int] = (int(self.cols.shape[0]), int(self.cols.shape[1]))
        self.pmin, self.pmax = pmin, pmax
        edges, boxes = _edge_chunks(polygons, chunk)  # (B, Pk, C, chunk, 4), (B, Pk, C, 4)
        self.C = edges.shape[2]
        self.edges = edges.reshape(-1, chunk, 4)
        self.boxes = boxes.reshape(-1, 4)
        self.nchunks = torch.clamp((nv + chunk - 1) // chunk, min=0, max=self.C)  # (B, Pk)
        # band membership: chunk c belongs to the bands its [ymin, ymax] meets; floor((y - y0) / h)
        # is monotone in y, so a chunk holding y is always in y's band
        self.bands = bands
        self.y0 = pmin[..., 1]
        h = (pmax[..., 1] - pmin[..., 1]) / bands
        self.h = torch.where(h > 0, h, torch.ones_like(h))
        lo = self._band(boxes[..., 2], self.y0[..., None], self.h[..., None])  # (B, Pk, C)
        hi = self._band(boxes[..., 3], self.y0[..., None], self.h[..., None])
        j = torch.arange(bands, device=polygons.device)[:, None]
        real = torch.arange(self.C, device=polygons.device) < self.nchunks[..., None]  # (B, Pk, C)
        member = (lo[..., None, :] <= j) & (hi[..., None, :] >= j) & real[..., None, :]  # (B, Pk, NB, C)
        self.band_count = member.sum(-1).flatten()  # (B * Pk * NB,)
        self.band_chunks = torch.argsort((~member).to(torch.int8), dim=-1, stable=True).flatten(
            0, 2
        )  # member chunks first
        # convex rings of at most `convex_max` vertices take a direct test: strictly inside iff
        # strictly left of every (oriented) edge; zero-length edges (padding, repeats) are skipped
        Vk = polygons.shape[2]
        nxt = torch.roll(polygons, shifts=-1, dims=-2)
        e = nxt - polygons  # (B, Pk, V, 2)
        vid = torch.arange(Vk, device=polygons.device)
        real_e = vid < nv[..., None]
        # the turn from every real edge to the next real edge of non-zero length, cyclically:
        # after the last real edge comes edge 0 (not the padding), repeats are stepped over
        solid = real_e & (e != 0).any(-1)
        big = torch.full_like(vid, Vk).expand(solid.shape)
        cand = torch.where(solid, vid.expand(solid.shape), big)
        later = torch.flip(torch.cummin(torch.flip(cand, [-1]), -1).values, [-1])  # min index >= i
        later = torch.cat([later[..., 1:], big[..., :1]], -1)  # min index > i
        nxt_i = torch.where(later < Vk, later, cand.amin(-1, keepdim=True)).clamp(max=Vk - 1)
        e_next = torch.gather(e, -2, nxt_i[..., None].expand(*nxt_i.shape, 2))
        turn = e[..., 0] * e_next[..., 1] - e[..., 1] * e_next[..., 0]
        turn = torch.where(solid, turn, torch.zeros_like(turn))
        area2 = (polygons[..., 0] * nxt[..., 1] - nxt[..., 0] * polygons[..., 1]).sum(-1)  # twice the signed area
        orient = torch.sign(area2)  # +1 counter-clockwise
        self.convex = (
            (turn * orient[..., None] >= 0).all(-1) & (orient != 0) & (nv >= 3) & (nv <= convex_max)
        ).flatten()
        vc = int(nv.flatten()[self.convex].max()) if bool(self.convex.any()) else 0
        self.VC = vc
        if vc:
            ce = torch.cat([polygons[:, :, :vc], nxt[:, :, :vc]], -1)  # (B, Pk, vc, 4); edges past nv are zero-length
            self.convex_edges = ce.reshape(-1, vc, 4)
            self.orient = orient.flatten()
        self.grid: tuple | None = None
        if region is not None and grid_cell > 0 and self.shape[1] > 0:
            self._build_grid(region, nv, grid_cell, grid_max)

    def _build_grid(self, region: tuple[Tensor, Tensor], nv: Tensor, cell: float, max_cells: int) -> None:
        """Per scene, the cell status of every kept polygon (see the class doc; `build_grid`)."""
        self.grid = build_grid(self.edges, self.pmin, self.pmax, self.shape, region, nv, cell, max_cells)

    def _grid_cells(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """(B, M, 2) points -> (B * M,) flat cell index and (B * M,) bool "inside the grid"."""
        assert self.grid is not None
        counts, start, e_poly, e_status, x0, y0, h, n_xy, Gx, Gy = self.grid
        B, M, _ = points.shape
        ci = torch.floor((points[..., 0] - x0[:, None]) / h[:, None])
        cj = torch.floor((points[..., 1] - y0[:, None]) / h[:, None])
        ok = (ci >= 0) & (cj >= 0) & (ci < n_xy[:, None, 0]) & (cj < n_xy[:, None, 1])
        cell = (torch.arange(B, device=points.device)[:, None] * Gy + cj.clamp(0, Gy - 1).long()) * Gx + ci.clamp(
            0, Gx - 1
        ).long()
        return cell.flatten(), ok.flatten()

    def _grid_status(self, points: Tensor) -> Tensor:
        """(B, M, 2) points -> (B, M, Pk) int8 status (0 outside, 1 inside, 2 run the exact test)."""
        assert self.grid is not None
        counts, start, e_poly, e_status = self.grid[:4]
        B, M, _ = points.shape
        cell, ok = self._grid_cells(points)
        out = torch.zeros(B * M, self.shape[1], dtype=torch.int8, device=points.device)
        n = counts.index_select(0, cell)
        pt = torch.repeat_interleave(torch.arange(B * M, device=points.device), n)
        e = (
            start.index_select(0, cell).index_select(0, pt)
            + torch.arange(pt.numel(), device=points.device)
            - (torch.cumsum(n, 0) - n).index_select(0, pt)
        )
        out[pt, e_poly.index_select(0, e)] = e_status.index_select(0, e)
        out[~ok] = 2
        return out.view(B, M, -1)

    def _band(self, y: Tensor, y0: Tensor, h: Tensor) -> Tensor:
        return torch.clamp(torch.floor((y - y0) / h), 0, self.bands - 1).long()

    def contains(self, points: Tensor, mask: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Strict interior test of every point against the masked polygons.

        Args:
            points: (B, M, 2); mask: (B, P) bool over the original polygons (None: all).

        Returns:
            (B, M, Pc) bool for the polygons that can contain a point and their (B, Pc)
            original indices (-1 for padding columns).
        """
        B, P = self.shape
        M = points.shape[1]
        dev = points.device
        qmin = points.amin(1)[:, None]  # (B, 1, 2)
        qmax = points.amax(1)[:, None]
        near = ((self.pmin < qmax) & (self.pmax > qmin)).all(-1) & (self.nchunks > 0)
        if mask is not None:
            near = near & torch.gather(mask, 1, self.cols)
        pidx, pvalid = compact_mask(near)
        Pc = pidx.shape[1]
        res = torch.zeros(B, M, Pc, dtype=torch.bool, device=dev)
        cols = torch.where(pvalid, torch.gather(self.cols, 1, pidx), torch.full_like(pidx, -1))
        if Pc == 0 or M == 0:
            return res, cols
        pmin = torch.gather(self.pmin, 1, pidx[..., None].expand(-1, -1, 2))
        pmax = torch.gather(self.pmax, 1, pidx[..., None].expand(-1, -1, 2))
        if self.grid is not None and bool(self._grid_cells(points)[1].all()):
            # the grid decides every pair whose cell meets no edge (its stored entries are the
            # cells' polygons that are not "outside"); the boundary pairs go on below
            counts, start, e_poly, e_status = self.grid[:4]
            cell, _ = self._grid_cells(points)
            n = counts.index_select(0, cell)
            pt = torch.repeat_interleave(torch.arange(B * M, device=dev), n)
            e = (
                start.index_select(0, cell).index_select(0, pt)
                + torch.arange(pt.numel(), device=dev)
                - (torch.cumsum(n, 0) - n).index_select(0, pt)
            )
            b_of = torch.div(pt, M, rounding_mode="floor")
            colmap = torch.full((B, P + 1), -1, dtype=torch.long, device=dev)
            colmap.scatter_(1, torch.where(pvalid, pidx, P), torch.arange(Pc, device=dev).expand(B, Pc).contiguous())
            c = colmap[:, :P].reshape(-1).index_select(0, b_of * P + e_poly.index_select(0, e))
            st = e_status.index_select(0, e)
            # polygons outside `near` (or masked out) contain none of these points; the
            # statuses: 1 inside, 2 run the exact test
            flat_all = pt * Pc + c
            res.view(-1)[flat_all[(st == 1) & (c >= 0)]] = True
            flat = flat_all[(st == 2) & (c >= 0)]
            if flat.numel() == 0:
                return res, cols
            bm = torch.div(flat, Pc, rounding_mode="floor")
            p = flat - bm * Pc
            q = points.reshape(-1, 2).index_select(0, bm)
            pi = torch.div(bm, M, rounding_mode="floor") * Pc + p
            lo = pmin.reshape(-1, 2).index_select(0, pi)
            hi = pmax.reshape(-1, 2).index_select(0, pi)
            inbox = (q > lo).all(-1) & (q < hi).all(-1)  # strictly inside the box, else outside
            flat = flat[inbox]
        else:
            px, py = points[..., 0, None], points[..., 1, None]
            cand = (
                (px > pmin[:, None, :, 0])
                & (px < pmax[:, None, :, 0])
                & (py > pmin[:, None, :, 1])
                & (py < pmax[:, None, :, 1])
            )
            cand = cand & pvalid[:, None, :]
            flat = torch.nonzero(cand.flatten()).squeeze(1)  # flat (b, m, p) index, 1-D gathers are fastest
        if flat.numel() == 0:
            return res, cols
        bm = torch.div(flat, Pc, rounding_mode="floor")
        p = flat - bm * Pc
        b = torch.div(bm, M, rounding_mode="floor")
        poly = b * P + pidx.flatten().index_select(0, b * Pc + p)  # flat polygon index
        q = points.reshape(-1, 2).index_select(0, bm)
        if self.VC:
            conv = self.convex.index_select(0, poly)
            ci = torch.nonzero(conv).squeeze(1)
            if ci.numel():
                ax, ay, bx, by = _rows(self.convex_edges, poly.index_select(0, ci)).unbind(-1)  # (nc, VC)
                qc = q.index_select(0, ci)
                x, y = qc[:, 0, None], qc[:, 1, None]
                cross = (bx - ax) * (y - ay) - (by - ay) * (x - ax)
                o = self.orient.index_select(0, poly.index_select(0, ci))[:, None]
                degenerate = (ax == bx) & (ay == by)
                res.view(-1)[flat.index_select(0, ci)] = ((cross * o > 0) | degenerate).all(-1)
            gi = torch.nonzero(~conv).squeeze(1)
            if gi.numel() == 0:
                return res, cols
            flat, poly, q = flat.index_select(0, gi), poly.index_select(0, gi), q.index_select(0, gi)
        qx, qy = q[:, 0], q[:, 1]
        # expand each (point, polygon) pair into the chunks of the point's band; keep those whose
        # box reaches the rightward ray from the point
        band = self._band(qy, self.y0.flatten().index_select(0, poly), self.h.flatten().index_select(0, poly))
        pb = poly * self.bands + band
        counts = self.band_count.index_select(0, pb)
        pair = torch.repeat_interleave(torch.arange(flat.numel(), device=dev), counts)
        first = torch.cumsum(counts, 0) - counts
        slot = torch.arange(pair.numel(), device=dev) - first.index_select(0, pair)
        local = self.band_chunks.flatten().index_select(0, pb.index_select(0, pair) * self.C + slot)
        flat_chunk = poly.index_select(0, pair) * self.C + local
        cb = self.boxes.index_select(0, flat_chunk)  # (k, 4) xmin, xmax, ymin, ymax
        x, y = qx.index_select(0, pair), qy.index_select(0, pair)
        keep = torch.nonzero((cb[:, 3] >= y) & (cb[:, 2] <= y) & (cb[:, 1] >= x)).squeeze(1)
        # only chunks whose box holds the point can hold it on an edge
        near_point = cb[:, 0].index_select(0, keep) <= x.index_select(0, keep)
        pair, flat_chunk = pair.index_select(0, keep), flat_chunk.index_select(0, keep)
        x, y = x.index_select(0, keep)[:, None], y.index_select(0, keep)[:, None]
        edges = _rows(self.edges, flat_chunk)  # (k, chunk, 4)
        ax, ay, bx, by = edges.unbind(-1)  # (k, chunk)
        straddle = (ay > y) != (by > y)
        dy = by - ay
        safe_dy = torch.where(dy == 0, torch.ones_like(dy), dy)
        x_cross = ax + (y - ay) * (bx - ax) / safe_dy
        crossings = (straddle & (x < x_cross)).sum(-1)
        n = flat.numel()
        count = torch.zeros(n, dtype=torch.long, device=dev).index_add_(0, pair, crossings)
        inside = count % 2 == 1
        sel = torch.nonzero(near_point).squeeze(1)
        if sel.numel():
            ax, ay, bx, by = _rows(edges, sel).unbind(-1)
            xs, ys = x.index_select(0, sel), y.index_select(0, sel)
            cross = (bx - ax) * (ys - ay) - (by - ay) * (xs - ax)
            within = (
                (xs >= torch.minimum(ax, bx))
                & (xs <= torch.maximum(ax, bx))
                & (ys >= torch.minimum(ay, by))
                & (ys <= torch.maximum(ay, by))
            )
            on_edge = ((cross == 0) & within).any(-1)
            boundary = torch.zeros(n, dtype=torch.long, device=dev).index_add_(
                0, pair.index_select(0, sel), on_edge.long()
            )
            inside = inside & (boundary == 0)
        res.view(-1)[flat] = inside
        return res, cols
