"""Dataset manifests: what a generated dataset folder holds, and its integrity (sha256 per shard).

A dataset folder looks like::

    <root>/manifest.json            counts, seed, generator version, one entry per shard
    <root>/stats.json               min/max of the train split's expert future (x, y, heading)
    <root>/train/shard-00000.npz    shards of scenes (scene format v1, `feax.data.scene`)
    <root>/val/...  <root>/test/...  <root>/test-hard/...

The manifest is rewritten (atomically) after every finished shard, so an interrupted run knows
which shards are done; a shard whose bytes do not match its recorded sha256 is reported with
the file name on load.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from feax.data.limits import clip_text
from feax.data.scene import read_scenes, scene_files
from feax.io import atomic_open, open_regular_file

MANIFEST_NAME = "manifest.json"
MAX_JSON_BYTES = 64 << 20  # a manifest of 100k shards is ~20 MB
STATS_NAME = "stats.json"
SPLITS = ("train", "val", "test", "test-hard")


class DatasetIntegrityError(ValueError):
    """A dataset folder is inconsistent with its manifest (missing shard, checksum mismatch)."""


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def write_json_atomic(path: str | os.PathLike, obj: Any) -> Path:
    """Write JSON (sorted keys, fixed indentation) atomically, so the bytes depend only on `obj`."""
    path = Path(path)
    with atomic_open(path, "w", encoding="utf-8") as fh:
        json.dump(obj, fh, indent=1, sort_keys=True)
        fh.write("\n")
    return path


@dataclass
class ShardEntry:
    """One finished shard: path relative to the dataset root, scene count, sha256 of the bytes.

    ``pending_sha256`` is set only while the shard is being rewritten (`replace_shard`, used by
    ``feax reference``): the file may then hold either version, and both are accepted.
    """

    file: str
    count: int
    sha256: str
    drafts: int = 0  # scenes drawn, including the rejected ones
    rejected: dict[str, int] = field(default_factory=dict)  # reason -> rejected drafts
    pending_sha256: str | None = None

    def matches(self, digest: str) -> bool:
        """Whether a file of sha256 `digest` is this shard (either version during a rewrite)."""
        return digest == self.sha256 or (self.pending_sha256 is not None and digest == self.pending_sha256)


@dataclass
class Manifest:
    """Contents of ``manifest.json``.

    Attributes:
        generator: generator id (``feax.data.synthetic``).
        generator_version: bumps whenever the same seed would give different scenes.
        format_version: scene format version of the shards.
        seed: the master seed.
        shard_size: scenes per shard (the last shard of a split may hold fewer).
        planned: split -> number of scenes asked for.
        shards: split -> finished shards, in order.
        config: the generator settings that shaped the data (recorded for provenance).
        complete: True once every planned shard is written.
    """

    generator: str
    generator_version: str
    format_version: int
    seed: int
    shard_size: int
    planned: dict[str, int]
    shards: dict[str, list[ShardEntry]] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)
    complete: bool = False

    def counts(self) -> dict[str, int]:
        """split -> number of scenes in its finished shards."""
        return {s: sum(e.count for e in self.shards.get(s, [])) for s in self.planned}

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        for entries in d["shards"].values():
            for e in entries:
                if e["pending_sha256"] is None:  # manifests without a rewrite in flight stay as they were
                    del e["pending_sha256"]
        d["counts"] = self.counts()
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any], file: str | os.PathLike | None = None) -> "Manifest":
        try:
            shards = {s: [ShardEntry(**e) for e in lst] for s, lst in d.get("shards", {}).items()}
            return cls(
                generator=str(d["generator"]),
                generator_version=str(d["generator_version"]),
                format_version=int(d["format_version"]),
                seed=int(d["seed"]),
                shard_size=int(d["shard_size"]),
                planned={str(k): int(v) for k, v in d["planned"].items()},
                shards=shards,
                config=dict(d.get("config", {})),
                complete=bool(d.get("complete", False)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetIntegrityError(f"{file or MANIFEST_NAME}: malformed manifest ({exc!r})") from None

    def write(self, root: str | os.PathLike) -> Path:
        return write_json_atomic(Path(root) / MANIFEST_NAME, self.to_json())


def read_manifest(root: str | os.PathLike) -> Manifest | None:
    """The manifest of a dataset folder, or None when there is none."""
    path = Path(root) / MANIFEST_NAME
    if not path.exists():
        return None
    d = _read_json(path, "manifest")
    if not isinstance(d, dict):
        raise DatasetIntegrityError(f"{path}: malformed manifest (not a JSON object)")
    return Manifest.from_json(d, path)


def _read_json(path: Path, what: str) -> Any:
    """A small JSON file of a dataset folder (a regular file only, at most MAX_JSON_BYTES)."""
    try:
        with open_regular_file(path) as fh:
            raw = fh.read(MAX_JSON_BYTES + 1)
    except OSError as exc:
        raise DatasetIntegrityError(f"{path}: the {what} cannot be read ({clip_text(str(exc))})") from None
    if len(raw) > MAX_JSON_BYTES:
        raise DatasetIntegrityError(f"{path}: the {what} is over {MAX_JSON_BYTES >> 20} MiB")
    try:
        return json.loads(raw.decode("utf-8"))
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError
        raise DatasetIntegrityError(f"{path}: not valid JSON ({clip_text(str(exc))})") from None


def verify_shard(root: str | os.PathLike, entry: ShardEntry) -> Path:
    """Check that a shard exists and its bytes match the manifest; return its path."""
    path = Path(root) / entry.file
    if not path.exists():
        raise DatasetIntegrityError(f"{path}: shard listed in {Path(root) / MANIFEST_NAME} is missing")
    got = sha256_file(path)
    if not entry.matches(got):
        raise DatasetIntegrityError(
            f"{path}: checksum mismatch (sha256 {got[:16]}..., manifest says {entry.sha256[:16]}...): "
            "the file is corrupted or was modified; delete it and rerun `feax generate` with the same "
            "arguments to regenerate it"
        )
    return path


def find_shard_entry(path: str | os.PathLike) -> tuple[Path, ShardEntry] | None:
    """(dataset root, entry) of the nearest manifest above `path` that lists it, else None."""
    path = Path(path).resolve()
    for root in path.parents:
        man = read_manifest(root)
        if man is None:
            continue
        rel = path.relative_to(root).as_posix()
        for entries in man.shards.values():
            for e in entries:
                if e.file == rel:
                    return root, e
        return None
    return None


def replace_shard(path: str | os.PathLike, data: bytes) -> bool:
    """Replace the file `path` by `data` (atomically), keeping the manifest that lists it (if any)
    consistent at every instant, so a kill anywhere leaves a dataset that still verifies.

    Three atomic steps: the manifest records the new sha256 as pending (both versions verify),
    the file is replaced, the manifest makes the new sha256 the only one. Returns whether a
    manifest was updated. Not safe against another process rewriting the same manifest.
    """
    found = find_shard_entry(path)
    if found is None:
        with atomic_open(path, "wb") as fh:
            fh.write(data)
        return False
    root, _ = found
    digest = hashlib.sha256(data).hexdigest()
    man = read_manifest(root)
    assert man is not None  # found above
    rel = Path(path).resolve().relative_to(root).as_posix()
    entry = next(e for entries in man.shards.values() for e in entries if e.file == rel)
    entry.pending_sha256 = digest
    man.write(root)
    with atomic_open(path, "wb") as fh:
        fh.write(data)
    entry.sha256, entry.pending_sha256 = digest, None
    man.write(root)
    return True


def split_shard_files(root: str | os.PathLike, split: str, verify: bool = True) -> list[tuple[Path, int]]:
    """(shard path, scene count) of a split, from the manifest (verified) or, without one, the folder.

    Raises:
        DatasetIntegrityError: a listed shard is missing or its checksum does not match.
        FileNotFoundError: neither a manifest entry nor a folder exists for the split.
    """
    root = Path(root)
    man = read_manifest(root)
    if man is not None and split in man.planned:
        out = []
        for e in man.shards.get(split, []):
            path = verify_shard(root, e) if verify else root / e.file
            out.append((path, e.count))
        return out
    folder = root / split
    if not folder.is_dir():
        raise FileNotFoundError(f"dataset {root}: no split {split!r} (no manifest entry and no folder {folder})")

    return [(f, len(read_scenes(f))) for f in scene_files(folder)]


def read_stats(root: str | os.PathLike) -> dict[str, list[float]] | None:
    path = Path(root) / STATS_NAME
    if not path.exists():
        return None
    d = _read_json(path, "statistics file")
    try:
        stats = {k: [float(v[0]), float(v[1])] for k, v in d.items() if k in ("x", "y", "heading")}
    except (AttributeError, TypeError, ValueError, IndexError, KeyError):
        raise DatasetIntegrityError(f"{path}: malformed statistics (expected x, y, heading: [min, max])") from None
    if len(stats) != 3 or not all(math.isfinite(a) and math.isfinite(b) and a <= b for a, b in stats.values()):
        raise DatasetIntegrityError(f"{path}: malformed statistics (expected finite x, y, heading: [min, max])")
    return stats


def compute_expert_stats(expert_futures) -> dict[str, list[float]]:
    """Per-dimension min/max of expert futures (feaxdrive.md section 1 normalisation).

    Args:
        expert_futures: iterable of (8, 3) or (S, 8, 3) arrays (x, y in metres, heading in rad).

    Returns:
        ``{"x": [min, max], "y": [min, max], "heading": [min, max]}`` (plain floats).
    """

    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    n = 0
    for f in expert_futures:
        a = np.asarray(f, np.float64).reshape(-1, 3)
        if len(a):
            lo = np.minimum(lo, a.min(0))
            hi = np.maximum(hi, a.max(0))
            n += 1
    if n == 0:
        raise ValueError("no expert futures to compute normalisation statistics from")
    return {k: [float(lo[i]), float(hi[i])] for i, k in enumerate(("x", "y", "heading"))}


def write_stats(root: str | os.PathLike, stats: dict[str, list[float]]) -> Path:
    return write_json_atomic(Path(root) / STATS_NAME, stats)
