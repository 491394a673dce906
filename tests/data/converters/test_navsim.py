"""NAVSIM converter on a small world written in the real formats (tests/data/converters/navsim_world.py).

Expectations are independent of the converter: the world is defined in a local frame, placed
in UTM, stored in WGS84, so a converted scene must equal "local minus the ego's local pose".
"""

import json
import math
import pickle
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("shapely")
pytest.importorskip("pyogrio")
pytest.importorskip("geopandas")
pytest.importorskip("pyproj")

import tests.data.converters.navsim_world as W
from feax.data.convert_common import CAMERA_CHANNELS, read_camera_paths
from feax.data.navsim import (
    MapLibrary,
    NavsimFormatError,
    convert_navsim,
    correct_route,
    frame_pose,
    load_log,
    quaternion_yaw,
    token_to_int64,
    windows,
)
from feax.data.scene import read_scenes
from feax.types import AgentType, PolygonType

LOG = "2021.09.09.17.18.51_veh-48_00657_00876"


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("navsim")
    W.write_map(root / "maps")
    W.write_log(root / "logs", LOG)
    return root


@pytest.fixture(scope="module")
def nmap(world):
    return MapLibrary(world / "maps").get(W.LOCATION)


@pytest.fixture(scope="module")
def converted(world):
    out = world / "out"
    result = convert_navsim(world / "logs", world / "maps", out)
    return out, result


def test_quaternion_yaw():
    for th in (-3.0, -1.0, 0.0, 0.7, 3.1):
        assert quaternion_yaw(W.yaw_quat(th)) == pytest.approx(th)
        assert quaternion_yaw(2.5 * W.yaw_quat(th)) == pytest.approx(th)  # normalised first
    # pyquaternion's form: yaw = atan2(2 (w z - x y), 1 - 2 (y^2 + z^2)) (note the minus)
    w, x, y, z = 0.9, 0.1, 0.2, 0.3
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    assert quaternion_yaw([w, x, y, z]) == pytest.approx(math.atan2(2 * (w * z - x * y), 1 - 2 * (y * y + z * z)))


def test_track_token_ids():
    assert token_to_int64("0000000000000001") == 1
    assert token_to_int64("ffffffffffffffff") == -1
    assert token_to_int64("8000000000000000") == -(2**63)
    assert token_to_int64("not-hex-token") == token_to_int64("not-hex-token") != token_to_int64("not-hex-token2")


def test_windows_follow_navsim():
    frames = list(range(20))
    assert [w[3] for w in windows(frames, 1)] == [3, 4, 5, 6, 7, 8, 9]
    assert [w[3] for w in windows(frames, 14)] == [3]
    assert windows(list(range(13)), 1) == []


def test_every_window_converts_and_validates(converted):
    out, result = converted
    assert result["converted"] == 7 and result["skipped"] == [] and result["errors"] == []
    scenes = read_scenes(out / f"{LOG}.npz")
    frames = load_log(Path(out).parent / "logs" / f"{LOG}.pkl")
    assert [s.token for s in scenes] == [frames[i + 3]["token"] for i in range(7)]
    report = json.loads((out / f"{LOG}.report.json").read_text())
    assert report["warnings"] == {} and report["map_warnings"] == []


def test_ego_and_map_land_where_the_transform_says(converted):
    out, _ = converted
    s = read_scenes(out / f"{LOG}.npz")[2]  # t0 = frame 5, t = 2.5 s
    ex, ey, _ = W.ego_local(2.5)
    np.testing.assert_allclose(s.ego_history, [[-15, 0, 0], [-10, 0, 0], [-5, 0, 0], [0, 0, 0]], atol=1e-6)
    np.testing.assert_allclose(s.expert_future, np.c_[5.0 * np.arange(1, 9), np.zeros(8), np.zeros(8)], atol=1e-6)
    np.testing.assert_allclose(s.ego_velocity, [10.0, 0.0])
    np.testing.assert_allclose(s.ego_acceleration, [0.25, -0.1])
    kinds = {(int(t), int(i)) for t, i in zip(s.polygon_types, s.polygon_ids)}
    R, I, CP, L, LC = (
        PolygonType.ROADBLOCK,
        PolygonType.INTERSECTION,
        PolygonType.CARPARK_AREA,
        PolygonType.LANE,
        PolygonType.LANE_CONNECTOR,
    )
    assert kinds == {
        (R, 1000),
        (R, 1001),
        (L, 1),
        (L, 2),
        (L, 11),
        (L, 12),
        (LC, 5),
        (LC, 6),
        (I, 4000),
        (CP, 5000),
    }  # 1002 is > 100 m away
    want = {
        1: W.rect(0, 100, -3.5, 0),
        12: W.rect(120, 220, 0, 3.5),
        5000: W.rect(0, 50, 10, 30),
        6: W.rect(100, 120, 0, 3.5),
    }
    for pid, ring in want.items():
        got = s.polygon(list(s.polygon_ids).index(pid))
        exp = np.asarray(ring) - [ex, ey]
        # same ring up to orientation and starting vertex
        assert len(got) == 4
        for p in exp:
            assert np.min(np.hypot(*(got - p).T)) < 2e-3, (pid, p, got)
    assert sorted(s.route_lane_ids.tolist()) == [1, 2, 5, 6, 11, 12]
    # centerline: lane 1, connector 5, lane 11 (y = -1.75 local), from x = 0 to 220, <= 1 m spacing
    c = s.centerline
    np.testing.assert_allclose(c[[0, -1], 0], [0 - ex, 220 - ex], atol=2e-3)
    np.testing.assert_allclose(c[:, 1:], 0.0, atol=2e-3)
    assert np.hypot(*np.diff(c[:, :2], axis=0).T).max() <= 1.0 + 1e-4
    assert s.speed_limit == pytest.approx(13.4)
    np.testing.assert_array_equal(s.driving_command, [0, 1, 0, 0])


def test_agents_at_10hz(converted):
    out, _ = converted
    scenes = read_scenes(out / f"{LOG}.npz")
    s = scenes[0]  # t0 = frame 3 (1.5 s); frames 3..13 carry the boxes
    t0 = 1.5
    ex, ey, _ = W.ego_local(t0)
    ids = {int(i): n for n, i in enumerate(s.agent_ids)}
    car = ids[token_to_int64("8000000000000001")]
    for j in range(51):  # the car is missing from frame 8 (t0 + 2.5 s): bridged by interpolation
        x, y, *_ = W.agent_local("car", t0 + 0.1 * j)
        np.testing.assert_allclose(s.agent_boxes[j, car], [x - ex, y - ey, 0.0, 4.6, 1.9], atol=1e-3)
    assert s.agent_valid[:, car].all() and s.agent_types[car] == AgentType.VEHICLE
    np.testing.assert_allclose(s.agent_velocity[car], [8.0, 0.0], atol=1e-4)
    onc = ids[token_to_int64("00000000000000aa")]
    # stored box heading was 3.0 + THETA - pi... outside [-pi, pi]; the scene's is wrapped
    x, y, h, vx, vy = W.agent_local("oncoming", t0 + 1.0)
    np.testing.assert_allclose(s.agent_boxes[10, onc, :3], [x - ex, y - ey, 3.0], atol=1e-3)
    np.testing.assert_allclose(s.agent_velocity[onc], [vx, vy], atol=1e-4)
    cone = ids[token_to_int64("00000000000000bb")]
    assert s.agent_types[cone] == AgentType.TRAFFIC_CONE
    np.testing.assert_array_equal(s.agent_velocity[cone], [0.0, 0.0])  # static types get no velocity
    walker = ids[token_to_int64("walker-token")]  # one record (frame 6): valid at all 51 steps
    assert s.agent_valid[:, walker].all()
    np.testing.assert_allclose(s.agent_boxes[:, walker, :2], np.tile([70.0 - ex, 4.0 - ey], (51, 1)), atol=1e-3)
    # the walker leaves the window of the last scenes (t0 = frame 9 > 6): absent there
    assert token_to_int64("walker-token") not in scenes[-1].agent_ids.tolist()


def test_camera_paths_are_kept(converted, world):
    out, _ = converted
    cams = read_camera_paths(out / f"{LOG}.npz")
    frames = load_log(world / "logs" / f"{LOG}.pkl")
    tok = frames[3]["token"]
    assert list(cams[tok]) == [frames[3]["cams"][ch]["data_path"] for ch in CAMERA_CHANNELS]


def test_route_correction(nmap, world):
    frames = load_log(world / "logs" / f"{LOG}.pkl")
    pose = frame_pose(frames[3])
    # Fix 1: the ego is in roadblock 1000 but the route starts at 1001: the backward search
    # from 1001 finds 1000 through connector 3000
    assert correct_route(nmap, pose, [1001]) == [1000, 3000, 1001]
    # Fix 2: a missing connector between two roadblocks is inserted
    assert correct_route(nmap, pose, [1000, 1001]) == [1000, 3000, 1001]
    # nothing to do
    assert correct_route(nmap, pose, ["1000", "3000", "1001", "1001"]) == [1000, 3000, 1001]


def test_skips_are_reported_with_reasons(world, tmp_path):
    logs = tmp_path / "logs"
    W.write_log(logs, "gap_log", gap_after=15)  # frames 15 -> 16 are 1.0 s apart
    W.write_log(logs, "noroute_log", route=())
    W.write_log(logs, "badroute_log", route=("1000", "777"))
    W.write_log(logs, "noanns_log", with_anns=False)
    result = convert_navsim(logs, world / "maps", tmp_path / "out")
    reasons = {}
    for unit, _tok, reason in result["skipped"]:
        reasons.setdefault(unit, set()).add(reason.split(":")[0])
    assert reasons["gap_log"] == {"frame gap"}
    # windows i..i+13 hold both frames 15 and 16 for i = 3..6; windows 0..2 convert
    assert sum(1 for u, *_ in result["skipped"] if u == "gap_log") == 4
    assert len(read_scenes(tmp_path / "out" / "gap_log.npz")) == 3
    assert reasons["noroute_log"] == {"no route"}
    assert reasons["badroute_log"] == {
        "route roadblock 777 is neither a ROADBLOCK nor a ROADBLOCK_CONNECTOR of the map"
    }
    assert reasons["noanns_log"] == {"frames without 'anns' (a test split generated without annotations)"}
    csv_rows = (tmp_path / "out" / "skipped.csv").read_text().splitlines()
    assert len(csv_rows) == 1 + len(result["skipped"])


def test_scene_filter_resume_and_cli(world, tmp_path):
    from feax.cli import main

    frames = load_log(world / "logs" / f"{LOG}.pkl")
    keep = [frames[4]["token"], frames[7]["token"]]
    filt = tmp_path / "navtiny.yaml"
    filt.write_text(
        "frame_interval: 1\nhas_route: true\ntokens:\n" + "".join(f"  - '{t}'\n" for t in keep + ["feedfacefeedface"])
    )
    out = tmp_path / "out"
    args = [
        "convert",
        "navsim",
        "--logs",
        str(world / "logs"),
        "--maps-root",
        str(world / "maps"),
        "--out",
        str(out),
        "--scene-filter",
        str(filt),
    ]
    assert main(args) == 0
    shard = out / f"{LOG}.npz"
    assert [s.token for s in read_scenes(shard)] == keep
    assert (out / "missing_tokens.txt").read_text() == "feedfacefeedface\n"  # in no log: reported
    mtime = shard.stat().st_mtime_ns
    assert main(args) == 0  # resumed: the log's report exists, nothing is redone
    assert shard.stat().st_mtime_ns == mtime
    txt = tmp_path / "tokens.txt"
    txt.write_text(f"# one token\n{keep[1]}\n")
    assert main(args[:-1] + [str(txt), "--overwrite"]) == 0
    assert [s.token for s in read_scenes(shard)] == keep[1:]


def test_clear_errors(world, tmp_path):
    with pytest.raises(NavsimFormatError, match="nuplan-maps-v1.0.json"):
        MapLibrary(tmp_path)
    lib = MapLibrary(world / "maps")
    with pytest.raises(NavsimFormatError, match="unknown map_location 'atlantis'"):
        lib.get("atlantis")
    assert lib.get("las_vegas") is lib.get(W.LOCATION)  # navsim's alias
    bad = tmp_path / "bad.pkl"
    with open(bad, "wb") as fh:
        pickle.dump([{"token": "x"}], fh)
    with pytest.raises(NavsimFormatError, match=r"bad.pkl: frame 0 \(token 'x'\) lacks key\(s\) timestamp"):
        load_log(bad)
    bad.write_bytes(b"not a pickle")
    with pytest.raises(NavsimFormatError, match="not a readable log pickle"):
        load_log(bad)
