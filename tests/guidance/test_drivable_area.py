"""DrivableAreaGuidance on hand-built roads: corner distances, trigger modes, the default schedule."""

import pytest
import torch
import torch.nn.functional as F

from feax.data.raster import drivable_sdf_batch
from feax.data.scene import collate_scenes
from feax.geometry.boxes import ego_footprint
from feax.geometry.polygons import points_in_polygons
from feax.guidance import DrivableAreaGuidance, GuidanceContext, GuidanceSchedule, guide
from feax.testing import straight_road_scene
from feax.types import PACIFICA, PolygonType
from tests.helpers import navsim_to_metres, navsim_to_norm, straight_plan

# the planner's normaliser with the NAVSIM statistics (feaxdrive.md section 1)
to_metres, to_norm = navsim_to_metres, navsim_to_norm

ROAD_RIGHT, ROAD_LEFT = -1.75, 5.25  # straight_road_scene() roadblock, y extent


def drifting_plan(end_y):
    """Straight at 10 m/s drifting right quadratically to `end_y` at 4 s, heading tangent."""
    t = torch.arange(1, 9, dtype=torch.float32) * 0.5
    y = end_y * (t / 4) ** 2
    heading = torch.atan(2 * end_y * t / 16 / 10)
    return straight_plan(10.0, y, heading)


def guided_sampling(x_metres, ops, ctx, schedule=None):
    """Run the guided part of a 5-step DDIM call on a fixed x0 (the denoiser held still)."""
    schedule = schedule or GuidanceSchedule()
    x = to_norm(x_metres)
    for i in range(5):
        j = schedule.guided_index(i, 5)
        if j is not None:
            x = guide(x, ops, ctx, j, schedule, to_metres)
    return to_metres(x)


def exactly_inside(poses, batch):
    corners = ego_footprint(poses).reshape(1, -1, 2)
    drivable = batch.polygon_mask & torch.isin(batch.polygon_types, torch.tensor(PolygonType.DRIVABLE))
    return points_in_polygons(corners, batch.polygons, drivable).any(-1).all()


@pytest.fixture
def road():
    batch = collate_scenes([straight_road_scene()])
    return batch, GuidanceContext(batch, torch.zeros(1, dtype=torch.long))


def test_corner_distances_match_the_analytic_road_edges(road):
    batch, ctx = road
    op = DrivableAreaGuidance()
    plan = straight_plan(8.0, y=torch.linspace(-0.5, 2.0, 8))[None]
    d = op.corner_distances(plan, ctx)  # (1, 8, 4): FL, RL, RR, FR
    y = plan[0, :, 1]
    left = ROAD_LEFT - (y + PACIFICA.half_width)
    right = (y - PACIFICA.half_width) - ROAD_RIGHT
    expect = torch.stack([left, left, right, right], -1)
    expect = torch.minimum(expect, torch.stack([right, right, left, left], -1) + 2 * PACIFICA.half_width)
    assert (d[0] - expect).abs().max() <= 0.2 + 1e-5


def test_off_road_plan_is_brought_inside_within_the_default_schedule(road):
    batch, ctx = road
    op = DrivableAreaGuidance()
    plan = drifting_plan(-1.4)[None]  # right corners up to ~1 m beyond the road edge
    before = op.corner_distances(plan, ctx)
    assert before.min() < -0.9 and not exactly_inside(plan[0], batch)
    after_plan = guided_sampling(plan, [op], ctx)
    after = op.corner_distances(after_plan, ctx)
    assert after.min() > 0 and exactly_inside(after_plan[0], batch)
    # the correction is lateral: progress along x is untouched, headings barely change
    torch.testing.assert_close(after_plan[0, :, 0], plan[0, :, 0], atol=1e-4, rtol=0)
    assert (after_plan[0, :, 2] - plan[0, :, 2]).abs().max() < 0.02
    assert op.cache_key in ctx.cache and op.cache_key.startswith("DrivableAreaGuidance/sdf")


@pytest.mark.parametrize("trigger", ["near_boundary", "off_road"])
def test_plan_well_inside_is_left_unchanged(road, trigger):
    batch, ctx = road
    op = DrivableAreaGuidance(trigger=trigger)
    plan = straight_plan(10.0, y=torch.full((8,), 1.75))[None]  # 1.2 m from both edges
    assert op.cost(plan, ctx).item() == 0.0
    out = guided_sampling(plan, [op], ctx)
    torch.testing.assert_close(out, plan, rtol=0, atol=1e-5)


def test_always_trigger_still_moves_a_plan_inside(road):
    _, ctx = road
    plan = straight_plan(10.0, y=torch.full((8,), 0.5))[None]
    out = guided_sampling(plan, [DrivableAreaGuidance(trigger="always")], ctx)
    assert (out[0, :, 1] - plan[0, :, 1]).min() > 0.05  # pushed towards the centre (y = 1.75)


def test_trigger_modes_near_the_boundary(road):
    _, ctx = road
    # right corners 0.15 m inside the edge: within the 0.3 m margin but on the road
    y = ROAD_RIGHT + PACIFICA.half_width + 0.15
    plan = straight_plan(10.0, y=torch.full((8,), y))[None]
    assert DrivableAreaGuidance(trigger="off_road").cost(plan, ctx).item() == 0.0
    assert DrivableAreaGuidance(trigger="near_boundary").cost(plan, ctx).item() > 0.0


def test_cost_is_the_softplus_barrier_of_the_spec(road):
    batch, ctx = road
    op = DrivableAreaGuidance(trigger="always")
    plan = drifting_plan(-1.0)[None]
    d = op.corner_distances(plan, ctx)
    expect = F.softplus((0.3 - d) / 0.2).mean()
    torch.testing.assert_close(op.cost(plan, ctx), expect[None])


def test_uses_a_supplied_sdf_and_builds_once(road):
    batch, _ = road
    op = DrivableAreaGuidance(trigger="always")
    batch.extras["sdf"] = torch.full((1, 301, 451), 1.3)
    ctx = GuidanceContext(batch, torch.zeros(1, dtype=torch.long))
    d = op.corner_distances(straight_plan()[None], ctx)
    torch.testing.assert_close(d, torch.full_like(d, 1.3))
    first = ctx.cache[op.cache_key]
    op.cost(straight_plan()[None], ctx)
    assert ctx.cache[op.cache_key] is first
    other = DrivableAreaGuidance(x_min=0.0, x_max=40.0, resolution_m=0.5)
    assert other.cache_key != op.cache_key


def test_samples_read_their_own_scene():
    scenes = [
        straight_road_scene("narrow", lane_width=3.0, num_lanes=1),
        straight_road_scene("wide", lane_width=3.5, num_lanes=3),
    ]
    batch = collate_scenes(scenes)
    index = torch.tensor([1, 0, 0, 1, 1])
    plans = torch.stack([straight_plan(8.0, y=torch.full((8,), v)) for v in (0.0, 0.0, 0.4, 2.0, -0.4)])
    op = DrivableAreaGuidance(trigger="always")
    together = op.cost(plans, GuidanceContext(batch, index))
    for n, i in enumerate(index.tolist()):
        alone = op.cost(
            plans[n : n + 1], GuidanceContext(collate_scenes([scenes[i]]), torch.zeros(1, dtype=torch.long))
        )
        torch.testing.assert_close(together[n : n + 1], alone)
    sdf = drivable_sdf_batch(batch)
    assert sdf[0].max() < sdf[1].max()


def test_bad_trigger_is_named():
    with pytest.raises(ValueError, match="trigger"):
        DrivableAreaGuidance(trigger="sometimes")


def test_prefetch_builds_the_same_sdf_in_the_background(road):
    batch, _ = road
    op = DrivableAreaGuidance()
    ctx = GuidanceContext(batch, torch.zeros(1, dtype=torch.long))
    op.prefetch(ctx)
    plan = drifting_plan(-1.0)[None]
    eager = DrivableAreaGuidance().cost(plan, GuidanceContext(batch, torch.zeros(1, dtype=torch.long)))
    torch.testing.assert_close(op.cost(plan, ctx), eager)
    assert isinstance(ctx.cache[op.cache_key], torch.Tensor)
    op.prefetch(ctx)  # already built: no new job
    assert isinstance(ctx.cache[op.cache_key], torch.Tensor)


def test_an_own_schedule_moves_further_than_the_shared_one(road):
    """With its own schedule (here the last step, 10 inner steps) the operator is stepped alone on
    its own steps: a plan 2 m off the road, which the paper's 3 shared steps leave outside, is
    brought inside."""
    batch, ctx = road
    plan = drifting_plan(-2.6)[None]  # right corners up to ~2 m beyond the edge
    shared = DrivableAreaGuidance()
    assert shared.schedule is None  # the paper's: the planner's schedule, jointly
    out_shared = guided_sampling(plan, [shared], ctx)
    assert shared.corner_distances(out_shared, ctx).min() < 0
    own = DrivableAreaGuidance(schedule=GuidanceSchedule(num_guided_steps=1, inner_iterations=10))
    assert [own.schedule.guided_index(i, 5) for i in range(5)] == [None, None, None, None, 1]
    x = to_norm(plan)
    x = guide(x, [own], ctx, 1, own.schedule, to_metres)
    out_own = to_metres(x)
    assert own.corner_distances(out_own, ctx).min() > 0 and exactly_inside(out_own[0], batch)
