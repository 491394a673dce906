"""MLPDenoiser: a small, fast residual MLP over the flattened trajectory, for smoke tests and CPU runs."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from feax.denoisers.base import DENOISERS, Denoiser
from feax.denoisers.layers import TimestepEmbedder
from feax.types import NUM_POSES


class _ResBlock(nn.Module):
    def __init__(self, width: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.LayerNorm(width), nn.Linear(width, 2 * width), nn.SiLU(), nn.Linear(2 * width, width)
        )

    def forward(self, x: Tensor) -> Tensor:
        return x + self.net(x)


@DENOISERS.register
class MLPDenoiser(Denoiser):
    """[x_t flattened, timestep embedding, ego embedding, masked mean of scene tokens] -> residual MLP.

    Args:
        width: hidden width.
        depth: residual blocks.
        token_dim: width C of the scene tokens.
        ego_dim: width E of the ego-status vector.
        horizon: planned poses H.
        pose_dim: dims per pose D.
    """

    def __init__(
        self,
        width: int = 256,
        depth: int = 3,
        token_dim: int = 128,
        ego_dim: int = 20,
        horizon: int = NUM_POSES,
        pose_dim: int = 3,
    ) -> None:
        super().__init__()
        self.token_dim = token_dim
        self.ego_dim = ego_dim
        self.horizon = horizon
        self.pose_dim = pose_dim
        self.t_embed = TimestepEmbedder(width, frequency_dim=64)
        self.inp = nn.Linear(horizon * pose_dim + ego_dim + token_dim, width)
        self.blocks = nn.Sequential(*[_ResBlock(width) for _ in range(depth)])
        self.out = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, horizon * pose_dim))

    def forward(self, x_t: Tensor, t: Tensor, tokens: Tensor, ego: Tensor, token_mask: Tensor | None = None) -> Tensor:
        """x_t (B, H, D), t (B,), tokens (B, S, C), ego (B, E), token_mask (B, S) -> (B, H, D)."""
        B = x_t.shape[0]
        if tokens.shape[-1] != self.token_dim:
            raise ValueError(
                f"MLPDenoiser token_dim is {self.token_dim} but the scene tokens are {tokens.shape[-1]} wide"
            )
        if token_mask is None:
            pooled = tokens.mean(1)
        else:
            w = token_mask.to(tokens.dtype)[..., None]  # (B, S, 1)
            pooled = (tokens * w).sum(1) / w.sum(1).clamp(min=1)
        h = self.inp(torch.cat([x_t.reshape(B, -1), ego, pooled], -1)) + self.t_embed(t)
        return self.out(self.blocks(h)).view(B, self.horizon, self.pose_dim)
