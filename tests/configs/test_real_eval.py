"""configs/eval/real_commonroad.yaml end to end: convert a real CommonRoad file, fit a tiny model on
hand-built scenes, then `feax test` on the folder of converted scenes (no train split, no manifest)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from feax.cli import main
from tests.helpers import CONFIGS, write_dataset
from tests.helpers import fit_args as _fit_args

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "commonroad" / "USA_US101-4_1_T-1.xml"
TINY = [
    "--model.init_args.planner.init_args.denoiser.init_args.width=32",
    "--model.init_args.planner.init_args.denoiser.init_args.depth=1",
    "--model.init_args.planner.init_args.denoiser.init_args.heads=2",
]


@pytest.mark.slow
def test_real_commonroad_config_tests_a_checkpoint_on_converted_scenes(tmp_path, capsys):
    pytest.importorskip("shapely")
    real = tmp_path / "real"
    assert main(["convert", "commonroad", str(FIXTURE), "--out", str(real), "--max-scenes-per-file", "4"]) == 0
    data = write_dataset(tmp_path / "data", {"train": 8, "val": 4, "test": 4})
    log = [f"--trainer.logger.init_args.save_dir={tmp_path}", "--trainer.logger.init_args.name=run"]
    args = _fit_args("il.yaml", root=data, tmp_path=tmp_path, fast_dev_run=False, extra=TINY + log)
    args += ["--trainer.max_epochs=1", "--trainer.limit_train_batches=2", "--trainer.limit_val_batches=0"]
    assert main(args) == 0
    last = tmp_path / "run" / "version_0" / "checkpoints" / "last.ckpt"
    assert last.is_file()
    capsys.readouterr()
    test = [
        "test",
        "--config",
        str(CONFIGS / "il.yaml"),
        "--config",
        str(CONFIGS / "eval" / "real_commonroad.yaml"),
        f"--data.init_args.root={real}",  # the config's data/real/commonroad, here in tmp_path
        "--trainer.accelerator=cpu",
        "--trainer.devices=1",
        "--trainer.enable_progress_bar=false",
        *TINY,
        *[a.replace("name=run", "name=on-real") for a in log],
        f"--ckpt_path={last}",
    ]
    assert main(test) == 0
    printed = capsys.readouterr().out
    assert "4 scenes, 4 scored" in printed and "test/pdms" in printed
    # the scene folder is read as it is: nothing generated, no statistics written into it
    assert sorted(p.name for p in real.iterdir() if p.is_dir()) == []
    assert not (real / "manifest.json").exists() and not (real / "stats.json").exists()
    summary = json.loads(next((tmp_path / "on-real").rglob("summary.json")).read_text())
    assert summary, "ResultsWriter wrote no summary"


@pytest.mark.slow
def test_planner_inputs_on_real_scenes_are_finite_wrapped_and_bounded(tmp_path):
    """Every BEV channel and ego feature of converted real scenes (NaN speed limits, recorded
    noise) is finite, binary channels stay binary, headings are wrapped, and the acceleration
    clamp keeps the feature inside the configured range."""
    pytest.importorskip("shapely")
    import numpy as np
    import torch

    from feax.data.batch import collate_scenes
    from feax.data.raster import RasterConfig, bev_raster
    from feax.data.scene import load_scenes
    from feax.encoders.ego import ego_status_features

    real = tmp_path / "real"
    assert main(["convert", "commonroad", str(FIXTURE), "--out", str(real), "--max-scenes-per-file", "6"]) == 0
    scenes = load_scenes(real)
    assert len(scenes) == 6 and all(np.isnan(s.speed_limit) for s in scenes)
    rc = RasterConfig(x_min=-16.0, x_max=47.0, y_min=-31.5, y_max=31.5, resolution_m=1.0)  # configs/data/synthetic.yaml
    bev = np.stack([bev_raster(s, rc) for s in scenes])
    assert np.isfinite(bev).all()
    for c, name in enumerate(rc.channels):
        if not name.startswith("agent_v"):
            assert set(np.unique(bev[:, c]).tolist()) <= {0.0, 1.0}, name
    assert bev[:, rc.channels.index("drivable")].mean() > 0.1 and bev[:, rc.channels.index("agents")].max() == 1.0
    for s in scenes:
        for h in (s.centerline[:, 2], s.expert_future[:, 2], s.agent_boxes[..., 2][s.agent_valid]):
            assert ((h >= -np.pi) & (h < np.pi)).all()
    batch = collate_scenes(scenes)
    assert torch.isfinite(batch.speed_limit).sum() == 0  # NaN travels in the batch, no planner input reads it
    f = ego_status_features(batch, acceleration_range=(-6.0, 1.0))
    assert torch.isfinite(f).all() and (f[:, 6] * 3.0 <= 1.0 + 1e-6).all() and (f[:, 6] * 3.0 >= -6.0 - 1e-6).all()
