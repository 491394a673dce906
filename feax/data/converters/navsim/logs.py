"""NAVSIM / OpenScene logs: constants of the format, the log pickles, frame poses, scene filters (`shared/specs/navsim-data.md` §2)."""

from __future__ import annotations

import hashlib
import math
import os
import pickle
from pathlib import Path
from typing import Sequence

import numpy as np
import yaml

from feax.io import open_regular_file
from feax.types import AgentType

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
FRAME_KEYS = (
    "token",
    "timestamp",
    "log_name",
    "map_location",
    "roadblock_ids",
    "ego2global_translation",
    "ego2global_rotation",
    "ego_dynamic_state",
    "driving_command",
)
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
        import pyogrio  # noqa: F401  optional: pyogrio
        import shapely  # noqa: F401  optional: shapely
    except ImportError as exc:
        raise ImportError(
            f"the NAVSIM converter needs pyogrio, geopandas and shapely ({exc.name} is missing): {EXTRA_HINT}"
        ) from None
    try:
        import geopandas  # noqa: F401  optional: geopandas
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
    """Unpickle one OpenScene log: a list of frame dicts in time order (§2.1).

    The one unpickling reader of feax (NAVSIM's format is a pickle): it executes whatever code a
    crafted log carries, so `feax convert navsim` and docs/data.md tell users to convert only
    logs they trust. A FIFO or other non-regular file is refused before it is opened.
    """
    path = Path(path)
    try:
        with open_regular_file(path) as fh:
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
