"""Learning curves from a training run's ``metrics.csv`` (Lightning's CSVLogger, the feax default).

The CSVLogger writes one row per logging call with every metric column present and the ones not
logged in that call left empty; validation metrics (``val/pdms``, ...) appear once per
validation run, with the ``epoch`` and ``step`` (optimizer steps) at which it ran. A run resumed
from a checkpoint appends to the same file or starts a new version folder; here a later row for
the same (epoch, step) replaces an earlier one.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Curve", "curves_markdown", "metrics_csv_path", "read_curve"]


@dataclass(frozen=True)
class Curve:
    """One metric over a run.

    Attributes:
        metric: column name, e.g. ``val/pdms``.
        epoch: (E,) int, Lightning's 0-based epoch at which the value was logged.
        step: (E,) int, optimizer steps done when it was logged.
        value: (E,) float64, the logged values (units of the metric; PDMS in [0, 1]).
    """

    metric: str
    epoch: np.ndarray
    step: np.ndarray
    value: np.ndarray


def metrics_csv_path(path: str | os.PathLike) -> Path:
    """``path`` itself if it is a file, else ``path/metrics.csv`` (a run's version folder)."""
    p = Path(path).expanduser()
    return p / "metrics.csv" if p.is_dir() else p


def read_curve(path: str | os.PathLike, metric: str) -> Curve:
    """Read one metric's values from a ``metrics.csv`` (or a version folder holding one).

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is not a metrics CSV (no ``step`` column), has no column
            `metric` (the message lists the ones it has), or holds no value of it.
    """
    p = metrics_csv_path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such metrics file (a run's version folder holds metrics.csv)")
    with open(p, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        columns = reader.fieldnames or []
        if "step" not in columns:
            raise ValueError(f"{p}: not a Lightning metrics.csv (no 'step' column; columns: {', '.join(columns)})")
        if metric not in columns:
            have = ", ".join(c for c in columns if c not in ("epoch", "step")) or "none"
            raise ValueError(f"{p}: no metric {metric!r} (it has: {have})")
        points: dict[tuple[int, int], float] = {}
        for line, row in enumerate(reader, start=2):
            raw = (row.get(metric) or "").strip()
            if not raw:
                continue
            raw_epoch = (row.get("epoch") or "").strip()
            try:
                value = float(raw)
                step = int(float(row["step"]))
                epoch = int(float(raw_epoch)) if raw_epoch else -1
            except ValueError as exc:
                raise ValueError(f"{p}, line {line}: unreadable {metric!r} row ({exc})") from exc
            points[(epoch, step)] = value
    if not points:
        raise ValueError(f"{p}: the column {metric!r} holds no values yet")
    keys = sorted(points, key=lambda k: (k[1], k[0]))
    return Curve(
        metric=metric,
        epoch=np.array([k[0] for k in keys], np.int64),
        step=np.array([k[1] for k in keys], np.int64),
        value=np.array([points[k] for k in keys], np.float64),
    )


def curves_markdown(curves: dict[str, Curve], scale: float = 1.0, digits: int = 2) -> str:
    """A Markdown table: one row per (epoch, step) seen in any curve, one column per curve.

    The epoch column counts from 1 (the validation after the first epoch is epoch 1), the step
    column is optimizer steps; a curve with no value at a row leaves its cell empty.

    Args:
        curves: column name -> curve.
        scale: multiplies every value (100 for percentages).
        digits: decimals printed.
    """
    keys = sorted({(int(e), int(s)) for c in curves.values() for e, s in zip(c.epoch, c.step)}, key=lambda k: k[1])
    lookup = {
        name: {(int(e), int(s)): float(v) for e, s, v in zip(c.epoch, c.step, c.value)} for name, c in curves.items()
    }
    lines = ["| epoch | step | " + " | ".join(curves) + " |", "|---|---|" + "---|" * len(curves)]
    for e, s in keys:
        cells = []
        for name in curves:
            v = lookup[name].get((e, s))
            cells.append("" if v is None or not math.isfinite(v) else f"{scale * v:.{digits}f}")
        lines.append(f"| {e + 1 if e >= 0 else ''} | {s} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
