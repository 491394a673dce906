"""FeaxCLI: the LightningCLI behind ``feax fit|validate|test|predict``."""

from __future__ import annotations

from lightning.pytorch import LightningDataModule, LightningModule
from lightning.pytorch.cli import LightningCLI

import feax.components  # noqa: F401  (short class names of built-ins resolve)


class FeaxCLI(LightningCLI):
    """LightningCLI in subclass mode for models and datamodules (``class_path: ILModule``).

    Modules configure their own optimisers (typed ``__init__`` parameters), so automatic
    optimiser arguments are off.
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
