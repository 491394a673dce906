"""CommonRoad converter: real NGSIM scenarios (tests/fixtures/commonroad) and hand-built XML."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

shapely = pytest.importorskip("shapely")
from shapely.geometry import Point, Polygon  # noqa: E402
from shapely.ops import unary_union  # noqa: E402

from feax.data.commonroad import (  # noqa: E402
    CommonRoadFormatError,
    build_scene,
    convert_scenario,
    read_commonroad_xml,
)
from feax.data.convert_common import ConversionSkip  # noqa: E402
from feax.data.scene import read_scenes  # noqa: E402
from feax.types import PolygonType  # noqa: E402
from tests.helpers import COMMONROAD as DATA  # noqa: E402

US101 = ["USA_US101-4_1_T-1.xml", "USA_US101-5_1_T-1.xml"]


def _footprint(pose):
    """Pacifica corners of a rear-axle pose, plain numpy (independent of feax.geometry)."""
    x, y, h = (float(v) for v in pose)
    c, s = np.cos(h), np.sin(h)
    cx, cy = x + 1.461 * c, y + 1.461 * s
    hl, hw = 5.176 / 2, 2.297 / 2
    return [
        (cx + sx * hl * c - sy * hw * s, cy + sx * hl * s + sy * hw * c)
        for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))
    ]


@pytest.fixture(scope="module")
def converted():
    return {f: convert_scenario(DATA / f) for f in US101}


def test_reader_counts_match_the_files():
    expected = {
        "USA_US101-4_1_T-1.xml": (12, 22, 101),
        "USA_US101-5_1_T-1.xml": (5, 25, 101),
        "USA_Peach-4_8_T-1.xml": (79, 9, 61),
    }
    for f, (nl, no, steps) in expected.items():
        sc = read_commonroad_xml(DATA / f)
        assert (len(sc.lanelets), len(sc.tracks), sc.num_steps) == (nl, no, steps)
        assert sc.dt == pytest.approx(0.1)
    peach = read_commonroad_xml(DATA / "USA_Peach-4_8_T-1.xml")
    assert peach.connector_ids and peach.connector_ids <= set(peach.lanelets)


def test_every_real_scene_validates_and_expert_stays_on_the_road(converted, tmp_path):
    total = 0
    for f, (scenes, skipped) in converted.items():
        assert len(scenes) >= 10, f
        from feax.data.convert_common import write_converted

        back = read_scenes(write_converted(tmp_path / f"{f}.npz", scenes))  # validates on read
        assert [s.token for s in back] == [s.token for s in scenes]
        for s in back:
            drivable = unary_union(
                [Polygon(s.polygon(i)) for i in range(s.num_polygons) if s.polygon_types[i] in PolygonType.DRIVABLE]
            )
            for pose in np.concatenate([s.ego_history, s.expert_future]):
                for corner in _footprint(pose):
                    assert drivable.contains(Point(corner)), (s.token, pose)
            lane_ids = {int(i) for i, t in zip(s.polygon_ids, s.polygon_types) if t in PolygonType.LANES}
            assert set(s.route_lane_ids.tolist()) <= lane_ids and len(s.route_lane_ids) > 0
            seg = np.hypot(*np.diff(s.centerline[:, :2], axis=0).T)
            assert seg.max() <= 1.0 + 1e-4 and seg.min() > 0
            # the centerline starts at or behind the ego and passes within half a lane of it
            assert s.centerline[0, 0] <= 0.0
            assert np.hypot(*s.centerline[:, :2].T).min() < 2.0
            np.testing.assert_array_equal(s.ego_history[-1], 0)
            assert s.driving_command.sum() == 1
        total += len(scenes)
        for tok, reason in skipped:
            assert "leaves the drivable area" in reason or "map ends" in reason, (tok, reason)
    assert total >= 30


def test_scene_geometry_matches_the_raw_states(converted):
    """Expert pose at +2 s and every agent box at t0 and t0 + 3 s, recomputed by hand from the XML numbers."""
    sc = read_commonroad_xml(DATA / "USA_US101-4_1_T-1.xml")
    scenes, _ = converted["USA_US101-4_1_T-1.xml"]
    s = scenes[0]
    ego_id, t0 = int(s.token.split("_ego")[1].split("_t")[0]), int(s.token.rsplit("_t", 1)[1])
    tracks = {t.id: t for t in sc.tracks}
    ego = tracks[ego_id]

    def rear(i):
        h = ego.heading[i]
        return ego.xy[i, 0] - 1.461 * np.cos(h), ego.xy[i, 1] - 1.461 * np.sin(h), h

    x0, y0, h0 = rear(ego.index(t0))
    x2, y2, h2 = rear(ego.index(t0 + 20))
    dx, dy = x2 - x0, y2 - y0
    want = (np.cos(h0) * dx + np.sin(h0) * dy, -np.sin(h0) * dx + np.cos(h0) * dy, h2 - h0)
    np.testing.assert_allclose(s.expert_future[3], want, atol=1e-4)
    for n, aid in enumerate(s.agent_ids.tolist()):
        a = tracks[aid]
        for j in (0, 30):
            i = a.index(t0 + j)
            assert s.agent_valid[j, n] == (i is not None)
            if i is None:
                continue
            dx, dy = a.xy[i, 0] - x0, a.xy[i, 1] - y0
            want = (
                np.cos(h0) * dx + np.sin(h0) * dy,
                -np.sin(h0) * dx + np.cos(h0) * dy,
                a.heading[i] - h0,
                a.length,
                a.width,
            )
            np.testing.assert_allclose(s.agent_boxes[j, n], want, atol=1e-4)
    assert ego_id not in s.agent_ids.tolist()
    np.testing.assert_allclose(s.ego_velocity, [ego.speed[ego.index(t0)], 0.0], atol=1e-5)


def test_peach_is_too_short_but_its_map_reads():
    scenes, skipped = convert_scenario(DATA / "USA_Peach-4_8_T-1.xml")
    assert scenes == [] and len(skipped) == 1 and "66 steps" in skipped[0][1]


def test_reader_agrees_with_commonroad_io():
    """commonroad-io (if installed) reads the same lanelets and states. Runs in a subprocess
    because commonroad-io's generated protobuf code needs the pure-Python protobuf backend."""
    code = textwrap.dedent(
        f"""
        import json, sys
        try:
            from commonroad.common.file_reader import CommonRoadFileReader
        except Exception as exc:
            print(json.dumps({{"skip": str(exc)}})); sys.exit(0)
        sc, _ = CommonRoadFileReader({str(DATA / US101[0])!r}).open()
        out = {{"lanelets": {{}}, "obstacles": {{}}}}
        for l in sc.lanelet_network.lanelets:
            out["lanelets"][l.lanelet_id] = [l.left_vertices.tolist(), l.right_vertices.tolist(), l.center_vertices.tolist(), sorted(l.successor), sorted(l.predecessor)]
        for o in sc.dynamic_obstacles:
            st = [o.initial_state] + list(o.prediction.trajectory.state_list)
            out["obstacles"][o.obstacle_id] = [o.obstacle_shape.length, o.obstacle_shape.width, [[s.time_step, *s.position.tolist(), s.orientation, s.velocity] for s in st]]
        print(json.dumps(out))
        """
    )
    env = dict(os.environ, PROTOCOL_BUFFERS_PYTHON_IMPLEMENTATION="python")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    if proc.returncode != 0:
        pytest.skip(f"commonroad-io did not run: {proc.stderr.strip().splitlines()[-1:]}")
    ref = json.loads(proc.stdout.strip().splitlines()[-1])
    if "skip" in ref:
        pytest.skip(f"commonroad-io not importable: {ref['skip']}")
    mine = read_commonroad_xml(DATA / US101[0])
    assert sorted(map(int, ref["lanelets"])) == sorted(mine.lanelets)
    for lid, (left, right, center, succ, pred) in ref["lanelets"].items():
        ll = mine.lanelets[int(lid)]
        np.testing.assert_allclose(ll.left, left)
        np.testing.assert_allclose(ll.right, right)
        np.testing.assert_allclose(ll.center, center, atol=1e-9)
        assert sorted(ll.successors) == succ and sorted(ll.predecessors) == pred
    tracks = {t.id: t for t in mine.tracks}
    assert sorted(map(int, ref["obstacles"])) == sorted(tracks)
    for oid, (length, width, states) in ref["obstacles"].items():
        t = tracks[int(oid)]
        assert (t.length, t.width) == pytest.approx((length, width))
        st = np.asarray(states)
        np.testing.assert_array_equal(t.steps, st[:, 0])
        np.testing.assert_allclose(np.c_[t.xy, t.heading, t.speed], st[:, 1:])


# ------------------------------------------------------------------------------------ hand-built XML
def _xml(lanelets, obstacles, dt=0.1):
    parts = [f'<?xml version="1.0"?>\n<commonRoad benchmarkID="TEST_1" commonRoadVersion="2020a" timeStepSize="{dt}">']
    for lid, left, right, succ in lanelets:
        pts = lambda P: "".join(f"<point><x>{x}</x><y>{y}</y></point>" for x, y in P)  # noqa: E731
        parts.append(
            f'<lanelet id="{lid}"><leftBound>{pts(left)}</leftBound><rightBound>{pts(right)}</rightBound>'
            + "".join(f'<successor ref="{s}"/>' for s in succ)
            + "</lanelet>"
        )
    for oid, states in obstacles:

        def st(k, x, y, h, v):
            return f"<position><point><x>{x}</x><y>{y}</y></point></position><orientation><exact>{h}</exact></orientation><time><exact>{k}</exact></time><velocity><exact>{v}</exact></velocity>"

        body = (
            f"<initialState>{st(*states[0])}</initialState><trajectory>"
            + "".join(f"<state>{st(*s)}</state>" for s in states[1:])
            + "</trajectory>"
        )
        parts.append(
            f'<dynamicObstacle id="{oid}"><type>car</type><shape><rectangle><length>4.5</length><width>1.8</width></rectangle></shape>{body}</dynamicObstacle>'
        )
    parts.append("</commonRoad>")
    return "\n".join(parts)


def _straight_road(length=300.0, n=61):
    xs = np.linspace(0, length, n)
    return [(1, [(x, 1.75) for x in xs], [(x, -1.75) for x in xs], [])]


def test_hand_built_straight_road_and_off_road_ego(tmp_path):
    steps = range(0, 101)
    v = 10.0
    on = [(k, 20 + v * 0.1 * k, 0.0, 0.0, v) for k in steps]
    off = [(k, 20 + v * 0.1 * k, 0.3 * 0.1 * k, 0.0, v) for k in steps]  # drifts 3 m left in 10 s
    p = tmp_path / "road.xml"
    p.write_text(_xml(_straight_road(), [(7, on), (8, off)]))
    sc = read_commonroad_xml(p)
    s = build_scene(sc, 7, 15)
    # rear axle 1.461 m behind the centre; the expert drives straight at 10 m/s
    np.testing.assert_allclose(s.expert_future, np.c_[np.arange(1, 9) * 5.0, np.zeros(8), np.zeros(8)], atol=1e-5)
    np.testing.assert_allclose(s.ego_history[:, 0], [-15, -10, -5, 0], atol=1e-5)
    np.testing.assert_array_equal(s.driving_command, [0, 1, 0, 0])
    np.testing.assert_allclose(s.centerline[:, 1], 0.0, atol=1e-6)
    # the other car, 0 m lateral at t0 = 1.5 s... is at 0.3*1.5 = 0.45 m left, same x
    j = list(s.agent_ids).index(8)
    np.testing.assert_allclose(s.agent_boxes[0, j, :2], [1.461, 0.45], atol=1e-5)
    np.testing.assert_allclose(s.agent_velocity[j], [10.0, 0.0], atol=1e-5)
    with pytest.raises(ConversionSkip, match="leaves the drivable area"):
        build_scene(sc, 8, 50)  # 1.5 m .. 2.7 m left of centre: the 2.3 m wide box crosses y = 1.75
    with pytest.raises(ConversionSkip, match="ends at step"):
        build_scene(sc, 7, 60)
    # a road ending 3 m past the front bumper at the expert's last pose (t0 + 4 s = step 55)
    short = tmp_path / "short.xml"
    end = 20 + v * 0.1 * (15 + 40) - 1.461 + 4.049 + 3.0  # rear axle at +4 s, front bumper, + 3 m
    short.write_text(_xml(_straight_road(length=end, n=31), [(7, on)]))
    with pytest.raises(ConversionSkip, match="map ends less than 5 m ahead"):
        build_scene(read_commonroad_xml(short), 7, 15)
    assert build_scene(read_commonroad_xml(short), 7, 15, min_map_ahead_m=2.0).token == "TEST_1_ego7_t15"


def test_left_turn_gives_left_command(tmp_path):
    """A straight lanelet followed by a quarter circle of radius 20 m to the left."""
    r = 20.0
    a = np.linspace(0, np.pi / 2, 16)
    road = [
        (1, [(x, 1.75) for x in np.linspace(0, 60, 13)], [(x, -1.75) for x in np.linspace(0, 60, 13)], [2]),
        (
            2,
            [(60 + (r - 1.75) * np.sin(t), r - (r - 1.75) * np.cos(t)) for t in a],
            [(60 + (r + 1.75) * np.sin(t), r - (r + 1.75) * np.cos(t)) for t in a],
            [],
        ),
    ]
    # slow ego (1 m/s) whose rear axle is 11 m before the bend at t0: 20 m ahead lies 9 m into
    # the arc, 20 (1 - cos(9 / 20)) = 2.0 m to the left
    states = [(k, 50.5 + 0.1 * (k - 15) + 0.1, 0.0, 0.0, 1.0) for k in range(0, 71)]
    p = tmp_path / "turn.xml"
    p.write_text(_xml(road, [(3, states)]))
    s = build_scene(read_commonroad_xml(p), 3, 15)
    np.testing.assert_array_equal(s.driving_command, [1, 0, 0, 0])
    assert set(s.route_lane_ids.tolist()) == {1, 2}


def test_format_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<commonRoad timeStepSize='0.1'><lanelet id='1'><leftBound/></lanelet>")
    with pytest.raises(CommonRoadFormatError, match="bad.xml"):
        read_commonroad_xml(bad)
    bad.write_text(
        "<commonRoad timeStepSize='0.1'><lanelet id='1'><leftBound><point><x>0</x><y>0</y></point></leftBound></lanelet></commonRoad>"
    )
    with pytest.raises(CommonRoadFormatError, match="lanelet 1"):
        read_commonroad_xml(bad)
    with pytest.raises(CommonRoadFormatError, match="no such file"):
        read_commonroad_xml(tmp_path / "missing.xml")


def test_cli_converts_resumes_and_reports(tmp_path):
    from feax.cli import main

    src = tmp_path / "src"
    src.mkdir()
    for f in ("USA_US101-4_1_T-1.xml", "USA_Peach-4_8_T-1.xml"):
        (src / f).write_bytes((DATA / f).read_bytes())
    out = tmp_path / "out"
    assert (
        main(["convert", "commonroad", str(src), "--out", str(out), "--stride", "35", "--max-scenes-per-file", "3"])
        == 0
    )
    shard = out / "USA_US101-4_1_T-1.npz"
    scenes = read_scenes(shard)
    rep = json.loads((out / "USA_US101-4_1_T-1.report.json").read_text())
    assert rep["converted"] == [s.token for s in scenes]
    rows = (out / "skipped.csv").read_text().splitlines()
    assert sum(r.startswith("USA_Peach-4_8_T-1,") for r in rows) == 1
    mtime = shard.stat().st_mtime_ns
    assert (
        main(["convert", "commonroad", str(src), "--out", str(out), "--stride", "35", "--max-scenes-per-file", "3"])
        == 0
    )
    assert shard.stat().st_mtime_ns == mtime  # resumed: nothing redone
    assert main(["validate", str(out)]) == 0
