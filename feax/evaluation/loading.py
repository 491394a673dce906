"""Building an evaluated model: configs + checkpoint -> (model, datamodule), as ``feax test`` does."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Sequence

import lightning.pytorch as pl

from feax.io import load_checkpoint
from feax.lightning_cli import FeaxCLI

__all__ = ["extras_transform", "load_model"]


def load_model(
    configs: Sequence[str], ckpt: str | None = None, overrides: Sequence[str] = ()
) -> tuple[pl.LightningModule, Any]:
    """Build a model and its datamodule from LightningCLI configs, and load checkpoint weights.

    Args:
        configs: YAML config files, applied in order (as ``--config`` repeated).
        ckpt: checkpoint whose ``state_dict`` is loaded (strict), or None for fresh weights.
        overrides: further CLI arguments, e.g. ``["--data.init_args.max_scenes=64"]``.

    Returns:
        (model in eval mode on CPU, datamodule or None).
    """
    if not configs:
        raise ValueError("building the model needs its config: give --config (e.g. configs/il.yaml)")
    for c in configs:
        if not Path(c).is_file():
            raise FileNotFoundError(f"config file not found: {c}")
    if ckpt is not None and not Path(ckpt).is_file():
        raise FileNotFoundError(f"checkpoint not found: {ckpt}")
    args = [a for c in configs for a in ("--config", str(c))] + list(overrides)
    saved = sys.argv
    sys.argv = [saved[0] if saved else "feax"]  # args is the truth (LightningCLI warns otherwise)
    try:
        cli = FeaxCLI(args=args, run=False, save_config_callback=None)
    finally:
        sys.argv = saved
    model = cli.model
    if ckpt is not None:
        state = load_checkpoint(ckpt)
        if "state_dict" not in state:
            raise ValueError(f"{ckpt}: not a Lightning checkpoint (no 'state_dict')")
        model.load_state_dict(state["state_dict"])
    return model.eval(), getattr(cli, "datamodule", None)


def extras_transform(datamodule: Any) -> Any:
    """The datamodule's per-scene observation transform (BEV raster, cached features), or None."""
    if datamodule is None:
        return None
    make = getattr(datamodule, "extras_transform", None)  # SceneDataModule: the exact transform its loaders apply
    return make() if callable(make) else None
