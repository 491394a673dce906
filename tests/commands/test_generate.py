"""`feax generate`: the command line end to end on a tiny dataset."""

from __future__ import annotations

import json

import cv2
import numpy as np

from feax.cli import main
from feax.data.scene import read_scenes
from feax.data.synthetic.manifest import read_manifest
from tests.geometry.test_curvature_chord import spec_reference


def test_generate_command_writes_splits_report_and_pictures(tmp_path, capsys):
    out = tmp_path / "syn"
    rc = main(
        [
            "generate",
            "--out",
            str(out),
            "--train",
            "10",
            "--val",
            "2",
            "--test",
            "1",
            "--test-hard",
            "2",
            "--seed",
            "5",
            "--shard-size",
            "4",
            "--workers",
            "1",
            "--reference-splits",
            "test",
            "--report",
            "--report-splits",
            "train",
            "--pictures",
            "1",
            "--no-progress",
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "train 10, val 2, test 1, test-hard 2 scenes" in text and "rejected drafts:" in text
    assert "# Dataset report: train (10 scenes)" in text
    man = read_manifest(out)
    assert man.complete and [e.count for e in man.shards["train"]] == [4, 4, 2]
    # only the asked split carries PDM-Closed references
    assert all(s.reference_trajectory is not None for e in man.shards["test"] for s in read_scenes(out / e.file))
    assert all(s.reference_trajectory is None for e in man.shards["val"] for s in read_scenes(out / e.file))
    rep = json.loads((out / "report" / "train" / "report.json").read_text())
    assert rep["num_scenes"] == 10 and sum(d["count"] for d in rep["scene_types"].values()) == 10
    assert rep["pictures"]
    # the experts' faithful / physical rates and the standstill share, recomputed from the stored
    # scenes with the spec's plain-numpy reading of the estimator
    train = [s for e in man.shards["train"] for s in read_scenes(out / e.file)]
    flags = []
    for s in train:
        k, v, b = spec_reference(s.expert_future.astype(np.float64))
        over = np.abs(k) > b
        path = np.linalg.norm(np.diff(np.vstack([[0.0, 0.0], s.expert_future[:, :2]]), axis=0), axis=1).sum()
        flags.append((path < 0.5, bool(over.any()), bool((over & (v >= 0.5)).any())))
    still, faithful, physical = (np.array(c) for c in zip(*flags))
    got = rep["expert_curvature_percent"]
    assert got["all"]["scenes"] == 10 and got["standstill"]["scenes"] == int(still.sum())
    assert got["standstill"]["share"] == 100.0 * still.mean()
    assert got["all"]["faithful"] == 100.0 * faithful.mean() and got["all"]["physical"] == 100.0 * physical.mean()
    assert "Experts' curvature violations" in text
    assert man.config["curvature_filter"] == "off"
    img = cv2.imread(str(out / "report" / "train" / rep["pictures"][0]))
    assert img is not None and img.ndim == 3 and img.std() > 5  # a drawing, not a blank image


def test_generate_command_rejects_bad_options(tmp_path, capsys):
    assert main(["generate", "--out", str(tmp_path / "x"), "--train", "-1", "--no-progress"]) == 2
    assert main(["generate", "--out", str(tmp_path / "x"), "--reference-splits", "tset", "--no-progress"]) == 2
    assert "unknown split" in capsys.readouterr().out


def test_generate_into_a_folder_with_another_seed_fails_cleanly(tmp_path, capsys):
    args = [
        "generate",
        "--out",
        str(tmp_path / "y"),
        "--train",
        "2",
        "--val",
        "0",
        "--test",
        "0",
        "--test-hard",
        "0",
        "--workers",
        "1",
        "--reference-splits",
        "none",
        "--no-progress",
    ]
    assert main(args + ["--seed", "1"]) == 0
    assert main(args + ["--seed", "2"]) == 1
    assert "seed 1" in capsys.readouterr().out


def test_generate_compare_prints_synthetic_against_a_scene_folder(tmp_path, capsys):
    """--compare DIR: the report splits measured against a folder of scene files (here hand-built
    five-lane roads, so the lane count is a gap), table printed and written next to the report."""
    from feax.data.scene import write_shard
    from feax.testing import straight_road_scene

    real = tmp_path / "real"
    write_shard(real / "a.npz", [straight_road_scene(f"r{i}", num_lanes=5, speed=12.0) for i in range(4)])
    out = tmp_path / "syn"
    args = ["generate", "--out", str(out), "--train", "0", "--val", "0", "--test", "6", "--test-hard", "0"]
    args += ["--workers", "1", "--reference-splits", "none", "--report-splits", "test", "--pictures", "0"]
    assert main(args + ["--compare", str(real), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert f"# Synthetic test against {real}" in text
    row = next(line for line in text.splitlines() if line.startswith("| lanes crossed 5 m ahead"))
    assert "| 5 [5, 5] |" in row
    saved = json.loads((out / "report" / "test" / "compare.json").read_text())
    assert saved["real"]["lanes_at_5m"]["median"] == 5.0 and saved["synthetic"]["lanes_at_5m"]["n"] == 6
    assert (out / "report" / "test" / "compare.md").read_text().startswith("| quantity |")
    assert main(args + ["--compare", str(tmp_path / "missing"), "--no-progress"]) == 2


def test_generate_into_a_folder_with_another_curvature_filter_fails_cleanly(tmp_path, capsys):
    args = ["generate", "--out", str(tmp_path / "z"), "--train", "2", "--val", "0", "--test", "0", "--test-hard", "0"]
    args += ["--workers", "1", "--reference-splits", "none", "--no-progress"]
    assert main(args) == 0
    assert main(args + ["--curvature-filter", "faithful"]) == 1
    assert "curvature filter off" in capsys.readouterr().out


def test_generate_prints_its_plan_before_a_new_generation_only(tmp_path, capsys):
    args = ["generate", "--out", str(tmp_path / "d"), "--train", "4", "--val", "0", "--test", "2", "--test-hard", "0"]
    args += ["--workers", "1", "--no-progress"]
    assert main(args) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"feax: generating the synthetic benchmark in {tmp_path / 'd'}")
    # the sizes and the reference count from the arguments, the estimate from the measured rates
    assert lines[1] == "feax:   6 scenes (train 4, test 2), with PDM-Closed references for the 2 test scenes, seed 0"
    assert lines[2].startswith("feax:   about ") and "CPU-s at the measured" in lines[2]
    assert main(args) == 0  # finished: read only, no plan
    assert not any(line.startswith("feax:") for line in capsys.readouterr().out.splitlines())
