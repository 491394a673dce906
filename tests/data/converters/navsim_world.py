"""A small NAVSIM world in the real formats: log pickles of frame dicts and a nuPlan map.gpkg.

Geometry is defined in a "local" frame (metres, road along +x) and placed in UTM zone 11N at
(E0, N0) rotated by THETA; the GeoPackage stores it in WGS84 lon/lat, so the converter must
reproject it to the meta layer's projectedCoordSystem. Because the ego's pose is local too, a
converted scene's rel coordinates equal local coordinates minus the ego's local pose: tests
compare against that independent expectation.

Map (local frame, ids distinct across layers):
    roadblock 1000: x 0..100,  lanes 1 (y -3.5..0, baseline y -1.75) and 2 (y 0..3.5)
    roadblock connector 3000: x 100..120, lane connectors 5 (1 -> 11) and 6 (2 -> 12)
    roadblock 1001: x 120..220, lanes 11 and 12
    intersection 4000: x 100..120, y -3.5..3.5
    carpark 5000: x 0..50, y 10..30
    roadblock 1002 (far away): x 400..500, lane 21
"""

from __future__ import annotations

import json
import math
import pickle
from pathlib import Path

import numpy as np

E0, N0 = 664_700.0, 3_999_400.0
THETA = 2.9  # rad: the road points roughly west, so stored box headings leave [-pi, pi]
LOCATION = "us-nv-las-vegas-strip"
VERSION = "9.15.1915"
LANE_SPEED = {1: 13.4, 2: 13.4, 11: 15.0, 12: float("nan"), 21: 20.0}
CAMS = ("CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0")


def to_global(xy) -> np.ndarray:
    xy = np.asarray(xy, np.float64)
    c, s = math.cos(THETA), math.sin(THETA)
    return np.stack([E0 + c * xy[..., 0] - s * xy[..., 1], N0 + s * xy[..., 0] + c * xy[..., 1]], -1)


def rect(x0, x1, y0, y1):
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def write_map(root: Path) -> Path:
    """Write maps_root with nuplan-maps-v1.0.json and one location's map.gpkg (WGS84)."""
    import geopandas as gpd
    import pandas as pd
    import pyogrio
    from pyproj import Transformer
    from shapely.geometry import LineString, Polygon

    to_ll = Transformer.from_crs("EPSG:32611", "EPSG:4326", always_xy=True)

    def ll(points):
        g = to_global(points)
        lon, lat = to_ll.transform(g[:, 0], g[:, 1])
        return list(zip(lon, lat))

    def poly(points):
        return Polygon(ll(points))

    def line(points):
        return LineString(ll(points))

    def baseline(x0, x1, y):
        return [(x, y) for x in np.linspace(x0, x1, 6)]  # 20 m spacing: the converter densifies

    gpkg = root / LOCATION / VERSION / "map.gpkg"
    gpkg.parent.mkdir(parents=True, exist_ok=True)
    lanes = [  # fid, group, x0, x1, y0, y1
        (1, 1000, 0, 100, -3.5, 0),
        (2, 1000, 0, 100, 0, 3.5),
        (11, 1001, 120, 220, -3.5, 0),
        (12, 1001, 120, 220, 0, 3.5),
        (21, 1002, 400, 500, -1.75, 1.75),
    ]
    layers = {}
    layers["lanes_polygons"] = gpd.GeoDataFrame(
        {
            "fid": [l[0] for l in lanes],
            "lane_fid": [l[0] for l in lanes],
            "lane_group_fid": [l[1] for l in lanes],
            "lane_index": [1, 0, 1, 0, 0],
            "speed_limit_mps": [LANE_SPEED[l[0]] for l in lanes],
        },
        geometry=[poly(rect(l[2], l[3], l[4], l[5])) for l in lanes],
        crs="EPSG:4326",
    )
    layers["lane_groups_polygons"] = gpd.GeoDataFrame(
        {"fid": [1000, 1001, 1002]},
        geometry=[poly(rect(0, 100, -3.5, 3.5)), poly(rect(120, 220, -3.5, 3.5)), poly(rect(400, 500, -1.75, 1.75))],
        crs="EPSG:4326",
    )
    layers["lane_group_connectors"] = gpd.GeoDataFrame(
        {"fid": [3000], "from_lane_group_fid": [1000], "to_lane_group_fid": [1001], "intersection_fid": [4000]},
        geometry=[poly(rect(100, 120, -3.5, 3.5))],
        crs="EPSG:4326",
    )
    layers["lane_connectors"] = gpd.GeoDataFrame(
        {
            "fid": [5, 6],
            "exit_lane_fid": [1, 2],
            "entry_lane_fid": [11, 12],
            "lane_group_connector_fid": [3000, 3000],
            "speed_limit_mps": [10.0, 10.0],
            "traffic_light_stop_line_fids": ["", ""],
        },
        geometry=[line([(100, -1.75), (120, -1.75)]), line([(100, 1.75), (120, 1.75)])],
        crs="EPSG:4326",
    )
    layers["gen_lane_connectors_scaled_width_polygons"] = gpd.GeoDataFrame(
        {"fid": [7005, 7006], "lane_connector_fid": [5, 6]},
        geometry=[poly(rect(100, 120, -3.5, 0)), poly(rect(100, 120, 0, 3.5))],
        crs="EPSG:4326",
    )
    base = [
        (1, None, baseline(0, 100, -1.75)),
        (2, None, baseline(0, 100, 1.75)),
        (None, 5, baseline(100, 120, -1.75)),
        (None, 6, baseline(100, 120, 1.75)),
        (11, None, baseline(120, 220, -1.75)),
        (12, None, baseline(120, 220, 1.75)),
        (21, None, baseline(400, 500, 0.0)),
    ]
    layers["baseline_paths"] = gpd.GeoDataFrame(
        {
            "fid": list(range(9001, 9001 + len(base))),
            "lane_fid": [float("nan") if b[0] is None else float(b[0]) for b in base],
            "lane_connector_fid": [float("nan") if b[1] is None else float(b[1]) for b in base],
        },
        geometry=[line(b[2]) for b in base],
        crs="EPSG:4326",
    )
    layers["intersections"] = gpd.GeoDataFrame(
        {"fid": [4000], "intersection_type_fid": [0]}, geometry=[poly(rect(100, 120, -3.5, 3.5))], crs="EPSG:4326"
    )
    layers["carpark_areas"] = gpd.GeoDataFrame(
        {"fid": [5000], "heading": [0.0]}, geometry=[poly(rect(0, 50, 10, 30))], crs="EPSG:4326"
    )
    for name, gdf in layers.items():
        gdf.to_file(gpkg, layer=name, driver="GPKG", engine="pyogrio")
    meta = pd.DataFrame(
        {"key": ["projectedCoordSystem", "geographicCoordSystem"], "value": ["epsg:32611", "epsg:4326"]}
    )
    pyogrio.write_dataframe(meta, gpkg, layer="meta", driver="GPKG")
    (root / "nuplan-maps-v1.0.json").write_text(json.dumps({LOCATION: {"version": VERSION, "layers": {}}}))
    return root


def yaw_quat(theta: float) -> np.ndarray:
    return np.array([math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2)])


# agents: name -> (class, local pose at time t as a function, frames present)
def agent_local(name: str, t: float):
    """Local (x, y, heading, vx, vy) of each test agent at time t (s from the log start)."""
    if name == "car":  # lane 2, 8 m/s east
        return (30.0 + 8.0 * t, 1.75, 0.0, 8.0, 0.0)
    if name == "oncoming":  # lane 2, heading 3.0 rad, 6 m/s
        return (
            150.0 + 6.0 * math.cos(3.0) * t,
            1.0 + 6.0 * math.sin(3.0) * t,
            3.0,
            6.0 * math.cos(3.0),
            6.0 * math.sin(3.0),
        )
    if name == "cone":
        return (60.0, -3.4, 0.5, 0.0, 0.0)  # on the lane edge, clear of the ego (|y| <= 2.9)
    if name == "walker":
        return (70.0, 4.0, 1.5, 0.0, 1.2)
    raise KeyError(name)


AGENTS = {  # name -> (gt_name, track token, length, width)
    "car": ("vehicle", "8000000000000001", 4.6, 1.9),
    "oncoming": ("vehicle", "00000000000000aa", 5.0, 2.0),
    "cone": ("traffic_cone", "00000000000000bb", 0.5, 0.5),
    "walker": ("pedestrian", "walker-token", 0.6, 0.6),
}


def ego_local(t: float):
    return (10.0 + 10.0 * t, -1.75, 0.0)


def make_frames(
    log_name: str,
    n: int = 20,
    gap_after: int | None = None,
    route=("1000", "3000", "1001"),
    walker_frame: int = 6,
    car_missing: int = 8,
    with_anns: bool = True,
):
    """n frame dicts at 2 Hz (timestamps in microseconds); optionally a 1 s gap after frame `gap_after`."""
    frames = []
    ts = 1_600_000_000_000_000
    for i in range(n):
        t = 0.5 * i
        ex, ey, eh = ego_local(t)
        g = to_global([ex, ey])
        he = THETA + eh
        boxes, names, vels, toks = [], [], [], []
        for name, (cls, tok, L, W) in AGENTS.items():
            if name == "walker" and i != walker_frame:
                continue
            if name == "car" and i == car_missing:
                continue
            ax, ay, ah, avx, avy = agent_local(name, t)
            ag = to_global([ax, ay])
            d = ag - g
            c, s = math.cos(he), math.sin(he)
            bx, by = c * d[0] + s * d[1], -s * d[0] + c * d[1]
            psi = math.atan2(math.sin(THETA + ah), math.cos(THETA + ah))  # nuPlan global yaw in (-pi, pi]
            # velocity: global -> ego frame (the generator's rotation; lidar2ego is identity here)
            vg = np.array(
                [math.cos(THETA) * avx - math.sin(THETA) * avy, math.sin(THETA) * avx + math.cos(THETA) * avy]
            )
            vb = np.array([c * vg[0] + s * vg[1], -s * vg[0] + c * vg[1], 0.0])
            boxes.append([bx, by, 0.5, L, W, 1.5, psi - he])  # heading: plain difference, not wrapped
            names.append(cls)
            vels.append(vb)
            toks.append(tok)
        fr = {
            "token": f"{log_name[-4:]}{i:012x}",
            "frame_idx": i,
            "timestamp": ts,
            "log_name": log_name,
            "log_token": "log0",
            "scene_name": f"log-0000-{log_name}",
            "scene_token": "scene0",
            "map_location": LOCATION,
            "roadblock_ids": list(route),
            "vehicle_name": "veh-1",
            "can_bus": np.zeros(18),
            "lidar_path": f"{log_name}/MergedPointCloud/{i:04x}.pcd",
            "ego2global_translation": np.array([g[0], g[1], 600.0]),
            "ego2global_rotation": yaw_quat(he),
            "ego_dynamic_state": [10.0, 0.0, 0.25, -0.1],
            "traffic_lights": [],
            "driving_command": np.array([0, 1, 0, 0]),
            "cams": {ch: {"data_path": f"{log_name}/{ch}/{i:04x}.jpg", "cam_intrinsic": np.eye(3)} for ch in CAMS},
            "sample_prev": None,
            "sample_next": None,
        }
        if with_anns:
            fr["anns"] = {
                "gt_boxes": np.asarray(boxes, np.float64).reshape(-1, 7),
                "gt_names": np.asarray(names),
                "gt_velocity_3d": np.asarray(vels, np.float64).reshape(-1, 3),
                "instance_tokens": [f"inst{i}_{k}" for k in range(len(toks))],
                "track_tokens": toks,
            }
        frames.append(fr)
        ts += 500_000 + (500_000 if gap_after is not None and i == gap_after else 0)
    return frames


def write_log(folder: Path, log_name: str, **kw) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / f"{log_name}.pkl"
    with open(p, "wb") as fh:
        pickle.dump(make_frames(log_name, **kw), fh)
    return p
