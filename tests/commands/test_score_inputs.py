"""`feax score` / `feax feasibility` on hostile inputs: implausible proposals are errors or
failed rows, no CSV ever holds a NaN, the CSV is written through feax.io."""

from __future__ import annotations

import csv
import dataclasses

import numpy as np
import pytest
import torch

from feax.cli import main
from feax.data.scene import write_scene
from feax.testing import straight_road_scene

T = np.arange(1, 9) * 0.5
LINE = np.stack([10 * T, 0 * T, 0 * T], -1)


def _setup(tmp_path, traj, scene=None):
    d = tmp_path / "scenes"
    d.mkdir(exist_ok=True)
    write_scene(d / "a.npz", scene or straight_road_scene("a"))
    np.savez(tmp_path / "p.npz", tokens=np.array(["a"]), trajectories=traj)
    return d, tmp_path / "p.npz"


def _score(d, p, out, *extra):
    return main(["score", "--scenes", str(d), "--proposals", str(p), "--out", str(out), *extra])


def _rows(path):
    return list(csv.DictReader(open(path, encoding="utf-8")))


@pytest.mark.parametrize("value, dtype", [(1e30, np.float32), (3.4e38, np.float32), (1e300, np.float64)])
def test_absurd_poses_are_errors_or_failed_rows(tmp_path, capsys, value, dtype):
    traj = np.stack([LINE, LINE]).astype(dtype)[None].copy()
    traj[0, 1, 3, 0] = value
    d, p = _setup(tmp_path, traj)
    for extra in ([], ["--dtype", "float32"]):
        assert _score(d, p, tmp_path / "s.csv", *extra) == 1
        assert "token 'a' contain NaN/inf or implausible poses" in capsys.readouterr().err
    assert _score(d, p, tmp_path / "s.csv", "--nan-policy", "fail", "--dtype", "float32") == 0
    assert "1 non-finite proposal(s) scored 0" in capsys.readouterr().out
    rows = _rows(tmp_path / "s.csv")
    assert float(rows[0]["pdms"]) > 0.99 and float(rows[1]["pdms"]) == 0.0
    assert all(np.isfinite(float(r[k])) for r in rows for k in r if k not in ("token", "proposal", "name", "reference"))
    # feasibility refuses them (it has no failed rows)
    assert main(["feasibility", "--scenes", str(d), "--proposals", str(p), "--out", str(tmp_path / "f.csv")]) == 1
    assert "implausible pose" in capsys.readouterr().err


def test_a_scene_without_polygons_or_route_scores_finite(tmp_path):
    bare = dataclasses.replace(
        straight_road_scene("a"),
        polygon_vertices=np.zeros((0, 2), np.float32),
        polygon_offsets=np.zeros(1, np.int64),
        polygon_types=np.zeros(0, np.int8),
        polygon_ids=np.zeros(0, np.int64),
        route_lane_ids=np.zeros(0, np.int64),
        centerline=np.zeros((0, 3), np.float32),
    )
    d, p = _setup(tmp_path, np.stack([LINE, LINE * 0.5]).astype(np.float32)[None], bare)
    for dtype in ("float64", "float32"):
        assert _score(d, p, tmp_path / "s.csv", "--dtype", dtype) == 0
        rows = _rows(tmp_path / "s.csv")
        # nowhere is drivable: DAC 0 zeroes PDMS; no centerline: no progress
        assert [(float(r["dac"]), float(r["pdms"]), float(r["progress_m"])) for r in rows] == [(0.0, 0.0, 0.0)] * 2
    assert main(["feasibility", "--scenes", str(d), "--proposals", str(p), "--out", str(tmp_path / "f.csv")]) == 0
    rows = _rows(tmp_path / "f.csv")
    assert [r["drivable_violation"] for r in rows] == ["1", "1"]
    assert all(np.isfinite(float(r["min_corner_sdf_m"])) for r in rows)


def test_a_non_finite_score_is_an_error_not_a_nan_in_the_csv(tmp_path, capsys, monkeypatch):
    from feax.scoring import PDMScorer

    d, p = _setup(tmp_path, np.stack([LINE, LINE]).astype(np.float32)[None])
    assert _score(d, p, tmp_path / "s.csv") == 0
    before = (tmp_path / "s.csv").read_bytes()
    real = PDMScorer.score

    def nan_ep(self, batch, props, *a, **k):
        res = real(self, batch, props, *a, **k)
        return dataclasses.replace(res, ep=torch.full_like(res.ep, float("nan")))

    monkeypatch.setattr(PDMScorer, "score", nan_ep)
    assert _score(d, p, tmp_path / "s.csv") == 1
    assert "non-finite ep for token 'a' proposal 0 (no CSV written" in capsys.readouterr().err
    assert (tmp_path / "s.csv").read_bytes() == before


def test_a_failed_csv_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    d, p = _setup(tmp_path, np.stack([LINE, LINE]).astype(np.float32)[None])
    out = tmp_path / "out" / "s.csv"
    assert _score(d, p, out) == 0
    before = out.read_bytes()

    def full_disk(self, row):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(csv.DictWriter, "writerow", full_disk)
    assert _score(d, p, out) == 1
    assert out.read_bytes() == before and sorted(x.name for x in out.parent.iterdir()) == ["s.csv", "s.summary.json"]


def test_odd_valid_tokens_reach_the_csv_in_utf8(tmp_path):
    tok = '日本語,"quoted"'
    d = tmp_path / "scenes"
    d.mkdir()
    write_scene(d / "a.npz", straight_road_scene(tok))
    np.savez(tmp_path / "p.npz", tokens=np.array([tok]), trajectories=LINE[None, None].astype(np.float32))
    assert _score(d, tmp_path / "p.npz", tmp_path / "s.csv") == 0
    assert _rows(tmp_path / "s.csv")[0]["token"] == tok


def test_a_scene_without_route_or_reference_is_a_clean_error(tmp_path, capsys):
    bare = dataclasses.replace(
        straight_road_scene("a", with_reference=False),
        route_lane_ids=np.zeros(0, np.int64),
        centerline=np.zeros((0, 3), np.float32),
    )
    d, p = _setup(tmp_path, LINE[None, None].astype(np.float32), bare)
    assert _score(d, p, tmp_path / "s.csv") == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("feax: error")]
    assert err[0] == (
        "feax: error: pdm_closed: scene token 'a' has no route centerline (fewer than 2 vertices), so PDM-Closed "
        "cannot plan it: give the scene a reference_trajectory or leave it out"
    )


@pytest.mark.parametrize("command", ["score", "feasibility", "render"])
def test_a_long_unknown_token_is_named_in_at_most_80_characters(tmp_path, capsys, command):
    d, p = _setup(tmp_path, np.stack([LINE, LINE]).astype(np.float32)[None])
    long = "y" * 200
    np.savez(p, tokens=np.array(["a", long]), trajectories=np.stack([LINE, LINE]).astype(np.float32)[None].repeat(2, 0))
    out = ["--out", str(tmp_path / "o.csv")] if command != "render" else ["--out", str(tmp_path / "figs")]
    assert main([command, "--scenes", str(d), "--proposals", str(p), *out]) != 0
    err = capsys.readouterr().err
    assert "y" * 60 in err and "y" * 81 not in err, err
