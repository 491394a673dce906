"""Run by tests/modules/test_il_ddp.py: a few DDP (gloo, 2 CPU processes) training steps, then DDP validation.

Usage: python ddp_script.py DATA_ROOT OUT_DIR
Writes OUT_DIR/ddp.ckpt (after training) and OUT_DIR/ddp_metrics.json (validation of that
checkpoint over both processes, rank 0).
"""

import json
import sys
from pathlib import Path

import lightning.pytorch as pl
import torch

from feax.data.datamodule import SceneDataModule
from feax.denoisers import DiTDenoiser
from feax.encoders import EgoStatusEncoder
from feax.modules import ILModule
from feax.planner import DiffusionPlanner


def build() -> ILModule:
    torch.manual_seed(0)
    planner = DiffusionPlanner(
        DiTDenoiser(width=32, depth=1, heads=2, token_dim=16),
        encoders=[EgoStatusEncoder(out_dim=16, hidden=16)],
        normalization="datamodule",
    )
    return ILModule(planner, lr=1e-3, warmup_steps=1)


def main() -> None:
    torch.set_num_threads(1)
    root, out = Path(sys.argv[1]), Path(sys.argv[2])
    dm = SceneDataModule(root=str(root), generate=False, batch_size=4, eval_batch_size=2)
    common = dict(
        accelerator="cpu",
        devices=2,
        strategy="ddp",
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
    )
    trainer = pl.Trainer(max_steps=3, limit_val_batches=0, enable_checkpointing=False, default_root_dir=out, **common)
    module = build()
    trainer.fit(module, datamodule=dm)
    trainer.save_checkpoint(out / "ddp.ckpt")
    res = pl.Trainer(enable_checkpointing=False, default_root_dir=out, **common).validate(
        module, datamodule=dm, verbose=False
    )[0]
    if trainer.global_rank == 0:
        (out / "ddp_metrics.json").write_text(json.dumps({k: float(v) for k, v in res.items()}))


if __name__ == "__main__":
    main()
