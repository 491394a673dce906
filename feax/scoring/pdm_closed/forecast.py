"""PDM-Closed's view of the other road users and its ranking of candidates.

The constant-velocity forecast of the t0 detections and the PDMS of K candidates per scene with
EP normalised over the candidates (`shared/specs/pdms.md` 12.2.5-12.3). The planner ranks its 15
IDM proposals with them; a selector (`feax.selectors.ForecastPDMSelector`) ranks a learned
planner's samples with the same two functions.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from feax.data.batch import uncollate
from feax.scoring.pdm_closed.constants import DT, FORECAST_HOLD
from feax.scoring.pdm_closed.geometry import _pad
from feax.scoring.pdm_closed.prepare import _forecast
from feax.scoring.subscores import V1_WEIGHTS, aggregate, normalise_progress, score_states
from feax.types import NUM_AGENT_STEPS, SceneBatch


class _Forecasts:
    """The forecast objects of B scenes, padded to (B, N) (type -1 marks padding).

    Args:
        fcs: per scene the `_forecast` tuple (boxes0 (n, 5), dxy (n, 2), types (n,), speed (n,),
            collided (n,) bool).
    """

    def __init__(self, fcs: Sequence[tuple[np.ndarray, ...]]) -> None:
        t = torch.from_numpy
        self.B = len(fcs)
        self.N = max([len(f[2]) for f in fcs] + [0])
        self.boxes0 = t(_pad([f[0] for f in fcs], (5,)))
        self.dxy = t(_pad([f[1] for f in fcs], (2,)))
        self.types = t(_pad([f[2] for f in fcs], (), fill=-1, dtype=np.int64))
        self.speed = t(_pad([f[3] for f in fcs], ()))
        self.collided = t(_pad([f[4] for f in fcs], (), dtype=bool))
        self.mask = self.types >= 0


def _forecast_batch(batch: SceneBatch, fc: _Forecasts) -> SceneBatch:
    """The scenes with their agents replaced by the forecast (what candidates are scored on)."""
    B, N = fc.B, fc.N
    step_map = torch.arange(NUM_AGENT_STEPS) // FORECAST_HOLD
    dt = (step_map * FORECAST_HOLD).double() * DT
    boxes = fc.boxes0[:, None].repeat(1, NUM_AGENT_STEPS, 1, 1)  # (B, 51, N, 5)
    boxes[..., 0] = boxes[..., 0] + dt[None, :, None] * fc.dxy[:, None, :, 0]
    boxes[..., 1] = boxes[..., 1] + dt[None, :, None] * fc.dxy[:, None, :, 1]
    valid = (
        (fc.mask & ~fc.collided)[:, None].expand(B, NUM_AGENT_STEPS, N).clone()
    )  # the collided set is ignored throughout
    vel = torch.zeros(B, N, 2, dtype=torch.float64)
    vel[..., 0] = fc.speed
    return batch.replace(
        agent_boxes=boxes,
        agent_valid=valid,
        agent_types=fc.types.clone(),
        agent_velocity=vel,
        agent_ids=torch.zeros(B, N, dtype=torch.long),
        agent_mask=fc.mask.clone(),
    )


def constant_velocity_forecast(batch: SceneBatch) -> SceneBatch:
    """The batch with its agents replaced by PDM-Closed's constant-velocity forecast of the t0 detections.

    Only t0 information is used (boxes, velocities, types; pdms.md 12.2.5): the objects within
    100 m (capped per type), static ones held still, poses held for 0.2 s, objects overlapping
    the ego at t0 ignored. No centerline is needed. The agent arrays are float64; every other
    field is the batch's; all on the batch's device.

    Args:
        batch: B scenes.

    Returns:
        the B scenes with agents (B, 51, N, 5) boxes, (B, 51, N) valid, (B, N, 2) velocity
        (speed along the box heading), (B, N) types and mask.
    """
    cpu = batch.to(device="cpu")
    return _forecast_batch(cpu, _Forecasts([_forecast(s) for s in uncollate(cpu)])).to(device=batch.device)


def candidate_pdms(forecast: SceneBatch, states: Tensor, weights: Mapping[str, float] | None = None) -> Tensor:
    """PDMS of K simulated candidates per scene against a forecast, EP normalised over the candidates.

    How PDM-Closed ranks its proposals (pdms.md 12.3): no reference trajectory; the best
    NC x DAC-masked progress among the K candidates is the EP denominator.

    Args:
        forecast: B scenes whose agents are the forecast (`constant_velocity_forecast`).
        states: (B, K, 41, 11) simulated candidate states (`feax.scoring.simulator.simulate`).
        weights: aggregation weights (default: v1).

    Returns:
        (B, K) PDMS in [0, 1].
    """
    m = score_states(forecast, states)
    mult = m["nc"] * m["dac"]
    best = (m["progress_m"] * mult).amax(1, keepdim=True)
    ep = normalise_progress(m["progress_m"], mult, best, torch.ones_like(best))
    return aggregate(
        m["nc"], m["dac"], m["ddc"], m["ttc"], ep, m["comfort"], V1_WEIGHTS if weights is None else weights
    )
