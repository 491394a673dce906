"""The curvature estimator against analytic curves and a plain-numpy reference of the spec."""

import math

import numpy as np
import pytest
import torch

from feax.geometry.curvature import (
    A_LAT_MAX,
    KAPPA_GEO,
    adaptive_bound,
    curvature_loss,
    curvature_profile,
    smooth_positions,
)


def circle(radius, speed, n=8, dt=0.5, phase=0.0, left=True, t0=1):
    """Points at t = t0*dt .. on a circle through the origin, heading `phase` at the origin."""
    t = (np.arange(n) + t0) * dt
    phi = speed * t / radius
    sign = 1.0 if left else -1.0
    local = np.stack([radius * np.sin(phi), sign * radius * (1 - np.cos(phi))], -1)
    c, s = math.cos(phase), math.sin(phase)
    return torch.tensor(local @ np.array([[c, s], [-s, c]]), dtype=torch.float64)


@pytest.mark.parametrize("speed", [1.0, 3.0, 6.0, 10.0])
@pytest.mark.parametrize("left", [True, False])
def test_circle_unsmoothed_within_1pct_at_every_interior_point(speed, left):
    R = 40.0
    p = curvature_profile(circle(R, speed, phase=0.7, left=left), smoothing=None)
    k = p.kappa.numpy()
    assert k[0] == 0 and k[-1] == 0
    expected = (1.0 if left else -1.0) / R
    np.testing.assert_allclose(k[1:-1], expected, rtol=0.01)
    np.testing.assert_allclose(p.speed[1:-1].numpy(), speed, rtol=0.01)


@pytest.mark.parametrize("speed", [1.0, 5.0, 10.0])
def test_circle_smoothed_within_2pct_at_the_two_middle_points(speed):
    R = 40.0
    k = curvature_profile(circle(R, speed)).kappa.numpy()
    np.testing.assert_allclose(k[3:5], 1.0 / R, rtol=0.02)
    # replicate padding pulls the points near the ends towards a straight line
    assert abs(k[1]) < abs(k[3])


@pytest.mark.parametrize("speed", [0.5, 8.0, 25.0])
@pytest.mark.parametrize("heading", [0.0, 1.1, -2.5])
def test_straight_line_has_zero_curvature_and_its_speed(speed, heading):
    t = torch.arange(1, 9, dtype=torch.float32) * 0.5
    xy = torch.stack([speed * t * math.cos(heading), speed * t * math.sin(heading)], -1) + torch.tensor([3.0, -2.0])
    p = curvature_profile(xy)
    assert p.kappa.abs().max() < 1e-4
    np.testing.assert_allclose(p.speed[3:5].numpy(), speed, rtol=1e-4)
    assert not p.violation


def test_stationary_trajectory_is_finite_and_feasible():
    xy = torch.zeros(8, 2, requires_grad=True)
    p = curvature_profile(xy)
    assert torch.isfinite(p.kappa).all() and torch.isfinite(p.speed).all()
    assert not p.violation
    assert (p.bound == KAPPA_GEO).all()
    curvature_loss(p).backward()
    assert torch.isfinite(xy.grad).all()


def test_bound_switches_from_geometric_to_dynamic_at_the_critical_speed():
    v_star = math.sqrt(A_LAT_MAX / KAPPA_GEO)
    v = torch.tensor([0.0, 0.5 * v_star, 0.999 * v_star, v_star, 1.001 * v_star, 2 * v_star], dtype=torch.float64)
    b = adaptive_bound(v)
    np.testing.assert_allclose(b[:4].numpy(), KAPPA_GEO, rtol=1e-6)
    assert b[4] < KAPPA_GEO
    np.testing.assert_allclose(b[4:].numpy(), (A_LAT_MAX / v[4:] ** 2).numpy(), rtol=1e-6)


def test_violation_follows_the_speed_adaptive_bound():
    # R = 20 m: |kappa| = 0.05 is below kappa_geo but above a_lat / v^2 once v > sqrt(6 * 20) = 11 m/s
    slow = curvature_profile(circle(20.0, 8.0), smoothing=None)
    fast = curvature_profile(circle(20.0, 14.0), smoothing=None)
    assert not slow.violation and fast.violation
    tight = curvature_profile(circle(5.0, 1.0), smoothing=None)  # 0.2 1/m > kappa_geo at walking speed
    assert tight.violation


@pytest.mark.parametrize(
    "xy",
    [
        torch.zeros(8, 2),
        torch.tensor([[0, 0], [0, 0], [1, 0], [1, 0], [1, 0], [2, 1], [2, 1], [3, 1]], dtype=torch.float32),
        torch.tensor([[1, 1]] * 4 + [[1.0 + 1e-7, 1]] * 4, dtype=torch.float32),
    ],
    ids=["all-coincident", "pairs-coincident", "sub-epsilon"],
)
def test_gradients_are_finite_for_degenerate_input(xy):
    xy = xy.clone().requires_grad_(True)
    p = curvature_profile(xy, include_current_pose=True)
    (curvature_loss(p) + p.kappa.sum() + p.speed.sum()).backward()
    assert torch.isfinite(p.kappa).all()
    assert torch.isfinite(xy.grad).all()


def test_batched_over_leading_dims_matches_single_calls():
    g = torch.Generator().manual_seed(0)
    xy = torch.cumsum(torch.rand(2, 3, 8, 2, generator=g) * 3, -2)
    batched = curvature_profile(xy)
    for i in range(2):
        for j in range(3):
            single = curvature_profile(xy[i, j])
            torch.testing.assert_close(batched.kappa[i, j], single.kappa)
            assert batched.violation[i, j] == single.violation


def test_accepts_poses_with_heading_and_runs_in_fp64_under_autocast():
    xy = circle(30.0, 5.0).float()
    poses = torch.cat([xy, torch.zeros(8, 1)], -1).to(torch.bfloat16)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        p = curvature_profile(poses)
        p32 = curvature_profile(poses, dtype="float32")
    assert p.kappa.dtype == torch.float64 and p32.kappa.dtype == torch.float32
    np.testing.assert_allclose(p.kappa[3:5].numpy(), 1 / 30.0, rtol=0.05)  # bf16 input rounding


def test_10hz_simulated_states():
    R, v = 25.0, 4.0
    xy = circle(R, v, n=41, dt=0.1, t0=0)
    p = curvature_profile(xy, dt=0.1, smoothing=None)
    assert p.kappa.shape == (41,)
    np.testing.assert_allclose(p.kappa[1:-1].numpy(), 1 / R, rtol=0.01)
    np.testing.assert_allclose(p.speed[1:-1].numpy(), v, rtol=0.01)


def test_include_current_pose_adds_the_origin_as_first_point():
    xy = circle(20.0, 5.0)  # starts at t = 0.5 s on a circle through the origin
    off = curvature_profile(xy, smoothing=None)
    on = curvature_profile(xy, smoothing=None, include_current_pose=True)
    assert on.kappa.shape == (8,)
    assert off.kappa[0] == 0
    np.testing.assert_allclose(on.kappa[0].item(), 1 / 20.0, rtol=0.01)  # now an interior point
    np.testing.assert_allclose(on.kappa[1:-1].numpy(), off.kappa[1:-1].numpy(), rtol=1e-6)


def test_smoothing_kernel_replicate_padding():
    xy = torch.tensor([[0.0, 0.0], [1.0, 0.0], [2.0, 4.0]])
    out = smooth_positions(xy, (1.0, 2.0, 1.0))
    # replicate padding: first point sees [p0, p0, p1]
    torch.testing.assert_close(out, torch.tensor([[0.25, 0.0], [1.0, 1.0], [1.75, 3.0]]))
    torch.testing.assert_close(smooth_positions(xy, None), xy)
    with pytest.raises(ValueError, match="odd"):
        smooth_positions(xy, (1.0, 1.0))


def _numpy_reference(xy, dt=0.5, kernel=(1, 4, 6, 4, 1), eps=1e-6, kgeo=0.166, alat=6.0, eps_v=1e-6):
    """The spec's steps, written as plain loops."""
    xy = np.asarray(xy, np.float64)
    H = len(xy)
    k = np.asarray(kernel, np.float64) / np.sum(kernel)
    r = len(k) // 2
    sm = np.zeros_like(xy)
    for i in range(H):
        for j, w in enumerate(k):
            sm[i] += w * xy[min(max(i + j - r, 0), H - 1)]
    dl = [max(np.linalg.norm(sm[i + 1] - sm[i]), eps) for i in range(H - 1)]
    kappa, speed = np.zeros(H), np.zeros(H)
    for i in range(1, H - 1):
        h1, h2 = dl[i - 1], dl[i]
        der1 = (h1**2 * sm[i + 1] - h2**2 * sm[i - 1] + (h2**2 - h1**2) * sm[i]) / (h1 * h2 * (h1 + h2))
        der2 = 2 * (h1 * sm[i + 1] - (h1 + h2) * sm[i] + h2 * sm[i - 1]) / (h1 * h2 * (h1 + h2))
        kappa[i] = (der1[0] * der2[1] - der1[1] * der2[0]) / max(der1 @ der1, eps) ** 1.5
        speed[i] = 0.5 * (h1 + h2) / dt
    bound = np.minimum(kgeo, alat / (speed**2 + eps_v))
    return kappa, speed, bound


def test_matches_a_plain_numpy_reference_on_random_trajectories():
    rng = np.random.default_rng(3)
    for _ in range(20):
        steps = rng.normal([4.0, 0.0], [2.0, 1.5], size=(8, 2))
        xy = np.cumsum(steps, 0)
        k_ref, v_ref, b_ref = _numpy_reference(xy)
        p = curvature_profile(torch.tensor(xy))
        np.testing.assert_allclose(p.kappa.numpy(), k_ref, rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(p.speed.numpy(), v_ref, rtol=1e-5)
        np.testing.assert_allclose(p.bound.numpy(), b_ref, rtol=1e-5)
        assert bool(p.violation) == bool((np.abs(k_ref) > b_ref).any())


def test_rigid_motions_keep_curvature_and_a_mirror_flips_its_sign():
    rng = np.random.default_rng(7)
    for _ in range(10):
        xy = torch.tensor(np.cumsum(rng.normal([3.0, 0.0], [1.0, 1.0], size=(8, 2)), 0))
        ang, shift = rng.uniform(-math.pi, math.pi), torch.tensor(rng.normal(0, 20, 2))
        rot = torch.tensor([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]], dtype=torch.float64)
        base = curvature_profile(xy)
        moved = curvature_profile(xy @ rot.T + shift)
        mirrored = curvature_profile(xy * torch.tensor([1.0, -1.0], dtype=torch.float64))
        torch.testing.assert_close(moved.kappa, base.kappa, rtol=1e-6, atol=1e-9)
        torch.testing.assert_close(moved.speed, base.speed, rtol=1e-6, atol=1e-9)
        torch.testing.assert_close(mirrored.kappa, -base.kappa, rtol=1e-6, atol=1e-9)
