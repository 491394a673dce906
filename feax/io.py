"""Files: atomic writes (a temporary file in the target's folder, then a rename), opening a
regular file only (never a FIFO that would block), and the safe checkpoint load.

A reader never sees a half-written file, and an interrupted write leaves the old file intact
(and no temporary behind). Checkpoints are read with ``torch.load(weights_only=True)`` only:
loading one never executes pickled code.
"""

from __future__ import annotations

import glob
import os
import pathlib
import pickle
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, BinaryIO, Iterator

import torch

# Globals a feax Lightning checkpoint may hold beyond tensors, containers and numbers (which the
# weights-only unpickler allows anyway): paths in hyperparameters (e.g. a datamodule root given
# as a Path). Registered for torch.load as a whole, so Lightning's own `ckpt_path` loads (which
# are weights-only by default) accept them too.
CHECKPOINT_SAFE_GLOBALS: list[Any] = [
    pathlib.PosixPath,
    pathlib.WindowsPath,
    pathlib.PurePosixPath,
    pathlib.PureWindowsPath,
]
torch.serialization.add_safe_globals(CHECKPOINT_SAFE_GLOBALS)


def load_checkpoint(path: str | os.PathLike, map_location: Any = "cpu") -> dict[str, Any]:
    """Read a (Lightning) checkpoint with ``weights_only=True`` and the allow-list above.

    Raises:
        FileNotFoundError: no file at `path`.
        ValueError: the file is not a checkpoint dict, or it holds an object outside the
            allow-list (the message names it; such a file is not loaded).
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"checkpoint not found: {p}")
    try:
        with torch.serialization.safe_globals(CHECKPOINT_SAFE_GLOBALS):
            ckpt = torch.load(p, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        detail = next(
            (ln.strip() for ln in str(exc).splitlines() if "Unsupported global" in ln), str(exc).splitlines()[0]
        )
        raise ValueError(
            f"{p}: cannot be loaded as weights only ({detail}); feax loads no checkpoint that would run pickled code"
        ) from None
    if not isinstance(ckpt, dict):
        raise ValueError(f"{p}: not a checkpoint (a {type(ckpt).__name__}, expected a dict)")
    return ckpt


class NotRegularFileError(OSError):
    """A path names a FIFO, socket, device or directory where a regular file was expected."""


def _kind_of(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "a special file"


def open_regular_file(path: str | os.PathLike) -> BinaryIO:
    """Open `path` for binary reading if, and only if, it is a regular file.

    ``os.stat`` decides before anything is opened (opening a FIFO for reading blocks until a
    writer comes); the opened descriptor is checked again (opened non-blocking), so a file
    swapped in between is refused too.

    Raises:
        FileNotFoundError: nothing at `path`.
        NotRegularFileError: a FIFO, socket, device or directory (the message says which).
    """
    st = os.stat(path)
    if not stat.S_ISREG(st.st_mode):
        raise NotRegularFileError(f"{_kind_of(st.st_mode)}, not a regular file")
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise NotRegularFileError(f"{_kind_of(mode)}, not a regular file")
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def _umask() -> int:
    # os.umask can only be read by setting it; set the most restrictive value meanwhile, so a
    # file another thread creates in between gets fewer permissions, never more
    old = os.umask(0o077)
    os.umask(old)
    return old


def temporary_name_pattern(path: str | os.PathLike) -> str:
    """The glob pattern of `atomic_path`'s temporaries for `path` (``.<name>.*.tmp`` beside it)."""
    return f".{glob.escape(Path(path).name)}.*.tmp"


def remove_stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """Delete the temporaries an interrupted (killed) atomic write of `path` left behind.

    Call it only where no other process is writing `path` at the same time (a command about to
    rewrite it). Returns the removed paths.
    """
    path = Path(path)
    removed = []
    for tmp in path.parent.glob(temporary_name_pattern(path)):
        try:
            tmp.unlink()
            removed.append(tmp)
        except FileNotFoundError:
            pass
    return removed


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to `path`; on success it replaces `path`, on error it is removed.

    The file gets the mode a plain ``open(path, "w")`` would give it (0o666 less the umask),
    not `mkstemp`'s 0o600. For libraries that write by file name (e.g. safetensors'
    ``save_file``). A killed process leaves its temporary behind: `remove_stale_temporaries`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        try:
            os.fchmod(fd, 0o666 & ~_umask())
        finally:
            os.close(fd)
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_text_atomic(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Write `text` atomically (`atomic_open`), UTF-8 by default; returns the path."""
    with atomic_open(path, "w", encoding=encoding) as fh:
        fh.write(text)
    return Path(path)


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb", **kwargs: Any) -> Iterator[IO]:
    """Open a temporary file for writing (``open`` arguments); it replaces `path` when the block
    ends without error, after an fsync."""
    with atomic_path(path) as tmp:
        with open(tmp, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
