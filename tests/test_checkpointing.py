"""`last.ckpt` is the true last state (LastCheckpoint), a killed `feax fit` resumes with
`--ckpt_path last`, and a fast dev run writes nothing."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch
import yaml
from torch import nn

from feax.checkpointing import LastCheckpoint, find_last_checkpoint
from feax.cli import main
from feax.io import load_checkpoint
from tests.helpers import CONFIGS, REPO, config_args, data_args, quiet_trainer, write_dataset


# ---------------------------------------------------------------------------- the cadence
class Tiny(pl.LightningModule):
    def __init__(self) -> None:
        super().__init__()
        self.layer = nn.Linear(2, 1)

    def training_step(self, batch, batch_idx):
        return self.layer(batch[0]).pow(2).mean()

    def validation_step(self, batch, batch_idx):
        self.log("val/loss", self.layer(batch[0]).pow(2).mean())

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.01)


class SaveRecorder(pl.Callback):
    """Records the global step of every checkpoint the trainer writes, and its file."""

    def __init__(self) -> None:
        self.saved: list[tuple[int, str]] = []

    def setup(self, trainer, pl_module, stage):
        real = trainer.save_checkpoint

        def spy(filepath, *args, **kwargs):
            self.saved.append((trainer.global_step, Path(filepath).name))
            return real(filepath, *args, **kwargs)

        trainer.save_checkpoint = spy


def _loader(n: int):
    return torch.utils.data.DataLoader(torch.utils.data.TensorDataset(torch.randn(n, 2)), batch_size=1)


def _fit(tmp_path, every_n, batches, epochs, max_steps=-1, **trainer_kwargs):
    rec = SaveRecorder()
    trainer = quiet_trainer(
        tmp_path,
        max_epochs=epochs,
        max_steps=max_steps,
        callbacks=[LastCheckpoint(every_n_train_steps=every_n), rec],
        **trainer_kwargs,
    )
    trainer.fit(Tiny(), _loader(batches), _loader(2))
    return trainer, rec


@pytest.mark.parametrize(
    ("every_n", "batches", "epochs", "max_steps"),
    [(3, 4, 3, -1), (5, 2, 4, -1), (4, 5, 3, 13)],
)
def test_last_ckpt_every_n_steps_and_at_every_epoch_end(tmp_path, every_n, batches, epochs, max_steps):
    trainer, rec = _fit(tmp_path, every_n, batches, epochs, max_steps, check_val_every_n_epoch=2)
    total = epochs * batches if max_steps < 0 else min(max_steps, epochs * batches)
    # expected save points, counted from the schedule alone: each multiple of N, each epoch's last
    # step, the final step; each state once
    want = sorted({s for s in range(1, total + 1) if s % every_n == 0 or s % batches == 0} | {total})
    assert [s for s, _ in rec.saved] == want
    # each written beside last.ckpt and renamed over it: nothing else is left in the folder
    files = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    assert files == ["last.ckpt"]
    assert load_checkpoint(tmp_path / "checkpoints" / "last.ckpt")["global_step"] == total == trainer.global_step


def test_nothing_is_saved_in_a_dev_run_or_outside_fit(tmp_path):
    trainer, rec = _fit(tmp_path, 1, 3, 1, fast_dev_run=2)
    assert rec.saved == [] and not (tmp_path / "checkpoints").exists()
    trainer, rec = _fit(tmp_path / "b", 1, 2, 1)
    n = len(rec.saved)
    trainer.validate(trainer.lightning_module, _loader(2), verbose=False)
    assert len(rec.saved) == n


def test_every_n_train_steps_is_checked():
    with pytest.raises(ValueError, match="every_n_train_steps"):
        LastCheckpoint(every_n_train_steps=0)


def test_find_last_checkpoint_takes_the_newest(tmp_path):
    assert find_last_checkpoint([str(tmp_path / "runs" / "il" / "*" / "checkpoints")]) is None
    for v, t in (("version_0", 100), ("version_1", 300), ("version_2", 200)):
        p = tmp_path / "runs" / "il" / v / "checkpoints" / "last.ckpt"
        p.parent.mkdir(parents=True)
        p.write_bytes(b"x")
        os.utime(p, (t, t))
    got = find_last_checkpoint([str(tmp_path / "runs" / "il" / "*" / "checkpoints")])
    assert got == tmp_path / "runs" / "il" / "version_1" / "checkpoints" / "last.ckpt"


# ---------------------------------------------------------------------------- feax fit end to end
@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("resume-data"), {"train": 16, "val": 4, "test": 4})


SMALL_MODEL = [
    # a small DiT on ego status only keeps this a unit test; everything else (callbacks, recipe,
    # guidance at validation) is il.yaml's
    "--model.init_args.planner.init_args.denoiser.init_args.width=32",
    "--model.init_args.planner.init_args.denoiser.init_args.depth=1",
    "--model.init_args.planner.init_args.denoiser.init_args.heads=2",
    "--model.init_args.planner.init_args.denoiser.init_args.token_dim=32",
    "--model.init_args.planner.init_args.encoders=[{class_path: EgoStatusEncoder, init_args: {out_dim: 32, hidden: 32}}]",
    "--data.init_args.bev=null",
]


def _il_callbacks_with(every_n: int, kill_at: int | None) -> list[dict]:
    """il.yaml's callbacks as shipped, with LastCheckpoint's N set (and a KillAtStep appended)."""
    callbacks = yaml.safe_load((CONFIGS / "il.yaml").read_text())["trainer"]["callbacks"]
    last = [c for c in callbacks if c["class_path"] == "feax.checkpointing.LastCheckpoint"]
    assert len(last) == 1, "il.yaml keeps last.ckpt with one LastCheckpoint"
    last[0]["init_args"]["every_n_train_steps"] = every_n
    if kill_at is not None:
        callbacks.append({"class_path": "tests.helpers.KillAtStep", "init_args": {"step": kill_at}})
    return callbacks


def _args(dataset, tmp_path, name, every_n, kill_at=None, epochs=3):
    overlay = tmp_path / f"{name}-{kill_at}.yaml"
    overlay.write_text(yaml.safe_dump({"trainer": {"callbacks": _il_callbacks_with(every_n, kill_at)}}))
    return [
        "fit",
        *config_args("il.yaml", overlay),
        *data_args(dataset, batch_size=4, eval_batch_size=4),  # 16 scenes: 4 steps per epoch
        *SMALL_MODEL,
        f"--trainer.max_epochs={epochs}",
        "--trainer.check_val_every_n_epoch=2",
        "--trainer.limit_val_batches=1",
        "--trainer.log_every_n_steps=1",
        f"--trainer.logger.init_args.name={name}",
        "--trainer.enable_model_summary=false",
    ]


def test_a_killed_fit_resumes_from_last_and_ends_at_the_same_step(dataset, tmp_path, monkeypatch, capsys):
    """SIGKILL a `feax fit` subprocess mid-epoch; `--ckpt_path last` resumes from a state at most
    N steps old and finishes at the uninterrupted run's global step."""
    every_n, kill_at, steps_per_epoch, epochs = 3, 7, 4, 3
    monkeypatch.chdir(tmp_path)  # the runs go to ./runs, as a user's would
    # the uninterrupted run (in this process)
    assert main(_args(dataset, tmp_path, "whole", every_n)) == 0
    whole = load_checkpoint(tmp_path / "runs" / "whole" / "version_0" / "checkpoints" / "last.ckpt")
    assert whole["global_step"] == epochs * steps_per_epoch

    # the same run, killed for real at step 7 (a subprocess: `python -m feax.cli`, the console script's main)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run(
        [sys.executable, "-m", "feax.cli", *_args(dataset, tmp_path, "killed", every_n, kill_at)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == -9, proc.stderr[-2000:]  # SIGKILL
    # what a user saw: Lightning's info lines, without its advertisements (feax.console)
    said = proc.stdout + proc.stderr
    assert "GPU available:" in said and "Tip:" not in said and "litlogger" not in said
    folder = tmp_path / "runs" / "killed" / "version_0" / "checkpoints"
    left = load_checkpoint(folder / "last.ckpt")
    # newest save point before the kill: step 6 (every 3), after the epoch end at 4
    assert left["global_step"] == 6
    assert kill_at - left["global_step"] <= every_n
    assert not list(folder.glob("last-v*.ckpt"))

    # resume the way the README says: same command, --ckpt_path last
    capsys.readouterr()
    assert main([*_args(dataset, tmp_path, "killed", every_n), "--ckpt_path", "last"]) == 0
    printed = capsys.readouterr().out
    rel = Path("runs", "killed")
    assert (
        f"resuming from {rel / 'version_0' / 'checkpoints' / 'last.ckpt'}; this run writes to {rel / 'version_1'}"
        in printed
    )
    resumed = tmp_path / "runs" / "killed" / "version_1" / "checkpoints" / "last.ckpt"
    end = load_checkpoint(resumed)
    assert end["global_step"] == whole["global_step"]
    assert end["epoch"] == whole["epoch"]
    # the resumed run logged only the steps after the checkpoint
    metrics = (tmp_path / "runs" / "killed" / "version_1" / "metrics.csv").read_text().splitlines()
    header = metrics[0].split(",")
    steps = {int(row.split(",")[header.index("step")]) for row in metrics[1:]}
    assert min(steps) >= left["global_step"]


def test_ckpt_path_last_without_a_run(dataset, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    args = [*_args(dataset, tmp_path, "fresh", 50, epochs=1), "--trainer.limit_train_batches=1", "--ckpt_path=last"]
    assert main(args) == 0
    assert "no last.ckpt in" in capsys.readouterr().out
    assert load_checkpoint(tmp_path / "runs" / "fresh" / "version_0" / "checkpoints" / "last.ckpt")["global_step"] == 1
    test = ["test", *config_args("il.yaml"), *data_args(dataset), "--trainer.logger.init_args.name=none"]
    assert main([*test, "--ckpt_path=last"]) == 1
    assert "--ckpt_path last: no last.ckpt in" in capsys.readouterr().err


def test_a_fast_dev_run_writes_nothing(dataset, tmp_path, monkeypatch):
    """`feax fit --config configs/il.yaml --trainer.fast_dev_run=true` in an empty folder leaves it empty."""
    here = tmp_path / "empty"
    here.mkdir()
    monkeypatch.chdir(here)
    args = ["fit", *config_args("il.yaml"), *data_args(dataset), *SMALL_MODEL, "--trainer.fast_dev_run=true"]
    assert main(args) == 0
    assert sorted(str(p.relative_to(here)) for p in here.rglob("*")) == []
