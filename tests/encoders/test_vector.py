"""Vector scene elements (feax.data.vector) and VectorSceneEncoder, against hand-computed geometry."""

import math

import numpy as np
import pytest
import torch

from feax.data.scene import collate_scenes
from feax.data.vector import (
    AGENT_TYPE_OFFSET,
    MAP_ELEMENT_TYPES,
    ROUTE_CENTERLINE_TYPE,
    piece_samples,
    polyline_table,
    sample_polylines,
    vector_elements,
)
from feax.denoisers import DiTDenoiser
from feax.encoders import VectorSceneEncoder
from feax.planner import DiffusionPlanner
from feax.testing import AgentSpec, straight_road_scene
from feax.types import AgentType


def _pieces(vertices, closed, spacing, q):
    v = torch.as_tensor(np.asarray(vertices, np.float32))[None, None]
    table = polyline_table(v, torch.tensor([[len(vertices)]]), closed, spacing, q)
    J = int(table.num_pieces.max())
    piece = torch.arange(J)[None]
    row = torch.zeros_like(piece)
    s, mask = piece_samples(table, row, piece, q)
    pts, tan = sample_polylines(table, row[..., None].expand_as(s), s)
    return table, pts[0], tan[0], mask[0]


def test_square_ring_resampled_in_shared_end_pieces():
    # 10 m square, counter-clockwise: perimeter 40 m, 2 m spacing -> 21 samples, pieces of 5
    table, pts, tan, mask = _pieces([[0, 0], [10, 0], [10, 10], [0, 10]], True, 2.0, 5)
    assert table.length.item() == pytest.approx(40.0)
    assert table.num_samples.item() == 21 and table.num_pieces.item() == 5
    torch.testing.assert_close(pts[0], torch.tensor([[0.0, 0], [2, 0], [4, 0], [6, 0], [8, 0]]))
    torch.testing.assert_close(tan[0], torch.tensor([[1.0, 0]] * 5))
    torch.testing.assert_close(pts[1, 0], pts[0, -1])  # neighbours share an end point
    torch.testing.assert_close(pts[1, 1:4], torch.tensor([[10.0, 0], [10, 2], [10, 4]]))
    # the last piece holds samples 16..20; sample 20 is the start vertex again
    assert mask[4].all()
    torch.testing.assert_close(pts[4, -1], torch.tensor([0.0, 0.0]))
    torch.testing.assert_close(tan[4, -1], torch.tensor([0.0, -1.0]))


def test_open_polyline_matches_numpy_interpolation():
    rng = np.random.default_rng(0)
    xy = np.cumsum(rng.uniform(0.3, 3.0, size=(12, 2)), 0)
    table, pts, tan, mask = _pieces(xy, False, 1.5, 6)
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    cum = np.concatenate([[0], np.cumsum(seg)])
    n = int(math.ceil(cum[-1] / 1.5)) + 1
    s = np.linspace(0, cum[-1], n)
    want = np.stack([np.interp(s, cum, xy[:, 0]), np.interp(s, cum, xy[:, 1])], -1)
    # flatten the pieces back to the sample sequence (each piece after the first repeats one point)
    got = [pts[0, :1].numpy()] + [pts[j, 1:].numpy() for j in range(pts.shape[0])]
    got_mask = [mask[0, :1].numpy()] + [mask[j, 1:].numpy() for j in range(pts.shape[0])]
    got = np.concatenate(got)[np.concatenate(got_mask)]
    np.testing.assert_allclose(got, want, atol=1e-4)
    # the masked tail of the last piece repeats the final sample (max-pooling needs no mask)
    last = pts[-1][~mask[-1]]
    if len(last):
        np.testing.assert_allclose(last.numpy(), np.repeat(want[-1:], len(last), 0), atol=1e-4)


def test_clockwise_rings_get_interior_on_the_left():
    sc = straight_road_scene("cw", num_lanes=1)
    # the ROADBLOCK ring of straight_road_scene is counter-clockwise; reverse it
    ccw = collate_scenes([sc])
    ring = sc.polygon(0).copy()
    sc.polygon_vertices[sc.polygon_offsets[0] : sc.polygon_offsets[1]] = ring[::-1]
    cw = collate_scenes([sc])
    for b in (ccw, cw):
        el = vector_elements(b, max_route_elements=0, max_map_elements=200, max_agents=0)
        types = el.map_types[0]
        keep = el.map_mask[0] & (types == MAP_ELEMENT_TYPES.index("roadblock_edge"))
        pts = el.map_points[0][keep][..., :2] * 30.0
        tan = el.map_points[0][keep][..., 2:4]
        # on the bottom edge (y = -1.75) the interior (y > -1.75) is to the left: tangent +x
        bottom = (pts[..., 1] + 1.75).abs() < 1e-3
        bottom &= (pts[..., 0] > -29) & (pts[..., 0] < 149)
        assert bottom.any()
        assert (tan[bottom][:, 0] > 0.99).all()


def _scene_with_agents(token="a", agents=None, num_lanes=2):
    agents = (
        agents
        if agents is not None
        else [
            AgentSpec(20.0, 0.0, speed=5.0),
            AgentSpec(-12.0, 3.5, heading=0.1, speed=8.0, type=AgentType.BICYCLE, length=1.8, width=0.7),
            AgentSpec(45.0, 3.5, type=AgentType.TRAFFIC_CONE, length=0.5, width=0.5),
            AgentSpec(200.0, 0.0, speed=3.0),  # beyond max_distance_m
        ]
    )
    return straight_road_scene(token, speed=6.0, num_lanes=num_lanes, agents=agents)


def test_elements_types_order_and_agent_features():
    b = collate_scenes([_scene_with_agents()])
    el = vector_elements(b, max_route_elements=4, max_map_elements=16, max_agents=5, max_distance_m=80.0)
    # route slots first, all route centerline pieces along y = 0 in the direction of travel
    assert (el.map_types[0, :4] == ROUTE_CENTERLINE_TYPE).all() and el.map_mask[0, :4].all()
    route_pts = el.map_points[0, :4][el.map_point_mask[0, :4]]
    assert route_pts[:, 1].abs().max() < 1e-6 and (route_pts[:, 2] == 1).all()
    # map slots sorted by the distance of the piece middle to the rear axle
    centre = el.map_centre[0, 4:][el.map_mask[0, 4:]][:, :2] * 30.0
    d = centre.norm(dim=-1)
    assert (d[1:] >= d[:-1] - 2.0).all()  # piece middle vs point centroid differ by < a piece
    # the route lane is marked (lane 100 is on the route in straight_road_scene)
    assert (el.map_types[0, 4:] == MAP_ELEMENT_TYPES.index("route_lane_boundary")).any()
    assert (el.map_types[0, 4:] == MAP_ELEMENT_TYPES.index("lane_boundary")).any()
    # agents: the 200 m one is dropped, the rest nearest first: bicycle (12.4 m), car (20 m), cone (45.1 m)
    assert el.agent_mask[0].tolist() == [True, True, True, False, False]
    assert el.agent_types[0, :3].tolist() == [
        AGENT_TYPE_OFFSET + AgentType.BICYCLE,
        AGENT_TYPE_OFFSET + AgentType.VEHICLE,
        AGENT_TYPE_OFFSET + AgentType.TRAFFIC_CONE,
    ]
    car = el.agent_features[0, 1]
    torch.testing.assert_close(car[:2], torch.tensor([20.0, 0.0]) / 30.0)
    torch.testing.assert_close(car[2:4], torch.tensor([1.0, 0.0]))
    torch.testing.assert_close(car[4:6], torch.tensor([4.5, 1.9]) / 5.0)
    torch.testing.assert_close(car[6:9], torch.tensor([0.5, 0.0, 0.5]))
    torch.testing.assert_close(car[9:11], torch.tensor([20.0 + 2.25, 0.95]) / 30.0)  # front-left corner
    torch.testing.assert_close(car[17:19], torch.tensor([25.0, 0.0]) / 30.0)  # constant velocity at 1 s
    torch.testing.assert_close(car[23:25], torch.tensor([40.0, 0.0]) / 30.0)  # ... at 4 s
    assert (el.agent_features[0, 3:] == 0).all()


def test_elements_use_nothing_from_the_future():
    b = collate_scenes([_scene_with_agents()])
    el = vector_elements(b)
    b2 = collate_scenes([_scene_with_agents()])
    b2.agent_boxes[:, 1:] += torch.randn(b2.agent_boxes[:, 1:].shape)
    b2.expert_future += 3.0
    el2 = vector_elements(b2)
    for name in el.__dataclass_fields__:
        assert torch.equal(getattr(el, name), getattr(el2, name)), name


def test_agent_invalid_at_t0_is_ignored():
    sc = _scene_with_agents()
    sc.agent_valid[0, 0] = False  # the car appears only later
    el = vector_elements(collate_scenes([sc]), max_agents=5)
    assert el.agent_mask[0].sum() == 2
    assert AGENT_TYPE_OFFSET + AgentType.VEHICLE not in el.agent_types[0, :2].tolist()


def _encoder(**kw):
    torch.manual_seed(0)
    return VectorSceneEncoder(
        out_dim=32, hidden=16, max_map_elements=24, max_route_elements=4, max_agents=6, **kw
    ).eval()


@pytest.mark.parametrize("num_layers", [0, 1])
def test_batch_padding_changes_nothing(num_layers):
    """A scene encodes the same alone and next to a larger scene (more polygons, agents, vertices)."""
    enc = _encoder(num_layers=num_layers)
    small = _scene_with_agents("small", num_lanes=1, agents=[AgentSpec(15.0, 0.0, speed=3.0)])
    big = _scene_with_agents(
        "big", num_lanes=4, agents=[AgentSpec(10.0 + 5 * i, 3.5 * (i % 3), speed=i) for i in range(9)]
    )
    with torch.no_grad():
        alone = enc(collate_scenes([small]))
        m_alone = enc.token_mask(collate_scenes([small]))
        pair = collate_scenes([small, big])
        both = enc(pair)
        m_both = enc.token_mask(pair)
    assert torch.equal(m_alone[0], m_both[0])
    torch.testing.assert_close(both[0], alone[0], atol=1e-5, rtol=1e-5)
    assert (both[0][~m_both[0]] == 0).all()


def test_padded_elements_change_nothing_in_the_planner():
    """Free slots (masked tokens) do not move the planner's output: more slots, same plan."""
    torch.manual_seed(0)
    den = DiTDenoiser(width=32, depth=2, heads=2, token_dim=32)
    for p in den.parameters():  # the zero-initialised adaLN output would hide any difference
        torch.nn.init.normal_(p, std=0.2)
    b = collate_scenes([_scene_with_agents("x", agents=[AgentSpec(15.0, 0.0, speed=3.0)])])
    outs = []
    for max_agents in (1, 6):  # one agent: 0 or 5 padded agent slots
        torch.manual_seed(1)
        enc = VectorSceneEncoder(
            out_dim=32, hidden=16, max_map_elements=24, max_route_elements=4, max_agents=max_agents
        )
        planner = DiffusionPlanner(den, [enc], normalization="navsim")
        noise = planner.initial_noise(b, 2, seed=0)
        outs.append(planner.sample(b, 2, noise=noise))
    torch.testing.assert_close(outs[0], outs[1], atol=1e-5, rtol=1e-5)


def test_permuting_agents_and_polygons_changes_nothing():
    enc = _encoder(num_layers=1)
    sc = _scene_with_agents()
    perm = _scene_with_agents()
    order = [2, 0, 3, 1]
    for name in ("agent_types", "agent_velocity", "agent_ids"):
        setattr(perm, name, getattr(sc, name)[order].copy())
    perm.agent_boxes = sc.agent_boxes[:, order].copy()
    perm.agent_valid = sc.agent_valid[:, order].copy()
    # polygons reversed in order (lanes first, roadblock last)
    idx = list(range(sc.num_polygons))[::-1]
    rings = [sc.polygon(i) for i in idx]
    perm.polygon_vertices = np.concatenate(rings)
    perm.polygon_offsets = np.concatenate([[0], np.cumsum([len(r) for r in rings])]).astype(np.int64)
    perm.polygon_types = sc.polygon_types[idx].copy()
    perm.polygon_ids = sc.polygon_ids[idx].copy()
    with torch.no_grad():
        a, b = enc(collate_scenes([sc])), enc(collate_scenes([perm]))
    torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


def test_deterministic_and_gradients():
    enc = _encoder()
    b = collate_scenes([_scene_with_agents("p"), straight_road_scene("q", speed=2.0)])
    out = enc(b)
    assert out.shape == (2, 4 + 24 + 6, 32)
    assert enc.token_mask(b).shape == (2, 34)
    out.square().sum().backward()
    assert enc.point1[0].weight.grad.abs().sum() > 0 and enc.agent_mlp[0].weight.grad.abs().sum() > 0
    with torch.no_grad():
        torch.testing.assert_close(enc(b), enc(b), atol=0, rtol=0)


def test_no_agents_anywhere_in_the_batch():
    enc = _encoder()
    b = collate_scenes([straight_road_scene("e", agents=[])])
    out = enc(b)
    mask = enc.token_mask(b)
    assert torch.isfinite(out).all() and not mask[0, -6:].any() and mask[0, :4].all()


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="max_agents"):
        VectorSceneEncoder(max_agents=-1)
    with pytest.raises(ValueError, match="points_per_piece"):
        VectorSceneEncoder(points_per_piece=1)(collate_scenes([straight_road_scene()]))
