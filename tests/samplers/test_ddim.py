"""DDIM / DDPM steps against an independent plain-numpy implementation of Song et al. / Ho et al."""

import math

import numpy as np
import pytest
import torch
from scipy.stats import norm

from feax.diffusion import NoiseSchedule
from feax.samplers import SAMPLERS, DDIMSampler, DDPMSampler


def np_ddim_step(x_t, x0, abar_t, abar_prev, eta, noise):
    """DDIM eq. 12, float64 numpy; eps from x0."""
    eps = (x_t - np.sqrt(abar_t) * x0) / np.sqrt(1 - abar_t)
    sigma = eta * np.sqrt((1 - abar_prev) / (1 - abar_t)) * np.sqrt(1 - abar_t / abar_prev)
    dir_xt = np.sqrt(max(0.0, 1 - abar_prev - sigma**2)) * eps
    mean = np.sqrt(abar_prev) * x0 + dir_xt
    return mean + sigma * noise, mean, sigma


def np_ddim_loop(x_T, model, ts, abar, eta=0.0, noises=None):
    x = x_T
    for k, t in enumerate(ts):
        tp = ts[k + 1] if k + 1 < len(ts) else -1
        ap = abar[tp] if tp >= 0 else 1.0
        x0 = np.clip(model(x, t), -1, 1)
        x, _, _ = np_ddim_step(x, x0, abar[t], ap, eta, 0.0 if noises is None else noises[k])
    return x


@pytest.fixture
def abar():
    return NoiseSchedule("cosine", 100).alphas_cumprod


def test_deterministic_ddim_loop_matches_numpy(abar):
    rng = np.random.default_rng(0)
    W = rng.normal(size=(24, 24)) * 0.2

    def model_np(x, t):  # a fixed nonlinear "denoiser" of x and t
        return np.tanh((x.reshape(len(x), -1) @ W).reshape(x.shape) * (1 + t / 100))

    ts = [80, 60, 40, 20, 0]
    x_T = rng.normal(size=(5, 8, 3))
    ref = np_ddim_loop(x_T, model_np, ts, abar.double().numpy())
    sampler = DDIMSampler(eta=0.0)
    x = torch.from_numpy(x_T)
    for k, t in enumerate(ts):
        tp = ts[k + 1] if k + 1 < len(ts) else -1
        x0 = torch.from_numpy(model_np(x.numpy(), t)).clamp(-1, 1)
        step = sampler.step(x, x0, t, tp, abar.double())
        assert step.log_prob is None  # deterministic, nothing to score
        x = step.prev
    np.testing.assert_allclose(x.numpy(), ref, rtol=1e-9, atol=1e-10)
    # the final step lands exactly on the clean estimate
    torch.testing.assert_close(x, step.x0)


@pytest.mark.parametrize("t,tp", [(80, 60), (40, 20), (20, 0)])
def test_stochastic_ddim_step_matches_numpy_and_scipy(abar, t, tp):
    rng = np.random.default_rng(1)
    x_t, x0, noise = rng.normal(size=(3, 4, 8, 3))
    x0 = np.clip(x0, -1, 1)
    a = abar.double().numpy()
    prev_ref, mean_ref, sigma_ref = np_ddim_step(x_t, x0, a[t], a[tp], 1.0, noise)
    # exact density: no floors, no clamp, summed
    s = DDIMSampler(
        eta=1.0,
        sigma_min_sample=0.0,
        noise_clip=None,
        sigma_min_log_prob=0.0,
        log_prob_clamp=None,
        log_prob_reduction="sum",
    )
    step = s.step(torch.from_numpy(x_t), torch.from_numpy(x0), t, tp, abar.double(), noise=torch.from_numpy(noise))
    np.testing.assert_allclose(step.prev.numpy(), prev_ref, rtol=1e-9)
    np.testing.assert_allclose(step.mean.numpy(), mean_ref, rtol=1e-9)
    assert float(step.sigma) == pytest.approx(sigma_ref, rel=1e-9)
    lp_ref = norm.logpdf(prev_ref, mean_ref, sigma_ref).reshape(4, -1).sum(1)
    np.testing.assert_allclose(step.log_prob.numpy(), lp_ref, rtol=1e-9)
    # scoring a given prev gives the same density as sampling it
    again = s.step(torch.from_numpy(x_t), torch.from_numpy(x0), t, tp, abar.double(), prev=torch.from_numpy(prev_ref))
    np.testing.assert_allclose(again.log_prob.numpy(), lp_ref, rtol=1e-9)


def test_grpo_floors_and_clamps(abar):
    """The authors' policy: sigma >= 0.04 when sampling, >= 0.1 in the density, per-element clamp, mean."""
    s = DDIMSampler(eta=1.0)
    x = torch.zeros(2, 8, 3, dtype=torch.float64)
    x0 = torch.full_like(x, 0.3)
    big = torch.full_like(x, 100.0)
    step = s.step(x, x0, 0, -1, abar.double(), noise=big)  # final step: DDIM sigma is 0
    assert float(step.sigma) == pytest.approx(0.04)
    # noise clipped to 5 sigma
    torch.testing.assert_close(step.prev, step.mean + 0.04 * 5.0)
    # each element: logN(5*0.04; 0, 0.1) = -0.5*(2)^2 - log(0.1) - 0.5 log(2 pi), inside [-5, 2]
    want = -0.5 * 4.0 - math.log(0.1) - 0.5 * math.log(2 * math.pi)
    torch.testing.assert_close(step.log_prob, torch.full((2,), want, dtype=torch.float64))
    far = s.step(x, x0, 0, -1, abar.double(), prev=step.mean + 10.0)
    torch.testing.assert_close(far.log_prob, torch.full((2,), -5.0, dtype=torch.float64))


def test_generator_reproducibility(abar):
    s = DDIMSampler(eta=1.0)
    x, x0 = torch.randn(3, 8, 3), torch.rand(3, 8, 3)
    a = s.step(x, x0, 60, 40, abar, torch.Generator().manual_seed(7)).prev
    b = s.step(x, x0, 60, 40, abar, torch.Generator().manual_seed(7)).prev
    c = s.step(x, x0, 60, 40, abar, torch.Generator().manual_seed(8)).prev
    assert torch.equal(a, b) and not torch.equal(a, c)


def np_ddpm_posterior(x_t, x0, abar_t, abar_prev):
    alpha = abar_t / abar_prev
    beta = 1 - alpha
    mean = (np.sqrt(abar_prev) * beta * x0 + np.sqrt(alpha) * (1 - abar_prev) * x_t) / (1 - abar_t)
    var = (1 - abar_prev) / (1 - abar_t) * beta
    return mean, var


def test_ddpm_posterior_matches_numpy(abar):
    rng = np.random.default_rng(2)
    x_t, x0, noise = rng.normal(size=(3, 2, 8, 3))
    a = abar.double().numpy()
    mean, var = np_ddpm_posterior(x_t, x0, a[50], a[49])
    step = DDPMSampler().step(
        torch.from_numpy(x_t), torch.from_numpy(x0), 50, 49, abar.double(), noise=torch.from_numpy(noise)
    )
    np.testing.assert_allclose(step.mean.numpy(), mean, rtol=1e-9)
    np.testing.assert_allclose(step.prev.numpy(), mean + np.sqrt(var) * noise, rtol=1e-9)
    np.testing.assert_allclose(
        step.log_prob.numpy(), norm.logpdf(step.prev.numpy(), mean, np.sqrt(var)).reshape(2, -1).sum(1), rtol=1e-9
    )


def test_ddim_eta_one_is_ddpm_posterior(abar):
    """A known identity: DDIM with eta = 1 has the DDPM posterior's mean and variance."""
    x_t, x0 = torch.randn(2, 8, 3, dtype=torch.float64), torch.randn(2, 8, 3, dtype=torch.float64)
    for t, tp in ((99, 80), (60, 40), (20, 0)):
        d = DDIMSampler(eta=1.0, sigma_min_sample=0.0).step(x_t, x0, t, tp, abar.double(), noise=torch.zeros_like(x_t))
        p = DDPMSampler().step(x_t, x0, t, tp, abar.double(), noise=torch.zeros_like(x_t))
        torch.testing.assert_close(d.mean, p.mean)
        torch.testing.assert_close(d.sigma, p.sigma)


def test_registered():
    assert {"DDIMSampler", "DDPMSampler"} <= set(SAMPLERS.list())
    with pytest.raises(ValueError, match="eta"):
        DDIMSampler(eta=-1)
