"""Oriented boxes: ego footprints from rear-axle poses, box corners, separating-axis overlap."""
from __future__ import annotations

import torch
from torch import Tensor

from feax.types import PACIFICA, VehicleParameters


def box_corners(center: Tensor, heading: Tensor, length: Tensor | float, width: Tensor | float) -> Tensor:
    """Corners of oriented boxes in the order FL, RL, RR, FR (nuPlan's order).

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
    f, l = fwd * hl, left * hw
    return torch.stack([center + f + l, center - f + l, center - f - l, center + f - l], -2)


def ego_footprint(poses: Tensor, vehicle: VehicleParameters = PACIFICA) -> Tensor:
    """Ego box corners from rear-axle poses.

    Args:
        poses: (..., 3) rear-axle (x, y, heading), metres / radians.

    Returns:
        (..., 4, 2) corners FL, RL, RR, FR; the box centre is `rear_axle_to_center` ahead.
    """
    heading = poses[..., 2]
    center = poses[..., :2] + vehicle.rear_axle_to_center * torch.stack([torch.cos(heading), torch.sin(heading)], -1)
    return box_corners(center, heading, vehicle.length, vehicle.width)


def _axis_radius(fx: Tensor, fy: Tensor, half_length: Tensor, half_width: Tensor, ux: Tensor, uy: Tensor) -> Tensor:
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
    overlap = None
    for ux, uy in ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)):
        ra = _axis_radius(ca, sa, half_length_a, half_width_a, ux, uy)
        rb = _axis_radius(cb, sb, half_length_b, half_width_b, ux, uy)
        sep = (dx * ux + dy * uy).abs() <= ra + rb
        overlap = sep if overlap is None else overlap & sep
    return overlap


def segment_box_intersects(
    p: Tensor, q: Tensor, center: Tensor, heading: Tensor, half_length: Tensor | float, half_width: Tensor | float
) -> Tensor:
    """Closed segment p-q against a closed oriented rectangle (separating axes: box axes + segment normal).

    Args:
        p, q: (..., 2) segment end points.
        center: (..., 2), heading: (...), half_length, half_width: (...) or scalars: the box.

    Returns:
        (...) bool.
    """
    c, s = torch.cos(heading), torch.sin(heading)
    mx = 0.5 * (p[..., 0] + q[..., 0]) - center[..., 0]
    my = 0.5 * (p[..., 1] + q[..., 1]) - center[..., 1]
    hx = 0.5 * (q[..., 0] - p[..., 0])
    hy = 0.5 * (q[..., 1] - p[..., 1])
    # box axes: segment half-projection |h.u| plus the box half size
    hit = (mx * c + my * s).abs() <= (hx * c + hy * s).abs() + half_length
    hit = hit & ((-mx * s + my * c).abs() <= (-hx * s + hy * c).abs() + half_width)
    # segment normal n = (-hy, hx): the segment projects to a point
    nx, ny = -hy, hx
    r = _axis_radius(c, s, half_length, half_width, nx, ny)
    return hit & ((mx * nx + my * ny).abs() <= r)
