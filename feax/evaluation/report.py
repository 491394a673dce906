"""Evaluation reports: per-scene rows, results.csv, the paper's summary tables, run comparison.

What a run writes (``ResultsWriter``, or :func:`write_run` from Python):

- ``results.csv``: one row per scene (:data:`COLUMNS`): subscores and PDMS from the NAVSIM v1
  scorer, the plan's drivable-area flag (exact polygon test of the 8 planned footprints), its
  faithful and physical curvature flags and the expert's (the shared float64 estimator; see
  `feax.metrics.functional`), the t0 speed and its bucket, the expert's path length and the
  feasibility bucket (standstill / 0-2 m/s / >= 2 m/s), the failure cause of a score-zero
  scene and the scene type (from the generator's ``log_name``; "unknown" without one).
- ``summary.json`` / ``summary.md``: the evaluation protocol, the main table (NC, DAC, TTC, C,
  EP, PDMS), violation rates, the four feasibility numbers per bucket (faithful, physical,
  expert, drivable area), the failure-cause distribution of score-zero scenes (paper Tables
  1-3) and, per scene type, the score-zero scenes by cause (`feax.evaluation.scene_types`),
  every number recomputable from ``results.csv``.
- ``plans.npz``: the plans as a proposals file (``tokens`` (S,), ``trajectories`` (S, 1, 8, 3)),
  which ``feax score``, ``feax feasibility`` and ``feax render`` read.
- ``figures/``: BEV renders of the worst scenes and the plots (:mod:`feax.viz`).

Aggregation follows NAVSIM v1 (`shared/specs/pdms.md` section 11): means over the scenes that
scored (``valid``); failed scenes are counted and reported, never averaged in as 0.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from feax import viz
from feax.evaluation.results import (  # noqa: F401  (the CSV API stays importable from here)
    BOOL_COLUMNS,
    COLUMNS,
    OPTIONAL_COLUMNS,
    SUBSCORE_KEYS,
    TEXT_COLUMNS,
    read_results_csv,
    write_results_csv,
)
from feax.evaluation.scene_types import failure_causes_by_scene_type, scene_type
from feax.evaluation.tables import (  # noqa: F401  (the tables are part of the report API)
    MAIN_TABLE,
    compare_markdown,
    feasibility_table,
    summary_markdown,
)
from feax.geometry.curvature import curvature_profile
from feax.io import atomic_open, write_text_atomic
from feax.metrics.functional import (
    FAILURE_CAUSES,
    SPEED_EDGES_MPS,
    bucket_counts,
    curvature_flags,
    drivable_violation,
    failure_cause,
    failure_cause_counts,
    failure_cause_shares,
    feasibility_bucket_index,
    feasibility_bucket_labels,
    path_length,
    rate,
    speed_bucket_index,
    speed_bucket_labels,
    t0_speed,
    valid_plans,
)
from feax.scoring.pdm import PDMScorer
from feax.types import SceneBatch

__all__ = [
    "COLUMNS",
    "DEFAULT_SPEED_EDGES",
    "FAILURE_CAUSES",
    "MAIN_TABLE",
    "SUBSCORE_KEYS",
    "compare_markdown",
    "curvature_stats",
    "drivable_violations",
    "failure_cause",
    "load_summary",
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

DEFAULT_SPEED_EDGES = SPEED_EDGES_MPS  # m/s: the paper's 0-2 and >= 2 m/s buckets


# --------------------------------------------------------------------------------------------
# Per-scene quantities
# --------------------------------------------------------------------------------------------
def speed_bucket(speed: float, edges: Sequence[float] = DEFAULT_SPEED_EDGES) -> str:
    """Label of the bucket holding `speed` (m/s); a speed on an edge belongs to the upper bucket."""
    return speed_bucket_labels(edges)[int(speed_bucket_index(torch.tensor(float(speed)), edges))]


def drivable_violations(batch: SceneBatch, trajectories: Tensor) -> Tensor:
    """Footprint corner off the drivable area at any planned pose (exact polygon test).

    A corner is on the drivable area when it is strictly inside one of the scene's ROADBLOCK,
    INTERSECTION or CARPARK_AREA polygons (NAVSIM's definition).

    Args:
        batch: B scenes.
        trajectories: (B, H, 3) rear-axle poses, metres / radians.

    Returns:
        (B,) bool.
    """
    return drivable_violation(trajectories.to(batch.polygons.device), batch)


def curvature_stats(trajectories: Tensor) -> tuple[Tensor, Tensor]:
    """Faithful curvature violation and max |kappa| of plans, with the shared estimator's
    defaults (float64).

    Args:
        trajectories: (B, H, 3) poses at 0.5 s steps, metres.

    Returns:
        (B,) bool violation, (B,) max |kappa| in 1/m.
    """
    prof = curvature_profile(trajectories[..., :2])
    return prof.violation, prof.max_abs_kappa


def scene_rows(
    batch: SceneBatch,
    trajectories: Tensor,
    scores: Mapping[str, Tensor] | Any | None = None,
    *,
    scorer: Any | None = None,
    speed_edges: Sequence[float] = DEFAULT_SPEED_EDGES,
) -> list[dict[str, Any]]:
    """One result row per scene (keys :data:`COLUMNS`).

    Args:
        batch: B scenes.
        trajectories: (B, H, 3) the evaluated plan per scene (or (B, G, H, 3): sample 0 is
            evaluated), metres / radians.
        scores: the scorer's subscores for these plans: a `feax.scoring.pdm.PDMResult` or a
            mapping name -> (B,) or (B, G) tensor (nc, dac, ddc, ttc, ep, comfort, pdms and
            optionally progress_m, failed). When None, the plans are scored here.
        scorer: the scorer used when `scores` is None (default `PDMScorer(nan_policy="fail")`).
        speed_edges: t0 speed bucket edges, m/s.

    Returns:
        B dicts; subscores are NaN and `valid` False where the scorer failed.
    """
    traj = trajectories[:, 0] if trajectories.ndim == 4 else trajectories
    if traj.ndim != 3 or traj.shape[0] != len(batch) or traj.shape[-1] != 3:
        raise ValueError(
            f"scene_rows: trajectories must be (B={len(batch)}, H, 3) or (B, G, H, 3), got {tuple(trajectories.shape)}"
        )
    traj = traj.detach()
    if scores is None:
        if scorer is None:
            scorer = PDMScorer(nan_policy="fail")
        scores = scorer.score(batch, traj[:, None])
    table = _score_table(scores, len(batch))
    finite = valid_plans(traj).cpu()
    safe = torch.where(finite[:, None, None].to(traj.device), traj, torch.zeros_like(traj))
    drv = drivable_violations(batch, safe).cpu()
    curv, kmax = curvature_stats(safe)
    curv, kmax = curv.cpu(), kmax.cpu()
    _, curv_phys = curvature_flags(safe)
    exp_curv, exp_phys = (f.cpu() for f in curvature_flags(batch.expert_future))
    speed = t0_speed(batch).detach().cpu()
    labels, bucket = speed_bucket_labels(speed_edges), speed_bucket_index(speed, speed_edges)
    expert_path = path_length(batch.expert_future).cpu()
    flabels = feasibility_bucket_labels(speed_edges)
    fbucket = feasibility_bucket_index(expert_path, speed, speed_edges)
    rows = []
    for b, token in enumerate(batch.tokens):
        failed = bool(table["failed"][b]) or not bool(finite[b])
        row: dict[str, Any] = {"token": token}
        for k in (*SUBSCORE_KEYS, "progress_m"):
            row[k] = float("nan") if failed else float(table[k][b])
        row["valid"] = not failed
        row["drivable_violation"] = bool(drv[b]) if not failed else False
        row["curvature_violation"] = bool(curv[b]) if not failed else False
        row["curvature_violation_physical"] = bool(curv_phys[b]) if not failed else False
        row["max_abs_curvature"] = float(kmax[b]) if not failed else float("nan")
        row["expert_curvature_violation"] = bool(exp_curv[b])
        row["expert_curvature_violation_physical"] = bool(exp_phys[b])
        row["t0_speed"] = float(speed[b])
        row["speed_bucket"] = labels[int(bucket[b])]
        row["expert_path_m"] = float(expert_path[b])
        row["bucket"] = flabels[int(fbucket[b])]
        row["failure_cause"] = "" if failed else failure_cause(row["nc"], row["dac"], row["pdms"])
        row["scene_type"] = scene_type(batch.log_names[b])
        rows.append(row)
    return rows


def _score_table(scores: Mapping[str, Tensor] | Any, B: int) -> dict[str, np.ndarray]:
    """name -> (B,) numpy from a PDMResult or a mapping of (B,) / (B, G) tensors (sample 0)."""
    get = (lambda k: scores.get(k)) if isinstance(scores, Mapping) else (lambda k: getattr(scores, k, None))
    out: dict[str, np.ndarray] = {}
    for k in (*SUBSCORE_KEYS, "progress_m", "failed"):
        v = get(k)
        if v is None:
            if k in ("progress_m",):
                out[k] = np.full(B, np.nan)
                continue
            if k == "failed":
                out[k] = np.zeros(B, bool)
                continue
            raise KeyError(f"scores lack {k!r} (need {', '.join(SUBSCORE_KEYS)})")
        a = torch.as_tensor(v).detach().cpu()
        a = a[:, 0] if a.ndim == 2 else a
        if a.shape != (B,):
            raise ValueError(f"scores[{k!r}] must be (B,) or (B, G) with B={B}, got {tuple(torch.as_tensor(v).shape)}")
        out[k] = a.numpy().astype(bool if k == "failed" else np.float64)
    return out


# --------------------------------------------------------------------------------------------
# Summary
# --------------------------------------------------------------------------------------------
def summarise(
    rows: Sequence[Mapping[str, Any]],
    speed_edges: Sequence[float] = DEFAULT_SPEED_EDGES,
    name: str = "",
    protocol: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The run's summary from its per-scene rows (every number recomputable from the CSV).

    Scores are fractions in [0, 1] (the Markdown shows percentages). Rates and bucket counts are
    over valid scenes. Failure-cause percentages are of the score-zero scenes and, as in the
    paper's Table 1, 'drivable_area' and 'collision' include 'both' (so they may sum past 100).
    Every figure is the `feax.metrics.functional` definition the logged test metrics use.

    Buckets are the feasibility buckets (``bucket`` column: standstill, then the t0 speed buckets
    of the moving scenes). Rows of an older CSV without that column fall back to the t0 speed
    buckets, and their physical / expert figures are None.

    Returns:
        {"name", "protocol" (as given, or None), "num_scenes", "num_valid", "num_failed",
        "scores": {nc, dac, ddc, ttc, ep, comfort, pdms}, "violations": {dac_zero_rate (the
        paper's DA violation rate, 100 - DAC), dac_zero_count, drivable_area_rate (plan footprint
        off the drivable area), drivable_area_count, curvature_rate / curvature_count (faithful),
        curvature_physical_rate / _count, expert_curvature_rate / _count,
        expert_curvature_physical_rate / _count}, "speed_buckets": [{bucket, scenes,
        curvature_violations (faithful), physical_curvature_violations,
        expert_curvature_violations, expert_physical_curvature_violations, drivable_violations,
        faithful_rate, physical_rate, expert_rate, expert_physical_rate, drivable_rate}],
        "failure_causes": {"score_zero": n, <cause>: {count, percent}}, "failure_causes_by_scene_type":
        `feax.evaluation.scene_types.failure_causes_by_scene_type` of the rows}.
    """
    valid = [r for r in rows if r.get("valid", True)]
    n = len(valid)
    full = all("bucket" in r and "curvature_violation_physical" in r for r in valid)

    def mean(key: str) -> float:
        vals = [float(r[key]) for r in valid if not math.isnan(float(r[key]))]
        return float(np.mean(vals)) if vals else float("nan")

    def column(key: str, dtype: torch.dtype = torch.float64) -> Tensor:
        return torch.tensor([float(r[key]) for r in valid], dtype=dtype)

    def share(flags: Tensor | None) -> tuple[float | None, int | None]:
        if flags is None:
            return None, None
        return float(rate(flags.sum(), torch.tensor(n))), int(flags.sum())

    scores = {k: mean(k) for k in SUBSCORE_KEYS}
    flags: dict[str, Tensor | None] = {
        "curvature_violations": column("curvature_violation").bool(),
        "physical_curvature_violations": column("curvature_violation_physical").bool() if full else None,
        "expert_curvature_violations": column("expert_curvature_violation").bool() if full else None,
        "expert_physical_curvature_violations": column("expert_curvature_violation_physical").bool() if full else None,
        "drivable_violations": column("drivable_violation").bool(),
    }
    n_dac0 = int((column("dac") == 0.0).sum())
    if full:
        labels = feasibility_bucket_labels(speed_edges)
        known = {lab: i for i, lab in enumerate(labels)}
        unknown = sorted({str(r["bucket"]) for r in valid} - set(known))
        if unknown:
            raise ValueError(
                f"results rows hold bucket(s) {unknown}, not among {labels} (speed_edges {list(speed_edges)})"
            )
        bucket = torch.tensor([known[str(r["bucket"])] for r in valid], dtype=torch.long)
    else:
        labels = speed_bucket_labels(speed_edges)
        bucket = speed_bucket_index(column("t0_speed", torch.float32), speed_edges)
    per_bucket: dict[str, Tensor | None] = {
        "scenes": bucket_counts(bucket, torch.ones(n, dtype=torch.bool), len(labels))
    }
    for k, f in flags.items():
        per_bucket[k] = None if f is None else bucket_counts(bucket, f, len(labels))
    rate_of = {
        "faithful_rate": "curvature_violations",
        "physical_rate": "physical_curvature_violations",
        "expert_rate": "expert_curvature_violations",
        "expert_physical_rate": "expert_physical_curvature_violations",
        "drivable_rate": "drivable_violations",
    }
    buckets = []
    for i, lab in enumerate(labels):
        entry: dict[str, Any] = {"bucket": lab}
        for k, v in per_bucket.items():
            entry[k] = None if v is None else int(v[i])
        for r_key, c_key in rate_of.items():
            c = per_bucket[c_key]
            entry[r_key] = None if c is None else float(rate(c[i], per_bucket["scenes"][i]))  # type: ignore[index]
        buckets.append(entry)
    counts = failure_cause_counts(column("nc"), column("dac"), column("pdms"))
    shares = failure_cause_shares(counts)
    failure: dict[str, Any] = {"score_zero": int(counts["num_zero"])}
    for k in FAILURE_CAUSES:
        failure[k] = {"count": int(counts[k]), "percent": 100.0 * float(shares[k])}
    violations: dict[str, Any] = {
        "dac_zero_rate": float(rate(torch.tensor(n_dac0), torch.tensor(n))),
        "dac_zero_count": n_dac0,
    }
    for key, f in (
        ("drivable_area", flags["drivable_violations"]),
        ("curvature", flags["curvature_violations"]),
        ("curvature_physical", flags["physical_curvature_violations"]),
        ("expert_curvature", flags["expert_curvature_violations"]),
        ("expert_curvature_physical", flags["expert_physical_curvature_violations"]),
    ):
        violations[f"{key}_rate"], violations[f"{key}_count"] = share(f)
    return {
        "name": name,
        "protocol": None if protocol is None else dict(protocol),
        "num_scenes": len(rows),
        "num_valid": n,
        "num_failed": len(rows) - n,
        "scores": scores,
        "violations": violations,
        "speed_buckets": buckets,
        "failure_causes": failure,
        "failure_causes_by_scene_type": failure_causes_by_scene_type(valid),
    }


def load_summary(run: str | os.PathLike) -> dict[str, Any]:
    """A run's summary: RUN/summary.json, a summary JSON file, or recomputed from a results CSV."""
    p = Path(run)
    if p.is_dir():
        if (p / "summary.json").is_file():
            p = p / "summary.json"
        elif (p / "results.csv").is_file():
            p = p / "results.csv"
        else:
            raise FileNotFoundError(f"run folder {p} holds neither summary.json nor results.csv")
    if not p.is_file():
        raise FileNotFoundError(f"run not found: {p}")
    if p.suffix == ".csv":
        return summarise(read_results_csv(p), name=p.parent.name)
    try:
        s = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not valid JSON ({exc})") from exc
    for key in ("scores", "violations", "speed_buckets", "num_valid"):
        if key not in s:
            raise ValueError(f"{p}: not a feax summary (missing key {key!r})")
    if not s.get("name"):
        s["name"] = p.parent.name
    return s


# --------------------------------------------------------------------------------------------
# Writing a run
# --------------------------------------------------------------------------------------------
def write_plans(path: str | os.PathLike, tokens: Sequence[str], plans: np.ndarray) -> Path:
    """Plans as a proposals file: tokens (S,), trajectories (S, 1, H, 3) float32."""
    plans = np.asarray(plans, np.float32)
    if plans.ndim == 3:
        plans = plans[:, None]
    p = Path(path)
    with atomic_open(p, "wb") as fh:
        np.savez_compressed(fh, tokens=np.asarray(list(tokens), dtype=np.str_), trajectories=plans)
    return p


def write_run(
    out_dir: str | os.PathLike,
    rows: Sequence[Mapping[str, Any]],
    *,
    plans: np.ndarray | None = None,
    name: str = "",
    speed_edges: Sequence[float] = DEFAULT_SPEED_EDGES,
    plots: bool = True,
    protocol: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Write results.csv, summary.json, summary.md (and plans.npz, figures/*.png) into `out_dir`.

    Args:
        rows: per-scene rows (:func:`scene_rows`).
        plans: optional (S, H, 3) plans in row order (for plans.npz and the curvature plot).
        name: run name shown in the summary.
        plots: draw the curvature-vs-speed, speed-bucket and subscore plots.
        protocol: the evaluation protocol (`ILModule.evaluation_protocol`), stored in the summary.

    Returns:
        the summary dict.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_results_csv(out / "results.csv", rows)
    summary = summarise(rows, speed_edges, name=name, protocol=protocol)
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2, allow_nan=True) + "\n")
    write_text_atomic(out / "summary.md", summary_markdown(summary))
    if plans is not None:
        write_plans(out / "plans.npz", [r["token"] for r in rows], plans)
    if plots:
        fig = out / "figures"
        label = name or "run"
        viz.save_png(fig / "subscores.png", viz.plot_subscores({label: summary["scores"]}))
        viz.save_png(
            fig / "speed_buckets.png",
            viz.plot_speed_buckets({label: {b["bucket"]: b["curvature_violations"] for b in summary["speed_buckets"]}}),
        )
        if plans is not None and len(plans):
            prof = curvature_profile(torch.as_tensor(np.asarray(plans, np.float64)[..., :2]))
            ok = np.array([bool(r.get("valid", True)) for r in rows])
            v, k = prof.speed[:, 1:-1].numpy()[ok], prof.kappa[:, 1:-1].numpy()[ok]
            viz.save_png(fig / "curvature_vs_speed.png", viz.plot_curvature_vs_speed(v.ravel(), k.ravel()))
    return summary
