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
