"""TrajectoryNormalizer: per-dimension min-max scaling of (x, y, heading) poses to [-1, 1].

Lives inside the planner (its ranges are buffers) so it travels in the checkpoint. Ranges come
from the paper's NAVSIM navtrain constants, from explicit config values, or from the
datamodule's train-split statistics at fit start (`shared/specs/feaxdrive.md` section 1).
"""

from __future__ import annotations

from typing import Any, Literal, Mapping, Sequence

import torch
from torch import Tensor, nn

NormalizationSource = Literal["navsim", "explicit", "datamodule"]

# NAVSIM navtrain statistics (ReCogDrive / FeaXDrive): x, y in metres, heading in radians
NAVSIM_RANGES = ((-1.57, 65.17), (-19.68, 22.32), (-1.67, 1.86))


class TrajectoryNormalizer(nn.Module):
    """x_norm = 2 (x - low) / (high - low) - 1, per pose dimension.

    Args:
        source: "navsim" (the paper's constants), "explicit" (the ranges below) or "datamodule"
            (filled from `datamodule.stats` by :meth:`fit_stats` before training; until then the
            normaliser refuses to run).
        x_range, y_range, heading_range: (low, high) for "explicit".
        min_span: datamodule ranges narrower than this (metres / radians; e.g. a split of
            straight drives has y in [0, 0]) are widened symmetrically to it.
    """

    low: Tensor  # (3,) buffers
    high: Tensor
    ready: Tensor  # () bool

    def __init__(
        self,
        source: NormalizationSource = "navsim",
        x_range: Sequence[float] | None = None,
        y_range: Sequence[float] | None = None,
        heading_range: Sequence[float] | None = None,
        min_span: float = 1.0,
    ) -> None:
        super().__init__()
        self.min_span = float(min_span)
        if source not in ("navsim", "explicit", "datamodule"):
            raise ValueError(f"unknown normalization source {source!r}; choose 'navsim', 'explicit' or 'datamodule'")
        self.source = source
        if source == "navsim":
            ranges: tuple[tuple[float, ...], ...] = NAVSIM_RANGES
        elif source == "explicit":
            if x_range is None or y_range is None or heading_range is None:
                raise ValueError("normalization source 'explicit' needs x_range, y_range and heading_range")
            ranges = (tuple(x_range), tuple(y_range), tuple(heading_range))
        else:
            ranges = ((-1.0, 1.0),) * 3  # placeholder until fit_stats
        low = torch.tensor([r[0] for r in ranges], dtype=torch.float32)
        high = torch.tensor([r[1] for r in ranges], dtype=torch.float32)
        self._check(low, high)
        self.register_buffer("low", low)
        self.register_buffer("high", high)
        # saved with the checkpoint, so a reloaded "datamodule" planner needs no datamodule
        self.register_buffer("ready", torch.tensor(source != "datamodule"))

    @staticmethod
    def _check(low: Tensor, high: Tensor) -> None:
        if not bool((high > low).all()):
            raise ValueError(
                f"normalization ranges need high > low per dimension, got low={low.tolist()} high={high.tolist()}"
            )

    def set_ranges(self, low: Sequence[float] | Tensor, high: Sequence[float] | Tensor) -> None:
        """Overwrite the (3,) low / high buffers in place."""
        low = torch.as_tensor(low, dtype=torch.float32).to(self.low.device)
        high = torch.as_tensor(high, dtype=torch.float32).to(self.high.device)
        self._check(low, high)
        self.low.copy_(low)
        self.high.copy_(high)
        self.ready.fill_(True)

    def fit_stats(self, stats: Any) -> None:
        """Take the train split's ranges (source "datamodule" only; other sources ignore it).

        Accepts a mapping or object with `x`, `y`, `heading` (low, high) pairs, or with `low` /
        `high` (or `min` / `max`) sequences of 3.
        """
        if self.source != "datamodule":
            return
        low, high = (torch.tensor(v, dtype=torch.float64) for v in _parse_stats(stats))
        pad = (self.min_span - (high - low)).clamp(min=0) / 2
        self.set_ranges((low - pad).float(), (high + pad).float())

    def _require_ready(self) -> None:
        if not bool(self.ready):
            raise RuntimeError(
                "TrajectoryNormalizer(source='datamodule') has no ranges yet: fit with a datamodule that "
                "exposes `stats`, or load a checkpoint trained that way (e.g. feax test --ckpt_path ...)"
            )

    def normalize(self, x: Tensor) -> Tensor:
        """(..., 3) metres / radians -> normalised."""
        self._require_ready()
        low, high = self.low.to(x.dtype), self.high.to(x.dtype)
        return 2 * (x - low) / (high - low) - 1

    def denormalize(self, x: Tensor) -> Tensor:
        """(..., 3) normalised -> metres / radians."""
        self._require_ready()
        low, high = self.low.to(x.dtype), self.high.to(x.dtype)
        return (x + 1) / 2 * (high - low) + low

    @property
    def scale(self) -> Tensor:
        """(3,) metres (radians) per normalised unit: d denormalize / d x."""
        return (self.high - self.low) / 2

    def extra_repr(self) -> str:
        return f"source={self.source!r}, low={self.low.tolist()}, high={self.high.tolist()}"


def _get(stats: Any, name: str) -> Any:
    if isinstance(stats, Mapping):
        return stats.get(name)
    return getattr(stats, name, None)


def _parse_stats(stats: Any) -> tuple[list[float], list[float]]:
    if stats is None:
        raise ValueError("normalization source 'datamodule' but the datamodule has no `stats`")
    per_dim = [_get(stats, k) for k in ("x", "y", "heading")]
    if all(v is not None for v in per_dim):
        pairs = [_pair(v, k) for v, k in zip(per_dim, ("x", "y", "heading"))]
        return [p[0] for p in pairs], [p[1] for p in pairs]
    for lo_key, hi_key in (("low", "high"), ("min", "max")):
        lo, hi = _get(stats, lo_key), _get(stats, hi_key)
        if lo is not None and hi is not None:
            lo, hi = (
                [float(v) for v in torch.as_tensor(lo).flatten()],
                [float(v) for v in torch.as_tensor(hi).flatten()],
            )
            if len(lo) == 3 and len(hi) == 3:
                return lo, hi
    raise ValueError(
        f"cannot read trajectory ranges from datamodule stats {stats!r}: expected x / y / heading (min, max) pairs or low / high triples"
    )


def _pair(v: Any, name: str) -> tuple[float, float]:
    if isinstance(v, Mapping):
        lo, hi = v.get("min", v.get("low")), v.get("max", v.get("high"))
    else:
        lo, hi = v
    if lo is None or hi is None:
        raise ValueError(f"datamodule stats entry {name!r} has no min / max: {v!r}")
    return float(lo), float(hi)
