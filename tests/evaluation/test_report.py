"""Per-scene rows, CSV round trip, the summary against a plain recomputation from the CSV, compare."""

import csv
import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from feax import evaluation as ev
from feax.data.scene import collate_scenes
from feax.testing import AgentSpec, straight_road_scene


def random_rows(n=200, seed=0, failed=5):
    """Rows with subscores drawn from their NAVSIM value sets and consistent PDMS."""
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        nc = float(rng.choice([0.0, 0.5, 1.0], p=[0.1, 0.05, 0.85]))
        dac = float(rng.choice([0.0, 1.0], p=[0.1, 0.9]))
        ttc = float(rng.choice([0.0, 1.0], p=[0.2, 0.8]))
        c = float(rng.choice([0.0, 1.0], p=[0.1, 0.9]))
        ep = float(rng.uniform(0, 1)) if rng.uniform() > 0.05 else 0.0
        if rng.uniform() < 0.03:  # an 'other' zero: everything weighted is 0
            nc, dac, ttc, c, ep = 1.0, 1.0, 0.0, 0.0, 0.0
        pdms = nc * dac * (5 * ep + 5 * ttc + 2 * c) / 12
        speed = float(rng.choice([0.0, 1.0, 1.999, 2.0, 7.5, 15.0]))
        path = float(rng.choice([0.0, 0.3, 0.499, 0.5, 3.0, 30.0]))
        bucket = "standstill" if path < 0.5 else ("0-2 m/s" if speed < 2.0 else ">=2 m/s")
        ok = i >= failed
        curv = bool(rng.uniform() < 0.15) and ok
        rows.append(
            {
                "token": f"tok{i:04d}",
                "nc": nc if ok else math.nan,
                "dac": dac if ok else math.nan,
                "ddc": 1.0 if ok else math.nan,
                "ttc": ttc if ok else math.nan,
                "ep": ep if ok else math.nan,
                "comfort": c if ok else math.nan,
                "pdms": pdms if ok else math.nan,
                "progress_m": float(rng.uniform(0, 40)) if ok else math.nan,
                "valid": ok,
                "drivable_violation": bool(rng.uniform() < 0.1) and ok,
                "curvature_violation": curv,
                "curvature_violation_physical": curv and bool(rng.uniform() < 0.5),
                "max_abs_curvature": float(rng.uniform(0, 0.3)),
                "expert_curvature_violation": bool(rng.uniform() < 0.1),
                "expert_curvature_violation_physical": bool(rng.uniform() < 0.02),
                "t0_speed": speed,
                "speed_bucket": ev.speed_bucket(speed),
                "expert_path_m": path,
                "bucket": bucket,
                "failure_cause": ev.failure_cause(nc, dac, pdms) if ok else "",
                "scene_type": str(rng.choice(["merge", "carpark", "straight", "unknown"])),
            }
        )
    return rows


def recompute_from_csv(path):
    """An independent reading of results.csv with the csv module and plain arithmetic."""
    with open(path, newline="") as f:
        raw = list(csv.DictReader(f))
    ok = [r for r in raw if r["valid"] == "1"]
    mean = {k: sum(float(r[k]) for r in ok) / len(ok) for k in ("nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms")}
    drv = sum(r["drivable_violation"] == "1" for r in ok)
    dac0 = sum(float(r["dac"]) == 0.0 for r in ok)
    curv = sum(r["curvature_violation"] == "1" for r in ok)
    low = [r for r in ok if float(r["t0_speed"]) < 2.0]
    high = [r for r in ok if float(r["t0_speed"]) >= 2.0]
    zero = [r for r in ok if float(r["pdms"]) == 0.0]
    da0 = [r for r in zero if float(r["dac"]) == 0.0]
    nc0 = [r for r in zero if float(r["nc"]) == 0.0]
    both = [r for r in zero if float(r["dac"]) == 0.0 and float(r["nc"]) == 0.0]
    other = [r for r in zero if float(r["dac"]) != 0.0 and float(r["nc"]) != 0.0]
    buckets = {}
    for name in ("standstill", "0-2 m/s", ">=2 m/s"):
        sel = [
            r
            for r in ok
            if (
                "standstill"
                if float(r["expert_path_m"]) < 0.5
                else "0-2 m/s"
                if float(r["t0_speed"]) < 2.0
                else ">=2 m/s"
            )
            == name
        ]
        assert all(r["bucket"] == name for r in sel)
        buckets[name] = {
            "scenes": len(sel),
            "curvature_violations": sum(r["curvature_violation"] == "1" for r in sel),
            "physical_curvature_violations": sum(r["curvature_violation_physical"] == "1" for r in sel),
            "expert_curvature_violations": sum(r["expert_curvature_violation"] == "1" for r in sel),
            "expert_physical_curvature_violations": sum(r["expert_curvature_violation_physical"] == "1" for r in sel),
            "drivable_violations": sum(r["drivable_violation"] == "1" for r in sel),
        }
    by_type = {}
    for r in ok:
        t = by_type.setdefault(
            r["scene_type"], {"scenes": 0, "zero": 0, "drivable_area": 0, "collision": 0, "both": 0, "other": 0}
        )
        t["scenes"] += 1
        if float(r["pdms"]) == 0.0:
            t["zero"] += 1
            da, col = float(r["dac"]) == 0.0, float(r["nc"]) == 0.0
            t["both" if da and col else "drivable_area" if da else "collision" if col else "other"] += 1
    return {
        "by_type": by_type,
        "buckets": buckets,
        "phys_rate": sum(r["curvature_violation_physical"] == "1" for r in ok) / len(ok),
        "expert_rate": sum(r["expert_curvature_violation"] == "1" for r in ok) / len(ok),
        "n": len(raw),
        "valid": len(ok),
        "mean": mean,
        "drv_rate": drv / len(ok),
        "dac0_rate": dac0 / len(ok),
        "curv_rate": curv / len(ok),
        "low": (
            len(low),
            sum(r["curvature_violation"] == "1" for r in low),
            sum(r["drivable_violation"] == "1" for r in low),
        ),
        "high": (
            len(high),
            sum(r["curvature_violation"] == "1" for r in high),
            sum(r["drivable_violation"] == "1" for r in high),
        ),
        "zero": len(zero),
        "da": len(da0),
        "nc": len(nc0),
        "both": len(both),
        "other": len(other),
    }


def test_failure_cause_and_speed_bucket_rules():
    assert ev.failure_cause(1.0, 0.0, 0.0) == "drivable_area"
    assert ev.failure_cause(0.0, 1.0, 0.0) == "collision"
    assert ev.failure_cause(0.0, 0.0, 0.0) == "both"
    assert ev.failure_cause(1.0, 1.0, 0.0) == "other"
    assert ev.failure_cause(0.5, 1.0, 0.3) == ""
    assert ev.speed_bucket_labels() == ["0-2 m/s", ">=2 m/s"]
    assert ev.speed_bucket(1.999) == "0-2 m/s" and ev.speed_bucket(2.0) == ">=2 m/s"
    assert ev.speed_bucket(5.0, (2.0, 8.0)) == "2-8 m/s"
    with pytest.raises(ValueError, match="increasing"):
        ev.speed_bucket_labels((3.0, 2.0))


def test_summary_equals_recomputation_from_the_csv(tmp_path):
    rows = random_rows()
    summary = ev.write_run(tmp_path, rows, name="r", plots=False)
    ref = recompute_from_csv(tmp_path / "results.csv")
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    for s in (summary, on_disk):
        assert s["num_scenes"] == ref["n"] == 200 and s["num_valid"] == ref["valid"] == 195 and s["num_failed"] == 5
        for k, v in ref["mean"].items():
            assert s["scores"][k] == pytest.approx(v, abs=1e-12), k
        assert s["violations"]["drivable_area_rate"] == pytest.approx(ref["drv_rate"])
        assert (
            s["violations"]["dac_zero_rate"] == pytest.approx(ref["dac0_rate"]) == pytest.approx(1 - ref["mean"]["dac"])
        )
        assert s["violations"]["curvature_rate"] == pytest.approx(ref["curv_rate"])
        assert s["violations"]["curvature_physical_rate"] == pytest.approx(ref["phys_rate"])
        assert s["violations"]["expert_curvature_rate"] == pytest.approx(ref["expert_rate"])
        assert [b["bucket"] for b in s["speed_buckets"]] == list(ref["buckets"])
        for b in s["speed_buckets"]:
            want = ref["buckets"][b["bucket"]]
            assert want["scenes"] > 0 and {k: b[k] for k in want} == want, b["bucket"]
            n = want["scenes"]
            assert b["faithful_rate"] == pytest.approx(want["curvature_violations"] / n)
            assert b["physical_rate"] == pytest.approx(want["physical_curvature_violations"] / n)
            assert b["expert_rate"] == pytest.approx(want["expert_curvature_violations"] / n)
            assert b["drivable_rate"] == pytest.approx(want["drivable_violations"] / n)
        f = s["failure_causes"]
        assert f["score_zero"] == ref["zero"] > 0
        assert (f["drivable_area"]["count"], f["collision"]["count"], f["both"]["count"], f["other"]["count"]) == (
            ref["da"],
            ref["nc"],
            ref["both"],
            ref["other"],
        )
        assert f["drivable_area"]["percent"] == pytest.approx(100 * ref["da"] / ref["zero"])
        # exclusive parts partition the score-zero scenes (the paper's columns overlap by 'both')
        assert ref["da"] + ref["nc"] - ref["both"] + ref["other"] == ref["zero"]
        # per scene type: every valid scene once, its score-zero scenes under one cause each
        table = {e["scene_type"]: e for e in s["failure_causes_by_scene_type"]}
        assert [e["scene_type"] for e in s["failure_causes_by_scene_type"]] == [
            "carpark",
            "merge",
            "straight",
            "unknown",
        ]
        assert sum(e["scenes"] for e in table.values()) == ref["valid"]
        for kind, want in ref["by_type"].items():
            got = table[kind]
            assert got["scenes"] == want["scenes"] and got["score_zero"] == want["zero"], kind
            assert {k: got[k] for k in ("drivable_area", "collision", "both", "other")} == {
                k: want[k] for k in ("drivable_area", "collision", "both", "other")
            }, kind
    assert sum(t["zero"] for t in ref["by_type"].values()) == ref["zero"]
    md = (tmp_path / "summary.md").read_text()
    assert f"| {100 * ref['mean']['pdms']:.2f} |" in md and "| 0-2 m/s |" in md and "| standstill |" in md
    m = ref["by_type"]["merge"]
    assert "## Failure causes by scene type" in md
    assert f"| merge | {m['scenes']} |" in md and (
        f"| {m['zero']} | {m['drivable_area']} | {m['collision']} | {m['both']} | {m['other']} |" in md
    )


def test_csv_round_trip_preserves_rows(tmp_path):
    rows = random_rows(30)
    ev.write_results_csv(tmp_path / "r.csv", rows)
    back = ev.read_results_csv(tmp_path / "r.csv")
    assert len(back) == len(rows)
    for a, b in zip(rows, back):
        for k in ev.COLUMNS:
            if isinstance(a[k], float) and math.isnan(a[k]):
                assert math.isnan(b[k])
            else:
                assert b[k] == a[k], k
    assert ev.summarise(back) == ev.summarise(rows)


def test_read_results_csv_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.csv"):
        ev.read_results_csv(tmp_path / "nope.csv")
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="bad.csv.*missing columns"):
        ev.read_results_csv(tmp_path / "bad.csv")
    ev.write_results_csv(tmp_path / "x.csv", random_rows(3, failed=0))
    text = (tmp_path / "x.csv").read_text().splitlines()
    cols = text[0].split(",")
    cells = text[2].split(",")
    cells[cols.index("pdms")] = "abc"
    (tmp_path / "x.csv").write_text("\n".join([text[0], text[1], ",".join(cells)]) + "\n")
    with pytest.raises(ValueError, match="line 3, column 'pdms'"):
        ev.read_results_csv(tmp_path / "x.csv")


def test_compare_puts_runs_side_by_side(tmp_path):
    a = ev.write_run(tmp_path / "a", random_rows(seed=1), name="eps", plots=False)
    b = ev.write_run(tmp_path / "b", random_rows(seed=2), name="x0", plots=False)
    md = ev.compare_markdown(
        [ev.load_summary(tmp_path / "a"), ev.load_summary(tmp_path / "b" / "results.csv")], names=["eps", "x0"]
    )
    lines = md.strip().splitlines()
    assert lines[0].startswith(
        "| run | NC | DAC | TTC | C | EP | PDMS | DA viol. | curv. viol. | curv. phys. | curv. standstill | "
        "curv. 0-2 m/s | curv. >=2 m/s |"
    )
    assert len(lines) == 4
    for line, s in zip(lines[2:], (a, b)):
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[6] == f"{100 * s['scores']['pdms']:.2f}"
        assert cells[7] == f"{100 * s['violations']['drivable_area_rate']:.2f}"
        assert cells[9] == f"{100 * s['violations']['curvature_physical_rate']:.2f}"
        assert cells[10] == str(s["speed_buckets"][0]["curvature_violations"])
    with pytest.raises(FileNotFoundError, match="neither summary.json nor results.csv"):
        ev.load_summary(tmp_path)


# ------------------------------------------------------------------ rows from real scoring
def _plans():
    t = np.arange(1, 9) * 0.5
    straight = np.stack([10 * t, np.zeros(8), np.zeros(8)], -1)
    off = straight.copy()
    off[:, 1] = -np.linspace(0.5, 8, 8)  # drifts right off the road (road edge y = -1.75)
    off[:, 2] = np.arctan2(np.gradient(off[:, 1]), np.gradient(off[:, 0]))
    r, s = 10.0, 10 * t
    arc = np.stack([r * np.sin(s / r), r * (1 - np.cos(s / r)), s / r], -1)  # |kappa| 0.1 at 10 m/s
    return straight, off, arc


def test_scene_rows_from_the_scorer_on_hand_built_scenes():
    straight, off, arc = _plans()
    car = straight_road_scene("car", agents=[AgentSpec(12.0, 0.0, speed=0.0)])  # a stopped car in the lane
    scenes = [
        straight_road_scene("ok"),
        straight_road_scene("off"),
        straight_road_scene("arc", num_lanes=8),
        car,
        straight_road_scene("slow", speed=1.0),
    ]
    slow = straight * 0.1
    batch = collate_scenes(scenes)
    plans = torch.tensor(np.stack([straight, off, arc, straight, slow]), dtype=torch.float32)
    rows = ev.scene_rows(batch, plans)
    by = {r["token"]: r for r in rows}
    assert (
        by["ok"]["pdms"] == pytest.approx(1.0)
        and not by["ok"]["drivable_violation"]
        and not by["ok"]["curvature_violation"]
    )
    assert by["ok"]["failure_cause"] == "" and by["ok"]["speed_bucket"] == ">=2 m/s"
    assert by["off"]["dac"] == 0.0 and by["off"]["drivable_violation"] and by["off"]["failure_cause"] == "drivable_area"
    # 1 / R = 0.1 at the middle points; replicate padding biases the points near the ends upwards
    assert by["arc"]["curvature_violation"] and 0.098 < by["arc"]["max_abs_curvature"] < 0.13
    assert by["car"]["nc"] == 0.0 and by["car"]["failure_cause"] == "collision"
    assert by["slow"]["speed_bucket"] == "0-2 m/s" and by["slow"]["t0_speed"] == pytest.approx(1.0)
    assert {r["scene_type"] for r in rows} == {"unknown"}  # feax.testing's log name records no type


def test_scene_type_comes_from_the_generators_log_name():
    a = dataclasses.replace(straight_road_scene("a"), log_name="feax.data.synthetic-v3:merge")
    b = dataclasses.replace(straight_road_scene("b"), log_name="2021.05.12.22.00.38_veh-35_01008_01518")
    c = dataclasses.replace(straight_road_scene("c"), log_name="")
    batch = collate_scenes([a, b, c])
    assert batch.log_names == ["feax.data.synthetic-v3:merge", "2021.05.12.22.00.38_veh-35_01008_01518", ""]
    straight = torch.tensor(np.stack([_plans()[0]] * 3), dtype=torch.float32)
    assert [r["scene_type"] for r in ev.scene_rows(batch, straight)] == ["merge", "unknown", "unknown"]


def test_older_csv_without_scene_types_counts_them_unknown(tmp_path):
    rows = random_rows(40)
    for r in rows:
        del r["scene_type"]
    ev.write_results_csv(tmp_path / "r.csv", rows)
    table = ev.summarise(ev.read_results_csv(tmp_path / "r.csv"))["failure_causes_by_scene_type"]
    assert [(e["scene_type"], e["scenes"]) for e in table] == [("unknown", 35)]


def test_scene_rows_take_given_scores_and_flag_failures():
    straight, off, _ = _plans()
    batch = collate_scenes([straight_road_scene("a"), straight_road_scene("b")])
    plans = torch.tensor(np.stack([straight, off]), dtype=torch.float32)[:, None]  # (B, G=1, H, 3)
    plans[1, 0, 3, 0] = float("nan")
    scores = {k: torch.tensor([[0.25], [0.0]]) for k in ("nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms")}
    rows = ev.scene_rows(batch, plans, scores)
    assert rows[0]["pdms"] == 0.25 and rows[0]["valid"] and rows[0]["failure_cause"] == ""
    assert not rows[1]["valid"] and math.isnan(rows[1]["pdms"]) and rows[1]["failure_cause"] == ""
    with pytest.raises(KeyError, match="pdms"):
        ev.scene_rows(batch, plans, {"nc": scores["nc"]})
    with pytest.raises(ValueError, match="trajectories must be"):
        ev.scene_rows(batch, plans[:1, 0])
