"""Shared test helpers: repository paths, small scene datasets on disk, CLI argument lists, the
NAVSIM normalisation constants. Import as ``from tests.helpers import ...``."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import torch

from feax.data.scene import write_shard
from feax.testing import AgentSpec, straight_road_scene

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
FIXTURES = REPO / "tests" / "fixtures"
CONFORMANCE = FIXTURES / "pdms-conformance"  # 10 scenes x 8 proposals scored by NAVSIM v1.1
COMMONROAD = FIXTURES / "commonroad"  # three real CommonRoad scenarios (ATTRIBUTION.md)

# NAVSIM min-max statistics of (x, y, heading) (feaxdrive.md section 1), typed from the spec so
# tests do not borrow them from the normaliser they check
NAVSIM_LO = torch.tensor([-1.57, -19.68, -1.67])
NAVSIM_HI = torch.tensor([65.17, 22.32, 1.86])


def navsim_to_metres(z: torch.Tensor) -> torch.Tensor:
    """Normalised [-1, 1] poses (..., 3) -> metres / radians with the NAVSIM ranges."""
    return (z + 1) / 2 * (NAVSIM_HI - NAVSIM_LO) + NAVSIM_LO


def navsim_to_norm(m: torch.Tensor) -> torch.Tensor:
    """Poses (..., 3) in metres / radians -> normalised [-1, 1] with the NAVSIM ranges."""
    return 2 * (m - NAVSIM_LO) / (NAVSIM_HI - NAVSIM_LO) - 1


def straight_plan(speed: float = 10.0, y=None, heading=None) -> torch.Tensor:
    """(8, 3) plan along +x at `speed` m/s (2 Hz), with optional per-pose y / heading."""
    t = torch.arange(1, 9, dtype=torch.float32) * 0.5
    y = torch.zeros(8) if y is None else torch.as_tensor(y, dtype=torch.float32)
    h = torch.zeros(8) if heading is None else torch.as_tensor(heading, dtype=torch.float32)
    return torch.stack([speed * t, y, h], -1)


# ---------------------------------------------------------------------------- datasets on disk
def varied_scenes(n: int, prefix: str, seed: int = 0):
    """Straight-road scenes with varied speed, lane count and a lead vehicle in some."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        speed = float(rng.uniform(2.0, 14.0))
        agents = [AgentSpec(x=float(rng.uniform(15, 40)), y=0.0, speed=speed * 0.5, track_id=1)] if i % 3 == 0 else []
        t = np.arange(1, 9, dtype=np.float32) * 0.5
        c = float(rng.uniform(-0.06, 0.06))  # gentle lateral drift, at most ~1 m at 4 s
        fut = np.stack([speed * t, c * t**2, np.arctan2(2 * c * t, speed)], -1).astype(np.float32)
        out.append(
            straight_road_scene(
                token=f"{prefix}{i:04d}", speed=speed, num_lanes=1 + i % 2, agents=agents, expert_future=fut
            )
        )
    return out


def write_dataset(root: Path, sizes: dict[str, int] | None = None) -> Path:
    """root/{train,val,test}/shard-000.npz of `varied_scenes`; returns root."""
    sizes = sizes or {"train": 16, "val": 8, "test": 8}
    for k, (split, n) in enumerate(sizes.items()):
        write_shard(Path(root) / split / "shard-000.npz", varied_scenes(n, f"{split}-", seed=k))
    return Path(root)


# ---------------------------------------------------------------------------- CLI arguments
def config_args(*configs: str | Path) -> list[str]:
    """``--config`` for each file: a path relative to configs/ or any existing path."""
    out: list[str] = []
    for c in configs:
        path = Path(c) if Path(c).is_absolute() else CONFIGS / c
        out += ["--config", str(path)]
    return out


def data_args(root: Path, batch_size: int = 4, eval_batch_size: int = 4) -> list[str]:
    """A scene folder instead of the generated benchmark, on one CPU process, no progress bar."""
    return [
        f"--data.init_args.root={root}",
        "--data.init_args.generate=false",
        f"--data.init_args.batch_size={batch_size}",
        f"--data.init_args.eval_batch_size={eval_batch_size}",
        "--trainer.accelerator=cpu",
        "--trainer.devices=1",
        "--trainer.enable_progress_bar=false",
    ]


def fit_args(
    *configs: str | Path,
    root: Path,
    tmp_path: Path | None = None,
    batch_size: int = 4,
    fast_dev_run: bool = True,
    extra: tuple[str, ...] | list[str] = (),
) -> list[str]:
    """``feax fit`` arguments: the configs, `data_args(root)`, a fast dev run writing under tmp_path."""
    args = ["fit", *config_args(*configs), *data_args(root, batch_size)]
    if fast_dev_run:
        args.append("--trainer.fast_dev_run=1")
    if tmp_path is not None:
        args.append(f"--trainer.default_root_dir={tmp_path}")
    return args + list(extra)


# ---------------------------------------------------------------------------- faults
class KillAtStep(pl.Callback):
    """SIGKILLs its own process at the end of optimiser step `step` (a real kill: no handler, no
    cleanup). Lightning runs checkpoint callbacks after all others, so that step's own checkpoint
    is never written: the newest one on disk is from an earlier step. Name it in a `feax fit`
    subprocess with ``PYTHONPATH`` at the repository: ``class_path: tests.helpers.KillAtStep``."""

    def __init__(self, step: int) -> None:
        self.step = step

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if trainer.global_step >= self.step:
            os.kill(os.getpid(), signal.SIGKILL)


def quiet_trainer(tmp_path, **kwargs) -> pl.Trainer:
    """A one-process CPU `pl.Trainer` that writes into `tmp_path` and prints nothing: no
    logger, progress bar or model summary (`kwargs` add or override Trainer arguments)."""
    args: dict = dict(
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=str(tmp_path),
    )
    args.update(kwargs)
    return pl.Trainer(**args)
