"""guidance: see base.py for the interface; built-ins register on import."""

from feax.guidance.base import GUIDANCE, GuidanceContext, GuidanceOperator
from feax.guidance.collision import CollisionGuidance  # noqa: F401
from feax.guidance.comfort import ComfortGuidance  # noqa: F401
from feax.guidance.curvature import CurvatureGuidance  # noqa: F401
from feax.guidance.drivable_area import DrivableAreaGuidance  # noqa: F401
from feax.guidance.update import GuidanceSchedule, guide  # noqa: F401

__all__ = ["GuidanceContext", "GuidanceOperator", "GUIDANCE"]
