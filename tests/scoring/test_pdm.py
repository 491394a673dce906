"""Hand-built scenes with known answers (feax.testing.straight_road_scene)."""

import math

import numpy as np
import pytest
import torch

from feax.data.scene import collate_scenes
from feax.scoring import PDMScorer, aggregate
from feax.scoring.pdm import score_states
from feax.scoring.simulator import initial_states, proposal_reference_poses, simulate
from feax.testing import AgentSpec, straight_road_scene
from feax.types import AgentType

T = np.arange(1, 9) * 0.5


def _line(speed, y=0.0, accel=0.0):
    x = speed * T + 0.5 * accel * T**2
    return np.stack([x, np.full_like(T, y), np.zeros_like(T)], -1)


def _score(scene, *proposals, **kw):
    traj = torch.from_numpy(np.stack(proposals)[None].astype(np.float64))
    return PDMScorer(**kw).score(collate_scenes([scene]), traj)


def _row(res, g=0):
    return {k: float(getattr(res, k)[0, g]) for k in ("nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms")}


def test_straight_cruise_scores_one_everywhere():
    r = _score(straight_road_scene(speed=10.0), _line(10.0))
    assert _row(r) == pytest.approx({"nc": 1, "dac": 1, "ddc": 1, "ttc": 1, "ep": 1, "comfort": 1, "pdms": 1}, abs=1e-8)
    assert abs(float(r.progress_m[0, 0]) - 40.0) < 1e-6


def test_leaving_the_road_gives_dac_zero():
    # road spans y in [-1.75, 5.25]; drift right to y = -5
    drift = _line(10.0)
    drift[:, 1] = -5.0 * (T / 4.0)
    drift[:, 2] = math.atan2(-5.0, 40.0)
    r = _score(straight_road_scene(speed=10.0), drift)
    row = _row(r)
    assert row["dac"] == 0 and row["ep"] == 0 and row["pdms"] == 0
    assert bool(r.non_drivable[0, 0, -1]) and not bool(r.non_drivable[0, 0, 0])


@pytest.mark.parametrize(
    "agent_type,expected_nc",
    [(AgentType.TRAFFIC_CONE, 0.5), (AgentType.VEHICLE, 0.0), (AgentType.BARRIER, 0.5), (AgentType.PEDESTRIAN, 0.0)],
)
def test_hitting_a_static_object_or_a_stopped_agent(agent_type, expected_nc):
    size = (0.6, 0.6) if agent_type != AgentType.VEHICLE else (4.5, 1.9)
    scene = straight_road_scene(
        speed=10.0, agents=[AgentSpec(x=30.0, y=0.0, type=agent_type, length=size[0], width=size[1])]
    )
    r = _score(scene, _line(10.0))
    assert float(r.nc[0, 0]) == expected_nc
    assert bool(r.at_fault_collision[0, 0])
    # EP is masked by NC before normalisation: 0.5 * 40 m against the reference, which also hits
    if expected_nc == 0:
        assert float(r.pdms[0, 0]) == 0.0


def test_rear_ended_while_stopped_is_not_at_fault():
    car = AgentSpec(x=-20.0, y=0.0, speed=10.0)  # drives into the stopped ego from behind
    scene = straight_road_scene(speed=0.0, agents=[car])
    r = _score(scene, np.zeros((8, 3)))
    assert float(r.states[0, 0, :, 3].abs().max()) <= 0.05  # the ego really is stopped
    assert float(r.nc[0, 0]) == 1.0 and not bool(r.at_fault_collision[0, 0])
    assert float(r.ttc[0, 0]) == 1.0  # TTC skips hits below 0.005 m/s


def test_rear_ended_while_moving_is_active_rear_not_at_fault():
    car = AgentSpec(x=-15.0, y=0.0, speed=12.0)
    scene = straight_road_scene(speed=2.0, agents=[car])
    r = _score(scene, _line(2.0))
    assert float(r.nc[0, 0]) == 1.0
    # the same car parked ahead of the ego in its path is the ego's fault
    ahead = straight_road_scene(speed=2.0, agents=[AgentSpec(x=9.0, y=0.0, speed=0.0)])
    assert float(_score(ahead, _line(2.0)).nc[0, 0]) == 0.0


def _touches(res, scene, g=0):
    from feax.geometry.boxes import boxes_overlap

    st = res.states[0, g]
    th = st[:, 2]
    centre = st[:, :2] + 1.461 * torch.stack([torch.cos(th), torch.sin(th)], -1)
    b = torch.from_numpy(scene.agent_boxes[:41, 0].astype(np.float64))
    return bool(boxes_overlap(centre, th, 2.588, 1.1485, b[:, :2], b[:, 2], b[:, 3] / 2, b[:, 4] / 2).any())


def test_lateral_collision_at_fault_only_across_lanes():
    # a car in the left lane, beside the ego's rear half, drifting into the ego's lane: a
    # sideswipe that never touches the ego's front bumper (ACTIVE_LATERAL)
    car = AgentSpec(x=-1.0, y=3.5, heading=-0.05, speed=10.0)
    scene = straight_road_scene(speed=10.0, agents=[car])
    keep = _score(scene, _line(10.0))  # ego inside its lane: not at fault
    assert _touches(keep, scene)
    assert float(keep.nc[0, 0]) == 1.0 and not bool(keep.multiple_lanes[0, 0].any())
    straddle = _score(scene, _line(10.0, y=1.0))  # ego across the lane line: at fault
    assert _touches(straddle, scene) and bool(straddle.multiple_lanes[0, 0].any())
    assert float(straddle.nc[0, 0]) == 0.0


def test_zigzag_fails_comfort():
    zig = _line(10.0)
    zig[:, 1] = 3.5 + np.where(np.arange(8) % 2 == 0, -1.5, 1.5)  # weaving around the second lane
    zig[:, 2] = np.where(np.arange(8) % 2 == 0, -0.5, 0.5)
    r = _score(straight_road_scene(speed=10.0, num_lanes=4), zig)
    assert float(r.comfort[0, 0]) == 0.0 and float(r.dac[0, 0]) == 1.0
    assert abs(float(r.pdms[0, 0]) - (5 * float(r.ep[0, 0]) + 5 * float(r.ttc[0, 0])) / 12) < 1e-12


def test_ttc_catches_a_stopped_car_ahead_at_speed():
    # constant 10 m/s: the front bumper reaches 44.05 m at 4 s, short of the car's rear at
    # 47.75 m (no collision), but the 0.9 s projection crosses it from t = 3.5 s
    near = straight_road_scene(speed=10.0, agents=[AgentSpec(x=50.0, y=0.0)])
    r = _score(near, _line(10.0))
    assert float(r.nc[0, 0]) == 1.0 and float(r.ttc[0, 0]) == 0.0
    far = straight_road_scene(speed=10.0, agents=[AgentSpec(x=60.0, y=0.0)])
    assert float(_score(far, _line(10.0)).ttc[0, 0]) == 1.0


def test_ep_is_normalised_per_reference_proposal_pair():
    scene = straight_road_scene(speed=10.0)  # reference: 10 m/s, about 40 m
    r = _score(scene, _line(10.0), _line(5.0), _line(12.0, accel=0.0))
    ref_p = float(r.reference.progress_m[0, 0])
    p = r.progress_m[0].tolist()
    assert abs(ref_p - 40.0) < 1e-6
    assert float(r.ep[0, 2]) == 1.0  # faster than the reference
    # the slow proposal is normalised by the reference, not by the fastest proposal
    assert abs(float(r.ep[0, 1]) - p[1] / ref_p) < 1e-12
    assert abs(float(r.ep[0, 1]) - p[1] / p[2]) > 0.05


def test_ep_is_one_below_the_5m_threshold():
    # 1 m/s towards a parked car whose rear is at 6.75 m: the reference and the 1 m/s proposal
    # hit it (NC 0), stopping or creeping at 0.5 m/s does not; all progress is under 5 m
    scene = straight_road_scene(speed=1.0, agents=[AgentSpec(x=9.0, y=0.0)])
    r = _score(scene, np.zeros((8, 3)), _line(0.5), _line(1.0))
    assert float(r.progress_m.max()) < 5.0 and float(r.progress_m[0, 1]) > 1.0
    assert r.nc[0].tolist() == [1.0, 1.0, 0.0]
    assert r.ep[0].tolist() == [1.0, 1.0, 0.0]  # 1 where NC * DAC != 0, not progress / max


def _rigid(scene, angle, tx, ty):
    c, s = math.cos(angle), math.sin(angle)
    Rm = np.array([[c, -s], [s, c]])

    def pts(a):
        return (np.asarray(a, np.float64) @ Rm.T + [tx, ty]).astype(np.float64)

    boxes = scene.agent_boxes.astype(np.float64).copy()
    boxes[..., :2] = pts(boxes[..., :2])
    boxes[..., 2] = boxes[..., 2] + angle
    center = scene.centerline.astype(np.float64).copy()
    center[:, :2] = pts(center[:, :2])
    return dict(
        polygon_vertices=pts(scene.polygon_vertices),
        agent_boxes=boxes,
        centerline=center,
        agent_velocity=scene.agent_velocity @ Rm.T,
    )


def test_scores_are_invariant_to_a_rigid_transform_of_the_whole_scene():
    agents = [
        AgentSpec(x=35.0, y=0.3),
        AgentSpec(x=-12.0, y=3.5, speed=14.0),
        AgentSpec(x=20.0, y=0.2, type=AgentType.TRAFFIC_CONE, length=0.5, width=0.5),
    ]
    scene = straight_road_scene(speed=9.0, agents=agents)
    props = [_line(9.0), _line(9.0, y=2.0), _line(4.0), _line(9.0, y=-4.0)]
    zig = _line(8.0)
    zig[:, 1] = 2.0 + np.where(np.arange(8) % 2 == 0, -1.5, 1.5)
    zig[:, 2] = np.where(np.arange(8) % 2 == 0, -0.5, 0.5)
    props.append(zig)
    traj = torch.from_numpy(np.stack(props).astype(np.float64))
    grid = proposal_reference_poses(traj)
    s0 = initial_states(torch.tensor([[9.0, 0.0]], dtype=torch.float64), torch.zeros(1, 2, dtype=torch.float64)).repeat(
        len(props), 1
    )
    base = score_states(collate_scenes([scene]).to(torch.float64), simulate(s0, grid)[None])
    angle, tx, ty = 2.4, 120.0, -75.0
    moved = _rigid(scene, angle, tx, ty)
    batch = collate_scenes([scene]).to(torch.float64)
    polys = torch.from_numpy(moved["polygon_vertices"])
    off = scene.polygon_offsets
    for i in range(scene.num_polygons):
        ring = polys[off[i] : off[i + 1]]
        batch.polygons[0, i, : len(ring)] = ring
        batch.polygons[0, i, len(ring) :] = ring[0]
    batch = batch.replace(
        agent_boxes=torch.from_numpy(moved["agent_boxes"])[None],
        centerline=torch.from_numpy(moved["centerline"])[None],
        agent_velocity=torch.from_numpy(moved["agent_velocity"])[None],
    )
    g2 = grid.clone()
    c, s = math.cos(angle), math.sin(angle)
    g2[..., 0] = c * grid[..., 0] - s * grid[..., 1] + tx
    g2[..., 1] = s * grid[..., 0] + c * grid[..., 1] + ty
    g2[..., 2] = torch.remainder(grid[..., 2] + angle + math.pi, 2 * math.pi) - math.pi
    s0m = s0.clone()
    s0m[:, 0], s0m[:, 1], s0m[:, 2] = tx, ty, angle - 2 * math.pi if angle > math.pi else angle
    other = score_states(batch, simulate(s0m, g2)[None])
    for k in ("nc", "dac", "ddc", "ttc", "comfort"):
        assert torch.equal(base[k], other[k]), k
    assert (base["progress_m"] - other["progress_m"]).abs().max() < 1e-9
    assert set(base["nc"][0].tolist()) >= {0.0, 1.0}  # the case is not trivial
    assert base["dac"][0].tolist().count(0.0) >= 1 and base["comfort"][0].tolist().count(0.0) >= 1


def test_nan_policy():
    scene = straight_road_scene(speed=10.0)
    bad = _line(10.0)
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="straight"):
        _score(scene, _line(10.0), bad)
    r = _score(scene, _line(10.0), bad, _line(5.0), nan_policy="fail")
    assert r.failed[0].tolist() == [False, True, False]
    assert float(r.pdms[0, 1]) == 0.0 and float(r.nc[0, 1]) == 0.0
    clean = _score(scene, _line(10.0), _line(5.0))
    assert torch.equal(r.pdms[0, [0, 2]], clean.pdms[0])


def test_malformed_shapes_raise():
    batch = collate_scenes([straight_road_scene()])
    with pytest.raises(ValueError, match=r"\(B=1, G, H, 3\)"):
        PDMScorer().score(batch, torch.zeros(1, 8, 3))
    with pytest.raises(ValueError, match="8 poses"):
        PDMScorer().score(batch, torch.zeros(1, 2, 6, 3))
    with pytest.raises(ValueError, match="nan_policy"):
        PDMScorer(nan_policy="ignore")
    with pytest.raises(ValueError, match="unknown weight"):
        PDMScorer(weights={"progress": 1.0})


def test_training_weights_and_extra_comfort():
    scene = straight_road_scene(speed=10.0)
    props = (_line(10.0), _line(6.0))
    r = _score(scene, *props, weights={"ep": 10, "ttc": 5, "comfort": 10})
    want = aggregate(r.nc, r.dac, r.ddc, r.ttc, r.ep, r.comfort, {"ep": 10, "ttc": 5, "comfort": 10})
    assert torch.equal(r.pdms, want)
    traj = torch.from_numpy(np.stack(props)[None])
    r2 = PDMScorer(weights={"ep": 10, "ttc": 5, "comfort": 10}).score(
        collate_scenes([scene]), traj, extra_comfort=torch.tensor([[False, True]])
    )
    assert r2.comfort[0].tolist() == [0.0, float(r.comfort[0, 1])]
    assert abs(float(r2.pdms[0, 0]) - (10 * float(r.ep[0, 0]) + 5) / 25) < 1e-12


def test_missing_reference_is_computed_with_pdm_closed():
    from feax.scoring.pdm_closed import pdm_closed_trajectory

    scene = straight_road_scene(speed=8.0, with_reference=False, agents=[AgentSpec(x=40.0, y=0.0)])
    r = _score(scene, _line(8.0))
    ref = pdm_closed_trajectory(scene)
    scene.reference_trajectory = ref.numpy().astype(np.float32)
    r2 = _score(scene, _line(8.0))
    assert abs(float(r.ep[0, 0]) - float(r2.ep[0, 0])) < 1e-6
    assert float(r.reference.nc[0, 0]) == 1.0  # PDM-Closed does not hit the parked car


def _busy_scene(seed):
    rng = np.random.default_rng(seed)
    agents = []
    for i in range(25):
        kind = rng.choice([AgentType.VEHICLE, AgentType.PEDESTRIAN, AgentType.TRAFFIC_CONE])
        agents.append(
            AgentSpec(
                x=float(rng.uniform(-30, 60)),
                y=float(rng.uniform(-3, 7)),
                heading=float(rng.uniform(-math.pi, math.pi)),
                speed=float(rng.uniform(0, 12)) if kind != AgentType.TRAFFIC_CONE else 0.0,
                length=4.5 if kind == AgentType.VEHICLE else 0.6,
                width=1.9 if kind == AgentType.VEHICLE else 0.6,
                type=int(kind),
                track_id=i + 1,
            )
        )
    return straight_road_scene(token=f"busy{seed}", speed=float(rng.uniform(0, 12)), agents=agents)


def test_sparse_collision_metrics_equal_the_dense_reference():
    from feax.scoring.pdm import collision_metrics, ego_area_flags, no_at_fault_collision, time_to_collision

    scenes = [_busy_scene(i) for i in range(6)]
    rng = np.random.default_rng(7)
    props = []
    for sc in scenes:
        v = float(sc.ego_velocity[0])
        props.append(
            np.stack(
                [
                    _line(v * f, y=dy) + rng.normal(0, 0.3, (8, 3)) * [1, 1, 0.05]
                    for f, dy in zip(rng.uniform(0, 1.5, 8), rng.uniform(-2, 4, 8))
                ]
            )
        )
    batch = collate_scenes(scenes)
    states = PDMScorer().simulate(batch, torch.from_numpy(np.stack(props)))
    flags = ego_area_flags(batch, states)
    nc, fault, ttc = collision_metrics(batch, states, flags)
    nc_d, fault_d = no_at_fault_collision(batch, states, flags)
    ttc_d = time_to_collision(batch, states, flags)
    assert torch.equal(nc, nc_d) and torch.equal(fault, fault_d) and torch.equal(ttc, ttc_d)
    assert {0.0, 0.5, 1.0} <= set(nc.flatten().tolist()) and {0.0, 1.0} <= set(ttc.flatten().tolist())
