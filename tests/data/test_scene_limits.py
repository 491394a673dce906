"""What a scene reader refuses beyond the format's own rules: sizes over the read limits (before
allocating), values outside physical ranges, text that cannot be written, and the shard layout's
optional keys."""

from __future__ import annotations

import dataclasses
import io
import tracemalloc
import zipfile

import numpy as np
import pytest

from feax.data.limits import ReadLimits
from feax.data.scene import (
    SceneFormatError,
    SceneLimitError,
    read_scenes,
    stack_shard,
    validate_arrays,
    write_npz,
    write_shard,
)
from feax.testing import AgentSpec, straight_road_scene


def _arrays(**kw):
    return straight_road_scene("lim", agents=[AgentSpec(20, 0, speed=3.0)], **kw).to_arrays()


def _refused(arrays, key, match, tmp_path, limit=None, limits=None):
    p = write_npz(tmp_path / "bad.npz", arrays)
    with pytest.raises(SceneFormatError, match=match) as ei:
        read_scenes(p, limits)
    assert ei.value.key == key and ei.value.file == str(p)
    if limit is not None:
        assert isinstance(ei.value, SceneLimitError) is limit
    return ei.value


@pytest.mark.parametrize(
    "key, index, value, match",
    [
        ("ego_history", (0, 0), -1e30, "a position 1e\\+30 m from the ego"),
        ("ego_velocity", (0,), -1e30, "a magnitude of 1e\\+30 m/s"),
        ("ego_velocity", (0,), 150.0, "a magnitude of 150 m/s \\(limit max_speed_mps = 100\\)"),
        ("ego_acceleration", (0,), 1e3, "limit max_acceleration_mps2"),
        ("expert_future", (3, 2), 100.0, "a heading of 100 rad"),
        ("centerline", (5, 0), 1e30, "a position 1e\\+30 m"),
        ("polygon_vertices", (0, 1), 2000.0, "a position 2000 m from the ego \\(limit max_distance_m = 1000\\)"),
        ("agent_boxes", (0, 0, 0), 3.4e38, "a position 3.4e\\+38 m"),
        ("agent_boxes", (7, 0, 3), 31.0, "a box size of 31 m"),
        ("agent_boxes", (7, 0, 4), 0.0, "non-positive length or width at a valid step"),
        ("agent_velocity", (0, 0), 120.0, "a magnitude of 120 m/s"),
        ("reference_trajectory", (50, 0), 5e3, "a position 5000 m"),
    ],
)
def test_values_outside_physical_ranges_are_refused(tmp_path, key, index, value, match):
    a = _arrays()
    a[key] = a[key].copy()
    a[key][index] = value
    _refused(a, key, match, tmp_path, limit=True)
    # a shard checks all its scenes in one pass over the padded arrays: the same error, the same
    # scene named
    from tests.commands.fuzz import stack_unchecked

    good = [straight_road_scene(t, num_lanes=3, agents=[AgentSpec(9, 3.5), AgentSpec(30, 0)]).to_arrays() for t in "xy"]
    shard = stack_unchecked([good[0], a, good[1]])
    p = write_npz(tmp_path / "shard.npz", shard)
    with pytest.raises(SceneLimitError, match=match) as ei:
        read_scenes(p)
    assert (ei.value.key, ei.value.token) == (key, "lim")
    assert [s.token for s in read_scenes(write_npz(tmp_path / "ok.npz", stack_unchecked(good)))] == ["x", "y"]


def test_the_ranges_are_limits_one_can_raise(tmp_path):
    a = _arrays()
    a["polygon_vertices"] = a["polygon_vertices"].copy()
    a["polygon_vertices"][0] = (1500.0, 0.0)
    _refused(a, "polygon_vertices", "1500 m", tmp_path)
    (s,) = read_scenes(write_npz(tmp_path / "ok.npz", a), ReadLimits(max_distance_m=2000.0))
    assert s.polygon_vertices[0, 0] == 1500.0


def test_driving_command_and_speed_limit(tmp_path):
    a = _arrays()
    a["driving_command"] = np.array([0, 1e30, 0, 0], np.float32)
    _refused(a, "driving_command", "not one-hot", tmp_path, limit=False)
    a["driving_command"] = np.array([0, 1, 1, 0], np.float32)
    _refused(a, "driving_command", "not one-hot", tmp_path)
    a = _arrays()
    a["speed_limit"] = np.asarray(np.inf, np.float32)
    _refused(a, "speed_limit", "neither NaN \\(unknown\\) nor in \\[0, 100\\)", tmp_path)
    a["speed_limit"] = np.asarray(np.nan, np.float32)
    validate_arrays(a)  # unknown


def test_centerline_needs_two_vertices_and_the_spacing_rule(tmp_path):
    for n in (0, 1):
        a = _arrays()
        a["centerline"] = a["centerline"][:n]
        _refused(a, "centerline", f"{n} vertices: a route centerline needs at least 2", tmp_path)
    a = _arrays()
    a["centerline"] = a["centerline"] * np.array([3, 1, 1], np.float32)  # 3 m between vertices
    _refused(a, "centerline", "vertices 0 and 1 are 3 m apart \\(the format's spacing is at most 1 m\\)", tmp_path)
    a = _arrays()
    a["centerline"] = a["centerline"][::2].copy()
    a["centerline"][:, 0] = np.arange(len(a["centerline"])) * 1.005  # within the 1 % float32 tolerance
    validate_arrays(a)
    # a scene without a route may have no centerline (feax convert navsim --allow-no-route)
    a["centerline"] = a["centerline"][:0]
    a["route_lane_ids"] = a["route_lane_ids"][:0]
    validate_arrays(a)


@pytest.mark.parametrize(
    "token, match",
    [
        ("", "the text is empty"),
        ("x" * 300, "strings of up to 300 characters \\(limit max_text_chars = 256\\)"),
        ("lone\ud800", "U\\+D800 at position 4"),
        ("two\nlines", "U\\+000A at position 3"),
    ],
)
def test_tokens_must_be_writable_text(tmp_path, token, match):
    a = _arrays()
    a["token"] = np.asarray(token, np.str_)
    err = _refused(a, "token", match, tmp_path)
    shown = str(err)
    shown.encode("utf-8")  # the lone surrogate is escaped, the message prints
    assert "\n" not in shown and "x" * 81 not in shown


def test_odd_but_valid_text_is_kept(tmp_path):
    for tok in ("日本語-トークン", 'a,b"c', "../../etc/passwd", " "):
        a = _arrays()
        a["token"] = np.asarray(tok, np.str_)
        (s,) = read_scenes(write_npz(tmp_path / "ok.npz", a))
        assert s.token == tok


def test_declared_sizes_over_the_limits_are_refused_before_reading(tmp_path):
    # 20,001 agents: a 20 MB array of zeros in a small file
    n = 20_001
    a = _arrays()
    a.update(
        agent_boxes=np.zeros((51, n, 5), np.float32),
        agent_valid=np.zeros((51, n), bool),
        agent_types=np.zeros(n, np.int8),
        agent_velocity=np.zeros((n, 2), np.float32),
        agent_ids=np.arange(n, dtype=np.int64),
    )
    p = write_npz(tmp_path / "many.npz", a)
    tracemalloc.start()
    try:
        with pytest.raises(SceneLimitError, match="N = 20001 is over the limit max_agents = 10000") as ei:
            read_scenes(p)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 << 20  # the 20 MB arrays were never allocated
    assert ei.value.token == "lim"  # the token is read first, to name the scene
    assert len(read_scenes(p, ReadLimits(max_agents=30_000))[0].agent_ids) == n


def test_fixed_shapes_are_checked_from_the_header(tmp_path):
    a = _arrays()
    with zipfile.ZipFile(tmp_path / "x.npz", "w") as zf:
        for k, v in a.items():
            if k == "ego_history":
                continue
            buf = io.BytesIO()
            np.lib.format.write_array(buf, v)
            zf.writestr(f"{k}.npy", buf.getvalue())
        # (3e8, 3) float32 zeros: 3.6 GB once allocated
        buf = io.BytesIO()
        np.lib.format.write_array_header_1_0(buf, {"descr": "<f4", "fortran_order": False, "shape": (300_000_000, 3)})
        zf.writestr("ego_history.npy", buf.getvalue() + bytes(16))
    with pytest.raises(SceneFormatError, match="ego_history"):
        read_scenes(tmp_path / "x.npz")


def test_padded_polygons_are_bounded(tmp_path):
    # one ring of 5,000 vertices and 500 triangles: V is small, batching pads all to 5,000
    ang = np.linspace(0, 2 * np.pi, 5000, endpoint=False)
    ring = 40 * np.stack([np.cos(ang), np.sin(ang)], -1)
    tris = [np.array([[0, 0], [1, 0], [0, 1]]) + (i % 20, i // 20) for i in range(500)]
    a = _arrays()
    a.update(
        polygon_vertices=np.concatenate([ring, *tris]).astype(np.float32),
        polygon_offsets=np.concatenate([[0, 5000], 5000 + 3 * np.arange(1, 501)]).astype(np.int64),
        polygon_types=np.zeros(501, np.int8),
        polygon_ids=np.arange(501, dtype=np.int64),
        route_lane_ids=np.zeros(0, np.int64),
    )
    _refused(
        a,
        "polygon_offsets",
        "501 polygons padded to the largest ring of 5000 vertices make 2505000",
        tmp_path,
        limit=True,
    )


def test_shard_optional_keys_of_the_wrong_shape_or_dtype_are_errors(tmp_path):
    scenes = [straight_road_scene("s0"), straight_road_scene("s1", with_reference=False)]
    base = stack_shard(scenes)
    cases = {
        "empty reference axis": (
            "reference_trajectory",
            base["reference_trajectory"][:, :0],
            "per scene: shape \\(0, 3\\)",
        ),
        "str reference": ("reference_trajectory", base["reference_trajectory"].astype("<U8"), "dtype <U8"),
        "bytes reference": ("reference_trajectory", base["reference_trajectory"].astype("S8"), "dtype \\|S8"),
        "float cameras": ("camera_paths", np.ones((2, 8), np.float32), "dtype float32 but the format requires str"),
    }
    for name, (key, value, match) in cases.items():
        arrays = {**base, key: value}
        with pytest.raises(SceneFormatError, match=match) as ei:
            read_scenes(write_npz(tmp_path / "s.npz", arrays))
        assert ei.value.key == key, name
    back = read_scenes(write_shard(tmp_path / "ok.npz", scenes))
    assert back[1].reference_trajectory is None  # all-NaN padding still means "none"


def test_scene_count_of_a_shard_is_bounded(tmp_path):
    scenes = [straight_road_scene(f"s{i}") for i in range(3)]
    p = write_shard(tmp_path / "s.npz", scenes)
    with pytest.raises(SceneLimitError, match="3 scenes \\(limit max_scenes_per_file = 2\\)"):
        read_scenes(p, ReadLimits(max_scenes_per_file=2))


def test_unknown_keys_are_not_read(tmp_path):
    a = _arrays()
    a["vendor_extension"] = np.zeros((7, 7, 7))
    (s,) = read_scenes(write_npz(tmp_path / "x.npz", a))
    assert s.token == "lim"


def test_scenes_without_polygons_or_agents_are_valid():
    a = dataclasses.replace(
        straight_road_scene("bare"),
        polygon_vertices=np.zeros((0, 2), np.float32),
        polygon_offsets=np.zeros(1, np.int64),
        polygon_types=np.zeros(0, np.int8),
        polygon_ids=np.zeros(0, np.int64),
        route_lane_ids=np.zeros(0, np.int64),
    ).to_arrays()
    validate_arrays(a)


def test_shard_padding_is_no_centerline_gap(tmp_path):
    # the shorter centerline is padded with zeros up to the longer one: not a 60 m jump
    scenes = [straight_road_scene("long"), straight_road_scene("short", x_min=-20.0, x_max=60.0)]
    back = read_scenes(write_shard(tmp_path / "s.npz", scenes))
    assert [len(s.centerline) for s in back] == [181, 81]
    spread = stack_shard(scenes)
    spread["centerline"] = spread["centerline"].copy()
    spread["centerline"][1, 40, 0] += 5.0  # now a real gap inside the short one
    with pytest.raises(SceneFormatError, match="vertices 39 and 40 are 6 m apart") as ei:
        read_scenes(write_npz(tmp_path / "gap.npz", spread))
    assert ei.value.token == "short"
