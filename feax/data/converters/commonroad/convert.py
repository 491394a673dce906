"""CommonRoad XML scenarios -> scene files, with recorded vehicles as ego.

The reader parses the CommonRoad XML format (2020a and the older 2018b layout of lanelets and
obstacles) with the standard library. commonroad-io is not needed: its current release pins
protobuf 3.20, which cannot coexist with feax's core dependencies (wandb needs protobuf >= 5),
so the format is read directly here and checked against commonroad-io in the tests where it
imports. Geometry needs shapely (`pip install "feax[commonroad]"`).

Per scene (ego = a recorded vehicle, t0 = one of its time steps; dt = 0.1 s):

- ego poses: the recorded box centre is taken as the Pacifica box centre, so the rear axle is
  1.461 m behind it along the heading; history at t0 - 1.5 ... t0 (every 5th step), expert at
  t0 + 0.5 ... t0 + 4.0 s; velocity (v, 0) in the body frame; acceleration (a, v * yaw rate),
  from the file when recorded, else by central differences.
- map: every lanelet whose polygon meets the +-`radius_m` square around the ego centre is a
  LANE (a LANE_CONNECTOR when an intersection lists it as a successor), with its lanelet id;
  their union, split into hole-free parts, is ROADBLOCK (ids above the largest lanelet id).
- route: the lanelets holding the ego centre from t0 - 1.5 to t0 + 5 s, plus the centerline's
  lanelets, plus their same-direction neighbours (NAVSIM's route covers whole roadblocks, so a
  lane change to a parallel lane stays on route).
- centerline: the t0 lanelet's centre line, extended backwards through predecessors and
  forwards through successors (preferring lanelets the ego traverses), densified to 1 m.
- agents: every other obstacle at t0 ... t0 + 5 s (51 steps); static obstacles at all steps.
- driving command: OpenScene's rule on the centerline (20 m look-ahead, +-2 m).

Scenes whose expert footprint leaves the drivable area are skipped with that reason, as are
egos without the 6.5 s of recorded states a scene needs.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from feax.data.converters.common import (
    ConversionSkip,
    PolygonSet,
    densify_path,
    driving_command_from_centerline,
    ego_rear_axle_from_center,
    expert_drivable_violations,
    hole_free_parts,
    path_headings,
    polygon_ring,
    report_path,
    scene_from_parts,
    write_converted,
    write_report,
)
from feax.data.converters.commonroad.scenario import (
    AGENT_STEPS,
    AGENT_TYPE_OF,
    FUTURE_STEPS,
    HISTORY_STEPS,
    VEHICLE_TYPES,
    CommonRoadScenario,
    Track,
    _shapely,
    read_commonroad_xml,
)
from feax.data.scene import Scene
from feax.geometry.se2 import poses_to_rel_np, rotate_np, to_rel_np, wrap_angle_np
from feax.types import NUM_AGENT_STEPS, PACIFICA, PolygonType


# --------------------------------------------------------------------------------------------
# Scene building
# --------------------------------------------------------------------------------------------
class _MapIndex:
    """Lanelet polygons (shapely) for point location."""

    def __init__(self, sc: CommonRoadScenario) -> None:
        Point, Polygon, _ = _shapely()
        import shapely  # optional: shapely

        self.sc = sc
        self.ids = list(sc.lanelets)
        self.polys = {}
        for lid, ll in sc.lanelets.items():
            p = Polygon(ll.ring)
            if not p.is_valid:
                p = shapely.make_valid(p)
            self.polys[lid] = p
        self.Point = Point

    def lanelet_at(self, xy: np.ndarray, heading: float, prefer: int | None = None) -> int | None:
        """The lanelet whose polygon contains `xy`; ties go to `prefer`, then the best-aligned centre line."""
        pt = self.Point(float(xy[0]), float(xy[1]))
        hits = [lid for lid in self.ids if self.polys[lid].contains(pt)]
        if not hits:
            return None
        if prefer in hits:
            return prefer
        best, best_err = hits[0], np.inf
        for lid in hits:
            c = self.sc.lanelets[lid].center
            i = int(np.argmin(np.hypot(*(c - xy).T)))
            h = path_headings(c)[i]
            err = abs(float(wrap_angle_np(h - heading)))
            if err < best_err:
                best, best_err = lid, err
        return best


def _chain(
    sc: CommonRoadScenario, start: int, traversed: Sequence[int], origin_xy: np.ndarray, ahead_m: float, behind_m: float
) -> list[int]:
    """Lanelet ids along the centre line: predecessors until `behind_m` behind the ego, successors until `ahead_m` ahead."""
    lls = sc.lanelets
    trav = set(traversed)

    def pick(cands: list[int]) -> int | None:
        cands = [c for c in cands if c in lls]
        if not cands:
            return None
        for c in cands:
            if c in trav:
                return c
        return cands[0]

    chain = [start]
    seen = {start}

    def dist_from(lid: int, end: bool) -> float:
        c = lls[lid].center
        return float(np.hypot(*(c[-1 if end else 0] - origin_xy)))

    while dist_from(chain[0], end=False) < behind_m:
        p = pick(lls[chain[0]].predecessors)
        if p is None or p in seen:
            break
        chain.insert(0, p)
        seen.add(p)
    while dist_from(chain[-1], end=True) < ahead_m:
        s = pick(lls[chain[-1]].successors)
        if s is None or s in seen:
            break
        chain.append(s)
        seen.add(s)
    return chain


def _same_direction_neighbours(sc: CommonRoadScenario, ids: Iterable[int]) -> set[int]:
    out = set(ids)
    todo = list(out)
    while todo:
        ll = sc.lanelets.get(todo.pop())
        if ll is None:
            continue
        for adj in (ll.adjacent_left, ll.adjacent_right):
            if adj is not None and adj[1] and adj[0] in sc.lanelets and adj[0] not in out:
                out.add(adj[0])
                todo.append(adj[0])
    return out


def _yaw_rate_and_accel(track: Track, i: int, dt: float) -> tuple[float, float]:
    """(dv/dt, yaw rate) at state i by central differences (one-sided at the ends)."""
    j0, j1 = max(i - 1, 0), min(i + 1, len(track.steps) - 1)
    if j1 == j0:
        return 0.0, 0.0
    span = (track.steps[j1] - track.steps[j0]) * dt
    yaw_rate = float(wrap_angle_np(track.heading[j1] - track.heading[j0])) / span
    sp = track.speed
    dv = 0.0 if np.isnan(sp[j1]) or np.isnan(sp[j0]) else (sp[j1] - sp[j0]) / span
    return float(dv), yaw_rate


def _speeds(track: Track, dt: float) -> np.ndarray:
    """Recorded speeds, or finite-difference speeds where the file records none."""
    sp = track.speed.copy()
    if np.isnan(sp).any() and len(track.steps) > 1:
        d = np.gradient(track.xy, track.steps * dt, axis=0)
        fd = np.hypot(d[:, 0], d[:, 1])
        sp = np.where(np.isnan(sp), fd, sp)
    return np.nan_to_num(sp)


def build_scene(
    sc: CommonRoadScenario,
    ego_id: int,
    t0: int,
    radius_m: float = 100.0,
    index: _MapIndex | None = None,
    gap_m: float = 0.05,
    min_map_ahead_m: float = 5.0,
) -> Scene:
    """One scene with obstacle `ego_id` as ego at time step `t0`. Raises ConversionSkip.

    Args:
        radius_m: half-size of the square around the ego centre whose lanelets are kept.
        gap_m: gaps between lanelets narrower than 2 * gap_m are closed in the ROADBLOCK union.
        min_map_ahead_m: the road must reach this far beyond the front bumper at the expert's last pose.
    """
    Point, Polygon, unary_union = _shapely()
    index = index or _MapIndex(sc)
    by_id = {t.id: t for t in sc.tracks}
    ego = by_id.get(ego_id)
    if ego is None:
        raise ConversionSkip(f"no obstacle {ego_id}")
    if abs(sc.dt - 0.1) > 1e-9:
        raise ConversionSkip(f"time step {sc.dt} s; the scene format's grids need 0.1 s")
    if ego.static or ego.type not in VEHICLE_TYPES:
        raise ConversionSkip(f"obstacle {ego_id} is a {'static ' if ego.static else ''}{ego.type}, not a vehicle")
    need = np.arange(t0 - HISTORY_STEPS, t0 + FUTURE_STEPS + 1)
    found = [ego.index(int(k)) for k in need]
    if any(i is None for i in found):
        raise ConversionSkip(f"ego {ego_id} is not recorded over steps {need[0]}..{need[-1]}")
    if t0 + AGENT_STEPS >= sc.num_steps:
        raise ConversionSkip(f"the scenario ends at step {sc.num_steps - 1}, before t0 + 5 s = {t0 + AGENT_STEPS}")
    idx = np.asarray(found)
    rear = ego_rear_axle_from_center(ego.xy[idx], ego.heading[idx])
    poses = np.concatenate([rear, ego.heading[idx, None]], 1)  # (56, 3) global rear axle
    i0 = HISTORY_STEPS
    origin = poses[i0]
    rel = poses_to_rel_np(poses, origin)
    history = rel[[0, 5, 10, 15]]
    history[-1] = 0.0
    future = rel[i0 + 5 :: 5][:8]
    k0 = int(idx[i0])
    speeds = _speeds(ego, sc.dt)
    dv, yaw_rate = _yaw_rate_and_accel(ego, k0, sc.dt)
    v = float(speeds[k0])
    a_long = float(ego.accel[k0]) if np.isfinite(ego.accel[k0]) else dv
    center_xy = ego.xy[k0]

    # -- map: lanelets near the ego, their union as ROADBLOCK
    half = float(radius_m)
    box = Polygon(
        [
            (center_xy[0] - half, center_xy[1] - half),
            (center_xy[0] + half, center_xy[1] - half),
            (center_xy[0] + half, center_xy[1] + half),
            (center_xy[0] - half, center_xy[1] + half),
        ]
    )
    near = [lid for lid in index.ids if index.polys[lid].intersects(box)]
    if not near:
        raise ConversionSkip("no lanelet within the map radius")
    polys = PolygonSet()
    union = unary_union([index.polys[lid] for lid in near])
    # neighbouring lanelets' bounds differ by millimetres in recorded maps, leaving long thin
    # slivers that would be holes; a morphological closing fills gaps narrower than 2 * gap_m
    union = union.buffer(gap_m, join_style=2).buffer(-gap_m, join_style=2)
    next_id = max(sc.lanelets) + 1
    for part in hole_free_parts(union):
        if polys.add(to_rel_np(polygon_ring(part), origin), PolygonType.ROADBLOCK, next_id):
            next_id += 1
    for lid in near:
        ptype = PolygonType.LANE_CONNECTOR if lid in sc.connector_ids else PolygonType.LANE
        ring = sc.lanelets[lid].ring
        keep = np.concatenate([[True], np.any(np.diff(ring, axis=0) != 0, axis=1)])
        polys.add(to_rel_np(ring[keep], origin), ptype, lid)

    # -- route: lanelets the ego centre traverses from t0 - 1.5 s to t0 + 5 s
    traversed: list[int] = []
    prev = None
    for k in range(t0 - HISTORY_STEPS, t0 + AGENT_STEPS + 1):
        i = ego.index(k)
        if i is None:
            continue
        at = index.lanelet_at(ego.xy[i], float(ego.heading[i]), prefer=prev)
        if at is not None and at != prev:
            traversed.append(at)
            prev = at
    start = index.lanelet_at(center_xy, float(ego.heading[k0]))
    if start is None:
        raise ConversionSkip(f"ego {ego_id} centre is in no lanelet at t0")
    chain = _chain(
        sc, start, traversed, ego_rear_axle_from_center(center_xy, ego.heading[k0]), ahead_m=120.0, behind_m=20.0
    )
    route = _same_direction_neighbours(sc, list(traversed) + chain)
    present = set(near)
    route_ids = [lid for lid in near if lid in route and lid in present]
    center = np.concatenate([sc.lanelets[lid].center for lid in chain])
    center_path = np.concatenate([center, path_headings(center)[:, None]], 1)
    center_rel = densify_path(poses_to_rel_np(center_path, origin), 1.0)

    # -- agents: every other obstacle over t0 .. t0 + 5 s
    boxes, valid, types, vels, ids = [], [], [], [], []
    steps = np.arange(t0, t0 + AGENT_STEPS + 1)
    for tr in sc.tracks:
        if tr.id == ego_id or tr.type not in AGENT_TYPE_OF:
            continue
        if tr.static:
            rows = np.zeros(len(steps), np.int64)
            m = np.ones(len(steps), bool)
        else:
            pos = np.searchsorted(tr.steps, steps)
            rows = np.minimum(pos, len(tr.steps) - 1)
            m = tr.steps[rows] == steps
        if not m.any():
            continue
        b = np.zeros((NUM_AGENT_STEPS, 5))
        b[m, :2] = to_rel_np(tr.xy[rows[m]], origin)
        b[m, 2] = wrap_angle_np(tr.heading[rows[m]] - origin[2])
        b[m, 3], b[m, 4] = tr.length, tr.width
        first = rows[int(np.argmax(m))]
        speed = 0.0 if tr.static else float(_speeds(tr, sc.dt)[first])
        h = float(tr.heading[first])
        boxes.append(b)
        valid.append(m)
        types.append(AGENT_TYPE_OF[tr.type])
        vels.append(rotate_np(np.array([speed * np.cos(h), speed * np.sin(h)]), -float(origin[2])))
        ids.append(tr.id)
    n = len(ids)
    scene = scene_from_parts(
        token=f"{sc.benchmark_id}_ego{ego_id}_t{t0}",
        log_name=sc.benchmark_id,
        ego_history=history.astype(np.float32),
        ego_velocity=np.array([v, 0.0], np.float32),
        ego_acceleration=np.array([a_long, v * yaw_rate], np.float32),
        driving_command=driving_command_from_centerline(center_rel),
        expert_future=future.astype(np.float32),
        **polys.arrays(),
        route_lane_ids=np.asarray(route_ids, np.int64),
        centerline=center_rel.astype(np.float32),
        agent_boxes=(np.stack(boxes, 1) if n else np.zeros((NUM_AGENT_STEPS, 0, 5))).astype(np.float32),
        agent_valid=np.stack(valid, 1) if n else np.zeros((NUM_AGENT_STEPS, 0), bool),
        agent_types=np.asarray(types, np.int8),
        agent_velocity=np.asarray(vels, np.float32).reshape(n, 2),
        agent_ids=np.asarray(ids, np.int64),
    )
    bad = expert_drivable_violations(scene)
    if bad:
        raise ConversionSkip(
            f"expert footprint leaves the drivable area at t = {', '.join(f'{t:+.1f}' for t in bad)} s"
        )
    # recorded maps are cut a little beyond the recording area; an expert arriving at the cut
    # would leave the map in the scorer's tracking simulation, which slightly overshoots
    xf, yf, hf = (float(v) for v in scene.expert_future[-1])
    ahead = PACIFICA.front_length + min_map_ahead_m
    tip = Point(xf + ahead * np.cos(hf), yf + ahead * np.sin(hf))
    if not any(
        Polygon(scene.polygon(i)).contains(tip)
        for i in range(scene.num_polygons)
        if scene.polygon_types[i] == PolygonType.ROADBLOCK
    ):
        raise ConversionSkip(f"the map ends less than {min_map_ahead_m:g} m ahead of the expert's final pose")
    return scene


def ego_candidates(sc: CommonRoadScenario, stride: int = 20) -> list[tuple[int, int]]:
    """(ego id, t0 step) pairs: every recorded vehicle at t0 = first feasible step, then every `stride` steps."""
    out: list[tuple[int, int]] = []
    last_t0 = sc.num_steps - 1 - AGENT_STEPS
    for tr in sc.tracks:
        if tr.static or tr.type not in VEHICLE_TYPES:
            continue
        lo = max(int(tr.steps[0]) + HISTORY_STEPS, HISTORY_STEPS)
        hi = min(int(tr.steps[-1]) - FUTURE_STEPS, last_t0)
        out.extend((tr.id, t0) for t0 in range(lo, hi + 1, max(1, stride)))
    return out


def convert_scenario(
    path: str | os.PathLike,
    stride: int = 20,
    radius_m: float = 100.0,
    max_scenes: int | None = None,
    gap_m: float = 0.05,
) -> tuple[list[Scene], list[tuple[str, str]]]:
    """All scenes of one CommonRoad file: (scenes, [(candidate token, skip reason)])."""
    sc = read_commonroad_xml(path)
    index = _MapIndex(sc)
    scenes, skipped = [], []
    for ego_id, t0 in ego_candidates(sc, stride):
        token = f"{sc.benchmark_id}_ego{ego_id}_t{t0}"
        try:
            scenes.append(build_scene(sc, ego_id, t0, radius_m, index, gap_m))
        except ConversionSkip as exc:
            skipped.append((token, str(exc)))
        if max_scenes is not None and len(scenes) >= max_scenes:
            break
    if not scenes and not skipped:
        skipped.append(
            (
                sc.benchmark_id,
                f"no recorded vehicle spans the {HISTORY_STEPS + AGENT_STEPS + 1} steps a scene needs (scenario has {sc.num_steps})",
            )
        )
    return scenes, skipped


def convert_commonroad_file(
    path: str | os.PathLike,
    out_dir: str | os.PathLike,
    stride: int = 20,
    radius_m: float = 100.0,
    max_scenes: int | None = None,
    gap_m: float = 0.05,
) -> dict:
    """Convert one file into `<out_dir>/<stem>.npz` (a shard) and its report; returns the report."""

    path = Path(path)
    out_dir = Path(out_dir)
    scenes, skipped = convert_scenario(path, stride, radius_m, max_scenes, gap_m)
    unit = path.stem
    shard = None
    if scenes:
        shard = str(write_converted(out_dir / f"{unit}.npz", scenes))
    report = {
        "unit": unit,
        "source": str(path),
        "shard": shard,
        "converted": [s.token for s in scenes],
        "skipped": [list(s) for s in skipped],
    }
    write_report(report_path(out_dir, unit), report)
    return report
