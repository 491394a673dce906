"""CurvatureGuidance: zero where feasible, bends tight low-speed turns under the bound, own schedule."""

import math

import numpy as np
import pytest
import torch

from feax.data.scene import collate_scenes
from feax.geometry.curvature import KAPPA_GEO, curvature_profile
from feax.guidance import GuidanceContext, GuidanceOperator, GuidanceSchedule, guide
from feax.guidance.curvature import CurvatureGuidance
from feax.guidance.update import guide_at_step, is_guided
from feax.testing import straight_road_scene

# the default run's normaliser scale (metres per normalised unit: x 49, y 18.5, heading 1.7 rad)
SCALE = torch.tensor([49.0, 18.5, 1.7])


def to_metres(x):
    return x * SCALE


def arc(radius, speed, n=8, dt=0.5, left=True):
    """(n, 3) poses on a circle through the origin at constant speed, heading along the arc."""
    t = (np.arange(n) + 1) * dt
    phi = speed * t / radius
    s = 1.0 if left else -1.0
    pts = np.stack([radius * np.sin(phi), s * radius * (1 - np.cos(phi)), s * phi], -1)
    return torch.tensor(pts, dtype=torch.float32)


@pytest.fixture
def ctx():
    return GuidanceContext(collate_scenes([straight_road_scene()]), torch.zeros(3, dtype=torch.long))


def physical_violation(poses):
    return curvature_profile(poses[..., :2].double()).violates(0.5)


def test_feasible_plans_cost_nothing_and_do_not_move(ctx):
    straight = torch.stack([torch.tensor([[2.0 * (i + 1), 0.0, 0.0] for i in range(8)])])
    wide = arc(20.0, 3.0)[None]  # kappa 0.05 < 0.9 * 0.166 at 3 m/s
    x = torch.cat([straight, wide]) / SCALE
    op = CurvatureGuidance()
    assert (op.cost(to_metres(x), ctx) == 0).all()
    out = guide(x, [op], ctx, 1, op.schedule, to_metres)
    assert torch.equal(out, x)


def test_a_turn_tighter_than_the_pacifica_radius_is_bent_under_the_bound_by_centimetres(ctx):
    # 2 m/s on a 4.5 m radius: |kappa| ~ 0.22 1/m above kappa_geo = 0.166 at every interior point
    tight = torch.stack([arc(4.5, 2.0), arc(4.5, 2.0, left=False), arc(5.0, 1.5)])
    assert physical_violation(tight).all()
    op = CurvatureGuidance()
    cost = op.cost(tight, ctx)
    # hand value: the profile's excess over 0.9 kappa_geo, squared, averaged over the 8 points
    prof = curvature_profile(tight[..., :2], dtype=torch.float32)
    want = (torch.relu(prof.kappa.abs() - 0.9 * prof.bound) ** 2).mean(-1)
    torch.testing.assert_close(cost, want)
    assert (cost > 0).all()
    out = to_metres(guide(tight / SCALE, [op], ctx, 1, op.schedule, to_metres))
    assert not physical_violation(out).any()
    moved = (out - tight)[..., :2].norm(dim=-1)
    assert moved.max() < 1.5 and moved.mean() < 0.5  # metres: a correction, not a new plan
    # the turn keeps its direction: still to the same side, only wider
    assert (torch.sign(out[:, -1, 1]) == torch.sign(tight[:, -1, 1])).all()


def test_points_slower_than_the_threshold_are_left_alone(ctx):
    # a sharp kink at 0.2 m/s: curvature far above the bound, but below 0.5 m/s
    creep = torch.tensor([[0.1 * (i + 1), 0.0 if i < 4 else 0.05 * (i - 3), 0.0] for i in range(8)])[None]
    assert curvature_profile(creep[..., :2].double()).violation.all()
    assert CurvatureGuidance().cost(creep, ctx).item() == 0.0
    assert CurvatureGuidance(min_speed_mps=0.0).cost(creep, ctx).item() > 0.0
    with pytest.raises(ValueError, match="margin"):
        CurvatureGuidance(margin=1.0)
    with pytest.raises(ValueError, match="min_speed_mps"):
        CurvatureGuidance(min_speed_mps=-1.0)


class Pull(GuidanceOperator):
    """0.5 |x - target|^2 per trajectory (test-only; not registered)."""

    def __init__(self, target, weight=1.0, schedule=None):
        super().__init__(weight, schedule)
        self.target = target

    def cost(self, x0, context):
        return 0.5 * ((x0 - self.target) ** 2).flatten(1).sum(1)


def test_an_operator_with_its_own_schedule_acts_alone_on_its_own_steps(ctx):
    x = torch.zeros(3, 8, 3)
    planner = GuidanceSchedule()  # the last 3 of 5 steps, one step of up to 0.05
    own = GuidanceSchedule(num_guided_steps=1, step_size=0.01, inner_iterations=4)
    shared_a, shared_b = Pull(torch.full((3, 8, 3), 1.0)), Pull(torch.full((3, 8, 3), -0.5))
    alone = Pull(torch.full((3, 8, 3), 2.0), schedule=own)
    ops = [shared_a, alone, shared_b]
    for step in range(5):
        got = guide_at_step(x, ops, ctx, step, 5, planner)
        j = planner.guided_index(step, 5)
        want = x if j is None else guide(x, [shared_a, shared_b], ctx, j, planner)  # jointly normalised
        if step == 4:
            want = guide(want, [alone], ctx, 1, own)  # then alone, with its own step size
        torch.testing.assert_close(got, want)
    # the own-schedule operator moved the last step by 4 steps of 0.01, unit L2 over 16 xy entries
    last = guide_at_step(x, [alone], ctx, 4, 5, planner)
    torch.testing.assert_close(last[..., :2], torch.full((3, 8, 2), 4 * 0.01 / math.sqrt(16)))


def test_is_guided_counts_own_schedules():
    off = GuidanceSchedule(num_guided_steps=0)
    assert not is_guided([], GuidanceSchedule())
    assert not is_guided([Pull(0.0)], off)
    assert is_guided([Pull(0.0, schedule=GuidanceSchedule(num_guided_steps=1))], off)
    assert is_guided([CurvatureGuidance()], off)
    assert not is_guided([CurvatureGuidance(schedule=None)], off)


def test_default_schedule_is_the_last_step_and_the_bound_is_the_estimators():
    op = CurvatureGuidance()
    assert [op.schedule.guided_index(i, 5) for i in range(5)] == [None, None, None, None, 1]
    assert op.kappa_geo == KAPPA_GEO


def braking_to_a_stop_with_jitter():
    """(8, 3) poses of a plan braking from 2 m/s to a creep, with +-2 cm of lateral jitter at the slow points."""
    steps = torch.tensor([1.5, 1.0, 0.6, 0.3, 0.12, 0.06, 0.03, 0.02])
    lateral = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.02, -0.015, 0.02, -0.01])
    return torch.stack([steps.cumsum(0), lateral, torch.zeros(8)], -1)


def test_small_steps_on_every_point_straighten_the_jitter_at_a_stop_by_centimetres(ctx):
    # the pass il.yaml runs before the physical one (planner/feaxdrive_il.yaml)
    plan = braking_to_a_stop_with_jitter()[None]
    before = curvature_profile(plan.double())
    assert before.violation.item() and not before.violates(0.5).item()  # only the slow points kink
    fine = GuidanceSchedule(num_guided_steps=1, step_size=0.0002, inner_iterations=200)
    out = to_metres(guide(plan / SCALE, [CurvatureGuidance(min_speed_mps=0.0, schedule=fine)], ctx, 1, fine, to_metres))
    assert not curvature_profile(out.double()).violation.item()
    assert (out - plan)[..., :2].norm(dim=-1).max() < 0.1  # metres
    # the physical pass's steps of 0.01 on the same points straighten it by rewriting the stop
    coarse = GuidanceSchedule(num_guided_steps=1, step_size=0.01, inner_iterations=60)
    op = CurvatureGuidance(min_speed_mps=0.0, schedule=coarse)
    rewritten = to_metres(guide(plan / SCALE, [op], ctx, 1, coarse, to_metres))
    assert (rewritten - plan)[..., :2].norm(dim=-1).max() > 0.5
