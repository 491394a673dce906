"""The planner-side update: schedule, normalisation, clamp, operator sums."""

import pytest
import torch

from feax.data.scene import collate_scenes
from feax.guidance import GuidanceContext, GuidanceOperator, GuidanceSchedule, guide
from feax.guidance.update import guidance_cost, normalise_gradient
from feax.testing import straight_road_scene


class Pull(GuidanceOperator):
    """0.5 |x - target|^2 per trajectory (test-only; not registered)."""

    def __init__(self, target, weight=1.0):
        super().__init__(weight)
        self.target = target

    def cost(self, x0, context):
        return 0.5 * ((x0 - self.target) ** 2).flatten(1).sum(1)


@pytest.fixture
def ctx():
    return GuidanceContext(collate_scenes([straight_road_scene()]), torch.zeros(2, dtype=torch.long))


def test_schedule_indices_and_step_sizes():
    s = GuidanceSchedule()
    assert [s.guided_index(i, 5) for i in range(5)] == [None, None, 1, 2, 3]
    assert [s.step_size_at(j) for j in (1, 2, 3)] == pytest.approx([0.05 / 3, 0.1 / 3, 0.05])
    assert [GuidanceSchedule(num_guided_steps=0).guided_index(i, 5) for i in range(5)] == [None] * 5
    assert [GuidanceSchedule(num_guided_steps=9).guided_index(i, 2) for i in range(2)] == [1, 2]
    with pytest.raises(ValueError, match="inner_iterations"):
        GuidanceSchedule(inner_iterations=0)


def test_normalise_gradient():
    g = torch.tensor([[[3.0, 0.0, -2.0], [0.0, 4.0, 0.5]], [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    phi = normalise_gradient(g, GuidanceSchedule())
    torch.testing.assert_close(phi[0, :, :2], torch.tensor([[0.6, 0.0], [0.0, 0.8]]))
    torch.testing.assert_close(phi[0, :, 2], torch.tensor([-0.1, 0.1]))
    assert (phi[1] == 0).all()  # an untriggered (zero-gradient) sample does not move


def test_guide_takes_one_normalised_step(ctx):
    x = torch.zeros(2, 8, 3)
    target = torch.zeros(2, 8, 3)
    target[0, :, 1] = 1.0  # sample 0 is pulled along +y, sample 1 is already there
    target[0, :, 2] = -1.0
    out = guide(x, [Pull(target)], ctx, step_j=3, schedule=GuidanceSchedule())
    # gradient (0, -1, +1) per pose: unit L2 over the 8 xy entries, heading sign * 0.1
    eta = 0.05
    torch.testing.assert_close(out[0, :, 1], torch.full((8,), eta / 8**0.5))
    torch.testing.assert_close(out[0, :, 2], torch.full((8,), -eta * 0.1))
    assert (out[0, :, 0] == 0).all() and (out[1] == 0).all()
    assert (x == 0).all()  # input untouched


def test_inner_iterations_clamp_and_no_grad(ctx):
    x = torch.full((2, 8, 3), 0.99)
    target = torch.full((2, 8, 3), 5.0)
    with torch.no_grad():
        out = guide(x, [Pull(target)], ctx, 1, GuidanceSchedule(step_size=1.0, num_guided_steps=1, inner_iterations=3))
    assert (out == 1.0).all()
    one = guide(torch.zeros(2, 8, 3), [Pull(target)], ctx, 1, GuidanceSchedule(num_guided_steps=1))
    three = guide(
        torch.zeros(2, 8, 3), [Pull(target)], ctx, 1, GuidanceSchedule(num_guided_steps=1, inner_iterations=3)
    )
    torch.testing.assert_close(three, 3 * one)  # constant direction: three equal steps


def test_operators_sum_weighted_and_to_metres_is_applied(ctx):
    x = torch.zeros(2, 8, 3)
    a, b = torch.zeros(2, 8, 3), torch.zeros(2, 8, 3)
    a[..., 0], b[..., 1] = 1.0, 1.0
    ops = [Pull(a, weight=1.0), Pull(b, weight=3.0)]
    cost = guidance_cost(x, ops, ctx)
    torch.testing.assert_close(cost, torch.full((2,), 0.5 * 8 + 3 * 0.5 * 8))
    out = guide(x, ops, ctx, 3)
    # gradient per pose (-1, -3): direction (1, 3) / |.| over the trajectory
    ratio = out[..., 1] / out[..., 0]
    torch.testing.assert_close(ratio, torch.full_like(ratio, 3.0))
    # operators see metres: a pull towards 10 m in "metres = 10 * normalised" is a pull towards 1
    scaled = guide(x, [Pull(a * 10)], ctx, 3, to_metres=lambda z: 10 * z)
    torch.testing.assert_close(scaled, guide(x, [Pull(a)], ctx, 3))
    assert guide(x, [], ctx, 1) is x
