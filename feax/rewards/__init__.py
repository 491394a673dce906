"""rewards: see base.py for the interface; built-ins register on import."""
from feax.rewards.base import Reward, REWARDS

__all__ = ["Reward", "REWARDS"]
