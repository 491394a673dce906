"""The map model of the synthetic generator: map ranges, traffic streams, `SceneMap`, drawing helpers.

The builders (`feax.data.synthetic.maps`: roads; `feax.data.synthetic.junctions`: intersections
and car parks) fill a `SceneMap`:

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

from feax.data.synthetic.paths import (
    Path,
    boundary_indices,
    strip_polygon,
)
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
    # multi-lane one-way carriageways (measured: US-101 lanelets 3.3-3.84 m, p5-p95)
    highway_lane_width: tuple[float, float] = (3.3, 3.9)
    # roadblock pieces: lengths along the road, and how far neighbouring pieces overlap
    block_length: tuple[float, float] = (20.0, 80.0)
    block_overlap: tuple[float, float] = (0.3, 3.0)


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
    highway_lane_width=(2.75, 2.9),
)


class Stream:
    """A lane sequence traffic can drive: its dense path (built on first use), speed limit, kind.

    kind: "same" (ego direction), "oncoming", "cross" or "ego" (the ego's own path).
    """

    def __init__(
        self, path: Path | None, speed_limit: float, kind: str, make: Callable[[], Path] | None = None
    ) -> None:
        self._path = path
        self._make = make
        self.speed_limit = speed_limit
        self.kind = kind

    @property
    def path(self) -> Path:
        # most junction movements never get a vehicle: their concatenated paths are built lazily
        if self._path is None:
            assert self._make is not None, "a Stream needs a path or a make()"
            self._path = self._make()
        return self._path


@dataclass
class SceneMap:
    """A map around the ego route (world frame)."""

    kind: str
    polygons: list[tuple[int, int, np.ndarray]] = field(default_factory=list)  # (type, id, ring (V, 2))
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
    inner_shoulder: float = 0.0,
    block_overlap_m: float = 0.0,
) -> dict[str, list]:
    """Add a two-way road around `axis` (forward lanes right of it, backward lanes left).

    Args:
        outer_offset: optional (M,) lateral offset of the forward side's outer edge (negative),
            for merges where the outermost lane tapers away.
        lane_end_s: arc length where the outermost forward lane ends (merges).
        inner_shoulder: drivable width left of the axis on a one-way road (``n_bwd == 0``):
            the median side of a divided carriageway.
        block_overlap_m: each ROADBLOCK piece reaches this far into its neighbours (real
            converters' drivable pieces overlap); lanes still abut.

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
        bidx = idx
        if block_overlap_m > 0.0:
            bidx = boundary_indices(axis, s0 - (block_overlap_m if b else 0.0), s1 + block_overlap_m)
        m.add(PolygonType.ROADBLOCK, strip_polygon(axis, bidx, out_fwd, 0.0 if n_bwd else inner_shoulder))
        if n_bwd:
            m.add(PolygonType.ROADBLOCK, strip_polygon(axis, bidx, 0.0, n_bwd * width + shoulder_l))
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


def draw_blocks(rng: np.random.Generator, r: MapRanges) -> tuple[float, float]:
    """(block length, overlap) of a road's ROADBLOCK pieces: abutting pieces of a drawn length
    (40 %), overlapping pieces (40 %) or one piece per direction over the whole road (20 %)."""
    u = rng.random()
    length = float(rng.uniform(*r.block_length))
    if u < 0.4:
        return length, 0.0
    if u < 0.8:
        return length, float(rng.uniform(*r.block_overlap))
    return 1e9, 0.0


def add_edge_pieces(
    m: SceneMap, rng: np.random.Generator, axis: Path, edge: Callable[[float], float], s_lo: float, s_hi: float
) -> None:
    """Drivable pieces off a road edge whose outlines run across the lanes: bays and driveways
    (ROADBLOCK trapezoids, 3-9 m wide, 2-6 m deep, flared) or a car park beside the road
    (CARPARK_AREA, 12-35 m by 8-25 m, a few parked cars).

    Args:
        edge: s -> signed lateral offset of the road edge at arc length s (negative: right side);
            the piece extends away from the road.
        s_lo, s_hi: the stretch of `axis` the pieces are placed on.
    """
    for _ in range(int(rng.integers(1, 4))):
        sc = float(rng.uniform(s_lo, s_hi))
        d0 = edge(sc)
        side = -1.0 if d0 < 0 else 1.0
        if rng.random() < 0.3:
            along, depth, kind = float(rng.uniform(12.0, 35.0)), float(rng.uniform(8.0, 25.0)), PolygonType.CARPARK_AREA
            far = along * float(rng.uniform(0.8, 1.2))
        else:
            along, depth, kind = float(rng.uniform(3.0, 9.0)), float(rng.uniform(2.0, 6.0)), PolygonType.ROADBLOCK
            far = along * float(rng.uniform(0.4, 1.0))
        # corners (s, lateral offset): the mouth overlaps the road by 0.3 m
        pts = [(sc - along / 2, d0 - side * 0.3), (sc + along / 2, d0 - side * 0.3)]
        pts += [(sc + far / 2, d0 + side * depth), (sc - far / 2, d0 + side * depth)]
        ring = []
        for s_, d_ in pts:
            p = axis.at(s_)
            ring.append(p[:2] + d_ * np.array([-math.sin(p[2]), math.cos(p[2])]))
        m.add(kind, np.asarray(ring))
        if kind == PolygonType.CARPARK_AREA:
            p = axis.at(sc)
            n = np.array([-math.sin(p[2]), math.cos(p[2])])
            t = np.array([math.cos(p[2]), math.sin(p[2])])
            for _ in range(int(rng.integers(0, 6))):
                a, b = float(rng.uniform(-0.35, 0.35)) * far, d0 + side * float(rng.uniform(3.0, max(3.5, depth - 3.0)))
                xy = p[:2] + a * t + b * n
                m.parking.append((float(xy[0]), float(xy[1]), float(p[2] + side * math.pi / 2 + rng.normal(0, 0.1))))
