"""regularisers: see base.py for the interface; built-ins register on import."""

from feax.regularisers.base import REGULARISERS, Regulariser
from feax.regularisers.collision import CollisionRegulariser  # noqa: F401
from feax.regularisers.curvature import AdaptiveCurvatureRegulariser  # noqa: F401

__all__ = ["Regulariser", "REGULARISERS"]
