"""metrics: torchmetrics classes (PDMS subscores, violation rates); maths in functional helpers."""

from feax.metrics.pdms import PDMSFailureCauses, PDMSMetrics  # noqa: F401
from feax.metrics.violations import (  # noqa: F401
    CurvatureViolationRate,
    DrivableAreaViolationRate,
    FeasibilityByBucket,
    ViolationsBySpeed,
)
