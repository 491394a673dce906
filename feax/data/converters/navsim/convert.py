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

import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from feax.data.converters.common import (
    CAMERA_CHANNELS,
    ConversionSkip,
    PolygonSet,
    densify_path,
    expert_drivable_violations,
    hole_free_parts,
    polygon_ring,
    report_path,
    run_conversion,
    scene_from_parts,
    write_converted,
    write_report,
)
from feax.data.converters.navsim.logs import (
    BOX_TYPES,
    CURRENT,
    FRAME_DT_US,
    NUM_FRAMES,
    _geo,
    frame_pose,
    load_log,
    read_scene_filter,
    token_to_int64,
)
from feax.data.converters.navsim.map import MapLibrary, NuPlanMap
from feax.data.converters.navsim.route import (
    correct_route,
    route_centerline,
    route_dicts,
    starting_lane,
)
from feax.data.scene import Scene
from feax.geometry.se2 import (
    normalize_angle_np,
    poses_to_rel_np,
    rotate_np,
    to_rel_np,
    wrap_angle_np,
)
from feax.io import write_text_atomic
from feax.types import NUM_AGENT_STEPS, PACIFICA, AgentType, PolygonType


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
            hg = float(normalize_angle_np(b[6] + he))
            vg = rotate_np(v[:2], he) if typ in AgentType.AGENTS else np.zeros(2)
            tr = tracks.setdefault(
                str(tok), {"type": typ, "length": float(b[3]), "width": float(b[4]), "t": [], "rec": []}
            )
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
        rel_xy = to_rel_np(vals[:, :2], origin)
        boxes[:, n, 0:2] = rel_xy
        boxes[:, n, 2] = wrap_angle_np(vals[:, 2] - origin[2])
        boxes[:, n, 3] = tr["length"]
        boxes[:, n, 4] = tr["width"]
        boxes[~m, n] = 0.0
        valid[:, n] = m
        first = int(np.argmax(m))
        vels[n] = rotate_np(vals[first, 3:5], -float(origin[2]))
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
        raise ConversionSkip(
            f"frame gap: {d[i] / 1e6:.3f} s between frames {i} and {i + 1} of the window (0.5 s expected)"
        )


def _check_frame(fr: dict) -> None:
    q = np.asarray(fr["ego2global_rotation"], np.float64)
    if q.shape != (4,) or abs(np.linalg.norm(q) - 1.0) > 1e-3:
        raise ConversionSkip(f"frame {fr['token']}: ego2global_rotation is not a unit quaternion (w, x, y, z)")
    cmd = np.asarray(fr["driving_command"]).reshape(-1)
    if cmd.shape != (4,) or sorted(cmd.tolist()) != [0, 0, 0, 1]:
        raise ConversionSkip(f"frame {fr['token']}: driving_command {cmd.tolist()} is not one-hot of length 4")


def build_scene(
    frames: Sequence[dict], m: NuPlanMap, allow_missing_annotations: bool = False
) -> tuple[Scene, list[str], list[str]]:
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
    rel = poses_to_rel_np(poses, origin)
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
                warnings.append(
                    f"{PolygonType.NAMES[ptype]} {pid} is not a valid polygon (self-intersecting ring); kept as is"
                )
            polys.add(to_rel_np(polygon_ring(geom), origin), ptype, pid)
        else:
            parts = hole_free_parts(geom)
            if len(parts) != 1 or geom.geom_type != "Polygon":
                warnings.append(
                    f"{PolygonType.NAMES[ptype]} {pid} ({geom.geom_type}) split into {len(parts)} hole-free parts"
                )
            for part in parts:
                polys.add(to_rel_np(polygon_ring(part), origin), ptype, pid)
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
        center_rel = densify_path(poses_to_rel_np(center, origin), 1.0)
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
    return [
        list(frames[i : i + NUM_FRAMES])
        for i in range(0, len(frames), max(1, frame_interval))
        if i + NUM_FRAMES <= len(frames)
    ]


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
        raise FileNotFoundError(
            f"no .pkl log files in {logs}" + (" match the scene filter's log_names" if filt.get("log_names") else "")
        )
    fi = frame_interval if frame_interval is not None else int(filt.get("frame_interval", 1))
    rr = require_route if require_route is not None else bool(filt.get("has_route", True))
    result = run_conversion(
        files,
        convert_log,
        out_dir,
        workers=workers,
        desc="navsim logs",
        overwrite=overwrite,
        unit_name=lambda p: Path(p).stem,
        maps_root=str(maps_root),
        map_version=map_version,
        tokens=filt.get("tokens"),
        frame_interval=fi,
        require_route=rr,
        allow_missing_annotations=allow_missing_annotations,
    )
    # filter tokens found in no log (a partial download, the wrong split folder): listed, not silent
    missing = sorted(set(filt.get("tokens") or []) - result["seen_tokens"])
    result["missing_tokens"] = missing
    path = Path(out_dir) / "missing_tokens.txt"
    if missing:
        write_text_atomic(path, "".join(f"{t}\n" for t in missing))
    elif path.exists():
        path.unlink()
    return result
