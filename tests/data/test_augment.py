"""SceneAugmentation on a hand-built straight road: each perturbation against its closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from feax.data.augment import SceneAugmentation
from feax.data.scene import validate_arrays
from feax.data.synthetic.compare import strip_width
from feax.testing import AgentSpec, straight_road_scene
from feax.types import PolygonType

NONE = dict(rotation_p=0.0, offset_p=0.0, lateral_scale_p=0.0, drop_lanes_p=0.0, accel_noise_p=0.0)


def _scene():
    return straight_road_scene("aug", speed=8.0, num_lanes=3, agents=[AgentSpec(20.0, 3.5, speed=5.0)])


def _only(**kw) -> SceneAugmentation:
    return SceneAugmentation(**{**NONE, **kw})


def test_no_perturbation_is_the_identity_and_the_input_is_never_modified():
    sc = _scene()
    before = {k: np.array(v) for k, v in sc.to_arrays().items()}
    out = _only()(sc, np.random.default_rng(0))
    for k, v in sc.to_arrays().items():
        np.testing.assert_array_equal(v, before[k])
    for k in ("polygon_vertices", "expert_future", "ego_history", "agent_boxes", "centerline"):
        np.testing.assert_array_equal(getattr(out, k), getattr(sc, k))
    out2 = SceneAugmentation()(sc, np.random.default_rng(0))
    for k, v in sc.to_arrays().items():
        np.testing.assert_array_equal(v, before[k])
    validate_arrays(out2.to_arrays())


def test_rotation_turns_world_history_and_future_but_not_the_ego():
    sc = _scene()
    aug = _only(rotation_p=1.0, rotation_deg=5.0)
    rng = np.random.default_rng(3)
    a = math.radians(np.random.default_rng(3).uniform(-5.0, 5.0, 5)[4])  # 4 decision uniforms, then the angle
    out = aug(sc, rng)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    np.testing.assert_allclose(out.polygon_vertices, sc.polygon_vertices @ R.T, atol=1e-4)
    np.testing.assert_allclose(out.expert_future[:, :2], sc.expert_future[:, :2] @ R.T, atol=1e-4)
    np.testing.assert_allclose(out.expert_future[:, 2], a, atol=1e-6)  # straight driving: heading = angle
    np.testing.assert_allclose(out.centerline[:, 2], a, atol=1e-6)
    np.testing.assert_array_equal(out.ego_history[-1], 0.0)  # t0 stays the origin with heading 0
    np.testing.assert_allclose(out.ego_history[0, :2], sc.ego_history[0, :2] @ R.T, atol=1e-4)
    np.testing.assert_allclose(out.agent_velocity, sc.agent_velocity @ R.T, atol=1e-5)
    np.testing.assert_array_equal(out.ego_velocity, sc.ego_velocity)


def test_offset_moves_the_map_and_objects_against_the_ego_and_its_future():
    sc = _scene()
    out = _only(offset_p=1.0, offset_m=(0.5, 0.3))(sc, np.random.default_rng(1))
    d = out.polygon_vertices[0] - sc.polygon_vertices[0]
    assert abs(d[0]) <= 0.5 and abs(d[1]) <= 0.3 and np.abs(d).max() > 0
    np.testing.assert_allclose(
        out.polygon_vertices - sc.polygon_vertices, np.broadcast_to(d, sc.polygon_vertices.shape), atol=1e-5
    )
    np.testing.assert_allclose(
        out.agent_boxes[..., :2] - sc.agent_boxes[..., :2], np.broadcast_to(d, sc.agent_boxes[..., :2].shape), atol=1e-5
    )
    np.testing.assert_allclose(
        out.centerline[:, :2] - sc.centerline[:, :2], np.broadcast_to(d, sc.centerline[:, :2].shape), atol=1e-5
    )
    np.testing.assert_array_equal(out.expert_future, sc.expert_future)
    np.testing.assert_array_equal(out.ego_history, sc.ego_history)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lateral_scale_widens_every_lane_by_the_same_factor(seed):
    sc = _scene()
    out = _only(lateral_scale_p=1.0, lateral_scale=0.1)(sc, np.random.default_rng(seed))
    lanes = [i for i in range(sc.num_polygons) if sc.polygon_types[i] == PolygonType.LANE]
    f = strip_width(out.polygon(lanes[0])) / strip_width(sc.polygon(lanes[0]))
    assert 0.9 <= f <= 1.1
    for i in lanes:  # 3.5 m lanes along x: the strip width scales exactly
        assert strip_width(out.polygon(i)) == pytest.approx(3.5 * f, rel=1e-5)
    np.testing.assert_allclose(out.agent_boxes[0, 0, 1], 3.5 * f, rtol=1e-5)
    np.testing.assert_array_equal(out.expert_future[:, 0], sc.expert_future[:, 0])


def test_dropped_lanes_keep_the_route_and_the_drivable_area():
    sc = _scene()
    out = _only(drop_lanes_p=1.0)(sc, np.random.default_rng(0))
    assert set(out.polygon_ids.tolist()) == {1, 100}  # the ROADBLOCK and route lane 100 remain
    np.testing.assert_array_equal(out.polygon(0), sc.polygon(0))
    np.testing.assert_array_equal(out.polygon(1), sc.polygon(1))
    validate_arrays(out.to_arrays())


def test_acceleration_noise_has_the_configured_spread():
    sc = _scene()
    aug = _only(accel_noise_p=1.0, accel_noise_mps2=(0.7, 0.4))
    rng = np.random.default_rng(0)
    acc = np.stack([aug(sc, rng).ego_acceleration for _ in range(4000)])
    np.testing.assert_allclose(acc.std(0), [0.7, 0.4], rtol=0.06)
    np.testing.assert_allclose(acc.mean(0), sc.ego_acceleration, atol=0.04)


def test_bad_options_are_rejected_by_name():
    with pytest.raises(ValueError, match="rotation_p"):
        SceneAugmentation(rotation_p=1.5)
    with pytest.raises(ValueError, match="lateral_scale"):
        SceneAugmentation(lateral_scale=0.6)
