"""Fixtures of the contract suites: one hand-built batch and per-component constructor settings.

A component that constructs with its defaults needs nothing here; one with required
arguments (or special inputs) gets an entry in SETTINGS, keyed by class name. Never branch on
the class inside a test.
"""

import pytest
import torch

import feax.components  # noqa: F401  (built-ins register first, as in the CLI)
from feax.data.scene import collate_scenes
from feax.registry import load_plugins, registries
from feax.testing import AgentSpec, straight_road_scene
from feax.types import AgentType

load_plugins()  # installed plugins get the same contract tests as built-ins

# class name -> constructor kwargs
SETTINGS: dict[str, dict] = {
    "BEVRasterEncoder": {"in_channels": 4},
    "CachedFeatureEncoder": {"in_dim": 32},  # width of FEATURE_SHAPE below
}
BEV_CHANNELS = 4
FEATURE_SHAPE = (6, 32)  # cached VLM features (S, C) per scene


_ARG_TO_KIND = {
    "guidance_name": "guidance",
    "regulariser_name": "regularisers",
    "reward_name": "rewards",
    "sampler_name": "samplers",
    "encoder_name": "encoders",
    "denoiser_name": "denoisers",
    "selector_name": "selectors",
}


def pytest_generate_tests(metafunc):
    """Parametrise `<kind>_name` arguments over every registered component of that kind."""
    for arg, kind in _ARG_TO_KIND.items():
        if arg in metafunc.fixturenames:
            names = registries()[kind].list()
            metafunc.parametrize(arg, names, ids=names)


@pytest.fixture
def build():
    """build(kind, name) -> a seeded instance with the SETTINGS of that class."""

    def make(kind: str, name: str):
        torch.manual_seed(0)
        return registries()[kind].build(name, **SETTINGS.get(name, {}))

    return make


@pytest.fixture
def settings():
    return SETTINGS


@pytest.fixture
def batch():
    scenes = [
        straight_road_scene(
            "c0",
            speed=8.0,
            agents=[
                AgentSpec(25.0, 0.0, speed=4.0),
                AgentSpec(40.0, 3.5, type=AgentType.TRAFFIC_CONE, length=0.5, width=0.5),
            ],
        ),
        straight_road_scene("c1", speed=2.0, num_lanes=3, agents=[AgentSpec(12.0, 0.0)]),
    ]
    b = collate_scenes(scenes)
    g = torch.Generator().manual_seed(0)
    b.extras["bev"] = torch.rand(2, BEV_CHANNELS, 64, 64, generator=g)
    b.extras["features"] = torch.randn(2, *FEATURE_SHAPE, generator=g)
    b.extras["features_mask"] = torch.ones(2, FEATURE_SHAPE[0], dtype=torch.bool)
    return b


@pytest.fixture
def trajectories():
    """(B=2, G=3, H=8, 3) plausible plans: straight, a gentle left drift, a slow one."""
    t = torch.arange(1, 9, dtype=torch.float32) * 0.5
    plans = []
    for v, drift in ((8.0, 0.0), (7.0, 0.08), (3.0, -0.02)):
        x = v * t
        y = drift * x**2 / 10
        h = torch.atan2(2 * drift * x / 10, torch.ones_like(x))
        plans.append(torch.stack([x, y, h], -1))
    one = torch.stack(plans)  # (3, 8, 3)
    return torch.stack([one, one * torch.tensor([0.5, 1.0, 1.0])])
