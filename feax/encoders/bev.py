"""BEVRasterEncoder: a small CNN over the BEV raster `batch.extras["bev"]` (B, C, Hr, Wr) -> grid tokens."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from feax.encoders.base import ENCODERS, SceneEncoder
from feax.types import SceneBatch


@ENCODERS.register
class BEVRasterEncoder(SceneEncoder):
    """Strided conv stages, then adaptive pooling to a token_grid x token_grid grid of tokens.

    Args:
        in_channels: raster channels C_in (must match the datamodule's RasterConfig).
        channels: output channels of each stride-2 conv stage.
        out_dim: token width C.
        token_grid: tokens per side; S = token_grid^2, each with a learned position embedding.
        key: name of the raster in `batch.extras`.
    """

    def __init__(
        self,
        in_channels: int,
        channels: list[int] = [32, 64, 128],  # noqa: B006 (jsonargparse needs a literal default)
        out_dim: int = 128,
        token_grid: int = 8,
        key: str = "bev",
    ) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.out_dim = out_dim
        self.token_grid = token_grid
        self.key = key
        layers: list[nn.Module] = []
        c = in_channels
        for co in channels:
            layers += [nn.Conv2d(c, co, 3, stride=2, padding=1), nn.GroupNorm(min(8, co), co), nn.SiLU()]
            layers += [nn.Conv2d(co, co, 3, padding=1), nn.GroupNorm(min(8, co), co), nn.SiLU()]
            c = co
        self.cnn = nn.Sequential(*layers)
        self.proj = nn.Linear(c, out_dim)
        self.pos_embed = nn.Parameter(torch.randn(1, token_grid * token_grid, out_dim) * 0.02)

    def forward(self, batch: SceneBatch) -> Tensor:
        """Returns (B, token_grid^2, C)."""
        if self.key not in batch.extras:
            raise KeyError(
                f"BEVRasterEncoder needs batch.extras[{self.key!r}]; set the datamodule's `bev` raster config "
                f"(extras present: {sorted(batch.extras) or 'none'})"
            )
        bev = batch.extras[self.key].float()
        if bev.dim() != 4 or bev.shape[1] != self.in_channels:
            raise ValueError(
                f"BEVRasterEncoder in_channels is {self.in_channels} but extras[{self.key!r}] has shape {tuple(bev.shape)} (B, C, H, W)"
            )
        f = F.adaptive_avg_pool2d(self.cnn(bev), self.token_grid)  # (B, c, g, g)
        return self.proj(f.flatten(2).transpose(1, 2)) + self.pos_embed  # (B, g*g, C)
