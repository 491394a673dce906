"""`feax render`, `feax compare` and `feax bench latency` through the real CLI entry point."""

import json

import cv2
import numpy as np
import pytest
import torch

from feax import evaluation as ev
from feax.cli import main
from feax.data.scene import collate_scenes, write_scene
from feax.testing import straight_road_scene
from tests.helpers import CONFORMANCE, REPO

CONFORMANCE = CONFORMANCE / "scenes"


@pytest.fixture
def run_folder(tmp_path):
    """Three scenes on disk and an evaluation folder of their plans (one off the road)."""
    scenes = [straight_road_scene(t) for t in ("a", "b", "c")]
    sdir = tmp_path / "scenes"
    for s in scenes:
        write_scene(sdir / f"{s.token}.npz", s)
    plans = np.stack([s.expert_future for s in scenes]).astype(np.float64)
    plans[1, :, 1] = -np.linspace(0.5, 8.0, 8)
    rows = ev.scene_rows(collate_scenes(scenes), torch.tensor(plans, dtype=torch.float32))
    ev.write_run(tmp_path / "run", rows, plans=plans, name="demo", plots=False)
    return sdir, tmp_path / "run"


def test_render_worst_from_a_run_folder(tmp_path, run_folder, capsys):
    sdir, run = run_folder
    out = tmp_path / "pics"
    assert (
        main(
            [
                "render",
                "--run",
                str(run),
                "--scenes",
                str(sdir),
                "--worst",
                "2",
                "--out",
                str(out),
                "--pixels-per-metre",
                "4",
            ]
        )
        == 0
    )
    files = sorted(p.name for p in out.glob("*.png"))
    assert files == ["00_b.png", "01_a.png", "overview.png"]  # b scored 0 (off road); a / c tie at 1: by token
    img = cv2.imread(str(out / "00_b.png"))
    assert img.shape == (400, 280, 3)
    assert np.all(img == (0, 0, 255), axis=-1).sum() > 50  # its off-road footprints are red


def test_render_tokens_from_a_proposals_file_and_errors(tmp_path, run_folder, capsys):
    sdir, run = run_folder
    assert (
        main(
            [
                "render",
                "--scenes",
                str(sdir),
                "--proposals",
                str(run / "plans.npz"),
                "--tokens",
                "c",
                "--out",
                str(tmp_path / "p"),
                "--plots",
            ]
        )
        == 0
    )
    assert (tmp_path / "p" / "00_c.png").is_file() and (tmp_path / "p" / "curvature_vs_speed.png").is_file()
    capsys.readouterr()
    assert main(["render", "--scenes", str(sdir), "--proposals", str(run / "plans.npz"), "--tokens", "zzz"]) == 1
    assert "token 'zzz' is not in the scenes" in capsys.readouterr().err
    assert main(["render", "--scenes", str(sdir)]) == 1
    assert "give --run, --proposals" in capsys.readouterr().err
    assert main(["render", "--scenes", str(sdir), "--proposals", str(run / "plans.npz"), "--proposal", "3"]) == 1
    assert "1 proposal(s) per scene" in capsys.readouterr().err


def test_compare_table_and_plots(tmp_path, run_folder, capsys):
    _, run = run_folder
    out = tmp_path / "cmp" / "table.md"
    assert (
        main(
            [
                "compare",
                str(run),
                str(run / "results.csv"),
                "--names",
                "one",
                "two",
                "--out",
                str(out),
                "--plots",
                str(tmp_path / "figs"),
            ]
        )
        == 0
    )
    table = out.read_text().strip().splitlines()
    assert len(table) == 4 and table[2].startswith("| one |") and table[3].startswith("| two |")
    s = json.loads((run / "summary.json").read_text())
    assert f"| {100 * s['scores']['pdms']:.2f} |" in table[2]
    assert cv2.imread(str(tmp_path / "figs" / "subscores.png")).shape == (420, 640, 3)
    capsys.readouterr()
    assert main(["compare", str(run), "--names", "x", "y"]) == 1
    assert "2 names for 1 runs" in capsys.readouterr().err


def test_latency_markdown_lists_every_component():
    from feax.commands.bench import latency_markdown

    comp = {"encoder": 2.0, "denoiser step": 4.0, "SDF build": 3.0, "planner total": 40.0, "scorer": 10.0}
    report = {
        "device": "cpu",
        "torch_threads": 1,
        "inference_steps": 5,
        "guided_steps": 3,
        "repeats": 3,
        "batch_sizes": {
            str(b): {
                n: {"ms_per_call": ms * b, "ms_per_scene": ms, "share_of_planner": None if n == "scorer" else ms / 40.0}
                for n, ms in comp.items()
            }
            for b in (1, 64)
        },
    }
    md = latency_markdown(report)
    assert "| SDF build | 3.000 | 3.000 | 7.5 | 7.5 | 16.03 |" in md
    assert "| scorer | 10.000 | 10.000 |  |  |  |" in md


@pytest.mark.slow
def test_bench_latency_on_the_default_config(tmp_path):
    if not CONFORMANCE.is_dir():
        pytest.skip("conformance scenes not present")
    out = tmp_path / "lat.json"
    code = main(
        [
            "bench",
            "latency",
            "--config",
            str(REPO / "configs" / "il.yaml"),
            "--scenes",
            str(CONFORMANCE),
            "--batch-sizes",
            "1",
            "3",
            "--repeats",
            "1",
            "--warmup",
            "0",
            "--threads",
            "1",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    rep = json.loads(out.read_text())
    assert set(rep["batch_sizes"]) == {"1", "3"}
    row = rep["batch_sizes"]["3"]
    for name in ("encoder", "denoiser step", "SDF build", "guidance step", "planner total", "scorer"):
        assert row[name]["ms_per_call"] > 0 and row[name]["ms_per_scene"] == pytest.approx(row[name]["ms_per_call"] / 3)
    assert out.with_suffix(".md").is_file()
