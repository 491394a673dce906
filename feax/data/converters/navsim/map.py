"""nuPlan GeoPackage maps: lanes, lane connectors and blocks with their graph (`shared/specs/navsim-data.md` §3)."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from feax.data.converters.common import (
    path_headings,
)
from feax.data.converters.navsim.logs import (
    DRIVABLE_RADIUS_M,
    LOCATION_ALIASES,
    MAP_LOCATIONS,
    REQUIRED_LAYERS,
    NavsimFormatError,
    _geo,
)
from feax.types import PolygonType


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
    polygon: Any  # shapely geometry (optional dependency); None for a connector without one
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
    polygon: Any  # shapely geometry (optional dependency)
    interior: list = field(default_factory=list)  # LaneObj in layer row order
    outgoing: list = field(default_factory=list)  # BlockObj
    incoming: list = field(default_factory=list)


class NuPlanMap:
    """The vector layers of one nuPlan map.gpkg that the metric cache uses (§3), in UTM."""

    def __init__(self, gpkg: str | os.PathLike) -> None:
        _geo()
        import pyogrio  # optional: pyogrio
        import shapely  # optional: shapely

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
        for fid, row, poly in zip(
            df["lanes_polygons"].index, df["lanes_polygons"].itertuples(index=False), geom_of("lanes_polygons")
        ):
            rb = _int_or_none(getattr(row, "lane_group_fid", None))
            self.lanes[int(fid)] = LaneObj(
                PolygonType.LANE,
                int(fid),
                -1 if rb is None else rb,
                poly,
                speed_limit=_float(getattr(row, "speed_limit_mps", None)),
            )
        conn_poly: dict[int, Any] = {}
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
                self.warnings.append(
                    f"lane connector {cid} has no polygon in gen_lane_connectors_scaled_width_polygons"
                )
            self.connectors[cid] = LaneObj(
                PolygonType.LANE_CONNECTOR,
                cid,
                -1 if rb is None else rb,
                conn_poly.get(cid),
                speed_limit=_float(getattr(row, "speed_limit_mps", None)),
            )
            conn_rows.append(
                (
                    cid,
                    _int_or_none(getattr(row, "exit_lane_fid", None)),
                    _int_or_none(getattr(row, "entry_lane_fid", None)),
                )
            )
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
            lid, cid = (
                _int_or_none(getattr(row, "lane_fid", None)),
                _int_or_none(getattr(row, "lane_connector_fid", None)),
            )
            target = self.lanes.get(lid) if lid is not None else self.connectors.get(cid) if cid is not None else None
            if target is not None and target.baseline is None:
                target.baseline = path
        for obj in list(self.lanes.values()) + list(self.connectors.values()):
            if obj.baseline is None:
                self.warnings.append(
                    f"{'lane' if obj.kind == PolygonType.LANE else 'lane connector'} {obj.id} has no baseline path"
                )

        # -- roadblocks and roadblock connectors
        self.roadblocks: dict[int, BlockObj] = {
            int(fid): BlockObj("roadblock", int(fid), poly)
            for fid, poly in zip(df["lane_groups_polygons"].index, geom_of("lane_groups_polygons"))
        }
        self.rb_connectors: dict[int, BlockObj] = {}
        for fid, row, poly in zip(
            df["lane_group_connectors"].index,
            df["lane_group_connectors"].itertuples(index=False),
            geom_of("lane_group_connectors"),
        ):
            b = BlockObj("connector", int(fid), poly)
            self.rb_connectors[b.id] = b
            src, dst = (
                _int_or_none(getattr(row, "from_lane_group_fid", None)),
                _int_or_none(getattr(row, "to_lane_group_fid", None)),
            )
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
        overlap = (
            (set(self.lanes) & set(self.connectors))
            | (set(self.lanes) & set(self.roadblocks))
            | (set(self.connectors) & set(self.roadblocks))
        )
        if overlap:  # §4.1: navsim compares ids across these layers
            self.warnings.append(
                f"{len(overlap)} FID(s) shared between lanes, lane connectors and lane groups, e.g. {sorted(overlap)[:5]}"
            )

    def _layer(self, name: str):
        import pyogrio  # optional: pyogrio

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
        from shapely.geometry import box  # optional: shapely

        sq = box(xy[0] - radius, xy[1] - radius, xy[0] + radius, xy[1] + radius)
        return [self._rb_list[i] for i in self._query("roadblock", sq)] + [
            self._rbc_list[i] for i in self._query("connector", sq)
        ]

    def nearest_block(self, xy: np.ndarray, kind: str) -> BlockObj | None:
        from shapely.geometry import Point  # optional: shapely

        tree, objs = (
            (self._trees["roadblock"], self._rb_list)
            if kind == "roadblock"
            else (self._trees["connector"], self._rbc_list)
        )
        if not objs:
            return None
        return objs[int(tree.nearest(Point(float(xy[0]), float(xy[1]))))]

    def block(self, bid: int) -> BlockObj | None:
        """Resolve an id as ROADBLOCK first, then ROADBLOCK_CONNECTOR (§4.2)."""
        return self.roadblocks.get(bid) or self.rb_connectors.get(bid)

    def drivable_objects(self, center_xy: np.ndarray, radius: float = DRIVABLE_RADIUS_M):
        """§4.3: [(PolygonType, id, geometry)] in the metric cache's emission order."""
        from shapely.geometry import box  # optional: shapely

        sq = box(center_xy[0] - radius, center_xy[1] - radius, center_xy[0] + radius, center_xy[1] + radius)
        rbs = [self._rb_list[i] for i in self._query("roadblock", sq)]
        rbcs = [self._rbc_list[i] for i in self._query("connector", sq)]
        out = [(PolygonType.ROADBLOCK, b.id, b.polygon) for b in rbs]
        out += [(PolygonType.LANE, lane.id, lane.polygon) for b in rbs for lane in b.interior]
        out += [
            (PolygonType.LANE_CONNECTOR, c.id, c.polygon) for b in rbcs for c in b.interior if c.polygon is not None
        ]
        out += [
            (PolygonType.INTERSECTION, self.intersections[i][0], self.intersections[i][1])
            for i in self._query("intersection", sq)
        ]
        out += [
            (PolygonType.CARPARK_AREA, self.carparks[i][0], self.carparks[i][1]) for i in self._query("carpark", sq)
        ]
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
