"""rewards: see base.py for the interface; built-ins register on import."""

from feax.rewards.base import REWARDS, Reward
from feax.rewards.curvature import CurvatureFeasibilityReward
from feax.rewards.drivable_area import DrivableAreaReward
from feax.rewards.pdms import PDMSReward

__all__ = ["Reward", "REWARDS", "CurvatureFeasibilityReward", "DrivableAreaReward", "PDMSReward"]
