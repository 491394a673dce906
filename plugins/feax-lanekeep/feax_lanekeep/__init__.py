"""feax-lanekeep: an example plugin package for feax.

Importing it registers two components, usable by short name in any feax YAML:

- ``LaneCentreGuidance`` (guidance): pulls planned poses towards the route centerline.
- ``ProgressComfortReward`` (rewards): route progress normalised within the group, minus a
  penalty for longitudinal jerk beyond a comfort limit.
"""

from feax_lanekeep.guidance import LaneCentreGuidance
from feax_lanekeep.reward import ProgressComfortReward

__all__ = ["LaneCentreGuidance", "ProgressComfortReward"]
