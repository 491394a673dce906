"""2-process CPU DDP (gloo): a few training steps succeed and validation metrics equal a single process's."""

import json
import os
import subprocess
import sys
from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch

from feax.data.datamodule import SceneDataModule
from feax.io import load_checkpoint
from tests.helpers import write_dataset
from tests.modules.ddp_script import build


@pytest.mark.slow
def test_ddp_two_processes_match_single_process(tmp_path):
    root = write_dataset(tmp_path / "data", {"train": 16, "val": 8, "test": 4})
    out = tmp_path / "out"
    out.mkdir()
    script = Path(__file__).parent / "ddp_script.py"
    env = dict(os.environ, PL_TORCH_DISTRIBUTED_BACKEND="gloo", OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, str(script), str(root), str(out)], env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    ddp = json.loads((out / "ddp_metrics.json").read_text())

    module = build()
    state = load_checkpoint(out / "ddp.ckpt")["state_dict"]
    module.load_state_dict(state)
    # the checkpoint is the trained one, not the initialisation
    assert any(not torch.equal(a, b) for a, b in zip(build().state_dict().values(), module.state_dict().values()))
    dm = SceneDataModule(root=str(root), generate=False, batch_size=4, eval_batch_size=2)
    single = pl.Trainer(
        accelerator="cpu", devices=1, logger=False, enable_progress_bar=False, enable_model_summary=False
    ).validate(module, datamodule=dm, verbose=False)[0]
    # val/loss draws (t, noise) per batch, and batches differ between 1 and 2 processes; the
    # sampled-plan metrics use per-scene noise and must agree exactly (up to float summation order)
    keys = [k for k in single if k != "val/loss"]
    assert {"val/pdms", "val/dac", "val/ade", "val/curvature_violation_rate"} <= set(keys)
    for k in keys:
        assert ddp[k] == pytest.approx(float(single[k]), rel=1e-5, abs=1e-6), k
