"""DiTDenoiser: a DiT over the 8 waypoint tokens with adaLN-Zero conditioning and scene cross-attention.

Follows `shared/specs/feaxdrive.md` section 3 (ReCogDrive's planner, which FeaXDrive uses): one
token per waypoint plus an ego-status token, a learned position embedding, adaLN-Zero
modulation (shift / scale / gate, zero-initialised) from timestep + ego-status embeddings, and
cross-attention to the scene tokens in every `cross_attention_every`-th block. Paper size:
depth 16, heads 8, width 384, RMSNorm + SwiGLU.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from feax.denoisers.base import DENOISERS, Denoiser
from feax.denoisers.layers import Attention, FeedForward, MLPName, NormName, TimestepEmbedder, make_norm, modulate
from feax.types import NUM_POSES


# --------------------------------------------------------------------------------------------
# Blocks
# --------------------------------------------------------------------------------------------
class DiTBlock(nn.Module):
    """Self-attention (+ optional cross-attention) + MLP, each adaLN-modulated and gated."""

    def __init__(self, width: int, heads: int, mlp_ratio: float, norm: NormName, mlp: MLPName, cross: bool) -> None:
        super().__init__()
        self.cross = cross
        self.norm1 = make_norm(norm, width)
        self.attn = Attention(width, heads)
        if cross:
            self.norm_x = make_norm(norm, width)
            self.cross_attn = Attention(width, heads)
        self.norm2 = make_norm(norm, width)
        self.mlp = FeedForward(width, mlp_ratio, mlp)
        # shift, scale, gate for each sub-layer: DiT's six (msa, mlp) plus three for the
        # cross-attention; chunk order (and so the checkpoint's `ada` weights) as before
        self.num_chunks = 9 if cross else 6
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(width, self.num_chunks * width))

    def forward(self, x: Tensor, c: Tensor, memory: Tensor, mask: Tensor) -> Tensor:
        """x (B, H, W) pose tokens, c (B, W), memory (B, S, W) scene tokens, mask (B, S) -> (B, H, W)."""
        mods = self.ada(c).chunk(self.num_chunks, -1)  # each (B, W)
        shift_msa, scale_msa, gate_msa, shift_mlp, scale_mlp, gate_mlp = mods[:6]
        x = x + gate_msa[:, None] * self.attn(modulate(self.norm1(x), shift_msa, scale_msa))
        if self.cross:
            shift_cross, scale_cross, gate_cross = mods[6:]
            x = x + gate_cross[:, None] * self.cross_attn(
                modulate(self.norm_x(x), shift_cross, scale_cross), memory, mask
            )
        x = x + gate_mlp[:, None] * self.mlp(modulate(self.norm2(x), shift_mlp, scale_mlp))
        return x


class FinalLayer(nn.Module):
    """adaLN-modulated norm and a zero-initialised projection to the pose dims."""

    def __init__(self, width: int, out_dim: int, norm: NormName) -> None:
        super().__init__()
        self.norm = make_norm(norm, width)
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(width, 2 * width))
        self.proj = nn.Linear(width, out_dim)

    def forward(self, x: Tensor, c: Tensor) -> Tensor:
        shift, scale = self.ada(c).chunk(2, -1)
        return self.proj(modulate(self.norm(x), shift, scale))


def _linear(m: nn.Module) -> nn.Linear:
    assert isinstance(m, nn.Linear), type(m)
    return m


def _zero_linear(m: nn.Module) -> None:
    lin = _linear(m)
    nn.init.zeros_(lin.weight)
    nn.init.zeros_(lin.bias)


# --------------------------------------------------------------------------------------------
# The denoiser
# --------------------------------------------------------------------------------------------
@DENOISERS.register
class DiTDenoiser(Denoiser):
    """DiT trajectory denoiser.

    Args:
        width: model width W (paper 384).
        depth: number of blocks (paper 16).
        heads: attention heads (paper 8).
        mlp_ratio: MLP hidden width / W.
        norm: "layernorm" or "rmsnorm" (official code: rmsnorm).
        mlp: "gelu" or "swiglu" (official code: swiglu).
        cross_attention_every: blocks i with i % cross_attention_every == 0 cross-attend to the
            scene tokens (1: every block; 2: interleaved self / cross as in ReCogDrive).
        token_dim: width C of the incoming scene tokens (projected to W).
        ego_dim: width E of the ego-status vector (the planner's `ego_features`: 20).
        horizon: planned poses H.
        pose_dim: dims per pose D.
    """

    def __init__(
        self,
        width: int = 128,
        depth: int = 4,
        heads: int = 4,
        mlp_ratio: float = 4.0,
        norm: NormName = "layernorm",
        mlp: MLPName = "gelu",
        cross_attention_every: int = 1,
        token_dim: int = 128,
        ego_dim: int = 20,
        horizon: int = NUM_POSES,
        pose_dim: int = 3,
    ) -> None:
        super().__init__()
        if cross_attention_every < 1:
            raise ValueError(f"cross_attention_every must be >= 1, got {cross_attention_every}")
        self.token_dim = token_dim
        self.ego_dim = ego_dim
        self.horizon = horizon
        self.pose_dim = pose_dim
        self.x_embed = nn.Linear(pose_dim, width)
        self.pos_embed = nn.Parameter(torch.zeros(1, horizon + 1, width))  # waypoints + ego token
        self.t_embed = TimestepEmbedder(width)
        self.ego_embed = nn.Sequential(nn.Linear(ego_dim, width), nn.SiLU(), nn.Linear(width, width))
        self.ego_token = nn.Linear(width, width)
        self.memory_proj = nn.Sequential(make_norm("layernorm", token_dim, affine=True), nn.Linear(token_dim, width))
        # always-valid learned memory slot: cross-attention is defined even when every scene token is masked
        self.null_memory = nn.Parameter(torch.zeros(1, 1, width))
        self.blocks = nn.ModuleList(
            DiTBlock(width, heads, mlp_ratio, norm, mlp, cross=(i % cross_attention_every == 0)) for i in range(depth)
        )
        self.final = FinalLayer(width, pose_dim, norm)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """Xavier linears, small position embeddings, and adaLN-Zero: every gate and the output start at 0."""
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
        nn.init.normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.null_memory, std=0.02)
        for lin in (self.t_embed.mlp[0], self.t_embed.mlp[2]):
            nn.init.normal_(_linear(lin).weight, std=0.02)
        for blk in self.blocks:
            assert isinstance(blk, DiTBlock)
            _zero_linear(blk.ada[-1])
        _zero_linear(self.final.ada[-1])
        _zero_linear(self.final.proj)

    def forward(self, x_t: Tensor, t: Tensor, tokens: Tensor, ego: Tensor, token_mask: Tensor | None = None) -> Tensor:
        """Predict x0_hat or eps_hat.

        Args:
            x_t: (B, H, D) noisy normalised trajectory.
            t: (B,) timesteps.
            tokens: (B, S, C) scene tokens (C = token_dim).
            ego: (B, E) ego-status features.
            token_mask: (B, S) bool, True for real tokens (None: all real).

        Returns:
            (B, H, D).
        """
        B = x_t.shape[0]
        if tokens.shape[-1] != self.token_dim:
            raise ValueError(
                f"DiTDenoiser token_dim is {self.token_dim} but the scene tokens are {tokens.shape[-1]} wide"
            )
        e = self.ego_embed(ego)  # (B, W)
        c = self.t_embed(t) + e  # (B, W) adaLN condition
        x = torch.cat([self.x_embed(x_t), self.ego_token(e)[:, None]], 1) + self.pos_embed  # (B, H+1, W)
        memory = torch.cat([self.null_memory.expand(B, -1, -1), self.memory_proj(tokens)], 1)  # (B, 1+S, W)
        mask = torch.ones(memory.shape[:2], dtype=torch.bool, device=x.device)
        if token_mask is not None:
            mask[:, 1:] = token_mask
        for blk in self.blocks:
            x = blk(x, c, memory, mask)
        return self.final(x[:, : self.horizon], c)  # (B, H, D)
