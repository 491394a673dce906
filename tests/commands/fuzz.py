"""Mutation fuzzing of scene and proposals files against every command that reads them (issue 15).

A *case* is one mutated file: a single-scene file, a shard of three scenes or a proposals file,
built from valid ones by one mutation (a missing key, a wrong dtype or shape, NaN / inf / 1e30,
broken offsets or counts, odd tokens, truncated or foreign bytes, pickles, huge declared shapes,
decompression bombs, a FIFO ...). It runs through `feax validate`, `feax score` (a drawn
``--nan-policy`` and ``--dtype``), `feax feasibility` and the dataset / collate path of `feax fit`
(`SceneDataset`, `collate`, one training loss of a small planner with the BEV raster and the
curvature regulariser). Every run ends in one outcome:

- ``ok``: exit 0 with a sane output: the expected rows, every numeric CSV column finite, scores
  in [0, 1], violations 0 / 1; a finite loss;
- ``error``: a deliberate one-line error (`FeaxError`, `SceneFormatError`,
  `ProposalsFormatError`, `DatasetIntegrityError`, or a ValueError raised as ``feax <command>: ...``)
  that shows no more than 80 characters of the file's text;
- ``crash``: any other exception (a user would see a traceback, or ``feax: error: IndexError: ...``);
- ``hang``: no result within the per-run time limit;
- ``wrong``: exit 0 although the mutation breaks the format, a limit or a physical range of
  `feax.data.limits` (or, for implausible proposals, where the command must refuse or fail them),
  an insane output, a too-long echo, or a pickle that got unpickled (its marker file appears);
- ``refused``: a valid file refused (a mutation known to keep the file valid).

Run a sample and print the counts::

    python -m tests.commands.fuzz --cases 1000 --seed 7
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import gzip
import io
import math
import os
import pickle
import re
import signal
import sys
import tempfile
import time
import zipfile
from collections import Counter
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st

from feax.cli import _one_line, main
from feax.data.proposals import ProposalsFormatError
from feax.data.scene import _OPTIONAL, _RAGGED, _SPEC, SHARD_COUNT_KEYS, Scene, SceneFormatError, stack_shard
from feax.data.synthetic.manifest import DatasetIntegrityError
from feax.errors import FeaxError
from feax.testing import AgentSpec, straight_road_scene
from feax.types import NUM_POSES

COMMANDS = ("validate", "score", "feasibility", "fit")
OUTCOMES = ("ok", "error", "refused", "wrong", "crash", "hang")
PER_RUN_LIMIT_S = 60.0
K = 3  # proposals per scene in the good proposals files
FLOAT_KEYS = [k for k, (d, _) in {**_SPEC, **_OPTIONAL}.items() if d == "float32"]
INT_KEYS = [k for k, (d, _) in _SPEC.items() if d in ("int64", "int8")]
ODD_TOKENS = {  # token -> valid as a token
    "": False,
    "x" * 300: False,
    "y" * 100: True,
    "\ud800lone": False,
    "a\nb": False,
    "tab\there": False,
    "line\u2028sep": False,
    "日本語-トークン": True,
    'a,b"c': True,
    "../../etc/passwd": True,
    " ": True,
}


class Hang(BaseException):
    """Raised by the per-run alarm (a BaseException: no `except Exception` in feax swallows it)."""


class _Marker:
    """Unpickling it creates a file: proof that something unpickled a scene or proposals file."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self) -> tuple:
        return (open, (self.path, "w"))


# ------------------------------------------------------------------------------------ the base
def base_scenes() -> list[dict[str, np.ndarray]]:
    """Three valid scenes' arrays: agents, a 3-lane road without reference, camera paths."""
    a = straight_road_scene(
        "fz-a", agents=[AgentSpec(20, 0, speed=3.0, track_id=1), AgentSpec(40, 3.5, type=3, track_id=2)]
    )
    b = straight_road_scene("fz-b", num_lanes=3, speed=5.0, agents=[AgentSpec(-15, 3.5, speed=8.0, track_id=3)])
    c = dataclasses.replace(
        straight_road_scene("fz-c", speed=2.0, with_reference=False, x_min=-20.0, x_max=60.0),
        camera_paths=np.array([f"log/CAM_{i}/img.jpg" for i in range(8)], np.str_),
    )
    return [s.to_arrays() for s in (a, b, c)]


def good_proposals(tokens: list[str]) -> np.ndarray:
    """(S, K, 8, 3) float32: straight at 10 and 5 m/s, and a gentle left curve, per token."""
    t = np.arange(1, NUM_POSES + 1) * 0.5
    fast = np.stack([10 * t, 0 * t, 0 * t], -1)
    slow = np.stack([5 * t, 0 * t, 0 * t], -1)
    curve = np.stack([8 * t, 0.1 * t**2, np.arctan2(0.2 * t, 8.0)], -1)
    return np.stack([np.stack([fast, slow, curve])] * len(tokens)).astype(np.float32)


def stack_unchecked(per: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """`stack_shard`'s layout without its validation (so invalid scenes can be stacked)."""
    keys = list(dict.fromkeys(k for a in per for k in a))
    out: dict[str, np.ndarray] = {}
    for key in keys:
        vals = []
        for a in per:
            if key in a:
                vals.append(np.asarray(a[key]))
            elif key == "reference_trajectory":
                vals.append(np.full((51, 3), np.nan, np.float32))
            elif key == "camera_paths":
                vals.append(np.full(8, "", np.str_))
            elif key == "speed_limit":
                vals.append(np.asarray(np.nan, np.float32))
            else:
                continue
        if len(vals) != len(per):
            continue  # a required key dropped from one scene: dropped from the shard
        if key in _RAGGED:
            axis = _RAGGED[key][1]
            n = max(v.shape[axis] for v in vals)
            padded = []
            for v in vals:
                pad = [(0, 0)] * v.ndim
                pad[axis] = (0, n - v.shape[axis])
                padded.append(np.pad(v, pad))
            vals = padded
        if key in ("token", "log_name"):
            out[key] = np.asarray([str(v) for v in vals], np.str_)
        else:
            out[key] = np.stack(vals)
    counts = {
        "num_vertices": "polygon_vertices",
        "num_polygons": "polygon_types",
        "num_route_lanes": "route_lane_ids",
        "num_centerline": "centerline",
        "num_agents": "agent_types",
    }
    for ck, key in counts.items():
        out[ck] = np.asarray([np.asarray(a[key]).shape[0] if key in a else 0 for a in per], np.int64)
    return out


# -------------------------------------------------------------------------------- file writing
def npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.asanyarray(arr), allow_pickle=True)
    return buf.getvalue()


def zip_bytes(members: dict[str, bytes | Zeros], compress: bool = True) -> bytes:
    buf = io.BytesIO()
    write_zip(buf, members, compress)
    return buf.getvalue()


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    return zip_bytes({f"{k}.npy": npy_bytes(v) for k, v in arrays.items()})


def declared_npy(descr: str, shape: tuple[int, ...], data: bytes) -> bytes:
    """An npy member whose header declares `shape` but holds only `data`."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue() + data


@dataclass(frozen=True)
class Zeros:
    """An honest npy member of zeros, streamed into the zip (never held in memory at once)."""

    dtype: str
    shape: tuple[int, ...]

    def header(self) -> bytes:
        buf = io.BytesIO()
        d = {"descr": np.dtype(self.dtype).str, "fortran_order": False, "shape": self.shape}
        np.lib.format.write_array_header_1_0(buf, d)
        return buf.getvalue()


def write_zip(target: Any, members: dict[str, bytes | Zeros], compress: bool = True) -> None:
    """Write a zip to a path or file object; `Zeros` members are streamed in 16 MiB blocks."""
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED) as zf:
        for name, data in members.items():
            if isinstance(data, Zeros):
                left = math.prod(data.shape) * np.dtype(data.dtype).itemsize
                with zf.open(name, "w", force_zip64=True) as fh:
                    fh.write(data.header())
                    block = bytes(min(left, 1 << 24))
                    while left > 0:
                        fh.write(block[: min(left, len(block))])
                        left -= len(block)
            else:
                zf.writestr(name, data)


# ---------------------------------------------------------------------------------- the cases
@dataclass
class Case:
    """One mutated file and what must happen to it.

    Attributes:
        target: "scene" (one scene), "shard" (three scenes) or "proposals".
        mutation: name of the mutation; detail: its drawn parameters (for the report).
        expect: "reject" (the file breaks the format / a limit), "accept" (it stays valid),
            "any" (either may be right), "implausible" (proposals with NaN / inf / absurd poses:
            `feax score --nan-policy fail` must score them 0, every other run must refuse them).
        write: writes the file (or FIFO, folder, link) at the given path.
        tokens: the scene tokens of the (good) proposals that go with a scene target.
        probe: a string from the file that no message may show more than 80 characters of.
    """

    target: str
    mutation: str
    detail: str
    expect: str
    write: Callable[[Path], None]
    tokens: list[str] = field(default_factory=list)
    probe: str | None = None


def _write_bytes(data: bytes) -> Callable[[Path], None]:
    return lambda p: p.write_bytes(data)


def _arrays_case(target: str, per: list[dict[str, np.ndarray]], mutation: str, detail: str, expect: str, **kw) -> Case:
    arrays = per[0] if target == "scene" else stack_unchecked(per)
    tokens = [str(np.asarray(a["token"])) for a in per if "token" in a and np.asarray(a["token"]).shape == ()]
    return Case(target, mutation, detail, expect, _write_bytes(npz_bytes(arrays)), tokens, **kw)


def _scenes_for(target: str) -> list[dict[str, np.ndarray]]:
    per = base_scenes()
    return per[:1] if target == "scene" else per


@st.composite
def scene_semantic(draw: Any, target: str) -> Case:
    """A mutation of one scene's values (stacked into a shard afterwards)."""
    per = _scenes_for(target)
    s = draw(st.integers(0, len(per) - 1))
    a = per[s]
    kind = draw(st.sampled_from(["poke_float", "poke_int", "offsets", "token", "centerline", "physical", "flip_valid"]))
    if kind == "poke_float":
        key = draw(st.sampled_from([k for k in FLOAT_KEYS if k in a]))
        arr = np.array(a[key], np.float32, copy=True)
        value = draw(st.sampled_from([np.nan, np.inf, -np.inf, 1e30, -1e30, 3.4e38, 1e4, 150.0, 7.0, -1.0, 0.0, 1e-45]))
        idx = draw(st.integers(0, max(arr.size - 1, 0))) if arr.size else None
        if idx is None:
            return _arrays_case(target, per, kind, f"{key} is empty", "accept")
        with np.errstate(over="ignore"):
            arr.reshape(-1)[idx] = value
        a[key] = arr
        bad = not math.isfinite(value) or abs(value) > 1e3
        if key == "speed_limit":  # NaN means unknown
            bad = not math.isnan(value) and not 0 <= value < 100
        expect = "reject" if bad else "any"
        return _arrays_case(target, per, kind, f"scene {s} {key}[{idx}] = {value!r}", expect)
    if kind == "poke_int":
        key = draw(st.sampled_from(INT_KEYS))
        arr = np.array(a[key], copy=True)
        if arr.size == 0:
            return _arrays_case(target, per, kind, f"{key} is empty", "accept")
        idx = draw(st.integers(0, arr.size - 1))
        info = np.iinfo(arr.dtype)
        value = draw(st.sampled_from([-1, 0, 1, 7, info.max, info.min]))
        arr.reshape(-1)[idx] = value
        a[key] = arr
        return _arrays_case(target, per, kind, f"scene {s} {key}[{idx}] = {value}", "any")
    if kind == "offsets":
        off = np.array(a["polygon_offsets"], copy=True)
        how = draw(st.sampled_from(["swap", "last+1", "first=1", "huge", "degenerate"]))
        if how == "swap":
            off[1], off[2] = off[2], off[1]
        elif how == "last+1":
            off[-1] += 1
        elif how == "first=1":
            off[0] = 1
        elif how == "huge":
            off[1] = 2**62
        else:
            off[1] = off[0] + 2
        a["polygon_offsets"] = off
        return _arrays_case(target, per, kind, f"scene {s}: {how}", "reject")
    if kind == "token":
        tok = draw(st.sampled_from(sorted(ODD_TOKENS)))
        a["token"] = np.asarray(tok, np.str_)
        valid = ODD_TOKENS[tok]
        if target == "shard" and draw(st.booleans()):
            tok = str(per[(s + 1) % 3]["token"])
            a["token"] = np.asarray(tok, np.str_)
            return _arrays_case(target, per, kind, f"scene {s} duplicates token {tok!r}", "reject")
        return _arrays_case(
            target, per, kind, f"scene {s} token {tok!r}", "accept" if valid else "reject", probe=tok if tok else None
        )
    if kind == "centerline":
        c = np.asarray(a["centerline"])
        how = draw(st.sampled_from(["one", "none", "none_without_route", "spaced_3m", "far_vertex", "shorter"]))
        expect = "reject"
        if how == "one":
            a["centerline"] = c[:1]
        elif how == "none":
            a["centerline"] = c[:0]
        elif how == "none_without_route":
            a["centerline"] = c[:0]
            a["route_lane_ids"] = np.zeros(0, np.int64)
            expect = "accept"
        elif how == "spaced_3m":
            a["centerline"] = c * np.array([3.0, 1.0, 1.0], np.float32)
        elif how == "far_vertex":
            c = c.copy()
            c[len(c) // 2, 0] = 1e30
            a["centerline"] = c
        else:
            a["centerline"] = c[: len(c) // 2]
            expect = "accept"
        return _arrays_case(target, per, kind, f"scene {s}: {how}", expect)
    if kind == "physical":
        how = draw(
            st.sampled_from(["speed_150", "agent_speed_150", "size_zero", "size_50", "far_2km", "heading_100", "accel"])
        )
        if how == "speed_150":
            a["ego_velocity"] = np.array([150.0, 0.0], np.float32)
        elif how == "agent_speed_150":
            v = np.array(a["agent_velocity"], copy=True)
            if not v.size:
                return _arrays_case(target, per, kind, f"scene {s} has no agents", "accept")
            v[0] = (150.0, 0.0)
            a["agent_velocity"] = v
        elif how in ("size_zero", "size_50"):
            b = np.array(a["agent_boxes"], copy=True)
            valid = np.asarray(a["agent_valid"])
            if not valid.any():
                return _arrays_case(target, per, kind, f"scene {s} has no valid agent step", "accept")
            t, n = np.argwhere(valid)[0]
            b[t, n, 3] = 0.0 if how == "size_zero" else 50.0
            a["agent_boxes"] = b
        elif how == "far_2km":
            v = np.array(a["polygon_vertices"], copy=True)
            v[0] = (2000.0, 0.0)
            a["polygon_vertices"] = v
        elif how == "heading_100":
            f = np.array(a["expert_future"], copy=True)
            f[3, 2] = 100.0
            a["expert_future"] = f
        else:
            a["ego_acceleration"] = np.array([0.0, 500.0], np.float32)
        return _arrays_case(target, per, kind, f"scene {s}: {how}", "reject")
    valid = np.array(a["agent_valid"], copy=True)
    if valid.size:
        valid.reshape(-1)[draw(st.integers(0, valid.size - 1))] ^= True
        a["agent_valid"] = valid
    return _arrays_case(target, per, kind, f"scene {s} agent_valid flipped", "any")


def _format_dtype_ok(key: str, dtype: np.dtype, shard: bool) -> bool | None:
    """Whether a key of `dtype` still meets the format (None: not decided by the dtype alone)."""
    if key in SHARD_COUNT_KEYS:
        return dtype.kind in "iu" if shard else None
    want = {**_SPEC, **_OPTIONAL}[key][0]
    if want == "str":
        return None if dtype.kind == "U" else False
    return dtype == np.dtype(want)


@st.composite
def scene_structural(draw: Any, target: str) -> Case:
    """A mutation of the file's arrays: keys, dtypes, shapes, counts, extra members."""
    per = _scenes_for(target)
    shard = target == "shard"
    arrays = per[0] if not shard else stack_unchecked(per)
    tokens = [str(np.asarray(a["token"])) for a in per]
    kind = draw(st.sampled_from(["drop", "retype", "reshape", "counts", "extra", "objects", "reference", "cameras"]))
    expect = "reject"
    if kind == "drop":
        key = draw(st.sampled_from(sorted(arrays)))
        del arrays[key]
        expect = "accept" if key in _OPTIONAL else "reject"
        detail = key
    elif kind == "retype":
        key = draw(st.sampled_from(sorted(arrays)))
        new = np.dtype(
            draw(
                st.sampled_from(
                    ["float64", "float16", "float32", "int32", "int64", "int8", "uint8", "bool", "<U5", "S5"]
                )
            )
        )
        if new == arrays[key].dtype:
            return Case(target, kind, f"{key} unchanged", "accept", _write_bytes(npz_bytes(arrays)), tokens)
        with np.errstate(all="ignore"):
            try:
                arrays[key] = arrays[key].astype(new)
            except (ValueError, OverflowError, TypeError, UnicodeEncodeError):
                arrays[key] = np.zeros(arrays[key].shape, new)
        ok = _format_dtype_ok(key, new, shard)
        expect = "reject" if ok is False else "any"
        detail = f"{key} -> {new}"
    elif kind == "reshape":
        key = draw(st.sampled_from(sorted(arrays)))
        arr = arrays[key]
        how = draw(st.sampled_from(["add_axis", "drop_axis", "resize"]))
        expect = "reject"
        if how == "add_axis":
            arrays[key] = arr[..., None]
        elif how == "drop_axis" and arr.ndim:
            arrays[key] = arr[..., 0]
        elif arr.ndim:
            axis = draw(st.integers(0, arr.ndim - 1))
            size = draw(st.sampled_from([0, max(arr.shape[axis] - 1, 0), arr.shape[axis] + 1]))
            if size <= arr.shape[axis]:
                arrays[key] = np.take(arr, np.arange(size), axis=axis)
            else:
                pad = [(0, 0)] * arr.ndim
                pad[axis] = (0, size - arr.shape[axis])
                arrays[key] = np.pad(arr, pad)
            ragged_axis = _RAGGED[key][1] + (1 if shard else 0) if key in _RAGGED else None
            if axis == ragged_axis or size == arr.shape[axis]:
                expect = "any"
            how = f"resize axis {axis} to {size}"
        elif how != "drop_axis" or arr.ndim == 0:
            expect = "any"  # a 0-d array has no axis to drop or resize: unchanged
        detail = f"{key}: {how}"
    elif kind == "counts":
        if not shard:
            return Case(target, kind, "no counts in one scene", "accept", _write_bytes(npz_bytes(arrays)), tokens)
        key = draw(st.sampled_from(list(SHARD_COUNT_KEYS)))
        s = draw(st.integers(0, 2))
        value = draw(st.sampled_from([-1, 0, 1, 10**6, 2**40]))
        arrays[key] = arrays[key].copy()
        arrays[key][s] = value
        expect = "any" if value in (0, 1) else "reject"
        detail = f"{key}[{s}] = {value}"
    elif kind == "extra":
        arrays["vendor_extension"] = np.arange(draw(st.integers(0, 7)), dtype=np.float64)
        expect, detail = "accept", "an unknown key"
    elif kind == "objects":
        # an object array: its bytes are a pickle (`np.load(allow_pickle=True)` would run it)
        key = draw(st.sampled_from(["token", "vendor_objects", "agent_ids"]))
        kept: dict[str, bytes | Zeros] = {f"{k}.npy": npy_bytes(v) for k, v in arrays.items() if k != key}

        def write(p: Path, key: str = key, kept: dict[str, bytes | Zeros] = kept) -> None:
            obj = np.empty(1 if key != "token" else (), dtype=object)
            obj[...] = _Marker(str(p.parent.parent / "UNPICKLED"))
            p.write_bytes(zip_bytes({**kept, f"{key}.npy": npy_bytes(obj)}))

        return Case(
            target,
            kind,
            f"{key} as a pickled object array",
            "accept" if key == "vendor_objects" else "reject",
            write,
            tokens,
        )
    elif kind == "reference":
        how = draw(st.sampled_from(["empty_axis", "str", "bytes", "partial_nan"]))
        ref = arrays.get("reference_trajectory")
        if ref is None:
            return Case(target, kind, "no reference", "accept", _write_bytes(npz_bytes(arrays)), tokens)
        if how == "empty_axis":
            arrays["reference_trajectory"] = ref[..., :0, :]
        elif how == "str":
            arrays["reference_trajectory"] = ref.astype("<U8")
        elif how == "bytes":
            arrays["reference_trajectory"] = ref.astype("S8")
        else:
            ref = ref.copy()
            ref.reshape(-1, 51, 3)[0, 10, 0] = np.nan
            arrays["reference_trajectory"] = ref
        detail = how
    else:  # cameras
        how = draw(st.sampled_from(["float", "long", "control"]))
        cams = arrays.get("camera_paths")
        shape = cams.shape if cams is not None else ((3, 8) if shard else (8,))
        if how == "float":
            arrays["camera_paths"] = np.ones(shape, np.float32)
        elif how == "long":
            arrays["camera_paths"] = np.full(shape, "p" * 1000)
        else:
            arrays["camera_paths"] = np.full(shape, "cam\x00\x07/x.jpg")
        detail = how
        return Case(target, kind, detail, expect, _write_bytes(npz_bytes(arrays)), tokens, probe="p" * 1000)
    return Case(target, kind, detail, expect, _write_bytes(npz_bytes(arrays)), tokens)


def _bomb_members(kind: str, big: bool) -> dict[str, bytes | Zeros]:
    """Valid-looking scenes over a limit: many agents, a huge polygon, huge padded polygons."""
    a = base_scenes()[0]
    members: dict[str, bytes | Zeros]
    if kind == "agents":
        n = 2_000_000 if big else 20_001
        members = {f"{k}.npy": npy_bytes(v) for k, v in a.items() if not k.startswith("agent_")}
        members["agent_boxes.npy"] = Zeros("float32", (51, n, 5))
        members["agent_valid.npy"] = Zeros("bool", (51, n))
        members["agent_types.npy"] = Zeros("int8", (n,))
        members["agent_velocity.npy"] = Zeros("float32", (n, 2))
        members["agent_ids.npy"] = Zeros("int64", (n,))
        return members
    if kind == "vertices":
        v = 100_000_000 if big else 200_000
        members = {f"{k}.npy": npy_bytes(x) for k, x in a.items() if not k.startswith("polygon_")}
        members["polygon_vertices.npy"] = Zeros("float32", (v, 2))
        members["polygon_offsets.npy"] = npy_bytes(np.array([0, v], np.int64))
        members["polygon_types.npy"] = npy_bytes(np.zeros(1, np.int8))
        members["polygon_ids.npy"] = npy_bytes(np.ones(1, np.int64))
        members["route_lane_ids.npy"] = npy_bytes(np.zeros(0, np.int64))
        return members
    # padded: one ring of 90,000 vertices (a circle) and 3,000 triangles: V under its limit, but
    # batching would pad every triangle to 90,000 vertices
    angle = np.linspace(0, 2 * np.pi, 90_000, endpoint=False)
    ring = 50 * np.stack([np.cos(angle), np.sin(angle)], -1)
    tri = np.array([[0, 0], [1, 0], [0, 1]], np.float64)
    verts = np.concatenate([ring] + [tri + (i % 50, i // 50) for i in range(3000)]).astype(np.float32)
    arrays = dict(a)
    arrays.update(
        polygon_vertices=verts,
        polygon_offsets=np.concatenate([[0, 90_000], 90_000 + 3 * np.arange(1, 3001)]).astype(np.int64),
        polygon_types=np.zeros(3001, np.int8),
        polygon_ids=np.arange(3001, dtype=np.int64),
        route_lane_ids=np.zeros(0, np.int64),
    )
    return {f"{k}.npy": npy_bytes(v) for k, v in arrays.items()}


@lru_cache(maxsize=8)
def _small_bomb(kind: str) -> bytes:
    return zip_bytes(_bomb_members(kind, False))


def _bomb_writer(kind: str, big: bool) -> Callable[[Path], None]:
    if not big:
        return _write_bytes(_small_bomb(kind))
    return lambda p: write_zip(p, _bomb_members(kind, True))


@st.composite
def file_level(draw: Any, target: str, big: bool = False) -> Case:
    """A mutation of the file as bytes or as a file-system object."""
    if target == "proposals":
        tokens = ["fz-a", "fz-b", "fz-c"]
        valid = npz_bytes({"tokens": np.array(tokens), "trajectories": good_proposals(tokens)})
    else:
        per = _scenes_for(target)
        tokens = [str(a["token"]) for a in per]
        valid = npz_bytes(per[0] if target == "scene" else stack_unchecked(per))
    kind = draw(
        st.sampled_from(
            [
                "truncate",
                "flip",
                "empty",
                "random",
                "json",
                "npy",
                "pickle",
                "gzip",
                "huge_header",
                "bomb",
                "fifo",
                "directory",
                "device",
                "stored_lie",
            ]
        )
    )
    expect = "reject"
    if kind == "truncate":
        n = draw(st.integers(0, len(valid) - 1))
        return Case(target, kind, f"{n} of {len(valid)} bytes", expect, _write_bytes(valid[:n]), tokens)
    if kind == "flip":
        data = bytearray(valid)
        where = draw(st.lists(st.integers(0, len(data) - 1), min_size=1, max_size=8))
        for i in where:
            data[i] ^= draw(st.integers(1, 255))
        return Case(target, kind, f"bytes {where[:4]}...", "any", _write_bytes(bytes(data)), tokens)
    if kind == "empty":
        return Case(target, kind, "0 bytes", expect, _write_bytes(b""), tokens)
    if kind == "random":
        n = draw(st.integers(1, 4096))
        seed = draw(st.integers(0, 2**31 - 1))
        data = np.random.default_rng(seed).bytes(n)
        return Case(target, kind, f"{n} random bytes", expect, _write_bytes(data), tokens)
    if kind == "json":
        return Case(
            target, kind, "a JSON text", expect, _write_bytes(b'{"token": "fz-a", "ego_velocity": [1, 2]}'), tokens
        )
    if kind == "npy":
        return Case(target, kind, "a plain .npy", expect, _write_bytes(npy_bytes(np.zeros((4, 3), np.float32))), tokens)
    if kind == "pickle":
        proto = draw(st.integers(2, pickle.HIGHEST_PROTOCOL))

        def write(p: Path, proto: int = proto) -> None:
            p.write_bytes(pickle.dumps({"token": _Marker(str(p.parent.parent / "UNPICKLED"))}, protocol=proto))

        return Case(target, kind, f"a pickle (protocol {proto})", expect, write, tokens)
    if kind == "gzip":
        return Case(target, kind, "a gzipped .npz", expect, _write_bytes(gzip.compress(valid)), tokens)
    if kind == "huge_header":
        # a ~1 kB file whose header declares 1e10 rows
        key = (
            "trajectories"
            if target == "proposals"
            else draw(st.sampled_from(["polygon_vertices", "agent_boxes", "ego_history", "token"]))
        )
        shape = {
            "trajectories": (10**10, 3, 8, 3),
            "polygon_vertices": (10**10, 2),
            "agent_boxes": (51, 10**10, 5),
            "ego_history": (10**10, 3),
            "token": (),
        }[key]
        descr = "<U1000000000" if key == "token" else "<f4"
        if target == "shard" and key != "token":
            shape = (3, *shape)
        with zipfile.ZipFile(io.BytesIO(valid)) as zf:
            members = {n: zf.read(n) for n in zf.namelist()}
        members[f"{key}.npy"] = declared_npy(descr, shape, bytes(16))
        return Case(target, kind, f"{key} declares {shape}", expect, _write_bytes(zip_bytes(dict(members))), tokens)
    if kind == "stored_lie":
        # the zip directory says the member is small, the header says large
        with zipfile.ZipFile(io.BytesIO(valid)) as zf:
            members = {n: zf.read(n) for n in zf.namelist()}
        name = sorted(members)[draw(st.integers(0, len(members) - 1))]
        head = members[name][:128]
        return Case(
            target,
            kind,
            f"{name} cut to its header",
            expect,
            _write_bytes(zip_bytes({**members, name: head}, compress=False)),
            tokens,
        )
    if kind == "bomb":
        if target == "proposals":
            n = 2_000_000 if big else 20_001
            members: dict[str, bytes | Zeros] = {
                "tokens.npy": npy_bytes(np.array(["fz-a"])),
                "trajectories.npy": Zeros("float32", (1, n, 8, 3)),
            }
            return Case(target, kind, f"{n} proposals per scene", expect, lambda p: write_zip(p, members), tokens)
        which = draw(st.sampled_from(["agents", "vertices", "padded"]))
        return Case(target, kind, f"{which} ({'big' if big else 'small'})", expect, _bomb_writer(which, big), tokens)
    if kind == "fifo":
        return Case(target, kind, "a FIFO named .npz", expect, lambda p: os.mkfifo(p), tokens)
    if kind == "directory":
        return Case(target, kind, "a folder named .npz", expect, lambda p: p.mkdir(), tokens)
    return Case(target, kind, "a link to /dev/zero", expect, lambda p: p.symlink_to("/dev/zero"), tokens)


@st.composite
def proposals_arrays(draw: Any) -> Case:
    """A mutation of a proposals file's arrays."""
    tokens = ["fz-a", "fz-b", "fz-c"]
    arrays: dict[str, np.ndarray] = {"tokens": np.array(tokens), "trajectories": good_proposals(tokens)}
    kind = draw(st.sampled_from(["drop", "retype", "reshape", "poke", "tokens", "empty"]))
    expect = "reject"
    probe = None
    if kind == "drop":
        key = draw(st.sampled_from(["tokens", "trajectories"]))
        del arrays[key]
        detail = key
    elif kind == "retype":
        key = draw(st.sampled_from(["tokens", "trajectories"]))
        new = np.dtype(draw(st.sampled_from(["float64", "float16", "int64", "bool", "<U5", "S5"])))
        with np.errstate(all="ignore"):
            arrays[key] = arrays[key].astype(new) if not (key == "tokens" and new.kind in "fib") else np.zeros(3, new)
        if key == "trajectories" and new.kind == "f":
            expect = "accept"
        if key == "tokens" and new.kind == "U":
            expect = "accept"
        detail = f"{key} -> {new}"
    elif kind == "reshape":
        how = draw(st.sampled_from(["H=7", "H=9", "no_G_axis", "extra_axis", "S_mismatch"]))
        t = arrays["trajectories"]
        arrays["trajectories"] = {
            "H=7": t[:, :, :7],
            "H=9": np.concatenate([t, t[:, :, :1]], 2),
            "no_G_axis": t[:, 0],
            "extra_axis": t[None],
            "S_mismatch": t[:2],
        }[how]
        detail = how
    elif kind == "poke":
        value = draw(st.sampled_from([np.nan, np.inf, -np.inf, 1e30, 3.4e38, 1e300, 5e3, 7.0, -7.0, 100.0]))
        dtype = np.float64 if value == 1e300 else np.float32
        t = arrays["trajectories"].astype(dtype)
        s, g, h, c = (draw(st.integers(0, n - 1)) for n in t.shape)
        with np.errstate(over="ignore"):
            t[s, g, h, c] = value
        arrays["trajectories"] = t
        implausible = (
            not math.isfinite(float(t[s, g, h, c]))
            or (c < 2 and abs(value) > 1e3)
            or (c == 2 and abs(value) > 2 * math.pi)
        )
        expect = "implausible" if implausible else "accept"
        detail = f"[{s}, {g}, {h}, {c}] = {value!r} ({np.dtype(dtype).name})"
    elif kind == "tokens":
        tok = draw(st.sampled_from(sorted(ODD_TOKENS) + ["zzz-unknown", "DUP"]))
        toks = list(tokens)
        toks[1] = toks[0] if tok == "DUP" else tok
        arrays["tokens"] = np.array(toks)
        probe = tok or None
        detail = f"token 1 = {tok!r}"
    else:
        which = draw(st.sampled_from(["S=0", "G=0"]))
        if which == "S=0":
            arrays = {"tokens": np.array([], np.str_), "trajectories": np.zeros((0, K, 8, 3), np.float32)}
        else:
            arrays["trajectories"] = np.zeros((3, 0, 8, 3), np.float32)
        detail = which
    return Case("proposals", kind, detail, expect, _write_bytes(npz_bytes(arrays)), tokens, probe=probe)


def cases(big: bool = False) -> st.SearchStrategy[Case]:
    """Every kind of mutated file, scene, shard and proposals alike."""
    return st.one_of(
        scene_semantic("scene"),
        scene_semantic("shard"),
        scene_structural("scene"),
        scene_structural("shard"),
        file_level("scene", big),
        file_level("shard", big),
        proposals_arrays(),
        file_level("proposals", big),
    )


# ------------------------------------------------------------------------------------ running
@contextlib.contextmanager
def _time_limit(seconds: float) -> Iterator[None]:
    def on_alarm(signum: int, frame: Any) -> None:
        raise Hang(f"no result in {seconds:g} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


_CLEAN = (FeaxError, SceneFormatError, ProposalsFormatError, DatasetIntegrityError)


def classify(exc: BaseException, probe: str | None) -> tuple[str, str]:
    """(outcome, message) of an exception a run ended with."""
    if isinstance(exc, Hang):
        return "hang", str(exc)
    deliberate = isinstance(exc, _CLEAN) or (type(exc) is ValueError and re.match(r"feax [\w-]+: ", str(exc)))
    line = _one_line(exc)
    if not deliberate:
        return "crash", f"{type(exc).__name__}: {line[:300]}"
    if "\n" in line:
        return "crash", f"a message of several lines: {line[:300]!r}"
    if probe and len(probe) > 80 and probe[:81] in line:
        return "wrong", f"echoes more than 80 characters of the file: {line[:120]!r}"
    return "error", line


@lru_cache(maxsize=1)
def _planner() -> torch.nn.Module:
    from feax.denoisers import DiTDenoiser
    from feax.encoders import BEVRasterEncoder, EgoStatusEncoder
    from feax.planner import DiffusionPlanner
    from feax.regularisers.curvature import AdaptiveCurvatureRegulariser

    torch.manual_seed(0)
    return DiffusionPlanner(
        DiTDenoiser(width=32, depth=1, heads=2, token_dim=16),
        encoders=[
            EgoStatusEncoder(out_dim=16, hidden=16),
            BEVRasterEncoder(in_channels=9, channels=[4, 8], out_dim=16, token_grid=2),
        ],
        regularisers=[AdaptiveCurvatureRegulariser(weight=0.003, min_speed_mps=1.0, max_excess=1.0)],
    )


def _fit_path(files: list[Path]) -> str:
    """The fit data path: dataset, collate (with the BEV raster), one training loss."""
    from feax.data.datamodule import SceneDataset, SceneExtras, collate
    from feax.data.raster import RasterConfig

    ds = SceneDataset(
        files,
        transform=SceneExtras(bev=RasterConfig(x_min=-16.0, x_max=46.0, y_min=-30.0, y_max=30.0, resolution_m=2.0)),
    )
    batch = collate([ds[i] for i in range(len(ds))])
    loss = _planner().loss(batch, generator=torch.Generator().manual_seed(0))["loss"]
    return "ok" if bool(torch.isfinite(loss)) else f"non-finite loss {float(loss)}"


def _check_score_csv(path: Path, rows_expected: int) -> str | None:
    rows = list(csv.DictReader(open(path, encoding="utf-8")))
    if len(rows) != rows_expected:
        return f"{len(rows)} rows, {rows_expected} expected"
    for r in rows:
        for k in ("nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms", "progress_m"):
            v = float(r[k])
            if not math.isfinite(v) or (k != "progress_m" and not 0.0 <= v <= 1.0):
                return f"{k} = {r[k]} for {r['token']!r} {r['proposal']}"
    return None


def _check_feasibility_csv(path: Path, rows_expected: int) -> str | None:
    rows = list(csv.DictReader(open(path, encoding="utf-8")))
    if len(rows) != rows_expected:
        return f"{len(rows)} rows, {rows_expected} expected"
    for r in rows:
        k, sdf = float(r["max_abs_curvature"]), float(r["min_corner_sdf_m"])
        if not (math.isfinite(k) and k >= 0 and math.isfinite(sdf)) or {
            r["curvature_violation"],
            r["drivable_violation"],
        } - {"0", "1"}:
            return f"row {r}"
    return None


def run_case(case: Case, root: Path, nan_policy: str = "raise", dtype: str = "float64") -> dict[str, tuple[str, str]]:
    """Run one case in the empty folder `root`: command -> (outcome, detail)."""
    (root / "in").mkdir()
    target = root / "in" / "x.npz"
    case.write(target)
    good_scenes = root / "good.npz"
    good_props = root / "good_props.npz"
    if case.target == "proposals":
        good_scenes.write_bytes(_good_shard())
        scenes_arg, props_arg = good_scenes, target
        commands = ("score", "feasibility")
        tokens = ["fz-a", "fz-b", "fz-c"]
    else:
        np.savez(
            good_props, tokens=np.array(case.tokens or ["fz-a"]), trajectories=good_proposals(case.tokens or ["fz-a"])
        )
        scenes_arg, props_arg = target, good_props
        commands = COMMANDS
        tokens = case.tokens
    results: dict[str, tuple[str, str]] = {}
    for cmd in commands:
        out = root / f"{cmd}.csv"
        argv = {
            "validate": ["validate", str(target)],
            "score": [
                "score",
                "--scenes",
                str(scenes_arg),
                "--proposals",
                str(props_arg),
                "--out",
                str(out),
                "--nan-policy",
                nan_policy,
                "--dtype",
                dtype,
            ],
            "feasibility": [
                "feasibility",
                "--scenes",
                str(scenes_arg),
                "--proposals",
                str(props_arg),
                "--out",
                str(out),
            ],
        }.get(cmd)
        stdout, stderr = io.StringIO(), io.StringIO()
        try:
            with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr), _time_limit(PER_RUN_LIMIT_S):
                if argv is None:
                    status = _fit_path([target])
                    rc = 0 if status == "ok" else -1
                else:
                    rc = main(["--debug", *argv])
                    status = ""
        except BaseException as exc:  # noqa: B036 - Hang, and whatever a crash raises
            if isinstance(exc, KeyboardInterrupt):
                raise
            results[cmd] = classify(exc, case.probe)
            continue
        if rc == -1:
            results[cmd] = ("wrong", status)
        elif rc != 0:
            text = stdout.getvalue() + stderr.getvalue()
            results[cmd] = ("crash", text[-300:]) if "Traceback" in text else ("error", text.strip()[-200:])
            if case.probe and len(case.probe) > 80 and case.probe[:81] in text:
                results[cmd] = ("wrong", "echoes more than 80 characters of the file")
        elif cmd == "score":
            bad = _check_score_csv(out, len(tokens) * K)
            results[cmd] = ("wrong", bad) if bad else ("ok", "")
        elif cmd == "feasibility":
            bad = _check_feasibility_csv(out, len(tokens) * K)
            results[cmd] = ("wrong", bad) if bad else ("ok", "")
        else:
            results[cmd] = ("ok", "")
    return {cmd: _judge(case, cmd, outcome, detail, root, nan_policy) for cmd, (outcome, detail) in results.items()}


@lru_cache(maxsize=1)
def _good_shard() -> bytes:
    return npz_bytes(stack_shard([Scene.from_arrays(a) for a in base_scenes()]))


def _judge(case: Case, cmd: str, outcome: str, detail: str, root: Path, nan_policy: str) -> tuple[str, str]:
    """Hold an outcome against what the mutation demands."""
    if (root / "UNPICKLED").exists():
        return "wrong", "a pickle was unpickled"
    if outcome not in ("ok", "error"):
        return outcome, detail
    expect = case.expect
    if expect == "implausible":
        must_accept = cmd == "score" and nan_policy == "fail"
        if must_accept and outcome == "error":
            return "refused", f"--nan-policy fail must score implausible proposals 0: {detail}"
        if must_accept and outcome == "ok":
            rows = list(csv.DictReader(open(root / "score.csv", encoding="utf-8")))
            if not any(float(r["pdms"]) == 0.0 for r in rows):
                return "wrong", "an implausible proposal was not scored 0"
        if not must_accept and outcome == "ok":
            return "wrong", "implausible proposals accepted"
        return outcome, detail
    if expect == "reject" and outcome == "ok":
        return "wrong", f"accepted a file that breaks the format or a limit ({case.mutation}: {case.detail})"
    if expect == "accept" and outcome == "error" and not _legit_refusal(case, cmd, detail):
        return "refused", detail
    return outcome, detail


def _legit_refusal(case: Case, cmd: str, detail: str) -> bool:
    # an accepted scene file scores only with proposals of its tokens; a scene without a route
    # (and so without a centerline) scores only with a reference_trajectory: PDM-Closed needs one
    return "not in the scenes" in detail or "not found under" in detail or "has no route centerline" in detail


def worst(outcomes: dict[str, tuple[str, str]]) -> str:
    order = {o: i for i, o in enumerate(OUTCOMES)}
    return max((o for o, _ in outcomes.values()), key=order.__getitem__)


def sample(
    num_cases: int, seed: int, big: bool = False, verbose: bool = False
) -> tuple[Counter, dict[str, Counter], list[tuple]]:
    """Run `num_cases` drawn cases (hypothesis, seeded): (per-case worst outcome counts,
    command -> outcome counts, the failures)."""
    per_case: Counter = Counter()
    per_command: dict[str, Counter] = {c: Counter() for c in COMMANDS}
    failures: list[tuple] = []

    @hypothesis_seed(seed)
    @settings(
        max_examples=num_cases,
        deadline=None,
        database=None,
        derandomize=False,
        suppress_health_check=list(HealthCheck),
        phases=["generate"],
    )
    @given(
        case=cases(big), nan_policy=st.sampled_from(["raise", "fail"]), dtype=st.sampled_from(["float64", "float32"])
    )
    def one(case: Case, nan_policy: str, dtype: str) -> None:
        with tempfile.TemporaryDirectory(prefix="feax-fuzz-") as d:
            res = run_case(case, Path(d), nan_policy, dtype)
        per_case[worst(res)] += 1
        for cmd, (o, detail) in res.items():
            per_command[cmd][o] += 1
            if o not in ("ok", "error"):
                failures.append((case.target, case.mutation, case.detail, cmd, o, detail))
        if verbose:
            print(f"{worst(res):8} {case.target:9} {case.mutation:12} {case.detail[:60]}", flush=True)

    one()
    return per_case, per_command, failures


def main_cli(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--big", action="store_true", help="full-size decompression bombs (2e6 agents, 1e8 vertices)")
    parser.add_argument("--verbose", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    per_case, per_command, failures = sample(args.cases, args.seed, args.big, args.verbose)
    print(f"{sum(per_case.values())} cases (seed {args.seed}) in {time.perf_counter() - t0:.0f} s")
    print("cases by worst outcome: " + ", ".join(f"{o} {per_case[o]}" for o in OUTCOMES))
    for cmd, c in per_command.items():
        print(f"  {cmd:<12} " + ", ".join(f"{o} {c[o]}" for o in OUTCOMES))
    for f in failures[:50]:
        print("FAIL", *f, sep=" | ")
    return 0 if not failures else 1


if __name__ == "__main__":
    sys.exit(main_cli())
