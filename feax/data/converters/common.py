"""Helpers shared by the real-data converters (`feax.data.converters.navsim`, `.commonroad`).

Frames: "global" is the source's map frame (UTM for nuPlan, the scenario's local metres for
CommonRoad); "rel" is the scene format's t0 rear-axle frame. All global arithmetic is float64;
results are cast to float32 only after the shift into rel (UTM northings do not fit float32).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import multiprocessing as mp
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import torch
from tqdm import tqdm

from feax.data.batch import collate_scenes
from feax.data.scene import Scene, SceneLimitError, read_scenes, validate_arrays, write_shard
from feax.geometry.boxes import ego_footprint
from feax.geometry.polygons import points_in_polygons
from feax.geometry.se2 import to_rel_np
from feax.io import atomic_open
from feax.types import PACIFICA, PolygonType

# camera channels in the order of the optional `camera_paths` key
CAMERA_CHANNELS = ("CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0")
CAMERA_KEY = "camera_paths"


class ConversionSkip(Exception):
    """One scene cannot be converted; the message is the reason written to the report."""


# --------------------------------------------------------------------------------------------
# Polylines and polygons
# --------------------------------------------------------------------------------------------
def path_headings(xy: np.ndarray) -> np.ndarray:
    """nuPlan's discrete-path headings: atan2 towards the next vertex; the last repeats the previous."""
    xy = np.asarray(xy, np.float64)
    if len(xy) < 2:
        return np.zeros(len(xy))
    d = np.diff(xy, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return np.concatenate([h, h[-1:]])


def densify_path(path: np.ndarray, max_spacing: float = 1.0) -> np.ndarray:
    """Insert vertices on segments longer than `max_spacing` and drop consecutive duplicates.

    Args:
        path: (L, 3) x, y, heading. Inserted vertices lie on the segment and take the
            heading of its start vertex, so projected arc lengths are unchanged.

    Returns:
        (L', 3) with every segment at most `max_spacing` long.
    """
    path = np.asarray(path, np.float64)
    if len(path) == 0:
        return path.reshape(0, 3)
    keep = np.concatenate([[True], np.any(np.diff(path[:, :2], axis=0) != 0, axis=1)])
    path = path[keep]
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:]):
        n = int(np.ceil(np.hypot(*(b[:2] - a[:2])) / max_spacing - 1e-9))
        if n > 1:
            f = (np.arange(1, n) / n)[:, None]
            mid = np.concatenate([a[:2] + f * (b[:2] - a[:2]), np.full((n - 1, 1), a[2])], 1)
            out.append(mid)
        out.append(b[None])
    return np.concatenate(out)


def hole_free_parts(geom) -> list:
    """Split a (Multi)Polygon into hole-free Polygons covering the same area.

    Each hole is cut by a vertical line through its centroid; strict point-in-polygon results
    are unchanged except for points exactly on a cut. Used for drivable polygons only: the
    scene format stores simple rings, and lanes must not be split (their 4-corner test would
    change), so holed lanes are reported instead (see `ring_of_lane`).
    """
    import shapely  # optional: shapely
    from shapely.geometry import LineString, MultiPolygon, Polygon  # optional: shapely

    if geom.is_empty:
        return []
    if isinstance(geom, MultiPolygon) or geom.geom_type == "GeometryCollection":
        return [p for g in geom.geoms for p in hole_free_parts(g)]
    if not isinstance(geom, Polygon):
        return []
    if not geom.is_valid:
        return hole_free_parts(shapely.make_valid(geom))
    if not geom.interiors:
        return [geom]
    hole = Polygon(geom.interiors[0])
    cx = hole.centroid.x
    minx, miny, maxx, maxy = geom.bounds
    cut = LineString([(cx, miny - 1.0), (cx, maxy + 1.0)])
    from shapely.ops import split  # optional: shapely

    pieces = split(geom, cut)
    out = []
    for p in pieces.geoms:
        out.extend(hole_free_parts(p))
    return out


def polygon_ring(poly) -> np.ndarray:
    """Exterior ring of a shapely Polygon as an open (V, 2) float64 array (closing vertex dropped, Z dropped)."""
    ring = np.asarray(poly.exterior.coords, np.float64)[:, :2]
    if len(ring) > 1 and np.all(ring[0] == ring[-1]):
        ring = ring[:-1]
    # drop consecutive duplicates, which make zero-length edges
    keep = np.concatenate([[True], np.any(np.diff(ring, axis=0) != 0, axis=1)])
    return ring[keep]


# --------------------------------------------------------------------------------------------
# Scene assembly
# --------------------------------------------------------------------------------------------
@dataclass
class PolygonSet:
    """Polygons being collected for one scene (rings in the rel frame)."""

    rings: list[np.ndarray] = field(default_factory=list)
    types: list[int] = field(default_factory=list)
    ids: list[int] = field(default_factory=list)

    def add(self, ring: np.ndarray, ptype: int, pid: int) -> bool:
        ring = np.asarray(ring, np.float64)
        if len(ring) < 3:
            return False
        self.rings.append(ring)
        self.types.append(int(ptype))
        self.ids.append(int(pid))
        return True

    def arrays(self) -> dict[str, np.ndarray]:
        counts = [len(r) for r in self.rings]
        return {
            "polygon_vertices": (np.concatenate(self.rings) if self.rings else np.zeros((0, 2))).astype(np.float32),
            "polygon_offsets": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
            "polygon_types": np.asarray(self.types, np.int8),
            "polygon_ids": np.asarray(self.ids, np.int64),
        }


def driving_command_from_centerline(
    centerline_rel: np.ndarray, lookahead_m: float = 20.0, threshold_m: float = 2.0
) -> np.ndarray:
    """OpenScene's rule (navsim-data §2.5 steps 5-6) on a rel-frame centerline (ego at the origin).

    Project the ego onto the centerline (arc length s), take the pose at s + `lookahead_m`,
    express it in the frame of the centerline pose at s: lateral offset >= threshold -> left,
    <= -threshold -> right, else straight. An empty centerline gives unknown.

    Returns:
        (4,) float32 one-hot [left, straight, right, unknown].
    """
    cmd = np.zeros(4, np.float32)
    c = np.asarray(centerline_rel, np.float64)
    if len(c) < 2:
        cmd[3] = 1
        return cmd
    from shapely.geometry import LineString, Point  # optional: shapely

    line = LineString(c[:, :2])
    s_all = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(c[:, :2], axis=0).T))])
    length = s_all[-1]
    s = float(line.project(Point(0.0, 0.0)))

    def pose_at(si: float) -> np.ndarray:
        si = float(np.clip(si, 1e-5, length))
        h = np.unwrap(c[:, 2])
        return np.array([np.interp(si, s_all, c[:, 0]), np.interp(si, s_all, c[:, 1]), np.interp(si, s_all, h)])

    here, there = pose_at(s), pose_at(s + lookahead_m)
    y = to_rel_np(there[None, :2], here)[0, 1]
    cmd[0 if y >= threshold_m else 2 if y <= -threshold_m else 1] = 1
    return cmd


def expert_drivable_violations(scene: Scene) -> list[float]:
    """Times (s) of expert poses (history and future, 2 Hz) whose Pacifica footprint leaves the drivable area.

    A corner is inside when some ROADBLOCK / INTERSECTION / CARPARK_AREA polygon strictly
    contains it (`feax.geometry.polygons.points_in_polygons`, the scorer's test).
    """
    batch = collate_scenes([scene])
    poses = np.concatenate([scene.ego_history, scene.expert_future]).astype(np.float64)
    times = np.concatenate([np.arange(-3, 1) * 0.5, np.arange(1, 9) * 0.5])
    corners = ego_footprint(torch.from_numpy(poses))  # (12, 4, 2)
    drivable = batch.polygon_mask & torch.isin(batch.polygon_types, torch.tensor(PolygonType.DRIVABLE))
    inside = points_in_polygons(
        corners.reshape(1, -1, 2).to(batch.polygons.dtype), batch.polygons, drivable
    )  # (1, 48, P)
    ok = inside.any(-1).reshape(len(poses), 4).all(-1).numpy()
    return [float(t) for t, good in zip(times, ok) if not good]


def write_converted(
    path: str | os.PathLike, scenes: Sequence[Scene], camera_paths: Sequence[Sequence[str]] | None = None
) -> Path:
    """Write scenes as one shard (validated, atomic), with the optional `camera_paths` key.

    `camera_paths`: per scene, 8 image paths in `CAMERA_CHANNELS` order (relative to the
    sensor root), stored as a (S, 8) str array; omitted when None.
    """
    if camera_paths is not None:
        cams = np.asarray([[str(p) for p in row] for row in camera_paths], dtype=np.str_)
        if cams.shape != (len(scenes), len(CAMERA_CHANNELS)):
            raise ValueError(f"camera_paths must have shape ({len(scenes)}, {len(CAMERA_CHANNELS)}), got {cams.shape}")
        scenes = [dataclasses.replace(sc, camera_paths=c) for sc, c in zip(scenes, cams)]
    return write_shard(path, scenes)


def read_camera_paths(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """token -> (8,) str camera paths of a scene file or shard (scenes without them are left out)."""
    return {sc.token: sc.camera_paths for sc in read_scenes(path) if sc.camera_paths is not None}


def scene_from_parts(**arrays) -> Scene:
    """Build and validate a Scene from rel-frame arrays (casts to the format's dtypes).

    Raises:
        ConversionSkip: the scene is outside the reader's limits or physical ranges
            (`feax.data.limits`: e.g. a polygon vertex over 1 km from the ego): every reader would
            refuse it, so it is skipped with the reason.
    """
    speed_limit = arrays.pop("speed_limit", float("nan"))
    sc = Scene(speed_limit=float(speed_limit), **arrays)
    try:
        validate_arrays(sc.to_arrays(), None)
    except SceneLimitError as exc:
        raise ConversionSkip(f"outside the scene format's limits: {exc}") from None
    return sc


# --------------------------------------------------------------------------------------------
# Reports (resumable conversion)
# --------------------------------------------------------------------------------------------
def write_report(path: Path, report: dict) -> None:
    """Atomically write a per-unit JSON report; its presence marks the unit as done."""
    with atomic_open(path, "w") as fh:
        json.dump(report, fh, indent=1, sort_keys=True)
        fh.write("\n")


def summarise_reports(reports: Iterable[dict]) -> tuple[int, list[tuple[str, str, str]]]:
    """(number of converted scenes, [(unit, token, reason)] skipped) over per-unit reports."""
    n = 0
    skipped: list[tuple[str, str, str]] = []
    for r in reports:
        n += len(r.get("converted", []))
        for tok, reason in r.get("skipped", []):
            skipped.append((r.get("unit", ""), tok, reason))
    return n, skipped


def write_skipped_csv(path: Path, skipped: Sequence[tuple[str, str, str]]) -> None:
    with atomic_open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["unit", "token", "reason"])
        w.writerows(skipped)


def ego_rear_axle_from_center(xy: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Rear-axle positions of a Pacifica whose box centre is at `xy` (centre is 1.461 m ahead)."""
    h = np.asarray(heading, np.float64)
    return np.asarray(xy, np.float64) - PACIFICA.rear_axle_to_center * np.stack([np.cos(h), np.sin(h)], -1)


# --------------------------------------------------------------------------------------------
# Running many units (logs, scenario files) in parallel, resumably
# --------------------------------------------------------------------------------------------
REPORT_SUFFIX = ".report.json"


def report_path(out_dir: Path, unit: str) -> Path:
    return Path(out_dir) / f"{unit}{REPORT_SUFFIX}"


def _run_one(args: tuple) -> dict:
    fn, unit, kwargs = args
    try:
        return fn(unit, **kwargs)
    except Exception as exc:  # one broken input must not stop a conversion of thousands
        return {"unit": str(unit), "converted": [], "skipped": [], "error": f"{type(exc).__name__}: {exc}"}


def run_conversion(
    units: Sequence,
    fn,
    out_dir: str | os.PathLike,
    workers: int = 1,
    desc: str = "convert",
    overwrite: bool = False,
    unit_name=str,
    **kwargs,
) -> dict:
    """Convert each unit with `fn(unit, out_dir=..., **kwargs) -> report`, skipping finished ones.

    A unit is finished when its report (`<out>/<unit>.report.json`) exists; `fn` writes the
    shard first and the report last, so a killed run redoes at most the units in flight.

    Returns:
        {"converted": n, "skipped": [(unit, token, reason)], "errors": [(unit, message)],
         "resumed": units already done}
    """

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    todo, done_reports = [], []
    for u in units:
        rp = report_path(out_dir, unit_name(u))
        if rp.exists() and not overwrite:
            try:
                done_reports.append(json.loads(rp.read_text()))
                continue
            except (OSError, json.JSONDecodeError):
                pass  # a torn report: redo the unit
        todo.append(u)
    jobs = [(fn, u, dict(out_dir=out_dir, **kwargs)) for u in todo]
    reports = list(done_reports)
    bar = tqdm(total=len(jobs), desc=desc, unit="unit", disable=not jobs)
    if workers > 1 and len(jobs) > 1:
        ctx = mp.get_context("spawn")  # fork + torch/GDAL thread pools is unsafe
        with ctx.Pool(min(workers, len(jobs))) as pool:
            for rep in pool.imap_unordered(_run_one, jobs):
                reports.append(rep)
                bar.update(1)
    else:
        for job in jobs:
            reports.append(_run_one(job))
            bar.update(1)
    bar.close()
    n, skipped = summarise_reports(reports)
    errors = [(r.get("unit", ""), r["error"]) for r in reports if r.get("error")]
    write_skipped_csv(out_dir / "skipped.csv", skipped)
    seen = {t for r in reports for t in r.get("converted", [])} | {t for _, t, _ in skipped}
    return {"converted": n, "skipped": skipped, "errors": errors, "resumed": len(done_reports), "seen_tokens": seen}
