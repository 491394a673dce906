"""DDIM (Song et al., 2021): deterministic (eta = 0) and stochastic (eta > 0) reverse steps.

With eta > 0 this is FeaXDrive's GRPO policy (`shared/specs/feaxdrive.md` sections 2 and 6):
sigma_t = eta * sqrt((1 - abar_prev) / (1 - abar_t)) * sqrt(1 - abar_t / abar_prev),
mean = sqrt(abar_prev) x0 + sqrt(max(0, 1 - abar_prev - sigma^2)) eps(x0).

The sigma floor and the noise clip of a stochastic step differ between the authors' GRPO
rollouts (floor 0.04, clip +-5) and their evaluation (eta 1, floor 1e-4, clip +-1, section 4):
the constructor holds one setting, and a call may override both (`sigma_min`, `noise_clip`).
"""

from __future__ import annotations

import torch
from torch import Tensor

from feax.diffusion.parameterisation import eps_from_x0
from feax.samplers.base import SAMPLERS, Sampler, SamplerStep, gaussian_log_prob


@SAMPLERS.register
class DDIMSampler(Sampler):
    """DDIM step with optional stochasticity and a Gaussian log-prob of each step.

    Args:
        eta: stochasticity (0: deterministic DDIM; 1: the GRPO policy). Per-call `eta` overrides it.
        sigma_min_sample: floor of sigma when sampling stochastically (eta > 0), so that even the
            final step (whose DDIM sigma is 0) explores. The authors' GRPO rollouts use 0.04,
            their evaluation 1e-4 (normalised units).
        noise_clip: stochastic noise is clipped to +-noise_clip standard deviations (authors:
            5 in GRPO rollouts, 1 at evaluation); None for no clip.
        sigma_min_log_prob: floor of sigma in the log-density (authors: 0.1), which keeps
            log-probs of near-deterministic steps finite.
        log_prob_clamp: (low, high) clamp of per-element log-densities (authors: (-5, 2)); null
            for the exact density.
        log_prob_reduction: "mean" over horizon x dims (authors) or "sum" (exact joint density).
    """

    def __init__(
        self,
        eta: float = 0.0,
        sigma_min_sample: float = 0.04,
        noise_clip: float | None = 5.0,
        sigma_min_log_prob: float = 0.1,
        log_prob_clamp: tuple[float, float] | None = (-5.0, 2.0),
        log_prob_reduction: str = "mean",
    ) -> None:
        super().__init__()
        if eta < 0:
            raise ValueError(f"DDIMSampler eta must be >= 0, got {eta}")
        self.eta = float(eta)
        self.sigma_min_sample = float(sigma_min_sample)
        self.noise_clip = None if noise_clip is None else float(noise_clip)
        self.sigma_min_log_prob = float(sigma_min_log_prob)
        self.log_prob_clamp = None if log_prob_clamp is None else (float(log_prob_clamp[0]), float(log_prob_clamp[1]))
        self.log_prob_reduction = log_prob_reduction

    def sigma(self, abar_t: Tensor, abar_prev: Tensor, eta: float) -> Tensor:
        """DDIM sigma_t(eta) (no floor)."""
        return eta * ((1 - abar_prev) / (1 - abar_t)).sqrt() * (1 - abar_t / abar_prev).clamp(min=0).sqrt()

    def step(
        self,
        x_t,
        x0,
        t,
        t_prev,
        alphas_cumprod,
        generator=None,
        *,
        eta=None,
        prev=None,
        noise=None,
        sigma_min: float | None = None,
        noise_clip: float | None = None,
    ) -> SamplerStep:
        """One DDIM step (see `Sampler.step`).

        Args:
            sigma_min: sigma floor of a stochastic step for this call (None: `sigma_min_sample`).
            noise_clip: noise clip of a stochastic step for this call, in standard deviations
                (None: the sampler's `noise_clip`, which may itself be None for no clip).
        """
        eta = self.eta if eta is None else float(eta)
        floor = self.sigma_min_sample if sigma_min is None else float(sigma_min)
        clip = self.noise_clip if noise_clip is None else float(noise_clip)
        # 1. alpha_bar of both ends; t_prev < 0 is the clean end (alpha_bar = 1)
        abar_t = alphas_cumprod[t].to(x_t.dtype)
        abar_prev = (
            alphas_cumprod[t_prev].to(x_t.dtype) if t_prev >= 0 else torch.ones((), dtype=x_t.dtype, device=x_t.device)
        )
        # 2. eps re-derived from the x0 we were given (guided or not)
        eps = eps_from_x0(x_t, x0, abar_t.expand(x_t.shape[0]))
        # 3. DDIM sigma and mean (Song et al. eq. 12)
        sigma = self.sigma(abar_t, abar_prev, eta)
        mean = abar_prev.sqrt() * x0 + (1 - abar_prev - sigma**2).clamp(min=0).sqrt() * eps
        stochastic = eta > 0
        if stochastic:
            sigma = sigma.clamp(min=floor)
        # 4. sample (or take the stored prev)
        if prev is None:
            if stochastic:
                if noise is None:
                    noise = torch.randn(x_t.shape, generator=generator, device=x_t.device, dtype=x_t.dtype)
                if clip is not None:
                    noise = noise.clamp(-clip, clip)
                prev = mean + sigma * noise
            else:
                prev = mean
        # 5. log-density of prev (floored sigma), for GRPO
        log_prob = None
        if stochastic or prev is not mean:
            log_prob = gaussian_log_prob(
                prev, mean, sigma.clamp(min=self.sigma_min_log_prob), self.log_prob_clamp, self.log_prob_reduction
            )
        return SamplerStep(prev=prev, x0=x0, eps=eps, mean=mean, sigma=sigma, log_prob=log_prob)
