"""Synthetic scenes against real ones: map, traffic and ego statistics measured on stored scenes.

`scene_map_statistics` measures one scene in its t0 frame with plain numpy / OpenCV (no shapely),
so it reads any folder of scene files, the generator's or a converter's:

- lane widths (each LANE polygon as a strip: the width of the rectangle with its area and
  perimeter), lanes crossed by a lateral line 5 m ahead, the drivable width there;
- polygon structure: drivable pieces per scene, overlap (sum of piece areas over their union),
  the share of lane area outside the drivable area, of drivable area outside every lane,
  drivable boundary not parallel to any lane (> 10 deg from the nearest lane edge),
  intersection polygons (vertex count, convexity), car parks;
- route centerline sampling (vertex spacing, metres behind / ahead of the ego, repeated vertices)
  and its curvature ahead;
- objects at t0 within 50 m by type, standing vehicles, static objects;
- ego t0 speed and acceleration, and the expert's curvature per speed bucket.

`compare_folders` aggregates a synthetic and a real set and `format_comparison` prints the two
side by side (``feax generate ... --report --compare DIR``).
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

import cv2
import numpy as np
import torch

from feax.data.scene import Scene
from feax.geometry.curvature import curvature_profile
from feax.types import AgentType, PolygonType

# grid of the area measurements: 0.5 m cells over x in [-50, 100), y in [-60, 60)
_RES = 0.5
_X0, _X1, _Y0, _Y1 = -50.0, 100.0, -60.0, 60.0
_SHIFT = 4
_NEAR_M = 50.0
_EDGE_ANGLE_DEG = 10.0


def _grid(poly: np.ndarray) -> np.ndarray:
    """(V, 1, 2) int32 fixed-point cell coordinates (column from x, row from y) of a ring."""
    u = (poly[:, 0] - _X0) / _RES
    v = (poly[:, 1] - _Y0) / _RES
    return np.round(np.stack([u, v], -1) * (1 << _SHIFT)).astype(np.int32)[:, None]


def _shape() -> tuple[int, int]:
    return int(round((_Y1 - _Y0) / _RES)), int(round((_X1 - _X0) / _RES))


def _mask(polys: Sequence[np.ndarray]) -> np.ndarray:
    img = np.zeros(_shape(), np.uint8)
    if polys:
        cv2.fillPoly(img, [_grid(p) for p in polys], 1, lineType=cv2.LINE_8, shift=_SHIFT)
    return img


def _area(ring: np.ndarray) -> float:
    x, y = ring[:, 0].astype(np.float64), ring[:, 1].astype(np.float64)
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def strip_width(ring: np.ndarray) -> float:
    """Width (m) of the rectangle with the ring's area A and perimeter P: (P/2 - sqrt(P^2/4 - 4A)) / 2.

    Exact for rectangles; for a lane strip of slowly varying width it is the mean width.
    """
    closed = np.concatenate([ring, ring[:1]]).astype(np.float64)
    P = float(np.linalg.norm(np.diff(closed, axis=0), axis=1).sum())
    A = _area(ring)
    disc = max(P * P / 4.0 - 4.0 * A, 0.0)
    return (P / 2.0 - math.sqrt(disc)) / 2.0


def _densify_ring(ring: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every `step` m along a closed ring and the unit direction of their edge."""
    a = ring.astype(np.float64)
    b = np.roll(a, -1, axis=0)
    pts, dirs = [], []
    for p, q in zip(a, b):
        d = q - p
        n = float(np.hypot(*d))
        if n < 1e-6:
            continue
        k = max(1, int(n / step))
        t = (np.arange(k) + 0.5) / k
        pts.append(p + t[:, None] * d)
        dirs.append(np.repeat((d / n)[None], k, 0))
    if not pts:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.concatenate(pts), np.concatenate(dirs)


def _contours(mask: np.ndarray) -> list[np.ndarray]:
    """Outer and hole boundaries of a mask as metric rings."""
    cs, _ = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    for c in cs:
        c = cv2.approxPolyDP(c, 1.0, True)[:, 0].astype(np.float64)  # 1 cell = 0.5 m tolerance
        if len(c) >= 3:
            out.append(np.stack([_X0 + (c[:, 0] + 0.5) * _RES, _Y0 + (c[:, 1] + 0.5) * _RES], -1))
    return out


def _line_runs(mask_row: np.ndarray) -> int:
    """Number of runs of ones in a 1-D 0/1 array."""
    m = np.concatenate([[0], mask_row.astype(np.int8), [0]])
    return int((np.diff(m) == 1).sum())


def scene_map_statistics(scene: Scene) -> dict[str, float | list[float]]:
    """Figures of one scene (t0 frame); list values are pooled over the set (e.g. lane widths)."""
    types = scene.polygon_types.astype(np.int64)
    polys = [scene.polygon(i).astype(np.float64) for i in range(scene.num_polygons)]
    drivable = [p for p, t in zip(polys, types) if t in PolygonType.DRIVABLE]
    lanes = [p for p, t in zip(polys, types) if t in PolygonType.LANES]
    out: dict[str, float | list[float]] = {}
    for t, name in enumerate(PolygonType.NAMES):
        out[f"polygons_{name.lower()}"] = float((types == t).sum())
    out["lane_width_m"] = [strip_width(p) for p, t in zip(polys, types) if t == PolygonType.LANE]
    # drivable structure on the 0.5 m grid
    cover = np.zeros(_shape(), np.int32)
    for p in drivable:
        cover += _mask([p])
    union = cover > 0
    lane_mask = _mask(lanes).astype(bool)
    area_union = float(union.sum())
    out["drivable_overlap_ratio"] = float(cover.sum()) / area_union if area_union else float("nan")
    out["lane_area_outside_drivable"] = (
        float((lane_mask & ~union).sum()) / float(lane_mask.sum()) if lane_mask.any() else float("nan")
    )
    out["drivable_area_outside_lanes"] = float((union & ~lane_mask).sum()) / area_union if area_union else float("nan")
    # lanes and drivable width on a lateral line 5 m ahead of the rear axle
    col = int(round((5.0 - _X0) / _RES))
    out["drivable_width_at_5m"] = float(union[:, col].sum()) * _RES
    line_y = np.arange(_Y0, _Y1, 0.25)
    line = np.stack([np.full_like(line_y, 5.0), line_y], -1)
    crossed = 0
    for p in lanes:
        if _points_in_ring(line, p).any():
            crossed += 1
    out["lanes_at_5m"] = float(crossed)
    out["drivable_runs_at_5m"] = float(_line_runs(union[:, col]))
    # drivable boundary within 50 m of the ego that runs along no lane edge
    if area_union and lanes:
        lane_mid, lane_dir = [], []
        for p in lanes:
            m, d = _densify_ring(p, 1.0)
            lane_mid.append(m)
            lane_dir.append(d)
        lm, ld = np.concatenate(lane_mid), np.concatenate(lane_dir)
        pts, dirs = [], []
        for ring in _contours(union.astype(np.uint8)):
            p, d = _densify_ring(ring, 1.0)
            pts.append(p)
            dirs.append(d)
        P = np.concatenate(pts) if pts else np.zeros((0, 2))
        D = np.concatenate(dirs) if dirs else np.zeros((0, 2))
        # the grid's own border is not a map edge
        inside = (
            (np.hypot(P[:, 0], P[:, 1]) < _NEAR_M)
            & (P[:, 0] > _X0 + 1)
            & (P[:, 0] < _X1 - 1)
            & (P[:, 1] > _Y0 + 1)
            & (P[:, 1] < _Y1 - 1)
        )
        P, D = P[inside], D[inside]
        if len(P) and len(lm):
            # squared distances in chunks keep the memory small for maps with many lane edges
            near = np.empty(len(P), np.int64)
            for i in range(0, len(P), 256):
                d2 = ((P[i : i + 256, None, :] - lm[None]) ** 2).sum(-1)
                near[i : i + 256] = d2.argmin(1)
            cosang = np.abs((D * ld[near]).sum(-1))
            out["drivable_edge_not_parallel"] = float((cosang < math.cos(math.radians(_EDGE_ANGLE_DEG))).mean())
    inter = [p for p, t in zip(polys, types) if t == PolygonType.INTERSECTION]
    out["intersection_vertices"] = [float(len(p)) for p in inter]
    out["intersection_convexity"] = [
        _area(p) / max(_area(cv2.convexHull(p.astype(np.float32))[:, 0].astype(np.float64)), 1e-9) for p in inter
    ]
    out["has_carpark"] = float(any(t == PolygonType.CARPARK_AREA for t in types))
    out["route_lanes"] = float(len(scene.route_lane_ids))
    # centerline sampling
    cl = scene.centerline.astype(np.float64)
    if len(cl) >= 2:
        seg = np.linalg.norm(np.diff(cl[:, :2], axis=0), axis=1)
        out["centerline_spacing_m"] = [float(np.median(seg))]
        out["centerline_max_spacing_m"] = float(seg.max())
        out["centerline_repeated_vertices"] = float((seg < 1e-3).sum())
        s = np.concatenate([[0.0], np.cumsum(seg)])
        i0 = int(np.argmin(np.hypot(cl[:, 0], cl[:, 1])))
        out["centerline_behind_m"] = float(s[i0])
        out["centerline_ahead_m"] = float(s[-1] - s[i0])
        h = np.unwrap(cl[:, 2])
        ahead = (s >= s[i0]) & (s <= s[i0] + 40.0)
        if ahead.sum() >= 3:
            # heading change per metre over 5 m windows: the route's curvature ahead
            sa, ha = s[ahead], h[ahead]
            j = np.searchsorted(sa, sa + 5.0)
            ok = j < len(sa)
            out["route_max_curvature_40m"] = (
                float(np.max(np.abs(ha[j[ok]] - ha[ok]) / np.maximum(sa[j[ok]] - sa[ok], 1e-6))) if ok.any() else 0.0
            )
    # objects at t0 within 50 m
    near_objects = np.zeros(scene.num_agents, bool)
    if scene.num_agents:
        xy0 = scene.agent_boxes[0, :, :2].astype(np.float64)
        near_objects = scene.agent_valid[0] & (np.hypot(xy0[:, 0], xy0[:, 1]) < _NEAR_M)
    at = scene.agent_types.astype(np.int64)
    for t, name in enumerate(AgentType.NAMES):
        out[f"objects_{name}"] = float((near_objects & (at == t)).sum())
    speed = np.hypot(scene.agent_velocity[:, 0], scene.agent_velocity[:, 1]) if scene.num_agents else np.zeros(0)
    out["vehicles_standing"] = float((near_objects & (at == AgentType.VEHICLE) & (speed < 0.3)).sum())
    out["static_objects"] = float((near_objects & np.isin(at, AgentType.STATIC)).sum())
    # ego
    v0 = float(np.hypot(*scene.ego_velocity))
    out["t0_speed_mps"] = v0
    out["t0_accel_long"] = float(scene.ego_acceleration[0])
    out["t0_accel_lat"] = float(scene.ego_acceleration[1])
    prof = curvature_profile(torch.from_numpy(scene.expert_future.astype(np.float64))[None])
    out["expert_max_curvature"] = float(prof.max_abs_kappa[0])
    out["expert_lateral_end_m"] = float(abs(scene.expert_future[-1, 1]))
    out["speed_limit_known"] = float(np.isfinite(scene.speed_limit))
    out["command"] = float(int(np.argmax(scene.driving_command)))
    return out


def _points_in_ring(pts: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """(N,) even-odd test of points (N, 2) in a ring (V, 2)."""
    x, y = pts[:, 0:1], pts[:, 1:2]
    a = ring[None, :, :]
    b = np.roll(ring, -1, axis=0)[None]
    cond = (a[..., 1] > y) != (b[..., 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = a[..., 0] + (y - a[..., 1]) * (b[..., 0] - a[..., 0]) / (b[..., 1] - a[..., 1])
    return ((cond & (x < xc)).sum(1) % 2) == 1


# quantity -> (label, how it is summarised); "pool" lists are percentiles over all values
QUANTITIES: tuple[tuple[str, str, str], ...] = (
    ("lane_width_m", "lane width (m), per LANE polygon", "pool"),
    ("lanes_at_5m", "lanes crossed 5 m ahead", "dist"),
    ("drivable_width_at_5m", "drivable width 5 m ahead (m)", "dist"),
    ("drivable_runs_at_5m", "separate drivable stretches 5 m ahead", "dist"),
    ("polygons_roadblock", "ROADBLOCK polygons", "dist"),
    ("polygons_intersection", "INTERSECTION polygons", "dist"),
    ("polygons_carpark_area", "CARPARK_AREA polygons", "dist"),
    ("polygons_lane", "LANE polygons", "dist"),
    ("polygons_lane_connector", "LANE_CONNECTOR polygons", "dist"),
    ("drivable_overlap_ratio", "drivable overlap (sum of areas / union)", "dist"),
    ("lane_area_outside_drivable", "lane area outside the drivable area", "dist"),
    ("drivable_area_outside_lanes", "drivable area outside every lane", "dist"),
    ("drivable_edge_not_parallel", "drivable edge within 50 m not parallel to a lane", "dist"),
    ("intersection_vertices", "intersection polygon vertices", "pool"),
    ("intersection_convexity", "intersection area / convex hull", "pool"),
    ("has_carpark", "scenes with a car park", "mean"),
    ("route_lanes", "route lanes", "dist"),
    ("centerline_spacing_m", "centerline vertex spacing (m, median per scene)", "pool"),
    ("centerline_max_spacing_m", "centerline largest spacing (m)", "dist"),
    ("centerline_repeated_vertices", "centerline repeated vertices", "dist"),
    ("centerline_behind_m", "centerline behind the ego (m)", "dist"),
    ("centerline_ahead_m", "centerline ahead of the ego (m)", "dist"),
    ("route_max_curvature_40m", "route curvature within 40 m (1/m)", "dist"),
    ("objects_vehicle", "vehicles within 50 m", "dist"),
    ("vehicles_standing", "standing vehicles within 50 m", "dist"),
    ("objects_pedestrian", "pedestrians within 50 m", "dist"),
    ("objects_bicycle", "bicycles within 50 m", "dist"),
    ("static_objects", "static objects within 50 m", "dist"),
    ("t0_speed_mps", "t0 speed (m/s)", "dist"),
    ("t0_accel_long", "t0 longitudinal acceleration (m/s^2)", "dist"),
    ("t0_accel_lat", "t0 lateral acceleration (m/s^2)", "dist"),
    ("expert_lateral_end_m", "expert |y| at 4 s (m)", "dist"),
    ("speed_limit_known", "scenes with a known speed limit", "mean"),
)
SPEED_BUCKETS = ((0.0, 2.0), (2.0, 8.0), (8.0, 14.0), (14.0, 100.0))


def _scalar(st: dict[str, float | list[float]], key: str) -> float:
    v = st[key]
    assert not isinstance(v, list), key
    return float(v)


def aggregate(stats: Sequence[dict[str, float | list[float]]]) -> dict[str, dict[str, float]]:
    """Summary per quantity: mean, p5, median, p95 (NaN-free values), and count."""
    out: dict[str, dict[str, float]] = {}
    for key, _, _how in QUANTITIES:
        vals: list[float] = []
        for st in stats:
            v = st.get(key)
            if v is None:
                continue
            vals.extend(v if isinstance(v, list) else [v])
        a = np.array([x for x in vals if np.isfinite(x)], np.float64)
        if not len(a):
            out[key] = {"n": 0.0}
            continue
        out[key] = {
            "n": float(len(a)),
            "mean": float(a.mean()),
            "p5": float(np.percentile(a, 5)),
            "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)),
        }
    speed = np.array([_scalar(st, "t0_speed_mps") for st in stats])
    k = np.array([_scalar(st, "expert_max_curvature") for st in stats])
    for lo, hi in SPEED_BUCKETS:
        m = (speed >= lo) & (speed < hi)
        key = f"curvature_{lo:g}-{hi:g}mps" if hi < 100 else f"curvature_ge{lo:g}mps"
        out[key] = {
            "n": float(m.sum()),
            "median": float(np.median(k[m])) if m.any() else float("nan"),
            "p95": float(np.percentile(k[m], 95)) if m.any() else float("nan"),
        }
    cmd = np.array([_scalar(st, "command") for st in stats])
    out["command"] = {
        name: float((cmd == i).mean()) if len(cmd) else 0.0
        for i, name in enumerate(("left", "straight", "right", "unknown"))
    }
    return out


def measure(scenes: Iterable[Scene]) -> dict[str, dict[str, float]]:
    """`aggregate` of `scene_map_statistics` over scenes."""
    return aggregate([scene_map_statistics(s) for s in scenes])


def _cell(d: dict[str, float], how: str) -> str:
    if not d.get("n"):
        return "-"
    if how == "mean":
        return f"{100 * d['mean']:.0f} %"
    return f"{d['median']:.3g} [{d['p5']:.3g}, {d['p95']:.3g}]"


def is_gap(synthetic: dict[str, float], real: dict[str, float], how: str) -> bool:
    """Whether the real set's typical value is one the synthetic set rarely shows: its median
    outside the synthetic [p5, p95] (a share: more than 20 points apart); False when either
    set has no value."""
    if not synthetic.get("n") or not real.get("n"):
        return False
    if how == "mean":
        return abs(synthetic["mean"] - real["mean"]) > 0.2
    return not synthetic["p5"] <= real["median"] <= synthetic["p95"]


def gaps(synthetic: dict, real: dict) -> list[str]:
    """Keys of the `QUANTITIES` where `is_gap` holds."""
    return [k for k, _, how in QUANTITIES if is_gap(synthetic.get(k, {}), real.get(k, {}), how)]


def format_comparison(synthetic: dict, real: dict, names: tuple[str, str] = ("synthetic", "real")) -> str:
    """Markdown: one row per quantity, median [p5, p95] (or a share) for each set, and "gap"
    where `is_gap` holds (docs/synthetic.md says for each gap whether it is closed or why not)."""
    lines = [
        f"| quantity | {names[0]} | {names[1]} | |",
        "|---|---|---|---|",
    ]
    for key, label, how in QUANTITIES:
        a, b = synthetic.get(key, {}), real.get(key, {})
        flag = "gap" if is_gap(a, b, how) else ""
        lines.append(f"| {label} | {_cell(a, how)} | {_cell(b, how)} | {flag} |")
    for key in synthetic:
        if key.startswith("curvature_"):
            a, b = synthetic[key], real.get(key, {"n": 0})

            def c(d: dict) -> str:
                return f"{d['median']:.3g} / {d['p95']:.3g} (n {d['n']:.0f})" if d.get("n") else "-"

            lines.append(f"| expert max curvature, t0 speed {key[10:]} (median / p95, 1/m) | {c(a)} | {c(b)} | |")
    cs, cr = synthetic.get("command", {}), real.get("command", {})
    lines.append(
        "| driving command (left / straight / right / unknown) | "
        + " / ".join(f"{100 * cs.get(k, 0):.0f}" for k in ("left", "straight", "right", "unknown"))
        + " % | "
        + " / ".join(f"{100 * cr.get(k, 0):.0f}" for k in ("left", "straight", "right", "unknown"))
        + " % | |"
    )
    return "\n".join(lines)
