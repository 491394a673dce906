"""Samplers: one reverse step of the diffusion process. The planner owns the loop.

A step is a Gaussian transition x_{t_prev} ~ N(mean(x_t, x0, t), sigma^2 I) (sigma = 0 for a
deterministic step). Given a stored `prev` a step scores it instead of sampling, which is how
GRPO re-evaluates a stored chain under the current weights.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from feax.registry import new_registry


@dataclass
class SamplerStep:
    """Result of one reverse step.

    Attributes:
        prev: (B, H, 3) x_{t_prev} (the given `prev` when one was passed in).
        x0: (B, H, 3) the x0 estimate the step used.
        eps: (B, H, 3) the noise estimate re-derived from `x0`.
        mean: (B, H, 3) mean of the transition.
        sigma: () or (B, 1, 1) standard deviation the sample was drawn with (0: deterministic).
        log_prob: (B,) log-density of `prev` under the step's Gaussian, or None when the
            step is deterministic and no `prev` was given.
    """

    prev: Tensor
    x0: Tensor
    eps: Tensor
    mean: Tensor
    sigma: Tensor
    log_prob: Tensor | None = None


def gaussian_log_prob(
    value: Tensor,
    mean: Tensor,
    sigma: Tensor,
    clamp: tuple[float, float] | None = None,
    reduction: str = "mean",
) -> Tensor:
    """Per-row log N(value; mean, sigma^2 I), reduced over every non-batch dimension.

    Args:
        value, mean: (B, H, D).
        sigma: broadcastable to (B, H, D), > 0.
        clamp: optional (low, high) clamp of the per-element log-densities (GRPO stability).
        reduction: "mean" (the authors' per-element average) or "sum" (the exact joint density).

    Returns:
        (B,) log-probabilities.
    """
    sigma = torch.as_tensor(sigma, dtype=value.dtype, device=value.device)
    lp = -((value - mean) ** 2) / (2 * sigma**2) - sigma.log() - 0.5 * math.log(2 * math.pi)
    if clamp is not None:
        lp = lp.clamp(clamp[0], clamp[1])
    lp = lp.flatten(1)
    if reduction == "mean":
        return lp.mean(1)
    if reduction == "sum":
        return lp.sum(1)
    raise ValueError(f"unknown log-prob reduction {reduction!r}; choose 'mean' or 'sum'")


class Sampler(nn.Module, ABC):
    """One algorithm of reverse steps (DDIM, DDPM, ...)."""

    @abstractmethod
    def step(
        self,
        x_t: Tensor,
        x0: Tensor,
        t: int,
        t_prev: int,
        alphas_cumprod: Tensor,
        generator: torch.Generator | None = None,
        *,
        eta: float | None = None,
        prev: Tensor | None = None,
        noise: Tensor | None = None,
    ) -> SamplerStep:
        """Move x_t to x_{t_prev} given the (possibly guided, clamped) clean estimate x0.

        Args:
            x_t: (B, H, 3) current state (normalised).
            x0: (B, H, 3) clean estimate; eps is re-derived from it, so a guided x0 moves the chain.
            t, t_prev: current and next timestep (t_prev < 0 means the final step to the clean end,
                alpha_bar = 1).
            alphas_cumprod: (T_train,) cumulative product of the schedule.
            generator: noise source for stochastic steps.
            eta: stochasticity override for this call (samplers that have one).
            prev: (B, H, 3) a stored x_{t_prev} to score instead of sampling one.
            noise: (B, H, 3) explicit standard normal noise to use instead of drawing it.
        """


SAMPLERS = new_registry("samplers", Sampler)
