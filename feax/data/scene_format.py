"""The scene format's keys and every check of a scene's arrays (`shared/specs/scene-format.md`).

`feax.data.scene` reads and writes scene files and re-exports these names; this module holds
what a reader checks: the key table (dtype, shape, ragged sizes), the errors, and
`validate_arrays` with its shape, text, code and physical-range checks.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from feax.data.limits import ReadLimits, clip_text, read_limits, text_problem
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
