import math

import numpy as np
import pytest
import torch

from feax.diffusion import NoiseSchedule, cosine_betas, eps_from_x0, linear_betas, split_prediction, x0_from_eps


def numpy_cosine_abar(T, s=0.008, max_beta=0.999):
    # Nichol & Dhariwal eq. 17 written out independently
    f = lambda t: math.cos((t / T + s) / (1 + s) * math.pi / 2) ** 2  # noqa: E731
    betas = np.array([min(1 - f(t + 1) / f(t), max_beta) for t in range(T)])
    return betas, np.cumprod(1 - betas)


def test_cosine_schedule_matches_closed_form():
    betas, abar = numpy_cosine_abar(100)
    np.testing.assert_allclose(cosine_betas(100).numpy(), betas, rtol=1e-10)
    sched = NoiseSchedule("cosine", 100)
    np.testing.assert_allclose(sched.alphas_cumprod.numpy(), abar, rtol=1e-6)
    # abar is strictly decreasing towards ~0 at T
    assert (sched.alphas_cumprod[1:] < sched.alphas_cumprod[:-1]).all()
    assert sched.alphas_cumprod[-1] < 1e-3 and sched.alphas_cumprod[0] > 0.999


def test_cosine_betas_are_clipped():
    # with few steps the last beta would be 1 without the clip
    b = cosine_betas(10, max_beta=0.5)
    assert b.max() <= 0.5 + 1e-12


def test_linear_schedule():
    b = linear_betas(5, 0.1, 0.5).numpy()
    np.testing.assert_allclose(b, [0.1, 0.2, 0.3, 0.4, 0.5])
    s = NoiseSchedule("linear", 5, beta_start=0.1, beta_end=0.5)
    np.testing.assert_allclose(s.alphas_cumprod.numpy(), np.cumprod(1 - b), rtol=1e-6)


def test_unknown_schedule_is_an_error():
    with pytest.raises(ValueError, match="unknown noise schedule"):
        NoiseSchedule("sigmoid")


def test_abar_of_negative_t_is_one_and_add_noise():
    s = NoiseSchedule()
    assert s.abar(torch.tensor([-1])).item() == 1.0
    x0, eps = torch.randn(4, 8, 3), torch.randn(4, 8, 3)
    t = torch.tensor([0, 10, 50, 99])
    xt = s.add_noise(x0, eps, t)
    a = s.alphas_cumprod[t].view(-1, 1, 1)
    torch.testing.assert_close(xt, a.sqrt() * x0 + (1 - a).sqrt() * eps)


def test_parameterisation_round_trip():
    s = NoiseSchedule()
    x0, eps = torch.randn(6, 8, 3, dtype=torch.float64), torch.randn(6, 8, 3, dtype=torch.float64)
    t = torch.tensor([0, 5, 20, 40, 80, 99])
    abar = s.alphas_cumprod[t].double()
    xt = s.add_noise(x0, eps, t).double()
    torch.testing.assert_close(x0_from_eps(xt, eps, abar), x0)
    torch.testing.assert_close(eps_from_x0(xt, x0, abar), eps)
    # both heads expose the same pair when fed the true quantity
    for param, out in (("x0", x0), ("eps", eps)):
        got_x0, got_eps = split_prediction(out, xt, abar, param)
        torch.testing.assert_close(got_x0, x0)
        torch.testing.assert_close(got_eps, eps)
    with pytest.raises(ValueError, match="parameterisation"):
        split_prediction(x0, xt, abar, "v")
