"""DDPM ancestral sampling (Ho et al., 2020) between arbitrary timesteps t > t_prev.

The step draws from the forward-process posterior q(x_{t_prev} | x_t, x0), whose exact Gaussian
log-density it reports.
"""

from __future__ import annotations

import torch

from feax.diffusion.parameterisation import eps_from_x0
from feax.samplers.base import SAMPLERS, Sampler, SamplerStep, gaussian_log_prob


@SAMPLERS.register
class DDPMSampler(Sampler):
    """Ancestral step x_{t_prev} ~ q(x_{t_prev} | x_t, x0).

    Args:
        sigma_min_log_prob: floor of sigma in the log-density (the final step has sigma 0).
        log_prob_reduction: "sum" (exact joint density, default) or "mean" over horizon x dims.
    """

    def __init__(self, sigma_min_log_prob: float = 1e-4, log_prob_reduction: str = "sum") -> None:
        super().__init__()
        self.sigma_min_log_prob = float(sigma_min_log_prob)
        self.log_prob_reduction = log_prob_reduction

    def step(
        self, x_t, x0, t, t_prev, alphas_cumprod, generator=None, *, eta=None, prev=None, noise=None
    ) -> SamplerStep:
        abar_t = alphas_cumprod[t].to(x_t.dtype)
        abar_prev = (
            alphas_cumprod[t_prev].to(x_t.dtype) if t_prev >= 0 else torch.ones((), dtype=x_t.dtype, device=x_t.device)
        )
        # the effective one-jump beta between t_prev and t
        alpha = abar_t / abar_prev
        beta = 1 - alpha
        # posterior mean and variance (Ho et al. eqs. 6-7)
        coef_x0 = abar_prev.sqrt() * beta / (1 - abar_t)
        coef_xt = alpha.sqrt() * (1 - abar_prev) / (1 - abar_t)
        mean = coef_x0 * x0 + coef_xt * x_t
        sigma = ((1 - abar_prev) / (1 - abar_t) * beta).clamp(min=0).sqrt()
        eps = eps_from_x0(x_t, x0, abar_t.expand(x_t.shape[0]))
        scored = prev is not None
        if prev is None:
            if noise is None:
                noise = torch.randn(x_t.shape, generator=generator, device=x_t.device, dtype=x_t.dtype)
            prev = mean + sigma * noise
        log_prob = None
        if scored or float(sigma) > 0:
            log_prob = gaussian_log_prob(
                prev, mean, sigma.clamp(min=self.sigma_min_log_prob), None, self.log_prob_reduction
            )
        return SamplerStep(prev=prev, x0=x0, eps=eps, mean=mean, sigma=sigma, log_prob=log_prob)
