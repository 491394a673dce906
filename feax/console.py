"""What the ``feax`` Lightning commands print: feax's messages and Lightning's warnings that matter,
not Lightning's advertisements and chatter.

`hide_lightning_noise` (called by `feax.lightning_cli.FeaxCLI`) drops exactly the messages listed
in `HIDDEN_INFO` and `HIDDEN_WARNINGS`, each matched by its text, with the reason it is dropped.
Everything else Lightning says (device use, restored checkpoints, misconfiguration and
possible-user warnings, the model summary, why a fit stopped) is still shown.
"""

from __future__ import annotations

import logging
import re
import warnings

__all__ = ["HIDDEN_INFO", "HIDDEN_WARNINGS", "hide_lightning_noise"]

# Lightning's info lines (logging, rank 0) that feax commands do not show: (pattern, why)
HIDDEN_INFO: tuple[tuple[str, str], ...] = (
    (r"^💡 Tip:", "advertisements for Lightning's cloud products (litlogger, litmodels), on every run"),
    (r"^TPU available: False", "says there is no TPU (feax runs on CPUs and GPUs; the GPU line stays)"),
    (r"^Loading `train_dataloader` to estimate number of stepping batches", "an internal step, nothing to act on"),
)
# Lightning's warnings that feax commands do not show: (message pattern, why)
HIDDEN_WARNINGS: tuple[tuple[str, str], ...] = (
    (
        r"`isinstance\(treespec, LeafSpec\)` is deprecated",
        "Lightning's own use of a torch API that torch deprecated; no setting of the user's changes it",
    ),
    (
        r"The dirpath has changed from .* won't be reloaded",
        "a resumed or evaluated run writes into a new version folder by design (the CLI says which); "
        "the best checkpoint so far stays in the old one",
    ),
)
# where Lightning's rank-zero info lines are logged from (lightning_utilities' helper, re-pointed
# by each Lightning package at import)
_INFO_LOGGERS = ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero")


class _DropMatching(logging.Filter):
    def __init__(self, patterns: tuple[tuple[str, str], ...]) -> None:
        super().__init__()
        self.patterns = [re.compile(p) for p, _ in patterns]

    def filter(self, record: logging.LogRecord) -> bool:
        msg = record.getMessage()
        return not any(p.search(msg) for p in self.patterns)


_DROP = _DropMatching(HIDDEN_INFO)


def hide_lightning_noise() -> None:
    """Install the filters: a logging filter on Lightning's rank-zero loggers and ``warnings``
    ignore-rules for the listed messages (calling it again adds nothing twice)."""
    for name in _INFO_LOGGERS:
        logging.getLogger(name).addFilter(_DROP)
    for pattern, _ in HIDDEN_WARNINGS:
        warnings.filterwarnings("ignore", message=f".*{pattern}")  # `message` matches at the start
