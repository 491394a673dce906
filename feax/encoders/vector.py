"""VectorSceneEncoder: one token per map piece, route piece and t0 agent (VectorNet-style).

The elements come from `feax.data.vector.vector_elements` (resampled polygon outlines and route
centerline cut into pieces, the t0 agents; nearest first, fixed slot counts). A small PointNet
(two set-abstraction layers with max pooling, as VectorNet's polyline subgraph) turns each
piece's points into one token; an MLP turns each agent's box / velocity features into one.
Type and position embeddings are added, optionally followed by self-attention among the
tokens, and `token_mask` marks the padded slots so the denoiser's cross-attention ignores them.
"""

from __future__ import annotations

import weakref
from typing import Any

import torch
from torch import Tensor, nn

from feax.data.vector import AGENT_FEATURES, NUM_ELEMENT_TYPES, POINT_FEATURES, VectorElements, vector_elements
from feax.denoisers.layers import Attention, FeedForward
from feax.encoders.base import ENCODERS, SceneEncoder
from feax.types import SceneBatch


class _TokenBlock(nn.Module):
    """Pre-norm self-attention + MLP over the tokens, padded keys masked."""

    def __init__(self, width: int, heads: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(width)
        self.attn = Attention(width, heads)
        self.norm2 = nn.LayerNorm(width)
        self.mlp = FeedForward(width, 2.0)

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        # a scene without any element attends to its (zero) padding rather than to nothing (NaN)
        keys = mask | ~mask.any(-1, keepdim=True)
        x = x + self.attn(self.norm1(x), None, keys)
        return x + self.mlp(self.norm2(x))


@ENCODERS.register
class VectorSceneEncoder(SceneEncoder):
    """Vector scene tokens: route pieces, map pieces, agents (S = route + map + agent slots).

    Args:
        out_dim: token width C.
        hidden: width of the per-point PointNet layers and of the agent MLP.
        num_layers: self-attention blocks among the tokens after embedding (0: none).
        heads: heads of those blocks.
        max_map_elements: polygon-outline pieces kept per scene (nearest first).
        max_route_elements: route-centerline pieces kept per scene.
        max_agents: agents (valid at t0) kept per scene.
        point_spacing_m: resampling spacing of outlines and centerline, metres.
        points_per_piece: points per piece (a piece spans (Q - 1) * spacing metres).
        max_distance_m: elements farther than this from the rear axle are dropped.
        position_scale_m: positions are divided by it in every feature.
    """

    def __init__(
        self,
        out_dim: int = 128,
        hidden: int = 64,
        num_layers: int = 0,
        heads: int = 4,
        max_map_elements: int = 96,
        max_route_elements: int = 12,
        max_agents: int = 32,
        point_spacing_m: float = 2.0,
        points_per_piece: int = 8,
        max_distance_m: float = 80.0,
        position_scale_m: float = 30.0,
    ) -> None:
        super().__init__()
        for name, value in (
            ("max_map_elements", max_map_elements),
            ("max_route_elements", max_route_elements),
            ("max_agents", max_agents),
        ):
            if value < 0:
                raise ValueError(f"VectorSceneEncoder: {name} must be >= 0, got {value}")
        if max_map_elements + max_route_elements + max_agents == 0:
            raise ValueError("VectorSceneEncoder: max_map_elements + max_route_elements + max_agents must be > 0")
        self.out_dim = out_dim
        self.element_args: dict[str, Any] = dict(
            max_map_elements=max_map_elements,
            max_route_elements=max_route_elements,
            max_agents=max_agents,
            point_spacing_m=point_spacing_m,
            points_per_piece=points_per_piece,
            max_distance_m=max_distance_m,
            position_scale_m=position_scale_m,
        )
        h = hidden
        self.point1 = nn.Sequential(nn.Linear(POINT_FEATURES, h), nn.ReLU(), nn.Linear(h, h))
        # second layer on [point feature, piece max]: the two halves of its first linear map
        self.point2_local = nn.Linear(h, h)
        self.point2_pooled = nn.Linear(h, h, bias=False)
        self.point2_out = nn.Sequential(nn.ReLU(), nn.Linear(h, h))
        self.piece_out = nn.Linear(h, out_dim)
        self.centre_embed = nn.Sequential(nn.Linear(4, h), nn.GELU(), nn.Linear(h, out_dim))
        self.agent_mlp = nn.Sequential(
            nn.Linear(AGENT_FEATURES, h), nn.GELU(), nn.Linear(h, h), nn.GELU(), nn.Linear(h, out_dim)
        )
        self.type_embed = nn.Embedding(NUM_ELEMENT_TYPES, out_dim)
        nn.init.normal_(self.type_embed.weight, std=0.02)
        self.blocks = nn.ModuleList(_TokenBlock(out_dim, heads) for _ in range(num_layers))
        self.norm = nn.LayerNorm(out_dim)
        # the planner asks for token_mask(batch) right after forward(batch): keep that batch's mask
        self._last_mask: tuple[weakref.ref, Tensor] | None = None

    def elements(self, batch: SceneBatch) -> VectorElements:
        """The batch's vector elements under this encoder's settings (no gradients needed)."""
        with torch.no_grad():
            return vector_elements(batch, **self.element_args)

    def forward(self, batch: SceneBatch) -> Tensor:
        """Returns (B, S, C) tokens, route pieces, map pieces then agents; padded slots are 0."""
        el = self.elements(batch)
        dt = self.piece_out.weight.dtype
        # PointNet over each piece: per-point MLP, max-pool, concat, MLP, max-pool
        # (short pieces repeat their last point, so plain maxima equal the masked ones)
        f = self.point1(el.map_points.to(dt))  # (B, M, Q, h)
        g = self.point2_local(f) + self.point2_pooled(f.amax(-2))[..., None, :]
        piece = self.piece_out(self.point2_out(g).amax(-2))  # (B, M, C)
        piece = piece + self.centre_embed(el.map_centre.to(dt))
        agents = self.agent_mlp(el.agent_features.to(dt))  # (B, A, C)
        x = torch.cat([piece, agents], 1) + self.type_embed(torch.cat([el.map_types, el.agent_types], 1))
        mask = torch.cat([el.map_mask, el.agent_mask], 1)
        self._last_mask = (weakref.ref(batch), mask)
        for blk in self.blocks:
            x = blk(x, mask)
        return self.norm(x) * mask[..., None].to(x.dtype)

    def token_mask(self, batch: SceneBatch) -> Tensor:
        """(B, S) bool: real route pieces, map pieces and agents."""
        if self._last_mask is not None and self._last_mask[0]() is batch:
            return self._last_mask[1]
        el = self.elements(batch)
        return torch.cat([el.map_mask, el.agent_mask], 1)
