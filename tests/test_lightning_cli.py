"""`feax test --config ... --ckpt_path X`: the YAML's model settings win over the checkpoint's."""

import textwrap

import lightning as L
import torch
from torch import nn

from feax.cli import main


class CkptSettingsModule(L.LightningModule):
    """Records `mode` so the test can see which settings were used at test time."""

    seen: list = []

    def __init__(self, mode: str = "train-time"):
        super().__init__()
        self.save_hyperparameters()
        self.layer = nn.Linear(1, 1)

    def training_step(self, batch, batch_idx):
        return self.layer(batch[0]).sum()

    def test_step(self, batch, batch_idx):
        CkptSettingsModule.seen.append(self.hparams.mode)

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


class CkptSettingsData(L.LightningDataModule):
    def __init__(self):
        super().__init__()

    def _loader(self):
        return torch.utils.data.DataLoader(torch.utils.data.TensorDataset(torch.ones(4, 1)), batch_size=2)

    def train_dataloader(self):
        return self._loader()

    def test_dataloader(self):
        return self._loader()


def _config(tmp_path, mode):
    cfg = tmp_path / f"{mode}.yaml"
    cfg.write_text(
        textwrap.dedent(f"""
        trainer:
          max_steps: 2
          logger: false
          enable_progress_bar: false
          enable_model_summary: false
          default_root_dir: {tmp_path}
        model:
          class_path: {__name__}.CkptSettingsModule
          init_args: {{mode: {mode}}}
        data:
          class_path: {__name__}.CkptSettingsData
    """)
    )
    return cfg


def test_yaml_settings_win_over_checkpoint_hparams(tmp_path):
    assert main(["fit", "--config", str(_config(tmp_path, "train-time"))]) == 0
    (ckpt,) = list(tmp_path.rglob("*.ckpt"))
    CkptSettingsModule.seen.clear()
    assert main(["test", "--config", str(_config(tmp_path, "test-time")), "--ckpt_path", str(ckpt)]) == 0
    assert set(CkptSettingsModule.seen) == {"test-time"}
