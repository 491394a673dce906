"""Procedural maps: roads (straight, curved, merges), 4-way and T intersections, car parks.

Every builder returns a `SceneMap` in a world frame: the map polygons (ROADBLOCK, INTERSECTION,
CARPARK_AREA for drivability; LANE and LANE_CONNECTOR with ids for lane membership), the ego's
route (its lane ids and the dense route path that becomes the scene's centerline), the path the
expert drives, traffic streams for other vehicles, and spots for parked cars, static objects and
pedestrian crossings. Map parameters come from a `MapRanges` (the training ranges or the
harder held-out ones of the test-hard split).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from feax.data.synthetic.paths import Path, boundary_indices, strip_polygon, turn_segments
from feax.types import PolygonType

LEFT, STRAIGHT, RIGHT, UNKNOWN = 0, 1, 2, 3


@dataclass(frozen=True)
class MapRanges:
    """Ranges the map parameters are drawn from (uniform unless noted). Metres, m/s."""

    lane_width: tuple[float, float] = (3.1, 3.9)
    narrow_lane_width: tuple[float, float] = (2.9, 3.3)
    curve_radius: tuple[float, float] = (22.0, 400.0)  # log-uniform
    tight_curve_fraction: float = 0.55  # share of curves drawn from (curve_radius[0], 50)
    right_turn_radius: tuple[float, float] = (7.0, 14.0)  # intersection right-turn (curb) radius
    carpark_turn_radius: tuple[float, float] = (7.0, 10.0)
    carpark_aisle: tuple[float, float] = (6.0, 7.5)
    shoulder: tuple[float, float] = (0.0, 1.0)
    junction_shoulder: tuple[float, float] = (0.5, 1.5)
    traffic_density: float = 1.0  # scales the number of traffic vehicles


TRAIN_RANGES = MapRanges()
# held out: tighter turns, narrower lanes, denser traffic (outside the training ranges)
HARD_RANGES = MapRanges(
    lane_width=(2.75, 2.9),
    narrow_lane_width=(2.7, 2.85),
    curve_radius=(16.0, 22.0),
    tight_curve_fraction=1.0,
    right_turn_radius=(6.2, 7.0),
    carpark_turn_radius=(6.3, 7.0),
    carpark_aisle=(5.6, 6.0),
    shoulder=(0.0, 0.3),
    junction_shoulder=(0.2, 0.5),
    traffic_density=1.8,
)


class Stream:
    """A lane sequence traffic can drive: its dense path (built on first use), speed limit, kind.

    kind: "same" (ego direction), "oncoming", "cross" or "ego" (the ego's own path).
    """

    def __init__(self, path: Path | None, speed_limit: float, kind: str, make: Callable[[], Path] | None = None) -> None:
        self._path = path
        self._make = make
        self.speed_limit = speed_limit
        self.kind = kind

    @property
    def path(self) -> Path:
        # most junction movements never get a vehicle: their concatenated paths are built lazily
        if self._path is None:
            self._path = self._make()
        return self._path


@dataclass
class SceneMap:
    """A map around the ego route (world frame)."""

    kind: str
    polygons: list[tuple[int, int, np.ndarray]] = field(default_factory=list)  # (type, id, ring (K, 2))
    route_lane_ids: list[int] = field(default_factory=list)
    route: Path | None = None  # the route centerline
    ego_path: Path | None = None  # the path the expert tracks (route, or a lane change / merge)
    speed_limit: float = 13.0
    command: int = STRAIGHT
    streams: list[Stream] = field(default_factory=list)
    parking: list[tuple[float, float, float]] = field(default_factory=list)  # parked car poses
    static_spots: list[tuple[float, float, float]] = field(default_factory=list)  # cones / barriers
    crossings: list[tuple[float, float]] = field(default_factory=list)  # (route s, half road width)
    ego_s0: tuple[float, float] = (0.0, 0.0)  # range of the ego's route s at t0
    curve_radius: float = math.inf  # tightest radius on the route near the ego
    tags: dict[str, float] = field(default_factory=dict)
    _next_id: int = 1

    def new_id(self) -> int:
        self._next_id += 1
        return self._next_id

    def add(self, ptype: int, ring: np.ndarray) -> int:
        pid = self.new_id()
        self.polygons.append((ptype, pid, np.asarray(ring, np.float64)))
        return pid


def _u(a: float) -> np.ndarray:
    return np.array([math.cos(a), math.sin(a)])


def log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def reverse(path: Path) -> Path:
    return Path.from_points(path.xy[::-1].copy(), path.ds)


def add_road(
    m: SceneMap,
    axis: Path,
    n_fwd: int,
    n_bwd: int,
    width: float,
    shoulder_r: float = 0.0,
    shoulder_l: float = 0.0,
    block_m: float = 40.0,
    outer_offset: np.ndarray | None = None,
    lane_end_s: float | None = None,
) -> dict[str, list]:
    """Add a two-way road around `axis` (forward lanes right of it, backward lanes left).

    Args:
        outer_offset: optional (M,) lateral offset of the forward side's outer edge (negative),
            for merges where the outermost lane tapers away.
        lane_end_s: arc length where the outermost forward lane ends (merges).

    Returns:
        ``{"fwd": [[ids of lane j per block] for j], "bwd": [...], "blocks": [(s0, s1)]}`` and the
        forward/backward lane centre offsets.
    """
    n_blocks = max(1, int(math.ceil(axis.length / block_m)))
    edges = np.linspace(0.0, axis.length, n_blocks + 1)
    M = len(axis.xy)
    out_fwd = np.full(M, -(n_fwd * width + shoulder_r)) if outer_offset is None else outer_offset
    res: dict[str, list] = {"fwd": [[] for _ in range(n_fwd)], "bwd": [[] for _ in range(n_bwd)], "blocks": []}
    for b in range(n_blocks):
        s0, s1 = edges[b], edges[b + 1]
        idx = boundary_indices(axis, s0, s1)
        res["blocks"].append((s0, s1))
        m.add(PolygonType.ROADBLOCK, strip_polygon(axis, idx, out_fwd, 0.0))
        if n_bwd:
            m.add(PolygonType.ROADBLOCK, strip_polygon(axis, idx, 0.0, n_bwd * width + shoulder_l))
        for j in range(n_fwd):
            lo = -(j + 1) * width
            if j == n_fwd - 1 and outer_offset is not None:
                if lane_end_s is not None and s0 >= lane_end_s - 1e-6:
                    continue
                hi_idx = idx if lane_end_s is None else idx[axis.s[idx] <= lane_end_s + 1e-6]
                if lane_end_s is not None and hi_idx[-1] != int(round(min(s1, lane_end_s) / axis.ds)):
                    hi_idx = np.append(hi_idx, int(round(min(s1, lane_end_s) / axis.ds)))
                lo_arr = np.maximum(outer_offset + shoulder_r, -(j + 1) * width)
                if len(hi_idx) < 2:
                    continue
                ring = strip_polygon(axis, hi_idx, lo_arr, -j * width)
                # drop a degenerate tail where the taper closes the lane
                ring = _dedupe(ring)
                if len(ring) >= 3:
                    res["fwd"][j].append(m.add(PolygonType.LANE, ring))
                continue
            res["fwd"][j].append(m.add(PolygonType.LANE, strip_polygon(axis, idx, lo, -j * width)))
        for j in range(n_bwd):
            res["bwd"][j].append(m.add(PolygonType.LANE, strip_polygon(axis, idx, j * width, (j + 1) * width)))
    return res


def _dedupe(ring: np.ndarray, tol: float = 1e-3) -> np.ndarray:
    keep = [0]
    for i in range(1, len(ring)):
        if np.linalg.norm(ring[i] - ring[keep[-1]]) > tol:
            keep.append(i)
    if len(keep) > 1 and np.linalg.norm(ring[keep[-1]] - ring[keep[0]]) <= tol:
        keep.pop()
    return ring[keep]


def lane_center(axis: Path, j: int, width: float, forward: bool = True) -> Path:
    """Driving path of lane j (0 next to the axis) in the forward or backward direction."""
    if forward:
        return axis.offset(-(j + 0.5) * width)
    return reverse(axis.offset((j + 0.5) * width))


def _speed_for_radius(rng: np.random.Generator, radius: float) -> float:
    if radius < 50:
        return float(rng.uniform(8.0, 12.5))
    if radius < 200:
        return float(rng.uniform(11.0, 16.0))
    return float(rng.uniform(13.0, 22.0))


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
    lanes = add_road(m, axis, n_fwd, n_bwd, w, shoulder_r, shoulder_l, outer_offset=outer, lane_end_s=lane_end)
    m.route_lane_ids = [i for j in lanes["fwd"] for i in j]
    ego_lane = n_fwd - 1 if kind == "merge" else int(rng.integers(0, n_fwd))
    if kind == "lane_change":
        ego_lane = int(rng.integers(1, n_fwd)) if rng.random() < 0.5 else 0
    m.route = lane_center(axis, ego_lane, w)
    m.ego_path = m.route
    if kind == "merge":
        # the route follows the merging lane into its neighbour (lane change over the taper)
        s = axis.s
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
    m.tags.update(lane_width=w, n_fwd=n_fwd, n_bwd=n_bwd)
    return m


# --------------------------------------------------------------------------------------------
# Intersections: 4-way and T
# --------------------------------------------------------------------------------------------
def _fillet(center: np.ndarray, radius: float, d_from: np.ndarray, d_to: np.ndarray, max_seg_deg: float = 6.0) -> np.ndarray:
    """Arc points around `center` from direction d_from to d_to (the short way)."""
    a0 = math.atan2(d_from[1], d_from[0])
    a1 = math.atan2(d_to[1], d_to[0])
    da = (a1 - a0 + math.pi) % (2 * math.pi) - math.pi
    n = max(2, int(abs(math.degrees(da)) / max_seg_deg) + 1)
    a = a0 + da * np.linspace(0.0, 1.0, n)
    return center + radius * np.stack([np.cos(a), np.sin(a)], -1)


def build_intersection(rng: np.random.Generator, r: MapRanges, kind: str) -> SceneMap:
    """4-way (kind "intersection") or T junction (kind "t_junction"), ego turning or crossing."""
    m = SceneMap(kind=kind)
    w = float(rng.uniform(*r.lane_width))
    n = int(rng.choice([1, 2], p=[0.4, 0.6]))
    # curbside shoulders: the NAVSIM tracker follows 2 Hz poses through a 90 deg turn with up to
    # ~1 m of error, so junctions need the room that real ones have
    shoulder = float(rng.uniform(*r.junction_shoulder))
    W = n * w + shoulder
    c_out = (n - 0.5) * w
    R_right = float(rng.uniform(*r.right_turn_radius))
    S = R_right + c_out  # right turns from the outermost lane are concentric with the curb fillet
    La = 75.0
    if kind == "intersection":
        arms = [0.0, 0.5 * math.pi, math.pi, -0.5 * math.pi]
    else:
        missing = float(rng.choice([0.0, 0.5 * math.pi, -0.5 * math.pi]))
        arms = [a for a in (0.0, 0.5 * math.pi, math.pi, -0.5 * math.pi) if a != missing]
    arms = sorted(arms, key=lambda a: (a + 2 * math.pi) % (2 * math.pi))
    # intersection polygon: arm mouths joined by concave curb fillets (straight edge where an arm is missing)
    ring = []
    K = len(arms)
    for k, a in enumerate(arms):
        u, nk = _u(a), _u(a + 0.5 * math.pi)
        ring.append(S * u - W * nk)
        ring.append(S * u + W * nk)
        a_next = arms[(k + 1) % K]
        gap = (a_next - a) % (2 * math.pi)
        if abs(gap - 0.5 * math.pi) < 1e-6:
            un = _u(a_next)
            C = S * u + S * un
            arc = _fillet(C, S - W, -un, -u)
            ring.extend(arc[1:-1])
        # a gap of pi (missing arm) is a straight edge to the next mouth
    m.add(PolygonType.INTERSECTION, np.asarray(ring))
    speed = float(rng.uniform(8.0, 14.0))
    m.speed_limit = speed
    axes, lanes = {}, {}
    for a in arms:
        axis = Path.from_curvature((S * math.cos(a), S * math.sin(a), a), [(La, 0.0)])
        axes[a] = axis
        lanes[a] = add_road(m, axis, n, n, w, shoulder, shoulder, block_m=40.0)

    memo: dict[tuple[float, int, bool], Path] = {}

    def lane(a: float, j: int, forward: bool) -> Path:
        key = (a, j, forward)
        if key not in memo:
            memo[key] = lane_center(axes[a], j, w, forward=forward)
        return memo[key]

    def incoming(a: float, j: int) -> Path:
        return lane(a, j, False)

    def outgoing(a: float, j: int) -> Path:
        return lane(a, j, True)

    def connector(a_in: float, j_in: int, a_out: float, j_out: int) -> tuple[Path, int]:
        p0 = incoming(a_in, j_in)
        start = (p0.xy[-1, 0], p0.xy[-1, 1], a_in + math.pi)
        turn = ((a_out - (a_in + math.pi)) + math.pi) % (2 * math.pi) - math.pi
        c_in, c_o = (j_in + 0.5) * w, (j_out + 0.5) * w
        if abs(turn) < 1e-6:
            segs = [(2 * S, 0.0)]
            cmd = STRAIGHT
        else:
            # lines of the two lanes meet at distance (S -/+ offset) from both mouths
            if turn < 0:  # right
                a_len, b_len = S - c_o, S - c_in
                cmd = RIGHT
            else:
                a_len, b_len = S + c_o, S + c_in
                cmd = LEFT
            R = min(a_len, b_len)
            segs = turn_segments(a_len - R, turn, R, b_len - R)
        return Path.from_curvature(start, segs), cmd

    moves = {}
    for a_in in arms:
        for a_out in arms:
            if a_out == a_in:
                continue
            turn = ((a_out - (a_in + math.pi)) + math.pi) % (2 * math.pi) - math.pi
            if turn < -1e-6:
                pairs = [(n - 1, n - 1)]
            elif turn > 1e-6:
                pairs = [(0, 0)]
            else:
                pairs = [(j, j) for j in range(n)]
            ids, paths = [], []
            for ji, jo in pairs:
                path, cmd = connector(a_in, ji, a_out, jo)
                idx = boundary_indices(path, 0.0, path.length, sagitta_m=0.01)
                ids.append(m.add(PolygonType.LANE_CONNECTOR, strip_polygon(path, idx, -0.5 * w, 0.5 * w)))
                paths.append((ji, jo, path))
            moves[(a_in, a_out)] = (ids, paths, cmd)
    # the ego approaches from one arm and leaves by another
    a_in = float(rng.choice(arms))
    outs = [a for a in arms if a != a_in]
    # turns are where planners leave the road: 80 % of the drawn movements turn
    straight_out = [a for a in outs if abs(((a - a_in) % (2 * math.pi)) - math.pi) < 1e-6]
    w_out = np.array([0.2 if a in straight_out else 0.8 for a in outs])
    a_out = float(outs[int(rng.choice(len(outs), p=w_out / w_out.sum()))])
    ids, paths, cmd = moves[(a_in, a_out)]
    ji, jo, conn = paths[int(rng.integers(0, len(paths)))]
    m.command = cmd
    m.route = incoming(a_in, ji).concat(conn).concat(outgoing(a_out, jo))
    m.ego_path = m.route
    m.route_lane_ids = [i for j in lanes[a_in]["bwd"] for i in j] + ids + [i for j in lanes[a_out]["fwd"] for i in j]
    m.curve_radius = R_right if cmd == RIGHT else (S + 0.5 * w if cmd == LEFT else math.inf)
    L_in = incoming(a_in, ji).length
    m.ego_s0 = (L_in - 30.0, L_in + 0.6 * conn.length) if cmd == STRAIGHT else (L_in - 14.0, L_in + 0.5 * conn.length)
    m.tags.update(lane_width=w, n_fwd=n, turn_radius=m.curve_radius, mouth_s=L_in, conn_len=conn.length)
    m.streams.append(Stream(m.route, speed, "ego"))
    # other traffic: through and turning movements from the other arms, oncoming first
    for (ai, ao), (_, pths, c) in moves.items():
        if ai == a_in:
            continue
        for ji2, jo2, pth in pths:
            opp = abs(((ai - a_in) % (2 * math.pi)) - math.pi) < 1e-6
            make = (lambda ai=ai, ji2=ji2, pth=pth, ao=ao, jo2=jo2: incoming(ai, ji2).concat(pth).concat(outgoing(ao, jo2)))
            m.streams.append(Stream(None, speed, "oncoming" if opp else "cross", make=make))
    # leaving lanes of the exit arm carry same-direction traffic ahead of the ego
    for j in range(n):
        if j != jo:
            m.streams.append(Stream(outgoing(a_out, j), speed, "same"))
    # a crosswalk just past the junction, on the exit arm
    m.crossings.append((L_in + conn.length + 4.0, W + 1.0))
    return m


# --------------------------------------------------------------------------------------------
# Car parks
# --------------------------------------------------------------------------------------------
def build_carpark(rng: np.random.Generator, r: MapRanges) -> SceneMap:
    """A car park: a main aisle along +x, a cross aisle, bays with parked cars; slow 90 deg turns."""
    m = SceneMap(kind="carpark")
    aisle = float(rng.uniform(*r.carpark_aisle))
    bay = float(rng.uniform(5.0, 5.5))
    R = float(rng.uniform(*r.carpark_turn_radius))
    Xc = float(rng.uniform(25.0, 35.0))  # cross aisle centre
    x0, x1 = -45.0, Xc + aisle / 2 + bay + 30.0
    half = aisle / 2 + bay
    y_ext = 45.0
    ring = np.array([[x0, -half], [Xc - aisle / 2 - bay, -half], [Xc - aisle / 2 - bay, -y_ext], [Xc + aisle / 2 + bay, -y_ext],
                     [Xc + aisle / 2 + bay, -half], [x1, -half], [x1, half], [Xc + aisle / 2 + bay, half],
                     [Xc + aisle / 2 + bay, y_ext], [Xc - aisle / 2 - bay, y_ext], [Xc - aisle / 2 - bay, half], [x0, half]])
    m.add(PolygonType.CARPARK_AREA, ring)
    m.speed_limit = float(rng.uniform(3.0, 5.5))
    turn = int(rng.choice([LEFT, RIGHT, STRAIGHT], p=[0.45, 0.45, 0.1]))
    main = Path.from_curvature((x0, 0.0, 0.0), [(x1 - x0, 0.0)])
    idx = boundary_indices(main, 0.0, main.length)
    main_id = m.add(PolygonType.LANE, strip_polygon(main, idx, -aisle / 2, aisle / 2))
    cross = Path.from_curvature((Xc, -y_ext, 0.5 * math.pi), [(2 * y_ext, 0.0)])
    idx = boundary_indices(cross, 0.0, cross.length)
    cross_id = m.add(PolygonType.LANE, strip_polygon(cross, idx, -aisle / 2, aisle / 2))
    if turn == STRAIGHT:
        m.route = main
        m.route_lane_ids = [main_id]
        m.curve_radius = math.inf
    else:
        sign = 1.0 if turn == LEFT else -1.0
        pre = Xc - R - x0
        conn = Path.from_curvature((Xc - R, 0.0, 0.0), [(R * math.pi / 2, sign / R)], smooth_m=1.5)
        idx = boundary_indices(conn, 0.0, conn.length, sagitta_m=0.01)
        conn_id = m.add(PolygonType.LANE_CONNECTOR, strip_polygon(conn, idx, -aisle / 2, aisle / 2))
        exit_path = Path.from_curvature((Xc, sign * R, sign * 0.5 * math.pi), [(y_ext - R, 0.0)])
        m.route = main.sub(0.0, pre).concat(conn).concat(exit_path)
        m.route_lane_ids = [main_id, conn_id, cross_id]
        m.curve_radius = R
        m.tags["turn_s"] = pre
    m.command = turn
    m.ego_path = m.route
    m.streams.append(Stream(m.route, m.speed_limit, "ego"))
    m.streams.append(Stream(reverse(main), m.speed_limit, "oncoming"))
    # bays: parked cars (nose in), a few empty; keep the aisle crossing free
    for side in (-1.0, 1.0):
        xs = np.arange(x0 + 3.0, x1 - 2.0, float(rng.uniform(2.5, 2.8)))
        for x in xs:
            if abs(x - Xc) < aisle / 2 + bay + 1.5:
                continue
            if rng.random() < 0.78:
                m.parking.append((float(x + rng.normal(0, 0.1)), float(side * (aisle / 2 + bay / 2 + rng.normal(0, 0.1))), float(side * math.pi / 2 + rng.normal(0, 0.04))))
        ys = np.arange(half + 2.0, y_ext - 2.0, float(rng.uniform(2.5, 2.8)))
        for y in ys:
            for sy in (-1.0, 1.0):
                if rng.random() < 0.7:
                    m.parking.append((float(Xc + side * (aisle / 2 + bay / 2 + rng.normal(0, 0.1))), float(sy * y), float(rng.normal(0, 0.04))))
    m.ego_s0 = (max(5.0, m.tags.get("turn_s", 40.0) - 9.0), m.tags.get("turn_s", 40.0) + 2.0)
    m.crossings.append((m.tags.get("turn_s", 40.0) - 6.0, aisle / 2 + 0.5))
    m.tags.update(aisle=aisle, turn_radius=m.curve_radius)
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
}
SCENE_TYPES = tuple(BUILDERS)
