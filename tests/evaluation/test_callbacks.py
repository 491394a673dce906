"""ResultsWriter and BEVImageLogger inside a real Lightning test / validation run."""

import json

import cv2
import lightning.pytorch as pl
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from feax import evaluation as ev
from feax.data.scene import collate_scenes
from feax.testing import straight_road_scene
from tests.helpers import quiet_trainer


class ExpertModule(pl.LightningModule):
    """Plans the expert, except for token 'bad' whose plan swerves off the road."""

    def __init__(self, return_outputs: bool = True) -> None:
        super().__init__()
        self.dummy = torch.nn.Parameter(torch.zeros(()))
        self.return_outputs = return_outputs
        self.plan_calls = 0

    def plan(self, batch):
        self.plan_calls += 1
        traj = batch.expert_future.clone()
        for i, tok in enumerate(batch.tokens):
            if tok == "bad":
                traj[i, :, 1] = -torch.linspace(0.5, 8.0, traj.shape[1])
        return traj[:, None]  # (B, G=1, H, 3)

    def test_step(self, batch, batch_idx):
        return {"trajectories": self.plan(batch)} if self.return_outputs else None

    def validation_step(self, batch, batch_idx):
        return self.plan(batch) if self.return_outputs else None


def loader(tokens, batch_size=2):
    scenes = [straight_road_scene(t, speed=1.0 if t == "slow" else 10.0) for t in tokens]
    return DataLoader(scenes, batch_size=batch_size, collate_fn=collate_scenes)


def trainer(tmp_path, callbacks, logger=False):
    return quiet_trainer(tmp_path, logger=logger, enable_checkpointing=False, callbacks=callbacks)


@pytest.mark.parametrize("return_outputs", [True, False])
def test_results_writer_writes_every_file(tmp_path, return_outputs):
    tokens = ["a", "bad", "slow", "c", "d"]
    writer = ev.ResultsWriter(output_dir=str(tmp_path / "eval"), num_worst=2, name="expert")
    module = ExpertModule(return_outputs)
    trainer(tmp_path, [writer]).test(module, loader(tokens), verbose=False)
    out = tmp_path / "eval"
    for f in (
        "results.csv",
        "summary.json",
        "summary.md",
        "plans.npz",
        "figures/subscores.png",
        "figures/speed_buckets.png",
        "figures/curvature_vs_speed.png",
        "figures/worst_scenes.png",
    ):
        assert (out / f).is_file(), f
    rows = ev.read_results_csv(out / "results.csv")
    assert [r["token"] for r in rows] == tokens
    bad = rows[1]
    assert bad["dac"] == 0.0 and bad["drivable_violation"] and bad["failure_cause"] == "drivable_area"
    summary = json.loads((out / "summary.json").read_text())
    assert summary == json.loads(json.dumps(ev.summarise(rows, name="expert")))
    assert summary["failure_causes"]["score_zero"] == 1
    plans = np.load(out / "plans.npz")
    assert plans["trajectories"].shape == (5, 1, 8, 3) and list(plans["tokens"]) == tokens
    worst = sorted((out / "figures" / "worst").glob("*.png"))
    assert [p.name for p in worst][0] == "00_bad.png" and len(worst) == 2
    img = cv2.imread(str(worst[0]))
    assert img.shape[:2] == (600, 420)
    # one plan per batch (3 batches): by test_step, or by the writer when test_step returned nothing
    assert module.plan_calls == 3


def test_results_writer_default_folder_is_under_the_log_dir(tmp_path):
    from lightning.pytorch.loggers import CSVLogger

    writer = ev.ResultsWriter(num_worst=0, plots=False)
    logger = CSVLogger(str(tmp_path), name="run")
    trainer(tmp_path, [writer], logger=logger).test(ExpertModule(), loader(["a", "b"]), verbose=False)
    assert writer.written_to == tmp_path / "run" / "version_0" / "evaluation"
    assert (writer.written_to / "results.csv").is_file() and not (writer.written_to / "figures").exists()


def test_bev_image_logger_saves_pngs_for_a_csv_logger(tmp_path):
    from lightning.pytorch.loggers import CSVLogger

    cb = ev.BEVImageLogger(num_scenes=3)
    logger = CSVLogger(str(tmp_path), name="val")
    trainer(tmp_path, [cb], logger=logger).validate(
        ExpertModule(), loader(["a", "bad", "c", "d"], batch_size=4), verbose=False
    )
    assert len(cb.last_files) == 1 and cb.last_files[0].is_file()
    img = cv2.imread(str(cb.last_files[0]))
    from feax.viz import BEVView

    h, w = BEVView(pixels_per_metre=4.0).size
    assert img.shape == (h, 3 * w + 2 * 4, 3)  # three scenes tiled in a row
    # the off-road scene (second tile) shows red footprints
    red = np.all(img[:, w + 4 : 2 * w + 4] == (0, 0, 255), axis=-1)
    assert red.sum() > 50


def test_callback_arguments_are_checked():
    with pytest.raises(ValueError, match="num_worst"):
        ev.ResultsWriter(num_worst=-1)
    with pytest.raises(ValueError, match="increasing"):
        ev.ResultsWriter(speed_edges=(5.0, 2.0))
    with pytest.raises(ValueError, match="num_scenes"):
        ev.BEVImageLogger(num_scenes=0)
