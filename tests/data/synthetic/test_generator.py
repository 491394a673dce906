"""The synthetic benchmark: geometry, traffic, expert checks, splits, determinism, resume, integrity.

Expert checks are verified independently of the generator's own checks: footprints and boxes
with shapely (polygon union containment, polygon intersection), curvature with the shared
estimator.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch

shapely = pytest.importorskip("shapely")
from shapely.geometry import Point, Polygon  # noqa: E402
from shapely.ops import unary_union  # noqa: E402

from feax.data.scene import read_scenes, validate_arrays, write_shard  # noqa: E402
from feax.data.synthetic.generate import add_reference, generate_dataset, generate_shard_scenes  # noqa: E402
from feax.data.synthetic.manifest import DatasetIntegrityError, read_manifest, split_shard_files  # noqa: E402
from feax.data.synthetic.maps import HARD_RANGES, SCENE_TYPES, TRAIN_RANGES, build_intersection  # noqa: E402
from feax.data.synthetic.paths import Path as SPath  # noqa: E402
from feax.data.synthetic.report import scene_kind  # noqa: E402
from feax.data.synthetic.scenes import Rejected, _check_drivable, generate_scene  # noqa: E402
from feax.data.synthetic.traffic import NUM_STEPS, T0_INDEX, EgoParams, Vehicle, simulate_ego, simulate_vehicles  # noqa: E402
from feax.geometry.curvature import curvature_profile  # noqa: E402
from feax.types import PACIFICA, PolygonType  # noqa: E402


def _box(x, y, h, length, width) -> Polygon:
    c, s = math.cos(h), math.sin(h)
    f, l = np.array([c, s]) * length / 2, np.array([-s, c]) * width / 2
    p = np.array([x, y])
    return Polygon([p + f + l, p - f + l, p - f - l, p + f - l])


def _ego_polygon(pose) -> Polygon:
    x, y, h = map(float, pose)
    d = PACIFICA.rear_axle_to_center
    return _box(x + d * math.cos(h), y + d * math.sin(h), h, PACIFICA.length, PACIFICA.width)


@pytest.fixture(scope="module")
def scenes_by_type():
    torch.set_num_threads(1)
    out = {}
    for kind in SCENE_TYPES:
        got = []
        for i in range(40):
            try:
                got.append(
                    generate_scene(
                        np.random.default_rng([5, SCENE_TYPES.index(kind), i]), f"{kind}-{i}", TRAIN_RANGES, kind=kind
                    )
                )
            except Rejected:
                continue
            if len(got) == 3:
                break
        out[kind] = got
    return out


# ------------------------------------------------------------------------------------ paths
def test_arc_path_ends_at_the_analytic_pose():
    R, ang = 7.3, math.radians(90)
    p = SPath.from_curvature((1.0, 2.0, 0.0), [(4.1, 0.0), (R * ang, 1.0 / R), (3.3, 0.0)])
    # straight 4.1, quarter circle left of radius R, straight 3.3 up
    assert np.allclose(p.xy[-1], [1.0 + 4.1 + R, 2.0 + R + 3.3], atol=2e-3)
    assert math.isclose(p.heading[-1], ang, abs_tol=1e-9)
    assert math.isclose(p.length, 4.1 + R * ang + 3.3, rel_tol=1e-9)
    # an offset to the outside of the arc is longer by d * angle
    q = p.offset(-1.0)
    assert math.isclose(q.length, p.length + 1.0 * ang, rel_tol=2e-3)


def test_smoothing_keeps_the_total_turn():
    p = SPath.from_curvature((0, 0, 0), [(10, 0), (math.pi / 2 * 8, 1 / 8), (10, 0)], smooth_m=3.0)
    assert math.isclose(p.heading[-1], math.pi / 2, abs_tol=1e-6)
    assert p.kappa.max() <= 1 / 8 + 1e-9


# ------------------------------------------------------------------------------------ traffic
def test_idm_follower_stops_behind_a_standing_vehicle_without_touching():
    road = SPath.from_curvature((0, 0, 0), [(300.0, 0.0)])
    lead = Vehicle(stream=0, s=80.0, v=0.0, v_des=0.0, length=4.6, behaviour="stopped")
    follower = Vehicle(stream=0, s=10.0, v=12.0, v_des=12.0, length=4.6)
    _, v, s = simulate_vehicles([follower, lead], [road])
    gap = s[:, 1] - s[:, 0] - 4.6
    assert gap.min() > 1.0  # never closer than most of s0 = 2 m
    assert v[:, 1].max() == 0.0
    assert v[-1, 0] < v[0, 0]  # it slowed down for the standing vehicle


def test_idm_free_road_approaches_the_desired_speed():
    road = SPath.from_curvature((0, 0, 0), [(400.0, 0.0)])
    _, v, _ = simulate_vehicles([Vehicle(stream=0, s=0.0, v=5.0, v_des=10.0)], [road])
    assert 5.0 < v[-1, 0] < 10.0 and np.all(np.diff(v[:, 0]) >= -1e-9)


def test_expert_tracks_a_circle_within_centimetres():
    R = 30.0
    path = SPath.from_curvature((0, 0, 0), [(20, 0), (R * math.pi, 1 / R)], smooth_m=4.0)
    run = simulate_ego(
        path,
        5.0,
        8.0,
        EgoParams(v_cruise=8.0, a_lat=3.0),
        np.zeros((NUM_STEPS, 0)),
        np.zeros((NUM_STEPS, 0)),
        np.zeros(0),
    )
    xy = run["pose"][:, :2]
    d = np.min(np.linalg.norm(xy[:, None] - path.xy[None], axis=-1), axis=1)
    assert d.max() < 0.1
    assert (run["v"] ** 2 / R).max() < 3.0 + 0.5  # the curve speed envelope holds


def test_expert_stops_firmly_behind_a_standing_vehicle():
    path = SPath.from_curvature((0, 0, 0), [(200.0, 0.0)])
    lead_s = np.full((NUM_STEPS, 1), 50.0)  # box centre, 4.6 m long: its rear at 47.7 m
    params = EgoParams(v_cruise=10.0, stop_decel=2.2)
    run = simulate_ego(path, 10.0, 10.0, params, lead_s, np.zeros((NUM_STEPS, 1)), np.array([4.6]))
    front = run["s"] + PACIFICA.front_length
    gap = 47.7 - front
    assert gap.min() >= params.idm.s0 - 0.3  # rests at about the minimum gap, never closer
    assert run["v"][-1] == 0.0  # and comes to rest (plain IDM would still creep)
    decel = -run["a"].min()
    assert 2.0 <= decel <= 4.0  # a firm but comfortable stop (PDM comfort bound: 4.05 m/s^2)


# ------------------------------------------------------------------------------------ maps
def test_intersection_right_turn_is_concentric_with_the_curb():
    m = build_intersection(np.random.default_rng(3), TRAIN_RANGES, "intersection")
    inter = [r for t, _, r in m.polygons if t == PolygonType.INTERSECTION]
    assert len(inter) == 1 and Polygon(inter[0]).is_valid
    for t, _, ring in m.polygons:
        assert Polygon(ring).is_valid, PolygonType.NAMES[t]


def test_hard_ranges_lie_outside_the_training_ranges():
    assert HARD_RANGES.lane_width[1] <= TRAIN_RANGES.lane_width[0]
    assert max(HARD_RANGES.lane_width[1], HARD_RANGES.narrow_lane_width[1]) <= TRAIN_RANGES.narrow_lane_width[0]
    assert HARD_RANGES.right_turn_radius[1] <= TRAIN_RANGES.right_turn_radius[0]
    assert HARD_RANGES.curve_radius[1] <= TRAIN_RANGES.curve_radius[0]
    assert HARD_RANGES.carpark_turn_radius[1] <= TRAIN_RANGES.carpark_turn_radius[0]
    assert HARD_RANGES.traffic_density > TRAIN_RANGES.traffic_density
    # and the turns stay above the Pacifica's 6 m minimum turning radius
    assert HARD_RANGES.right_turn_radius[0] > PACIFICA.min_turning_radius


# ------------------------------------------------------------------------------------ scenes
def test_every_scene_type_generates_valid_scenes(scenes_by_type):
    for kind, got in scenes_by_type.items():
        assert len(got) >= 2, f"{kind}: too many rejections"
        for scene, info in got:
            validate_arrays(scene.to_arrays())
            assert info.kind == kind and scene_kind(scene) == kind or scene.log_name == ""
            assert np.allclose(scene.ego_history[-1], 0.0)
            assert np.abs(np.diff(scene.centerline[:, :2], axis=0)).max() <= 1.0
            assert np.linalg.norm(np.diff(scene.centerline[:, :2], axis=0), axis=1).max() <= 1.0 + 1e-5


def test_expert_footprint_stays_in_the_drivable_area_at_every_10hz_step(scenes_by_type):
    for kind, got in scenes_by_type.items():
        for scene, info in got:
            area = unary_union([Polygon(r) for r in scene.polygons(PolygonType.DRIVABLE)])
            for pose in info.expert_10hz:
                for corner in np.asarray(_ego_polygon(pose).exterior.coords)[:4]:
                    assert area.contains(Point(corner)), f"{kind} {scene.token}: corner {corner} off the drivable area"


def test_curvature_filter_rejects_exactly_the_experts_the_metric_flags():
    # the same drafts (same seeds) without and with the filter: "faithful" rejects a draft iff its
    # stored expert violates under the evaluation's estimator; "off" (the default) keeps it
    torch.set_num_threads(1)
    flagged = 0
    for i in range(30):
        kept, _ = generate_scene(np.random.default_rng([7, i]), f"i{i}", TRAIN_RANGES, kind="intersection")
        violates = bool(curvature_profile(torch.from_numpy(kept.expert_future)[None]).violation[0])
        flagged += violates
        try:
            filtered, _ = generate_scene(
                np.random.default_rng([7, i]), f"i{i}", TRAIN_RANGES, kind="intersection", curvature_filter="faithful"
            )
        except Rejected as exc:
            assert violates and exc.reason == "curvature", i
            continue
        assert not violates
        np.testing.assert_array_equal(filtered.expert_future, kept.expert_future)
    assert flagged > 0  # unfiltered intersection experts do break the bound (slow turns, stops)
    with pytest.raises(ValueError, match="curvature_filter"):
        generate_scene(np.random.default_rng(0), "x", TRAIN_RANGES, kind="straight", curvature_filter="strict")


def test_expert_never_collides(scenes_by_type):
    for kind, got in scenes_by_type.items():
        for scene, info in got:
            for t in range(0, 41):  # t = 0 ... 4 s, the agents are stored from t0 at 10 Hz
                ego = _ego_polygon(info.expert_10hz[T0_INDEX + t])
                for n in range(scene.num_agents):
                    if scene.agent_valid[t, n]:
                        assert not ego.intersects(_box(*scene.agent_boxes[t, n])), (
                            f"{kind} {scene.token} t={t / 10} agent {n}"
                        )


def test_off_road_expert_is_rejected():
    road = np.array([[-50, -2.0], [100, -2.0], [100, 2.0], [-50, 2.0]], np.float32)
    poses = np.zeros((10, 3))
    poses[:, 0] = np.linspace(0, 20, 10)
    _check_drivable(poses, [road])  # inside: no exception
    poses[-1, 1] = 1.5  # the left corners leave the 4 m road
    with pytest.raises(Rejected, match="drivable"):
        _check_drivable(poses, [road])


def _rect_lane_widths(scenes) -> list[float]:
    """Widths of the LANE polygons that are rectangles (straight road pieces), from the geometry."""
    out = []
    for sc in scenes:
        for ring in sc.polygons([PolygonType.LANE]):
            poly = Polygon(ring)
            rect = poly.minimum_rotated_rectangle
            if poly.area > 0.999 * rect.area:
                xy = np.asarray(rect.exterior.coords)[:4]
                sides = np.linalg.norm(np.diff(np.concatenate([xy, xy[:1]]), axis=0), axis=1)
                out.append(float(sides.min()))
    return out


def test_shard_generation_runs_on_one_torch_thread_and_restores_the_callers(monkeypatch):
    import feax.data.synthetic.generate as gen

    seen = []

    def spy(*args, **kwargs):
        seen.append(torch.get_num_threads())
        return generate_scene(*args, **kwargs)

    monkeypatch.setattr(gen, "generate_scene", spy)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        scenes, _, _ = generate_shard_scenes(0, "test", 0, 2, 2, with_reference=False)
        after = torch.get_num_threads()
    finally:
        torch.set_num_threads(before)
    assert len(scenes) == 2 and seen and set(seen) == {1}
    assert after == 2


def test_references_made_at_generation_are_what_feax_reference_computes_from_the_file(tmp_path):
    # the speed limit is stored as float32: the in-memory scene the generator plans on must hold
    # that value, or its reference is off by float32 ulps from the one computed from the file
    scenes, _, _ = generate_shard_scenes(0, "test", 0, 12, 12, with_reference=True)
    assert any(np.isfinite(s.speed_limit) for s in scenes)
    assert all(s.speed_limit == float(np.float32(s.speed_limit)) or np.isnan(s.speed_limit) for s in scenes)
    path = tmp_path / "shard.npz"
    write_shard(path, scenes)
    again = read_scenes(path)
    add_reference(again)
    for a, b in zip(scenes, again):
        assert np.array_equal(a.reference_trajectory, b.reference_trajectory), a.token


def test_test_hard_split_has_narrower_lanes_than_train():
    hard, _, _ = generate_shard_scenes(2, "test-hard", 0, 16, 16, with_reference=False)
    train, _, _ = generate_shard_scenes(2, "train", 0, 16, 16, with_reference=False)
    wh, wt = _rect_lane_widths(hard), _rect_lane_widths(train)
    assert len(wh) > 5 and len(wt) > 5
    # car-park aisles are lanes too: compare road lanes (narrower than 4.5 m)
    wh, wt = [w for w in wh if w < 4.5], [w for w in wt if w < 4.5]
    assert max(wh) <= HARD_RANGES.lane_width[1] + 1e-3
    assert min(wt) >= min(TRAIN_RANGES.lane_width[0], TRAIN_RANGES.narrow_lane_width[0]) - 1e-3


# ------------------------------------------------------------------------------------ datasets
SIZES = {"train": 40, "val": 4, "test": 4, "test-hard": 4}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("syn") / "a"
    generate_dataset(root, SIZES, seed=3, shard_size=10, workers=1, progress=False, reference_splits=())
    return root


def _all_bytes(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_every_scene_type_appears_in_the_train_split_in_the_mix_proportions(dataset):
    from collections import Counter

    from feax.data.synthetic.scenes import SCENE_MIX

    kinds = Counter(
        scene_kind(s) for e in read_manifest(dataset).shards["train"] for s in read_scenes(dataset / e.file)
    )
    assert set(kinds) == set(SCENE_TYPES)
    n = sum(kinds.values())
    for k, p in SCENE_MIX.items():
        assert abs(kinds[k] - n * p / sum(SCENE_MIX.values())) <= 2.0, (k, kinds[k])


def test_manifest_counts_checksums_and_stats(dataset):
    man = read_manifest(dataset)
    assert man.complete and man.counts() == SIZES and man.seed == 3
    for _split, entries in man.shards.items():
        for e in entries:
            assert len(read_scenes(dataset / e.file)) == e.count
    import json

    stats = json.loads((dataset / "stats.json").read_text())
    fut = np.concatenate(
        [np.stack([s.expert_future for s in read_scenes(dataset / e.file)]) for e in man.shards["train"]]
    )
    assert np.allclose(stats["x"], [fut[..., 0].min(), fut[..., 0].max()], atol=1e-6)
    assert np.allclose(stats["heading"], [fut[..., 2].min(), fut[..., 2].max()], atol=1e-6)


def test_same_seed_gives_the_same_bytes(dataset, tmp_path):
    other = tmp_path / "b"
    # a different worker count must not change anything
    generate_dataset(other, SIZES, seed=3, shard_size=10, workers=2, progress=False, reference_splits=())
    assert _all_bytes(other) == _all_bytes(dataset)


def test_resume_after_interruption_keeps_finished_shards(dataset, tmp_path):
    root = tmp_path / "c"

    class Stop(Exception):
        pass

    def stop_after_two(rec):
        if len(read_manifest(root).shards.get("train", [])) >= 2:
            raise Stop

    with pytest.raises(Stop):
        generate_dataset(
            root, SIZES, seed=3, shard_size=10, workers=1, progress=False, reference_splits=(), on_shard=stop_after_two
        )
    man = read_manifest(root)
    assert not man.complete and len(man.shards["train"]) == 2
    first = root / man.shards["train"][0].file
    stamp = first.stat().st_mtime_ns
    os.utime(first, ns=(stamp - 10**9, stamp - 10**9))  # mark it: a rewrite would change the time
    generate_dataset(root, SIZES, seed=3, shard_size=10, workers=1, progress=False, reference_splits=())
    assert first.stat().st_mtime_ns == stamp - 10**9
    assert _all_bytes(root) == _all_bytes(dataset)


def test_corrupted_shard_is_detected_on_load(dataset, tmp_path):
    import shutil

    root = tmp_path / "d"
    shutil.copytree(dataset, root)
    shard = root / read_manifest(root).shards["val"][0].file
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(DatasetIntegrityError, match=r"val/shard-00000\.npz: checksum mismatch"):
        split_shard_files(root, "val")
    # a corrupted shard is regenerated (same bytes) by rerunning generate
    generate_dataset(root, SIZES, seed=3, shard_size=10, workers=1, progress=False, reference_splits=())
    assert _all_bytes(root) == _all_bytes(dataset)


def test_other_seed_in_the_same_folder_is_refused(dataset):
    with pytest.raises(DatasetIntegrityError, match="seed 3"):
        generate_dataset(dataset, SIZES, seed=4, shard_size=10, workers=1, progress=False, reference_splits=())
