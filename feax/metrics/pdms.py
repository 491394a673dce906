"""torchmetrics for the NAVSIM v1 PDM score: subscore means and the causes of score-zero scenes.

Both metrics read a `feax.scoring.PDMResult` (one chosen proposal per scene) or a mapping of
(B,) subscore tensors. All states are sums, so DDP synchronisation and ``merge_state`` are exact
and the result does not depend on how scenes were split across batches or processes.

Failed scenes (non-finite proposals scored under ``nan_policy="fail"``) are counted and
reported as ``num_failed``; like NAVSIM's ``skipna`` averaging they are left out of the means.
"""
from __future__ import annotations

from typing import Any, Mapping

import torch
from torch import Tensor
from torchmetrics import Metric

SUBSCORES = ("nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms")
CAUSES = ("drivable_area", "collision", "both", "other")


def _columns(result: Any, proposal: int) -> tuple[dict[str, Tensor], Tensor]:
    """(name -> (B,) float64, (B,) bool failed) from a PDMResult or a mapping."""
    if isinstance(result, Mapping):
        missing = [k for k in SUBSCORES if k not in result]
        if missing:
            raise KeyError(f"PDMS metric update: missing subscore(s) {missing}; give a PDMResult or a dict with {list(SUBSCORES)}")
        cols = {k: torch.as_tensor(result[k]).detach() for k in SUBSCORES}
        failed = result.get("failed")
        failed = torch.zeros_like(cols["pdms"], dtype=torch.bool) if failed is None else torch.as_tensor(failed).bool()
    else:
        cols = {k: getattr(result, k)[:, proposal].detach() for k in SUBSCORES}
        failed = result.failed[:, proposal]
    shapes = {tuple(v.shape) for v in cols.values()} | {tuple(failed.shape)}
    if len(shapes) != 1 or len(next(iter(shapes))) != 1:
        raise ValueError(f"PDMS metric update: every subscore must be a (B,) tensor, got shapes {sorted(shapes)}")
    return {k: v.double() for k, v in cols.items()}, failed


def failure_causes(nc: Tensor, dac: Tensor, pdms: Tensor) -> dict[str, Tensor]:
    """Why a scene scored 0: (B,) bool masks over score-zero scenes.

    drivable_area: DAC 0 with no zeroing collision; collision: an at-fault collision with an
    agent (NC 0) while DAC is 1; both: NC 0 and DAC 0; other: PDMS 0 with NC and DAC non-zero
    (every weighted term 0).

    Example:
        >>> c = failure_causes(torch.tensor([1.0, 0.0, 0.0, 1.0]), torch.tensor([0.0, 1.0, 0.0, 1.0]), torch.tensor([0.0, 0.0, 0.0, 0.7]))
        >>> [c[k].tolist() for k in ("drivable_area", "collision", "both", "other")]
        [[True, False, False, False], [False, True, False, False], [False, False, True, False], [False, False, False, False]]
    """
    zero = pdms == 0
    return {
        "drivable_area": zero & (dac == 0) & (nc != 0),
        "collision": zero & (nc == 0) & (dac != 0),
        "both": zero & (nc == 0) & (dac == 0),
        "other": zero & (nc != 0) & (dac != 0),
    }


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

    def __init__(self, proposal: int = 0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.proposal = int(proposal)
        for name in SUBSCORES:
            self.add_state(f"{name}_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("scored", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("failed", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, result: Any) -> None:
        cols, failed = _columns(result, self.proposal)
        ok = ~failed.to(self.scored.device)
        for name, v in cols.items():
            state = getattr(self, f"{name}_sum")
            setattr(self, f"{name}_sum", state + torch.where(ok, v.to(state.device), torch.zeros_like(v, device=state.device)).sum())
        self.scored += ok.double().sum()
        self.failed += (~ok).double().sum()

    def compute(self) -> dict[str, Tensor]:
        n = self.scored
        out = {k: torch.where(n > 0, getattr(self, f"{k}_sum") / n.clamp(min=1), torch.full_like(n, float("nan"))) for k in SUBSCORES}
        out["num_scenes"] = self.scored + self.failed
        out["num_failed"] = self.failed
        return out


class PDMSFailureCauses(Metric):
    """Causes of score-zero scenes: drivable area, at-fault collision (NC 0), both, other.

    As input to ``update``: as `PDMSMetrics`. ``compute`` returns the share of scored scenes
    with PDMS 0 (``zero_rate``), the share of those zero-score scenes per cause
    (``drivable_area``, ``collision``, ``both``, ``other``; NaN when none scored 0) and the
    counts ``num_zero`` and ``num_scored``.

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

    def __init__(self, proposal: int = 0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.proposal = int(proposal)
        for name in CAUSES:
            self.add_state(name, torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("num_zero", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("num_scored", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, result: Any) -> None:
        cols, failed = _columns(result, self.proposal)
        ok = ~failed
        causes = failure_causes(cols["nc"], cols["dac"], cols["pdms"])
        dev = self.num_zero.device
        for name, mask in causes.items():
            setattr(self, name, getattr(self, name) + (mask & ok).double().sum().to(dev))
        self.num_zero += ((cols["pdms"] == 0) & ok).double().sum().to(dev)
        self.num_scored += ok.double().sum().to(dev)

    def compute(self) -> dict[str, Tensor]:
        z = self.num_zero
        nan = torch.full_like(z, float("nan"))
        out = {name: torch.where(z > 0, getattr(self, name) / z.clamp(min=1), nan) for name in CAUSES}
        out["zero_rate"] = torch.where(self.num_scored > 0, z / self.num_scored.clamp(min=1), nan)
        out["num_zero"] = z
        out["num_scored"] = self.num_scored
        return out
