"""Noise schedules of the forward process: beta_t and the cumulative alpha_bar_t.

FeaXDrive (`shared/specs/feaxdrive.md` section 2) uses the cosine schedule of Nichol & Dhariwal
(2021) with s = 0.008, betas clipped at 0.999 and T_train = 100; the linear schedule of Ho et
al. (2020) is offered for ablations.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from torch import Tensor, nn

ScheduleName = Literal["cosine", "linear"]


def cosine_betas(num_timesteps: int, s: float = 0.008, max_beta: float = 0.999) -> Tensor:
    """Betas of the cosine schedule, float64.

    alpha_bar(u) = cos(((u + s) / (1 + s)) * pi / 2)^2 for u = t / T, and
    beta_t = min(1 - alpha_bar((t + 1) / T) / alpha_bar(t / T), max_beta).

    Returns:
        (T,) betas for t = 0 .. T - 1.
    """
    if num_timesteps < 1:
        raise ValueError(f"num_timesteps must be >= 1, got {num_timesteps}")
    u = torch.arange(num_timesteps + 1, dtype=torch.float64) / num_timesteps
    abar = torch.cos((u + s) / (1 + s) * math.pi / 2) ** 2
    return (1 - abar[1:] / abar[:-1]).clamp(max=max_beta)


def linear_betas(num_timesteps: int, beta_start: float = 1e-4, beta_end: float = 2e-2) -> Tensor:
    """Betas linearly spaced in [beta_start, beta_end] (the DDPM paper's values for T = 1000).

    Returns:
        (T,) float64 betas.
    """
    if num_timesteps < 1:
        raise ValueError(f"num_timesteps must be >= 1, got {num_timesteps}")
    return torch.linspace(beta_start, beta_end, num_timesteps, dtype=torch.float64)


class NoiseSchedule(nn.Module):
    """The forward process q(x_t | x_0) = N(sqrt(abar_t) x_0, (1 - abar_t) I).

    Args:
        kind: "cosine" (default, the paper's) or "linear".
        num_train_timesteps: T_train; training draws t ~ U{0 .. T - 1}.
        cosine_s: offset s of the cosine schedule.
        max_beta: clip of the cosine betas.
        beta_start, beta_end: range of the linear schedule.

    Buffers (float32, saved with the model): betas (T,), alphas_cumprod (T,).
    """

    betas: Tensor
    alphas_cumprod: Tensor

    def __init__(
        self,
        kind: ScheduleName = "cosine",
        num_train_timesteps: int = 100,
        cosine_s: float = 0.008,
        max_beta: float = 0.999,
        beta_start: float = 1e-4,
        beta_end: float = 2e-2,
    ) -> None:
        super().__init__()
        if kind == "cosine":
            betas = cosine_betas(num_train_timesteps, cosine_s, max_beta)
        elif kind == "linear":
            betas = linear_betas(num_train_timesteps, beta_start, beta_end)
        else:
            raise ValueError(f"unknown noise schedule {kind!r}; choose 'cosine' or 'linear'")
        self.kind = kind
        self.num_train_timesteps = int(num_train_timesteps)
        self.register_buffer("betas", betas.float())
        self.register_buffer("alphas_cumprod", torch.cumprod(1 - betas, 0).float())

    def abar(self, t: Tensor) -> Tensor:
        """alpha_bar at integer timesteps `t` (any shape); t < 0 gives 1 (the clean end)."""
        t = torch.as_tensor(t, device=self.alphas_cumprod.device)
        out = self.alphas_cumprod[t.clamp(min=0).long()]
        return torch.where(t < 0, torch.ones_like(out), out)

    def add_noise(self, x0: Tensor, noise: Tensor, t: Tensor) -> Tensor:
        """x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) noise.

        Args:
            x0, noise: (B, H, D) normalised trajectories and standard normal noise.
            t: (B,) int64 timesteps.

        Returns:
            (B, H, D) x_t.
        """
        a = self.abar(t).to(x0.dtype).view(-1, *([1] * (x0.dim() - 1)))
        return a.sqrt() * x0 + (1 - a).sqrt() * noise

    def sample_timesteps(
        self, batch_size: int, device: torch.device | str | None = None, generator: torch.Generator | None = None
    ) -> Tensor:
        """(B,) int64 timesteps drawn uniformly from {0 .. T - 1}."""
        return torch.randint(0, self.num_train_timesteps, (batch_size,), device=device, generator=generator)

    def extra_repr(self) -> str:
        return f"kind={self.kind!r}, num_train_timesteps={self.num_train_timesteps}"
