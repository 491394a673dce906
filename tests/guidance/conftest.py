import pytest
import torch

# NAVSIM min-max statistics (feaxdrive.md section 1), as the planner's normaliser uses them
LO = torch.tensor([-1.57, -19.68, -1.67])
HI = torch.tensor([65.17, 22.32, 1.86])


def to_metres(z):
    return (z + 1) / 2 * (HI - LO) + LO


def to_norm(m):
    return 2 * (m - LO) / (HI - LO) - 1


@pytest.fixture
def normaliser():
    return to_norm, to_metres


def straight_plan(speed=10.0, y=None, heading=None):
    t = torch.arange(1, 9, dtype=torch.float32) * 0.5
    y = torch.zeros(8) if y is None else torch.as_tensor(y, dtype=torch.float32)
    h = torch.zeros(8) if heading is None else torch.as_tensor(heading, dtype=torch.float32)
    return torch.stack([speed * t, y, h], -1)
