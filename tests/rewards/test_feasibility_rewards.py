"""CurvatureFeasibilityReward and DrivableAreaReward on hand-built trajectories with known answers."""

from __future__ import annotations

import pytest
import torch

from feax.data.scene import collate_scenes
from feax.geometry.curvature import curvature_profile
from feax.rewards import REWARDS, CurvatureFeasibilityReward, DrivableAreaReward
from feax.testing import straight_road_scene


def _straight(speed: float, y: float = 0.0) -> torch.Tensor:
    t = torch.arange(1, 9, dtype=torch.float32) * 0.5
    return torch.stack([speed * t, torch.full_like(t, y), torch.zeros_like(t)], -1)


def _arc(radius: float, step_m: float) -> torch.Tensor:
    """Left turn on a circle of `radius` through the origin, `step_m` of arc per 0.5 s."""
    s = torch.arange(1, 9, dtype=torch.float32) * step_m
    phi = s / radius
    return torch.stack([radius * torch.sin(phi), radius * (1 - torch.cos(phi)), phi], -1)


def test_registered():
    assert "CurvatureFeasibilityReward" in REWARDS and "DrivableAreaReward" in REWARDS


def test_curvature_reward_binary_straight_vs_tight_turn():
    traj = torch.stack([_straight(10.0), _arc(3.0, 1.0), _arc(60.0, 5.0)]).unsqueeze(0)  # (1, 3, 8, 3)
    batch = collate_scenes([straight_road_scene()])
    r = CurvatureFeasibilityReward()(traj, batch)
    # straight: kappa 0; R = 3 m at 2 m/s: |kappa| ~ 1/3 > 0.166; R = 60 m at 10 m/s:
    # 1/60 = 0.0167 < 6 / 100 = 0.06 (the lateral-acceleration bound)
    assert r.tolist() == [[1.0, 0.0, 1.0]]


def test_curvature_reward_lateral_acceleration_bound_binds_at_speed():
    # R = 20 m: geometrically fine (0.05 < 0.166) but at 12 m/s a_lat = 144 / 20 = 7.2 > 6 m/s^2
    traj = torch.stack([_arc(20.0, 6.0), _arc(20.0, 2.0)]).unsqueeze(0)
    r = CurvatureFeasibilityReward()(traj, collate_scenes([straight_road_scene()]))
    assert r.tolist() == [[0.0, 1.0]]


def test_curvature_reward_graded():
    traj = torch.stack([_straight(8.0), _arc(4.5, 1.0), _arc(3.0, 1.0), _arc(1.5, 1.0)]).unsqueeze(0)
    rew = CurvatureFeasibilityReward(mode="graded", tolerance=1.0)
    r = rew(traj, collate_scenes([straight_road_scene()]))[0]
    prof = curvature_profile(traj[0, :, :, :2])
    ratio = (prof.kappa.abs() / prof.bound).amax(-1)
    expect = torch.where(prof.violation, (2.0 - ratio).clamp(0, 1), torch.ones_like(ratio))
    assert r.dtype == traj.dtype  # the estimator runs in float64; the reward keeps the plans' dtype
    torch.testing.assert_close(r, expect.to(r.dtype))
    assert r[0] == 1.0 and 1.0 > r[1] > r[2] >= r[3] >= 0.0
    assert rew.diagnostics["violation"][0].tolist() == [0.0, 1.0, 1.0, 1.0]


def test_curvature_reward_bad_mode():
    with pytest.raises(ValueError, match="binary"):
        CurvatureFeasibilityReward(mode="soft")


def test_drivable_area_reward():
    # road: y in [-1.75, 5.25]; Pacifica half width 1.1485 m
    batch = collate_scenes([straight_road_scene()])
    traj = torch.stack([_straight(10.0, 0.0), _straight(10.0, -1.5), _straight(10.0, 3.5)]).unsqueeze(0)
    assert DrivableAreaReward()(traj, batch).tolist() == [[1.0, 0.0, 1.0]]
    # at y = -1.5 both right-hand corners (RL, RR) of every pose are off the road
    frac = DrivableAreaReward(mode="fraction")(traj, batch)
    assert frac.tolist() == [[1.0, 0.5, 1.0]]


def test_drivable_area_reward_ignores_lanes_and_padding():
    # a LANE polygon alone is not drivable area: move the ego where only lane polygons could be
    scene = straight_road_scene(num_lanes=1)
    batch = collate_scenes([scene, straight_road_scene(num_lanes=3)])
    traj = torch.stack([_straight(10.0, 3.5), _straight(10.0, 3.5)]).unsqueeze(1)  # (2, 1, 8, 3)
    r = DrivableAreaReward()(traj, batch)
    assert r.tolist() == [[0.0], [1.0]]


def test_curvature_reward_min_speed_skips_slow_points():
    # R = 3 m at 2 m/s violates; R = 3 m at 4 m/s violates too (bound 0.166 < 1/3)
    traj = torch.stack([_arc(3.0, 1.0), _arc(3.0, 2.0)]).unsqueeze(0)
    batch = collate_scenes([straight_road_scene()])
    assert CurvatureFeasibilityReward()(traj, batch).tolist() == [[0.0, 0.0]]
    # checking only points at >= 3 m/s: the 2 m/s arc is no longer judged, the 4 m/s one still is
    assert CurvatureFeasibilityReward(min_speed_mps=3.0)(traj, batch).tolist() == [[1.0, 0.0]]
