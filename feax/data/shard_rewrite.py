"""Rewriting a shard's PDM-Closed references without rebuilding the shard (`feax reference`).

A shard read with `read_scene_file` keeps its validated padded arrays; only the
``reference_trajectory`` key changes. The other members keep their stored compressed bytes
when they still serialise to the stored size and CRC, and the archive is laid out as
`feax.data.scene` writes it with zipfile, so a shard feax wrote becomes exactly the file
`write_shard` writes for its scenes with the new references.
"""

from __future__ import annotations

import io
import os
import struct
import zipfile
import zlib

import numpy as np

from feax.data.limits import read_limits
from feax.data.scene import _ZIP_DATE, SceneFormatError, SceneLimitError, _range_problem, npz_bytes
from feax.io import open_regular_file
from feax.types import NUM_AGENT_STEPS

__all__ = ["shard_bytes_with_references"]

# zip records as `zipfile` writes them for `_write_zip` (no zip64, no extra fields, no comment)
_ZIP_LOCAL = struct.Struct("<4s2B4HL2L2H")
_ZIP_CENTRAL = struct.Struct("<4s4B4HL2L5H2L")
_ZIP_END = struct.Struct("<4s4H2LH")
_ZIP_SMALL = 1 << 30  # bytes: below every zip64 threshold


def _zip_deflated(members: list[tuple[str, int, int, bytes]]) -> bytes:
    """The archive `_write_zip` (compressed) writes, from already deflated members.

    Args:
        members: (name, crc32, uncompressed size, raw deflate stream), in archive order.
    """
    dosdate = (_ZIP_DATE[0] - 1980) << 9 | _ZIP_DATE[1] << 5 | _ZIP_DATE[2]
    dostime = _ZIP_DATE[3] << 11 | _ZIP_DATE[4] << 5 | _ZIP_DATE[5] // 2
    out, central = io.BytesIO(), []
    for name, crc, size, raw in members:
        fn = name.encode("ascii")
        offset = out.tell()
        out.write(
            _ZIP_LOCAL.pack(
                b"PK\x03\x04", 20, 0, 0, zipfile.ZIP_DEFLATED, dostime, dosdate, crc, len(raw), size, len(fn), 0
            )
        )
        out.write(fn)
        out.write(raw)
        central.append(
            _ZIP_CENTRAL.pack(
                b"PK\x01\x02",
                20,
                3,
                20,
                0,
                0,
                zipfile.ZIP_DEFLATED,
                dostime,
                dosdate,
                crc,
                len(raw),
                size,
                len(fn),
                0,
                0,
                0,
                0,
                0o644 << 16,
                offset,
            )
            + fn
        )
    start = out.tell()
    for c in central:
        out.write(c)
    out.write(_ZIP_END.pack(b"PK\x05\x06", 0, 0, len(central), len(central), out.tell() - start, start, 0))
    return out.getvalue()


def _stored_deflated(path: str | os.PathLike) -> dict[str, tuple[int, int, bytes]]:
    """A zip's deflated ``.npy`` members as stored: key -> (crc32, uncompressed size, raw stream)."""
    out: dict[str, tuple[int, int, bytes]] = {}
    with open_regular_file(path) as fh, zipfile.ZipFile(fh) as zf:
        for info in zf.infolist():
            if not info.filename.endswith(".npy") or info.compress_type != zipfile.ZIP_DEFLATED or info.flag_bits & 1:
                continue
            fh.seek(info.header_offset)
            head = fh.read(_ZIP_LOCAL.size)
            if len(head) != _ZIP_LOCAL.size or head[:4] != b"PK\x03\x04":
                continue
            name_len, extra_len = _ZIP_LOCAL.unpack(head)[-2:]
            fh.seek(info.header_offset + _ZIP_LOCAL.size + name_len + extra_len)
            raw = fh.read(info.compress_size)
            if len(raw) == info.compress_size:
                out[info.filename[:-4]] = (info.CRC, info.file_size, raw)
    return out


def shard_bytes_with_references(
    arrays: dict[str, np.ndarray], references: np.ndarray, source: str | os.PathLike | None = None
) -> bytes:
    """The bytes of a shard read with `read_scene_file` whose ``reference_trajectory`` is replaced.

    The other arrays are written as read (they were validated then), so a shard that feax wrote
    gives the bytes `write_shard` would give for its scenes with these references, without
    unpadding, re-validating and re-padding every scene; only the new key is checked. With
    `source` (the file the arrays were read from), a member whose array serialises to the
    stored member's size and CRC keeps its stored compressed bytes instead of being compressed
    again (for a file feax wrote, the same bytes; compression is most of a rewrite's cost).

    Args:
        arrays: the shard's arrays (`read_scene_file`).
        references: (S, 51, 3) float32 poses, NaN rows for the scenes without a reference.
        source: the shard file, to copy unchanged members from.
    """
    num_scenes = int(np.asarray(arrays["token"]).shape[0])
    ref = np.asarray(references, np.float32)
    if ref.shape != (num_scenes, NUM_AGENT_STEPS, 3):
        raise ValueError(f"references must be ({num_scenes}, {NUM_AGENT_STEPS}, 3), got {ref.shape}")
    rows = np.isnan(ref).reshape(num_scenes, -1)
    if not (rows.all(1) | ~rows.any(1)).all() or not np.isfinite(ref[~rows.all(1)]).all():
        raise ValueError("references: a scene's poses must be all finite (or all NaN: no reference)")
    lengths = {"centerline": arrays["num_centerline"], "route_lane_ids": arrays["num_route_lanes"]}
    bad = _range_problem({"reference_trajectory": ref}, lengths, read_limits())
    if bad:
        raise (SceneLimitError if bad[3] else SceneFormatError)(
            None, str(np.asarray(arrays["token"])[bad[0]]), bad[1], bad[2]
        )
    out = {k: np.asarray(v) for k, v in arrays.items()}
    if rows.all():
        out.pop("reference_trajectory", None)
    else:
        out["reference_trajectory"] = ref
    if "speed_limit" not in out:  # as `stack_shard`: NaN, the limit unknown
        out["speed_limit"] = np.full(num_scenes, np.nan, np.float32)
    cams = out.get("camera_paths")
    if cams is not None and not any(cams.reshape(-1).tolist()):
        del out["camera_paths"]  # no scene has camera paths (`stack_shard` writes none)
    if source is None:
        return npz_bytes(out)
    stored = _stored_deflated(source)
    members = []
    for key in sorted(out):
        buf = io.BytesIO()
        np.lib.format.write_array(buf, out[key], allow_pickle=False)
        npy = buf.getvalue()
        crc = zlib.crc32(npy)
        if len(npy) > _ZIP_SMALL:
            return npz_bytes(out)  # zip64 territory: let zipfile lay it out
        old = stored.get(key)
        if key != "reference_trajectory" and old is not None and old[:2] == (crc, len(npy)):
            raw = old[2]
        else:  # as zipfile compresses (level 6, raw deflate)
            c = zlib.compressobj(6, zlib.DEFLATED, -15)
            raw = c.compress(npy) + c.flush()
        members.append((f"{key}.npy", crc, len(npy), raw))
    return _zip_deflated(members)
