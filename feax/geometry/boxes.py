"""Ego footprints from rear-axle poses and the segment-box test.

Box corners and the separating-axis overlap live in `feax.geometry.se2` (re-exported here).
"""

from __future__ import annotations

import torch
from torch import Tensor

from feax.geometry.se2 import axis_radius, box_corners, boxes_overlap
from feax.types import PACIFICA, VehicleParameters

__all__ = ["box_corners", "boxes_overlap", "ego_footprint", "segment_box_intersects"]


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
    r = axis_radius(c, s, half_length, half_width, nx, ny)
    return hit & ((mx * nx + my * ny).abs() <= r)
