"""Evaluation: per-scene results, the paper's summary tables, run comparison, Lightning callbacks.

- `feax.evaluation.report`: per-scene rows, ``results.csv``, ``summary.json`` / ``summary.md``,
  ``plans.npz``, the comparison table (every figure as defined in `feax.metrics.functional`).
- `feax.evaluation.callbacks`: ``ResultsWriter`` and ``BEVImageLogger`` (configs name them
  ``feax.evaluation.ResultsWriter`` / ``feax.evaluation.BEVImageLogger``).
- `feax.evaluation.loading`: ``load_model`` (configs + checkpoint, as ``feax test`` builds them).
"""

from feax.evaluation.callbacks import BEVImageLogger, ResultsWriter, _caption, _safe, planner_intermediates  # noqa: F401
from feax.evaluation.loading import extras_transform, load_model
from feax.evaluation.report import (
    COLUMNS,
    DEFAULT_SPEED_EDGES,
    FAILURE_CAUSES,
    MAIN_TABLE,
    SUBSCORE_KEYS,
    compare_markdown,
    curvature_stats,
    drivable_violations,
    failure_cause,
    load_summary,
    read_results_csv,
    scene_rows,
    speed_bucket,
    speed_bucket_labels,
    summarise,
    summary_markdown,
    write_plans,
    write_results_csv,
    write_run,
)

__all__ = [
    "BEVImageLogger",
    "COLUMNS",
    "DEFAULT_SPEED_EDGES",
    "FAILURE_CAUSES",
    "MAIN_TABLE",
    "ResultsWriter",
    "SUBSCORE_KEYS",
    "compare_markdown",
    "curvature_stats",
    "drivable_violations",
    "extras_transform",
    "failure_cause",
    "load_model",
    "load_summary",
    "planner_intermediates",
    "read_results_csv",
    "scene_rows",
    "speed_bucket",
    "speed_bucket_labels",
    "summarise",
    "summary_markdown",
    "write_plans",
    "write_results_csv",
    "write_run",
]
