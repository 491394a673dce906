"""Reading ``.npz`` archives without trusting them: the one loader of scene and proposals files.

What `numpy.load` would do on a hostile file, and what this reader does instead:

- a FIFO, device or directory named ``x.npz``: `numpy.load` blocks or fails late; this reader
  checks ``os.stat`` (a regular file) before it opens anything, and again on the opened file;
- a plain ``.npy`` or a pickle named ``.npz``: named as such, never unpickled;
- an array header declaring (1e10, 2) in a 1 kB file: `numpy.load` allocates the declared
  array first; here every member's header is read before any data, and its declared size
  must equal the bytes the member holds, so no allocation exceeds what the file holds;
- a decompression bomb (a small file of highly compressed zeros): the caller checks each
  declared shape against its limits (`feax.data.limits`), and the decompressed total is
  bounded, before any array is allocated;
- object arrays are refused (that is where pickles hide in an ``.npz``).

Errors are `NpzFormatError` (a ValueError) with a message naming the member; the callers add
the file and the format's context.
"""

from __future__ import annotations

import math
import os
import zipfile
from dataclasses import dataclass
from typing import BinaryIO, Callable, Iterable

import numpy as np

from feax.data.limits import ReadLimits, clip_text, read_limits
from feax.io import NotRegularFileError, open_regular_file

__all__ = ["ArrayHeader", "NpzFormatError", "load_npz"]

# dtypes an array of a scene / proposals file may have: bool, integers, floats, str, bytes
_KINDS = "biufUS"
_MAX_HEADER = 10_000  # bytes of an npy header (numpy's own default limit)
_CHUNK = 1 << 24  # bytes read at a time into the allocated array
_NPY_MAGIC = b"\x93NUMPY"


class NpzFormatError(ValueError):
    """A file is not a readable ``.npz`` of plain arrays, or an array breaks a limit."""

    def __init__(self, problem: str, member: str | None = None) -> None:
        self.problem = problem
        self.member = member
        super().__init__(problem if member is None else f"member {member!r}: {problem}")


@dataclass(frozen=True)
class ArrayHeader:
    """What an npy header inside the archive declares, read before any data.

    Attributes:
        key: member name without ``.npy``; shape, dtype, fortran_order: as declared;
        nbytes: bytes the declared array occupies.
    """

    key: str
    shape: tuple[int, ...]
    dtype: np.dtype
    fortran_order: bool
    nbytes: int


def _sniff(head: bytes) -> str | None:
    """Why a file starting with `head` is not a zip archive (None when it may be one)."""
    if head[:4] in (b"PK\x03\x04", b"PK\x05\x06"):
        return None
    if not head:
        what = "an empty file"
    elif head.startswith(_NPY_MAGIC):
        what = "a plain .npy array"
    elif head[:1] == b"\x80":
        what = "a Python pickle; feax never unpickles scene or proposals files"
    elif head[:2] == b"\x1f\x8b":
        what = "a gzip file"
    else:
        what = "not a zip file"
    return f"not a readable .npz archive ({what})"


def _read_header(fp: BinaryIO, key: str) -> tuple[ArrayHeader, int]:
    """(declared header, bytes of the header) of one member stream positioned at its start."""
    try:
        version = np.lib.format.read_magic(fp)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(fp, max_header_size=_MAX_HEADER)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(fp, max_header_size=_MAX_HEADER)
        else:
            raise NpzFormatError(f"npy format version {version} is not supported", key)
    except NpzFormatError:
        raise
    except Exception as exc:  # whatever a garbled header makes numpy's parser raise (even tokenize errors)
        raise NpzFormatError(f"not a readable npy array ({clip_text(str(exc))})", key) from None
    if dtype.hasobject or dtype.kind not in _KINDS or dtype.fields is not None or dtype.subdtype is not None:
        what = "Python objects (a pickle)" if dtype.hasobject else f"dtype {clip_text(str(dtype))}"
        raise NpzFormatError(f"holds {what}; only bool, integer, float and string arrays are read", key)
    if dtype.itemsize == 0:  # numpy never writes these; a count of them costs nothing to declare
        raise NpzFormatError(f"declares a dtype of zero size ({clip_text(str(dtype))})", key)
    if any(not isinstance(d, int) or d < 0 for d in shape):
        raise NpzFormatError(f"declares an invalid shape {clip_text(str(shape))}", key)
    nbytes = math.prod(shape) * dtype.itemsize
    return ArrayHeader(key, tuple(shape), dtype, bool(fortran), nbytes), fp.tell()


def _read_data(fp: BinaryIO, header: ArrayHeader) -> np.ndarray:
    """Read the declared array from a member stream positioned after its header."""
    count = math.prod(header.shape)
    flat = np.empty(count, header.dtype)
    if header.nbytes:
        buf = flat.view(np.uint8)
        done = 0
        while done < header.nbytes:
            block = fp.read(min(_CHUNK, header.nbytes - done))
            if not block:
                raise NpzFormatError(f"truncated: {done} of {header.nbytes} data bytes", header.key)
            buf[done : done + len(block)] = np.frombuffer(block, np.uint8)
            done += len(block)
        if fp.read(1):  # reaching the end also makes zipfile check the member's CRC
            raise NpzFormatError("holds more data than its header declares", header.key)
    if header.fortran_order:
        return flat.reshape(header.shape[::-1]).transpose()
    return flat.reshape(header.shape)


def load_npz(
    path: str | os.PathLike,
    keys: Iterable[str] | None = None,
    check: Callable[[dict[str, ArrayHeader], Callable[[str], np.ndarray]], None] | None = None,
    limits: ReadLimits | None = None,
) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` file, read only after every header has been checked.

    Args:
        path: the file (must be a regular file).
        keys: member names (without ``.npy``) to read; others are not read at all. None: all.
        check: called as ``check(headers, read)`` with the declared headers of the members
            to read, before any other data is read; raises to refuse the file (e.g. a declared
            shape over a limit). ``read(key)`` reads one member early (a small one, such as a
            token to name in a message).
        limits: ``max_file_bytes`` bounds the decompressed total (default `read_limits()`).

    Returns:
        key -> array, in the archive's order.

    Raises:
        FileNotFoundError: no such file.
        NpzFormatError: not a regular file, not an archive of plain arrays, a header that
            does not match its data, or a limit exceeded (the message names the member).
    """
    limits = limits or read_limits()
    wanted = None if keys is None else set(keys)
    try:
        fh = open_regular_file(path)
    except NotRegularFileError as exc:
        raise NpzFormatError(str(exc)) from None
    with fh:
        reason = _sniff(fh.read(8))
        if reason:
            raise NpzFormatError(reason)
        fh.seek(0)
        try:
            zf = zipfile.ZipFile(fh)
        except Exception as exc:  # BadZipFile, struct / value errors of a garbled directory
            raise NpzFormatError(f"not a readable .npz archive ({clip_text(str(exc))})") from None
        with zf:
            infos = {}
            for info in zf.infolist():
                if info.filename.endswith(".npy") and not info.is_dir():
                    key = info.filename[:-4]
                    if wanted is None or key in wanted:
                        infos[key] = info
            total = sum(i.file_size for i in infos.values())
            if total > limits.max_file_bytes:
                raise NpzFormatError(
                    f"its arrays would decompress to {total / 2**20:.0f} MiB "
                    f"(limit max_file_bytes = {limits.max_file_bytes / 2**20:.0f} MiB)"
                )
            headers: dict[str, ArrayHeader] = {}
            for key, info in infos.items():
                with _open_member(zf, info, key) as fp:
                    header, size = _read_header(fp, key)
                held = info.file_size - size
                if header.nbytes != held:
                    raise NpzFormatError(
                        f"header declares shape {clip_text(str(header.shape))} {header.dtype} "
                        f"({header.nbytes} bytes) but the member holds {max(held, 0)} bytes of data",
                        key,
                    )
                headers[key] = header
            early: dict[str, np.ndarray] = {}

            def read(key: str) -> np.ndarray:
                if key not in early:
                    early[key] = _read_member(zf, infos[key], headers[key])
                return early[key]

            if check is not None:
                check(headers, read)
            return {key: read(key) for key in infos}


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, header: ArrayHeader) -> np.ndarray:
    with _open_member(zf, info, header.key) as fp:
        try:
            _read_header(fp, header.key)
            return _read_data(fp, header)
        except NpzFormatError:
            raise
        except MemoryError:
            raise NpzFormatError(f"not enough memory for its {header.nbytes} bytes", header.key) from None
        except Exception as exc:  # BadZipFile (CRC), zlib.error, EOFError of a corrupt stream
            raise NpzFormatError(f"corrupt data ({clip_text(str(exc))})", header.key) from None


def _open_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, key: str) -> BinaryIO:
    try:
        return zf.open(info)  # type: ignore[return-value]
    except Exception as exc:
        # BadZipFile (a local header that disagrees, overlapping entries), RuntimeError (an
        # encrypted member), NotImplementedError (an unknown compression method)
        raise NpzFormatError(f"cannot be opened ({clip_text(str(exc))})", key) from None
