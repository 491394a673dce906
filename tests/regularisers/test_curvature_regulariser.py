"""AdaptiveCurvatureRegulariser: zero on feasible plans, positive on zig-zags, the spec's value."""

import math

import pytest
import torch

from feax.regularisers import REGULARISERS, AdaptiveCurvatureRegulariser


def arc(radius, speed, n=8, dt=0.5):
    t = torch.arange(1, n + 1, dtype=torch.float64) * dt
    phi = speed * t / radius
    return torch.stack([radius * torch.sin(phi), radius * (1 - torch.cos(phi)), phi], -1)


def test_registered_with_the_paper_weight():
    reg = REGULARISERS.build("AdaptiveCurvatureRegulariser")
    assert reg.weight == 0.01


@pytest.mark.parametrize("plan", ["straight", "gentle_arc", "slow_tight_arc", "stopped"])
def test_zero_on_feasible_plans(plan):
    t = torch.arange(1, 9, dtype=torch.float64) * 0.5
    x0 = {
        "straight": torch.stack([12 * t, 0.5 * t, torch.zeros(8)], -1),
        "gentle_arc": arc(80.0, 15.0),  # 1/80 < 6 / 15^2, a_lat 2.8 m/s^2
        "slow_tight_arc": arc(8.0, 2.0),  # 0.125 < kappa_geo at 2 m/s
        "stopped": torch.zeros(8, 3, dtype=torch.float64),
    }[plan]
    assert AdaptiveCurvatureRegulariser()(x0[None]).item() == 0.0


def zigzag(pattern, speed=3.0):
    t = torch.arange(1, 9, dtype=torch.float64) * 0.5
    return torch.stack([speed * t, torch.tensor(pattern, dtype=torch.float64), torch.zeros(8)], -1)[None]


def test_positive_on_a_zig_zag_and_descends():
    zig = zigzag([0.0, 0.0, 2.0, 2.0, 0.0, 0.0, 2.0, 2.0]).requires_grad_(True)  # period 2 s
    reg = AdaptiveCurvatureRegulariser()
    loss = reg(zig)
    assert loss.item() > 0
    loss.backward()
    assert torch.isfinite(zig.grad).all()
    stepped = (zig - 0.05 * zig.grad / zig.grad.norm()).detach()
    assert reg(stepped).item() < loss.item()


def test_the_binomial_kernel_is_blind_to_a_period_two_zig_zag():
    # [1, 4, 6, 4, 1] / 16 has a zero at the Nyquist frequency (1 - 4 + 6 - 4 + 1 = 0): the
    # authors' estimator cannot see waypoints alternating left / right; smoothing off can
    zig = zigzag([(-1.0) ** i * 1.5 for i in range(8)], speed=8.0)
    assert AdaptiveCurvatureRegulariser()(zig).item() == pytest.approx(0.0, abs=1e-6)
    assert AdaptiveCurvatureRegulariser(smoothing=None)(zig).item() > 0.1


def test_value_on_an_infeasible_arc_matches_the_formula():
    R, v, dt = 20.0, 14.0, 0.5  # kappa 0.05 above a_lat / v^2 = 0.031; a_lat 9.8 > 6
    # the estimator on equally spaced chords of a circle (central angle th) reads, exactly,
    # kappa = 1 / (R cos^2(th / 2)) and speed = chord / dt
    th = v * dt / R
    kappa = 1 / (R * math.cos(th / 2) ** 2)
    speed = 2 * R * math.sin(th / 2) / dt
    excess = (kappa - 6.0 / speed**2) ** 2
    lateral = (speed**2 * kappa - 6.0) ** 2
    reg = AdaptiveCurvatureRegulariser(smoothing=None)
    assert reg(arc(R, v, dt=dt)[None]).item() == pytest.approx((6 / 8) * (excess + lateral), rel=1e-6)
    no_lat = AdaptiveCurvatureRegulariser(smoothing=None, lateral_acceleration_term=False)
    assert no_lat(arc(R, v, dt=dt)[None]).item() == pytest.approx((6 / 8) * excess, rel=1e-6)


def test_batch_mean_and_fp32_under_autocast():
    plans = torch.stack([arc(20.0, 14.0), torch.zeros(8, 3, dtype=torch.float64)]).float()
    reg = AdaptiveCurvatureRegulariser()
    both = reg(plans)
    torch.testing.assert_close(both, reg(plans[:1]) / 2)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = reg(plans.to(torch.bfloat16))
    assert out.dtype == torch.float32 and torch.isfinite(out)
