"""Contract suites for set-valued inputs and for the selector kind, parametrised over every registered component.

Encoders: a padded element (a batch-mate with more polygons, vertices and agents) changes no
real token of a scene, permuting a scene's agents changes only the order of its tokens (as a
set they are equal), and the output is deterministic. Selectors: (B, G) finite scores,
deterministic, invariant to agent order, blind to the logged future, and resolvable by short
class name like every other kind.
"""

import numpy as np
import torch
from jsonargparse import ArgumentParser

from feax.data.raster import RasterConfig, bev_raster
from feax.data.scene import collate_scenes
from feax.registry import registries
from feax.testing import AgentSpec, straight_road_scene
from feax.types import AgentType

from .conftest import BEV_CHANNELS, FEATURE_SHAPE

RASTER = RasterConfig(
    x_min=-16.0,
    x_max=47.0,
    y_min=-31.5,
    y_max=31.5,
    resolution_m=1.0,
    channels=["drivable", "lane_boundaries", "agents", "ego"],
)
assert len(RASTER.channels) == BEV_CHANNELS


def _scene(token, agents, num_lanes=2):
    return straight_road_scene(token, speed=6.0, num_lanes=num_lanes, agents=agents)


AGENTS = [
    AgentSpec(18.0, 0.0, speed=4.0),
    AgentSpec(-9.0, 3.5, speed=7.0),
    AgentSpec(33.0, 3.6, type=AgentType.TRAFFIC_CONE, length=0.5, width=0.5),
    AgentSpec(11.0, -1.0, heading=1.2, speed=1.2, type=AgentType.PEDESTRIAN, length=0.6, width=0.6),
]


def _batch(scenes):
    """Collate with the extras every built-in encoder reads, each a function of its own scene only."""
    b = collate_scenes(scenes)
    b.extras["bev"] = torch.from_numpy(np.stack([bev_raster(s, RASTER) for s in scenes]))
    feats, masks = [], []
    for s in scenes:
        g = torch.Generator().manual_seed(sum(map(ord, s.token)))
        n = FEATURE_SHAPE[0] - (s.num_agents % 3)  # ragged feature counts, padded below
        feats.append(
            torch.cat(
                [torch.randn(n, FEATURE_SHAPE[1], generator=g), torch.zeros(FEATURE_SHAPE[0] - n, FEATURE_SHAPE[1])]
            )
        )
        masks.append(torch.arange(FEATURE_SHAPE[0]) < n)
    b.extras["features"] = torch.stack(feats)
    b.extras["features_mask"] = torch.stack(masks)
    return b


def _real_tokens(enc, batch, i):
    with torch.no_grad():
        tokens = enc(batch)[i]
        mask = enc.token_mask(batch)
    return tokens if mask is None else tokens[mask[i]]


def _as_set(tokens):
    """Rows sorted by a fixed random projection: equal as multisets <=> equal after sorting."""
    key = tokens.double() @ torch.randn(
        tokens.shape[-1], generator=torch.Generator().manual_seed(7), dtype=torch.float64
    )
    return tokens[torch.argsort(key)]


# ------------------------------------------------------------------------------- encoders
def test_encoder_padded_elements_change_nothing(encoder_name, build):
    enc = build("encoders", encoder_name).eval()
    small = _scene("small", AGENTS[:1], num_lanes=1)
    big = _scene("big", AGENTS + [AgentSpec(5.0 * i, 3.5 * (i % 3), speed=float(i)) for i in range(2, 9)], num_lanes=4)
    alone = _real_tokens(enc, _batch([small]), 0)
    padded = _real_tokens(enc, _batch([small, big]), 0)
    assert alone.shape == padded.shape
    torch.testing.assert_close(padded, alone, atol=1e-5, rtol=1e-5)


def test_encoder_agent_permutation_changes_nothing(encoder_name, build):
    enc = build("encoders", encoder_name).eval()
    sc = _scene("perm", AGENTS)
    order = [3, 1, 0, 2]
    perm = _scene("perm", [AGENTS[i] for i in order])
    a = _real_tokens(enc, _batch([sc]), 0)
    b = _real_tokens(enc, _batch([perm]), 0)
    torch.testing.assert_close(_as_set(a), _as_set(b), atol=1e-5, rtol=1e-5)


# ------------------------------------------------------------------------------- selectors
def _plans():
    t = torch.arange(1, 9, dtype=torch.float32) * 0.5
    plans = [
        torch.stack([v * t, d * t**2, torch.atan(2 * d * t / max(v, 0.1))], -1)
        for v, d in ((6.0, 0.0), (3.0, 0.0), (8.0, 0.15), (6.0, -0.1))
    ]
    return torch.stack(plans)[None].repeat(2, 1, 1, 1)  # (B=2, G=4, 8, 3)


def test_selector_contract(selector_name, build):
    sel = build("selectors", selector_name)
    b = collate_scenes([_scene("s0", AGENTS), _scene("s1", AGENTS[:2], num_lanes=3)])
    plans = _plans()
    scores = sel(plans, b)
    assert scores.shape == plans.shape[:2] and scores.is_floating_point() and torch.isfinite(scores).all()
    torch.testing.assert_close(scores, sel(plans, b))
    # agent order
    order = [2, 0, 3, 1]
    pb = collate_scenes([_scene("s0", [AGENTS[i] for i in order]), _scene("s1", AGENTS[:2][::-1], num_lanes=3)])
    torch.testing.assert_close(sel(plans, pb), scores)
    # the logged future (agents after t0, the expert) is never read
    fb = collate_scenes([_scene("s0", AGENTS), _scene("s1", AGENTS[:2], num_lanes=3)])
    fb.agent_boxes[:, 1:, :, :2] += 7.0
    fb.expert_future += 2.0
    torch.testing.assert_close(sel(plans, fb), scores)


def test_every_selector_resolves_in_the_il_module_config():
    """`model.init_args.selector: <ShortName>` parses in the ILModule signature."""
    from feax.modules.il import ILModule

    parser = ArgumentParser(exit_on_error=False)
    parser.add_class_arguments(ILModule, "model", skip={"planner"})
    for name in registries()["selectors"].list():
        cfg = parser.parse_args([f"--model.selector={name}"])
        assert cfg.model.selector.class_path.endswith(name)
