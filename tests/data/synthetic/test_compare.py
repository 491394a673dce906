"""Synthetic-vs-real statistics (feax.data.synthetic.compare) on hand-built scenes with known values,
and the generator-v3 map variety they measure."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from feax.data.synthetic.compare import (
    aggregate,
    format_comparison,
    gaps,
    measure,
    scene_map_statistics,
    strip_width,
)
from feax.data.synthetic.maps import SCENE_TYPES, TRAIN_RANGES
from feax.data.synthetic.scenes import Rejected, generate_scene
from feax.testing import AgentSpec, straight_road_scene
from feax.types import AgentType, PolygonType


def test_strip_width_of_a_rectangle_and_a_taper():
    rect = np.array([[0, 0], [100, 0], [100, 3.5], [0, 3.5]], np.float64)
    assert strip_width(rect) == pytest.approx(3.5, abs=1e-9)
    taper = np.array([[0, 0], [100, 0], [100, 4.0], [0, 3.0]], np.float64)  # width 3 -> 4: mean 3.5
    assert strip_width(taper) == pytest.approx(3.5, abs=0.01)


def _road():
    agents = [
        AgentSpec(20.0, 0.0, speed=5.0),
        AgentSpec(-12.0, 3.5, speed=0.0),
        AgentSpec(30.0, -6.0, type=AgentType.TRAFFIC_CONE, length=0.4, width=0.4),
        AgentSpec(80.0, 0.0, speed=5.0),  # beyond 50 m: not counted
    ]
    return straight_road_scene("road", num_lanes=3, lane_width=3.5, agents=agents)


def test_statistics_of_a_straight_three_lane_road():
    st = scene_map_statistics(_road())
    assert st["lane_width_m"] == pytest.approx([3.5, 3.5, 3.5], abs=1e-6)
    assert st["lanes_at_5m"] == 3
    assert st["drivable_width_at_5m"] == pytest.approx(10.5, abs=0.5)  # 0.5 m grid
    assert st["drivable_runs_at_5m"] == 1
    assert st["drivable_overlap_ratio"] == pytest.approx(1.0)
    assert st["lane_area_outside_drivable"] == pytest.approx(0.0, abs=0.02)
    assert st["drivable_area_outside_lanes"] == pytest.approx(0.0, abs=0.02)
    assert st["drivable_edge_not_parallel"] == pytest.approx(0.0, abs=0.05)  # the road's ends are cut by the 50 m disc
    assert st["polygons_roadblock"] == 1 and st["polygons_lane"] == 3
    assert st["centerline_spacing_m"] == pytest.approx([1.0])
    assert st["centerline_behind_m"] == pytest.approx(30.0)
    assert st["centerline_ahead_m"] == pytest.approx(150.0)
    assert st["objects_vehicle"] == 2 and st["vehicles_standing"] == 1 and st["static_objects"] == 1
    assert st["t0_speed_mps"] == pytest.approx(10.0)
    assert st["speed_limit_known"] == 1.0


def test_overlapping_pieces_and_a_diagonal_edge_are_measured():
    sc = _road()
    rb = sc.polygon(0)
    # the same ROADBLOCK twice (overlap 2), and a triangle bay whose hypotenuse runs at 45 deg
    bay = np.array([[0.0, -1.75], [10.0, -1.75], [0.0, -11.75]], np.float32)
    verts = np.concatenate([sc.polygon_vertices, rb, bay])
    offs = np.concatenate([sc.polygon_offsets, [sc.polygon_offsets[-1] + 4, sc.polygon_offsets[-1] + 7]])
    sc2 = replace(
        sc,
        polygon_vertices=verts,
        polygon_offsets=offs.astype(np.int64),
        polygon_types=np.concatenate([sc.polygon_types, [PolygonType.ROADBLOCK, PolygonType.ROADBLOCK]]).astype(
            np.int8
        ),
        polygon_ids=np.concatenate([sc.polygon_ids, [2, 3]]).astype(np.int64),
    )
    st = scene_map_statistics(sc2)
    area_road, area_bay = 180.0 * 10.5, 50.0
    assert st["drivable_overlap_ratio"] == pytest.approx((2 * area_road + area_bay) / (area_road + area_bay), rel=0.02)
    # the bay's 10 m + 14.1 m of new edge (of ~200 m of edge within 50 m) is not along a lane
    assert 0.05 < st["drivable_edge_not_parallel"] < 0.25
    # 50 m^2 of bay; OpenCV fills every cell the outline touches (0.5 m cells), so up to ~20 m^2 more
    assert area_bay / (area_road + area_bay) <= st["drivable_area_outside_lanes"] <= 75.0 / (area_road + area_bay)


def test_aggregate_and_the_gap_flag():
    a = aggregate([scene_map_statistics(straight_road_scene(f"a{i}", num_lanes=2)) for i in range(3)])
    b = aggregate([scene_map_statistics(straight_road_scene(f"b{i}", num_lanes=5)) for i in range(3)])
    assert a["lanes_at_5m"]["median"] == 2 and b["lanes_at_5m"]["median"] == 5
    assert "lanes_at_5m" in gaps(a, b) and "lane_width_m" not in gaps(a, b)
    table = format_comparison(a, b, ("two", "five"))
    row = next(line for line in table.splitlines() if line.startswith("| lanes crossed 5 m ahead"))
    assert row.endswith("| gap |") and "| 2 [2, 2] | 5 [5, 5] |" in row


# ------------------------------------------------------------------------------ generator v3 variety
@pytest.fixture(scope="module")
def v3_scenes():
    torch.set_num_threads(1)
    out: dict[str, list] = {}
    for kind in SCENE_TYPES:
        got = []
        for i in range(60):
            try:
                got.append(
                    generate_scene(
                        np.random.default_rng([11, SCENE_TYPES.index(kind), i]), f"{kind}-{i}", TRAIN_RANGES, kind=kind
                    )
                )
            except Rejected:
                continue
            if len(got) == 12:
                break
        out[kind] = got
    return out


def test_highway_scenes_are_multi_lane_one_way_and_dense(v3_scenes):
    hw = v3_scenes["highway"]
    assert len(hw) == 12
    for scene, info in hw:
        assert info.tags["n_fwd"] >= 3 and info.tags["n_bwd"] == 0
        st = scene_map_statistics(scene)
        assert st["lanes_at_5m"] >= 3
        # one carriageway: every lane runs with the ego (its edges' directions are along +x or -x
        # of the local road, and the route covers every lane)
        assert len(scene.route_lane_ids) == int(st["polygons_lane"])
    near = [scene_map_statistics(s)["objects_vehicle"] for s, _ in hw]
    assert np.median(near) >= 6
    # traffic behind the ego in its own lane, in most scenes
    behind = [
        int(((s.agent_boxes[0, :, 0] < -4.0) & (np.abs(s.agent_boxes[0, :, 1]) < 1.2) & s.agent_valid[0]).sum())
        for s, _ in hw
    ]
    assert sum(b > 0 for b in behind) >= 6


def test_map_representations_vary_as_converters_do(v3_scenes):
    roads = [s for k in ("straight", "curve", "narrow", "lane_change", "intersection") for s, _ in v3_scenes[k]]
    stats = [scene_map_statistics(s) for s in roads]
    assert any(st["drivable_overlap_ratio"] > 1.01 for st in stats)  # overlapping ROADBLOCK pieces
    assert any(st["polygons_roadblock"] <= 2 for st in stats)  # one piece per direction
    spacing = [st["centerline_spacing_m"][0] for st in stats]
    assert min(spacing) < 0.36 and max(spacing) > 0.84
    assert any(
        st["polygons_carpark_area"] > 0
        for k in ("straight", "curve")
        for st in map(scene_map_statistics, [s for s, _ in v3_scenes[k]])
    )
    # some two-way roads are one-way carriageways, some expert paths wander off the lane centre
    oneway = [info.tags["n_bwd"] == 0 for k in ("straight", "curve") for _, info in v3_scenes[k]]
    assert any(oneway) and not all(oneway)


def test_unknown_speed_limits_only_where_the_fallback_is_safe(v3_scenes):
    nan = {k: sum(np.isnan(s.speed_limit) for s, _ in got) for k, got in v3_scenes.items()}
    assert sum(nan[k] for k in ("straight", "curve", "highway")) > 0
    assert all(nan[k] == 0 for k in ("carpark", "intersection", "t_junction", "narrow", "merge", "lane_change"))


def test_intersection_outlines_stay_simple(v3_scenes):
    shapely = pytest.importorskip("shapely")
    for kind in ("intersection", "t_junction"):
        for scene, _ in v3_scenes[kind]:
            for ring in scene.polygons([PolygonType.INTERSECTION]):
                assert shapely.Polygon(ring).is_valid


def test_measure_reads_a_mixed_set(v3_scenes):
    rep = measure([s for got in v3_scenes.values() for s, _ in got[:2]])
    assert rep["lane_width_m"]["n"] > 10 and 3.0 < rep["lane_width_m"]["median"] < 4.0
    assert set(rep["command"]) == {"left", "straight", "right", "unknown"}
