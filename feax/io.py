"""Files: atomic writes (a temporary file in the target's folder, then a rename) and the safe
checkpoint load.

A reader never sees a half-written file, and an interrupted write leaves the old file intact
(and no temporary behind). Checkpoints are read with ``torch.load(weights_only=True)`` only:
loading one never executes pickled code.
"""

from __future__ import annotations

import os
import pathlib
import pickle
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, Iterator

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


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to `path`; on success it replaces `path`, on error it is removed.

    For libraries that write by file name (e.g. safetensors' ``save_file``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb", **kwargs: Any) -> Iterator[IO]:
    """Open a temporary file for writing (``open`` arguments); it replaces `path` when the block
    ends without error, after an fsync."""
    with atomic_path(path) as tmp:
        with open(tmp, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
