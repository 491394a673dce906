"""One run, two reports: the metrics ``feax test`` logs and the ``summary.json`` it writes agree, and
the plans are scored once.

The module plans known trajectories (expert, off-road swerve, into a standing car, both, a
hairpin, a crawl, a standing plan with millimetre jitter) over scenes that include a standing
expert and an expert on a tight arc, so that every failure cause, all three feasibility buckets and
all four feasibility numbers occur; the expected counts are recomputed here from the per-scene
rows with plain Python.
"""

import json
import math

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from feax import evaluation as ev
from feax.data.batch import collate_scenes
from feax.denoisers import MLPDenoiser
from feax.encoders import EgoStatusEncoder
from feax.modules import ILModule
from feax.planner import DiffusionPlanner
from feax.scoring.pdm import PDMScorer
from feax.testing import AgentSpec, straight_road_scene
from tests.helpers import quiet_trainer

T = torch.arange(1, 9, dtype=torch.float32) * 0.5


def _plan(token: str, speed: float) -> torch.Tensor:
    x = speed * T
    y = torch.zeros_like(T)
    h = torch.zeros_like(T)
    if token.startswith("off"):  # swerves off the road to the right
        y = -torch.linspace(0.5, 8.0, 8)
    elif token.startswith("both"):  # through the standing car, then off the road
        y = torch.where(T > 2.0, -4.0 * (T - 2.0) ** 2, y)
    elif token.startswith("hairpin"):  # R = 3 m: far above the curvature bound
        x, y, h = 3 * torch.sin(T), 3 * (1 - torch.cos(T)), T
    elif token.startswith("jitter"):  # standing, with 2 mm of jitter: faithful violation, physically fine
        x = 0.002 * torch.sin(5 * T)
        y = 0.002 * torch.cos(3 * T)
    return torch.stack([x, y, h], -1)


def _arc_expert(radius: float, speed: float) -> np.ndarray:
    phi = speed * T.numpy() / radius
    return np.stack([radius * np.sin(phi), radius * (1 - np.cos(phi)), phi], -1).astype(np.float32)


class PlannedModule(ILModule):
    """The ILModule's evaluation with hand-made plans instead of samples."""

    def plan(self, batch, num_samples=None):
        speed = batch.ego_velocity.norm(dim=-1)
        return torch.stack([_plan(t, float(v)) for t, v in zip(batch.tokens, speed)])[:, None]


def scenes():
    car = [AgentSpec(x=12.0, y=0.0, speed=0.0, track_id=1)]
    specs = [
        ("ok0", 10.0, ()),
        ("ok1", 1.0, ()),
        ("off0", 10.0, ()),
        ("off1", 1.5, ()),
        ("car0", 10.0, car),
        ("car1", 8.0, car),
        ("both0", 10.0, car),
        ("hairpin0", 1.0, ()),
        ("ok2", 6.0, ()),
        ("jitter0", 0.0, ()),  # a standing expert: the standstill bucket
        ("jitter1", 0.0, ()),
        ("ok3", 0.0, ()),
    ]
    out = [straight_road_scene(tok, speed=v, agents=list(a)) for tok, v, a in specs]
    # an expert on a 3 m arc at 1.5 m/s: it breaks the bound itself (faithful and physical)
    out.append(straight_road_scene("ok4", speed=1.5, expert_future=_arc_expert(3.0, 1.5)))
    return out


def recompute_buckets(rows):
    """Per bucket (and 'all'): scenes and the four numbers, from the CSV rows by the documented rule."""

    def bucket(r):
        if r["expert_path_m"] < 0.5:
            return "standstill"
        return "0-2 m/s" if r["t0_speed"] < 2.0 else ">=2 m/s"

    out = {}
    for name in ("standstill", "0-2 m/s", ">=2 m/s", "all"):
        sel = [r for r in rows if r["valid"] and (name == "all" or bucket(r) == name)]
        n = len(sel)
        out[name] = {
            "scenes": n,
            "faithful": sum(r["curvature_violation"] for r in sel) / n,
            "physical": sum(r["curvature_violation_physical"] for r in sel) / n,
            "expert": sum(r["expert_curvature_violation"] for r in sel) / n,
            "drivable": sum(r["drivable_violation"] for r in sel) / n,
        }
    return out


def test_logged_metrics_equal_the_summary_and_plans_are_scored_once(tmp_path, monkeypatch):
    calls = []
    score = PDMScorer.score
    monkeypatch.setattr(PDMScorer, "score", lambda self, *a, **k: calls.append(1) or score(self, *a, **k))
    torch.manual_seed(0)
    planner = DiffusionPlanner(
        MLPDenoiser(width=16, depth=1, token_dim=16), encoders=[EgoStatusEncoder(out_dim=16, hidden=16)]
    )
    module = PlannedModule(planner)
    writer = ev.ResultsWriter(output_dir=str(tmp_path / "eval"), num_worst=0, plots=False)
    loader = DataLoader(scenes(), batch_size=4, collate_fn=collate_scenes)
    trainer = quiet_trainer(tmp_path, enable_checkpointing=False, callbacks=[writer])
    trainer.test(module, loader, verbose=False)
    assert len(calls) == len(loader)  # once per batch: for the metric and the report alike

    logged = {k: float(v) for k, v in trainer.callback_metrics.items()}
    summary = json.loads((tmp_path / "eval" / "summary.json").read_text())
    rows = ev.read_results_csv(tmp_path / "eval" / "results.csv")

    # independent expectation from the rows: the mix exercises every figure
    zero = [r for r in rows if r["pdms"] == 0.0]
    da = [r for r in zero if r["dac"] == 0.0]
    col = [r for r in zero if r["nc"] == 0.0]
    both = [r for r in da if r["nc"] == 0.0]
    assert len(da) > len(both) > 0 and len(col) > len(both)
    assert summary["failure_causes"]["drivable_area"]["count"] == len(da)  # 'both' included
    assert summary["failure_causes"]["collision"]["count"] == len(col)
    assert summary["failure_causes"]["both"]["count"] == len(both)

    # the logged metric and the summary: one definition each
    for k in ("pdms", "nc", "dac", "ttc", "ep", "comfort"):
        assert logged[f"test/{k}"] == pytest.approx(summary["scores"][k], abs=1e-6), k
    for cause in ("drivable_area", "collision", "both", "other"):
        want = summary["failure_causes"][cause]["percent"] / 100.0
        got = logged[f"test/zero_{cause}"]
        assert (math.isnan(want) and math.isnan(got)) or got == pytest.approx(want, abs=1e-6), cause
    assert logged["test/zero_rate"] == pytest.approx(len(zero) / len(rows), abs=1e-6)
    v = summary["violations"]
    assert v["drivable_area_count"] > 0 and v["curvature_count"] > 0
    assert logged["test/da_violation_rate"] == pytest.approx(v["drivable_area_rate"], abs=1e-6)
    assert logged["test/curvature_violation_rate"] == pytest.approx(v["curvature_rate"], abs=1e-6)
    # the four feasibility numbers per bucket: logged == summary == recomputed from the CSV
    ref = recompute_buckets(rows)
    assert all(ref[b]["scenes"] > 0 for b in ref)
    for fig in ("faithful", "physical", "expert", "drivable"):
        assert any(ref[b][fig] > 0 for b in ("standstill", "0-2 m/s", ">=2 m/s")), fig
    assert ref["standstill"]["faithful"] > ref["standstill"]["physical"]  # the jitter counts only faithfully
    tags = {"standstill": "standstill", "0-2 m/s": "0-2mps", ">=2 m/s": "ge2mps", "all": "all"}
    by = {b["bucket"]: b for b in summary["speed_buckets"]}
    assert list(by) == ["standstill", "0-2 m/s", ">=2 m/s"]
    for name, want in ref.items():
        tag = tags[name]
        assert logged[f"test/feasibility/{tag}/scenes"] == want["scenes"]
        for fig in ("faithful", "physical", "expert", "drivable"):
            assert logged[f"test/feasibility/{tag}/{fig}"] == pytest.approx(want[fig], abs=1e-6), (name, fig)
        if name == "all":
            assert v["curvature_rate"] == pytest.approx(want["faithful"])
            assert v["curvature_physical_rate"] == pytest.approx(want["physical"])
            assert v["expert_curvature_rate"] == pytest.approx(want["expert"])
            assert v["drivable_area_rate"] == pytest.approx(want["drivable"])
            continue
        b = by[name]
        assert b["scenes"] == want["scenes"]
        for fig, key in (("faithful", "faithful_rate"), ("physical", "physical_rate"), ("expert", "expert_rate")):
            assert b[key] == pytest.approx(want[fig]), (name, fig)
        assert b["drivable_rate"] == pytest.approx(want["drivable"])
    # the flags of the hand-made cases
    row = {r["token"]: r for r in rows}
    assert row["jitter0"]["curvature_violation"] and not row["jitter0"]["curvature_violation_physical"]
    assert row["ok4"]["expert_curvature_violation"] and row["ok4"]["expert_curvature_violation_physical"]
    assert row["hairpin0"]["curvature_violation"] and row["hairpin0"]["curvature_violation_physical"]
    assert not row["ok0"]["expert_curvature_violation"]
    # the protocol is named in the summary
    assert summary["protocol"]["name"] == "deterministic"
