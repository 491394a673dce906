"""Scene encoders: observation -> scene tokens for the denoiser's cross-attention."""

from __future__ import annotations

from abc import ABC, abstractmethod

from torch import Tensor, nn

from feax.registry import new_registry
from feax.types import SceneBatch


class SceneEncoder(nn.Module, ABC):
    """Encodes a batch of scenes into tokens.

    Subclasses set ``self.out_dim`` (token width C) in ``__init__``. Encoders whose token count
    varies per scene override :meth:`token_mask`.
    """

    out_dim: int

    @abstractmethod
    def forward(self, batch: SceneBatch) -> Tensor:
        """Returns (B, S, C) scene tokens."""

    def token_mask(self, batch: SceneBatch) -> Tensor | None:
        """(B, S) bool, True for real tokens; None (the default) when every token is real."""
        return None


ENCODERS = new_registry("encoders", SceneEncoder)
