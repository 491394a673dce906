"""PDM-Closed batched geometry (torch): interpolation and projection on paths, corridor hits, box distances."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from feax.geometry.se2 import boxes_overlap
from feax.scoring.pdm_closed.constants import (
    HW,
    MIN_PROGRESS,
)


# --------------------------------------------------------------------------------------------
# Batched geometry (torch)
# --------------------------------------------------------------------------------------------
def _pad(
    arrays: Sequence[np.ndarray], shape_tail: tuple, fill: float = 0.0, dtype=np.float64, edge: bool = False
) -> np.ndarray:
    n = max([a.shape[0] for a in arrays] + [1])
    out = np.full((len(arrays), n) + shape_tail, fill, dtype)
    for i, a in enumerate(arrays):
        out[i, : len(a)] = a
        if edge and 0 < len(a) < n:
            out[i, len(a) :] = a[-1]
    return out


def _point_box_distance(
    px: Tensor, py: Tensor, cx: Tensor, cy: Tensor, c: Tensor, s: Tensor, hl: Tensor, hw: Tensor
) -> Tensor:
    """Distance from points to closed oriented boxes (0 inside), broadcast."""
    dx, dy = px - cx, py - cy
    u = (dx * c + dy * s).abs() - hl
    v = (-dx * s + dy * c).abs() - hw
    return torch.hypot(u.clamp(min=0), v.clamp(min=0))


def _box_corners(cx: Tensor, cy: Tensor, c: Tensor, s: Tensor, hl, hw) -> tuple[Tensor, Tensor]:
    """(...) boxes -> (..., 4) corner x and y."""
    fx, fy, lx, ly = hl * c, hl * s, -hw * s, hw * c
    xs = torch.stack([cx + fx + lx, cx - fx + lx, cx - fx - lx, cx + fx - lx], -1)
    ys = torch.stack([cy + fy + ly, cy - fy + ly, cy - fy - ly, cy + fy - ly], -1)
    return xs, ys


def _box_box_distance(e: tuple, o: tuple) -> Tensor:
    """Distance between closed oriented boxes (0 when they overlap), broadcast.

    Each box is (cx, cy, cos, sin, half_length, half_width, heading); for disjoint convex
    polygons the closest pair always involves a vertex of one of them.
    """
    ecx, ecy, ec, es, ehl, ehw, eh = e
    ocx, ocy, oc, os_, ohl, ohw, oh = o
    exs, eys = _box_corners(ecx, ecy, ec, es, ehl, ehw)
    oxs, oys = _box_corners(ocx, ocy, oc, os_, ohl, ohw)
    d1 = _point_box_distance(
        exs, eys, ocx[..., None], ocy[..., None], oc[..., None], os_[..., None], ohl[..., None], ohw[..., None]
    ).amin(-1)
    d2 = _point_box_distance(
        oxs, oys, ecx[..., None], ecy[..., None], ec[..., None], es[..., None], ehl[..., None], ehw[..., None]
    ).amin(-1)
    overlap = boxes_overlap(torch.stack([ecx, ecy], -1), eh, ehl, ehw, torch.stack([ocx, ocy], -1), oh, ohl, ohw)
    return torch.where(overlap, torch.zeros_like(d1), torch.minimum(d1, d2))


def _point_segment_distance(px: Tensor, py: Tensor, ax: Tensor, ay: Tensor, bx: Tensor, by: Tensor) -> Tensor:
    dx, dy = bx - ax, by - ay
    l2 = dx * dx + dy * dy
    t = ((px - ax) * dx + (py - ay) * dy) / torch.where(l2 > 0, l2, torch.ones_like(l2))
    t = t.clamp(0.0, 1.0)
    return torch.hypot(px - ax - t * dx, py - ay - t * dy)


def _segment_box(
    ax: Tensor, ay: Tensor, bx: Tensor, by: Tensor, cx: Tensor, cy: Tensor, c: Tensor, s: Tensor, hl: Tensor, hw: Tensor
) -> Tensor:
    """Distance from closed segments to closed oriented boxes (0 when they intersect)."""
    mx, my = 0.5 * (ax + bx) - cx, 0.5 * (ay + by) - cy
    hx, hy = 0.5 * (bx - ax), 0.5 * (by - ay)
    hit = (mx * c + my * s).abs() <= (hx * c + hy * s).abs() + hl
    hit = hit & ((-mx * s + my * c).abs() <= (-hx * s + hy * c).abs() + hw)
    r = hl * (c * -hy + s * hx).abs() + hw * (-s * -hy + c * hx).abs()
    hit = hit & ((mx * -hy + my * hx).abs() <= r)
    xs, ys = _box_corners(cx, cy, c, s, hl, hw)
    d = _point_segment_distance(xs, ys, ax[..., None], ay[..., None], bx[..., None], by[..., None]).amin(-1)
    d = torch.minimum(d, _point_box_distance(ax, ay, cx, cy, c, s, hl, hw))
    d = torch.minimum(d, _point_box_distance(bx, by, cx, cy, c, s, hl, hw))
    return torch.where(hit, torch.zeros_like(d), d)


def _interp(progress: Tensor, states: Tensor, n: Tensor, q: Tensor) -> Tensor:
    """``PDMPath.interpolate`` on padded paths.

    Args:
        progress: (R, C) cumulative arc length (padding repeats the last value); states:
            (R, C, 3); n: (R,) vertex counts; q: (R, K) progress values (unclipped).

    Returns:
        (R, K, 3) poses, heading normalised to [-pi, pi], NaN entries 0.
    """
    length = progress.gather(1, (n - 1)[:, None])
    qc = torch.minimum(torch.clamp(q, min=MIN_PROGRESS), length)  # np.clip(q, 1e-5, length)
    qc = torch.where(torch.isnan(q), q, qc)
    i = torch.searchsorted(progress, torch.nan_to_num(qc, nan=0.0).contiguous())
    i = torch.minimum(torch.clamp(i, min=1), (n - 1)[:, None])
    lo, hi = i - 1, i
    s_lo, s_hi = progress.gather(1, lo), progress.gather(1, hi)
    y_lo = states.gather(1, lo[..., None].expand(-1, -1, 3))
    y_hi = states.gather(1, hi[..., None].expand(-1, -1, 3))
    y = (y_hi - y_lo) / (s_hi - s_lo)[..., None] * (qc - s_lo)[..., None] + y_lo
    y = torch.cat([y[..., :2], torch.atan2(torch.sin(y[..., 2:]), torch.cos(y[..., 2:]))], -1)
    return torch.nan_to_num(y, nan=0.0)


def _project(xy: Tensor, progress: Tensor, n: Tensor, pts: Tensor) -> Tensor:
    """GEOS ``LineString.project`` of (R, K, 2) points onto padded polylines (R, C, 2) -> (R, K)."""
    ax, ay = xy[:, :-1, 0], xy[:, :-1, 1]
    dx, dy = xy[:, 1:, 0] - ax, xy[:, 1:, 1] - ay
    l2 = dx * dx + dy * dy  # (R, C-1)
    rx, ry = pts[..., 0, None] - ax[:, None], pts[..., 1, None] - ay[:, None]  # (R, K, C-1)
    t = (rx * dx[:, None] + ry * dy[:, None]) / torch.where(l2 > 0, l2, torch.ones_like(l2))[:, None]
    t = torch.where(l2[:, None] > 0, t.clamp(0.0, 1.0), torch.zeros_like(t))
    ex, ey = rx - t * dx[:, None], ry - t * dy[:, None]
    dist = ex * ex + ey * ey
    valid = torch.arange(ax.shape[1], device=xy.device)[None] < (n - 1)[:, None]
    dist = torch.where(valid[:, None], dist, torch.full_like(dist, float("inf")))
    j = dist.argmin(-1)  # first segment on ties
    s_lo, s_hi = progress.gather(1, j), progress.gather(1, j + 1)
    return s_lo + t.gather(2, j[..., None]).squeeze(-1) * (s_hi - s_lo)


def _project_near(
    xy: Tensor, progress: Tensor, n: Tensor, rows: Tensor, pts: Tensor, bound: Tensor, chunk: int = 16
) -> Tensor:
    """`_project` of points known to lie within `bound` of their polyline, evaluating only the
    segments that can be that close.

    Segments are grouped in chunks of `chunk` with bounding boxes; a chunk farther than
    `bound` from the point holds no segment as close as the nearest one, so the minimum (and
    the first segment attaining it) is found among the others, with `_project`'s formulas.

    Args:
        xy: (R, C, 2) polylines (padding repeats the last vertex), progress: (R, C), n: (R,);
        rows: (H,) polyline of each point, pts: (H, 2), bound: (H,) m.

    Returns:
        (H,) arc length.
    """
    R, C, _ = xy.shape
    S = C - 1
    pad = (-S) % chunk
    a = torch.cat([xy[:, :-1], xy[:, -1:].expand(R, pad, 2)], 1)
    b = torch.cat([xy[:, 1:], xy[:, -1:].expand(R, pad, 2)], 1)
    NC = (S + pad) // chunk
    ends = torch.cat([a, b], -1).reshape(R, NC, chunk, 4)
    lo_x = torch.minimum(ends[..., 0], ends[..., 2]).amin(-1)
    hi_x = torch.maximum(ends[..., 0], ends[..., 2]).amax(-1)
    lo_y = torch.minimum(ends[..., 1], ends[..., 3]).amin(-1)
    hi_y = torch.maximum(ends[..., 1], ends[..., 3]).amax(-1)
    px, py = pts[:, 0, None], pts[:, 1, None]
    gx = torch.clamp(torch.maximum(lo_x[rows] - px, px - hi_x[rows]), min=0)
    gy = torch.clamp(torch.maximum(lo_y[rows] - py, py - hi_y[rows]), min=0)
    near = gx * gx + gy * gy <= (bound * bound)[:, None]  # (H, NC)
    qi, ci = torch.nonzero(near, as_tuple=True)
    qi = qi.repeat_interleave(chunk)
    si = (ci[:, None] * chunk + torch.arange(chunk, device=xy.device)).flatten()
    keep = si < (n[rows[qi]] - 1)
    qi, si = qi[keep], si[keep]
    r = rows[qi]
    ax, ay = a[r, si, 0], a[r, si, 1]
    dx, dy = b[r, si, 0] - ax, b[r, si, 1] - ay
    l2 = dx * dx + dy * dy
    rx, ry = pts[qi, 0] - ax, pts[qi, 1] - ay
    t = (rx * dx + ry * dy) / torch.where(l2 > 0, l2, torch.ones_like(l2))
    t = torch.where(l2 > 0, t.clamp(0.0, 1.0), torch.zeros_like(t))
    ex, ey = rx - t * dx, ry - t * dy
    dist = ex * ex + ey * ey
    H = pts.shape[0]
    best = torch.full((H,), float("inf"), dtype=dist.dtype, device=xy.device).scatter_reduce(0, qi, dist, reduce="amin")
    first = torch.full((H,), S + chunk, dtype=torch.long, device=xy.device)
    first = first.scatter_reduce(0, qi[dist == best[qi]], si[dist == best[qi]], reduce="amin")
    if bool((first >= S + chunk).any()):  # no segment within the bound: fall back to all of them
        miss = torch.nonzero(first >= S + chunk).squeeze(1)
        out = torch.empty(H, dtype=xy.dtype, device=xy.device)
        out[miss] = _project(xy[rows[miss]], progress[rows[miss]], n[rows[miss]], pts[miss, None]).squeeze(1)
        ok = torch.nonzero(first < S + chunk).squeeze(1)
        if ok.numel():
            out[ok] = _project_near(xy, progress, n, rows[ok], pts[ok], bound[ok], chunk)
        return out
    # t of the chosen segment, recomputed with the same formulas
    r = rows
    ax, ay = a[r, first, 0], a[r, first, 1]
    dx, dy = b[r, first, 0] - ax, b[r, first, 1] - ay
    l2 = dx * dx + dy * dy
    t = ((pts[:, 0] - ax) * dx + (pts[:, 1] - ay) * dy) / torch.where(l2 > 0, l2, torch.ones_like(l2))
    t = torch.where(l2 > 0, t.clamp(0.0, 1.0), torch.zeros_like(t))
    s_lo, s_hi = progress[r, first], progress[r, first + 1]
    return s_lo + t * (s_hi - s_lo)


def _corridor_hits(
    corr: Tensor, corr_n: Tensor, rows: Tensor, obj: tuple, radius: float = HW, chunk: int = 8
) -> Tensor:
    """Which object boxes intersect their row's driving corridor (buffered polyline, round
    joins, square caps; a single point is buffered to an axis-aligned square, as GEOS does).

    Args:
        corr: (R, K, 2) corridor polyline vertices (padded by repeating the last), corr_n: (R,)
            vertex counts (1: a point).
        rows: (E,) corridor row of each query; obj: its box (cx, cy, cos, sin, hl, hw, heading),
            each (E,).
        chunk: segments per bounding box of the coarse test.

    Returns:
        (E,) bool.
    """
    cx, cy, c, s, hl, hw, _ = obj
    R, K, _ = corr.shape
    E = rows.numel()
    dev = corr.device
    out = torch.zeros(E, dtype=torch.bool, device=dev)
    if E == 0:
        return out
    rad = torch.hypot(hl, hw)  # circumradius: the coarse tests use the object's bounding circle
    # coarse 1: the corridor's bounding box
    valid_v = torch.arange(K, device=dev)[None] < corr_n[:, None]
    big = torch.full_like(corr[..., 0], float("inf"))
    lo = torch.stack([torch.where(valid_v, corr[..., i], big).amin(1) for i in (0, 1)], -1) - 2 * radius
    hi = torch.stack([torch.where(valid_v, corr[..., i], -big).amax(1) for i in (0, 1)], -1) + 2 * radius
    near = (cx + rad >= lo[rows, 0]) & (cx - rad <= hi[rows, 0]) & (cy + rad >= lo[rows, 1]) & (cy - rad <= hi[rows, 1])
    e = torch.nonzero(near).squeeze(1)
    if e.numel() == 0:
        return out
    r_e = rows[e]
    o = tuple(v[e] for v in obj)
    ocx, ocy, oc, os_, ohl, ohw, oh = o
    ocxy = torch.stack([ocx, ocy], -1)
    orad = rad[e]
    n_e = corr_n[r_e]
    inside = torch.zeros(e.numel(), dtype=torch.bool, device=dev)
    if K > 1:
        # coarse 2: bounding boxes of `chunk` consecutive segments, grown by the radius
        S = K - 1
        pad = (-S) % chunk
        a_all = torch.cat([corr[:, :-1], corr[:, -1:].expand(R, pad, 2)], 1)
        b_all = torch.cat([corr[:, 1:], corr[:, -1:].expand(R, pad, 2)], 1)
        C = (S + pad) // chunk
        ends = torch.cat([a_all, b_all], -1).reshape(R, C, chunk, 4)
        clo_x = torch.minimum(ends[..., 0], ends[..., 2]).amin(-1) - radius
        chi_x = torch.maximum(ends[..., 0], ends[..., 2]).amax(-1) + radius
        clo_y = torch.minimum(ends[..., 1], ends[..., 3]).amin(-1) - radius
        chi_y = torch.maximum(ends[..., 1], ends[..., 3]).amax(-1) + radius
        hit_c = (ocx[:, None] + orad[:, None] >= clo_x[r_e]) & (ocx[:, None] - orad[:, None] <= chi_x[r_e])
        hit_c = hit_c & (ocy[:, None] + orad[:, None] >= clo_y[r_e]) & (ocy[:, None] - orad[:, None] <= chi_y[r_e])
        qi, ci = torch.nonzero(hit_c, as_tuple=True)
        if qi.numel():
            qi = qi.repeat_interleave(chunk)
            si = (ci[:, None] * chunk + torch.arange(chunk, device=dev)).flatten()
            real = si < (n_e[qi] - 1)
            qi, si = qi[real], si[real]
            ra = r_e[qi]
            a, b = a_all[ra, si], b_all[ra, si]
            # the segment's distance to the box centre decides most pairs: beyond the radius
            # plus the box's circumradius it misses, within the radius plus the box's inner
            # radius it meets (margins of 1e-6 m, far above rounding); the exact segment-box
            # distance for the others
            dc = _point_segment_distance(ocx[qi], ocy[qi], a[:, 0], a[:, 1], b[:, 0], b[:, 1])
            meets = dc < radius + torch.minimum(ohl, ohw)[qi] - 1e-6
            unsure = torch.nonzero(~meets & (dc <= radius + orad[qi] + 1e-6)).squeeze(1)
            if unsure.numel():
                u, au, bu = qi[unsure], a[unsure], b[unsure]
                d = _segment_box(au[:, 0], au[:, 1], bu[:, 0], bu[:, 1], ocx[u], ocy[u], oc[u], os_[u], ohl[u], ohw[u])
                meets[unsure] = d <= radius
            count = torch.zeros(e.numel(), dtype=torch.long, device=dev).index_add_(0, qi, meets.long())
            inside = count > 0
        # square caps: rectangles of depth `radius` beyond both ends, along the end segments
        last = (n_e - 1).clamp(min=1)
        for p0, p1 in ((corr[r_e, 0], corr[r_e, 1]), (corr[r_e, last], corr[r_e, last - 1])):
            u = p0 - p1  # outwards
            un = torch.hypot(u[:, 0], u[:, 1])
            un = torch.where(un > 0, un, torch.ones_like(un))
            cap = p0 + (0.5 * radius / un)[:, None] * u
            hit = boxes_overlap(cap, torch.atan2(u[:, 1], u[:, 0]), 0.5 * radius, radius, ocxy, oh, ohl, ohw)
            inside = inside | (hit & (n_e > 1))
    point = n_e == 1
    if bool(point.any()):
        square = boxes_overlap(corr[r_e, 0], torch.zeros_like(ocx), radius, radius, ocxy, oh, ohl, ohw)
        inside = inside | (point & square)
    out[e] = inside
    return out
