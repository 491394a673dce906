"""``results.csv``: the per-scene columns of an evaluation and their reader and writer.

One row per scene (:data:`COLUMNS`; `feax.evaluation.report.scene_rows` builds them), written
atomically; the reader turns the cells back into bools, text and floats (NaN for an empty cell)
and fills the optional columns an older file lacks.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Any, Iterable, Mapping

from feax.evaluation.tables import (  # noqa: F401  (the tables are part of the report API)
    MAIN_TABLE,
    compare_markdown,
    feasibility_table,
    summary_markdown,
)
from feax.io import atomic_open

SUBSCORE_KEYS = ("nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms")
COLUMNS = (
    "token",
    *SUBSCORE_KEYS,
    "progress_m",
    "valid",
    "drivable_violation",
    "curvature_violation",
    "curvature_violation_physical",
    "max_abs_curvature",
    "expert_curvature_violation",
    "expert_curvature_violation_physical",
    "t0_speed",
    "speed_bucket",
    "expert_path_m",
    "bucket",
    "failure_cause",
    "scene_type",
)


BOOL_COLUMNS = (
    "valid",
    "drivable_violation",
    "curvature_violation",
    "curvature_violation_physical",
    "expert_curvature_violation",
    "expert_curvature_violation_physical",
)


TEXT_COLUMNS = ("token", "speed_bucket", "bucket", "failure_cause", "scene_type")


# feasibility columns added with the four-number report; an empty cell means "not recorded"
OPTIONAL_COLUMNS = (
    "curvature_violation_physical",
    "expert_curvature_violation",
    "expert_curvature_violation_physical",
    "expert_path_m",
    "bucket",
    "scene_type",
)


def write_results_csv(path: str | os.PathLike, rows: Iterable[Mapping[str, Any]]) -> Path:
    """Write result rows (keys :data:`COLUMNS`; extra keys are appended as columns)."""
    rows = list(rows)
    extra = sorted({k for r in rows for k in r} - set(COLUMNS))
    cols = list(COLUMNS) + extra
    p = Path(path)
    with atomic_open(p, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({c: _cell(r.get(c, "")) for c in cols})
    return p


def _cell(v: Any) -> Any:
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return v


def read_results_csv(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Read a results CSV back into rows with typed values (floats, bools, strings)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"results file not found: {p}")
    with open(p, newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in ("token", "pdms", "nc", "dac", "valid") if c not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"{p}: not a feax results CSV (missing columns {missing})")
        rows = []
        for line, raw in enumerate(reader, start=2):
            row: dict[str, Any] = {}
            for k, v in raw.items():
                if v == "" and k in OPTIONAL_COLUMNS:
                    continue  # a column this run did not fill (e.g. rows written before it existed)
                try:
                    if k in TEXT_COLUMNS:
                        row[k] = v
                    elif k in BOOL_COLUMNS:
                        row[k] = bool(int(v))
                    else:
                        row[k] = float(v) if v != "" else float("nan")
                except ValueError as exc:
                    raise ValueError(f"{p}, line {line}, column {k!r}: cannot read {v!r}") from exc
            rows.append(row)
    return rows
