"""ComfortGuidance: the scorer's comfort bounds on the tracked states, zero inside them."""

import pytest
import torch

from feax.data.scene import collate_scenes
from feax.guidance import GuidanceContext, GuidanceSchedule, guide
from feax.guidance.comfort import ComfortGuidance
from feax.scoring.comfort import COMFORT_NAMES, comfort_checks, comfort_signals
from feax.scoring.simulator import track_plans
from feax.testing import straight_road_scene

SCALE = torch.tensor([49.0, 18.5, 1.7])  # the default run's metres (radians) per normalised unit


def to_metres(x):
    return x * SCALE


@pytest.fixture
def batch():
    return collate_scenes([straight_road_scene()])  # ego at 10 m/s, no acceleration


def plans(v0):
    """(2, 8, 3): cruising at v0, and braking from v0 to a stop within 1.5 s (6.7 m/s^2 at 10 m/s)."""
    t = torch.arange(1, 9, dtype=torch.float32) * 0.5
    dec = v0 / 1.5
    stop = torch.full_like(t, v0 * 1.5 - 0.5 * dec * 1.5**2)
    brake = torch.where(t < 1.5, v0 * t - 0.5 * dec * t * t, stop)
    zeros = torch.zeros(8)
    return torch.stack([torch.stack([v0 * t, zeros, zeros], -1), torch.stack([brake, zeros, zeros], -1)])


def checks(x, batch):
    n = x.shape[0]
    states = track_plans(
        x.double(), batch.ego_velocity.double().expand(n, -1), batch.ego_acceleration.double().expand(n, -1)
    )
    return comfort_checks(states)


def test_a_hard_brake_fails_comfort_costs_and_is_eased_until_the_scorer_passes_it(batch):
    x = plans(float(batch.ego_velocity[0, 0]))
    ctx = GuidanceContext(batch, torch.zeros(2, dtype=torch.long))
    before = checks(x, batch)
    assert before[0].all()  # cruising is comfortable
    assert not before[1, COMFORT_NAMES.index("lon_accel")]  # the brake is not
    op = ComfortGuidance()
    cost = op.cost(x, ctx)
    assert cost[0] == 0 and cost[1] > 0
    xr = x.clone().requires_grad_(True)
    op.cost(xr, ctx).sum().backward()
    assert torch.isfinite(xr.grad).all() and xr.grad[0].abs().max() == 0 and xr.grad[1].abs().max() > 0
    schedule = GuidanceSchedule(num_guided_steps=1, step_size=0.05, inner_iterations=20)
    out = to_metres(guide(x / SCALE, [op], ctx, 1, schedule, to_metres))
    assert checks(out, batch).all()
    assert torch.equal(out[0], to_metres(x[0] / SCALE))  # the comfortable plan did not move
    # eased, not reversed: the plan still brakes to well short of the cruise distance
    assert out[1, -1, 0] < 0.5 * x[0, -1, 0]


def test_the_signals_are_the_checks_unrounded(batch):
    x = plans(float(batch.ego_velocity[0, 0])).double()
    states = track_plans(x, batch.ego_velocity.double().expand(2, -1), batch.ego_acceleration.double().expand(2, -1))
    # up to navsim's 8-decimal rounding, amplified by the nested jerk filters
    torch.testing.assert_close(comfort_signals(states, rounded=False), comfort_signals(states), atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="margin"):
        ComfortGuidance(margin=1.0)
