"""Procedural maps: roads (straight, curved, merges), 4-way and T intersections, car parks.

Every builder returns a `SceneMap` (`feax.data.synthetic.layout`) in a world frame: the map
polygons (ROADBLOCK, INTERSECTION, CARPARK_AREA for drivability; LANE and LANE_CONNECTOR with
ids for lane membership), the ego's route (its lane ids and the dense route path that becomes
the scene's centerline), the path the expert drives, traffic streams for other vehicles, and
spots for parked cars, static objects and pedestrian crossings. Map parameters come from a
`MapRanges` (the training ranges or the harder held-out ones of the test-hard split). Roads
are built here, intersections and car parks in `feax.data.synthetic.junctions`; `BUILDERS`
maps every scene type to its builder.
"""

from __future__ import annotations

import math

import numpy as np

from feax.data.synthetic.junctions import build_carpark, build_intersection
from feax.data.synthetic.layout import (
    HARD_RANGES,
    LEFT,
    RIGHT,
    STRAIGHT,
    TRAIN_RANGES,
    UNKNOWN,
    MapRanges,
    SceneMap,
    Stream,
    _speed_for_radius,
    add_edge_pieces,
    add_road,
    draw_blocks,
    lane_center,
    log_uniform,
    reverse,
)
from feax.data.synthetic.paths import Path

# the map model lives in feax.data.synthetic.layout; its names stay importable from here
__all__ = [
    "BUILDERS",
    "HARD_RANGES",
    "LEFT",
    "RIGHT",
    "SCENE_TYPES",
    "STRAIGHT",
    "TRAIN_RANGES",
    "UNKNOWN",
    "MapRanges",
    "SceneMap",
    "Stream",
    "add_road",
    "build_carpark",
    "build_highway",
    "build_intersection",
    "build_road",
    "lane_center",
    "log_uniform",
    "reverse",
]


# --------------------------------------------------------------------------------------------
# Roads: straight, curve, merge, lane change, narrow with parked cars
# --------------------------------------------------------------------------------------------
def build_road(rng: np.random.Generator, r: MapRanges, kind: str) -> SceneMap:
    """Two-way road. kind: straight | curve | merge | lane_change | narrow."""
    m = SceneMap(kind=kind)
    narrow = kind == "narrow"
    w = float(rng.uniform(*(r.narrow_lane_width if narrow else r.lane_width)))
    n_fwd = 1 if narrow else int(rng.choice([1, 2, 3], p=[0.3, 0.5, 0.2]))
    if kind in ("merge", "lane_change"):
        n_fwd = max(2, n_fwd)
    n_bwd = 1 if narrow else int(rng.choice([1, 2], p=[0.6, 0.4]))
    # one-way carriageways (divided roads, one-way streets): the drivable edge is left of the lanes
    oneway = kind in ("straight", "curve") and rng.random() < 0.2
    if oneway:
        n_bwd = 0
    shoulder_r = float(rng.uniform(*r.shoulder))
    shoulder_l = float(rng.uniform(*r.shoulder))
    parking_strip = 0.0
    if narrow:
        parking_strip = float(rng.uniform(2.1, 2.5))
        shoulder_r = parking_strip
    pre = 90.0
    if kind == "curve":
        if rng.random() < r.tight_curve_fraction:
            R = float(rng.uniform(r.curve_radius[0], max(r.curve_radius[0] + 1, min(50.0, r.curve_radius[1]))))
        else:
            R = log_uniform(rng, 50.0, r.curve_radius[1])
        # the arc must keep every offset edge on the inside of its centre
        R = max(R, n_fwd * w + shoulder_r + 6.0, n_bwd * w + shoulder_l + 6.0)
        ang = float(rng.uniform(math.radians(35), math.radians(120)))
        ang = min(ang, 160.0 / R) if R > 80 else ang  # bound the arc length on wide curves
        sign = 1.0 if rng.random() < 0.5 else -1.0
        segs = [(pre, 0.0), (R * ang, sign / R), (80.0, 0.0)]
        m.curve_radius = R
        smooth = min(12.0, 0.15 * R)
    elif kind == "narrow" and rng.random() < 0.3:
        R = float(rng.uniform(40.0, 150.0))
        sign = 1.0 if rng.random() < 0.5 else -1.0
        segs = [(pre, 0.0), (R * 0.6, sign / R), (60.0, 0.0)]
        m.curve_radius = R
        smooth = 6.0
    else:
        segs = [(pre, 0.0), (110.0, 0.0)]
        smooth = 0.0
    axis = Path.from_curvature((-pre, 0.0, 0.0), segs, smooth_m=smooth)
    speed = _speed_for_radius(rng, m.curve_radius) if kind == "curve" else float(rng.uniform(8.0, 20.0))
    if narrow:
        speed = float(rng.uniform(6.0, 11.0))
    m.speed_limit = speed
    outer = None
    lane_end = None
    if kind == "merge":
        # the outermost forward lane tapers into its neighbour between s_a and s_b
        s_a = pre + float(rng.uniform(5.0, 30.0))
        taper = float(rng.uniform(35.0, 60.0))
        s_b = s_a + taper
        s = axis.s
        f = np.clip((s - s_a) / taper, 0.0, 1.0)
        full, merged = -(n_fwd * w + shoulder_r), -((n_fwd - 1) * w + shoulder_r)
        outer = full + (merged - full) * (3 * f**2 - 2 * f**3)
        lane_end = s_b
        m.tags["merge_s"] = s_a
    block_m, overlap = draw_blocks(rng, r)
    lanes = add_road(
        m,
        axis,
        n_fwd,
        n_bwd,
        w,
        shoulder_r,
        shoulder_l,
        block_m=block_m,
        outer_offset=outer,
        lane_end_s=lane_end,
        inner_shoulder=shoulder_l if oneway else 0.0,
        block_overlap_m=overlap,
    )
    m.route_lane_ids = [i for j in lanes["fwd"] for i in j]
    ego_lane = n_fwd - 1 if kind == "merge" else int(rng.integers(0, n_fwd))
    if kind == "lane_change":
        ego_lane = int(rng.integers(1, n_fwd)) if rng.random() < 0.5 else 0
    m.route = lane_center(axis, ego_lane, w)
    m.ego_path = m.route
    if kind in ("straight", "curve"):
        m.ego_path = wander(rng, m.route)
    if kind == "merge":
        # the route follows the merging lane into its neighbour (lane change over the taper)
        s = axis.s
        assert lane_end is not None  # set by the merge branch above
        s_a, s_b = m.tags["merge_s"], lane_end
        f = np.clip((s - s_a - 5.0) / (s_b - s_a - 5.0), 0.0, 1.0)
        d = -(ego_lane + 0.5) * w + w * (3 * f**2 - 2 * f**3)
        m.route = Path.from_points(axis.offset_points(d), axis.ds)
        m.ego_path = m.route
        m.command = STRAIGHT
    if kind == "lane_change":
        # the expert changes to the neighbouring lane (around a stopped vehicle); the route stays
        target = ego_lane - 1 if ego_lane > 0 else ego_lane + 1
        m.tags["lane_change_target"] = target
        s_lc = pre + float(rng.uniform(-10.0, 15.0))
        length = float(rng.uniform(35.0, 55.0))
        s = axis.s
        f = np.clip((s - s_lc) / length, 0.0, 1.0)
        d = -(ego_lane + 0.5) * w + (ego_lane - target) * w * (3 * f**2 - 2 * f**3)
        m.ego_path = Path.from_points(axis.offset_points(d), axis.ds)
        m.tags["lane_change_s"] = s_lc
        m.tags["obstacle_lane"] = ego_lane
        m.tags["obstacle_s"] = s_lc + length + float(rng.uniform(8.0, 20.0))
    # traffic streams
    for j in range(n_fwd):
        if j != ego_lane or kind == "lane_change":
            m.streams.append(Stream(lane_center(axis, j, w), speed, "same"))
    for j in range(n_bwd):
        m.streams.append(Stream(lane_center(axis, j, w, forward=False), speed, "oncoming"))
    m.streams.insert(0, Stream(m.ego_path, speed, "ego"))
    # ego at t0: somewhere before or along the curve / merge
    if kind == "curve":
        m.ego_s0 = (pre - 45.0, pre + 0.5 * segs[1][0])
    elif kind == "merge":
        m.ego_s0 = (m.tags["merge_s"] - 30.0, m.tags["merge_s"] + 5.0)
    elif kind == "lane_change":
        m.ego_s0 = (m.tags["lane_change_s"] - 20.0, m.tags["lane_change_s"] - 2.0)
    else:
        m.ego_s0 = (pre - 40.0, pre + 10.0)
    # roadside: parked cars on the parking strip, cones / barriers on shoulders
    road_right = -(n_fwd * w)
    if narrow:
        n_park = int(rng.integers(3, 9))
        s_slots = np.sort(rng.uniform(pre - 20.0, pre + 90.0, n_park))
        for sp in s_slots:
            lat = road_right - parking_strip / 2 - float(rng.uniform(0.0, 0.2))
            p = axis.at(sp)
            n = np.array([-math.sin(p[2]), math.cos(p[2])])
            xy = p[:2] + n * lat
            m.parking.append((float(xy[0]), float(xy[1]), float(p[2] + rng.normal(0, 0.03))))
    if shoulder_r > 0.6 and not narrow and rng.random() < 0.5:
        for sp in rng.uniform(pre - 10.0, pre + 100.0, int(rng.integers(2, 6))):
            p = axis.at(sp)
            n = np.array([-math.sin(p[2]), math.cos(p[2])])
            xy = p[:2] + n * (road_right - shoulder_r / 2)
            m.static_spots.append((float(xy[0]), float(xy[1]), float(p[2])))
    half = 0.5 * (n_fwd * w + n_bwd * w)
    for _ in range(2):
        m.crossings.append((pre + float(rng.uniform(5.0, 50.0)), half + 1.5))
    # bays, driveways and car parks off the road edges (not on merges, whose edge tapers)
    if kind != "merge" and m.curve_radius > 150.0 and rng.random() < 0.4:
        right_edge = -(n_fwd * w + shoulder_r)
        left_edge = n_bwd * w + shoulder_l if n_bwd else shoulder_l
        add_edge_pieces(
            m, rng, axis, lambda _s: right_edge if rng.random() < 0.6 else left_edge, pre - 30.0, pre + 100.0
        )
    m.tags.update(lane_width=w, n_fwd=n_fwd, n_bwd=n_bwd)
    return m


def wander(rng: np.random.Generator, route: Path, p: float = 0.6) -> Path:
    """The route with the small, slow lateral wander of a human driver (with probability `p`):
    an offset c + A sin(2 pi s / lambda + phi), |c| + A <= 0.45 m, lambda 80-250 m."""
    if rng.random() >= p:
        return route
    amp = float(rng.uniform(0.0, 0.3))
    c = float(rng.uniform(-0.15, 0.15))
    lam = float(rng.uniform(80.0, 250.0))
    phi = float(rng.uniform(0.0, 2 * math.pi))
    d = c + amp * np.sin(2 * math.pi * route.s / lam + phi)
    return Path.from_points(route.offset_points(d), route.ds)


def build_highway(rng: np.random.Generator, r: MapRanges) -> SceneMap:
    """A one-way multi-lane carriageway (3-6 lanes, a median edge on the left, shoulders), straight
    or gently curved (radius 300-2000 m), with dense traffic in every lane (ahead of and behind
    the ego) at a congested to free-flow speed; the expert keeps its lane (wandering a little)
    or changes to a neighbouring lane (20 %)."""
    m = SceneMap(kind="highway")
    w = float(rng.uniform(*r.highway_lane_width))
    n = int(rng.choice([3, 4, 5, 6], p=[0.3, 0.3, 0.25, 0.15]))
    shoulder_r = float(rng.uniform(0.0, 0.5)) if rng.random() < 0.5 else float(rng.uniform(1.5, 3.0))
    inner = float(rng.uniform(0.0, 1.5))
    pre = 90.0
    if rng.random() < 0.5:
        segs, smooth = [(pre, 0.0), (130.0, 0.0)], 0.0
    else:
        R = log_uniform(rng, 300.0, 2000.0)
        sign = 1.0 if rng.random() < 0.5 else -1.0
        segs, smooth = [(pre - 40.0, 0.0), (170.0, sign / R)], 20.0
        m.curve_radius = R
    axis = Path.from_curvature((-pre, 0.0, 0.0), segs, smooth_m=smooth)
    # traffic regime: congested, dense, free flow (NGSIM US-101 t0 speeds: 1.5-17 m/s)
    u = rng.random()
    flow = float(rng.uniform(2.0, 8.0) if u < 0.3 else (rng.uniform(8.0, 15.0) if u < 0.8 else rng.uniform(15.0, 25.0)))
    m.speed_limit = float(rng.uniform(max(flow, 20.0), max(flow + 2.0, 29.0)))
    m.tags["flow"] = flow
    block_m, overlap = draw_blocks(rng, r)
    lanes = add_road(m, axis, n, 0, w, shoulder_r, 0.0, block_m=block_m, inner_shoulder=inner, block_overlap_m=overlap)
    m.route_lane_ids = [i for j in lanes["fwd"] for i in j]
    ego_lane = int(rng.integers(0, n))
    m.route = lane_center(axis, ego_lane, w)
    m.ego_path = wander(rng, m.route)
    if rng.random() < 0.2:
        target = ego_lane - 1 if (ego_lane > 0 and (ego_lane == n - 1 or rng.random() < 0.5)) else ego_lane + 1
        s_lc = pre + float(rng.uniform(-15.0, 10.0))
        length = float(rng.uniform(40.0, 80.0))
        f = np.clip((axis.s - s_lc) / length, 0.0, 1.0)
        d = -(ego_lane + 0.5) * w + (ego_lane - target) * w * (3 * f**2 - 2 * f**3)
        m.ego_path = Path.from_points(axis.offset_points(d), axis.ds)
        m.tags["lane_change_target"] = target
    m.streams.append(Stream(m.ego_path, flow, "ego"))
    for j in range(n):
        lane_flow = flow * float(rng.uniform(0.8, 1.15))
        if j != ego_lane:
            m.streams.append(Stream(lane_center(axis, j, w), lane_flow, "same"))
        else:
            # vehicles behind the ego in its own lane (they are culled if they come close)
            m.streams.append(Stream(m.route, lane_flow, "follow"))
    m.ego_s0 = (pre - 40.0, pre + 40.0)
    if shoulder_r > 1.5 and rng.random() < 0.3:
        for sp in rng.uniform(pre - 10.0, pre + 100.0, int(rng.integers(2, 6))):
            p = axis.at(sp)
            nrm = np.array([-math.sin(p[2]), math.cos(p[2])])
            xy = p[:2] + nrm * (-(n * w) - shoulder_r / 2)
            m.static_spots.append((float(xy[0]), float(xy[1]), float(p[2])))
    m.command = STRAIGHT
    m.tags.update(lane_width=w, n_fwd=n, n_bwd=0)
    return m


BUILDERS = {
    "straight": lambda rng, r: build_road(rng, r, "straight"),
    "curve": lambda rng, r: build_road(rng, r, "curve"),
    "merge": lambda rng, r: build_road(rng, r, "merge"),
    "lane_change": lambda rng, r: build_road(rng, r, "lane_change"),
    "narrow": lambda rng, r: build_road(rng, r, "narrow"),
    "intersection": lambda rng, r: build_intersection(rng, r, "intersection"),
    "t_junction": lambda rng, r: build_intersection(rng, r, "t_junction"),
    "carpark": build_carpark,
    "highway": build_highway,
}
SCENE_TYPES = tuple(BUILDERS)
