"""Denoiser backbones: (x_t, t, scene tokens, ego status) -> x0_hat or eps_hat."""
from __future__ import annotations

from abc import ABC, abstractmethod

from torch import Tensor, nn

from feax.registry import new_registry


class Denoiser(nn.Module, ABC):
    """Network of the reverse process; its output means x0 or eps by the planner's parameterisation."""

    @abstractmethod
    def forward(self, x_t: Tensor, t: Tensor, tokens: Tensor, ego: Tensor) -> Tensor:
        """Predict.

        Args:
            x_t: (B, H, 3) noisy normalised trajectory.
            t: (B,) int64 diffusion timesteps.
            tokens: (B, S, C) scene tokens.
            ego: (B, E) ego-status features.

        Returns:
            (B, H, 3) x0_hat or eps_hat (normalised space).
        """


DENOISERS = new_registry("denoisers", Denoiser)
