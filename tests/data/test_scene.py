import hashlib

import numpy as np
import pytest

from feax.data.scene import (
    Scene,
    SceneFormatError,
    collate_scenes,
    read_scenes,
    stack_shard,
    validate_arrays,
    write_npz,
    write_scene,
    write_shard,
)
from feax.testing import AgentSpec, straight_road_scene
from feax.types import PolygonType


def _assert_same(a: Scene, b: Scene):
    for k, v in a.to_arrays().items():
        w = b.to_arrays()[k]
        assert v.dtype == w.dtype, k
        assert v.shape == w.shape, k
        np.testing.assert_array_equal(v, w, err_msg=k)


def _scenes():
    return [
        straight_road_scene("s0", agents=[AgentSpec(20, 0, speed=3.0), AgentSpec(40, 3.5, type=3)]),
        straight_road_scene("s1", num_lanes=3, speed=5.0, with_reference=False),
        straight_road_scene("s2", agents=[]),
    ]


def test_single_scene_round_trip_bit_exact(tmp_path):
    s = _scenes()[0]
    p = write_scene(tmp_path / "one.npz", s)
    (r,) = read_scenes(p)
    _assert_same(s, r)
    # writing what was read gives the same bytes
    p2 = write_scene(tmp_path / "two.npz", r)
    assert p.read_bytes() == p2.read_bytes()


def test_shard_round_trip_bit_exact(tmp_path):
    scenes = _scenes()
    p = write_shard(tmp_path / "shard.npz", scenes)
    back = read_scenes(p)
    assert [s.token for s in back] == ["s0", "s1", "s2"]
    for a, b in zip(scenes, back):
        _assert_same(a, b)
    assert back[1].reference_trajectory is None and back[0].reference_trajectory is not None
    p2 = write_shard(tmp_path / "again.npz", back)
    assert hashlib.sha256(p.read_bytes()).digest() == hashlib.sha256(p2.read_bytes()).digest()


def test_reads_the_shared_conformance_scenes(tmp_path):
    from tests.helpers import CONFORMANCE

    (s,) = read_scenes(CONFORMANCE / "scenes" / "intersection_left.npz")
    assert s.token == "intersection_left" and s.num_polygons == 16


def test_write_is_atomic_and_leaves_no_temp_on_failure(tmp_path, monkeypatch):
    s = _scenes()[0]
    target = write_scene(tmp_path / "x.npz", s)
    before = target.read_bytes()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(np.lib.format, "write_array", boom)
    with pytest.raises(RuntimeError):
        write_scene(tmp_path / "x.npz", straight_road_scene("other"))
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["x.npz"]


# ------------------------------------------------------------------ every validation error
def _arrays():
    return straight_road_scene("bad-scene", agents=[AgentSpec(20, 0)]).to_arrays()


def _expect(arrays, key, match, tmp_path):
    p = write_npz(tmp_path / "bad.npz", arrays)
    with pytest.raises(SceneFormatError, match=match) as ei:
        read_scenes(p)
    assert ei.value.key == key
    assert ei.value.file == str(p)
    assert "bad.npz" in str(ei.value) and f"'{key}'" in str(ei.value)
    if "token" in arrays and np.asarray(arrays["token"]).shape == ():
        assert ei.value.token == "bad-scene"


def test_missing_required_key(tmp_path):
    a = _arrays()
    del a["expert_future"]
    _expect(a, "expert_future", "missing required key", tmp_path)


def test_wrong_dtype(tmp_path):
    a = _arrays()
    a["ego_velocity"] = a["ego_velocity"].astype(np.float64)
    _expect(a, "ego_velocity", "dtype float64 but the format requires float32", tmp_path)


def test_wrong_shape(tmp_path):
    a = _arrays()
    a["expert_future"] = np.zeros((6, 3), np.float32)
    _expect(a, "expert_future", r"shape \(6, 3\)", tmp_path)


def test_inconsistent_ragged_sizes(tmp_path):
    a = _arrays()
    a["polygon_ids"] = a["polygon_ids"][:-1]
    _expect(a, "polygon_ids", "disagrees", tmp_path)


def test_non_finite(tmp_path):
    a = _arrays()
    a["centerline"][3, 1] = np.nan
    _expect(a, "centerline", "non-finite", tmp_path)


def test_offsets_not_non_decreasing(tmp_path):
    a = _arrays()
    a["polygon_offsets"][1], a["polygon_offsets"][2] = a["polygon_offsets"][2], a["polygon_offsets"][1]
    _expect(a, "polygon_offsets", "non-decreasing", tmp_path)


def test_offsets_do_not_end_at_v(tmp_path):
    a = _arrays()
    a["polygon_vertices"] = np.concatenate([a["polygon_vertices"], np.zeros((1, 2), np.float32)])
    _expect(a, "polygon_offsets", "does not equal the vertex count", tmp_path)


def test_polygon_with_fewer_than_three_vertices(tmp_path):
    a = _arrays()
    # move one vertex from polygon 0 to polygon 1 twice: polygon 0 keeps 2 vertices
    a["polygon_offsets"][1] -= 2
    _expect(a, "polygon_offsets", "has 2 vertices", tmp_path)


def test_unknown_type_codes(tmp_path):
    a = _arrays()
    a["polygon_types"][0] = 9
    _expect(a, "polygon_types", "unknown polygon type code 9", tmp_path)
    a = _arrays()
    a["agent_types"][0] = 7
    _expect(a, "agent_types", "unknown agent type code 7", tmp_path)


def test_route_lane_id_names_no_lane(tmp_path):
    a = _arrays()
    a["route_lane_ids"] = np.array([100, 1], np.int64)  # 1 is the ROADBLOCK
    _expect(a, "route_lane_ids", "route lane id 1 names no LANE", tmp_path)


def test_corrupt_file_is_one_clear_error(tmp_path):
    p = tmp_path / "junk.npz"
    p.write_bytes(b"not a zip")
    with pytest.raises(SceneFormatError, match="junk.npz.*not a readable .npz"):
        read_scenes(p)


def test_shard_error_names_the_scene_token(tmp_path):
    arrays = stack_shard(_scenes())
    arrays["num_agents"][1] = 7  # more than the padded size
    p = write_npz(tmp_path / "shard.npz", arrays)
    with pytest.raises(SceneFormatError, match="token s1.*num_agents") as ei:
        read_scenes(p)
    assert ei.value.token == "s1"


def test_validate_accepts_every_conformance_like_scene():
    validate_arrays(_arrays())


# ------------------------------------------------------------------ collate
def test_collate_pads_and_masks():
    scenes = _scenes()
    b = collate_scenes(scenes)
    assert b.tokens == ["s0", "s1", "s2"]
    assert b.polygons.shape == (3, 4, 4, 2)  # up to 1 roadblock + 3 lanes, 4 vertices each
    assert b.polygon_mask.tolist() == [[True, True, True, False], [True] * 4, [True, True, True, False]]
    assert (b.polygon_types[0, 3] == -1).item()
    assert b.agent_boxes.shape == (3, 51, 2, 5)
    assert b.agent_mask.tolist() == [[True, True], [False, False], [False, False]]
    assert not b.agent_valid[1].any()
    assert b.has_reference.tolist() == [True, False, True]
    # on-route flag: only lane 100
    lane_ids = b.polygon_ids[1][b.polygon_on_route[1]].tolist()
    assert lane_ids == [100]
    assert b.polygon_types[1].tolist() == [PolygonType.ROADBLOCK] + [PolygonType.LANE] * 3
    sub = b.select([2, 0])
    assert sub.tokens == ["s2", "s0"] and sub.agent_boxes.shape[0] == 2
    rep = b.repeat_interleave(2)
    assert rep.tokens[:4] == ["s0", "s0", "s1", "s1"]


def test_camera_paths_optional_key_round_trips_in_shards(tmp_path):
    import dataclasses

    cams = np.array([f"cam_{i}.jpg" for i in range(8)], np.str_)
    a = dataclasses.replace(straight_road_scene("with"), camera_paths=cams)
    b = straight_road_scene("without")
    back = read_scenes(write_shard(tmp_path / "s.npz", [a, b]))
    np.testing.assert_array_equal(back[0].camera_paths, cams)
    assert back[1].camera_paths is None
    (one,) = read_scenes(write_scene(tmp_path / "one.npz", a))
    np.testing.assert_array_equal(one.camera_paths, cams)
    bad = a.to_arrays()
    bad["camera_paths"] = cams[:5]
    with pytest.raises(SceneFormatError, match="camera_paths"):
        validate_arrays(bad)


def test_read_proposals_checks_the_format(tmp_path):
    from feax.data.scene import ProposalsFormatError, read_proposals

    good = {"tokens": np.array(["a", "b"]), "trajectories": np.zeros((2, 3, 8, 3), np.float32)}
    np.savez(tmp_path / "good.npz", **good)
    toks, traj = read_proposals(tmp_path / "good.npz")
    assert toks == ["a", "b"] and traj.shape == (2, 3, 8, 3)
    cases = {
        "shape": ({**good, "trajectories": np.zeros((2, 3, 6, 3), np.float32)}, r"must be \(S=2, G, 8, 3\)"),
        "dup": ({**good, "tokens": np.array(["a", "a"])}, "token 'a' appears twice"),
        "missing": ({"tokens": good["tokens"]}, "missing key 'trajectories'"),
        "ints": ({**good, "trajectories": np.zeros((2, 3, 8, 3), np.int64)}, "floating point"),
    }
    for name, (arrays, match) in cases.items():
        np.savez(tmp_path / f"{name}.npz", **arrays)
        with pytest.raises(ProposalsFormatError, match=f"{name}.npz.*{match}"):
            read_proposals(tmp_path / f"{name}.npz")
    nan = {**good, "trajectories": good["trajectories"].copy()}
    nan["trajectories"][1, 2, 4, 0] = np.nan
    np.savez(tmp_path / "nan.npz", **nan)
    assert read_proposals(tmp_path / "nan.npz")[1].shape == (2, 3, 8, 3)  # NaN allowed unless asked
    with pytest.raises(ProposalsFormatError, match="token 'b' has a non-finite pose"):
        read_proposals(tmp_path / "nan.npz", finite=True)
