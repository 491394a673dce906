"""guidance: see base.py for the interface; built-ins register on import."""
from feax.guidance.base import GuidanceContext, GuidanceOperator, GUIDANCE

__all__ = ["GuidanceContext", "GuidanceOperator", "GUIDANCE"]
