"""Batched NAVSIM v1 PDM scoring: simulation (LQR + bicycle), sub-metrics, PDM-Closed reference."""

from feax.scoring.pdm import PDMResult, PDMScorer, aggregate, normalise_progress
from feax.scoring.simulator import StateIndex

__all__ = ["PDMResult", "PDMScorer", "StateIndex", "aggregate", "normalise_progress"]
