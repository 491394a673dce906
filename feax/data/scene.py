"""The scene exchange format v1 (`shared/specs/scene-format.md`): the Scene, read, write, validate.

A scene file is an ``.npz`` holding one scene, or a shard of S scenes with a leading scene
axis, padded ragged keys and ``num_*`` valid lengths. Every read is validated; every write is
atomic (temporary file, then rename) and byte-deterministic (fixed zip timestamps), so the same
scenes always give the same bytes. Batching (`collate_scenes`, `uncollate`) is in
`feax.data.batch`, proposals files (`read_proposals`) in `feax.data.proposals`; both names stay
importable from here.
"""

from __future__ import annotations

import importlib
import io
import os
import zipfile
from dataclasses import dataclass, fields
from pathlib import Path
from typing import IO, Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from feax.data.limits import ReadLimits, clip_text, read_limits, text_problem
from feax.data.npz import ArrayHeader, NpzFormatError, load_npz
from feax.data.proposals import ProposalsFormatError, read_proposals  # noqa: F401  (their old home)
from feax.io import atomic_open, open_regular_file
from feax.types import NUM_AGENT_STEPS, NUM_HISTORY, NUM_POSES, AgentType, PolygonType

FORMAT_VERSION = 1


class SceneFormatError(ValueError):
    """A scene file breaks the format. The message names file, token and key, and shows at most
    80 characters of any text taken from the file (`feax.data.limits.clip_text`)."""

    def __init__(self, file: str | os.PathLike | None, token: str | None, key: str | None, problem: str) -> None:
        self.file = None if file is None else str(file)
        self.token = token
        self.key = key
        self.problem = problem
        where = [
            f"file {self.file}" if self.file else None,
            f"token {clip_text(token)}" if token else None,
            f"key {clip_text(key)!r}" if key else None,
        ]
        super().__init__(": ".join([", ".join(w for w in where if w), problem]) if any(where) else problem)


class SceneLimitError(SceneFormatError):
    """A scene holds a size or value outside the reader's limits or physical ranges
    (`feax.data.limits.ReadLimits`): too many agents, a position 2 km away, a speed of 150 m/s."""


# key -> (dtype, shape); letters are ragged sizes checked for consistency
_SPEC: dict[str, tuple[str, tuple]] = {
    "format_version": ("int64", ()),
    "token": ("str", ()),
    "log_name": ("str", ()),
    "ego_history": ("float32", (NUM_HISTORY, 3)),
    "ego_velocity": ("float32", (2,)),
    "ego_acceleration": ("float32", (2,)),
    "driving_command": ("float32", (4,)),
    "expert_future": ("float32", (NUM_POSES, 3)),
    "polygon_vertices": ("float32", ("V", 2)),
    "polygon_offsets": ("int64", ("P+1",)),
    "polygon_types": ("int8", ("P",)),
    "polygon_ids": ("int64", ("P",)),
    "route_lane_ids": ("int64", ("R",)),
    "centerline": ("float32", ("L", 3)),
    "agent_boxes": ("float32", (NUM_AGENT_STEPS, "N", 5)),
    "agent_valid": ("bool", (NUM_AGENT_STEPS, "N")),
    "agent_types": ("int8", ("N",)),
    "agent_velocity": ("float32", ("N", 2)),
    "agent_ids": ("int64", ("N",)),
}
_OPTIONAL: dict[str, tuple[str, tuple]] = {
    "reference_trajectory": ("float32", (NUM_AGENT_STEPS, 3)),
    "speed_limit": ("float32", ()),
    # image paths of CAM_F0, CAM_L0, CAM_L1, CAM_L2, CAM_R0, CAM_R1, CAM_R2, CAM_B0 ("" = none)
    "camera_paths": ("str", (8,)),
}
REQUIRED_KEYS = tuple(_SPEC)
OPTIONAL_KEYS = tuple(_OPTIONAL)
# ragged key -> (shard count key, axis of the ragged dim in the single-scene array)
_RAGGED = {
    "polygon_vertices": ("num_vertices", 0),
    "polygon_offsets": ("num_polygons", 0),  # valid length is num_polygons + 1
    "polygon_types": ("num_polygons", 0),
    "polygon_ids": ("num_polygons", 0),
    "route_lane_ids": ("num_route_lanes", 0),
    "centerline": ("num_centerline", 0),
    "agent_boxes": ("num_agents", 1),
    "agent_valid": ("num_agents", 1),
    "agent_types": ("num_agents", 0),
    "agent_velocity": ("num_agents", 0),
    "agent_ids": ("num_agents", 0),
}
SHARD_COUNT_KEYS = ("num_vertices", "num_polygons", "num_route_lanes", "num_centerline", "num_agents")


@dataclass
class Scene:
    """One planning sample at t0, every array in the t0 rear-axle frame (see scene-format.md).

    Shapes: ego_history (4, 3); ego_velocity, ego_acceleration (2,); driving_command (4,);
    expert_future (8, 3); polygon_vertices (V, 2); polygon_offsets (P + 1,); polygon_types,
    polygon_ids (P,); route_lane_ids (R,); centerline (L, 3); agent_boxes (51, N, 5);
    agent_valid (51, N); agent_types, agent_ids (N,); agent_velocity (N, 2);
    reference_trajectory (51, 3) or None; speed_limit float (NaN when unknown).
    """

    token: str
    ego_history: np.ndarray
    ego_velocity: np.ndarray
    ego_acceleration: np.ndarray
    driving_command: np.ndarray
    expert_future: np.ndarray
    polygon_vertices: np.ndarray
    polygon_offsets: np.ndarray
    polygon_types: np.ndarray
    polygon_ids: np.ndarray
    route_lane_ids: np.ndarray
    centerline: np.ndarray
    agent_boxes: np.ndarray
    agent_valid: np.ndarray
    agent_types: np.ndarray
    agent_velocity: np.ndarray
    agent_ids: np.ndarray
    log_name: str = ""
    reference_trajectory: np.ndarray | None = None
    speed_limit: float = float("nan")
    camera_paths: np.ndarray | None = None
    format_version: int = FORMAT_VERSION

    # ---------------------------------------------------------------------------- conversions
    @property
    def num_polygons(self) -> int:
        return int(self.polygon_types.shape[0])

    @property
    def num_agents(self) -> int:
        return int(self.agent_types.shape[0])

    def polygon(self, i: int) -> np.ndarray:
        """(V_i, 2) vertices of polygon i."""
        return self.polygon_vertices[self.polygon_offsets[i] : self.polygon_offsets[i + 1]]

    def polygons(self, types: Iterable[int] | None = None) -> list[np.ndarray]:
        """Vertex arrays of all polygons (of the given type codes)."""
        keep = None if types is None else set(int(t) for t in types)
        return [self.polygon(i) for i in range(self.num_polygons) if keep is None or int(self.polygon_types[i]) in keep]

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The format's key -> array mapping, with the format's dtypes."""
        out: dict[str, np.ndarray] = {}
        for key, (dtype, _) in {**_SPEC, **_OPTIONAL}.items():
            v = getattr(self, key)
            if v is None:
                continue
            out[key] = np.asarray(v, dtype=np.str_ if dtype == "str" else dtype)
        return out

    @classmethod
    def from_arrays(
        cls,
        arrays: dict[str, np.ndarray],
        file: str | os.PathLike | None = None,
        limits: ReadLimits | None = None,
        ranges: bool = True,
    ) -> "Scene":
        """Validate a key -> array mapping (`validate_arrays`) and build a Scene (raises SceneFormatError)."""
        validate_arrays(arrays, file, limits, ranges)
        kw: dict[str, Any] = {}
        for f in fields(cls):
            if f.name not in arrays:
                continue
            v = arrays[f.name]
            if f.name in ("token", "log_name"):
                kw[f.name] = str(v)
            elif f.name == "format_version":
                kw[f.name] = int(v)
            elif f.name == "speed_limit":
                kw[f.name] = float(v)
            else:
                kw[f.name] = np.ascontiguousarray(v)
        return cls(**kw)


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------
def _check_dtype(arr: np.ndarray, dtype: str) -> bool:
    if dtype == "str":
        return arr.dtype.kind == "U"
    return arr.dtype == np.dtype(dtype)


# ragged size letter -> the ReadLimits field bounding it
_SIZE_LIMITS = {
    "V": "max_polygon_vertices",
    "P": "max_polygons",
    "R": "max_route_lanes",
    "L": "max_centerline",
    "N": "max_agents",
}
_INV_SQRT2 = 0.5**0.5
# keys of (..., 3) poses (x, y, heading)
_POSE_KEYS = ("ego_history", "expert_future", "centerline", "reference_trajectory")
# the keys `_range_problem` reads
_RANGE_KEYS = frozenset(_POSE_KEYS) | {
    "polygon_vertices",
    "agent_boxes",
    "agent_valid",
    "driving_command",
    "ego_velocity",
    "agent_velocity",
    "ego_acceleration",
    "speed_limit",
}


def _shape_problem(
    shape: tuple[int, ...], spec_shape: tuple, limits: ReadLimits, sizes: dict[str, int]
) -> tuple[str, bool] | None:
    """Why a (single-scene) `shape` breaks the format's `spec_shape` or a size limit, and whether
    it is a limit (None when it is fine). Records the ragged sizes in `sizes`."""
    if len(shape) != len(spec_shape):
        return f"shape {clip_text(str(shape))} but the format requires {len(spec_shape)} dimensions {spec_shape}", False
    for dim, want in zip(shape, spec_shape):
        if want.__class__ is int:
            if dim != want:
                return f"shape {clip_text(str(shape))} but the format requires {spec_shape}", False
            continue
        letter, extra = (want[0], 1) if want.endswith("+1") else (want, 0)
        got = dim - extra
        if got < 0:
            return f"shape {clip_text(str(shape))}: needs at least {extra} entries", False
        name = _SIZE_LIMITS[letter]
        if got > getattr(limits, name):
            return (
                f"shape {clip_text(str(shape))}: {letter} = {got} is over the limit {name} = {getattr(limits, name)}",
                True,
            )
        if letter in sizes and sizes[letter] != got:
            return (
                f"shape {clip_text(str(shape))} disagrees with the other keys' size {letter} = {sizes[letter]}",
                False,
            )
        sizes[letter] = got
    return None


def validate_arrays(
    arrays: dict[str, np.ndarray],
    file: str | os.PathLike | None = None,
    limits: ReadLimits | None = None,
    ranges: bool = True,
) -> None:
    """Check one scene's arrays against the format, the reader's limits and the physical ranges
    (`feax.data.limits.ReadLimits`); raise SceneFormatError (SceneLimitError for a limit or
    range) on the first problem, naming file, token and key. ``ranges=False`` skips the
    physical ranges (`read_scenes` checks a shard's in one pass over all its scenes)."""
    limits = limits or read_limits()
    token = None
    if "token" in arrays:
        t = np.asarray(arrays["token"])
        token = str(t) if t.shape == () else None

    def fail(key: str | None, problem: str, limit: bool = False) -> None:
        raise (SceneLimitError if limit else SceneFormatError)(file, token, key, problem)

    sizes: dict[str, int] = {}
    for key, (dtype, shape) in list(_SPEC.items()) + list(_OPTIONAL.items()):
        if key not in arrays:
            if key in _SPEC:
                fail(key, "missing required key")
            continue
        arr = np.asarray(arrays[key])
        if not _check_dtype(arr, dtype):
            fail(key, f"dtype {clip_text(str(arr.dtype))} but the format requires {dtype}")
        bad = _shape_problem(arr.shape, shape, limits, sizes)
        if bad:
            fail(key, *bad)
        if dtype == "float32" and key != "speed_limit" and not np.isfinite(arr).all():
            fail(key, "non-finite value (NaN or inf)" + (" in a required float key" if key in _SPEC else ""))
        if dtype == "str":
            for i, text in enumerate(arr.reshape(-1).tolist()):
                why = text_problem(text, limits.max_text_chars, allow_empty=key != "token")
                if why:
                    fail(key, ("the text" if arr.ndim == 0 else f"entry {i}") + " " + why, True)
    if int(arrays["format_version"]) != FORMAT_VERSION:
        fail("format_version", f"version {int(arrays['format_version'])} is not supported (expected {FORMAT_VERSION})")

    offsets = np.asarray(arrays["polygon_offsets"])
    num_v = np.asarray(arrays["polygon_vertices"]).shape[0]
    if offsets.shape[0] < 1 or offsets[0] != 0:
        fail("polygon_offsets", "must start at 0")
    if np.any(np.diff(offsets) < 0):
        fail("polygon_offsets", "offsets are not non-decreasing")
    if offsets[-1] != num_v:
        fail("polygon_offsets", f"last offset {int(offsets[-1])} does not equal the vertex count V = {num_v}")
    counts = np.diff(offsets)
    if np.any(counts < 3):
        i = int(np.flatnonzero(counts < 3)[0])
        fail("polygon_offsets", f"polygon {i} has {int(counts[i])} vertices (at least 3 required)")
    padded = len(counts) * int(counts.max(initial=0))
    if padded > limits.max_padded_polygon_vertices:
        fail(
            "polygon_offsets",
            f"{len(counts)} polygons padded to the largest ring of {int(counts.max())} vertices make {padded} "
            f"(limit max_padded_polygon_vertices = {limits.max_padded_polygon_vertices})",
            True,
        )
    ptypes = np.asarray(arrays["polygon_types"])
    bad_types = (ptypes < 0) | (ptypes >= len(PolygonType.NAMES))
    if bad_types.any():
        fail(
            "polygon_types",
            f"unknown polygon type code {int(ptypes[bad_types][0])} (valid: 0..{len(PolygonType.NAMES) - 1})",
        )
    atypes = np.asarray(arrays["agent_types"])
    bad_types = (atypes < 0) | (atypes >= len(AgentType.NAMES))
    if bad_types.any():
        fail(
            "agent_types", f"unknown agent type code {int(atypes[bad_types][0])} (valid: 0..{len(AgentType.NAMES) - 1})"
        )
    is_lane = np.zeros(ptypes.shape, bool)
    for code in PolygonType.LANES:
        is_lane |= ptypes == code
    lane_ids = set(np.asarray(arrays["polygon_ids"])[is_lane].tolist())
    for rid in np.asarray(arrays["route_lane_ids"]).tolist():
        if rid not in lane_ids:
            fail("route_lane_ids", f"route lane id {rid} names no LANE / LANE_CONNECTOR polygon")
    if ranges:
        one = {k: np.asarray(v)[None] for k, v in arrays.items() if k in _RANGE_KEYS}
        lengths = {k: np.asarray([np.asarray(arrays[k]).shape[0]]) for k in ("centerline", "route_lane_ids")}
        bad_range = _range_problem(one, lengths, limits)
        if bad_range:
            fail(*bad_range[1:])


def _column_extremes(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per scene and column, the largest absolute value, and the smallest value: (S, C) each,
    from (S, ..., C) (NaN where a scene's rows are NaN: a shard scene without the optional key)."""
    rows = a.reshape(a.shape[0], -1, a.shape[-1])
    if rows.shape[1] == 0:
        zero = np.zeros((a.shape[0], a.shape[-1]))
        return zero, zero
    # one contiguous pass per column: reducing the middle axis of (S, K, C) directly is ~10x slower
    cols = np.ascontiguousarray(np.moveaxis(rows, -1, 1))
    hi, lo = cols.max(2), cols.min(2)
    return np.maximum(np.abs(hi), np.abs(lo)), lo


def _range_problem(
    arrays: dict[str, np.ndarray], lengths: dict[str, np.ndarray], limits: ReadLimits
) -> tuple[int, str, str, bool] | None:
    """The first value outside the physical ranges consumers assume, over arrays with a leading
    scene axis S (one scene: S = 1; a shard: its padded arrays, whose zero padding is in range).

    Args:
        arrays: key -> (S, ...) array; keys of the wrong dtype are skipped (validation names them).
        lengths: "centerline", "route_lane_ids" -> (S,) valid lengths.
        limits: the ranges.

    Returns:
        (scene index, key, problem, whether it is a limit) or None.
    """

    def floats(key: str) -> np.ndarray | None:
        a = arrays.get(key)
        return a if a is not None and a.dtype.kind == "f" and a.size else None

    def first(bad: Any) -> int | None:
        return int(np.flatnonzero(bad)[0]) if np.any(bad) else None

    # |x|, |y| <= limit / sqrt(2) bounds the norm without computing it (almost every scene); the
    # exact norm only for the scenes where a coordinate comes close
    def too_far(key: str, xy: np.ndarray, absmax: np.ndarray, limit: float, what: str, name: str) -> tuple | None:
        close = absmax[:, :2].max(1) > limit * _INV_SQRT2
        if not close.any():
            return None
        d = np.zeros(len(close))
        sub = xy[close]
        d[close] = np.hypot(sub[..., 0].astype(np.float64), sub[..., 1].astype(np.float64)).reshape(len(sub), -1).max(1)
        s = first(d > limit if name == "max_distance_m" else d >= limit)
        if s is None:
            return None
        return s, key, what.format(f"{d[s]:.4g}") + f" (limit {name} = {limit:g})", True

    with np.errstate(invalid="ignore"):
        for key in (*_POSE_KEYS, "polygon_vertices", "agent_boxes"):
            a = floats(key)
            if a is None:
                continue
            absmax, low = _column_extremes(a)
            got = too_far(key, a, absmax, limits.max_distance_m, "a position {} m from the ego", "max_distance_m")
            if got:
                return got
            if key == "polygon_vertices":
                continue
            s = first(absmax[:, 2] > limits.max_heading_rad)
            if s is not None:
                h = a[s, ..., 2]
                worst = float(h.flat[np.nanargmax(np.abs(h))])
                return (
                    s,
                    key,
                    f"a heading of {worst:.4g} rad (limit max_heading_rad = {limits.max_heading_rad:.4g})",
                    True,
                )
            if key == "agent_boxes":
                s = first(absmax[:, 3:5].max(1) >= limits.max_agent_size_m)
                if s is not None:
                    m = absmax[s, 3:5].max()
                    return (
                        s,
                        key,
                        f"a box size of {m:.4g} m (limit max_agent_size_m = {limits.max_agent_size_m:g})",
                        True,
                    )
                valid = arrays.get("agent_valid")
                if low[:, 3:5].min() <= 0 and valid is not None and valid.dtype == bool and valid.shape == a.shape[:-1]:
                    flat = ((a[..., 3] <= 0) | (a[..., 4] <= 0)) & valid
                    s = first(flat.reshape(len(flat), -1).any(1))
                    if s is not None:
                        return s, key, "a box of non-positive length or width at a valid step", True
        for key, limit, name, unit in (
            ("ego_velocity", limits.max_speed_mps, "max_speed_mps", "m/s"),
            ("agent_velocity", limits.max_speed_mps, "max_speed_mps", "m/s"),
            ("ego_acceleration", limits.max_acceleration_mps2, "max_acceleration_mps2", "m/s^2"),
        ):
            a = floats(key)
            if a is not None:
                got = too_far(key, a, _column_extremes(a)[0], limit, "a magnitude of {} " + unit, name)
                if got:
                    return got
        cmd = floats("driving_command")
        if cmd is not None:
            s = first(~((cmd == 0) | (cmd == 1)).all(-1) | (cmd.sum(-1) != 1))
            if s is not None:
                return s, "driving_command", "not one-hot (one 1 and three 0s)", False
        speed = arrays.get("speed_limit")
        if speed is not None and speed.dtype.kind == "f":
            s = first(~(np.isnan(speed) | ((speed >= 0) & (speed < limits.max_speed_mps))))
            if s is not None:
                return (
                    s,
                    "speed_limit",
                    f"{float(speed[s]):.4g} m/s is neither NaN (unknown) nor in [0, {limits.max_speed_mps:g})",
                    True,
                )
    n, routed = lengths["centerline"], lengths["route_lane_ids"] > 0
    s = first((n < 2) & (routed | (n == 1)))
    if s is not None:
        return (
            s,
            "centerline",
            f"{int(n[s])} vertices: a route centerline needs at least 2 (only a scene without a route may have none)",
            False,
        )
    center = floats("centerline")
    if center is not None and center.shape[1] >= 2:
        step = np.diff(center[..., :2].astype(np.float64), axis=1)  # (S, L - 1, 2)
        gap = np.hypot(step[..., 0], step[..., 1])
        gap[np.arange(gap.shape[1]) >= (n[:, None] - 1)] = 0.0  # padding
        s = first(gap.max(1) > limits.centerline_spacing_m * 1.01)
        if s is not None:
            i = int(gap[s].argmax())
            return (
                s,
                "centerline",
                f"vertices {i} and {i + 1} are {gap[s, i]:.4g} m apart (the format's spacing is at most "
                f"{limits.centerline_spacing_m:g} m)",
                False,
            )
    return None


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------
_KNOWN_KEYS = frozenset(_SPEC) | frozenset(_OPTIONAL) | frozenset(SHARD_COUNT_KEYS)


def _check_headers(
    headers: dict[str, ArrayHeader], read: Callable[[str], np.ndarray], path: Path, limits: ReadLimits
) -> None:
    """Refuse a file from its declared array headers alone, before its arrays are allocated:
    shapes the format does not allow, ragged sizes over the limits, over-long strings."""
    shard = "num_vertices" in headers
    num_scenes = 0
    token = None
    tok = headers.get("token")
    if tok is not None and tok.dtype.kind == "U" and tok.dtype.itemsize // 4 > limits.max_text_chars:
        raise SceneLimitError(
            path,
            None,
            "token",
            f"strings of up to {tok.dtype.itemsize // 4} characters (limit max_text_chars = {limits.max_text_chars})",
        )
    if shard:
        if tok is None:
            raise SceneFormatError(path, None, "token", "missing key in shard")
        if len(tok.shape) != 1:
            raise SceneFormatError(
                path, None, "token", f"shard token array must be 1-D, got shape {clip_text(str(tok.shape))}"
            )
        num_scenes = tok.shape[0]
        if num_scenes > limits.max_scenes_per_file:
            raise SceneLimitError(
                path, None, "token", f"{num_scenes} scenes (limit max_scenes_per_file = {limits.max_scenes_per_file})"
            )
    elif tok is not None and tok.shape == () and tok.dtype.kind == "U":
        token = str(read("token"))  # small (checked above): names the scene in what follows
    for key, h in headers.items():
        if key in SHARD_COUNT_KEYS:
            if shard and h.shape != (num_scenes,):
                raise SceneFormatError(
                    path, None, key, f"must be an integer array of shape ({num_scenes},), got {h.dtype} {h.shape}"
                )
            continue
        dtype, shape = _SPEC.get(key) or _OPTIONAL[key]
        if dtype == "str" and h.dtype.kind == "U" and h.dtype.itemsize // 4 > limits.max_text_chars:
            raise SceneLimitError(
                path,
                token,
                key,
                f"strings of up to {h.dtype.itemsize // 4} characters (limit max_text_chars = {limits.max_text_chars})",
            )
        got = h.shape
        if shard:
            if not got or got[0] != num_scenes:
                raise SceneFormatError(
                    path,
                    None,
                    key,
                    f"shard key must have a leading axis of {num_scenes} scenes, got shape {clip_text(str(got))}",
                )
            got = got[1:]
        bad = _shape_problem(got, shape, limits, {})
        if bad:
            raise (SceneLimitError if bad[1] else SceneFormatError)(
                path, token, key, ("per scene: " if shard else "") + bad[0]
            )


def _load_npz(path: Path, limits: ReadLimits) -> dict[str, np.ndarray]:
    """The format's arrays of a scene file (keys it does not know are not read)."""
    try:
        return load_npz(path, _KNOWN_KEYS, lambda h, read: _check_headers(h, read, path, limits), limits)
    except FileNotFoundError:
        raise SceneFormatError(path, None, None, "no such file") from None
    except NpzFormatError as exc:
        raise SceneFormatError(path, None, exc.member, exc.problem) from None
    except OSError as exc:
        raise SceneFormatError(path, None, None, f"cannot be read ({clip_text(str(exc))})") from None


def is_shard(arrays: dict[str, np.ndarray]) -> bool:
    return "num_vertices" in arrays


def split_shard(arrays: dict[str, np.ndarray], file: str | os.PathLike | None = None) -> list[dict[str, np.ndarray]]:
    """Cut a shard's padded arrays back into per-scene arrays (not yet validated)."""
    for key in SHARD_COUNT_KEYS + ("token",):
        if key not in arrays:
            raise SceneFormatError(file, None, key, "missing key in shard")
    tokens = np.asarray(arrays["token"])
    num_scenes = tokens.shape[0] if tokens.ndim == 1 else -1
    if num_scenes < 0:
        raise SceneFormatError(
            file, None, "token", f"shard token array must be 1-D, got shape {clip_text(str(tokens.shape))}"
        )
    counts = {k: np.asarray(arrays[k]) for k in SHARD_COUNT_KEYS}
    for k, c in counts.items():
        if c.shape != (num_scenes,) or c.dtype.kind not in "iu":
            raise SceneFormatError(
                file, None, k, f"must be an integer array of shape ({num_scenes},), got {c.dtype} {c.shape}"
            )
        if (c < 0).any():
            raise SceneFormatError(file, None, k, "negative count")
    scenes = []
    for s in range(num_scenes):
        one: dict[str, np.ndarray] = {}
        tok = str(tokens[s])
        for key, arr in arrays.items():
            if key in SHARD_COUNT_KEYS:
                continue
            arr = np.asarray(arr)
            if arr.ndim == 0 or arr.shape[0] != num_scenes:
                raise SceneFormatError(
                    file,
                    tok,
                    key,
                    f"shard key must have a leading axis of {num_scenes} scenes, got shape {clip_text(str(arr.shape))}",
                )
            v = arr[s]
            if key in _RAGGED:
                ck, axis = _RAGGED[key]
                n = int(counts[ck][s]) + (1 if key == "polygon_offsets" else 0)
                if n > v.shape[axis]:
                    raise SceneFormatError(
                        file, tok, key, f"{ck} = {int(counts[ck][s])} exceeds the padded size {v.shape[axis]}"
                    )
                v = v[:n] if axis == 0 else v[:, :n]
            # padding of a scene without the optional key (other dtypes are left to validation)
            if key == "reference_trajectory" and v.dtype.kind == "f" and v.size and np.isnan(v).all():
                continue  # this scene has none
            if key == "camera_paths" and v.dtype.kind == "U" and not any(v.reshape(-1).tolist()):
                continue
            one[key] = v
        scenes.append(one)
    return scenes


def read_scenes(path: str | os.PathLike, limits: ReadLimits | None = None) -> list[Scene]:
    """Read and validate a scene file (single scene or shard).

    Args:
        path: a regular ``.npz`` file.
        limits: sizes and ranges to accept (default `feax.data.limits.read_limits()`, the
            defaults updated from ``$FEAX_READ_LIMITS``). Declared sizes are checked before
            any array is allocated.

    Raises:
        SceneFormatError: naming file, token and key (`SceneLimitError` for a limit or range).
    """
    path = Path(path)
    limits = limits or read_limits()
    arrays = _load_npz(path, limits)
    if not is_shard(arrays):
        scenes = [Scene.from_arrays(arrays, path, limits)]
    else:
        parts = split_shard(arrays, path)
        scenes = [Scene.from_arrays(a, path, limits, ranges=False) for a in parts]
        # the ranges of all scenes at once, on the padded arrays (the padding is zeros, in range)
        lengths = {"centerline": arrays["num_centerline"], "route_lane_ids": arrays["num_route_lanes"]}
        bad = _range_problem({k: v for k, v in arrays.items() if k in _RANGE_KEYS}, lengths, limits)
        if bad:
            s, key, problem, limit = bad
            raise (SceneLimitError if limit else SceneFormatError)(path, scenes[s].token, key, problem)
    seen: set[str] = set()
    for sc in scenes:
        if sc.token in seen:
            raise SceneFormatError(path, sc.token, "token", "duplicate token in file")
        seen.add(sc.token)
    return scenes


def scene_files(paths: str | os.PathLike | Sequence[str | os.PathLike]) -> list[Path]:
    """Expand files and folders (recursively, sorted) into the list of ``.npz`` scene files."""
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out.extend(sorted(q for q in p.rglob("*.npz") if q.is_file()))
        elif p.exists():
            out.append(p)
        else:
            raise FileNotFoundError(f"no such scene file or folder: {p}")
    return out


def iter_scenes(paths: str | os.PathLike | Sequence[str | os.PathLike]) -> Iterator[Scene]:
    for f in scene_files(paths):
        yield from read_scenes(f)


def load_scenes(paths: str | os.PathLike | Sequence[str | os.PathLike]) -> list[Scene]:
    """All scenes under files/folders, in file order."""
    return list(iter_scenes(paths))


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def _write_zip(fh: IO[bytes], arrays: dict[str, np.ndarray], compress: bool) -> None:
    with zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED) as zf:
        for key in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asarray(arrays[key]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_DATE)
            info.compress_type = zf.compression
            info.external_attr = 0o644 << 16
            zf.writestr(info, buf.getvalue(), compresslevel=6 if compress else None)


def write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], compress: bool = True) -> Path:
    """Atomically write an ``.npz`` whose bytes depend only on `arrays` (sorted keys, fixed dates)."""
    path = Path(path)
    with atomic_open(path, "wb") as fh:
        _write_zip(fh, arrays, compress)
    return path


def npz_bytes(arrays: dict[str, np.ndarray], compress: bool = True) -> bytes:
    """The bytes `write_npz` would write (to hash or hand over before writing)."""
    buf = io.BytesIO()
    _write_zip(buf, arrays, compress)
    return buf.getvalue()


def scene_file_bytes(scenes: Sequence[Scene], shard: bool) -> bytes:
    """The bytes `write_shard` (`shard`) or `write_scene` (one scene) would write."""
    if shard:
        return npz_bytes(stack_shard(scenes))
    if len(scenes) != 1:
        raise ValueError(f"a single-scene file holds one scene, got {len(scenes)}")
    arrays = scenes[0].to_arrays()
    validate_arrays(arrays, None)
    return npz_bytes(arrays)


def is_shard_file(path: str | os.PathLike) -> bool:
    """Whether a scene file is a shard (holds ``num_vertices``), from its zip directory alone."""
    try:
        with open_regular_file(path) as fh, zipfile.ZipFile(fh) as zf:
            return "num_vertices.npy" in zf.namelist()
    except (OSError, zipfile.BadZipFile, ValueError) as exc:
        raise SceneFormatError(path, None, None, f"not a readable .npz archive ({clip_text(str(exc))})") from None


def write_scene(path: str | os.PathLike, scene: Scene) -> Path:
    """Validate and atomically write one scene."""
    arrays = scene.to_arrays()
    validate_arrays(arrays, path)
    return write_npz(path, arrays)


def stack_shard(scenes: Sequence[Scene]) -> dict[str, np.ndarray]:
    """Pad and stack scenes into the shard layout (leading scene axis + ``num_*`` counts)."""
    if not scenes:
        raise ValueError("a shard needs at least one scene")
    per = [s.to_arrays() for s in scenes]
    for a in per:
        validate_arrays(a, None)
    out: dict[str, np.ndarray] = {}
    has_ref = any(s.reference_trajectory is not None for s in scenes)
    has_cams = any(s.camera_paths is not None for s in scenes)
    keys = (
        [k for k in REQUIRED_KEYS]
        + ["speed_limit"]
        + (["reference_trajectory"] if has_ref else [])
        + (["camera_paths"] if has_cams else [])
    )
    for key in keys:
        dtype, _ = {**_SPEC, **_OPTIONAL}[key]
        vals = []
        for a in per:
            if key in a:
                vals.append(a[key])
            elif key == "reference_trajectory":
                vals.append(np.full((NUM_AGENT_STEPS, 3), np.nan, np.float32))
            elif key == "camera_paths":
                vals.append(np.full(8, "", np.str_))
            else:  # speed_limit
                vals.append(np.asarray(np.nan, np.float32))
        if key in _RAGGED:
            axis = _RAGGED[key][1]
            n = max(v.shape[axis] for v in vals)
            padded = []
            for v in vals:
                pad = [(0, 0)] * v.ndim
                pad[axis] = (0, n - v.shape[axis])
                padded.append(np.pad(v, pad))
            vals = padded
        if dtype == "str" and key != "camera_paths":
            out[key] = np.asarray([str(v) for v in vals], dtype=np.str_)
        elif dtype == "str":
            out[key] = np.stack([np.asarray(v, np.str_) for v in vals]).astype(np.str_)
        else:
            out[key] = np.stack(vals).astype(dtype, copy=False)
    out["num_vertices"] = np.asarray([a["polygon_vertices"].shape[0] for a in per], np.int64)
    out["num_polygons"] = np.asarray([a["polygon_types"].shape[0] for a in per], np.int64)
    out["num_route_lanes"] = np.asarray([a["route_lane_ids"].shape[0] for a in per], np.int64)
    out["num_centerline"] = np.asarray([a["centerline"].shape[0] for a in per], np.int64)
    out["num_agents"] = np.asarray([a["agent_types"].shape[0] for a in per], np.int64)
    return out


def write_shard(path: str | os.PathLike, scenes: Sequence[Scene]) -> Path:
    """Validate and atomically write many scenes into one shard file."""
    return write_npz(path, stack_shard(scenes))


# batching moved to feax.data.batch, which imports this module: its names stay importable from
# here, resolved on first use (PEP 562) so that no import cycle forms
_MOVED = {
    "collate_scenes": "feax.data.batch",
    "uncollate": "feax.data.batch",
}


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        return getattr(importlib.import_module(_MOVED[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
