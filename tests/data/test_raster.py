"""The BEV raster channels on a hand-built scene with known geometry."""

import numpy as np
import pytest

from feax.data.raster import BEV_CHANNELS, DEFAULT_BEV_CHANNELS, RasterConfig, bev_raster
from feax.testing import AgentSpec, straight_road_scene
from feax.types import AgentType

# 1 m cells, x in [-10, 40], y in [-10, 10]: cell (row, col) centre = (y, x) = (row - 10, col - 10)
CFG = dict(x_min=-10.0, x_max=40.0, y_min=-10.0, y_max=10.0, resolution_m=1.0)


def cell(x, y):
    return int(round(y + 10)), int(round(x + 10))


@pytest.fixture
def scene():
    # road y in [-1.75, 5.25] (two 3.5 m lanes, route on lane 100 = y in [-1.75, 1.75])
    agents = [
        AgentSpec(20.0, 3.5, heading=0.0, speed=4.0, length=4.0, width=2.0),  # vehicle in lane 101
        AgentSpec(30.0, -0.5, type=AgentType.TRAFFIC_CONE, length=0.6, width=0.6),
        AgentSpec(-6.0, 3.5, heading=0.0, speed=-2.0, length=4.0, width=2.0),  # oncoming-ish, vx = -2
    ]
    s = straight_road_scene(agents=agents)
    s.agent_valid[0, 2] = False  # the third object is absent at t0: not drawn
    return s


def test_default_shape_and_order():
    cfg = RasterConfig()
    assert cfg.shape == (len(DEFAULT_BEV_CHANNELS), 128, 128)
    out = bev_raster(straight_road_scene(), cfg)
    assert out.shape == cfg.shape and out.dtype == np.float32


def test_channels_on_a_hand_built_scene(scene):
    cfg = RasterConfig(**CFG, channels=list(BEV_CHANNELS))
    r = dict(zip(cfg.channels, bev_raster(scene, cfg)))
    assert r["drivable"].shape == (21, 51)
    # drivable: rows y = -1 .. 5 inside, y = -3 and 7 outside, all along x
    for y, inside in ((-3, 0), (-1, 1), (0, 1), (3, 1), (5, 1), (7, 0)):
        assert (r["drivable"][cell(0, y)[0]] == inside).all(), y
    assert (r["lanes"] == r["drivable"]).all()  # the two lanes tile the roadblock
    # lane boundaries: lines at y = -1.75, 1.75, 5.25 (nearest rows -2, 2, 5), nothing at y = 0 or 3.5
    rows_with_lines = {int(i) - 10 for i in np.flatnonzero(r["lane_boundaries"].sum(1) > 40)}
    assert rows_with_lines == {-2, 2, 5}
    # route: lane 100 only (y in [-1.75, 1.75])
    assert r["route"][cell(0, 0)] == 1 and r["route"][cell(0, 3.5)] == 0
    # centerline: the row y = 0
    assert (r["centerline"][cell(0, 0)[0]] == 1).all() and r["centerline"].sum() == 51
    # agents: the vehicle box x in [18, 22], y in [2.5, 4.5]; the absent one is not drawn
    assert r["agents"][cell(20, 3.5)] == 1 and r["agents"][cell(20, 3)] == 1
    assert r["agents"][cell(16, 3.5)] == 0 and r["agents"][cell(-6, 3.5)] == 0
    assert r["agents"].sum() == pytest.approx(5 * 3, abs=6)  # 4 x 2 m box: 5 x 3 centres, +-edge cells
    assert r["agent_vx"][cell(20, 3.5)] == pytest.approx(4.0) and r["agent_vy"][cell(20, 3.5)] == 0
    assert r["agent_vx"][cell(-6, 3.5)] == 0 and r["agent_vx"][cell(10, 3.5)] == 0
    # the cone is a static object, not an agent
    assert r["static_objects"][cell(30, -0.5)] == 1 and r["agents"][cell(30, -0.5)] == 0
    # ego: Pacifica box x in [-1.127, 4.049], y in [-1.15, 1.15]
    assert r["ego"][cell(0, 0)] == 1 and r["ego"][cell(4, 1)] == 1
    assert r["ego"][cell(6, 0)] == 0 and r["ego"][cell(0, 3)] == 0 and r["ego"][cell(-3, 0)] == 0
    # drivable_sdf in metres
    assert r["drivable_sdf"][cell(0, 1.75)] == pytest.approx(3.5, abs=1.0)
    assert r["drivable_sdf"][cell(0, -8)] < -5


def test_channel_selection_and_order(scene):
    cfg = RasterConfig(**CFG, channels=["ego", "drivable"])
    out = bev_raster(scene, cfg)
    full = dict(zip(BEV_CHANNELS, bev_raster(scene, RasterConfig(**CFG, channels=list(BEV_CHANNELS)))))
    np.testing.assert_array_equal(out[0], full["ego"])
    np.testing.assert_array_equal(out[1], full["drivable"])


def test_bad_config_names_the_option():
    with pytest.raises(ValueError, match="RasterConfig.channels.*'lidar'"):
        RasterConfig(channels=["drivable", "lidar"])
    with pytest.raises(ValueError, match="twice"):
        RasterConfig(channels=["ego", "ego"])
    with pytest.raises(ValueError, match="x span"):
        RasterConfig(x_min=0.0, x_max=10.3, resolution_m=0.5)


def test_raster_config_is_a_typed_cli_argument():
    from jsonargparse import ArgumentParser

    parser = ArgumentParser(exit_on_error=False)
    parser.add_argument("--bev", type=RasterConfig)
    args = [
        "--bev.resolution_m=1.0",
        "--bev.x_max=47.0",
        "--bev.y_min=-31.5",
        "--bev.y_max=31.5",
        "--bev.channels=[drivable, ego]",
    ]
    cfg = parser.parse_args(args)
    bev = parser.instantiate(cfg).bev
    assert isinstance(bev, RasterConfig) and bev.channels == ["drivable", "ego"] and bev.shape == (2, 64, 64)
