"""FeatureStore: cached per-scene feature sequences (e.g. VLM hidden states) on disk.

Layout of a store folder::

    <dir>/index.json                      format, width C, dtype, metadata, shard -> tokens
    <dir>/shard-00000.safetensors         one tensor per scene token, shape (S, C)
    <dir>/shard-00001.safetensors         ...

Every scene token maps to one 2-D array of shape (S, C): S feature vectors (S may differ per
token, e.g. with the prompt length) of a common width C. Shards are safetensors files whose
tensor names are the tokens, so a shard is readable on its own; the index is a cache of the
shards' key lists and is rebuilt from the shards' headers when it is missing or stale.

Writes are atomic (temporary file, then rename; shard first, index second) and resumable: a
writer re-opened on the same folder keeps every token already in a shard, so a killed run that
is started again only computes the tokens it has not yet flushed.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterable, Iterator, Mapping

import numpy as np
from safetensors import safe_open
from safetensors.numpy import save_file

from feax.data.limits import clip_text
from feax.io import atomic_open, atomic_path, open_regular_file

STORE_FORMAT = "feax-feature-store"
STORE_VERSION = 1
INDEX_NAME = "index.json"
SHARD_PREFIX = "shard-"
SHARD_SUFFIX = ".safetensors"
_DTYPES = ("float32", "float16")


class FeatureStoreError(ValueError):
    """A feature store folder is missing, malformed or used inconsistently."""


class MissingFeatureError(KeyError):
    """A scene token has no cached features. The message names the store and the token."""

    def __str__(self) -> str:  # KeyError would print the repr of its argument
        return str(self.args[0]) if self.args else ""


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    with atomic_open(path, "wb") as fh:
        fh.write(data)


def _shard_names(root: Path) -> list[str]:
    return sorted(p.name for p in root.glob(f"{SHARD_PREFIX}*{SHARD_SUFFIX}") if p.is_file())


def _read_shard_header(path: Path) -> tuple[list[str], dict[str, str], dict[str, tuple[tuple[int, ...], str]]]:
    """Keys, metadata and (shape, dtype) per key of one shard, reading only its header."""
    try:
        with safe_open(str(path), framework="numpy") as f:
            keys = list(f.keys())
            meta = dict(f.metadata() or {})
            info = {}
            for k in keys:
                sl = f.get_slice(k)
                info[k] = (tuple(sl.get_shape()), str(sl.get_dtype()))
    except Exception as exc:
        raise FeatureStoreError(f"feature shard {path} is not a readable safetensors file ({exc})") from None
    return keys, meta, info


def _load_index(root: Path) -> dict | None:
    path = root / INDEX_NAME
    if not path.exists():
        return None
    try:
        with open_regular_file(path) as fh:  # a FIFO named index.json must not block
            index = json.loads(fh.read().decode("utf-8"))
    except (OSError, ValueError) as exc:  # ValueError: JSONDecodeError, UnicodeDecodeError
        raise FeatureStoreError(f"feature store index {path} is not valid JSON ({exc})") from None
    if not isinstance(index, dict) or index.get("format") != STORE_FORMAT:
        raise FeatureStoreError(f"{path} is not a feax feature store index (key 'format' must be {STORE_FORMAT!r})")
    if int(index.get("version", -1)) != STORE_VERSION:
        raise FeatureStoreError(
            f"{path}: feature store version {index.get('version')!r} is not supported (expected {STORE_VERSION})"
        )
    for key in ("width", "dtype", "shards"):
        if key not in index:
            raise FeatureStoreError(f"{path}: missing key {key!r}")
    if index["dtype"] not in _DTYPES:
        raise FeatureStoreError(f"{path}: key 'dtype' is {index['dtype']!r}; supported: {', '.join(_DTYPES)}")
    return index


def _reconcile(root: Path, index: dict | None) -> dict | None:
    """Bring the index in line with the shard files (adopt unindexed shards, drop vanished ones).

    A writer killed between renaming a shard into place and rewriting the index leaves a shard
    the index does not list; its header holds everything needed to adopt it.
    """
    names = _shard_names(root)
    if index is None and not names:
        return None
    if index is None:
        index = {
            "format": STORE_FORMAT,
            "version": STORE_VERSION,
            "width": None,
            "dtype": None,
            "metadata": {},
            "shards": {},
        }
    shards = {n: t for n, t in index["shards"].items() if n in names}
    for name in names:
        if name in shards:
            continue
        keys, meta, info = _read_shard_header(root / name)
        for k, (shape, dtype) in info.items():
            if len(shape) != 2:
                raise FeatureStoreError(f"feature shard {root / name}: token {k} has shape {shape}, expected (S, C)")
            width = shape[1]
            dt = {"F32": "float32", "F16": "float16"}.get(dtype, dtype)
            if index["width"] is None:
                index["width"] = width
            if index["dtype"] is None:
                index["dtype"] = dt
            if width != index["width"] or dt != index["dtype"]:
                raise FeatureStoreError(
                    f"feature shard {root / name}: token {k} is {dt} of width {width}, the store holds {index['dtype']} of width {index['width']}"
                )
        if not index["metadata"] and meta.get("feax_metadata"):
            index["metadata"] = json.loads(meta["feax_metadata"])
        shards[name] = keys
    index["shards"] = dict(sorted(shards.items()))
    return index


class FeatureStore:
    """Read-only access to a feature store folder.

    Example:
        >>> import tempfile
        >>> root = tempfile.mkdtemp()
        >>> with FeatureStoreWriter(root, width=4) as w:
        ...     w.add("scene-a", np.ones((3, 4), np.float32))
        >>> store = FeatureStore(root)
        >>> store.get("scene-a").shape    # np.ndarray (S, C), float32
        (3, 4)
        >>> store.width                   # C
        4

    Readers open shards lazily and keep them memory-mapped; the handles are re-opened after a
    fork (DataLoader workers), so a store object can be shared with worker processes.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FeatureStoreError(
                f"feature store folder {self.root} does not exist (build it with `feax cache-features`)"
            )
        index = _reconcile(self.root, _load_index(self.root))
        if index is None:
            raise FeatureStoreError(
                f"{self.root} holds no feature store ({INDEX_NAME} and {SHARD_PREFIX}*{SHARD_SUFFIX} are missing)"
            )
        self._index = index
        self._where: dict[str, str] = {}
        for shard, toks in index["shards"].items():
            for t in toks:
                if t in self._where:
                    raise FeatureStoreError(
                        f"feature store {self.root}: token {t} is in both {self._where[t]} and {shard}"
                    )
                self._where[t] = shard
        self._handles: dict[str, object] = {}
        self._pid = os.getpid()

    # ------------------------------------------------------------------------------ metadata
    @property
    def width(self) -> int:
        """C, the feature width shared by every token (0 for an empty store)."""
        return int(self._index["width"] or 0)

    @property
    def dtype(self) -> str:
        """Storage dtype ('float32' or 'float16'); `get` always returns float32."""
        return str(self._index["dtype"])

    @property
    def metadata(self) -> dict[str, str]:
        """What the writer recorded (model path, layer, prompt template, ...)."""
        return dict(self._index.get("metadata") or {})

    @property
    def tokens(self) -> list[str]:
        return list(self._where)

    def __len__(self) -> int:
        return len(self._where)

    def __contains__(self, token: object) -> bool:
        return token in self._where

    def __iter__(self) -> Iterator[str]:
        return iter(self._where)

    # ------------------------------------------------------------------------------ reading
    def _handle(self, shard: str):
        if os.getpid() != self._pid:  # forked worker: mmap handles must not be shared
            self._handles = {}
            self._pid = os.getpid()
        h = self._handles.get(shard)
        if h is None:
            path = self.root / shard
            try:
                h = safe_open(str(path), framework="numpy")
            except Exception as exc:
                raise FeatureStoreError(f"feature shard {path} cannot be opened ({exc})") from None
            self._handles[shard] = h
        return h

    def get(self, token: str) -> np.ndarray:
        """Features of one scene token: (S, C) float32. Raises MissingFeatureError."""
        shard = self._where.get(token)
        if shard is None:
            raise MissingFeatureError(
                f"feature store {self.root} has no features for scene token {clip_text(token)!r} "
                f"({len(self)} tokens cached; run `feax cache-features` over this scene)"
            )
        arr = self._handle(shard).get_tensor(token)
        return np.asarray(arr, dtype=np.float32)

    def get_many(self, tokens: Iterable[str]) -> list[np.ndarray]:
        return [self.get(t) for t in tokens]

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_handles"] = {}
        return state


class FeatureStoreWriter:
    """Appends per-token feature arrays to a store folder, one shard every `shard_size` tokens.

    Args:
        root: store folder (created if needed).
        width: feature width C; None takes it from the first array (or the existing store).
        dtype: storage dtype, 'float16' (half the disk) or 'float32'.
        shard_size: tokens per shard file.
        metadata: str -> str facts about how the features were made (model, layer, prompt).
            Resuming a store whose recorded metadata differ raises FeatureStoreError, so
            features from two models never mix in one store.

    Use as a context manager (the last partial shard is flushed on exit, also on an
    exception, so work done before a crash is kept)::

        with FeatureStoreWriter(out, metadata={"model": path}) as w:
            for token, x in work:
                if token not in w:
                    w.add(token, x)
    """

    def __init__(
        self,
        root: str | os.PathLike,
        width: int | None = None,
        dtype: str = "float16",
        shard_size: int = 256,
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        if dtype not in _DTYPES:
            raise FeatureStoreError(f"dtype {dtype!r} is not supported; choose one of {', '.join(_DTYPES)}")
        if shard_size < 1:
            raise FeatureStoreError(f"shard_size must be at least 1, got {shard_size}")
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.shard_size = int(shard_size)
        meta = {str(k): str(v) for k, v in (metadata or {}).items()}
        index = _reconcile(self.root, _load_index(self.root))
        if index is None:
            index = {
                "format": STORE_FORMAT,
                "version": STORE_VERSION,
                "width": width,
                "dtype": dtype,
                "metadata": meta,
                "shards": {},
            }
        else:
            if index["dtype"] is None:
                index["dtype"] = dtype
            if index["dtype"] != dtype:
                raise FeatureStoreError(
                    f"feature store {self.root} holds {index['dtype']} features; cannot resume it with dtype {dtype}"
                )
            if width is not None and index["width"] not in (None, width):
                raise FeatureStoreError(
                    f"feature store {self.root} holds width {index['width']}; cannot resume it with width {width}"
                )
            if meta and index.get("metadata") and index["metadata"] != meta:
                diff = sorted(k for k in set(meta) | set(index["metadata"]) if meta.get(k) != index["metadata"].get(k))
                raise FeatureStoreError(
                    f"feature store {self.root} was written with different settings ({', '.join(diff)}); "
                    "use a new folder or delete this one"
                )
            if meta and not index.get("metadata"):
                index["metadata"] = meta
        self._index = index
        self._done: set[str] = {t for toks in index["shards"].values() for t in toks}
        self._buffer: dict[str, np.ndarray] = {}
        used = [
            int(n[len(SHARD_PREFIX) : -len(SHARD_SUFFIX)])
            for n in _shard_names(self.root)
            if n[len(SHARD_PREFIX) : -len(SHARD_SUFFIX)].isdigit()
        ]
        self._next_shard = max(used, default=-1) + 1
        self._write_index()

    @property
    def width(self) -> int | None:
        return self._index["width"]

    def __contains__(self, token: object) -> bool:
        return token in self._done or token in self._buffer

    def __len__(self) -> int:
        return len(self._done) + len(self._buffer)

    def add(self, token: str, features: np.ndarray) -> None:
        """Queue one token's (S, C) features; flushes a shard when `shard_size` are queued."""
        if not isinstance(token, str) or not token:
            raise FeatureStoreError(f"scene token must be a non-empty str, got {clip_text(repr(token))}")
        if token in self:
            raise FeatureStoreError(f"feature store {self.root} already holds scene token {clip_text(token)!r}")
        x = np.asarray(features)
        if x.ndim != 2:
            raise FeatureStoreError(f"features of token {clip_text(token)!r} have shape {x.shape}; expected (S, C)")
        if self._index["width"] is None:
            self._index["width"] = int(x.shape[1])
        if x.shape[1] != self._index["width"]:
            raise FeatureStoreError(
                f"features of token {clip_text(token)!r} have width {x.shape[1]}; the store holds width {self._index['width']}"
            )
        if not np.isfinite(x).all():
            raise FeatureStoreError(f"features of token {clip_text(token)!r} contain NaN or inf")
        self._buffer[token] = np.ascontiguousarray(x, dtype=self._index["dtype"])
        if len(self._buffer) >= self.shard_size:
            self.flush()

    def flush(self) -> None:
        """Write the queued tokens as one shard, then the index (both atomically)."""
        if not self._buffer:
            return
        name = f"{SHARD_PREFIX}{self._next_shard:05d}{SHARD_SUFFIX}"
        path = self.root / name
        with atomic_path(path) as tmp:
            save_file(
                self._buffer,
                str(tmp),
                metadata={"feax_metadata": json.dumps(self._index.get("metadata") or {}, sort_keys=True)},
            )
        self._index["shards"][name] = list(self._buffer)
        self._done.update(self._buffer)
        self._buffer = {}
        self._next_shard += 1
        self._write_index()

    def _write_index(self) -> None:
        _atomic_write_bytes(self.root / INDEX_NAME, (json.dumps(self._index, indent=1, sort_keys=True) + "\n").encode())

    def close(self) -> None:
        self.flush()

    def __enter__(self) -> "FeatureStoreWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
