"""Samplers: one reverse step of the diffusion process. The planner owns the loop."""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from feax.registry import new_registry


@dataclass
class SamplerStep:
    """Result of one reverse step.

    Attributes:
        prev: (B, H, 3) x_{t_prev}.
        x0: (B, H, 3) the x0 estimate the step used.
        log_prob: (B,) log-density of `prev` under the step's Gaussian, or None when the
            step is deterministic.
    """

    prev: Tensor
    x0: Tensor
    log_prob: Tensor | None = None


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
    ) -> SamplerStep:
        """Move x_t to x_{t_prev} given the (possibly guided) clean estimate x0.

        Args:
            x_t: (B, H, 3) current state.
            x0: (B, H, 3) clean estimate; eps is re-derived from it.
            t, t_prev: current and next timestep (t_prev < 0 means the final step to x0).
            alphas_cumprod: (T_train,) cumulative product of the schedule.
            generator: noise source for stochastic steps.
        """


SAMPLERS = new_registry("samplers", Sampler)
