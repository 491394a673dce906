"""The robust options of AdaptiveCurvatureRegulariser (speed mask, excess cap)."""

import torch

from feax.regularisers.curvature import AdaptiveCurvatureRegulariser


def _jitter_at_standstill():
    # millimetre steps in alternating directions: the paper form sees huge curvature
    x = torch.tensor([0.0, 0.003, 0.004, 0.008, 0.009, 0.013, 0.014, 0.018])
    y = torch.tensor([0.0, 0.002, -0.002, 0.002, -0.002, 0.002, -0.002, 0.002])
    return torch.stack([x, y, torch.zeros(8)], -1)[None]


def _tight_turn(v=8.0, radius=10.0):
    s = v * 0.5 * torch.arange(1, 9, dtype=torch.float32)
    a = s / radius
    return torch.stack([radius * torch.sin(a), radius * (1 - torch.cos(a)), a], -1)[None]


def test_defaults_are_the_paper_form_and_explode_at_standstill():
    paper = AdaptiveCurvatureRegulariser()
    assert paper(_jitter_at_standstill()) > 1e3


def test_speed_mask_ignores_standstill_but_keeps_real_violations():
    masked = AdaptiveCurvatureRegulariser(min_speed_mps=1.0)
    assert masked(_jitter_at_standstill()).item() == 0.0
    paper = AdaptiveCurvatureRegulariser()
    turn = _tight_turn()  # 1/10 m at 8 m/s: above the bound 6/64 = 0.094 1/m
    assert paper(turn) > 0
    torch.testing.assert_close(masked(turn), paper(turn))


def test_excess_cap_bounds_loss_and_gradient():
    capped = AdaptiveCurvatureRegulariser(max_excess=1.0)
    x0 = _jitter_at_standstill().requires_grad_(True)
    loss = capped(x0)
    assert 0 < loss.item() <= 2.0  # each squared term is at most 1
    (g,) = torch.autograd.grad(loss, x0)
    assert torch.isfinite(g).all()
