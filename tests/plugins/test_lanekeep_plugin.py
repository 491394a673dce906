"""The example plugin in plugins/feax-lanekeep: behaviour of its two components."""

import importlib.util
from pathlib import Path

import pytest
import torch

from feax.data.scene import collate_scenes
from feax.guidance import GuidanceContext
from feax.testing import straight_road_scene

ROOT = Path(__file__).resolve().parents[2] / "plugins" / "feax-lanekeep"


@pytest.fixture(scope="module")
def lanekeep():
    if importlib.util.find_spec("feax_lanekeep") is None:
        pytest.skip(f"feax-lanekeep is not installed (pip install -e {ROOT})")
    import feax_lanekeep

    return feax_lanekeep


def _batch():
    return collate_scenes([straight_road_scene("a", speed=8.0)])


def _straight(offset_y: float, v: float = 8.0, heading: float = 0.0):
    t = torch.arange(1, 9, dtype=torch.float64) * 0.5
    return torch.stack([v * t, torch.full_like(t, offset_y), torch.full_like(t, heading)], -1)


def test_lane_centre_guidance_pulls_towards_centerline(lanekeep):
    op = lanekeep.LaneCentreGuidance()
    ctx = GuidanceContext(batch=_batch(), scene_index=torch.zeros(3, dtype=torch.long))
    x0 = torch.stack([_straight(0.0), _straight(1.5), _straight(-1.5)]).requires_grad_(True)
    cost = op.cost(x0, ctx)
    assert cost[0] * 10 < cost[1]
    torch.testing.assert_close(cost[1], cost[2])  # symmetric about the centerline
    (grad,) = torch.autograd.grad(cost.sum(), x0)
    # descent moves the left plan right (-y) and the right plan left (+y)
    assert (grad[1, :, 1] > 0).all() and (grad[2, :, 1] < 0).all()
    # a misaligned heading costs more than an aligned one at the same position
    tilted = op.cost(
        _straight(0.0, heading=0.3)[None], ctx.__class__(batch=ctx.batch, scene_index=torch.zeros(1, dtype=torch.long))
    )
    assert tilted.item() > cost[0].item()


def test_progress_comfort_reward_prefers_progress_and_penalises_jerk(lanekeep):
    reward = lanekeep.ProgressComfortReward()
    fast, slow = _straight(0.0, v=8.0), _straight(0.0, v=4.0)
    jerky = fast.clone()
    jerky[3:, 0] += torch.tensor([0.0, 3.0, 0.0, 3.0, 0.0], dtype=jerky.dtype)  # same end, speed oscillates
    plans = torch.stack([fast, slow, jerky])[None].float()
    progress_only = lanekeep.ProgressComfortReward(comfort_weight=0.0)(plans, _batch())
    torch.testing.assert_close(progress_only, torch.tensor([[1.0, 0.5, 1.0]]))  # 32 m, 16 m, 32 m
    r = reward(plans, _batch())
    assert r.shape == (1, 3)
    assert r[0, 0].item() == pytest.approx(1.0, abs=1e-6)  # best progress, smooth at the t0 speed
    # the slow plan drops from 8 to 4 m/s in 0.5 s: jerk 16 m/s^3 at one point
    assert r[0, 1].item() == pytest.approx(0.5 - 0.5 * ((16 - 4.13) / 4.13) / 7, abs=1e-4)
    assert r[0, 2] < r[0, 0]


def test_progress_below_threshold_is_not_normalised(lanekeep):
    reward = lanekeep.ProgressComfortReward(min_progress_m=5.0)
    crawl = _straight(0.0, v=0.5)  # 2 m in 4 s
    still = _straight(0.0, v=0.0)
    r = reward(torch.stack([crawl, still])[None].float(), collate_scenes([straight_road_scene("s", speed=0.0)]))
    torch.testing.assert_close(r, torch.ones(1, 2))
