"""DDIM per-call sigma floor and noise clip: the authors' evaluation protocol next to the GRPO policy."""

import numpy as np
import pytest
import torch

from feax.diffusion import NoiseSchedule
from feax.samplers import DDIMSampler


@pytest.fixture
def abar():
    return NoiseSchedule("cosine", 100).alphas_cumprod


def _inputs(seed=0, B=64):
    g = torch.Generator().manual_seed(seed)
    x_t = torch.randn(B, 8, 3, generator=g)
    x0 = torch.rand(B, 8, 3, generator=g) * 2 - 1
    noise = torch.randn(B, 8, 3, generator=g) * 3  # many draws beyond +-1 and some beyond +-5
    return x_t, x0, noise


def np_sigma(abar_t, abar_prev, eta):
    return eta * np.sqrt((1 - abar_prev) / (1 - abar_t)) * np.sqrt(1 - abar_t / abar_prev)


@pytest.mark.parametrize("t, t_prev", [(80, 60), (20, 0), (0, -1)])
def test_authors_evaluation_floor_and_clip_per_call(abar, t, t_prev):
    x_t, x0, noise = _inputs()
    s = DDIMSampler()  # GRPO settings: floor 0.04, clip 5
    out = s.step(x_t, x0, t, t_prev, abar, eta=1.0, noise=noise, sigma_min=1e-4, noise_clip=1.0)
    a_t = float(abar[t])
    a_p = float(abar[t_prev]) if t_prev >= 0 else 1.0
    sigma = max(np_sigma(a_t, a_p, 1.0), 1e-4)
    expected = out.mean.double().numpy() + sigma * np.clip(noise.double().numpy(), -1, 1)
    np.testing.assert_allclose(out.prev.double().numpy(), expected, rtol=1e-5, atol=1e-6)
    if t_prev < 0:
        # the final step: sigma is the floor, so the jitter around x0 is at most 1e-4
        assert (out.prev - x0).abs().max().item() <= 1e-4 + 2e-7  # fp32 rounding of values near 1
        assert (out.prev - x0).abs().max().item() > 0.9e-4  # the clip bites: some noise was beyond 1
    # the call did not change the sampler's own settings
    assert s.sigma_min_sample == 0.04 and s.noise_clip == 5.0


def test_defaults_keep_todays_behaviour(abar):
    x_t, x0, noise = _inputs(1)
    s = DDIMSampler()
    plain = s.step(x_t, x0, 0, -1, abar, eta=1.0, noise=noise)
    explicit = s.step(x_t, x0, 0, -1, abar, eta=1.0, noise=noise, sigma_min=0.04, noise_clip=5.0)
    torch.testing.assert_close(plain.prev, explicit.prev, rtol=0, atol=0)
    np.testing.assert_allclose((plain.prev - x0).numpy(), 0.04 * np.clip(noise.numpy(), -5, 5), rtol=1e-5, atol=1e-6)
    # deterministic DDIM ignores both
    det = s.step(x_t, x0, 20, 0, abar, sigma_min=1e-4, noise_clip=1.0)
    torch.testing.assert_close(det.prev, det.mean, rtol=0, atol=0)
    assert det.log_prob is None


def test_the_constructor_can_hold_the_evaluation_setting(abar):
    x_t, x0, noise = _inputs(2)
    a = DDIMSampler(eta=1.0, sigma_min_sample=1e-4, noise_clip=1.0).step(x_t, x0, 40, 20, abar, noise=noise)
    b = DDIMSampler().step(x_t, x0, 40, 20, abar, eta=1.0, noise=noise, sigma_min=1e-4, noise_clip=1.0)
    torch.testing.assert_close(a.prev, b.prev, rtol=0, atol=0)
