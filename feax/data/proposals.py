"""Proposals files (`shared/specs/scene-format.md`, "Proposals files"): many candidate plans per scene.

``feax score``, ``feax feasibility`` and ``feax render`` read them; ``feax test`` writes one
(``plans.npz``, `feax.evaluation.write_plans`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from feax.types import NUM_POSES

__all__ = ["ProposalsFormatError", "read_proposals"]


class ProposalsFormatError(ValueError):
    """A proposals file breaks the format; the message names the file (and the token or key)."""


def read_proposals(path: str | os.PathLike, *, finite: bool = False) -> tuple[list[str], np.ndarray]:
    """Read and check a proposals file.

    Args:
        path: ``.npz`` with ``tokens`` (S,) str and ``trajectories`` (S, G, 8, 3) float (S scenes, G proposals each; poses at
            t = 0.5 .. 4.0 s in each scene's t0 rear-axle frame, metres / radians).
        finite: also reject NaN / inf poses (naming the first bad token).

    Returns:
        (S tokens, (S, G, 8, 3) array in the file's float dtype).
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ProposalsFormatError(f"proposals file {path}: no such file") from None
    except Exception as exc:
        raise ProposalsFormatError(f"proposals file {path}: not a readable .npz ({exc})") from None
    for key in ("tokens", "trajectories"):
        if key not in data:
            raise ProposalsFormatError(
                f"proposals file {path}: missing key {key!r} (needs 'tokens' (S,) and 'trajectories' (S, G, 8, 3))"
            )
    tokens, traj = np.asarray(data["tokens"]), np.asarray(data["trajectories"])
    if tokens.ndim != 1 or tokens.dtype.kind != "U":
        raise ProposalsFormatError(
            f"proposals file {path}: 'tokens' must be a 1-D str array, got {tokens.dtype} {tokens.shape}"
        )
    if traj.ndim != 4 or traj.shape[0] != tokens.shape[0] or traj.shape[2:] != (NUM_POSES, 3):
        raise ProposalsFormatError(
            f"proposals file {path}: 'trajectories' must be (S={tokens.shape[0]}, G, 8, 3), got shape {traj.shape}"
        )
    if traj.dtype.kind != "f":
        raise ProposalsFormatError(f"proposals file {path}: 'trajectories' must be floating point, got {traj.dtype}")
    toks = [str(t) for t in tokens]
    seen: set[str] = set()
    for t in toks:
        if t in seen:
            raise ProposalsFormatError(f"proposals file {path}: token {t!r} appears twice")
        seen.add(t)
    if finite:
        bad = ~np.isfinite(traj).reshape(len(toks), -1).all(-1)
        if bad.any():
            raise ProposalsFormatError(
                f"proposals file {path}: token {toks[int(np.flatnonzero(bad)[0])]!r} has a non-finite pose"
            )
    return toks, traj
