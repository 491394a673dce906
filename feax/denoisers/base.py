"""Denoiser backbones: (x_t, t, scene tokens, ego status) -> x0_hat or eps_hat."""

from __future__ import annotations

from abc import ABC, abstractmethod

from torch import Tensor, nn

from feax.registry import new_registry


class Denoiser(nn.Module, ABC):
    """Network of the reverse process; its output means x0 or eps by the planner's parameterisation.

    Subclasses set ``self.token_dim`` (width C of the scene tokens they accept) and
    ``self.ego_dim`` (width E of the ego vector) in ``__init__``; the planner projects every
    encoder's tokens to ``token_dim``.
    """

    token_dim: int
    ego_dim: int

    @abstractmethod
    def forward(self, x_t: Tensor, t: Tensor, tokens: Tensor, ego: Tensor, token_mask: Tensor | None = None) -> Tensor:
        """Predict.

        Args:
            x_t: (B, H, 3) noisy normalised trajectory.
            t: (B,) int64 diffusion timesteps.
            tokens: (B, S, C) scene tokens.
            ego: (B, E) ego-status features.
            token_mask: (B, S) bool, True for real tokens; None means all are real.

        Returns:
            (B, H, 3) x0_hat or eps_hat (normalised space).
        """


DENOISERS = new_registry("denoisers", Denoiser)
