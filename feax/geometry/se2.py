"""SE(2) in one place: angle wrapping, frame changes, oriented-box corners and box overlap.

Torch functions serve the batched code (scorer, metrics, guidance); the ``*_np`` twins serve the
numpy callers (converters, the synthetic generator, rasterisation) with the same formulas, in
float64. Poses are (x, y, heading) in metres / radians; a box is (centre x, centre y, heading,
length, width). Corner order everywhere: front-left, rear-left, rear-right, front-right (FL, RL,
RR, FR, nuPlan's order). Box overlap treats boxes as closed sets (touching counts, as shapely's
``intersects``).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "box_corners",
    "axis_radius",
    "box_corners_np",
    "boxes_overlap",
    "boxes_overlap_np",
    "normalize_angle",
    "normalize_angle_np",
    "poses_to_rel",
    "poses_to_rel_np",
    "rotate_np",
    "to_rel",
    "to_rel_np",
    "wrap_angle",
    "wrap_angle_np",
]


# --------------------------------------------------------------------------------------------
# angles
# --------------------------------------------------------------------------------------------
def wrap_angle(angle: Tensor) -> Tensor:
    """Wrap to [-pi, pi) (the scene format's range).

    Example:
        >>> wrap_angle(torch.tensor([math.pi, 3 * math.pi / 2], dtype=torch.float64)).tolist() == [-math.pi, -math.pi / 2]
        True
    """
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def normalize_angle(angle: Tensor) -> Tensor:
    """Wrap to (-pi, pi] by atan2(sin, cos) (nuPlan's ``normalize_angle``; differs from
    :func:`wrap_angle` only at +-pi and in the last bits)."""
    return torch.atan2(torch.sin(angle), torch.cos(angle))


def normalize_angle_np(angle: np.ndarray | float) -> np.ndarray:
    """numpy twin of :func:`normalize_angle`: (-pi, pi] by arctan2(sin, cos), float64."""
    a = np.asarray(angle, np.float64)
    return np.arctan2(np.sin(a), np.cos(a))


def wrap_angle_np(angle: np.ndarray | float) -> np.ndarray:
    """numpy twin of :func:`wrap_angle`: [-pi, pi), float64.

    Example:
        >>> float(wrap_angle_np(3 * np.pi / 2)) == -np.pi / 2
        True
    """
    a = np.asarray(angle, np.float64)
    return (a + np.pi) % (2 * np.pi) - np.pi


# --------------------------------------------------------------------------------------------
# frames: global -> relative to an origin pose
# --------------------------------------------------------------------------------------------
def to_rel(points: Tensor, origin: Tensor) -> Tensor:
    """(..., 2) points into the frame of `origin` (..., 3) = (x, y, heading), broadcast."""
    c, s = torch.cos(origin[..., 2]), torch.sin(origin[..., 2])
    dx, dy = points[..., 0] - origin[..., 0], points[..., 1] - origin[..., 1]
    return torch.stack([c * dx + s * dy, -s * dx + c * dy], -1)


def poses_to_rel(poses: Tensor, origin: Tensor) -> Tensor:
    """(..., 3) poses into the frame of `origin` (..., 3); headings wrapped to [-pi, pi)."""
    return torch.cat([to_rel(poses[..., :2], origin), wrap_angle(poses[..., 2] - origin[..., 2])[..., None]], -1)


def to_rel_np(points: np.ndarray, origin: Sequence[float] | np.ndarray) -> np.ndarray:
    """numpy twin of :func:`to_rel` for one origin (x, y, heading): (..., 2) -> (..., 2), float64.

    Example:
        >>> to_rel_np(np.array([[1.0, 1.0]]), (1.0, 0.0, np.pi / 2)).round(12).tolist()
        [[1.0, 0.0]]
    """
    x0, y0, h0 = (float(v) for v in origin)
    c, s = np.cos(h0), np.sin(h0)
    d = np.asarray(points, np.float64)[..., :2] - np.array([x0, y0])
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


def poses_to_rel_np(poses: np.ndarray, origin: Sequence[float] | np.ndarray) -> np.ndarray:
    """numpy twin of :func:`poses_to_rel` for one origin: (..., 3) -> (..., 3), float64."""
    poses = np.asarray(poses, np.float64)
    xy = to_rel_np(poses[..., :2], origin)
    return np.concatenate([xy, wrap_angle_np(poses[..., 2] - float(origin[2]))[..., None]], -1)


def rotate_np(vec: np.ndarray, angle: float) -> np.ndarray:
    """Rotate (..., 2) vectors by `angle` radians (counter-clockwise), float64."""
    c, s = np.cos(angle), np.sin(angle)
    v = np.asarray(vec, np.float64)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


# --------------------------------------------------------------------------------------------
# oriented boxes
# --------------------------------------------------------------------------------------------
def box_corners(center: Tensor, heading: Tensor, length: Tensor | float, width: Tensor | float) -> Tensor:
    """Corners of oriented boxes in the order FL, RL, RR, FR.

    Args:
        center: (..., 2) box centres, metres.
        heading: (...) headings, radians.
        length, width: (...) or scalars, metres.

    Returns:
        (..., 4, 2) corners.
    """
    c, s = torch.cos(heading), torch.sin(heading)
    fwd = torch.stack([c, s], -1)  # (..., 2)
    left = torch.stack([-s, c], -1)
    hl = torch.as_tensor(length, dtype=center.dtype, device=center.device) / 2
    hw = torch.as_tensor(width, dtype=center.dtype, device=center.device) / 2
    hl = hl.unsqueeze(-1) if hl.ndim else hl
    hw = hw.unsqueeze(-1) if hw.ndim else hw
    f, lft = fwd * hl, left * hw
    return torch.stack([center + f + lft, center - f + lft, center - f - lft, center + f - lft], -2)


def box_corners_np(boxes: np.ndarray) -> np.ndarray:
    """numpy twin of :func:`box_corners`: (..., 5) boxes (x, y, heading, length, width) ->
    (..., 4, 2) corners FL, RL, RR, FR, float64.

    Example:
        >>> box_corners_np(np.array([0.0, 0.0, 0.0, 4.0, 2.0])).tolist()
        [[2.0, 1.0], [-2.0, 1.0], [-2.0, -1.0], [2.0, -1.0]]
    """
    b = np.asarray(boxes, np.float64)
    x, y, h, length, width = (b[..., i] for i in range(5))
    c, s = np.cos(h), np.sin(h)
    fx, fy = c * length / 2, s * length / 2
    lx, ly = -s * width / 2, c * width / 2
    return np.stack(
        [
            np.stack([x + fx + lx, y + fy + ly], -1),
            np.stack([x - fx + lx, y - fy + ly], -1),
            np.stack([x - fx - lx, y - fy - ly], -1),
            np.stack([x + fx - lx, y + fy - ly], -1),
        ],
        -2,
    )


def axis_radius(
    fx: Tensor, fy: Tensor, half_length: Tensor | float, half_width: Tensor | float, ux: Tensor, uy: Tensor
) -> Tensor:
    """Half extent of a box (forward (fx, fy), half sizes) projected on the axis (ux, uy)."""
    along = fx * ux + fy * uy
    across = -fy * ux + fx * uy
    return half_length * along.abs() + half_width * across.abs()


def boxes_overlap(
    center_a: Tensor,
    heading_a: Tensor,
    half_length_a: Tensor | float,
    half_width_a: Tensor | float,
    center_b: Tensor,
    heading_b: Tensor,
    half_length_b: Tensor | float,
    half_width_b: Tensor | float,
) -> Tensor:
    """Separating-axis test of oriented rectangles, closed sets (touching counts as overlap).

    All arguments broadcast against each other.

    Args:
        center_a, center_b: (..., 2) box centres, metres.
        heading_a, heading_b: (...) headings, radians.
        half_length_a, half_width_a, half_length_b, half_width_b: (...) or scalars, metres.

    Returns:
        (...) bool: the rectangles share at least one point (shapely ``intersects``).
    """
    ca, sa = torch.cos(heading_a), torch.sin(heading_a)
    cb, sb = torch.cos(heading_b), torch.sin(heading_b)
    dx = center_b[..., 0] - center_a[..., 0]
    dy = center_b[..., 1] - center_a[..., 1]
    overlap: Tensor | None = None
    for ux, uy in ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)):
        ra = axis_radius(ca, sa, half_length_a, half_width_a, ux, uy)
        rb = axis_radius(cb, sb, half_length_b, half_width_b, ux, uy)
        sep = (dx * ux + dy * uy).abs() <= ra + rb
        overlap = sep if overlap is None else overlap & sep
    assert overlap is not None
    return overlap


def boxes_overlap_np(a: np.ndarray, b: np.ndarray, grow_l: float = 0.0, grow_w: float = 0.0) -> np.ndarray:
    """numpy twin of :func:`boxes_overlap` on (..., 5) boxes, broadcast against each other; box
    `a` grown by `grow_l` / `grow_w` on each side (a safety margin). Closed sets.

    Example:
        >>> a = np.array([0.0, 0.0, 0.0, 4.0, 2.0])
        >>> boxes_overlap_np(a, np.array([[4.0, 0.0, 0.0, 4.0, 2.0], [4.1, 0.0, 0.0, 4.0, 2.0]])).tolist()
        [True, False]
    """
    ha_l, ha_w = a[..., 3] / 2 + grow_l, a[..., 4] / 2 + grow_w
    hb_l, hb_w = b[..., 3] / 2, b[..., 4] / 2
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    # bounding circles first: most pairs are far apart
    near = dx * dx + dy * dy <= (np.hypot(ha_l, ha_w) + np.hypot(hb_l, hb_w)) ** 2
    if not near.any():
        return near
    ca, sa, cb, sb = np.cos(a[..., 2]), np.sin(a[..., 2]), np.cos(b[..., 2]), np.sin(b[..., 2])
    out = near
    for ux, uy in ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)):
        ra = ha_l * np.abs(ca * ux + sa * uy) + ha_w * np.abs(-sa * ux + ca * uy)
        rb = hb_l * np.abs(cb * ux + sb * uy) + hb_w * np.abs(-sb * ux + cb * uy)
        out = out & (np.abs(dx * ux + dy * uy) <= ra + rb)
    return out
