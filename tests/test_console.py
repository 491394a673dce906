"""feax commands hide Lightning's advertisements and chatter, and nothing else Lightning says."""

from __future__ import annotations

import logging
import warnings

import pytest
from lightning.pytorch.utilities.rank_zero import rank_zero_info, rank_zero_warn

from feax.console import hide_lightning_noise


class Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())


@pytest.fixture
def lightning_log():
    logger = logging.getLogger("lightning.pytorch")  # where Lightning's own handler sits
    handler = Collect()
    logger.addHandler(handler)
    yield handler
    logger.removeHandler(handler)


# the texts as Lightning 2.6 prints them
TIP = (
    "💡 Tip: For seamless cloud logging and experiment tracking, try installing [litlogger]"
    "(https://pypi.org/project/litlogger/) to enable LitLogger, which logs metrics and artifacts automatically "
    "to the Lightning Experiments platform."
)
KEPT_INFO = [
    "GPU available: True (cuda), used: True",
    "Restoring states from the checkpoint path at runs/il/version_0/checkpoints/last.ckpt",
    "`Trainer.fit` stopped: `max_epochs=12` reached.",
    "TPU available: True, using: 0 TPU cores",
]


def test_info_lines(lightning_log):
    hide_lightning_noise()
    hide_lightning_noise()  # twice: still one filter
    for line in [TIP, "TPU available: False, using: 0 TPU cores", *KEPT_INFO]:
        rank_zero_info(line)
    rank_zero_info("Loading `train_dataloader` to estimate number of stepping batches.")
    assert lightning_log.lines == KEPT_INFO


def test_warnings():
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        hide_lightning_noise()
        rank_zero_warn(
            "`isinstance(treespec, LeafSpec)` is deprecated, use `isinstance(treespec, TreeSpec) and "
            "treespec.is_leaf()` instead."
        )
        rank_zero_warn(
            "The dirpath has changed from 'runs/il/version_0/checkpoints' to 'runs/il/version_1/checkpoints', "
            "therefore `best_model_score`, `kth_best_model_path`, `kth_value`, `last_model_path` and "
            "`best_k_models` won't be reloaded. Only `best_model_path` will be reloaded."
        )
        kept = (
            "The number of training batches (2) is smaller than the logging interval Trainer(log_every_n_steps=25). "
            "Set a lower value for log_every_n_steps if you want to see logs for the training epoch."
        )
        rank_zero_warn(kept)
        rank_zero_warn("Checkpoint directory runs/il/version_0/checkpoints exists and is not empty.")
    assert [str(w.message) for w in seen] == [
        kept,
        "Checkpoint directory runs/il/version_0/checkpoints exists and is not empty.",
    ]
