"""Building blocks shared by the denoisers: timestep embedding, norms, MLPs, attention."""

from __future__ import annotations

import math
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

NormName = Literal["layernorm", "rmsnorm"]
MLPName = Literal["gelu", "swiglu"]


def timestep_embedding(t: Tensor, dim: int, max_period: float = 10000.0) -> Tensor:
    """Sinusoidal embedding of (possibly fractional) timesteps.

    Args:
        t: (B,) timesteps.
        dim: embedding width (even).

    Returns:
        (B, dim) [cos(t w_k), sin(t w_k)] with w_k = max_period^(-k / (dim / 2)).
    """
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.float()[:, None] * freqs[None]
    emb = torch.cat([torch.cos(args), torch.sin(args)], -1)
    return F.pad(emb, (0, dim % 2))


class TimestepEmbedder(nn.Module):
    """Sinusoidal features -> 2-layer MLP (DiT's timestep embedder)."""

    def __init__(self, width: int, frequency_dim: int = 256) -> None:
        super().__init__()
        self.frequency_dim = frequency_dim
        self.mlp = nn.Sequential(nn.Linear(frequency_dim, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, t: Tensor) -> Tensor:  # (B,) -> (B, W)
        return self.mlp(timestep_embedding(t, self.frequency_dim))


def make_norm(kind: NormName, width: int, affine: bool = False) -> nn.Module:
    """LayerNorm or RMSNorm; adaLN blocks use them without affine parameters (the modulation is the affine)."""
    if kind == "layernorm":
        return nn.LayerNorm(width, elementwise_affine=affine, eps=1e-6)
    if kind == "rmsnorm":
        return nn.RMSNorm(width, elementwise_affine=affine, eps=1e-6)
    raise ValueError(f"unknown norm {kind!r}; choose 'layernorm' or 'rmsnorm'")


class FeedForward(nn.Module):
    """GELU MLP (hidden = ratio * width) or SwiGLU (hidden = 2/3 of that, so parameters match)."""

    def __init__(self, width: int, ratio: float = 4.0, kind: MLPName = "gelu") -> None:
        super().__init__()
        self.kind = kind
        if kind == "gelu":
            hidden = int(width * ratio)
            self.fc1 = nn.Linear(width, hidden)
        elif kind == "swiglu":
            hidden = int(2 * width * ratio / 3)
            self.fc1 = nn.Linear(width, 2 * hidden)
        else:
            raise ValueError(f"unknown mlp {kind!r}; choose 'gelu' or 'swiglu'")
        self.fc2 = nn.Linear(hidden, width)

    def forward(self, x: Tensor) -> Tensor:
        h = self.fc1(x)
        if self.kind == "gelu":
            h = F.gelu(h, approximate="tanh")
        else:
            a, b = h.chunk(2, -1)
            h = F.silu(a) * b
        return self.fc2(h)


class Attention(nn.Module):
    """Multi-head (self or cross) attention on scaled_dot_product_attention.

    Args:
        width: model width W (queries).
        heads: number of heads (W divisible by heads).
        kv_width: width of keys / values before projection (default W).
    """

    def __init__(self, width: int, heads: int, kv_width: int | None = None) -> None:
        super().__init__()
        if width % heads:
            raise ValueError(f"width {width} is not divisible by heads {heads}")
        self.heads = heads
        self.q = nn.Linear(width, width)
        self.kv = nn.Linear(kv_width or width, 2 * width)
        self.out = nn.Linear(width, width)

    def forward(self, x: Tensor, memory: Tensor | None = None, mask: Tensor | None = None) -> Tensor:
        """x (B, Q, W) attends to memory (B, S, Wkv) (x itself when None); mask (B, S) True = attend."""
        B, Q, W = x.shape
        memory = x if memory is None else memory
        q = self.q(x).view(B, Q, self.heads, -1).transpose(1, 2)  # (B, h, Q, W/h)
        k, v = self.kv(memory).view(B, memory.shape[1], 2, self.heads, -1).permute(2, 0, 3, 1, 4)  # (B, h, S, W/h) each
        attn_mask = None if mask is None else mask[:, None, None, :]  # (B, 1, 1, S)
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask)
        return self.out(y.transpose(1, 2).reshape(B, Q, W))


def modulate(x: Tensor, shift: Tensor, scale: Tensor) -> Tensor:
    """adaLN: x (B, H, W) * (1 + scale) + shift, with shift / scale (B, W)."""
    return x * (1 + scale[:, None]) + shift[:, None]
