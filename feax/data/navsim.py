"""NAVSIM / OpenScene logs + nuPlan GeoPackage maps -> scene files, without nuplan-devkit or navsim.

Follows `shared/specs/navsim-data.md` (cited as §N): the 14-frame windows of each log pickle
(§2.6), ego history / expert future / 10 Hz agents (§2.3, §4.6), and the metric cache's map
objects: corrected route (§4.2), drivable polygons within 100 m of the ego centre (§4.3),
starting lane (§4.4), Dijkstra centerline (§4.5) and speed limit (§4.8). Maps are read with
pyogrio / geopandas / shapely (`pip install "feax[navsim]"`), reprojected to the map's
`meta.projectedCoordSystem` (§3.1); all global arithmetic is float64 (§0).

Output per log: `<out>/<log_name>.npz`, a shard of the log's scenes with the optional
`camera_paths` key ((S, 8) str, channels CAM_F0, CAM_L0, CAM_L1, CAM_L2, CAM_R0, CAM_R1,
CAM_R2, CAM_B0, paths relative to `sensor_blobs/<split>/` as stored in the log), and
`<out>/<log_name>.report.json` listing converted tokens, skipped tokens with their reason, and
warnings. Nothing here reproduces the PDM-Closed reference (§4.7): the scorer computes it when
the optional `reference_trajectory` key is absent.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import pickle
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from feax.data.convert_common import (
    CAMERA_CHANNELS,
    ConversionSkip,
    PolygonSet,
    densify_path,
    expert_drivable_violations,
    hole_free_parts,
    path_headings,
    polygon_ring,
    poses_to_rel,
    report_path,
    rotate,
    run_conversion,
    scene_from_parts,
    to_rel,
    wrap_angle,
    write_converted,
    write_report,
)
from feax.data.scene import Scene
from feax.types import NUM_AGENT_STEPS, PACIFICA, AgentType, PolygonType

EXTRA_HINT = 'pip install "feax[navsim]"'
MAP_LOCATIONS = ("sg-one-north", "us-ma-boston", "us-nv-las-vegas-strip", "us-pa-pittsburgh-hazelwood")
LOCATION_ALIASES = {"las_vegas": "us-nv-las-vegas-strip"}
NUM_FRAMES = 14
CURRENT = 3  # index of t0 in the window
FRAME_DT_US = 500_000
REQUIRED_LAYERS = (
    "lanes_polygons",
    "lane_groups_polygons",
    "lane_connectors",
    "gen_lane_connectors_scaled_width_polygons",
    "lane_group_connectors",
    "baseline_paths",
    "intersections",
    "carpark_areas",
)
FRAME_KEYS = ("token", "timestamp", "log_name", "map_location", "roadblock_ids", "ego2global_translation", "ego2global_rotation", "ego_dynamic_state", "driving_command")
BOX_TYPES = {
    "vehicle": AgentType.VEHICLE,
    "pedestrian": AgentType.PEDESTRIAN,
    "bicycle": AgentType.BICYCLE,
    "traffic_cone": AgentType.TRAFFIC_CONE,
    "barrier": AgentType.BARRIER,
    "czone_sign": AgentType.CZONE_SIGN,
    "generic_object": AgentType.GENERIC_OBJECT,
}
# navsim-data §4.2-4.5 constants
CANDIDATE_RADIUS_M = 1.0
CANDIDATE_HEADING_ERR = math.pi / 4
CANDIDATE_DISPLACEMENT_M = 3.0
BACKWARD_DEPTH = 15
FORWARD_DEPTH = 30
LOOP_OVERLAP_M2 = 1.0
DRIVABLE_RADIUS_M = 100.0
CENTERLINE_SEARCH_DEPTH = 30
BFS_BUDGET = 200_000  # node expansions; navsim's search has no visited set and no bound


class NavsimFormatError(ValueError):
    """A log pickle or map file breaks the documented format. The message names file and key."""


def _geo():
    try:
        import pyogrio  # noqa: F401
        import shapely  # noqa: F401
    except ImportError as exc:
        raise ImportError(f"the NAVSIM converter needs pyogrio, geopandas and shapely ({exc.name} is missing): {EXTRA_HINT}") from None
    try:
        import geopandas  # noqa: F401
    except ImportError:
        raise ImportError(f"the NAVSIM converter needs geopandas: {EXTRA_HINT}") from None


# --------------------------------------------------------------------------------------------
# Logs
# --------------------------------------------------------------------------------------------
def quaternion_yaw(q: Sequence[float]) -> float:
    """Yaw of a (w, x, y, z) quaternion as pyquaternion computes it (§2.3): normalise, then
    atan2(2 (w z - x y), 1 - 2 (y^2 + z^2)). Note the minus sign on x y."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n == 0:
        raise ValueError("zero quaternion")
    w, x, y, z = w / n, x / n, y / n, z / n
    return math.atan2(2.0 * (w * z - x * y), 1.0 - 2.0 * (y * y + z * z))


def load_log(path: str | os.PathLike) -> list[dict]:
    """Unpickle one OpenScene log: a list of frame dicts in time order (§2.1)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            frames = pickle.load(fh)
    except FileNotFoundError:
        raise NavsimFormatError(f"{path}: no such log file") from None
    except Exception as exc:
        raise NavsimFormatError(f"{path}: not a readable log pickle ({type(exc).__name__}: {exc})") from None
    if not isinstance(frames, list) or not all(isinstance(f, dict) for f in frames):
        raise NavsimFormatError(f"{path}: expected a list of frame dicts, got {type(frames).__name__}")
    for i, f in enumerate(frames):
        missing = [k for k in FRAME_KEYS if k not in f]
        if missing:
            raise NavsimFormatError(f"{path}: frame {i} (token {f.get('token')!r}) lacks key(s) {', '.join(missing)}")
    return frames


def token_to_int64(token: str) -> int:
    """A track token as int64: 16 hex chars reinterpreted in two's complement (§2.3); other
    strings hashed (blake2b, 8 bytes)."""
    t = str(token)
    if len(t) == 16:
        try:
            return int(np.array([int(t, 16)], np.uint64).view(np.int64)[0])
        except ValueError:
            pass
    return int(np.frombuffer(hashlib.blake2b(t.encode(), digest_size=8).digest(), np.int64)[0])


def frame_pose(frame: dict) -> np.ndarray:
    """(x, y, yaw) of the rear axle in the global frame, float64."""
    t = np.asarray(frame["ego2global_translation"], np.float64)
    return np.array([t[0], t[1], quaternion_yaw(frame["ego2global_rotation"])])


def read_scene_filter(path: str | os.PathLike | None) -> dict:
    """A navsim scene filter YAML (keys tokens, log_names, frame_interval, has_route) or a
    plain text token list, one token a line ('#' comments allowed)."""
    if path is None:
        return {}
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"scene filter {path} does not exist")
    if path.suffix in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise NavsimFormatError(f"scene filter {path}: invalid YAML ({exc})") from None
        if not isinstance(data, dict):
            raise NavsimFormatError(f"scene filter {path}: expected a mapping with key 'tokens'")
        out = {}
        for key in ("tokens", "log_names"):
            if data.get(key) is not None:
                if not isinstance(data[key], list):
                    raise NavsimFormatError(f"scene filter {path}: key {key!r} must be a list")
                out[key] = [str(t) for t in data[key]]
        for key in ("frame_interval", "has_route"):
            if data.get(key) is not None:
                out[key] = data[key]
        return out
    toks = [ln.split("#")[0].strip() for ln in path.read_text().splitlines()]
    return {"tokens": [t for t in toks if t]}


# --------------------------------------------------------------------------------------------
# Maps
# --------------------------------------------------------------------------------------------
def _int_or_none(v) -> int | None:
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(f) else int(f)


@dataclass
class LaneObj:
    """A LANE or LANE_CONNECTOR: polygon, baseline (vertices + nuPlan headings), graph."""

    kind: int  # PolygonType.LANE or LANE_CONNECTOR
    id: int
    roadblock_id: int
    polygon: object
    baseline: np.ndarray | None = None  # (n, 3) x, y, heading
    speed_limit: float = float("nan")
    outgoing: list = field(default_factory=list)  # LaneObj
    incoming: list = field(default_factory=list)

    @property
    def key(self) -> tuple[int, int]:
        return (self.kind, self.id)

    @property
    def length(self) -> float:
        b = self.baseline
        return float(np.hypot(*np.diff(b[:, :2], axis=0).T).sum()) if b is not None and len(b) > 1 else 0.0


@dataclass
class BlockObj:
    """A ROADBLOCK (lane group) or ROADBLOCK_CONNECTOR (lane-group connector)."""

    kind: str  # "roadblock" or "connector"
    id: int
    polygon: object
    interior: list = field(default_factory=list)  # LaneObj in layer row order
    outgoing: list = field(default_factory=list)  # BlockObj
    incoming: list = field(default_factory=list)


class NuPlanMap:
    """The vector layers of one nuPlan map.gpkg that the metric cache uses (§3), in UTM."""

    def __init__(self, gpkg: str | os.PathLike) -> None:
        _geo()
        import pyogrio
        import shapely

        self.path = Path(gpkg)
        if not self.path.exists():
            raise NavsimFormatError(f"map file {self.path} does not exist")
        try:
            layers = {str(n) for n, _ in pyogrio.list_layers(self.path)}
        except Exception as exc:
            raise NavsimFormatError(f"{self.path}: not a readable GeoPackage ({exc})") from None
        missing = [n for n in REQUIRED_LAYERS + ("meta",) if n not in layers]
        if missing:
            raise NavsimFormatError(f"{self.path}: missing layer(s) {', '.join(missing)}")
        meta = pyogrio.read_dataframe(self.path, layer="meta", read_geometry=False)
        if "key" not in meta.columns or "value" not in meta.columns:
            raise NavsimFormatError(f"{self.path}: layer 'meta' needs columns 'key' and 'value'")
        kv = dict(zip(meta["key"].astype(str), meta["value"].astype(str)))
        if "projectedCoordSystem" not in kv:
            raise NavsimFormatError(f"{self.path}: layer 'meta' has no row with key 'projectedCoordSystem'")
        self.crs = kv["projectedCoordSystem"]
        self.warnings: list[str] = []
        df = {name: self._layer(name) for name in REQUIRED_LAYERS}

        def geom_of(name: str):
            return list(df[name].geometry.values)

        # -- lanes and lane connectors
        self.lanes: dict[int, LaneObj] = {}
        for fid, row, poly in zip(df["lanes_polygons"].index, df["lanes_polygons"].itertuples(index=False), geom_of("lanes_polygons")):
            rb = _int_or_none(getattr(row, "lane_group_fid", None))
            self.lanes[int(fid)] = LaneObj(PolygonType.LANE, int(fid), -1 if rb is None else rb, poly, speed_limit=_float(getattr(row, "speed_limit_mps", None)))
        conn_poly = {}
        gdf = df["gen_lane_connectors_scaled_width_polygons"]
        for row, poly in zip(gdf.itertuples(index=False), geom_of("gen_lane_connectors_scaled_width_polygons")):
            cid = _int_or_none(getattr(row, "lane_connector_fid", None))
            if cid is not None:
                conn_poly.setdefault(cid, poly)
        self.connectors: dict[int, LaneObj] = {}
        conn_rows = []
        for fid, row in zip(df["lane_connectors"].index, df["lane_connectors"].itertuples(index=False)):
            cid = int(fid)
            rb = _int_or_none(getattr(row, "lane_group_connector_fid", None))
            if cid not in conn_poly:
                self.warnings.append(f"lane connector {cid} has no polygon in gen_lane_connectors_scaled_width_polygons")
            self.connectors[cid] = LaneObj(PolygonType.LANE_CONNECTOR, cid, -1 if rb is None else rb, conn_poly.get(cid), speed_limit=_float(getattr(row, "speed_limit_mps", None)))
            conn_rows.append((cid, _int_or_none(getattr(row, "exit_lane_fid", None)), _int_or_none(getattr(row, "entry_lane_fid", None))))
        self._conn_lines = geom_of("lane_connectors")
        for cid, exit_lane, entry_lane in conn_rows:  # §3.5: exit = predecessor, entry = successor
            c = self.connectors[cid]
            if exit_lane in self.lanes:
                c.incoming.append(self.lanes[exit_lane])
                self.lanes[exit_lane].outgoing.append(c)
            if entry_lane in self.lanes:
                c.outgoing.append(self.lanes[entry_lane])
                self.lanes[entry_lane].incoming.append(c)
        bdf = df["baseline_paths"]
        for row, line in zip(bdf.itertuples(index=False), geom_of("baseline_paths")):
            xy = np.asarray(line.coords, np.float64)[:, :2]
            path = np.concatenate([xy, path_headings(xy)[:, None]], 1)
            lid, cid = _int_or_none(getattr(row, "lane_fid", None)), _int_or_none(getattr(row, "lane_connector_fid", None))
            target = self.lanes.get(lid) if lid is not None else self.connectors.get(cid) if cid is not None else None
            if target is not None and target.baseline is None:
                target.baseline = path
        for obj in list(self.lanes.values()) + list(self.connectors.values()):
            if obj.baseline is None:
                self.warnings.append(f"{'lane' if obj.kind == PolygonType.LANE else 'lane connector'} {obj.id} has no baseline path")

        # -- roadblocks and roadblock connectors
        self.roadblocks: dict[int, BlockObj] = {
            int(fid): BlockObj("roadblock", int(fid), poly) for fid, poly in zip(df["lane_groups_polygons"].index, geom_of("lane_groups_polygons"))
        }
        self.rb_connectors: dict[int, BlockObj] = {}
        for fid, row, poly in zip(df["lane_group_connectors"].index, df["lane_group_connectors"].itertuples(index=False), geom_of("lane_group_connectors")):
            b = BlockObj("connector", int(fid), poly)
            self.rb_connectors[b.id] = b
            src, dst = _int_or_none(getattr(row, "from_lane_group_fid", None)), _int_or_none(getattr(row, "to_lane_group_fid", None))
            if src in self.roadblocks:
                b.incoming.append(self.roadblocks[src])
                self.roadblocks[src].outgoing.append(b)
            if dst in self.roadblocks:
                b.outgoing.append(self.roadblocks[dst])
                self.roadblocks[dst].incoming.append(b)
        for lane in self.lanes.values():
            if lane.roadblock_id in self.roadblocks:
                self.roadblocks[lane.roadblock_id].interior.append(lane)
        for c in self.connectors.values():
            if c.roadblock_id in self.rb_connectors:
                self.rb_connectors[c.roadblock_id].interior.append(c)
        self.intersections = list(zip((int(i) for i in df["intersections"].index), geom_of("intersections")))
        self.carparks = list(zip((int(i) for i in df["carpark_areas"].index), geom_of("carpark_areas")))

        # -- spatial indices (STRtree; query results are sorted back into layer row order)
        self._rb_list = list(self.roadblocks.values())
        self._rbc_list = list(self.rb_connectors.values())
        self._trees = {
            "roadblock": shapely.STRtree([b.polygon for b in self._rb_list]),
            "connector": shapely.STRtree([b.polygon for b in self._rbc_list]),
            "intersection": shapely.STRtree([g for _, g in self.intersections]),
            "carpark": shapely.STRtree([g for _, g in self.carparks]),
        }
        overlap = (set(self.lanes) & set(self.connectors)) | (set(self.lanes) & set(self.roadblocks)) | (set(self.connectors) & set(self.roadblocks))
        if overlap:  # §4.1: navsim compares ids across these layers
            self.warnings.append(f"{len(overlap)} FID(s) shared between lanes, lane connectors and lane groups, e.g. {sorted(overlap)[:5]}")

    def _layer(self, name: str):
        import pyogrio

        try:
            gdf = pyogrio.read_dataframe(self.path, layer=name, fid_as_index=True)
        except Exception as exc:
            raise NavsimFormatError(f"{self.path}: layer {name!r} cannot be read ({exc})") from None
        if gdf.crs is None:
            self.warnings.append(f"layer {name} has no CRS; taken as already in {self.crs}")
        elif len(gdf):
            gdf = gdf.to_crs(self.crs)
        return gdf

    # ------------------------------------------------------------------------------ queries
    def _query(self, layer: str, geom) -> list[int]:
        return sorted(int(i) for i in self._trees[layer].query(geom, predicate="intersects"))

    def proximal_blocks(self, xy: np.ndarray, radius: float) -> list[BlockObj]:
        """Roadblocks then roadblock connectors whose polygon meets the +-radius square (§3.8)."""
        from shapely.geometry import box

        sq = box(xy[0] - radius, xy[1] - radius, xy[0] + radius, xy[1] + radius)
        return [self._rb_list[i] for i in self._query("roadblock", sq)] + [self._rbc_list[i] for i in self._query("connector", sq)]

    def nearest_block(self, xy: np.ndarray, kind: str) -> BlockObj | None:
        from shapely.geometry import Point

        tree, objs = (self._trees["roadblock"], self._rb_list) if kind == "roadblock" else (self._trees["connector"], self._rbc_list)
        if not objs:
            return None
        return objs[int(tree.nearest(Point(float(xy[0]), float(xy[1]))))]

    def block(self, bid: int) -> BlockObj | None:
        """Resolve an id as ROADBLOCK first, then ROADBLOCK_CONNECTOR (§4.2)."""
        return self.roadblocks.get(bid) or self.rb_connectors.get(bid)

    def drivable_objects(self, center_xy: np.ndarray, radius: float = DRIVABLE_RADIUS_M):
        """§4.3: [(PolygonType, id, geometry)] in the metric cache's emission order."""
        from shapely.geometry import box

        sq = box(center_xy[0] - radius, center_xy[1] - radius, center_xy[0] + radius, center_xy[1] + radius)
        rbs = [self._rb_list[i] for i in self._query("roadblock", sq)]
        rbcs = [self._rbc_list[i] for i in self._query("connector", sq)]
        out = [(PolygonType.ROADBLOCK, b.id, b.polygon) for b in rbs]
        out += [(PolygonType.LANE, lane.id, lane.polygon) for b in rbs for lane in b.interior]
        out += [(PolygonType.LANE_CONNECTOR, c.id, c.polygon) for b in rbcs for c in b.interior if c.polygon is not None]
        out += [(PolygonType.INTERSECTION, self.intersections[i][0], self.intersections[i][1]) for i in self._query("intersection", sq)]
        out += [(PolygonType.CARPARK_AREA, self.carparks[i][0], self.carparks[i][1]) for i in self._query("carpark", sq)]
        return out


def _float(v) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return f


class MapLibrary:
    """Maps by location under a nuPlan map root, loaded on first use (one per process)."""

    def __init__(self, maps_root: str | os.PathLike, map_version: str = "nuplan-maps-v1.0") -> None:
        self.root = Path(maps_root)
        js = self.root / f"{map_version}.json"
        if not js.exists():
            raise NavsimFormatError(f"map version file {js} does not exist (set --maps-root to $NUPLAN_MAPS_ROOT)")
        try:
            self.versions = json.loads(js.read_text())
        except json.JSONDecodeError as exc:
            raise NavsimFormatError(f"{js}: invalid JSON ({exc})") from None
        self._maps: dict[str, NuPlanMap] = {}

    def get(self, location: str) -> NuPlanMap:
        loc = LOCATION_ALIASES.get(location, location)
        if loc not in MAP_LOCATIONS:
            raise NavsimFormatError(f"unknown map_location {location!r}; expected one of {', '.join(MAP_LOCATIONS)}")
        if loc not in self._maps:
            entry = self.versions.get(loc)
            if not isinstance(entry, dict) or "version" not in entry:
                raise NavsimFormatError(f"map version file in {self.root} has no entry {loc!r} with key 'version'")
            self._maps[loc] = NuPlanMap(self.root / loc / str(entry["version"]) / "map.gpkg")
        return self._maps[loc]


# --------------------------------------------------------------------------------------------
# Route (§4.2) and centerline (§4.5)
# --------------------------------------------------------------------------------------------
def _bfs(start: BlockObj, target_ids: Sequence[int], max_depth: int, forward: bool = True) -> tuple[list[BlockObj], bool]:
    """navsim's level-order block search: no visited set, parents keyed by (id, depth)."""
    targets = set(int(t) for t in target_ids)
    queue: deque = deque([start, None])
    parent: dict[tuple[str, int, int], BlockObj | None] = {(start.kind, start.id, 1): None}
    depth, end, end_depth, found, pops = 1, start, 1, False, 0
    while queue:
        cur = queue.popleft()
        if cur is None:
            depth += 1
            queue.append(None)
            if queue[0] is None:
                break
            continue
        if depth > max_depth:
            break
        if cur.id in targets:
            end, end_depth, found = cur, depth, True
            break
        for nxt in cur.outgoing if forward else cur.incoming:
            queue.append(nxt)
            parent[(nxt.kind, nxt.id, depth + 1)] = cur
            end, end_depth = nxt, depth + 1
        pops += 1
        if pops > BFS_BUDGET:
            raise ConversionSkip(f"route search from block {start.id} exceeded {BFS_BUDGET} expansions")
    if not found:
        return [], False
    path = [end]
    node, d = end, end_depth
    while parent.get((node.kind, node.id, d)) is not None:
        node = parent[(node.kind, node.id, d)]
        d -= 1
        path.append(node)
    if forward:
        path.reverse()
    return path, True


def roadblock_candidates(m: NuPlanMap, pose: np.ndarray, route_ids: set[int]) -> tuple[BlockObj, list[BlockObj]]:
    """§4.2 step 1: the starting block and the candidate list it was chosen from."""
    xy, heading = pose[:2], float(pose[2])
    blocks = m.proximal_blocks(xy, CANDIDATE_RADIUS_M)
    if not blocks:
        blocks = [b for b in (m.nearest_block(xy, "roadblock"), m.nearest_block(xy, "connector")) if b is not None]
    if not blocks:
        raise ConversionSkip("the map has no roadblocks")
    on, on_d, off, off_d, per_block = [], [], [], [], []
    for b in blocks:
        best_d = math.inf
        for lane in b.interior:
            if lane.baseline is None or len(lane.baseline) == 0:
                continue
            dist = np.hypot(*(lane.baseline[:, :2] - xy).T)
            i = int(np.argmin(dist))
            d = float(dist[i])
            e = abs(float(np.arctan2(np.sin(lane.baseline[i, 2] - heading), np.cos(lane.baseline[i, 2] - heading))))
            best_d = min(best_d, d)
            if e < CANDIDATE_HEADING_ERR and d < CANDIDATE_DISPLACEMENT_M:
                (on if b.id in route_ids else off).append(b)
                (on_d if b.id in route_ids else off_d).append(d)
        per_block.append(best_d)
    if on:
        return on[int(np.argmin(on_d))], on
    if off:
        return off[int(np.argmin(off_d))], off
    return blocks[int(np.argmin(per_block))], blocks


def _remove_route_loops(m: NuPlanMap, ids: list[int]) -> list[int]:
    """§4.2 Fix 3: cut the route before the first roadblock connector overlapping an earlier one by > 1 m^2."""
    seen: list = []
    for i, bid in enumerate(ids):
        b = m.block(bid)
        if b is None or b.kind != "connector":
            continue
        if any(b.polygon.intersection(p).area > LOOP_OVERLAP_M2 for p in seen):
            return ids[:i]
        seen.append(b.polygon)
    return ids


def correct_route(m: NuPlanMap, pose: np.ndarray, raw_ids: Sequence[int]) -> list[int]:
    """§4.2: de-duplicate, then Fix 1 (ego off route), Fix 2 (gaps), Fix 3 (loops)."""
    ids = list(dict.fromkeys(int(i) for i in raw_ids))
    for bid in ids:
        if m.block(bid) is None:
            raise ConversionSkip(f"route roadblock {bid} is neither a ROADBLOCK nor a ROADBLOCK_CONNECTOR of the map")
    start, candidates = roadblock_candidates(m, pose, set(ids))
    if start.id not in ids:
        path, found = _bfs(m.block(ids[0]), [c.id for c in candidates], BACKWARD_DEPTH, forward=False)
        if found:
            ids = [b.id for b in path[:-1]] + ids
        else:
            path, found = _bfs(start, ids[:3], FORWARD_DEPTH, forward=True)
            if found:
                j = ids.index(path[-1].id)
                ids = [b.id for b in path] + ids[j + 1 :]
    inserts = []
    for i in range(len(ids) - 1):
        a, b = m.block(ids[i]), m.block(ids[i + 1])
        if a.id not in [e.id for e in b.incoming]:
            path, found = _bfs(a, [b.id], FORWARD_DEPTH, forward=True)
            if found and len(path) >= 3:
                inserts.append((i + 1, [p.id for p in path[1:-1]]))
    offset = 0
    for at, new in inserts:
        ids[at + offset : at + offset] = new
        offset += len(new)
    return _remove_route_loops(m, ids)


def route_dicts(m: NuPlanMap, ids: Sequence[int]) -> tuple[list[BlockObj], dict[tuple[int, int], LaneObj]]:
    """(blocks in route order, de-duplicated; ordered lane key -> lane of their interiors)."""
    blocks = [m.block(i) for i in dict.fromkeys(ids)]
    lanes: dict[tuple[int, int], LaneObj] = {}
    for b in blocks:
        for lane in b.interior:
            lanes.setdefault(lane.key, lane)
    return blocks, lanes


def starting_lane(pose: np.ndarray, drivable: list, route_lanes: dict[tuple[int, int], LaneObj]) -> LaneObj | None:
    """§4.4: an on-route polygon touching the rear axle with the smallest heading error, else
    the first route lane containing the ego centre, else the route lane nearest the footprint."""
    from shapely.geometry import Point, Polygon

    xy, heading = pose[:2], float(pose[2])
    pt = Point(float(xy[0]), float(xy[1]))
    by_id: dict[int, LaneObj] = {}
    for lane in route_lanes.values():
        by_id.setdefault(lane.id, lane)
    cands, errs = [], []
    for _, pid, geom in drivable:  # navsim matches every intersecting token against the route lane ids
        if pid in by_id and geom.intersects(pt):
            lane = by_id[pid]
            if lane.baseline is None:
                continue
            i = int(np.argmin(np.hypot(*(lane.baseline[:, :2] - xy).T)))
            cands.append(lane)
            errs.append(abs(float(np.arctan2(np.sin(lane.baseline[i, 2] - heading), np.cos(lane.baseline[i, 2] - heading)))))
    if cands:
        return cands[int(np.argmin(errs))]
    c, s = math.cos(heading), math.sin(heading)
    center = xy + PACIFICA.rear_axle_to_center * np.array([c, s])
    hl, hw = PACIFICA.half_length, PACIFICA.half_width
    corners = [center + sx * hl * np.array([c, s]) + sy * hw * np.array([-s, c]) for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    footprint = Polygon(corners)
    cpt = Point(float(center[0]), float(center[1]))
    best, best_d = None, math.inf
    for lane in route_lanes.values():
        if lane.polygon is None:
            continue
        if lane.polygon.contains(cpt):
            return lane
        d = lane.polygon.distance(footprint)
        if d < best_d:
            best, best_d = lane, d
    return best


def dijkstra_lanes(start: LaneObj, target_block: int, candidates: set[tuple[int, int]]) -> tuple[list[LaneObj], bool]:
    """§4.5 step 2: cheapest lane path (cost = entered lanes' baseline lengths) into `target_block`."""
    queue, dist, depth = [start], [1.0], [1]
    frontier = [start.key]
    parent: dict[tuple[int, int], LaneObj | None] = {start.key: None}
    expanded, expanded_keys, expanded_dist, expanded_depth = [], set(), [], []
    end, found = start, False
    while queue:
        idx = min(range(len(dist)), key=lambda i: (dist[i], i))
        cur, cur_d, cur_depth = queue[idx], dist[idx], depth[idx]
        del queue[idx], dist[idx], depth[idx], frontier[idx]
        if cur.roadblock_id == target_block:
            end, found = cur, True
            break
        expanded.append(cur)
        expanded_keys.add(cur.key)
        expanded_dist.append(cur_d)
        expanded_depth.append(cur_depth)
        for nxt in cur.outgoing:
            if nxt.key not in candidates:
                continue
            alt = cur_d + nxt.length
            if nxt.key not in expanded_keys and nxt.key not in frontier:
                parent[nxt.key] = cur
                queue.append(nxt)
                frontier.append(nxt.key)
                dist.append(alt)
                depth.append(cur_depth + 1)
            elif nxt.key in frontier:
                j = frontier.index(nxt.key)
                if alt < dist[j]:
                    parent[nxt.key] = cur
                    dist[j] = alt
                    depth[j] = cur_depth + 1
    if not found:
        top = max(expanded_depth)
        at_top = [i for i, d in enumerate(expanded_depth) if d == top]
        end = expanded[min(at_top, key=lambda i: (expanded_dist[i], i))]
    path = [end]
    while parent.get(path[-1].key) is not None:
        path.append(parent[path[-1].key])
    return path[::-1], found


def route_centerline(start: LaneObj, blocks: list[BlockObj], route_lanes: dict) -> np.ndarray:
    """§4.5: (L, 3) global centerline from the starting lane to the route's 30th block ahead."""
    ids = [b.id for b in blocks]
    i = ids.index(start.roadblock_id) if start.roadblock_id in ids else 0
    target = ids[i : i + CENTERLINE_SEARCH_DEPTH][-1]
    path, _ = dijkstra_lanes(start, target, set(route_lanes))
    parts = [lane.baseline for lane in path if lane.baseline is not None]
    return np.concatenate(parts) if parts else np.zeros((0, 3))


# --------------------------------------------------------------------------------------------
# Agents (§4.6)
# --------------------------------------------------------------------------------------------
def agents_10hz(frames: Sequence[dict], origin: np.ndarray, warnings: list[str] | None = None) -> dict[str, np.ndarray]:
    """Boxes of frames 3..13 in global coordinates, interpolated to t = 0.0 .. 5.0 s, then rel.

    Returns the scene keys agent_boxes (51, N, 5), agent_valid (51, N), agent_types (N,),
    agent_velocity (N, 2) and agent_ids (N,), tracks in order of first appearance.
    """
    tracks: dict[str, dict] = {}
    for k, fr in enumerate(frames[CURRENT : CURRENT + 11]):
        anns = fr.get("anns")
        if anns is None:
            continue
        boxes = np.asarray(anns["gt_boxes"], np.float64).reshape(-1, 7)
        names = list(anns["gt_names"])
        vel = np.asarray(anns["gt_velocity_3d"], np.float64).reshape(-1, 3)
        toks = list(anns["track_tokens"])
        n = len(boxes)
        if not (len(names) == len(vel) == len(toks) == n == len(anns["instance_tokens"])):
            raise ConversionSkip(f"frame {fr['token']}: the anns lists have unequal lengths")
        xe, ye, he = frame_pose(fr)
        c, s = math.cos(he), math.sin(he)
        for b, name, v, tok in zip(boxes, names, vel, toks):
            name = str(name)
            if name not in BOX_TYPES:
                if warnings is not None and f"unknown box class {name!r}" not in warnings:
                    warnings.append(f"unknown box class {name!r} dropped")
                continue
            typ = BOX_TYPES[name]
            xg, yg = xe + c * b[0] - s * b[1], ye + s * b[0] + c * b[1]
            hg = math.atan2(math.sin(b[6] + he), math.cos(b[6] + he))
            vg = rotate(v[:2], he) if typ in AgentType.AGENTS else np.zeros(2)
            tr = tracks.setdefault(str(tok), {"type": typ, "length": float(b[3]), "width": float(b[4]), "t": [], "rec": []})
            tr["t"].append(5 * k)  # time in 0.1 s units: exact integer grid
            tr["rec"].append((xg, yg, hg, vg[0], vg[1]))
    N = len(tracks)
    boxes = np.zeros((NUM_AGENT_STEPS, N, 5))
    valid = np.zeros((NUM_AGENT_STEPS, N), bool)
    types = np.zeros(N, np.int8)
    vels = np.zeros((N, 2))
    ids = np.zeros(N, np.int64)
    grid = np.arange(NUM_AGENT_STEPS)
    for n, (tok, tr) in enumerate(tracks.items()):
        t = np.asarray(tr["t"], np.float64)
        r = np.asarray(tr["rec"], np.float64)
        r[:, 2] = np.unwrap(r[:, 2])
        if len(t) == 1:  # §4.6 step 3: a single record is valid at every step
            m = np.ones(NUM_AGENT_STEPS, bool)
            vals = np.repeat(r, NUM_AGENT_STEPS, 0)
        else:
            m = (grid >= t[0]) & (grid <= t[-1])
            vals = np.stack([np.interp(grid, t, r[:, i]) for i in range(5)], 1)
        rel_xy = to_rel(vals[:, :2], origin)
        boxes[:, n, 0:2] = rel_xy
        boxes[:, n, 2] = wrap_angle(vals[:, 2] - origin[2])
        boxes[:, n, 3] = tr["length"]
        boxes[:, n, 4] = tr["width"]
        boxes[~m, n] = 0.0
        valid[:, n] = m
        first = int(np.argmax(m))
        vels[n] = rotate(vals[first, 3:5], -float(origin[2]))
        types[n] = tr["type"]
        ids[n] = token_to_int64(tok)
    if len(set(ids.tolist())) != N:
        raise ConversionSkip("two track tokens map to the same int64 agent id")
    return {
        "agent_boxes": boxes.astype(np.float32),
        "agent_valid": valid,
        "agent_types": types,
        "agent_velocity": vels.astype(np.float32),
        "agent_ids": ids,
    }


# --------------------------------------------------------------------------------------------
# One scene
# --------------------------------------------------------------------------------------------
def check_window(frames: Sequence[dict], tolerance_us: int = 100_000) -> None:
    """§6.7: timestamps increase by 0.5 s (+- tolerance) inside the window."""
    ts = np.asarray([int(f["timestamp"]) for f in frames], np.int64)
    d = np.diff(ts)
    bad = np.flatnonzero(np.abs(d - FRAME_DT_US) > tolerance_us)
    if len(bad):
        i = int(bad[0])
        raise ConversionSkip(f"frame gap: {d[i] / 1e6:.3f} s between frames {i} and {i + 1} of the window (0.5 s expected)")


def _check_frame(fr: dict) -> None:
    q = np.asarray(fr["ego2global_rotation"], np.float64)
    if q.shape != (4,) or abs(np.linalg.norm(q) - 1.0) > 1e-3:
        raise ConversionSkip(f"frame {fr['token']}: ego2global_rotation is not a unit quaternion (w, x, y, z)")
    cmd = np.asarray(fr["driving_command"]).reshape(-1)
    if cmd.shape != (4,) or sorted(cmd.tolist()) != [0, 0, 0, 1]:
        raise ConversionSkip(f"frame {fr['token']}: driving_command {cmd.tolist()} is not one-hot of length 4")


def build_scene(frames: Sequence[dict], m: NuPlanMap, allow_missing_annotations: bool = False) -> tuple[Scene, list[str], list[str]]:
    """One scene from a 14-frame window. Returns (scene, camera paths (8,), warnings).

    Raises ConversionSkip with the reason when the window cannot be converted.
    """
    if len(frames) != NUM_FRAMES:
        raise ConversionSkip(f"window has {len(frames)} frames, {NUM_FRAMES} needed")
    cur = frames[CURRENT]
    warnings: list[str] = []
    check_window(frames)
    for fr in frames:
        _check_frame(fr)
    if any("anns" not in fr for fr in frames[CURRENT:]):
        if not allow_missing_annotations:
            raise ConversionSkip("frames without 'anns' (a test split generated without annotations)")
        warnings.append("no annotations: agents empty")
    poses = np.stack([frame_pose(f) for f in frames])  # (14, 3) float64
    origin = poses[CURRENT]
    rel = poses_to_rel(poses, origin)
    history = rel[: CURRENT + 1].copy()
    history[-1] = 0.0
    future = rel[CURRENT + 1 : CURRENT + 9]
    dyn = np.asarray(cur["ego_dynamic_state"], np.float64).reshape(-1)
    if dyn.shape != (4,):
        raise ConversionSkip(f"frame {cur['token']}: ego_dynamic_state has {dyn.size} values, 4 expected")

    # -- route, drivable map, starting lane, centerline
    raw = [int(r) for r in cur["roadblock_ids"] if str(r).strip()]
    center_xy = origin[:2] + PACIFICA.rear_axle_to_center * np.array([math.cos(origin[2]), math.sin(origin[2])])
    drivable = m.drivable_objects(center_xy)
    polys = PolygonSet()
    for ptype, pid, geom in drivable:
        if ptype in PolygonType.LANES:
            if geom.geom_type != "Polygon":
                warnings.append(f"{PolygonType.NAMES[ptype]} {pid} is a {geom.geom_type}; its largest part is kept")
                geom = max(getattr(geom, "geoms", [geom]), key=lambda g: g.area)
            if len(geom.interiors):
                warnings.append(f"{PolygonType.NAMES[ptype]} {pid} has holes; its exterior is kept")
            elif not geom.is_valid:
                warnings.append(f"{PolygonType.NAMES[ptype]} {pid} is not a valid polygon (self-intersecting ring); kept as is")
            polys.add(to_rel(polygon_ring(geom), origin), ptype, pid)
        else:
            parts = hole_free_parts(geom)
            if len(parts) != 1 or geom.geom_type != "Polygon":
                warnings.append(f"{PolygonType.NAMES[ptype]} {pid} ({geom.geom_type}) split into {len(parts)} hole-free parts")
            for part in parts:
                polys.add(to_rel(polygon_ring(part), origin), ptype, pid)
    present = {(t, i) for t, i in zip(polys.types, polys.ids) if t in PolygonType.LANES}
    route_ids: list[int] = []
    center_rel = np.zeros((0, 3))
    speed_limit = float("nan")
    if raw:
        ids = correct_route(m, origin, raw)
        blocks, lanes = route_dicts(m, ids)
        route_ids = [k[1] for k in lanes if k in present]
        start = starting_lane(origin, drivable, lanes)
        if start is None:
            raise ConversionSkip("the route has no lanes")
        center = route_centerline(start, blocks, lanes)
        center_rel = densify_path(poses_to_rel(center, origin), 1.0)
        speed_limit = start.speed_limit
    else:
        warnings.append("no route: route_lane_ids and centerline empty")
    agents = agents_10hz(frames, origin, warnings) if "anns" in cur else agents_10hz([], origin)
    cams = cur.get("cams") or {}
    camera_paths = [str((cams.get(ch) or {}).get("data_path", "")) for ch in CAMERA_CHANNELS]
    scene = scene_from_parts(
        token=str(cur["token"]),
        log_name=str(cur["log_name"]),
        ego_history=history.astype(np.float32),
        ego_velocity=dyn[0:2].astype(np.float32),
        ego_acceleration=dyn[2:4].astype(np.float32),
        driving_command=np.asarray(cur["driving_command"], np.float32).reshape(4),
        expert_future=future.astype(np.float32),
        **polys.arrays(),
        route_lane_ids=np.asarray(route_ids, np.int64),
        centerline=center_rel.astype(np.float32),
        speed_limit=float(speed_limit) if np.isfinite(speed_limit) else float("nan"),
        **agents,
    )
    off = expert_drivable_violations(scene)
    if off:
        warnings.append(f"expert footprint leaves the drivable area at t = {', '.join(f'{t:+.1f}' for t in off)} s")
    return scene, camera_paths, warnings


def windows(frames: Sequence[dict], frame_interval: int = 1) -> list[list[dict]]:
    """navsim's windowing (§2.6): frames[i : i + 14] for i = 0, f, 2f, ...; short windows dropped."""
    return [list(frames[i : i + NUM_FRAMES]) for i in range(0, len(frames), max(1, frame_interval)) if i + NUM_FRAMES <= len(frames)]


# --------------------------------------------------------------------------------------------
# One log, many logs
# --------------------------------------------------------------------------------------------
_MAPS: dict[tuple[str, str], MapLibrary] = {}  # per process


def convert_log(
    log_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    maps_root: str | os.PathLike,
    map_version: str = "nuplan-maps-v1.0",
    tokens: Sequence[str] | None = None,
    frame_interval: int = 1,
    require_route: bool = True,
    allow_missing_annotations: bool = False,
) -> dict:
    """Convert the scenes of one log into `<out_dir>/<log_name>.npz` and write its report."""
    key = (str(maps_root), map_version)
    if key not in _MAPS:
        _MAPS[key] = MapLibrary(maps_root, map_version)
    lib = _MAPS[key]
    log_path, out_dir = Path(log_path), Path(out_dir)
    unit = log_path.stem
    frames = load_log(log_path)
    wanted = None if tokens is None else set(tokens)
    scenes, cams, skipped, warns = [], [], [], {}
    m = None
    for win in windows(frames, frame_interval):
        tok = str(win[CURRENT]["token"])
        if wanted is not None and tok not in wanted:
            continue
        if require_route and not [r for r in win[CURRENT]["roadblock_ids"] if str(r).strip()]:
            skipped.append((tok, "no route: the current frame has empty roadblock_ids"))
            continue
        try:
            if m is None:
                m = lib.get(str(win[CURRENT]["map_location"]))
            scene, cam, w = build_scene(win, m, allow_missing_annotations)
        except ConversionSkip as exc:
            skipped.append((tok, str(exc)))
            continue
        scenes.append(scene)
        cams.append(cam)
        if w:
            warns[tok] = w
    shard = str(write_converted(out_dir / f"{unit}.npz", scenes, cams)) if scenes else None
    report = {
        "unit": unit,
        "source": str(log_path),
        "shard": shard,
        "converted": [s.token for s in scenes],
        "skipped": [list(s) for s in skipped],
        "warnings": warns,
        "map_warnings": list(m.warnings) if m is not None else [],
    }
    write_report(report_path(out_dir, unit), report)
    return report


def convert_navsim(
    logs: str | os.PathLike,
    maps_root: str | os.PathLike,
    out_dir: str | os.PathLike,
    scene_filter: str | os.PathLike | None = None,
    map_version: str = "nuplan-maps-v1.0",
    frame_interval: int | None = None,
    require_route: bool | None = None,
    allow_missing_annotations: bool = False,
    workers: int = 1,
    overwrite: bool = False,
) -> dict:
    """Convert every log pickle under `logs` (a folder or one file), in parallel, resumably.

    `scene_filter` gives the split (tokens, log names, frame interval, has_route); explicit
    arguments override the filter file. Returns `run_conversion`'s summary.
    """
    _geo()
    MapLibrary(maps_root, map_version)  # fail fast on a wrong map root
    logs = Path(logs)
    if logs.is_dir():
        files = sorted(p for p in logs.iterdir() if p.suffix == ".pkl" and p.is_file())
    elif logs.exists():
        files = [logs]
    else:
        raise FileNotFoundError(f"no such log folder or file: {logs}")
    filt = read_scene_filter(scene_filter)
    if filt.get("log_names") is not None:
        names = set(filt["log_names"])
        files = [f for f in files if f.stem in names]
    if not files:
        raise FileNotFoundError(f"no .pkl log files in {logs}" + (" match the scene filter's log_names" if filt.get("log_names") else ""))
    fi = frame_interval if frame_interval is not None else int(filt.get("frame_interval", 1))
    rr = require_route if require_route is not None else bool(filt.get("has_route", True))
    result = run_conversion(
        files, convert_log, out_dir, workers=workers, desc="navsim logs", overwrite=overwrite, unit_name=lambda p: Path(p).stem,
        maps_root=str(maps_root), map_version=map_version, tokens=filt.get("tokens"), frame_interval=fi, require_route=rr,
        allow_missing_annotations=allow_missing_annotations,
    )
    # filter tokens found in no log (a partial download, the wrong split folder): listed, not silent
    missing = sorted(set(filt.get("tokens") or []) - result["seen_tokens"])
    result["missing_tokens"] = missing
    path = Path(out_dir) / "missing_tokens.txt"
    if missing:
        path.write_text("".join(f"{t}\n" for t in missing))
    elif path.exists():
        path.unlink()
    return result
