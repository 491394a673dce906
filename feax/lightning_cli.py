"""FeaxCLI: the LightningCLI behind ``feax fit|validate|test|predict``."""

from __future__ import annotations

from lightning.pytorch import LightningDataModule, LightningModule
from lightning.pytorch.cli import LightningCLI

import feax.components  # noqa: F401  (short class names of built-ins resolve)
from feax.checkpointing import find_last_checkpoint, last_checkpoint_dirs
from feax.console import hide_lightning_noise
from feax.errors import FeaxError


class FeaxCLI(LightningCLI):
    """LightningCLI in subclass mode for models and datamodules (``class_path: ILModule``).

    Modules configure their own optimisers (typed ``__init__`` parameters), so automatic
    optimiser arguments are off. ``--ckpt_path last`` means the newest ``last.ckpt`` of any run
    of the configured logger (``runs/il/version_*/checkpoints/last.ckpt`` for configs/il.yaml),
    not only of the new run's own folder (which is empty: each run gets a new version).
    """

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("model_class", LightningModule)
        kwargs.setdefault("datamodule_class", LightningDataModule)
        kwargs.setdefault("subclass_mode_model", True)
        kwargs.setdefault("subclass_mode_data", True)
        kwargs.setdefault("save_config_kwargs", {"overwrite": True})
        kwargs.setdefault("auto_configure_optimizers", False)
        # raise instead of printing the whole usage: `feax.cli.main` turns it into one line
        kwargs.setdefault("parser_kwargs", {"exit_on_error": False})
        hide_lightning_noise()  # Lightning's advertisements and chatter (feax.console lists them)
        super().__init__(*args, **kwargs)

    def _parse_ckpt_path(self) -> None:
        """Model settings: the user's config wins over the checkpoint's stored hyperparameters.

        LightningCLI parses a checkpoint's hyperparameters *over* the parsed config, so
        ``feax test --config il.yaml --ckpt_path X`` would silently evaluate X's training-time
        settings (e.g. without the guidance the YAML asks for). Here the checkpoint supplies the
        model only when no model was configured; its weights load either way.
        """
        sub = self.config.get("subcommand")
        if sub and self.config[sub].get("model") is not None:
            return
        super()._parse_ckpt_path()

    def _resolve_last(self, subcommand: str) -> None:
        """``ckpt_path: last`` -> the newest last.ckpt of the configured runs (`feax.checkpointing`)."""
        kwargs = self.config_init[subcommand]
        if kwargs.get("ckpt_path") == "last":
            patterns = last_checkpoint_dirs(self.trainer)
            path = find_last_checkpoint(patterns)
            if path is None:
                where = " or ".join(patterns)
                if subcommand != "fit":
                    raise FeaxError(f"--ckpt_path last: no last.ckpt in {where}; give the checkpoint's path")
                print(f"feax: --ckpt_path last: no last.ckpt in {where} yet: starting a new run")
                kwargs["ckpt_path"] = None
                return
            kwargs["ckpt_path"] = str(path)
            if subcommand != "fit":
                print(f"feax: --ckpt_path last: using {path}")
        if subcommand == "fit" and kwargs.get("ckpt_path"):
            # a resumed run logs into a new version folder (CSVLogger would delete the old one's
            # metrics.csv); the best-by-val checkpoint so far stays where it was written
            into = f"; this run writes to {self.trainer.log_dir}" if self.trainer.log_dir else ""
            print(f"feax: resuming from {kwargs['ckpt_path']}{into}")

    def before_fit(self) -> None:
        self._resolve_last("fit")

    def before_validate(self) -> None:
        self._resolve_last("validate")

    def before_test(self) -> None:
        self._resolve_last("test")

    def before_predict(self) -> None:
        self._resolve_last("predict")
