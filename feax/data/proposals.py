"""Proposals files (`shared/specs/scene-format.md`, "Proposals files"): many candidate plans per scene.

``feax score``, ``feax feasibility`` and ``feax render`` read them; ``feax test`` writes one
(``plans.npz``, `feax.evaluation.write_plans`). The reader is `feax.data.npz`'s: declared
shapes are checked against `feax.data.limits` before any array is allocated.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

import numpy as np

from feax.data.limits import ReadLimits, clip_text, read_limits, text_problem
from feax.data.npz import ArrayHeader, NpzFormatError, load_npz
from feax.types import NUM_POSES

__all__ = ["ProposalsFormatError", "implausible_proposals", "read_proposals"]

_USAGE = "needs 'tokens' (S,) and 'trajectories' (S, G, 8, 3)"


class ProposalsFormatError(ValueError):
    """A proposals file breaks the format; the message names the file (and the token or key)."""


def implausible_proposals(trajectories: np.ndarray, limits: ReadLimits | None = None) -> np.ndarray:
    """Which proposals no scorer should take at face value: a non-finite pose, a position
    farther than ``max_distance_m`` from the ego or a heading beyond ``max_heading_rad``.

    Args:
        trajectories: (S, G, H, 3) poses (x, y, heading), metres / radians.
        limits: the ranges (default `read_limits()`).

    Returns:
        (S, G) bool.

    Example:
        >>> t = np.zeros((1, 3, 8, 3)); t[0, 1, 4, 0] = np.nan; t[0, 2, 7, 1] = 1e30
        >>> implausible_proposals(t).tolist()
        [[False, True, True]]
    """
    limits = limits or read_limits()
    t = np.asarray(trajectories, np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        finite = np.isfinite(t).all(axis=(-2, -1))
        far = (np.hypot(t[..., 0], t[..., 1]) > limits.max_distance_m).any(-1)
        turned = (np.abs(t[..., 2]) > limits.max_heading_rad).any(-1)
    return np.asarray(~finite | far | turned, dtype=bool)


def _check_headers(headers: dict[str, ArrayHeader], path: Path, limits: ReadLimits) -> None:
    for key in ("tokens", "trajectories"):
        if key not in headers:
            raise ProposalsFormatError(f"proposals file {path}: missing key {key!r} ({_USAGE})")
    tok, traj = headers["tokens"], headers["trajectories"]
    if len(tok.shape) != 1 or tok.dtype.kind != "U":
        raise ProposalsFormatError(
            f"proposals file {path}: 'tokens' must be a 1-D str array, got {tok.dtype} {clip_text(str(tok.shape))}"
        )
    if tok.dtype.itemsize // 4 > limits.max_text_chars:
        raise ProposalsFormatError(
            f"proposals file {path}: 'tokens' holds strings of up to {tok.dtype.itemsize // 4} characters "
            f"(limit max_text_chars = {limits.max_text_chars})"
        )
    num = tok.shape[0]
    if len(traj.shape) != 4 or traj.shape[0] != num or traj.shape[2:] != (NUM_POSES, 3):
        raise ProposalsFormatError(
            f"proposals file {path}: 'trajectories' must be (S={num}, G, 8, 3), got shape {clip_text(str(traj.shape))}"
        )
    if traj.dtype.kind != "f":
        raise ProposalsFormatError(f"proposals file {path}: 'trajectories' must be floating point, got {traj.dtype}")
    if num == 0:
        raise ProposalsFormatError(f"proposals file {path}: holds no scenes (S = 0)")
    if num > limits.max_scenes_per_file:
        raise ProposalsFormatError(
            f"proposals file {path}: {num} scenes (limit max_scenes_per_file = {limits.max_scenes_per_file})"
        )
    if traj.shape[1] == 0:
        raise ProposalsFormatError(f"proposals file {path}: no proposals per scene (G = 0)")
    if traj.shape[1] > limits.max_proposals:
        raise ProposalsFormatError(
            f"proposals file {path}: {traj.shape[1]} proposals per scene (limit max_proposals = {limits.max_proposals})"
        )


def read_proposals(
    path: str | os.PathLike, *, finite: bool = False, limits: ReadLimits | None = None
) -> tuple[list[str], np.ndarray]:
    """Read and check a proposals file.

    Args:
        path: ``.npz`` with ``tokens`` (S,) str and ``trajectories`` (S, G, 8, 3) float (S >= 1 scenes,
            G >= 1 proposals each; poses at t = 0.5 .. 4.0 s in each scene's t0 rear-axle frame,
            metres / radians).
        finite: also reject implausible poses (`implausible_proposals`: NaN / inf, farther than
            1 km, headings beyond 2 pi), naming the first bad token.
        limits: sizes and ranges (default `feax.data.limits.read_limits()`).

    Returns:
        (S tokens, (S, G, 8, 3) array in the file's float dtype).
    """
    path = Path(path)
    limits = limits or read_limits()

    def check(headers: dict[str, ArrayHeader], _: Callable[[str], np.ndarray]) -> None:
        _check_headers(headers, path, limits)

    try:
        data = load_npz(path, ("tokens", "trajectories"), check, limits)
    except FileNotFoundError:
        raise ProposalsFormatError(f"proposals file {path}: no such file") from None
    except NpzFormatError as exc:
        raise ProposalsFormatError(f"proposals file {path}: {exc}") from None
    except OSError as exc:
        raise ProposalsFormatError(f"proposals file {path}: cannot be read ({clip_text(str(exc))})") from None
    tokens, traj = data["tokens"], data["trajectories"]
    toks = [str(t) for t in tokens]
    seen: set[str] = set()
    for i, t in enumerate(toks):
        why = text_problem(t, limits.max_text_chars)
        if why:
            raise ProposalsFormatError(f"proposals file {path}: token {i} ({clip_text(t)!r}) {why}")
        if t in seen:
            raise ProposalsFormatError(f"proposals file {path}: token {clip_text(t)!r} appears twice")
        seen.add(t)
    if finite:
        bad = implausible_proposals(traj, limits).any(-1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            what = (
                "a non-finite pose (NaN or inf)"
                if not np.isfinite(traj[i]).all()
                else f"an implausible pose (farther than {limits.max_distance_m:g} m from the ego or a heading "
                f"beyond {limits.max_heading_rad:.4g} rad)"
            )
            raise ProposalsFormatError(f"proposals file {path}: token {clip_text(toks[i])!r} has {what}")
    return toks, traj
