"""`feax score`: baselines, and clear errors for malformed proposals."""

import csv

import numpy as np
import pytest

from feax.cli import main
from feax.data.scene import write_scene
from feax.testing import straight_road_scene

T = np.arange(1, 9) * 0.5


def _setup(tmp_path, traj=None, tokens=("a", "b")):
    d = tmp_path / "scenes"
    d.mkdir()
    for t in ("a", "b"):
        write_scene(d / f"{t}.npz", straight_road_scene(token=t, speed=10.0))
    if traj is None:
        line = np.stack([10 * T, 0 * T, 0 * T], -1)
        traj = np.stack([np.stack([line, line * [0.5, 1, 1]])] * len(tokens)).astype(np.float32)
    np.savez(tmp_path / "props.npz", tokens=np.array(tokens), trajectories=traj)
    return d, tmp_path / "props.npz"


def _run(d, props, out, *extra):
    return main(["score", "--scenes", str(d), "--proposals", str(props), "--out", str(out), *extra])


def test_rows_and_baselines(tmp_path, capsys):
    d, props = _setup(tmp_path)
    out = tmp_path / "s.csv"
    assert _run(d, props, out, "--expert", "--pdm-closed") == 0
    rows = list(csv.DictReader(open(out)))
    assert [(r["token"], r["proposal"], r["name"]) for r in rows] == [
        (t, p, n) for t in "ab" for p, n in (("0", ""), ("1", ""), ("-1", "expert"), ("-2", "pdm_closed"))
    ]
    assert {r["reference"] for r in rows} == {"stored"}
    first = rows[0]
    assert float(first["pdms"]) == pytest.approx(1.0, abs=1e-6) and float(first["progress_m"]) == pytest.approx(
        40.0, abs=1e-4
    )
    # half speed (the tracker starts at 10 m/s, so it covers more than half the distance); EP is
    # its progress over the reference's 40 m
    assert 0.5 < float(rows[1]["ep"]) < 0.8
    assert float(rows[1]["ep"]) == pytest.approx(float(rows[1]["progress_m"]) / 40.0, abs=1e-6)
    assert "expert" in capsys.readouterr().out
    # baselines alone, without a proposals file
    assert main(["score", "--scenes", str(d), "--out", str(tmp_path / "b.csv"), "--expert"]) == 0
    assert len(list(csv.DictReader(open(tmp_path / "b.csv")))) == 2


def test_unknown_token_is_named(tmp_path, capsys):
    d, props = _setup(tmp_path, tokens=("a", "zzz"))
    assert _run(d, props, tmp_path / "s.csv") == 1
    assert "'zzz'" in capsys.readouterr().err


def test_wrong_shape_is_reported(tmp_path, capsys):
    d, props = _setup(tmp_path, traj=np.zeros((2, 3, 6, 3), np.float32))
    assert _run(d, props, tmp_path / "s.csv") == 1
    assert "(S=2, G, 8, 3)" in capsys.readouterr().err


def test_nan_is_reported_or_scored_zero(tmp_path, capsys):
    line = np.stack([10 * T, 0 * T, 0 * T], -1)
    traj = np.stack([np.stack([line, line])] * 2).astype(np.float32)
    traj[1, 0, 2, 0] = np.nan
    d, props = _setup(tmp_path, traj=traj)
    assert _run(d, props, tmp_path / "s.csv") == 1
    assert "'b'" in capsys.readouterr().err
    assert _run(d, props, tmp_path / "s.csv", "--nan-policy", "fail") == 0
    rows = list(csv.DictReader(open(tmp_path / "s.csv")))
    assert [float(r["pdms"]) for r in rows][2] == 0.0 and float(rows[3]["pdms"]) > 0.99
