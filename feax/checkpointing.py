"""Resumable training: `LastCheckpoint` keeps ``last.ckpt`` the true last state, and
`find_last_checkpoint` finds it again for ``--ckpt_path last``.

Lightning's `ModelCheckpoint(monitor=..., save_last=True)` writes ``last.ckpt`` only when it
saves a top-k checkpoint at the same step, so after a kill it can hold an epoch long past
(issue 15); and at the end of a ``fast_dev_run`` it writes ``last.ckpt`` even though a dev run
saves nothing else (issue 19). `LastCheckpoint` is the one writer of ``last.ckpt``: every
`every_n_train_steps` optimiser steps, at every training epoch end and at the end of training,
never in a dev run, a sanity check or outside ``fit``. A killed run therefore resumes from a
state at most `every_n_train_steps` steps old (a full epoch's steps when that is shorter).
"""

from __future__ import annotations

import glob
import os
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.trainer.states import TrainerFn

__all__ = ["LastCheckpoint", "find_last_checkpoint", "last_checkpoint_dirs"]

LAST_NAME = "last.ckpt"


class LastCheckpoint(ModelCheckpoint):
    """Writes ``<dirpath>/last.ckpt`` every `every_n_train_steps` steps, at every training epoch end
    and when training ends; nothing else.

    Put it beside a `ModelCheckpoint(monitor=..., save_last=False)` that keeps the best: both
    write into the run's ``checkpoints/`` folder (`dirpath` None: ``<logger save_dir>/<name>/
    <version>/checkpoints``, as Lightning's). Being a `ModelCheckpoint`, it runs after the other
    callbacks of a step (Lightning orders checkpoint callbacks last), so the state it saves is the
    step's final one, and Lightning's own ``ckpt_path="last"`` sees its file.

    Args:
        every_n_train_steps: N, optimiser steps between saves (>= 1).
        dirpath: folder of ``last.ckpt`` (default: the run folder's ``checkpoints/``).
    """

    def __init__(self, every_n_train_steps: int = 50, dirpath: str | None = None) -> None:
        if int(every_n_train_steps) < 1:
            raise ValueError(f"LastCheckpoint.every_n_train_steps must be >= 1, got {every_n_train_steps}")
        super().__init__(
            dirpath=dirpath,
            save_last=True,
            save_top_k=0,
            every_n_train_steps=int(every_n_train_steps),
            enable_version_counter=False,  # one last.ckpt per folder, never last-v1.ckpt
        )
        self.every_n = int(every_n_train_steps)
        self._saved_step: int | None = None

    def _save_last(self, trainer: pl.Trainer) -> None:
        if (
            getattr(trainer, "fast_dev_run", False)  # a dev run writes nothing
            or trainer.sanity_checking
            or trainer.state.fn != TrainerFn.FITTING
            or self._saved_step == trainer.global_step  # this state is on disk already
            or self.dirpath is None
        ):
            return
        final = Path(self.dirpath) / LAST_NAME
        partial = final.with_name(f".{LAST_NAME}.partial")
        self.last_model_path = str(final)  # part of the saved callback state
        # the full state (optimiser, loops, callbacks): what resuming needs. Every rank calls it
        # (collective) and rank 0 writes. Lightning's own write is atomic only where its temporary
        # file shares a file system with the run; written beside last.ckpt and renamed over it, a
        # kill at any moment leaves the previous last.ckpt whole
        trainer.save_checkpoint(str(partial), weights_only=False)
        if trainer.is_global_zero:
            os.replace(partial, final)
        self._saved_step = trainer.global_step

    def on_train_batch_end(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        if trainer.global_step % self.every_n == 0:
            self._save_last(trainer)

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._save_last(trainer)

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        pass  # the epoch end that follows saves

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._save_last(trainer)  # a stop between cadence points (max_steps, time limit)

    def on_exception(self, trainer: pl.Trainer, pl_module: pl.LightningModule, exception: BaseException) -> None:
        pass  # a state caught mid-step is not one to resume from: the last cadence point is


def last_checkpoint_dirs(trainer: pl.Trainer) -> list[str]:
    """Glob patterns of the folders where this trainer's runs keep ``last.ckpt``.

    A checkpoint callback's explicit `dirpath`, else every run of the first logger
    (``<save_dir>/<name>/*/checkpoints``, every version), else ``<default_root_dir>/checkpoints``.
    """
    dirs = [getattr(cb, "dirpath", None) for cb in trainer.checkpoint_callbacks]
    out = [glob.escape(str(d)) for d in dirs if d]
    loggers = [lg for lg in trainer.loggers if getattr(lg, "name", None)]
    if loggers:
        lg = loggers[0]
        save_dir = lg.save_dir if lg.save_dir is not None else trainer.default_root_dir
        out.append(os.path.join(glob.escape(str(save_dir)), glob.escape(str(lg.name)), "*", "checkpoints"))
    else:
        out.append(os.path.join(glob.escape(str(trainer.default_root_dir)), "checkpoints"))
    return list(dict.fromkeys(out))


def find_last_checkpoint(patterns: list[str]) -> Path | None:
    """The most recently written ``last.ckpt`` in the folders matching the glob `patterns` (None: none)."""
    found = {Path(p) for pattern in patterns for p in glob.glob(os.path.join(os.path.expanduser(pattern), LAST_NAME))}
    files = [p for p in found if p.is_file()]
    return max(files, key=lambda p: p.stat().st_mtime) if files else None
