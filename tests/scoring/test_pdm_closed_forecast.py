"""PDM-Closed's forecast and candidate ranking as public helpers (what ForecastPDMSelector uses).

The forecast is checked against hand-computed boxes (constant velocity along the box heading,
poses held for 0.2 s, an object overlapping the ego at t0 ignored, far objects dropped); the
ranking against the planner itself: the scores it gives PDM-Closed's own 15 proposals are the
planner's, bit for bit.
"""

import math

import torch

from feax.data.scene import collate_scenes
from feax.scoring.pdm_closed import candidate_pdms, constant_velocity_forecast, pdm_closed
from feax.scoring.simulator import initial_states, simulate
from feax.testing import AgentSpec, straight_road_scene
from feax.types import AgentType


def test_forecast_moves_agents_at_constant_velocity_and_drops_the_overlapping_and_far_ones():
    h = 0.3
    scene = straight_road_scene(
        "f",
        speed=5.0,
        agents=[
            AgentSpec(x=20.0, y=3.5, heading=h, speed=4.0, track_id=1),  # moving
            AgentSpec(x=1.5, y=0.0, speed=2.0, track_id=2),  # overlaps the ego at t0
            AgentSpec(x=150.0, y=0.0, speed=2.0, track_id=3),  # beyond 100 m
            AgentSpec(x=12.0, y=-3.5, type=AgentType.TRAFFIC_CONE, track_id=4),  # static
        ],
        x_max=200.0,
    )
    fb = constant_velocity_forecast(collate_scenes([scene]))
    assert fb.agent_boxes.dtype == torch.float64
    types = fb.agent_types[0].tolist()
    # navsim's map order: static objects first, then vehicles by distance to the ego centre
    assert types[0] == AgentType.TRAFFIC_CONE and types.count(AgentType.VEHICLE) == 2 and len(types) == 3
    cone, near, moving = 0, 1, 2  # the 150 m one is dropped
    valid = fb.agent_valid[0]
    assert valid[:, cone].all() and valid[:, moving].all() and not valid[:, near].any()  # overlapping: ignored
    moving_box = fb.agent_boxes[0, :, moving]
    for k in (0, 1, 2, 7, 50):
        t = (k // 2) * 2 * 0.1  # held for 0.2 s
        assert math.isclose(float(moving_box[k, 0]), 20.0 + 4.0 * math.cos(h) * t, abs_tol=1e-5)
        assert math.isclose(float(moving_box[k, 1]), 3.5 + 4.0 * math.sin(h) * t, abs_tol=1e-5)
    assert torch.equal(fb.agent_boxes[0, :, cone], fb.agent_boxes[0, :1, cone].expand(51, 5))  # static: still
    assert math.isclose(float(fb.agent_velocity[0, moving, 0]), 4.0, abs_tol=1e-5)
    assert float(fb.agent_velocity[0, cone].abs().sum()) == 0.0


def test_candidate_pdms_reproduces_the_planners_scores_of_its_proposals():
    scenes = [
        straight_road_scene("free", speed=8.0),
        straight_road_scene("lead", speed=8.0, agents=[AgentSpec(x=18.0, y=0.0, speed=2.0, track_id=1)]),
        straight_road_scene("stopped", speed=3.0, agents=[AgentSpec(x=9.0, y=0.0, track_id=1)]),
    ]
    out = pdm_closed(scenes)
    batch = collate_scenes(scenes)
    B, K = out.proposals.shape[:2]
    s0 = initial_states(batch.ego_velocity.double(), batch.ego_acceleration.double()).repeat_interleave(K, 0)
    states = simulate(s0, out.proposals.reshape(B * K, 41, 3)).reshape(B, K, 41, -1)
    scores = candidate_pdms(constant_velocity_forecast(batch), states)
    assert torch.equal(scores, out.scores)
    # not a degenerate case: the blocked scene's proposals all collide, the free road's do not
    assert scores[0].max() == 1.0 and scores[2].max() == 0.0 and not torch.equal(scores[0], scores[1])
