"""The planner hands its normaliser to the curvature regulariser's bf16 path; the state dict is unchanged."""

import torch

from feax.data.batch import collate_scenes
from feax.denoisers import MLPDenoiser
from feax.encoders import EgoStatusEncoder
from feax.planner import DiffusionPlanner
from feax.regularisers import AdaptiveCurvatureRegulariser
from feax.testing import straight_road_scene


def planner(reg):
    torch.manual_seed(0)
    return DiffusionPlanner(
        MLPDenoiser(width=16, depth=1, token_dim=16),
        encoders=[EgoStatusEncoder(out_dim=16, hidden=16)],
        regularisers=[reg],
    )


def test_planner_binds_its_normaliser_and_the_loss_runs():
    reg = AdaptiveCurvatureRegulariser(straight_through_bf16=True)
    p = planner(reg)
    assert reg._normalizer is p.normalizer
    assert set(p.state_dict()) == set(planner(AdaptiveCurvatureRegulariser()).state_dict())
    batch = collate_scenes([straight_road_scene("a", speed=0.0), straight_road_scene("b", speed=4.0)])
    terms = p.loss(batch, generator=torch.Generator().manual_seed(0))
    value = terms["loss/AdaptiveCurvatureRegulariser"]
    assert torch.isfinite(value) and value.dtype == torch.float32
    terms["loss"].backward()
    assert all(torch.isfinite(q.grad).all() for q in p.parameters() if q.grad is not None)
