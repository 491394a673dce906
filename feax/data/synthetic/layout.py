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
