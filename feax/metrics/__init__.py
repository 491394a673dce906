"""metrics: torchmetrics classes (PDMS subscores, violation rates); maths in functional helpers.

The classes are imported on first use (PEP 562): importing torchmetrics costs seconds (its text
metrics import transformers when installed), and the scoring, reward and plain-command paths only
need `feax.metrics.functional`.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "PDMSFailureCauses": "feax.metrics.pdms",
    "PDMSMetrics": "feax.metrics.pdms",
    "CurvatureViolationRate": "feax.metrics.violations",
    "DrivableAreaViolationRate": "feax.metrics.violations",
    "FeasibilityByBucket": "feax.metrics.violations",
    "ViolationsBySpeed": "feax.metrics.violations",
}
__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'feax.metrics' has no attribute {name!r}")
