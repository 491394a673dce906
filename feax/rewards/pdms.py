"""PDMSReward: R_task of GRPO, the PDM score of each rollout from the batched scorer.

The authors' training scorer (`shared/specs/feaxdrive.md` section 6) re-weights the weighted
terms (EP 10, TTC 5, comfort 10) and adds a seventh comfort check: every simulated 10 Hz state
satisfies the adaptive curvature bound of section 4.2 (the shared estimator). Plain GRPO in
ReCogDrive's code weights them EP 10, TTC 5, comfort 2, with no curvature check. Evaluation
always uses the standard v1 scorer; only training rewards use these weights.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from feax.geometry.curvature import A_LAT_MAX, KAPPA_GEO, curvature_profile
from feax.rewards.base import REWARDS, Reward
from feax.scoring.pdm import V1_WEIGHTS, PDMScorer, aggregate
from feax.types import AGENT_DT, SceneBatch


@REWARDS.register
class PDMSReward(Reward):
    """PDMS of the proposals, with configurable weights and the curvature comfort check.

    Args:
        weight: multiplier in the summed reward.
        ep_weight, ttc_weight, comfort_weight, ddc_weight: weights of the weighted terms
            (authors' FA-GRPO training scorer: 10, 5, 10, 0; v1 evaluation: 5, 5, 2, 0).
        curvature_comfort: AND the adaptive-curvature check on the simulated states into comfort.
        kappa_geo, a_lat_max: bounds of that check (1/m, m/s^2).
        dtype: scorer precision; float32 is enough for a reward and faster than the
            evaluation's float64.
        device: where to score (default: the batch's device).
        cache_references: keep the PDM-Closed reference of every scene token scored (EP is
            normalised by it). Scenes without a stored reference (the synthetic train split by
            default) otherwise pay the PDM-Closed planner on every visit, which costs tens of
            times the scoring itself; precomputing it (`feax reference` on the train split) is
            cheaper still for a one-epoch run.

    Diagnostics (each (B, G)): nc, dac, ddc, ttc, ep, comfort (after the curvature check), pdms
    (training weights), pdms_v1 (the evaluation weights, same subscores but comfort without the
    curvature check), sim_curvature_violation.
    """

    def __init__(
        self,
        weight: float = 1.0,
        ep_weight: float = 10.0,
        ttc_weight: float = 5.0,
        comfort_weight: float = 10.0,
        ddc_weight: float = 0.0,
        curvature_comfort: bool = True,
        kappa_geo: float = KAPPA_GEO,
        a_lat_max: float = A_LAT_MAX,
        dtype: Literal["float64", "float32"] = "float32",
        device: str | None = None,
        cache_references: bool = True,
    ) -> None:
        super().__init__(weight)
        self.cache_references = cache_references
        self._references: dict[str, Tensor] = {}
        self.weights = {
            "ep": float(ep_weight),
            "ttc": float(ttc_weight),
            "comfort": float(comfort_weight),
            "ddc": float(ddc_weight),
        }
        self.scorer = PDMScorer(dtype=dtype, weights=self.weights, nan_policy="fail", device=device)
        self.curvature_comfort = curvature_comfort
        self.kappa_geo = float(kappa_geo)
        self.a_lat_max = float(a_lat_max)

    def _with_references(self, batch: SceneBatch) -> SceneBatch:
        """The batch with every scene's PDM-Closed reference filled in (from the cache when known)."""
        if not self.cache_references or bool(batch.has_reference.all()):
            return batch
        ref = batch.reference_trajectory.clone()
        has = batch.has_reference.clone().bool()
        for i, tok in enumerate(batch.tokens):
            if not has[i] and tok in self._references:
                ref[i] = self._references[tok].to(ref)
                has[i] = True
        if not bool(has.all()):
            filled = self.scorer.reference_poses(batch.replace(reference_trajectory=ref, has_reference=has))
            for i in torch.nonzero(~has).flatten().tolist():
                self._references[batch.tokens[i]] = filled[i].detach().cpu()
            ref = filled.to(ref)
        return batch.replace(reference_trajectory=ref, has_reference=torch.ones_like(batch.has_reference))

    @torch.no_grad()
    def forward(self, trajectories: Tensor, batch: SceneBatch) -> Tensor:
        batch = self._with_references(batch)
        res = self.scorer.score(batch, trajectories.detach())
        base_comfort = res.comfort
        comfort = base_comfort
        # the check needs the simulated states, which only exist after scoring: AND it into
        # comfort and re-aggregate (equal to passing it as `extra_comfort`, one simulation)
        viol = curvature_profile(
            res.states[..., :2], dt=AGENT_DT, kappa_geo=self.kappa_geo, a_lat_max=self.a_lat_max
        ).violation
        if self.curvature_comfort:
            comfort = base_comfort * (~viol).to(base_comfort.dtype)
        pdms = aggregate(res.nc, res.dac, res.ddc, res.ttc, res.ep, comfort, self.weights)
        out_dtype = trajectories.dtype if trajectories.is_floating_point() else torch.float32
        self.diagnostics = {
            "nc": res.nc,
            "dac": res.dac,
            "ddc": res.ddc,
            "ttc": res.ttc,
            "ep": res.ep,
            "comfort": comfort,
            "pdms": pdms,
            "pdms_v1": aggregate(res.nc, res.dac, res.ddc, res.ttc, res.ep, base_comfort, V1_WEIGHTS),
            "sim_curvature_violation": viol.to(pdms.dtype),
        }
        self.diagnostics = {k: v.to(trajectories.device, out_dtype) for k, v in self.diagnostics.items()}
        return pdms.to(trajectories.device, out_dtype)
