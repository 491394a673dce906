"""CollisionGuidance and the signed box distance (against shapely)."""

import math

import numpy as np
import pytest
import torch
from shapely.geometry import Polygon

from feax.data.scene import collate_scenes
from feax.geometry.boxes import box_corners
from feax.guidance import CollisionGuidance, DrivableAreaGuidance, GuidanceContext, GuidanceSchedule, guide
from feax.guidance.collision import interpolate_poses, signed_box_distance, tracked_poses
from feax.guidance.update import guidance_cost
from feax.scoring import PDMScorer, StateIndex
from feax.testing import AgentSpec, straight_road_scene
from tests.helpers import navsim_to_metres, navsim_to_norm, straight_plan

# the planner's normaliser with the NAVSIM statistics (feaxdrive.md section 1)
to_metres, to_norm = navsim_to_metres, navsim_to_norm


def _poly(box):
    corners = box_corners(box[:2], box[2], box[3], box[4]).numpy()
    return Polygon(corners)


def test_axis_aligned_cases():
    a = torch.tensor([0.0, 0.0, 0.0, 4.0, 2.0])
    cases = [
        (torch.tensor([7.0, 0.0, 0.0, 4.0, 2.0]), 3.0),  # gap along x
        (torch.tensor([7.0, 5.0, 0.0, 4.0, 2.0]), math.hypot(3.0, 3.0)),  # corner to corner
        (torch.tensor([3.0, 0.5, 0.0, 4.0, 2.0]), -1.0),  # overlap 1 m along x (1.5 along y)
        (torch.tensor([0.0, 0.0, 0.0, 4.0, 2.0]), -2.0),  # coincident: shortest exit along y
    ]
    for b, expect in cases:
        assert signed_box_distance(a, b).item() == pytest.approx(expect, abs=1e-5)
        assert signed_box_distance(b, a).item() == pytest.approx(expect, abs=1e-5)


def test_random_pairs_against_shapely():
    rng = np.random.default_rng(0)
    for _ in range(200):
        a = torch.tensor([*rng.uniform(-3, 3, 2), rng.uniform(-3, 3), *rng.uniform(0.5, 5, 2)], dtype=torch.float64)
        b = torch.tensor([*rng.uniform(-3, 3, 2), rng.uniform(-3, 3), *rng.uniform(0.5, 5, 2)], dtype=torch.float64)
        d = signed_box_distance(a, b).item()
        pa, pb = _poly(a), _poly(b)
        if pa.intersects(pb):
            assert d <= 1e-9
            # the penetration depth moves the boxes apart: shifting b by |d| along some axis clears it
        else:
            assert d == pytest.approx(pa.distance(pb), abs=1e-9)


def test_penetration_depth_is_the_minimum_translation():
    # independent reference: the depth is the distance from the origin to the boundary of the
    # Minkowski difference A - B (the convex hull of all vertex differences)
    from shapely.geometry import MultiPoint, Point

    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(300):
        a = torch.tensor([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3), *rng.uniform(1, 5, 2)], dtype=torch.float64)
        b = torch.tensor([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3), *rng.uniform(1, 5, 2)], dtype=torch.float64)
        if not _poly(a).intersects(_poly(b)):
            continue
        pa = box_corners(a[:2], a[2], a[3], a[4]).numpy()
        pb = box_corners(b[:2], b[2], b[3], b[4]).numpy()
        hull = MultiPoint([tuple(p - q) for p in pa for q in pb]).convex_hull
        depth = hull.exterior.distance(Point(0.0, 0.0))
        assert -signed_box_distance(a, b).item() == pytest.approx(depth, abs=1e-9)
        checked += 1
    assert checked > 100


def test_gradients_are_finite():
    a = torch.tensor(
        [[0.0, 0.0, 0.0, 4.0, 2.0], [0.0, 0.0, 0.0, 4.0, 2.0], [1.0, 1.0, 0.5, 4.0, 2.0]], requires_grad=True
    )
    b = torch.tensor([[0.0, 0.0, 0.0, 4.0, 2.0], [7.0, 5.0, 0.0, 4.0, 2.0], [1.5, 1.0, 0.2, 4.0, 2.0]])
    signed_box_distance(a, b).sum().backward()
    assert torch.isfinite(a.grad).all()


def _ctx(scene, n=1):
    return GuidanceContext(collate_scenes([scene]), torch.zeros(n, dtype=torch.long))


def test_pushes_a_plan_out_of_a_stopped_vehicle():
    # stopped car at x = 20 m, 1.6 m to the right: a straight plan at 5 m/s clips its left side
    scene = straight_road_scene(agents=[AgentSpec(20.0, -1.6, speed=0.0, length=4.5, width=1.9)])
    ctx = _ctx(scene)
    op = CollisionGuidance()
    plan = straight_plan(5.0)[None]
    d, valid = op.distances(plan, ctx)
    assert d[valid].min() < -0.4  # overlapping at the planned times around 3.5 - 4 s
    schedule = GuidanceSchedule()
    x = to_norm(plan)
    for j in (1, 2, 3):
        x = guide(x, [op], ctx, j, schedule, to_metres)
    after = to_metres(x)
    d_after, _ = op.distances(after, ctx)
    assert d_after.min() > 0  # out of the vehicle
    assert (after[0, :, 1] - plan[0, :, 1]).max() > 0.3  # by moving left, away from it
    assert (after[0, :, 1] - plan[0, :, 1]).min() > -1e-4


def test_objects_absent_at_the_planned_time_are_ignored():
    scene = straight_road_scene(agents=[AgentSpec(20.0, 0.0)])
    scene.agent_valid[:] = False
    plan = straight_plan(5.0)[None].requires_grad_(True)
    op = CollisionGuidance(trigger="always")
    cost = op.cost(plan, _ctx(scene))
    assert cost.item() == 0.0
    no_agents = op.cost(plan, _ctx(straight_road_scene()))
    assert no_agents.item() == 0.0


def test_reads_the_objects_at_the_planned_times():
    # an object crossing the ego's path: only the pose at t = 2 s meets it
    ego_x_at_2s = 10.0
    scene = straight_road_scene(agents=[AgentSpec(ego_x_at_2s + 1.461, -10.0, heading=math.pi / 2, speed=5.0)])
    op = CollisionGuidance()
    d, valid = op.distances(straight_plan(5.0)[None], _ctx(scene))
    assert d[0, :, 0].argmin().item() == 3 and d[0, 3, 0] < 0
    assert (d[0, [0, 1, 6, 7], 0] > 2).all()


def test_operators_sum():
    scene = straight_road_scene(agents=[AgentSpec(20.0, -1.6)])
    ctx = _ctx(scene)
    plan = straight_plan(5.0, y=torch.full((8,), -0.5))[None]
    ops = [CollisionGuidance(weight=2.0), DrivableAreaGuidance(weight=0.5)]
    total = guidance_cost(plan, ops, ctx)
    torch.testing.assert_close(total, 2.0 * ops[0].cost(plan, ctx) + 0.5 * ops[1].cost(plan, ctx))
    assert (ops[0].cost(plan, ctx) > 0).all() and (ops[1].cost(plan, ctx) > 0).all()


def test_constant_velocity_forecast_uses_only_the_t0_box_and_velocity():
    # a car 20 m ahead at 3 m/s whose logged future brakes to a stop at t = 1 s
    scene = straight_road_scene(agents=[AgentSpec(20.0, 0.0, speed=3.0, length=4.0, width=2.0)])
    scene.agent_boxes[11:, 0, 0] = scene.agent_boxes[10, 0, 0]  # stopped from t = 1 s in the log
    ego = straight_plan(0.0)[None]  # the ego stands at the origin (rear axle), heading 0
    logged, _ = CollisionGuidance(forecast="logged").distances(ego, _ctx(scene))
    cv, valid = CollisionGuidance(forecast="constant_velocity").distances(ego, _ctx(scene))
    t = torch.arange(1, 9) * 0.5
    ego_front = 1.461 + 5.176 / 2
    # hand values: the gap between the ego's front and the car's rear, 20 + 3 t - 2 m ahead
    torch.testing.assert_close(cv[0, :, 0], (20.0 + 3.0 * t - 2.0 - ego_front).float(), atol=1e-4, rtol=0)
    assert valid.all()
    torch.testing.assert_close(logged[0, 2:, 0], torch.full((6,), 20.0 + 3.0 - 2.0 - ego_front), atol=1e-4, rtol=0)
    # an object that appears after t0 is unknown to the forecast, though it is in the log
    scene.agent_valid[0, 0] = False
    _, valid = CollisionGuidance(forecast="constant_velocity").distances(ego, _ctx(scene))
    assert not valid.any()
    with pytest.raises(ValueError, match="forecast"):
        CollisionGuidance(forecast="oracle")


def test_lookahead_moves_the_ego_box_forward_by_speed_times_tau():
    # ego at 10 m/s; a parked car whose rear is 3.95 m beyond the ego's front at the last pose
    ego_front_at_4s = 40.0 + 1.461 + 5.176 / 2
    scene = straight_road_scene(agents=[AgentSpec(ego_front_at_4s + 3.95 + 2.0, 0.0, speed=0.0, length=4.0, width=2.0)])
    ctx = _ctx(scene)
    plan = straight_plan(10.0)[None]
    plain, _ = CollisionGuidance().distances(plan, ctx)
    ahead, valid = CollisionGuidance(lookahead_s=[0.3, 0.9]).distances(plan, ctx)
    assert ahead.shape == (1, 24, 1) and valid.all()
    torch.testing.assert_close(ahead[:, :8], plain)  # the planned poses come first, unchanged
    # hand values: the gap shrinks by v * tau = 3 m and 9 m (the car stands still)
    torch.testing.assert_close(ahead[0, 15, 0], torch.tensor(3.95 - 3.0), atol=1e-4, rtol=0)
    assert ahead[0, 23, 0] < 0 and plain.min() > 3.9
    assert CollisionGuidance().cost(plan, ctx).item() == 0.0  # "near": no pose within the margin
    assert CollisionGuidance(lookahead_s=[0.9]).cost(plan, ctx).item() > 0.0


def test_lookahead_guidance_slows_the_plan_behind_a_stopped_car():
    ego_front_at_4s = 40.0 + 1.461 + 5.176 / 2
    scene = straight_road_scene(agents=[AgentSpec(ego_front_at_4s + 3.0 + 2.0, 0.0, speed=0.0, length=4.0, width=2.0)])
    ctx = _ctx(scene)
    op = CollisionGuidance(lookahead_s=[0.3, 0.6, 0.9])
    plan = straight_plan(10.0)[None]
    x = to_norm(plan)
    for j in (1, 2, 3):
        x = guide(x, [op], ctx, j, GuidanceSchedule(), to_metres)
    after = to_metres(x)
    assert after[0, -1, 0] < plan[0, -1, 0] - 0.2  # the last pose comes back: slower
    assert (after[0, :, 1] - plan[0, :, 1]).abs().max() < 0.5  # not mainly a swerve
    with pytest.raises(ValueError, match="lookahead_s"):
        CollisionGuidance(lookahead_s=[0.0])


def test_interpolate_poses_runs_linearly_from_the_t0_pose():
    plan = straight_plan(10.0, y=[0, 0, 0, 0, 0, 0, 1.0, 2.0], heading=[0, 0, 0, 0, 0, 3.0, -3.0, -3.0])[None]
    fine = interpolate_poses(plan, 5)
    assert fine.shape == (1, 40, 3)
    torch.testing.assert_close(fine[:, 4::5], plan)  # every fifth pose is a planned one
    torch.testing.assert_close(fine[0, 0], torch.tensor([1.0, 0.0, 0.0]))  # 0.1 s of 10 m/s from the origin
    torch.testing.assert_close(fine[0, 32, :2], torch.tensor([33.0, 0.6]))  # 3/5 of the way from pose 6 to 7
    # from 3.0 rad to -3.0 rad the shorter turn passes through pi (not through 0)
    turn = 2 * math.pi - 6.0
    h = fine[0, 31, 2]
    torch.testing.assert_close(
        torch.stack([h.cos(), h.sin()]), torch.tensor([math.cos(3.0 + 0.4 * turn), math.sin(3.0 + 0.4 * turn)])
    )
    assert interpolate_poses(plan, 1) is plan


def test_substeps_see_a_crossing_car_between_the_planned_poses():
    # a car crossing the ego's path at 20 m/s: 10 m on between two planned poses, where it is
    # 1.75 m clear of the ego box; in between (t = 1.2 s) the boxes overlap
    scene = straight_road_scene(agents=[AgentSpec(13.0, -25.0, heading=math.pi / 2, speed=20.0)])
    ctx = _ctx(scene)
    plan = straight_plan(10.0)[None]
    coarse, fine = CollisionGuidance(), CollisionGuidance(substeps=5)
    assert coarse.cost(plan, ctx).item() == 0.0
    assert fine.cost(plan, ctx).item() > 0.1  # a mean over 40 poses, several of them overlapping
    with pytest.raises(ValueError, match="substeps"):
        CollisionGuidance(substeps=0)


def test_tracked_cost_sees_the_simulators_overshoot():
    # a plan braking from 10 m/s to a stop at 15 m (t = 3 s), 2 m short of a parked car's rear:
    # the tracker lags the braking and runs into the car, which the scorer counts (NC 0)
    scene = straight_road_scene(speed=10.0, agents=[AgentSpec(23.0, 0.0, speed=0.0, length=4.0, width=2.0)])
    ctx = _ctx(scene)
    t = torch.arange(1, 9) * 0.5
    x = torch.where(t < 3.0, 10 * t - (5 / 3) * t**2, torch.tensor(15.0))
    plan = torch.stack([x, torch.zeros(8), torch.zeros(8)], -1)[None].requires_grad_(True)
    result = PDMScorer().score(ctx.batch, plan.detach().double()[:, None])
    assert result.nc.item() == 0.0
    # the tracked states are the scorer's own simulation of the plan
    poses, speed = tracked_poses(plan, ctx.batch, ctx.scene_index)
    sim = PDMScorer().simulate(ctx.batch, plan.detach().double()[:, None])[:, 1, 1:]
    torch.testing.assert_close(poses.double(), sim[..., :3], atol=1e-4, rtol=0)
    torch.testing.assert_close(speed.double(), sim[..., StateIndex.VELOCITY_X].abs(), atol=1e-4, rtol=0)
    # the planned poses (at 10 Hz too) stay clear of the car; the tracked ones overlap it
    assert CollisionGuidance(trigger="overlap", substeps=5).cost(plan, ctx).item() == 0.0
    cost = CollisionGuidance(trigger="overlap", tracked=True).cost(plan, ctx)
    assert cost.item() > 0.0
    (grad,) = torch.autograd.grad(cost.sum(), plan)
    assert torch.isfinite(grad).all() and grad[0, :, 0].abs().sum() > 0  # through the tracker
    with pytest.raises(ValueError, match="substeps"):
        CollisionGuidance(tracked=True, substeps=5)


@pytest.mark.parametrize("trigger", ["always", "near", "overlap"])
@pytest.mark.parametrize("lookahead", [(), (0.3, 0.9)])
def test_cost_equals_the_dense_barrier_over_every_pair(trigger, lookahead):
    # many objects around plans that weave through them; the definition, over every pair
    rng = np.random.default_rng(1)
    cars = [
        AgentSpec(float(x), float(y), heading=float(h), speed=float(v))
        for x, y, h, v in zip(
            rng.uniform(0, 40, 8), rng.uniform(-3, 5, 8), rng.uniform(-0.5, 0.5, 8), rng.uniform(0, 6, 8)
        )
    ]
    batch = collate_scenes([straight_road_scene(speed=5.0, agents=cars) for _ in range(3)])
    ctx = GuidanceContext(batch, torch.arange(3).repeat_interleave(4))
    noise = torch.from_numpy(rng.normal(0, 1.0, (12, 8, 3))).float() * torch.tensor([1.0, 1.0, 0.1])
    noise[::2, :, 1] += 25.0  # every other plan far to the side of every object: not triggered
    plan = (straight_plan(5.0)[None] + noise).requires_grad_(True)
    for forecast in ("logged", "constant_velocity"):
        op = CollisionGuidance(trigger=trigger, lookahead_s=lookahead, forecast=forecast)
        d, valid = op.distances(plan, ctx)
        energy = (torch.nn.functional.softplus((op.margin_m - d) / op.temperature_m) * valid).sum(-1).mean(-1)
        low = torch.where(valid, d, torch.full_like(d, float("inf"))).flatten(1).amin(1).detach()
        on = {"always": torch.ones(12, dtype=torch.bool), "near": low < op.margin_m, "overlap": low < 0}[trigger]
        dense = torch.where(on, energy, torch.zeros_like(energy))
        cost = op.cost(plan, ctx)
        torch.testing.assert_close(cost, dense, atol=1e-6, rtol=1e-6)
        if trigger != "always":
            assert 0 < int(on.sum()) < 12  # some samples are selected, some not
        (g1,) = torch.autograd.grad(cost.sum(), plan)
        (g2,) = torch.autograd.grad(dense.sum(), plan)
        torch.testing.assert_close(g1, g2, atol=1e-6, rtol=1e-5)
