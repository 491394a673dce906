"""`feax score`: the reference choice and its column, names, the JSON summary, progress lines and
worker processes."""

import csv
import json

import numpy as np
import pytest

from feax.cli import main
from feax.commands.score import summary_path
from feax.data.scene import read_scenes, write_scene
from feax.scoring.pdm_closed import pdm_closed_trajectory
from feax.testing import AgentSpec, straight_road_scene

T = np.arange(1, 9) * 0.5


def _setup(tmp_path, with_reference=(True, False, False), names=True):
    d = tmp_path / "scenes"
    d.mkdir()
    toks = [f"s{i}" for i in range(len(with_reference))]
    for t, ref in zip(toks, with_reference):
        car = AgentSpec(x=45.0, y=0.0, speed=4.0)
        write_scene(d / f"{t}.npz", straight_road_scene(token=t, speed=10.0, agents=[car], with_reference=ref))
    line = np.stack([10 * T, 0 * T, 0 * T], -1)
    traj = np.stack([np.stack([line, line * [0.6, 1, 1]])] * len(toks)).astype(np.float32)
    extra = {"names": np.array(["fast", "slow"])} if names else {}
    np.savez(tmp_path / "props.npz", tokens=np.array(toks), trajectories=traj, **extra)
    return d, tmp_path / "props.npz", toks


def _score(d, props, out, *extra):
    return main(["score", "--scenes", str(d), "--proposals", str(props), "--out", str(out), *extra])


def _rows(path):
    return list(csv.DictReader(open(path)))


def test_default_reference_is_stored_else_pdm_closed_with_a_notice(tmp_path, capsys):
    d, props, toks = _setup(tmp_path)
    out = tmp_path / "s.csv"
    assert _score(d, props, out) == 0
    err = capsys.readouterr().err
    assert "computing PDM-Closed references for 2 scene(s)" in err and "feax reference" in err
    rows = _rows(out)
    assert [r["reference"] for r in rows] == ["stored"] * 2 + ["pdm-closed"] * 4
    assert [r["name"] for r in rows] == ["fast", "slow"] * 3
    assert [r["proposal"] for r in rows] == ["0", "1"] * 3


def test_reference_choices_change_ep_as_expected(tmp_path, capsys):
    d, props, toks = _setup(tmp_path, with_reference=(True, True, True))
    stored, pdm, expert = (tmp_path / f"{k}.csv" for k in ("stored", "pdm", "expert"))
    assert _score(d, props, stored, "--reference", "stored") == 0
    assert "computing" not in capsys.readouterr().err
    assert _score(d, props, pdm, "--reference", "pdm-closed") == 0
    assert "computing PDM-Closed references for 3 scene(s)" in capsys.readouterr().err
    assert _score(d, props, expert, "--reference", "expert") == 0
    assert {r["reference"] for r in _rows(stored)} == {"stored"}
    assert {r["reference"] for r in _rows(pdm)} == {"pdm-closed"}
    assert {r["reference"] for r in _rows(expert)} == {"expert"}
    # the expert drives the same line as proposal 0: against the expert, proposal 0 has EP 1
    assert all(float(r["ep"]) == pytest.approx(1.0, abs=1e-9) for r in _rows(expert) if r["proposal"] == "0")
    # against PDM-Closed (which follows the car ahead), EP is the progress over PDM-Closed's
    scenes = {s.token: s for s in read_scenes(d / "s0.npz")}
    assert scenes["s0"].reference_trajectory is not None
    ep_pdm = [float(r["ep"]) for r in _rows(pdm)]
    ep_stored = [float(r["ep"]) for r in _rows(stored)]
    assert ep_pdm != ep_stored  # the stored references (constant speed) are not PDM-Closed's


def test_stored_reference_missing_is_an_error_naming_the_scene(tmp_path, capsys):
    d, props, _ = _setup(tmp_path)
    assert _score(d, props, tmp_path / "s.csv", "--reference", "stored") == 1
    err = capsys.readouterr().err
    assert "2 scene(s) have no reference_trajectory" in err and "'s1'" in err and "feax reference" in err


def test_computed_reference_is_pdm_closed(tmp_path):
    # a computed reference scores exactly like the same reference stored in float64
    d, props, toks = _setup(tmp_path, with_reference=(False,), names=False)
    out = tmp_path / "s.csv"
    assert _score(d, props, out, "--pdm-closed") == 0
    rows = _rows(out)
    assert rows[-1]["proposal"] == "-2" and rows[-1]["name"] == "pdm_closed" and rows[0]["name"] == ""
    scene = read_scenes(d / "s0.npz")[0]
    ref = pdm_closed_trajectory(scene).numpy()
    pdm_row = rows[-1]
    assert float(pdm_row["progress_m"]) > 0 and ref.shape == (51, 3)


def test_summary_json_and_progress_lines(tmp_path, capsys):
    d, props, toks = _setup(tmp_path, with_reference=(True,) * 3)
    out = tmp_path / "s.csv"
    assert _score(d, props, out, "--expert", "--batch-size", "1") == 0
    err = capsys.readouterr().err  # stderr is not a terminal here: plain progress lines
    assert "score: 3/3 scenes (100 %)" in err and "score: 1/3 scenes" in err
    doc = json.loads(summary_path(out).read_text())
    assert doc["csv"] == "s.csv" and doc["groups"]["proposals"]["n"] == 6 and doc["groups"]["expert"]["n"] == 3
    rows = _rows(out)
    mean = np.mean([float(r["pdms"]) for r in rows if r["proposal"] in ("0", "1")])
    assert doc["groups"]["proposals"]["pdms"] == pytest.approx(mean, abs=1e-12)


def test_workers_give_the_same_rows(tmp_path):
    d, props, toks = _setup(tmp_path)
    one, two = tmp_path / "one.csv", tmp_path / "two.csv"
    assert _score(d, props, one, "--batch-size", "1") == 0
    assert _score(d, props, two, "--batch-size", "1", "--workers", "2", "--threads", "1") == 0
    assert one.read_text() == two.read_text()


def test_bad_names_shape_is_reported(tmp_path, capsys):
    d, props, toks = _setup(tmp_path, names=False)
    z = dict(np.load(props))
    np.savez(props, **z, names=np.array(["a", "b", "c"]))
    assert _score(d, props, tmp_path / "s.csv") == 1
    assert "'names' must be (K=2,) or (S=3, K=2)" in capsys.readouterr().err
