"""CollisionRegulariser: zero on the expert, hand values on axis-aligned boxes, gradients away."""

import numpy as np
import pytest
import torch

from feax.data.scene import collate_scenes
from feax.guidance.collision import object_distances
from feax.regularisers import CollisionRegulariser
from feax.testing import AgentSpec, straight_road_scene
from feax.types import PACIFICA
from tests.helpers import straight_plan

EGO_FRONT = PACIFICA.rear_axle_to_center + PACIFICA.length / 2  # rear axle to the front bumper, m


def _standing(x: float) -> np.ndarray:
    """(8, 3) poses standing at rear-axle x, heading 0."""
    return np.stack([np.full(8, x), np.zeros(8), np.zeros(8)], -1).astype(np.float32)


def _scene(expert: np.ndarray, gap_at_origin: float):
    # a parked car (4 m long) whose rear is `gap_at_origin` beyond the front of an ego standing at 0
    car = AgentSpec(EGO_FRONT + gap_at_origin + 2.0, 0.0, speed=0.0, length=4.0, width=2.0)
    return collate_scenes([straight_road_scene(speed=0.0, agents=[car], expert_future=expert)])


def test_the_expert_costs_nothing_even_close_to_an_object():
    expert = _standing(0.0)
    batch = _scene(expert, gap_at_origin=0.1)  # the expert stands 0.1 m behind the car
    for reg in (CollisionRegulariser(), CollisionRegulariser(margin_m=2.0, lookahead_s=[0.3, 0.9])):
        assert reg(batch.expert_future.float(), batch).item() == 0.0


def test_hand_value_of_an_intrusion_the_expert_avoided():
    # the expert stands 1 m further back (1.2 m from the car); the prediction 0.2 m from it:
    # the bound is the margin 0.5, the intrusion 0.3 m at each of the 8 poses
    batch = _scene(_standing(-1.0), gap_at_origin=0.2)
    pred = torch.from_numpy(_standing(0.0))[None].requires_grad_(True)
    reg = CollisionRegulariser(margin_m=0.5)
    loss = reg(pred, batch)
    torch.testing.assert_close(loss, torch.tensor(0.3**2), atol=1e-5, rtol=0)
    (grad,) = torch.autograd.grad(loss, pred)
    assert (grad[0, :, 0] > 0).all()  # descending moves the ego back, away from the car
    # the expert was closer than the margin (0.35 m): its distance is the bound
    batch = _scene(_standing(-0.15), gap_at_origin=0.2)
    torch.testing.assert_close(reg(pred.detach(), batch), torch.tensor(0.15**2), atol=1e-5, rtol=0)


def test_lookahead_counts_a_fast_approach_the_poses_alone_miss():
    # the plan drives at 4 m/s and ends 1 m behind the car; the expert stops 6 m behind it
    plan = straight_plan(4.0)[None]  # last rear-axle x = 16 m
    gap = 16.0 + 1.0  # the car's rear 1 m beyond the plan's last front bumper
    expert = _standing(10.0)
    batch = _scene(expert, gap_at_origin=gap)
    assert CollisionRegulariser(margin_m=0.5)(plan, batch).item() == 0.0
    # at tau = 0.9 s the last pose's box moves 3.6 m forward: 2.6 m into the car; the expert's
    # look-ahead boxes stand still (its speed into the later poses is 0), so its bound is 0.5
    ahead = CollisionRegulariser(margin_m=0.5, lookahead_s=[0.9]).per_sample(plan, batch)
    # pose 7's look-ahead box (x = 14 m) overlaps the car by 0.6 m lengthwise: intrusion 1.1 m;
    # pose 8's (x = 16 m) by 2.6 m lengthwise, more than the 1.1485 + 1.0 m of the half widths,
    # so its penetration depth is the sideways one: intrusion 0.5 + 2.1485 m; pose 6's ends
    # 1.4 m short of the car
    side = 0.5 + PACIFICA.width / 2 + 1.0
    torch.testing.assert_close(ahead, torch.tensor([(1.1**2 + side**2) / 16]), atol=1e-4, rtol=0)


def test_arguments_are_checked():
    with pytest.raises(ValueError, match="margin_m"):
        CollisionRegulariser(margin_m=-1.0)
    with pytest.raises(ValueError, match="lookahead_s"):
        CollisionRegulariser(lookahead_s=[0.0])


def test_the_pruned_pairs_give_the_dense_result():
    # many objects around plans that weave through them; the dense formula over every pair
    rng = np.random.default_rng(0)
    cars = [
        AgentSpec(float(x), float(y), heading=float(h), speed=float(v))
        for x, y, h, v in zip(
            rng.uniform(0, 40, 30), rng.uniform(-4, 8, 30), rng.uniform(-0.5, 0.5, 30), rng.uniform(0, 8, 30)
        )
    ]
    scenes = [straight_road_scene(speed=5.0, agents=cars) for _ in range(4)]
    batch = collate_scenes(scenes)
    plan = straight_plan(5.0)[None].repeat(4, 1, 1) + torch.from_numpy(
        rng.normal(0, 0.8, (4, 8, 3))
    ).float() * torch.tensor([1.0, 1.0, 0.1])
    for reg in (CollisionRegulariser(margin_m=0.5), CollisionRegulariser(margin_m=1.0, lookahead_s=[0.3, 0.9])):
        idx = torch.arange(4)
        d, valid = object_distances(plan, batch, idx, lookahead_s=reg.lookahead_s)
        d_exp, _ = object_distances(batch.expert_future, batch, idx, lookahead_s=reg.lookahead_s)
        dense = (torch.relu(torch.clamp(d_exp, max=reg.margin_m) - d) * valid).pow(2).sum(-1).mean(-1)
        assert (dense > 0).sum() >= 2  # the case is not empty
        torch.testing.assert_close(reg.per_sample(plan, batch), dense, atol=1e-5, rtol=1e-5)
