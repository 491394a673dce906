"""PDM-Closed per-scene preparation: paths, forecast, corridor inputs (numpy, float64)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from feax.data.limits import clip_text
from feax.data.scene import Scene
from feax.errors import FeaxError
from feax.geometry.se2 import boxes_overlap_np, normalize_angle_np
from feax.scoring.pdm_closed.constants import (
    DT,
    DYNAMIC_CAPS,
    FALLBACK_SPEED_LIMIT,
    FORECAST_RADIUS,
    HALF_PI,
    LATERAL_OFFSETS,
    NUM_PATHS,
    NUM_TRAJECTORY_STEPS,
    RAC,
    SPEED_FRACTIONS,
    STATIC_CAP,
)
from feax.types import PACIFICA, AgentType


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


def _unwrap(p: np.ndarray) -> np.ndarray:
    """``np.unwrap(p)`` of a 1-D float64 array (numpy's operations, without its generic set-up)."""
    dd = np.diff(p)
    ddmod = np.mod(dd + math.pi, 2 * math.pi) - math.pi
    ddmod[(ddmod == -math.pi) & (dd > 0)] = math.pi
    ph_correct = ddmod - dd
    ph_correct[np.abs(dd) < math.pi] = 0
    up = p.copy()
    up[1:] = p[1:] + ph_correct.cumsum()
    return up


_IS_AGENT = np.isin(np.arange(len(AgentType.NAMES)), AgentType.AGENTS)
_IS_STATIC = np.isin(np.arange(len(AgentType.NAMES)), AgentType.STATIC)


def _paths(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Centerline and its offsets as PDMPaths: (3, C, 3) states and (3, C) progress."""
    c = np.asarray(scene.centerline, np.float64)
    x, y, h = c[:, 0], c[:, 1], c[:, 2]
    paths = np.empty((NUM_PATHS, len(c), 3))
    paths[0, :, 0], paths[0, :, 1] = x, y
    th = h + HALF_PI
    for i, off in enumerate(LATERAL_OFFSETS, 1):  # parallel_discrete_path
        paths[i, :, 0] = x + np.cos(th) * off
        paths[i, :, 1] = y + np.sin(th) * off
    d = np.diff(paths[..., :2], axis=1)
    steps = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])  # calculate_progress (np.linalg.norm), per path
    progress = np.zeros((NUM_PATHS, len(c)))
    np.cumsum(steps, axis=1, out=progress[:, 1:])
    paths[..., 2] = _unwrap(h)  # the offsets share the centerline's headings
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
    keep = np.ones(len(pts), bool)
    moved = pts[1:] != pts[:-1]
    np.logical_or(moved[:, 0], moved[:, 1], out=keep[1:])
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
    static = np.nonzero(_IS_STATIC[types])[0]
    order.append(static[np.argsort(dist[static], kind="stable")[:STATIC_CAP]])
    for t, cap in DYNAMIC_CAPS:
        sel = np.nonzero(types == t)[0]
        order.append(sel[np.argsort(dist[sel], kind="stable")[:cap]])
    keep = np.concatenate(order).astype(np.int64)
    idx, b0, types = idx[keep], b0[keep], types[keep]
    vel = scene.agent_velocity[idx].astype(np.float64)
    agent = _IS_AGENT[types]
    speed = np.where(agent, np.hypot(vel[:, 0], vel[:, 1]), 0.0)
    forward = np.abs(normalize_angle_np(b0[:, 2] - np.arctan2(vel[:, 1], vel[:, 0]))) < HALF_PI
    track_heading = np.where(forward, b0[:, 2], normalize_angle_np(b0[:, 2] + math.pi))
    dxy = np.where(agent[:, None], np.stack([np.cos(track_heading) * speed, np.sin(track_heading) * speed], -1), 0.0)
    ego = np.array([RAC, 0.0, 0.0, PACIFICA.length, PACIFICA.width])
    collided = boxes_overlap_np(ego, b0) if len(b0) else np.zeros(0, bool)
    return b0, dxy, types, speed, collided


class NoCenterlineError(FeaxError, ValueError):
    """PDM-Closed was asked to plan a scene without a route centerline (the format allows none
    in a scene without a route); reported as one line by the CLI."""


def _prepare(scene: Scene) -> _ScenePrep:
    if len(scene.centerline) < 2:
        raise NoCenterlineError(
            f"pdm_closed: scene token {clip_text(scene.token)!r} has no route centerline (fewer than 2 vertices), "
            "so PDM-Closed cannot plan it: give the scene a reference_trajectory or leave it out"
        )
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
