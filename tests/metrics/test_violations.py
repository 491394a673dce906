"""Violation metrics (exact polygon test vs shapely, speed buckets, DDP-style merging) and the
`feax feasibility` report."""

import csv

import numpy as np
import pytest
import torch
from shapely.geometry import Point, Polygon
from shapely.ops import unary_union

from feax.cli import main
from feax.data.scene import collate_scenes, write_shard
from feax.geometry.boxes import ego_footprint
from feax.metrics import CurvatureViolationRate, DrivableAreaViolationRate, ViolationsBySpeed
from feax.metrics.violations import drivable_violation, speed_bucket
from feax.testing import straight_road_scene
from feax.types import PolygonType
from tests.helpers import CONFORMANCE

SHARED = str(CONFORMANCE)  # the PDMS conformance fixture


def plan(speed=10.0, y_end=0.0, radius=None):
    t = torch.arange(1, 9, dtype=torch.float32) * 0.5
    if radius is not None:
        phi = speed * t / radius
        return torch.stack([radius * torch.sin(phi), radius * (1 - torch.cos(phi)), phi], -1)
    y = y_end * (t / 4) ** 2
    return torch.stack([speed * t, y, torch.atan(y_end * t / 80)], -1)


def shapely_violation(poses, scene):
    drivable = unary_union([Polygon(p) for p in scene.polygons(PolygonType.DRIVABLE)])
    corners = ego_footprint(poses).reshape(-1, 2).numpy()
    return not all(drivable.contains(Point(c)) for c in corners)


def test_curvature_violation_rate():
    m = CurvatureViolationRate()
    m.update(torch.stack([plan(), plan(radius=3.0, speed=3.0), plan(radius=50.0, speed=8.0)]))
    m.update(torch.stack([plan(radius=20.0, speed=14.0)])[:, None])  # (B, G, H, 3): a_lat 9.8 m/s^2
    assert m.compute().item() == pytest.approx(2 / 4)
    m.reset()
    assert m.violations.item() == 0 and m.total.item() == 0


def test_drivable_violation_matches_shapely_on_random_plans():
    scenes = [straight_road_scene("a"), straight_road_scene("b", lane_width=3.0, num_lanes=1)]
    batch = collate_scenes(scenes)
    rng = np.random.default_rng(0)
    ends = (-2.0, -0.3, 0.0, 0.2, 2.0, 4.0)
    plans = torch.stack([torch.stack([plan(rng.uniform(2, 15), y) for y in ends]) for _ in scenes])
    got = drivable_violation(plans, batch)
    expect = torch.tensor([[shapely_violation(plans[b, g], scenes[b]) for g in range(6)] for b in range(2)])
    assert got.tolist() == expect.tolist()
    assert 0 < expect.sum() < expect.numel()  # both outcomes exercised
    m = DrivableAreaViolationRate()
    m.update(plans, batch)
    assert m.compute().item() == pytest.approx(expect.float().mean().item())


def test_violations_by_speed_bucket():
    slow, fast = straight_road_scene("slow", speed=1.0), straight_road_scene("fast", speed=2.0)  # 2.0 is >= 2
    batch = collate_scenes([slow, fast, straight_road_scene("fast2", speed=9.0)])
    assert speed_bucket(batch).tolist() == [0, 1, 1]
    m = ViolationsBySpeed()
    plans = torch.stack([plan(radius=3.0, speed=1.0), plan(y_end=-3.0), plan()])
    m.update(plans, batch)
    out = m.compute()
    assert out["plans"].tolist() == [1, 2]
    assert out["curvature"].tolist() == [1, 0]
    assert out["drivable"].tolist() == [1, 1]  # the hairpin leaves the road too; so does the y = -3 m drift
    assert m.bucket_names == ["0-2 m/s", ">=2 m/s"]


def test_states_merge_like_a_ddp_sync():
    batch = collate_scenes([straight_road_scene("a", speed=1.0), straight_road_scene("b", speed=5.0)])
    p1 = torch.stack([plan(radius=3.0, speed=3.0), plan()])
    p2 = torch.stack([plan(y_end=-3.0), plan(radius=3.0, speed=3.0)])
    for cls in (CurvatureViolationRate, DrivableAreaViolationRate, ViolationsBySpeed):
        whole, a, b = cls(), cls(), cls()
        whole.update(p1, batch)
        whole.update(p2, batch)
        a.update(p1, batch)
        b.update(p2, batch)
        a.merge_state(b)
        got, want = a.compute(), whole.compute()
        if isinstance(want, dict):
            for k in want:
                assert torch.equal(got[k], want[k])
        else:
            assert got.item() == want.item()
        assert all(getattr(r, "__name__", "") == "dim_zero_sum" for r in a._reductions.values())


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match=r"\(B, H, 3\)"):
        CurvatureViolationRate().update(torch.zeros(8, 3))
    with pytest.raises(ValueError, match="increasing"):
        ViolationsBySpeed(edges=(5.0, 2.0))


# ------------------------------------------------------------------------------ the command
def test_feasibility_command_report(tmp_path, capsys):
    # s2: a standing expert (the standstill bucket) with a standing plan jittered by 2 mm
    scenes = [straight_road_scene("s0"), straight_road_scene("s1", speed=3.0), straight_road_scene("s2", speed=0.0)]
    write_shard(tmp_path / "scenes" / "shard.npz", scenes)
    t = torch.arange(1, 9, dtype=torch.float32) * 0.5
    jitter = torch.stack([0.002 * torch.sin(5 * t), 0.002 * torch.cos(3 * t), 0 * t], -1)
    traj = torch.stack(
        [
            torch.stack([plan(), plan(y_end=-3.0)]),
            torch.stack([plan(radius=3.0, speed=3.0), plan(speed=3.0)]),
            torch.stack([jitter, plan(speed=0.0)]),
        ]
    )
    np.savez(tmp_path / "p.npz", tokens=np.array(["s0", "s1", "s2"]), trajectories=traj.numpy())
    rc = main(
        [
            "feasibility",
            "--scenes",
            str(tmp_path / "scenes"),
            "--proposals",
            str(tmp_path / "p.npz"),
            "--out",
            str(tmp_path / "r.csv"),
        ]
    )
    assert rc == 0
    rows = list(csv.DictReader(open(tmp_path / "r.csv")))
    assert [(r["token"], r["proposal"]) for r in rows] == [(f"s{i}", str(k)) for i in range(3) for k in range(2)]
    assert list(rows[0]) == [
        "token",
        "proposal",
        "bucket",
        "max_abs_curvature",
        "curvature_violation",
        "curvature_violation_physical",
        "expert_curvature_violation",
        "expert_curvature_violation_physical",
        "drivable_violation",
        "min_corner_sdf_m",
    ]
    assert [r["bucket"] for r in rows] == [">=2 m/s"] * 4 + ["standstill"] * 2
    assert [r["curvature_violation"] for r in rows] == ["0", "0", "1", "0", "1", "0"]
    # the jitter violates only faithfully; the 3 m arc at 3 m/s also physically
    assert [r["curvature_violation_physical"] for r in rows] == ["0", "0", "1", "0", "0", "0"]
    assert {r["expert_curvature_violation"] for r in rows} == {"0"}
    assert [r["drivable_violation"] for r in rows] == ["0", "1", "1", "0", "0", "0"]
    # straight plan on y = 0: corners 1.1485 m inside the right edge (y = -1.75)
    assert float(rows[0]["min_corner_sdf_m"]) == pytest.approx(1.75 - 1.1485, abs=0.2)
    assert float(rows[2]["max_abs_curvature"]) > 0.166 and float(rows[0]["max_abs_curvature"]) < 1e-4
    # the printed four numbers per bucket, recomputed from the CSV
    out = capsys.readouterr().out
    for name in ("standstill", "0-2 m/s", ">=2 m/s", "all"):
        sel = [r for r in rows if name == "all" or r["bucket"] == name]
        line = next(x for x in out.splitlines() if x.startswith(name + " "))
        cells = line[len(name) :].split()
        assert int(cells[0]) == len(sel)
        for c, col in zip(
            cells[1:],
            ("curvature_violation", "curvature_violation_physical", "expert_curvature_violation", "drivable_violation"),
        ):
            want = 100 * sum(r[col] == "1" for r in sel) / len(sel) if sel else float("nan")
            assert (c == "nan" and not sel) or float(c) == pytest.approx(want, abs=0.006), (name, col)


def test_feasibility_command_missing_token(tmp_path, capsys):
    write_shard(tmp_path / "s.npz", [straight_road_scene("s0")])
    np.savez(tmp_path / "p.npz", tokens=np.array(["nope"]), trajectories=np.zeros((1, 1, 8, 3), np.float32))
    rc = main(
        [
            "feasibility",
            "--scenes",
            str(tmp_path / "s.npz"),
            "--proposals",
            str(tmp_path / "p.npz"),
            "--out",
            str(tmp_path / "r.csv"),
        ]
    )
    assert rc != 0
    err = capsys.readouterr().err
    assert "'nope'" in err and "Traceback" not in err
    np.savez(tmp_path / "bad.npz", tokens=np.array(["s0"]), trajectories=np.zeros((1, 8, 3), np.float32))
    rc = main(
        [
            "feasibility",
            "--scenes",
            str(tmp_path / "s.npz"),
            "--proposals",
            str(tmp_path / "bad.npz"),
            "--out",
            str(tmp_path / "r.csv"),
        ]
    )
    assert rc != 0 and "'trajectories'" in capsys.readouterr().err


def test_conformance_fixture_sdf_sign_agrees_with_the_exact_test(tmp_path):
    rc = main(
        [
            "feasibility",
            "--scenes",
            f"{SHARED}/scenes",
            "--proposals",
            f"{SHARED}/proposals.npz",
            "--out",
            str(tmp_path / "r.csv"),
        ]
    )
    assert rc == 0
    rows = list(csv.DictReader(open(tmp_path / "r.csv")))
    assert len(rows) == 80
    # the SDF is a raster, the polygon test exact: they agree away from the boundary
    for r in rows:
        d = float(r["min_corner_sdf_m"])
        if abs(d) > 0.2:
            assert (d < 0) == (r["drivable_violation"] == "1"), r


@pytest.mark.parametrize("module", ["feax.metrics.violations", "feax.geometry.curvature", "feax.guidance.update"])
def test_docstring_examples(module):
    import doctest
    import importlib

    result = doctest.testmod(importlib.import_module(module), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
