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

from feax.data.limits import ReadLimits, clip_text, read_limits
from feax.data.npz import ArrayHeader, NpzFormatError, load_npz
from feax.data.proposals import ProposalsFormatError, read_proposals  # noqa: F401  (their old home)
from feax.data.scene_format import (  # noqa: F401  (the format's names are part of this module's surface)
    _OPTIONAL,
    _RAGGED,
    _RANGE_KEYS,
    _SPEC,
    FORMAT_VERSION,
    OPTIONAL_KEYS,
    REQUIRED_KEYS,
    SHARD_COUNT_KEYS,
    SceneFormatError,
    SceneLimitError,
    _range_problem,
    _shape_problem,
    validate_arrays,
)
from feax.io import atomic_open, open_regular_file
from feax.types import NUM_AGENT_STEPS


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

    def __post_init__(self) -> None:
        # the file stores the limit as float32: a scene made in memory (generator, converters)
        # holds the value its file will hold, so what is computed from it before writing (the
        # PDM-Closed reference) is what `feax reference` computes from the file
        self.speed_limit = float(np.float32(self.speed_limit))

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
    return _read_scenes(path, limits)[0]


def _read_scenes(
    path: str | os.PathLike, limits: ReadLimits | None = None
) -> tuple[list[Scene], dict[str, np.ndarray]]:
    """`read_scenes` and the file's validated arrays (a shard's padded ones)."""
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
    return scenes, arrays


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


def read_scene_file(path: str | os.PathLike) -> tuple[list[Scene], dict[str, np.ndarray] | None]:
    """`read_scenes` of one file and, for a shard, its validated padded arrays (else None; what
    `feax.data.shard_rewrite.shard_bytes_with_references` rewrites)."""
    scenes, arrays = _read_scenes(path)
    return scenes, arrays if is_shard(arrays) else None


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
