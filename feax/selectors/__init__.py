"""selectors: see base.py for the interface; built-ins register on import."""

from feax.selectors.base import SELECTORS, Selector, select_best
from feax.selectors.pdm import ForecastPDMSelector

__all__ = ["Selector", "SELECTORS", "select_best", "ForecastPDMSelector"]
