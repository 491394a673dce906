"""torchmetrics for the NAVSIM v1 PDM score: subscore means, the causes of score-zero scenes, and
`PlanningScore` (both over the modules' plans). The figures are defined in `feax.metrics.functional`.

Both metrics read a `feax.scoring.PDMResult` (one chosen proposal per scene) or a mapping of
(B,) subscore tensors. All states are sums, so DDP synchronisation and ``merge_state`` are exact
and the result does not depend on how scenes were split across batches or processes.

Failed scenes (non-finite proposals scored under ``nan_policy="fail"``) are counted and
reported as ``num_failed``; like NAVSIM's ``skipna`` averaging they are left out of the means.
"""

from __future__ import annotations

from typing import Any, Protocol

import torch
from torch import Tensor
from torchmetrics import Metric

from feax.metrics.functional import FAILURE_CAUSES as CAUSES
from feax.metrics.functional import (
    SUBSCORES,
    failure_cause_counts,
    failure_cause_shares,
    failure_causes,
    subscore_columns,
    subscore_means,
    subscore_sums,
)
from feax.scoring.pdm import PDMResult, PDMScorer
from feax.types import SceneBatch

__all__ = ["PDMSFailureCauses", "PDMSMetrics", "PlanningScore", "failure_causes"]


class _SubscoreStates(Protocol):
    scored: Tensor  # () float64 sums, as the `<subscore>_sum` states beside them
    failed: Tensor


class _CauseStates(Protocol):
    num_zero: Tensor  # () float64 counts, as the cause states beside them
    num_scored: Tensor


# the states are sums of the functional figures, so the class and the report agree
def _add_subscore_states(m: Metric) -> None:
    for name in SUBSCORES:
        m.add_state(f"{name}_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
    m.add_state("scored", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
    m.add_state("failed", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")


def _update_subscores(m: _SubscoreStates, cols: dict[str, Tensor], failed: Tensor) -> None:
    sums = subscore_sums(cols, failed)
    dev = m.scored.device
    for name in SUBSCORES:
        setattr(m, f"{name}_sum", getattr(m, f"{name}_sum") + sums[name].to(dev))
    m.scored += sums["scored"].to(dev)
    m.failed += sums["failed"].to(dev)


def _compute_subscores(m: _SubscoreStates) -> dict[str, Tensor]:
    sums = {name: getattr(m, f"{name}_sum") for name in SUBSCORES}
    return subscore_means({**sums, "scored": m.scored, "failed": m.failed})


def _add_cause_states(m: Metric) -> None:
    for name in (*CAUSES, "num_zero", "num_scored"):
        m.add_state(name, torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")


def _update_causes(m: _CauseStates, cols: dict[str, Tensor], failed: Tensor) -> None:
    counts = failure_cause_counts(cols["nc"], cols["dac"], cols["pdms"], ~failed)
    dev = m.num_zero.device
    for name, v in counts.items():
        setattr(m, name, getattr(m, name) + v.to(dev))


def _compute_causes(m: _CauseStates) -> dict[str, Tensor]:
    counts = {name: getattr(m, name) for name in (*CAUSES, "num_zero", "num_scored")}
    out = failure_cause_shares(counts)
    out["num_zero"] = m.num_zero
    out["num_scored"] = m.num_scored
    return out


class PDMSMetrics(Metric):
    """Means over scenes of NC, DAC, DDC, TTC, EP, C and PDMS (NAVSIM v1 dataset score).

    .. math:: \\mathrm{PDMS} = \\frac{1}{|S|} \\sum_{s \\in S} \\mathrm{PDMS}_s, \\quad S = \\text{scored (non-failed) scenes}

    As input to ``update``: a `PDMResult` (the proposal at index `proposal` of each scene is
    used, default 0) or a mapping with (B,) tensors nc, dac, ddc, ttc, ep, comfort, pdms and
    optionally failed (bool).

    ``compute`` returns {nc, dac, ddc, ttc, ep, comfort, pdms} (float means over scored scenes,
    NaN when there are none) plus num_scenes and num_failed.

    Example:
        >>> m = PDMSMetrics()
        >>> m.update({"nc": torch.tensor([1.0, 0.5]), "dac": torch.ones(2), "ddc": torch.ones(2), "ttc": torch.ones(2),
        ...           "ep": torch.ones(2), "comfort": torch.ones(2), "pdms": torch.tensor([1.0, 0.5]),
        ...           "failed": torch.tensor([False, True])})
        >>> out = m.compute()
        >>> float(out["pdms"]), int(out["num_scenes"]), int(out["num_failed"])
        (1.0, 2, 1)
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False
    scored: Tensor
    failed: Tensor

    def __init__(self, proposal: int = 0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.proposal = int(proposal)
        _add_subscore_states(self)

    def update(self, result: Any) -> None:
        _update_subscores(self, *subscore_columns(result, self.proposal))

    def compute(self) -> dict[str, Tensor]:
        return _compute_subscores(self)


class PDMSFailureCauses(Metric):
    """Causes of score-zero scenes: drivable area (DAC 0), at-fault collision (NC 0), both, other.

    As input to ``update``: as `PDMSMetrics`. ``compute`` returns the share of scored scenes
    with PDMS 0 (``zero_rate``), the share of those zero-score scenes per cause
    (``drivable_area`` and ``collision`` each including ``both``, as the paper's Table 1;
    ``other``; NaN when none scored 0, see `feax.metrics.functional`) and the counts
    ``num_zero`` and ``num_scored``.

    Example:
        >>> m = PDMSFailureCauses()
        >>> m.update({"nc": torch.tensor([1.0, 0.0, 1.0]), "dac": torch.tensor([0.0, 1.0, 1.0]), "ddc": torch.ones(3),
        ...           "ttc": torch.ones(3), "ep": torch.ones(3), "comfort": torch.ones(3), "pdms": torch.tensor([0.0, 0.0, 0.9])})
        >>> out = m.compute()
        >>> float(out["drivable_area"]), float(out["collision"]), round(float(out["zero_rate"]), 3)
        (0.5, 0.5, 0.667)
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False
    num_zero: Tensor
    num_scored: Tensor

    def __init__(self, proposal: int = 0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.proposal = int(proposal)
        _add_cause_states(self)

    def update(self, result: Any) -> None:
        _update_causes(self, *subscore_columns(result, self.proposal))

    def compute(self) -> dict[str, Tensor]:
        return _compute_causes(self)


class PlanningScore(Metric):
    """PDMS, subscores and failure causes of one plan per scene (NAVSIM v1), for the modules.

    Scores with the shared `feax.scoring.PDMScorer` (``nan_policy="fail"``), unless the caller
    passes the scores it already has (``update(..., scores=result)``: the modules score each
    test plan once and hand the same result to the metric and to ``ResultsWriter``).
    compute() returns {"pdms", "nc", "dac", "ddc", "ttc", "ep", "comfort"} (means over scored
    scenes, in [0, 1]), "num_scenes", "num_failed", "num_zero" (score-zero scenes),
    "zero_rate", and the shares of the score-zero scenes by cause: "zero_drivable_area",
    "zero_collision" (each including "zero_both"), "zero_both", "zero_other".

    Args:
        scorer_dtype: "float64" (reference precision) or "float32".
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False
    scored: Tensor
    failed: Tensor
    num_zero: Tensor
    num_scored: Tensor

    def __init__(self, scorer_dtype: str = "float64", **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.scorer = PDMScorer(dtype=scorer_dtype, nan_policy="fail")  # type: ignore[arg-type]
        _add_subscore_states(self)
        _add_cause_states(self)

    def score(self, trajectories: Tensor, batch: SceneBatch) -> PDMResult:
        """(B, H, 3) plans -> their PDMResult ((B, 1) scores)."""
        return self.scorer.score(batch, trajectories[:, None].detach())

    def update(self, trajectories: Tensor, batch: SceneBatch, scores: PDMResult | None = None) -> None:
        """trajectories: (B, H, 3) one plan per scene, metres / radians; scores: their
        PDMResult (proposal 0 is read) when already computed."""
        res = self.score(trajectories, batch) if scores is None else scores
        cols, failed = subscore_columns(res, 0)
        _update_subscores(self, cols, failed)
        _update_causes(self, cols, failed)

    def compute(self) -> dict[str, Tensor]:
        out = {k: v.float() for k, v in _compute_subscores(self).items()}
        for k, v in _compute_causes(self).items():
            if k != "num_scored":
                out[k if k in ("zero_rate", "num_zero") else f"zero_{k}"] = v.float()
        return out
