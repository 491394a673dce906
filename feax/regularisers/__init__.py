"""regularisers: see base.py for the interface; built-ins register on import."""
from feax.regularisers.base import Regulariser, REGULARISERS

__all__ = ["Regulariser", "REGULARISERS"]
