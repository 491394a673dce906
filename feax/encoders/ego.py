"""EgoStatusEncoder and the ego-status feature vector every denoiser is conditioned on."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from feax.encoders.base import ENCODERS, SceneEncoder
from feax.types import NUM_HISTORY, SceneBatch

EGO_DIM = 4 + 2 + 2 + NUM_HISTORY * 3  # command, velocity, acceleration, history poses: 20


def ego_status_features(
    batch: SceneBatch,
    velocity_scale: float = 10.0,
    acceleration_scale: float = 3.0,
    position_scale: float = 20.0,
    acceleration_range: tuple[float, float] | None = None,
) -> Tensor:
    """The ego-status vector: [command one-hot (4), v / vs (2), a / as (2), history (4 x 3)].

    History xy are divided by `position_scale` (m) and headings kept in radians, so every
    feature is O(1) for ordinary driving.

    Args:
        acceleration_range: (low, high) m/s^2 the longitudinal acceleration is clamped to before
            scaling (the training data's range: recorded accelerations are differentiated
            positions and reach values no generated expert has); None keeps it as it is.

    Returns:
        (B, 20) float features.
    """
    hist = batch.ego_history.clone()  # (B, 4, 3)
    hist[..., :2] = hist[..., :2] / position_scale
    acc = batch.ego_acceleration
    if acceleration_range is not None:
        acc = torch.stack([acc[:, 0].clamp(float(acceleration_range[0]), float(acceleration_range[1])), acc[:, 1]], -1)
    return torch.cat(
        [
            batch.driving_command,
            batch.ego_velocity / velocity_scale,
            acc / acceleration_scale,
            hist.flatten(1),
        ],
        -1,
    )


@ENCODERS.register
class EgoStatusEncoder(SceneEncoder):
    """One scene token from the ego status (an MLP over `ego_status_features`).

    Useful alone (a map-blind planner) or next to a BEV / VLM encoder.

    Args:
        out_dim: token width C.
        hidden: hidden width of the MLP.
        velocity_scale, acceleration_scale, position_scale: feature scales (m/s, m/s^2, m).
    """

    def __init__(
        self,
        out_dim: int = 128,
        hidden: int = 128,
        velocity_scale: float = 10.0,
        acceleration_scale: float = 3.0,
        position_scale: float = 20.0,
    ) -> None:
        super().__init__()
        self.out_dim = out_dim
        self.scales = (float(velocity_scale), float(acceleration_scale), float(position_scale))
        self.mlp = nn.Sequential(nn.Linear(EGO_DIM, hidden), nn.SiLU(), nn.Linear(hidden, out_dim))

    def forward(self, batch: SceneBatch) -> Tensor:
        """Returns (B, 1, C)."""
        return self.mlp(ego_status_features(batch, *self.scales))[:, None]
