"""PDM-Closed, the reference planner of the PDM score (`shared/specs/pdms.md` section 12), batched.

15 IDM proposals (the centerline and its -1 m / +1 m offsets x 5 target speeds) are unrolled
against a constant-velocity forecast of the t0 agents, simulated with the LQR tracker and
scored with the v1 scorer (EP normalised over the 15); the best proposal is extended alone to
5 s and its IDM poses (51 states, 0-5 s at 10 Hz) become the scene's ``reference_trajectory``.

Everything after the per-scene preparation (paths, forecast, corridor: small numpy arrays) runs
batched in torch over scenes x 3 paths x 5 speeds: one 40-step unroll for all proposals of all
scenes, one simulation and scoring call, one 10-step extension of the chosen proposals.

Behaviour follows navsim v1.1 (``pdm_generator.py``, ``batch_idm_policy.py``,
``pdm_observation.py``, ``pdm_object_manager.py``, ``pdm_path.py``), including:

* paths: ``PDMPath`` semantics: unwrapped headings, scipy ``interp1d`` linear interpolation
  (``searchsorted`` left, ``slope * (s - s_lo) + y_lo``), progress clipped to [1e-5, length],
  NaN results replaced by 0; offset paths are ``parallel_discrete_path`` (heading + pi / 2);
* driving corridor: the path substring from the ego's projection s0 to s0 + |v_max| * 5 s keeps
  only the path vertices inside that interval (shapely's interpolating substring only when
  fewer than two vertices are inside; a single point when the interval is empty), buffered by
  half the ego width with round joins and square caps;
* leading agent: refreshed at even steps from the objects of that step's forecast map that
  intersect the corridor, are not in the collided set and whose centroid projects ahead of the
  current progress; the nearest by footprint distance; its speed is |v| * cos(box heading -
  ego heading) with the *unflipped* box heading (agents) or 0 (static objects);
* the 3-vector lead buffer is zeroed once per refresh and shared by a path's five proposals in
  order (fields a proposal does not write keep the previous proposal's values); at step 1 it is
  all zeros; in the extension (steps 41-50) only the chosen proposal runs, with a fresh buffer
  at every refresh;
* target speeds: fractions of the scene's speed limit, 15 m/s only where the limit is missing
  (NaN): a limit of 0 gives targets of 0 (the ego brakes at -3 m/s^2 and, IDM not being
  clamped, reverses).

Known differences: the corridor's round joins are exact circular arcs (GEOS approximates them
by chords, 16 per quarter circle, so the corridor here is up to 1.4 mm wider at path bends and
GEOS's input simplification of nearly collinear vertices is not reproduced); ties in the lead
distance go to the first object in navsim's map order (static objects, then vehicles,
pedestrians and bicycles, each by distance to the ego centre), where navsim takes the first in
its STR-tree order; NaN poses (navsim's zero-speed-limit stand-still case, 0 / 0 in IDM) become
(0, 0, 0) of the scene frame, where navsim puts them at the map origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from feax.data.batch import collate_scenes, uncollate
from feax.data.scene import Scene
from feax.geometry.polygons import compact_mask
from feax.geometry.se2 import boxes_overlap, boxes_overlap_np, normalize_angle_np
from feax.scoring.simulator import initial_states, simulate
from feax.scoring.subscores import aggregate, normalise_progress, score_states
from feax.types import NUM_AGENT_STEPS, PACIFICA, AgentType, SceneBatch

# section 12.1
LATERAL_OFFSETS = (-1.0, 1.0)  # m, positive = left
SPEED_FRACTIONS = (0.2, 0.4, 0.6, 0.8, 1.0)
FALLBACK_SPEED_LIMIT = 15.0  # m/s, where the speed limit is missing
IDM_MIN_GAP = 1.0  # s0, m
IDM_HEADWAY = 1.5  # T, s
IDM_ACCEL_MAX = 1.5  # m/s^2
IDM_DECEL_MAX = 3.0  # b, m/s^2
IDM_EXPONENT = 10
DT = 0.1
NUM_PROPOSAL_STEPS = 40  # 4 s proposals, scored
NUM_TRAJECTORY_STEPS = 50  # 5 s output
FORECAST_RADIUS = 100.0  # m, from the ego centre
FORECAST_HOLD = 2  # steps: forecast maps at 0.2 s resolution
NUM_MAPS = NUM_TRAJECTORY_STEPS // FORECAST_HOLD + 1  # 26 maps at 0, 0.2, .., 5.0 s
LEAD_REFRESH = 2  # steps between leading-agent refreshes
STATIC_CAP = 50
DYNAMIC_CAPS = ((AgentType.VEHICLE, 50), (AgentType.PEDESTRIAN, 25), (AgentType.BICYCLE, 10))
MIN_PROGRESS = 1e-5  # PDMPath.interpolate clips progress to [1e-5, length]
HL, HW = PACIFICA.half_length, PACIFICA.half_width
RAC = PACIFICA.rear_axle_to_center
NUM_PATHS = 1 + len(LATERAL_OFFSETS)
NUM_SPEEDS = len(SPEED_FRACTIONS)
NUM_PROPOSALS = NUM_PATHS * NUM_SPEEDS
HALF_PI = math.pi / 2.0


# --------------------------------------------------------------------------------------------
# Per-scene preparation (numpy, float64)
# --------------------------------------------------------------------------------------------
def _project_origin(xy: np.ndarray, s: np.ndarray) -> np.ndarray:
    """GEOS ``LineString.project`` of the origin (the t0 rear axle) onto each path.

    Args:
        xy: (P, C, 2) path vertices, s: (P, C) arc lengths.

    Returns:
        (P,) arc lengths (per segment the parameter is clamped to [0, 1]; the first segment of
        minimum distance wins).
    """
    a, d = xy[:, :-1], np.diff(xy, axis=1)
    l2 = (d * d).sum(-1)
    rel = -a
    t = np.where(l2 > 0, np.clip((rel * d).sum(-1) / np.where(l2 > 0, l2, 1.0), 0.0, 1.0), 0.0)
    dist = ((rel - t[..., None] * d) ** 2).sum(-1)
    j = dist.argmin(-1)
    r = np.arange(len(xy))
    return s[r, j] + t[r, j] * (s[r, j + 1] - s[r, j])


@dataclass
class _ScenePrep:
    paths: np.ndarray  # (3, C, 3) x, y, unwrapped heading
    progress: np.ndarray  # (3, C) cumulative arc length
    length: np.ndarray  # (3,)
    s_start: np.ndarray  # (3,) projection of the rear axle
    targets: np.ndarray  # (5,) IDM target speeds
    v0: float
    corridors: list  # 3 x (k, 2) polyline vertices (k >= 2) or (1, 2) for a point
    boxes0: np.ndarray  # (n, 5) t0 boxes of the forecast objects, navsim's map order
    dxy: np.ndarray  # (n, 2) forecast velocity (flipped for agents moving backwards)
    types: np.ndarray  # (n,)
    speed: np.ndarray  # (n,) |v| (0 for static objects)
    collided: np.ndarray  # (n,) bool


def _paths(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Centerline and its offsets as PDMPaths: (3, C, 3) states and (3, C) progress."""
    c = np.asarray(scene.centerline, np.float64)
    x, y, h = c[:, 0], c[:, 1], c[:, 2]
    states = [np.stack([x, y, h], -1)]
    for off in LATERAL_OFFSETS:  # parallel_discrete_path
        th = h + HALF_PI
        states.append(np.stack([x + np.cos(th) * off, y + np.sin(th) * off, h], -1))
    paths = np.stack(states)
    steps = np.linalg.norm(np.diff(paths[..., :2], axis=1), axis=-1)  # calculate_progress, per path
    progress = np.cumsum(np.concatenate([np.zeros((len(paths), 1)), steps], 1), axis=1, dtype=np.float64)
    paths[..., 2] = np.unwrap(paths[..., 2], axis=1)
    return paths, progress


def _substring(
    xy: np.ndarray, s: np.ndarray, length: float, start: float, end: float, path_line: np.ndarray
) -> np.ndarray:
    """``PDMPath.substring`` then GEOS's repeated-point removal: (k, 2), k = 1 for a point."""
    start = min(max(start, 0.0), length)
    end = min(max(end, 0.0), length)
    inside = (start <= s) & (s <= end)
    if inside.sum() > 1:
        pts = xy[inside]
    elif start == end:
        pts = _geos_interpolate(path_line, s, start)[None]
    else:  # shapely.ops.substring: interpolated ends and the vertices strictly between
        mid = xy[(start < s) & (s < end)]
        pts = np.concatenate(
            [_geos_interpolate(path_line, s, start)[None], mid, _geos_interpolate(path_line, s, end)[None]]
        )
    keep = np.concatenate([[True], np.any(np.diff(pts, axis=0) != 0, axis=1)])
    return pts[keep]


def _geos_interpolate(xy: np.ndarray, s: np.ndarray, d: float) -> np.ndarray:
    """``LineString.interpolate(d)``: the point at arc length d (first segment reaching it)."""
    seg = np.diff(s)
    j = int(np.clip(np.searchsorted(s, d, side="left") - 1, 0, len(seg) - 1))
    while j < len(seg) - 1 and seg[j] == 0:
        j += 1
    f = 0.0 if seg[j] == 0 else (d - s[j]) / seg[j]
    return xy[j] + f * (xy[j + 1] - xy[j])


def _forecast(scene: Scene) -> tuple[np.ndarray, ...]:
    """t0 detections as navsim's PDMObjectManager keeps them (section 12.2.5).

    Returns:
        boxes0 (n, 5), dxy (n, 2), types (n,), speed (n,), collided (n,) bool,
        in navsim's map order: static objects then vehicles, pedestrians, bicycles, each sorted
        by distance to the ego centre and capped.
    """
    idx = np.nonzero(scene.agent_valid[0])[0]
    b0 = scene.agent_boxes[0, idx].astype(np.float64)
    dist = np.hypot(b0[:, 0] - RAC, b0[:, 1])
    near = ~(dist > FORECAST_RADIUS)
    idx, b0, dist = idx[near], b0[near], dist[near]
    types = scene.agent_types[idx].astype(np.int64)
    order = []
    static = np.nonzero(np.isin(types, AgentType.STATIC))[0]
    order.append(static[np.argsort(dist[static], kind="stable")[:STATIC_CAP]])
    for t, cap in DYNAMIC_CAPS:
        sel = np.nonzero(types == t)[0]
        order.append(sel[np.argsort(dist[sel], kind="stable")[:cap]])
    keep = np.concatenate(order).astype(np.int64)
    idx, b0, types = idx[keep], b0[keep], types[keep]
    vel = scene.agent_velocity[idx].astype(np.float64)
    agent = np.isin(types, AgentType.AGENTS)
    speed = np.where(agent, np.hypot(vel[:, 0], vel[:, 1]), 0.0)
    forward = np.abs(normalize_angle_np(b0[:, 2] - np.arctan2(vel[:, 1], vel[:, 0]))) < HALF_PI
    track_heading = np.where(forward, b0[:, 2], normalize_angle_np(b0[:, 2] + math.pi))
    dxy = np.where(agent[:, None], np.stack([np.cos(track_heading) * speed, np.sin(track_heading) * speed], -1), 0.0)
    ego = np.array([RAC, 0.0, 0.0, PACIFICA.length, PACIFICA.width])
    collided = boxes_overlap_np(ego, b0) if len(b0) else np.zeros(0, bool)
    return b0, dxy, types, speed, collided


def _prepare(scene: Scene) -> _ScenePrep:
    if len(scene.centerline) < 2:
        raise ValueError(f"pdm_closed: scene token {scene.token!r} has a centerline of fewer than 2 vertices")
    paths, progress = _paths(scene)
    length = progress[:, -1].copy()
    s_start = _project_origin(paths[..., :2], progress)
    limit = float(scene.speed_limit)
    base = FALLBACK_SPEED_LIMIT if math.isnan(limit) else limit  # navsim: fallback only when missing
    targets = np.array(SPEED_FRACTIONS) * base
    horizon = abs(float(targets.max())) * NUM_TRAJECTORY_STEPS * DT
    corridors = [
        _substring(
            paths[p, :, :2],
            progress[p],
            float(length[p]),
            float(s_start[p]),
            float(s_start[p] + horizon),
            paths[p, :, :2],
        )
        for p in range(NUM_PATHS)
    ]
    b0, dxy, types, speed, collided = _forecast(scene)
    return _ScenePrep(
        paths,
        progress,
        length,
        s_start,
        targets,
        float(scene.ego_velocity[0]),
        corridors,
        b0,
        dxy,
        types,
        speed,
        collided,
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
            d = _segment_box(a[:, 0], a[:, 1], b[:, 0], b[:, 1], ocx[qi], ocy[qi], oc[qi], os_[qi], ohl[qi], ohw[qi])
            count = torch.zeros(e.numel(), dtype=torch.long, device=dev).index_add_(0, qi, (d <= radius).long())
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


# --------------------------------------------------------------------------------------------
# The batched planner
# --------------------------------------------------------------------------------------------
@dataclass
class PDMClosedOutput:
    """PDM-Closed of B scenes.

    Attributes:
        trajectory: (B, 51, 3) the chosen proposal's poses at t = 0 .. 5 s.
        proposals: (B, 15, 41, 3) every proposal's poses at t = 0 .. 4 s (index = path * 5 +
            speed; paths centerline, -1 m, +1 m; speeds 0.2 .. 1.0 x the limit).
        choice: (B,) int64 chosen proposal.
        scores: (B, 15) PDMS of the proposals (EP normalised over the 15).
        progress: (B, 15, 51) IDM progress along the proposal's path (m; the chosen row runs to
            51 steps, the others hold their step-40 value after 4 s).
        speed: (B, 15, 51) IDM speed, m/s (same convention).
    """

    trajectory: Tensor
    proposals: Tensor
    choice: Tensor
    scores: Tensor
    progress: Tensor
    speed: Tensor


class _Batch:
    """Padded tensors of B prepared scenes."""

    def __init__(self, preps: Sequence[_ScenePrep]) -> None:
        B = len(preps)
        t = torch.from_numpy
        self.B = B
        self.paths = (
            t(_pad([p.paths.transpose(1, 0, 2) for p in preps], (NUM_PATHS, 3), edge=True))
            .permute(0, 2, 1, 3)
            .contiguous()
        )  # (B, 3, C, 3)
        self.progress = (
            t(_pad([p.progress.T for p in preps], (NUM_PATHS,), edge=True)).permute(0, 2, 1).contiguous()
        )  # (B, 3, C)
        self.n = torch.tensor([p.paths.shape[1] for p in preps], dtype=torch.long)
        self.length = t(np.stack([p.length for p in preps]))  # (B, 3)
        self.s_start = t(np.stack([p.s_start for p in preps]))  # (B, 3)
        self.targets = t(np.stack([p.targets for p in preps]))  # (B, 5)
        self.v0 = torch.tensor([p.v0 for p in preps], dtype=torch.float64)
        # forecast objects (B, N)
        self.N = max([len(p.types) for p in preps] + [0])
        self.boxes0 = t(_pad([p.boxes0 for p in preps], (5,)))
        self.dxy = t(_pad([p.dxy for p in preps], (2,)))
        self.types = t(_pad([p.types for p in preps], (), fill=-1, dtype=np.int64))
        self.speed = t(_pad([p.speed for p in preps], ()))
        self.collided = t(_pad([p.collided for p in preps], (), dtype=bool))
        self.mask = self.types >= 0
        corr = [c for p in preps for c in p.corridors]  # B * 3
        self.corr = t(_pad(corr, (2,), edge=True))  # (B * 3, K, 2)
        self.corr_n = torch.tensor([len(c) for c in corr], dtype=torch.long)

    def maps(self) -> tuple[Tensor, ...]:
        """Forecast boxes on the 26 maps: centre x, y, cos, sin, half length, half width, heading,
        each (B, 26, N)."""
        dt = torch.arange(NUM_MAPS, dtype=torch.float64) * FORECAST_HOLD
        dt = dt.double() * DT  # float(sample) * 0.1
        cx = self.boxes0[None, :, :, 0] + dt[:, None, None] * self.dxy[None, :, :, 0]
        cy = self.boxes0[None, :, :, 1] + dt[:, None, None] * self.dxy[None, :, :, 1]
        h = self.boxes0[..., 2]
        c, s = torch.cos(h), torch.sin(h)
        shape = (self.B, NUM_MAPS, self.N)
        return (
            cx.permute(1, 0, 2),
            cy.permute(1, 0, 2),
            c[:, None].expand(shape),
            s[:, None].expand(shape),
            (self.boxes0[..., 3] / 2)[:, None].expand(shape),
            (self.boxes0[..., 4] / 2)[:, None].expand(shape),
            h[:, None].expand(shape),
        )


class _LeadObjects:
    """The objects that can lead (they meet some corridor on some map), compacted per scene."""

    def __init__(self, bt: "_Batch", sel: Tensor, valid: Tensor) -> None:
        self.sel = sel  # (B, Nh) index into the scene's forecast objects
        self.N = sel.shape[1]
        g = lambda x: x.gather(1, sel)  # noqa: E731
        self.boxes0 = bt.boxes0.gather(1, sel[..., None].expand(-1, -1, 5))
        self.speed = g(bt.speed)
        self.types = torch.where(valid, g(bt.types), torch.full_like(sel, -1))
        self.progress, self.paths, self.n, self.length = bt.progress, bt.paths, bt.n, bt.length


def _lead_candidates(bt: "_Batch", maps: tuple) -> tuple[Tensor, Tensor, _LeadObjects]:
    """Corridor hits of every forecast map and the hit objects' progress along each path.

    Returns:
        hits (B, 3, 26, Nh) bool (collided objects removed), progress (B, 3, 26, Nh) of the
        hit centroids (0 elsewhere), and the Nh compacted objects.
    """
    B, N = bt.B, bt.N
    if N == 0:
        sel = torch.zeros(B, 0, dtype=torch.long)
        empty = torch.zeros(B, NUM_PATHS, NUM_MAPS, 0)
        return empty.bool(), empty.double(), _LeadObjects(bt, sel, sel.bool())
    usable = bt.mask & ~bt.collided  # (B, N)
    moving = (bt.dxy != 0).any(-1)
    # queries (scene, path, map, object): every map for moving objects, map 0 for the others
    q = usable[:, None, None, :] & (moving[:, None, None, :] | (torch.arange(NUM_MAPS) == 0)[None, None, :, None])
    q = q.expand(B, NUM_PATHS, NUM_MAPS, N)
    bi, pi, mi, ni = torch.nonzero(q, as_tuple=True)
    found = _corridor_hits(bt.corr, bt.corr_n, bi * NUM_PATHS + pi, tuple(v[bi, mi, ni] for v in maps))
    h = torch.zeros(B, NUM_PATHS, NUM_MAPS, N, dtype=torch.bool)
    h[bi, pi, mi, ni] = found
    h = torch.where(moving[:, None, None, :], h, h[:, :, :1])  # stationary: the same on every map
    sel, valid = compact_mask(h.any(2).any(1))  # (B, Nh)
    Nh = sel.shape[1]
    hits = h.gather(3, sel[:, None, None, :].expand(B, NUM_PATHS, NUM_MAPS, Nh)) & valid[:, None, None, :]
    prog = torch.zeros(B, NUM_PATHS, NUM_MAPS, Nh, dtype=torch.float64)
    bi, pi, mi, ni = torch.nonzero(hits, as_tuple=True)
    if bi.numel():
        on = sel[bi, ni]
        pts = torch.stack([maps[0][bi, mi, on], maps[1][bi, mi, on]], -1)
        r = bi * NUM_PATHS + pi
        rows = bt.progress.reshape(B * NUM_PATHS, -1)
        xy = bt.paths[..., :2].reshape(B * NUM_PATHS, -1, 2)
        n = bt.n[:, None].expand(B, NUM_PATHS).reshape(-1)
        # a hit centroid lies within the corridor's reach of the path: sqrt(2) half widths
        # (square caps) plus the object's circumradius
        bound = math.sqrt(2) * HW + torch.hypot(maps[4][bi, mi, on], maps[5][bi, mi, on]) + 1e-6
        out = _project_near(xy, rows, n, r, pts, bound)
        prog[bi, pi, mi, ni] = out
    return hits, prog, _LeadObjects(bt, sel, valid)


def _leads(
    bt: _LeadObjects, hits: Tensor, obj_prog: Tensor, maps: tuple, m: int, path_idx: Tensor, s_prev: Tensor, share: bool
) -> tuple[Tensor, Tensor, Tensor]:
    """One leading-agent refresh.

    Args:
        hits: (B, 3, 26, N) corridor hits (collided objects removed), obj_prog: (B, 3, 26, N)
            centroid progress along each path; maps: forecast boxes (B, 26, N) each; m: map index;
        path_idx: (B, P) path of each row; s_prev: (B, P, L) progress at the previous step;
        share: navsim's proposal phase (one buffer per path shared in order) or the extension
            (a fresh buffer per proposal).

    Returns:
        x_lead, v_lead, l_r: (B, P, L).
    """
    B, P, L = s_prev.shape
    gi = path_idx[..., None].expand(B, P, bt.N)
    hit = hits[:, :, m].gather(1, gi)  # (B, P, N)
    prog = obj_prog[:, :, m].gather(1, gi)
    length = bt.length.gather(1, path_idx)[..., None].expand(B, P, L)
    ahead = hit[:, :, None, :] & (prog[:, :, None, :] > s_prev[..., None])  # (B, P, L, N)
    any_ahead = ahead.any(-1)
    v_own = torch.zeros_like(s_prev)
    x_lead = length.clone()
    if bool(any_ahead.any()):
        rows = bt.progress[torch.arange(B)[:, None], path_idx].reshape(B * P, -1)
        states = bt.paths[torch.arange(B)[:, None], path_idx].reshape(B * P, -1, 3)
        n = bt.n[:, None].expand(B, P).reshape(-1)
        pose = _interp(rows, states, n, s_prev.reshape(B * P, L)).reshape(B, P, L, 3)
        eh = pose[..., 2]
        ec, es = torch.cos(eh), torch.sin(eh)
        ecx, ecy = pose[..., 0] + RAC * ec, pose[..., 1] + RAC * es
        cx, cy, oc, os_, ohl, ohw, oh = (v[:, m][:, None, None, :] for v in maps)  # (B, 1, 1, N)
        hl_e = torch.full_like(ecx, HL)[..., None]
        hw_e = torch.full_like(ecx, HW)[..., None]
        d = _box_box_distance(
            (ecx[..., None], ecy[..., None], ec[..., None], es[..., None], hl_e, hw_e, eh[..., None]),
            (cx, cy, oc, os_, ohl, ohw, oh),
        )
        d = torch.where(ahead, d, torch.full_like(d, float("inf")))
        k = d.argmin(-1)  # first object on ties
        dmin = d.gather(-1, k[..., None]).squeeze(-1)
        x_lead = torch.where(any_ahead, s_prev + dmin, length)
        heading = bt.boxes0[..., 2][:, None, None, :].expand(B, P, L, bt.N).gather(-1, k[..., None]).squeeze(-1)
        speed = bt.speed[:, None, None, :].expand(B, P, L, bt.N).gather(-1, k[..., None]).squeeze(-1)
        kind = bt.types[:, None, None, :].expand(B, P, L, bt.N).gather(-1, k[..., None]).squeeze(-1)
        is_agent = (kind >= 0) & (kind <= AgentType.BICYCLE)
        rel = torch.atan2(torch.sin(heading - eh), torch.cos(heading - eh))
        v_own = torch.where(is_agent, speed * torch.cos(rel), torch.zeros_like(speed))
    free = ~any_ahead
    if share:
        # buffer shared by the path's proposals in order: a field keeps the value of the last
        # earlier proposal that wrote it (v_lead by a proposal with a lead, l_r by a free one)
        order = torch.arange(L).expand(B, P, L)
        last = torch.cummax(torch.where(any_ahead, order, torch.full_like(order, -1)), -1).values
        v_lead = torch.where(last >= 0, v_own.gather(-1, last.clamp(min=0)), torch.zeros_like(v_own))
        l_r = torch.where(
            torch.cummax(free.long(), -1).values > 0, torch.full_like(s_prev, HL), torch.zeros_like(s_prev)
        )
    else:
        v_lead = torch.where(any_ahead, v_own, torch.zeros_like(v_own))
        l_r = torch.where(free, torch.full_like(s_prev, HL), torch.zeros_like(s_prev))
    return x_lead, v_lead, l_r


def _idm_step(
    s: Tensor, v: Tensor, target: Tensor, x_lead: Tensor, v_lead: Tensor, l_r: Tensor
) -> tuple[Tensor, Tensor]:
    """``BatchIDMPolicy.propagate``: one Euler step of the IDM (navsim's operation order)."""
    s_star = IDM_MIN_GAP + v * IDM_HEADWAY + (v * (v - v_lead)) / (2 * math.sqrt(IDM_ACCEL_MAX * IDM_DECEL_MAX))
    s_alpha = torch.clamp(x_lead - s - l_r, min=IDM_MIN_GAP)
    s_alpha = torch.where(torch.isnan(x_lead - s - l_r), x_lead - s - l_r, s_alpha)  # np.maximum propagates NaN
    acc = IDM_ACCEL_MAX * (1 - (v / target) ** IDM_EXPONENT - (s_star / s_alpha) ** 2)
    acc = torch.clamp(acc, -IDM_DECEL_MAX, IDM_ACCEL_MAX)
    return s + DT * v, v + DT * acc


def _unroll(bt: _LeadObjects, hits, obj_prog, maps, path_idx, target, s, v, lead, steps: range, share: bool):
    """IDM unroll over `steps` (time indices); returns the progress and speed histories."""
    hist_s, hist_v = [], []
    x_lead, v_lead, l_r = lead
    for i in steps:
        if i % LEAD_REFRESH == 0:
            x_lead, v_lead, l_r = _leads(bt, hits, obj_prog, maps, i // FORECAST_HOLD, path_idx, s, share)
        s, v = _idm_step(s, v, target, x_lead, v_lead, l_r)
        hist_s.append(s)
        hist_v.append(v)
    return torch.stack(hist_s, -1), torch.stack(hist_v, -1), (x_lead, v_lead, l_r)


def _path_poses(bt: _Batch, path_idx: Tensor, progress: Tensor) -> Tensor:
    """(B, P, L, T) progress on the rows' paths -> (B, P, L, T, 3) poses."""
    B, P, L, T = progress.shape
    ar = torch.arange(B)[:, None]
    rows = bt.progress[ar, path_idx].reshape(B * P, -1)
    states = bt.paths[ar, path_idx].reshape(B * P, -1, 3)
    n = bt.n[:, None].expand(B, P).reshape(-1)
    return _interp(rows, states, n, progress.reshape(B * P, L * T)).reshape(B, P, L, T, 3)


def _forecast_batch(batch: SceneBatch, bt: _Batch) -> SceneBatch:
    """The scenes with their agents replaced by the forecast (what the proposals are scored on)."""
    B, N = bt.B, bt.N
    step_map = torch.arange(NUM_AGENT_STEPS) // FORECAST_HOLD
    dt = (step_map * FORECAST_HOLD).double() * DT
    boxes = bt.boxes0[:, None].repeat(1, NUM_AGENT_STEPS, 1, 1)  # (B, 51, N, 5)
    boxes[..., 0] = boxes[..., 0] + dt[None, :, None] * bt.dxy[:, None, :, 0]
    boxes[..., 1] = boxes[..., 1] + dt[None, :, None] * bt.dxy[:, None, :, 1]
    valid = (
        (bt.mask & ~bt.collided)[:, None].expand(B, NUM_AGENT_STEPS, N).clone()
    )  # the collided set is ignored throughout
    vel = torch.zeros(B, N, 2, dtype=torch.float64)
    vel[..., 0] = bt.speed
    return batch.replace(
        agent_boxes=boxes,
        agent_valid=valid,
        agent_types=bt.types.clone(),
        agent_velocity=vel,
        agent_ids=torch.zeros(B, N, dtype=torch.long),
        agent_mask=bt.mask.clone(),
    )


def pdm_closed(scenes: Sequence[Scene], dtype: torch.dtype = torch.float64) -> PDMClosedOutput:
    """PDM-Closed of many scenes at once (the implementation behind `pdm_closed_trajectory`).

    Args:
        scenes: B scenes (each needs a centerline of at least 2 vertices).

    Returns:
        PDMClosedOutput (float64 tensors; `trajectory` in `dtype`).
    """
    scenes = list(scenes)
    if not scenes:
        raise ValueError("pdm_closed: no scenes")
    preps = [_prepare(s) for s in scenes]
    bt = _Batch(preps)
    B = bt.B
    maps = bt.maps()
    hits, obj_prog, lead_bt = _lead_candidates(bt, maps)
    lead_maps = tuple(v.gather(2, lead_bt.sel[:, None, :].expand(B, NUM_MAPS, -1)) for v in maps)
    # 40-step unroll of all 15 proposals
    path_idx = torch.arange(NUM_PATHS).expand(B, NUM_PATHS)
    target = bt.targets[:, None, :].expand(B, NUM_PATHS, NUM_SPEEDS)
    s = bt.s_start[..., None].expand(B, NUM_PATHS, NUM_SPEEDS).clone()
    v = bt.v0[:, None, None].expand(B, NUM_PATHS, NUM_SPEEDS).clone()
    zeros = torch.zeros_like(s)
    hs, hv, lead = _unroll(
        lead_bt,
        hits,
        obj_prog,
        lead_maps,
        path_idx,
        target,
        s,
        v,
        (zeros, zeros, zeros),
        range(1, NUM_PROPOSAL_STEPS + 1),
        share=True,
    )
    prog = torch.cat([s[..., None], hs], -1)  # (B, 3, 5, 41)
    speed = torch.cat([v[..., None], hv], -1)
    poses = _path_poses(bt, path_idx, prog).reshape(B, NUM_PROPOSALS, NUM_PROPOSAL_STEPS + 1, 3)
    # simulate and score the 15 proposals on the forecast (EP normalised over the 15)
    batch = collate_scenes(scenes)
    fb = _forecast_batch(batch, bt)
    s0 = initial_states(batch.ego_velocity.double(), batch.ego_acceleration.double()).repeat_interleave(
        NUM_PROPOSALS, 0
    )
    states = simulate(s0, poses.reshape(B * NUM_PROPOSALS, NUM_PROPOSAL_STEPS + 1, 3)).reshape(
        B, NUM_PROPOSALS, NUM_PROPOSAL_STEPS + 1, -1
    )
    m = score_states(fb, states)
    mult = m["nc"] * m["dac"]
    best = (m["progress_m"] * mult).amax(1, keepdim=True)
    ep = normalise_progress(m["progress_m"], mult, best, torch.ones_like(best))
    pdms = aggregate(m["nc"], m["dac"], m["ddc"], m["ttc"], ep, m["comfort"])
    choice = pdms.argmax(1)  # first index on ties
    # the chosen proposal alone to 5 s, with a fresh lead buffer at every refresh
    cp, cl = choice // NUM_SPEEDS, choice % NUM_SPEEDS
    ar = torch.arange(B)
    pick = lambda x: x[ar, cp, cl][:, None, None]  # noqa: E731
    lead_c = tuple(pick(x) for x in lead)
    es, ev, _ = _unroll(
        lead_bt,
        hits,
        obj_prog,
        lead_maps,
        cp[:, None],
        pick(target),
        pick(hs[..., -1]),
        pick(hv[..., -1]),
        lead_c,
        range(NUM_PROPOSAL_STEPS + 1, NUM_TRAJECTORY_STEPS + 1),
        share=False,
    )
    prog_c = torch.cat([prog[ar, cp, cl][:, None, None], es], -1)  # (B, 1, 1, 51)
    traj = _path_poses(bt, cp[:, None], prog_c).reshape(B, NUM_TRAJECTORY_STEPS + 1, 3)
    prog_all = torch.cat(
        [prog, prog[..., -1:].expand(-1, -1, -1, NUM_TRAJECTORY_STEPS - NUM_PROPOSAL_STEPS)], -1
    ).reshape(B, NUM_PROPOSALS, -1)
    speed_all = (
        torch.cat([speed, speed[..., -1:].expand(-1, -1, -1, NUM_TRAJECTORY_STEPS - NUM_PROPOSAL_STEPS)], -1)
        .reshape(B, NUM_PROPOSALS, -1)
        .clone()
    )
    prog_all = prog_all.clone()
    prog_all[ar, choice] = prog_c.reshape(B, -1)
    speed_all[ar, choice] = torch.cat([speed[ar, cp, cl][:, None, None], ev], -1).reshape(B, -1)
    return PDMClosedOutput(
        trajectory=traj.to(dtype), proposals=poses, choice=choice, scores=pdms, progress=prog_all, speed=speed_all
    )


def pdm_closed_trajectory(
    scenes: Scene | Sequence[Scene] | SceneBatch, dtype: torch.dtype = torch.float64, chunk: int = 64
) -> Tensor:
    """PDM-Closed reference poses.

    Args:
        scenes: one Scene, a list of scenes, or a SceneBatch (its padded arrays are unpadded
            per scene first).
        chunk: scenes planned per batched call (results do not depend on it).

    Returns:
        (51, 3) for one Scene, else (B, 51, 3): rear-axle poses (x, y, heading) at t = 0 .. 5 s.
    """
    single = isinstance(scenes, Scene)
    scene_list: list[Scene]
    if isinstance(scenes, Scene):
        scene_list = [scenes]
    elif isinstance(scenes, SceneBatch):
        scene_list = batch_to_scenes(scenes)
    else:
        scene_list = list(scenes)
    out = (
        torch.cat([pdm_closed(scene_list[i : i + chunk], dtype).trajectory for i in range(0, len(scene_list), chunk)])
        if scene_list
        else torch.zeros(0, NUM_TRAJECTORY_STEPS + 1, 3, dtype=dtype)
    )
    return out[0] if single else out


def batch_to_scenes(batch: SceneBatch) -> list[Scene]:
    """Unpad a SceneBatch back into Scenes (the arrays the PDM-Closed planner reads)."""
    return uncollate(batch)
