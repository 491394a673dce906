"""CachedFeatureEncoder: precomputed VLM hidden states `batch.extras["features"]` (B, S, C_vlm) -> tokens.

The paper conditions on frozen InternVL3-2B hidden states (1536 wide); the dataset supplies
them (with `extras["features_mask"]` (B, S) for variable lengths) and this encoder projects
them to the token width.
"""

from __future__ import annotations

from torch import Tensor, nn

from feax.encoders.base import ENCODERS, SceneEncoder
from feax.types import SceneBatch


@ENCODERS.register
class CachedFeatureEncoder(SceneEncoder):
    """LayerNorm + linear projection (+ optional MLP) of cached features.

    Args:
        in_dim: width of the cached features (InternVL3-2B: 1536).
        out_dim: token width C.
        hidden: when > 0, a 2-layer MLP with this hidden width instead of one linear map.
        key: name of the features in `batch.extras`; the mask is read from `<key>_mask`.
    """

    def __init__(self, in_dim: int = 1536, out_dim: int = 128, hidden: int = 0, key: str = "features") -> None:
        super().__init__()
        self.in_dim = in_dim
        self.out_dim = out_dim
        self.key = key
        self.norm = nn.LayerNorm(in_dim)
        self.proj = (
            nn.Linear(in_dim, out_dim)
            if hidden <= 0
            else nn.Sequential(nn.Linear(in_dim, hidden), nn.GELU(), nn.Linear(hidden, out_dim))
        )

    def forward(self, batch: SceneBatch) -> Tensor:
        """Returns (B, S, C); padded positions are zeroed."""
        if self.key not in batch.extras:
            raise KeyError(
                f"CachedFeatureEncoder needs batch.extras[{self.key!r}] (cached VLM features); "
                f"extras present: {sorted(batch.extras) or 'none'}"
            )
        feats = batch.extras[self.key].float()
        if feats.dim() != 3 or feats.shape[-1] != self.in_dim:
            raise ValueError(
                f"CachedFeatureEncoder in_dim is {self.in_dim} but extras[{self.key!r}] has shape {tuple(feats.shape)} (B, S, C)"
            )
        tokens = self.proj(self.norm(feats))
        mask = self.token_mask(batch)
        return tokens if mask is None else tokens * mask[..., None].to(tokens.dtype)

    def token_mask(self, batch: SceneBatch) -> Tensor | None:
        m = batch.extras.get(f"{self.key}_mask")
        return None if m is None else m.bool()
