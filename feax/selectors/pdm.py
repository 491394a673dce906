"""ForecastPDMSelector: the PDM score of each candidate against a constant-velocity forecast of the t0 agents.

The scoring PDM-Closed uses to rank its own proposals (`shared/specs/pdms.md` 12.2.5-12.3), with
the learned planner's samples as the proposals: the agents are replaced by the forecast, each
candidate is simulated with the LQR tracker and bicycle model, scored with the v1 subscores,
and EP is normalised over the candidates (no reference trajectory, no logged future).
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from feax.scoring.pdm_closed import candidate_pdms, constant_velocity_forecast
from feax.scoring.simulator import NUM_STATES, track_plans
from feax.scoring.subscores import V1_WEIGHTS
from feax.selectors.base import SELECTORS, Selector
from feax.types import NUM_POSES, SceneBatch


@SELECTORS.register
class ForecastPDMSelector(Selector):
    """PDMS against a constant-velocity forecast of the t0 agents (the PDM-Closed ranking).

    Args:
        dtype: scoring precision, "float64" (the scorer's reference) or "float32".
        ep_weight, ttc_weight, comfort_weight: weights of the aggregate's weighted terms (v1: 5, 5, 2).
    """

    def __init__(
        self,
        dtype: Literal["float64", "float32"] = "float64",
        ep_weight: float = V1_WEIGHTS["ep"],
        ttc_weight: float = V1_WEIGHTS["ttc"],
        comfort_weight: float = V1_WEIGHTS["comfort"],
    ) -> None:
        super().__init__()
        if dtype not in ("float64", "float32"):
            raise ValueError(f"ForecastPDMSelector: dtype must be 'float64' or 'float32', got {dtype!r}")
        self.dtype = getattr(torch, dtype)
        self.weights = {"ep": float(ep_weight), "ttc": float(ttc_weight), "comfort": float(comfort_weight), "ddc": 0.0}

    @torch.no_grad()
    def forward(self, trajectories: Tensor, batch: SceneBatch) -> Tensor:
        """(B, G, 8, 3) candidates -> (B, G) PDMS in [0, 1]; non-finite candidates score -1."""
        B, G, H, D = trajectories.shape
        if H != NUM_POSES or D != 3 or B != batch.batch_size:
            raise ValueError(
                f"ForecastPDMSelector: trajectories must be (B={batch.batch_size}, G, {NUM_POSES}, 3), got {tuple(trajectories.shape)}"
            )
        finite = torch.isfinite(trajectories).flatten(2).all(-1)
        traj = torch.where(finite[..., None, None], trajectories, torch.zeros_like(trajectories)).to(self.dtype)
        forecast = constant_velocity_forecast(batch)
        states = track_plans(
            traj.reshape(B * G, H, 3),
            batch.ego_velocity.to(self.dtype).repeat_interleave(G, 0),
            batch.ego_acceleration.to(self.dtype).repeat_interleave(G, 0),
        ).reshape(B, G, NUM_STATES, -1)
        scores = candidate_pdms(forecast, states, self.weights).to(trajectories.dtype)
        return torch.where(finite, scores, torch.full_like(scores, -1.0))
