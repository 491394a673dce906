"""Evaluation results: per-scene rows, the paper's summary tables, run comparison, Lightning callbacks.

What a run writes (``ResultsWriter``, or :func:`write_run` from Python):

- ``results.csv``: one row per scene (:data:`COLUMNS`): subscores and PDMS from the NAVSIM v1
  scorer, the plan's drivable-area and curvature violation flags (exact polygon test of the 8
  planned footprints; the shared curvature estimator with its defaults), the t0 speed and its
  bucket, and the failure cause of a score-zero scene.
- ``summary.json`` / ``summary.md``: the main table (NC, DAC, TTC, C, EP, PDMS), violation
  rates, violation counts by t0 speed bucket and the failure-cause distribution of score-zero
  scenes (paper Tables 1-3), every number recomputable from ``results.csv``.
- ``plans.npz``: the plans as a proposals file (``tokens`` (S,), ``trajectories`` (S, 1, 8, 3)),
  which ``feax score``, ``feax feasibility`` and ``feax render`` read.
- ``figures/``: BEV renders of the worst scenes and the plots (:mod:`feax.viz`).

Aggregation follows NAVSIM v1 (`shared/specs/pdms.md` section 11): means over the scenes that
scored (``valid``); failed scenes are counted and reported, never averaged in as 0.
"""
from __future__ import annotations

import csv
import heapq
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import lightning.pytorch as pl
import numpy as np
import torch
from torch import Tensor

from feax.geometry.curvature import curvature_profile
from feax.types import SceneBatch

SUBSCORE_KEYS = ("nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms")
MAIN_TABLE = (("NC", "nc"), ("DAC", "dac"), ("TTC", "ttc"), ("C", "comfort"), ("EP", "ep"), ("PDMS", "pdms"))
COLUMNS = (
    "token",
    *SUBSCORE_KEYS,
    "progress_m",
    "valid",
    "drivable_violation",
    "curvature_violation",
    "max_abs_curvature",
    "t0_speed",
    "speed_bucket",
    "failure_cause",
)
DEFAULT_SPEED_EDGES = (2.0,)  # m/s: the paper's 0-2 and >= 2 m/s buckets
FAILURE_CAUSES = ("drivable_area", "collision", "both", "other")


# --------------------------------------------------------------------------------------------
# Per-scene quantities
# --------------------------------------------------------------------------------------------
def speed_bucket_labels(edges: Sequence[float] = DEFAULT_SPEED_EDGES) -> list[str]:
    """Labels of the buckets [0, e0), [e0, e1), ..., [e_last, inf), e.g. ['0-2 m/s', '>=2 m/s']."""
    edges = [float(e) for e in edges]
    if any(b <= a for a, b in zip(edges, edges[1:])) or any(e <= 0 for e in edges):
        raise ValueError(f"speed bucket edges must be positive and increasing, got {edges}")
    lows = [0.0] + edges
    labels = [f"{_num(lo)}-{_num(hi)} m/s" for lo, hi in zip(lows, edges)]
    return labels + [f">={_num(edges[-1])} m/s" if edges else "all"]


def speed_bucket(speed: float, edges: Sequence[float] = DEFAULT_SPEED_EDGES) -> str:
    """Label of the bucket holding `speed` (m/s); a speed on an edge belongs to the upper bucket."""
    labels = speed_bucket_labels(edges)
    return labels[int(np.searchsorted(np.asarray(edges, np.float64), speed, side="right"))]


def failure_cause(nc: float, dac: float, pdms: float) -> str:
    """Why a scene scored zero: 'drivable_area' (DAC 0), 'collision' (NC 0), 'both', 'other'.

    '' for a scene with PDMS > 0 (or NaN). 'other' is a zero PDMS with NC > 0 and DAC = 1 (all
    weighted terms 0). NC 0.5 (a static object) never zeroes the score by itself.
    """
    if not (pdms == 0.0):
        return ""
    da, col = dac == 0.0, nc == 0.0
    return "both" if da and col else "drivable_area" if da else "collision" if col else "other"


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
    from feax.metrics.violations import drivable_violation

    return drivable_violation(trajectories.to(batch.polygons.device), batch)


def curvature_stats(trajectories: Tensor) -> tuple[Tensor, Tensor]:
    """Curvature violation and max |kappa| of plans, with the shared estimator's defaults.

    Args:
        trajectories: (B, H, 3) poses at 0.5 s steps, metres.

    Returns:
        (B,) bool violation, (B,) max |kappa| in 1/m.
    """
    prof = curvature_profile(trajectories[..., :2].float())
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
        raise ValueError(f"scene_rows: trajectories must be (B={len(batch)}, H, 3) or (B, G, H, 3), got {tuple(trajectories.shape)}")
    traj = traj.detach()
    if scores is None:
        if scorer is None:
            from feax.scoring.pdm import PDMScorer

            scorer = PDMScorer(nan_policy="fail")
        scores = scorer.score(batch, traj[:, None])
    table = _score_table(scores, len(batch))
    finite = torch.isfinite(traj).flatten(1).all(-1).cpu()
    safe = torch.where(finite[:, None, None].to(traj.device), traj, torch.zeros_like(traj))
    drv = drivable_violations(batch, safe).cpu()
    curv, kmax = curvature_stats(safe)
    curv, kmax = curv.cpu(), kmax.cpu()
    speed = batch.ego_velocity.detach().float().norm(dim=-1).cpu()
    rows = []
    for b, token in enumerate(batch.tokens):
        failed = bool(table["failed"][b]) or not bool(finite[b])
        row: dict[str, Any] = {"token": token}
        for k in (*SUBSCORE_KEYS, "progress_m"):
            row[k] = float("nan") if failed else float(table[k][b])
        row["valid"] = not failed
        row["drivable_violation"] = bool(drv[b]) if not failed else False
        row["curvature_violation"] = bool(curv[b]) if not failed else False
        row["max_abs_curvature"] = float(kmax[b]) if not failed else float("nan")
        row["t0_speed"] = float(speed[b])
        row["speed_bucket"] = speed_bucket(float(speed[b]), speed_edges)
        row["failure_cause"] = "" if failed else failure_cause(row["nc"], row["dac"], row["pdms"])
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
# CSV
# --------------------------------------------------------------------------------------------
def write_results_csv(path: str | os.PathLike, rows: Iterable[Mapping[str, Any]]) -> Path:
    """Write result rows (keys :data:`COLUMNS`; extra keys are appended as columns)."""
    rows = list(rows)
    extra = sorted({k for r in rows for k in r} - set(COLUMNS))
    cols = list(COLUMNS) + extra
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(p.suffix + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({c: _cell(r.get(c, "")) for c in cols})
    os.replace(tmp, p)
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
                try:
                    if k in ("token", "speed_bucket", "failure_cause"):
                        row[k] = v
                    elif k in ("valid", "drivable_violation", "curvature_violation"):
                        row[k] = bool(int(v))
                    else:
                        row[k] = float(v) if v != "" else float("nan")
                except ValueError as exc:
                    raise ValueError(f"{p}, line {line}, column {k!r}: cannot read {v!r}") from exc
            rows.append(row)
    return rows


# --------------------------------------------------------------------------------------------
# Summary
# --------------------------------------------------------------------------------------------
def summarise(rows: Sequence[Mapping[str, Any]], speed_edges: Sequence[float] = DEFAULT_SPEED_EDGES, name: str = "") -> dict[str, Any]:
    """The run's summary from its per-scene rows (every number recomputable from the CSV).

    Scores are fractions in [0, 1] (the Markdown shows percentages). Rates and bucket counts are
    over valid scenes. Failure-cause percentages are of the score-zero scenes and, as in the
    paper's Table 1, 'drivable_area' and 'collision' include 'both' (so they may sum past 100).

    Returns:
        {"name", "num_scenes", "num_valid", "num_failed", "scores": {nc, dac, ddc, ttc, ep,
        comfort, pdms}, "violations": {dac_zero_rate (the paper's DA violation rate, 100 - DAC),
        dac_zero_count, drivable_area_rate (plan footprint off the drivable area), curvature_rate,
        drivable_area_count, curvature_count}, "speed_buckets": [{bucket, scenes, curvature_violations,
        drivable_violations}], "failure_causes": {"score_zero": n, <cause>: {count, percent}}}.
    """
    valid = [r for r in rows if r.get("valid", True)]
    n = len(valid)

    def mean(key: str) -> float:
        vals = [float(r[key]) for r in valid if not math.isnan(float(r[key]))]
        return float(np.mean(vals)) if vals else float("nan")

    scores = {k: mean(k) for k in SUBSCORE_KEYS}
    n_drv = sum(bool(r["drivable_violation"]) for r in valid)
    n_dac0 = sum(float(r["dac"]) == 0.0 for r in valid)
    n_curv = sum(bool(r["curvature_violation"]) for r in valid)
    labels = speed_bucket_labels(speed_edges)
    buckets = []
    for lab in labels:
        inb = [r for r in valid if speed_bucket(float(r["t0_speed"]), speed_edges) == lab]
        buckets.append({
            "bucket": lab,
            "scenes": len(inb),
            "curvature_violations": sum(bool(r["curvature_violation"]) for r in inb),
            "drivable_violations": sum(bool(r["drivable_violation"]) for r in inb),
        })
    zero = [r for r in valid if float(r["pdms"]) == 0.0]
    causes = [failure_cause(float(r["nc"]), float(r["dac"]), float(r["pdms"])) for r in zero]
    counts = {
        "drivable_area": sum(c in ("drivable_area", "both") for c in causes),
        "collision": sum(c in ("collision", "both") for c in causes),
        "both": sum(c == "both" for c in causes),
        "other": sum(c == "other" for c in causes),
    }
    failure = {"score_zero": len(zero)}
    for k, c in counts.items():
        failure[k] = {"count": c, "percent": 100.0 * c / len(zero) if zero else float("nan")}
    return {
        "name": name,
        "num_scenes": len(rows),
        "num_valid": n,
        "num_failed": len(rows) - n,
        "scores": scores,
        "violations": {
            "dac_zero_rate": n_dac0 / n if n else float("nan"),
            "dac_zero_count": n_dac0,
            "drivable_area_rate": n_drv / n if n else float("nan"),
            "curvature_rate": n_curv / n if n else float("nan"),
            "drivable_area_count": n_drv,
            "curvature_count": n_curv,
        },
        "speed_buckets": buckets,
        "failure_causes": failure,
    }


def _pct(v: float, digits: int = 2) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100.0 * v:.{digits}f}"


def summary_markdown(summary: Mapping[str, Any]) -> str:
    """The summary as Markdown: main table, violations, speed buckets, failure causes."""
    s, v = summary["scores"], summary["violations"]
    title = f"# Evaluation: {summary['name']}" if summary.get("name") else "# Evaluation"
    lines = [
        title,
        "",
        f"{summary['num_scenes']} scenes, {summary['num_valid']} scored"
        + (f", **{summary['num_failed']} failed** (excluded from the means)" if summary["num_failed"] else "")
        + ". Scores and rates in %.",
        "",
        "| " + " | ".join(h for h, _ in MAIN_TABLE) + " | DA viol. | curv. viol. |",
        "|" + "---|" * (len(MAIN_TABLE) + 2),
        "| " + " | ".join(_pct(s[k]) for _, k in MAIN_TABLE) + f" | {_pct(v['drivable_area_rate'])} | {_pct(v['curvature_rate'])} |",
        "",
        f"DA viol.: {v['drivable_area_count']} scene(s) whose plan puts a footprint corner off the drivable area at some "
        f"planned pose (exact polygon test). Curv. viol.: {v['curvature_count']} scene(s) with |kappa| above the adaptive "
        f"bound at some plan point. DAC 0 after simulation: {v['dac_zero_count']} scene(s) (the paper's DA column equals "
        "100 - DAC).",
        "",
        "## Violations by t0 speed",
        "",
        "| t0 speed | scenes | curvature violations | drivable-area violations |",
        "|---|---|---|---|",
    ]
    for b in summary["speed_buckets"]:
        lines.append(f"| {b['bucket']} | {b['scenes']} | {b['curvature_violations']} | {b['drivable_violations']} |")
    f = summary["failure_causes"]
    lines += [
        "",
        "## Failure causes of score-zero scenes",
        "",
        f"{f['score_zero']} scenes scored PDMS 0. Percentages of those; drivable area and collision include 'both'.",
        "",
        "| cause | scenes | % |",
        "|---|---|---|",
        f"| drivable-area non-compliance (DAC 0) | {f['drivable_area']['count']} | {_pct1(f['drivable_area']['percent'])} |",
        f"| at-fault collision (NC 0) | {f['collision']['count']} | {_pct1(f['collision']['percent'])} |",
        f"| both | {f['both']['count']} | {_pct1(f['both']['percent'])} |",
        f"| other (NC, DAC > 0) | {f['other']['count']} | {_pct1(f['other']['percent'])} |",
        "",
    ]
    return "\n".join(lines)


def _pct1(p: float) -> str:
    return "n/a" if math.isnan(p) else f"{p:.2f}"


def compare_markdown(summaries: Sequence[Mapping[str, Any]], names: Sequence[str] | None = None) -> str:
    """Several runs side by side (the ablation table): one row per run.

    Columns: NC, DAC, TTC, C, EP, PDMS, DA viol. (plan off the drivable area), curv. viol. (all
    %), curvature violations per speed bucket (counts), scored scenes.
    """
    if not summaries:
        raise ValueError("compare: no runs")
    names = list(names) if names is not None else [s.get("name") or f"run {i}" for i, s in enumerate(summaries)]
    if len(names) != len(summaries):
        raise ValueError(f"compare: {len(names)} names for {len(summaries)} runs")
    buckets = [b["bucket"] for b in summaries[0]["speed_buckets"]]
    head = ["run", *(h for h, _ in MAIN_TABLE), "DA viol.", "curv. viol.", *(f"curv. {b}" for b in buckets), "scenes"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, s in zip(names, summaries):
        by = {b["bucket"]: b["curvature_violations"] for b in s["speed_buckets"]}
        viol = s["violations"]
        cells = [name, *(_pct(s["scores"][k]) for _, k in MAIN_TABLE), _pct(viol["drivable_area_rate"]), _pct(viol["curvature_rate"])]
        cells += [str(by.get(b, "n/a")) for b in buckets]
        cells.append(f"{s['num_valid']}" + (f" ({s['num_failed']} failed)" if s.get("num_failed") else ""))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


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
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp.npz")
    np.savez_compressed(tmp, tokens=np.asarray(list(tokens), dtype=np.str_), trajectories=plans)
    os.replace(tmp, p)
    return p


def write_run(
    out_dir: str | os.PathLike,
    rows: Sequence[Mapping[str, Any]],
    *,
    plans: np.ndarray | None = None,
    name: str = "",
    speed_edges: Sequence[float] = DEFAULT_SPEED_EDGES,
    plots: bool = True,
) -> dict[str, Any]:
    """Write results.csv, summary.json, summary.md (and plans.npz, figures/*.png) into `out_dir`.

    Args:
        rows: per-scene rows (:func:`scene_rows`).
        plans: optional (S, H, 3) plans in row order (for plans.npz and the curvature plot).
        name: run name shown in the summary.
        plots: draw the curvature-vs-speed, speed-bucket and subscore plots.

    Returns:
        the summary dict.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_results_csv(out / "results.csv", rows)
    summary = summarise(rows, speed_edges, name=name)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=True) + "\n")
    (out / "summary.md").write_text(summary_markdown(summary))
    if plans is not None:
        write_plans(out / "plans.npz", [r["token"] for r in rows], plans)
    if plots:
        from feax import viz

        fig = out / "figures"
        label = name or "run"
        viz.save_png(fig / "subscores.png", viz.plot_subscores({label: summary["scores"]}))
        viz.save_png(fig / "speed_buckets.png", viz.plot_speed_buckets({label: {b["bucket"]: b["curvature_violations"] for b in summary["speed_buckets"]}}))
        if plans is not None and len(plans):
            prof = curvature_profile(torch.as_tensor(np.asarray(plans, np.float32)[..., :2]))
            ok = np.array([bool(r.get("valid", True)) for r in rows])
            v, k = prof.speed[:, 1:-1].numpy()[ok], prof.kappa[:, 1:-1].numpy()[ok]
            viz.save_png(fig / "curvature_vs_speed.png", viz.plot_curvature_vs_speed(v.ravel(), k.ravel()))
    return summary


# --------------------------------------------------------------------------------------------
# Planner intermediates (for pictures): the plan before / after guidance and the x0 estimates
# --------------------------------------------------------------------------------------------
def planner_intermediates(planner: Any, batch: SceneBatch, seed: int = 0, guidance: bool = True) -> dict[str, Tensor]:
    """Re-run a planner deterministically with its per-token evaluation noise and record its steps.

    Uses only the planner's public API (`initial_noise`, `rollout`, `sample`, `normalizer`).

    Returns:
        {"plan": (B, H, 3), "plan_before_guidance": (B, H, 3), "x0_steps": (B, S, H, 3)}, metres.
    """
    noise = planner.initial_noise(batch, 1, seed)
    with torch.no_grad():
        roll = planner.rollout(batch, 1, eta=0.0, noise=noise, guidance=guidance)
        unguided = planner.sample(batch, 1, noise=noise, eta=0.0, guidance=False)
    x0 = planner.normalizer.denormalize(roll.x0_preds[:, 0].clamp(-1, 1))
    return {"plan": roll.trajectories[:, 0], "plan_before_guidance": unguided[:, 0], "x0_steps": x0}


def load_model(configs: Sequence[str], ckpt: str | None = None, overrides: Sequence[str] = ()) -> tuple[pl.LightningModule, Any]:
    """Build a model and its datamodule from LightningCLI configs, and load checkpoint weights.

    Args:
        configs: YAML config files, applied in order (as ``--config`` repeated).
        ckpt: checkpoint whose ``state_dict`` is loaded (strict), or None for fresh weights.
        overrides: further CLI arguments, e.g. ``["--data.init_args.max_scenes=64"]``.

    Returns:
        (model in eval mode on CPU, datamodule or None).
    """
    if not configs:
        raise ValueError("building the model needs its config: give --config (e.g. configs/il.yaml)")
    for c in configs:
        if not Path(c).is_file():
            raise FileNotFoundError(f"config file not found: {c}")
    if ckpt is not None and not Path(ckpt).is_file():
        raise FileNotFoundError(f"checkpoint not found: {ckpt}")
    from feax.lightning_cli import FeaxCLI

    import sys

    args = [a for c in configs for a in ("--config", str(c))] + list(overrides)
    saved = sys.argv
    sys.argv = [saved[0] if saved else "feax"]  # args is the truth (LightningCLI warns otherwise)
    try:
        cli = FeaxCLI(args=args, run=False, save_config_callback=None)
    finally:
        sys.argv = saved
    model = cli.model
    if ckpt is not None:
        state = torch.load(ckpt, map_location="cpu", weights_only=False)
        if "state_dict" not in state:
            raise ValueError(f"{ckpt}: not a Lightning checkpoint (no 'state_dict')")
        model.load_state_dict(state["state_dict"])
    return model.eval(), getattr(cli, "datamodule", None)


def extras_transform(datamodule: Any) -> Any:
    """The datamodule's per-scene observation transform (BEV raster, cached features), or None."""
    if datamodule is None:
        return None
    bev, features = getattr(datamodule, "bev", None), getattr(datamodule, "features_dir", None)
    if bev is None and not features:
        return None
    from feax.data.datamodule import _Extras  # the exact transform its loaders apply

    return _Extras(bev, features)


# --------------------------------------------------------------------------------------------
# Lightning callbacks
# --------------------------------------------------------------------------------------------


def _extract(outputs: Any) -> tuple[Tensor | None, Any]:
    """(trajectories, scores) from a test/validation step's return value."""
    if outputs is None:
        return None, None
    if isinstance(outputs, Tensor):
        return outputs, None
    if isinstance(outputs, Mapping):
        traj = next((outputs[k] for k in ("trajectories", "plan", "plans") if k in outputs), None)
        return traj, outputs.get("scores")
    return None, None


def _plans_of(pl_module: pl.LightningModule, batch: SceneBatch, outputs: Any) -> tuple[Tensor, Any]:
    traj, scores = _extract(outputs)
    if traj is None:
        if not hasattr(pl_module, "plan"):
            raise RuntimeError(
                f"{type(pl_module).__name__}.test_step returned no trajectories and the module has no plan(batch) method; "
                "return {'trajectories': (B, G, H, 3)} (optionally with 'scores') from test_step"
            )
        with torch.no_grad():
            traj = pl_module.plan(batch)
    return traj, scores


@dataclass(order=True)
class _Candidate:
    key: tuple[float, int]  # (-pdms, -row): larger is worse; ties keep the earlier row
    batch: SceneBatch = field(compare=False)
    plan: Tensor = field(compare=False)
    info: dict = field(compare=False)


class ResultsWriter(pl.Callback):
    """Writes a test run's per-scene results, summary, plans and pictures (rank 0, after test).

    Add it to ``trainer.callbacks`` (``class_path: feax.evaluation.ResultsWriter``). Each test
    batch's plans come from the module's ``test_step`` return value: a (B, G, H, 3) tensor, or a
    dict with ``trajectories`` and optionally ``scores`` (a ``PDMResult`` or name -> (B, G)
    tensors; sample 0 is evaluated). Without a return value the callback calls
    ``pl_module.plan(batch)``; without scores it scores the plans itself.

    Args:
        output_dir: where to write (default: ``<trainer.log_dir>/evaluation``, or
            ``<default_root_dir>/evaluation`` without a logger).
        name: run name for the summary (default: the output folder's parent name).
        num_worst: BEV renders of this many lowest-PDMS scenes (0: none).
        render_intermediates: draw the plan before guidance and the x0 estimates per step
            (re-runs the module's planner on the worst scenes, when it has `eval_planner` /
            `planner`).
        speed_edges: t0 speed bucket edges, m/s.
        plots: draw the plots.
    """

    def __init__(
        self,
        output_dir: str | None = None,
        name: str | None = None,
        num_worst: int = 8,
        render_intermediates: bool = True,
        speed_edges: Sequence[float] = DEFAULT_SPEED_EDGES,
        plots: bool = True,
    ) -> None:
        super().__init__()
        if num_worst < 0:
            raise ValueError(f"ResultsWriter.num_worst must be >= 0, got {num_worst}")
        self.output_dir = output_dir
        self.name = name
        self.num_worst = num_worst
        self.render_intermediates = render_intermediates
        self.speed_edges = tuple(float(e) for e in speed_edges)
        speed_bucket_labels(self.speed_edges)  # validates
        self.plots = plots
        self.summary: dict[str, Any] | None = None
        self.written_to: Path | None = None
        self._reset()

    def _reset(self) -> None:
        self._rows: list[dict[str, Any]] = []
        self._plans: list[np.ndarray] = []
        self._worst: list[_Candidate] = []  # min-heap on key: its root is the least bad scene kept
        self._scorer = None

    def resolve_dir(self, trainer: pl.Trainer) -> Path:
        if self.output_dir:
            return Path(self.output_dir)
        base = trainer.log_dir if trainer.loggers else None
        return Path(base or trainer.default_root_dir) / "evaluation"

    def on_test_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._reset()

    def on_test_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any, batch_idx: int, dataloader_idx: int = 0) -> None:
        traj, scores = _plans_of(pl_module, batch, outputs)
        plan = traj[:, 0] if traj.ndim == 4 else traj
        if scores is None and self._scorer is None:
            from feax.scoring.pdm import PDMScorer

            self._scorer = PDMScorer(nan_policy="fail")
        rows = scene_rows(batch, plan, scores, scorer=self._scorer, speed_edges=self.speed_edges)
        first = len(self._rows)
        self._rows.extend(rows)
        self._plans.append(plan.detach().float().cpu().numpy())
        if self.num_worst:
            for b, r in enumerate(rows):
                pd = r["pdms"] if r["valid"] else -1.0
                # keep the num_worst lowest PDMS (failed first); among ties the earliest scenes
                cand = _Candidate((-pd, -(first + b)), None, None, {})  # type: ignore[arg-type]
                if len(self._worst) < self.num_worst or cand.key > self._worst[0].key:
                    cand.batch = batch.select([b]).to(device="cpu")
                    cand.plan = plan[b].detach().float().cpu()
                    cand.info = r
                    if len(self._worst) < self.num_worst:
                        heapq.heappush(self._worst, cand)
                    else:
                        heapq.heapreplace(self._worst, cand)

    def _gather(self, trainer: pl.Trainer) -> tuple[list[dict], list[np.ndarray], list[_Candidate]]:
        rows, plans, worst = self._rows, self._plans, self._worst
        if trainer.world_size > 1 and torch.distributed.is_available() and torch.distributed.is_initialized():
            gathered: list[Any] = [None] * trainer.world_size
            torch.distributed.all_gather_object(gathered, (rows, plans, worst))
            rows = [r for g in gathered for r in g[0]]
            plans = [p for g in gathered for p in g[1]]
            worst = [c for g in gathered for c in g[2]]
        return rows, plans, worst

    def on_test_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        rows, plans, worst = self._gather(trainer)
        if trainer.global_rank != 0 or not rows:
            return
        # DDP samplers may pad with repeated scenes: keep each token once
        seen: set[str] = set()
        keep = []
        for i, r in enumerate(rows):
            if r["token"] not in seen:
                seen.add(r["token"])
                keep.append(i)
        all_plans = np.concatenate(plans)[keep]
        rows = [rows[i] for i in keep]
        out = self.resolve_dir(trainer)
        name = self.name or _run_name(trainer, out)
        self.summary = write_run(out, rows, plans=all_plans, name=name, speed_edges=self.speed_edges, plots=self.plots)
        self.written_to = out
        if worst:
            unique = {c.info["token"]: c for c in worst}.values()
            ranked = sorted(unique, key=lambda c: (c.info["pdms"] if c.info["valid"] else -1.0, c.info["token"]))
            self._render_worst(out / "figures" / "worst", pl_module, ranked[: self.num_worst])
        print(f"feax: wrote evaluation of {len(rows)} scenes to {out}")
        print(summary_markdown(self.summary).split("\n## ")[0])

    def _render_worst(self, folder: Path, pl_module: pl.LightningModule, cands: list[_Candidate]) -> None:
        from feax import viz

        planner = getattr(pl_module, "eval_planner", None) or getattr(pl_module, "planner", None)
        seed = int(getattr(pl_module, "eval_seed", 0))
        guidance = bool(getattr(pl_module, "eval_guidance", True))
        images = []
        for rank, c in enumerate(cands):
            extra: dict[str, Any] = {}
            if self.render_intermediates and planner is not None and hasattr(planner, "rollout"):
                try:
                    inter = planner_intermediates(planner, c.batch.to(device=pl_module.device), seed, guidance)
                    extra = {"plan_before_guidance": inter["plan_before_guidance"][0], "x0_steps": inter["x0_steps"][0]}
                except Exception as exc:  # pictures must never fail a finished evaluation
                    print(f"feax: could not record planner intermediates for {c.info['token']}: {exc}")
            img = viz.render_scene(c.batch, c.plan, info=_caption(c.info), **extra)
            viz.save_png(folder / f"{rank:02d}_{_safe(c.info['token'])}.png", img)
            images.append(img)
        if images:
            viz.save_png(folder.parent / "worst_scenes.png", viz.tile(images, 4))


def _run_name(trainer: pl.Trainer, out: Path) -> str:
    """'<logger name>/version_<v>' under a logger, else the output folder's parent name."""
    logger = trainer.logger
    if logger is not None and getattr(logger, "name", None):
        v = getattr(logger, "version", None)
        return f"{logger.name}/version_{v}" if isinstance(v, int) else f"{logger.name}/{v}" if v else str(logger.name)
    return out.parent.name


def _caption(row: Mapping[str, Any]) -> dict[str, Any]:
    if not row.get("valid", True):
        return {"scoring": "failed"}
    return {"PDMS": row["pdms"], "NC": row["nc"], "DAC": row["dac"], "TTC": row["ttc"], "EP": row["ep"], "C": row["comfort"]}


def _safe(token: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in token)[:80]


class BEVImageLogger(pl.Callback):
    """Logs BEV pictures of a few validation scenes with their plans to the active logger(s).

    On the first validation batch of each validation run (rank 0), the first `num_scenes` scenes
    are drawn with the plan the step returned (a (B, G, H, 3) tensor or a dict with
    ``trajectories``), or with ``pl_module.plan(batch)`` when it returned nothing. TensorBoard
    gets ``add_image``, loggers with ``log_image`` (wandb) get that, and any other logger (CSV)
    gets PNG files under ``<log_dir>/images/``.

    Args:
        num_scenes: scenes per picture (tiled).
        every_n_validations: log on every n-th validation run.
        tag: image name.
    """

    def __init__(self, num_scenes: int = 4, every_n_validations: int = 1, tag: str = "val/bev") -> None:
        super().__init__()
        if num_scenes < 1 or every_n_validations < 1:
            raise ValueError("BEVImageLogger: num_scenes and every_n_validations must be >= 1")
        self.num_scenes = num_scenes
        self.every_n = every_n_validations
        self.tag = tag
        self._runs = 0
        self.last_image: np.ndarray | None = None
        self.last_files: list[Path] = []

    def on_validation_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._runs += 1

    def on_validation_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any, batch_idx: int, dataloader_idx: int = 0) -> None:
        if batch_idx != 0 or trainer.sanity_checking or trainer.global_rank != 0 or (self._runs - 1) % self.every_n:
            return
        from feax import viz

        n = min(self.num_scenes, len(batch))
        sub = batch.select(list(range(n)))
        traj, _ = _extract(outputs)
        if traj is None:
            if not hasattr(pl_module, "plan"):
                return
            with torch.no_grad():
                traj = pl_module.plan(sub)
        plan = (traj[:, 0] if traj.ndim == 4 else traj)[:n].detach().float().cpu()
        img = viz.tile([viz.render_scene(sub, plan[i], index=i, view=viz.BEVView(pixels_per_metre=4.0)) for i in range(n)], columns=n)
        self.last_image = img
        step = trainer.global_step
        for logger in trainer.loggers:
            self._log(logger, img, step)

    def _log(self, logger: Any, img: np.ndarray, step: int) -> None:
        from feax import viz

        rgb = viz.to_rgb(img)
        exp = getattr(logger, "experiment", None)
        if hasattr(logger, "log_image"):
            logger.log_image(key=self.tag, images=[rgb], step=step)
        elif exp is not None and hasattr(exp, "add_image"):
            exp.add_image(self.tag, rgb, step, dataformats="HWC")
        else:
            root = getattr(logger, "log_dir", None) or getattr(logger, "save_dir", None) or "."
            p = viz.save_png(Path(root) / "images" / f"{_safe(self.tag)}_step{step:07d}.png", img)
            self.last_files.append(p)


def _num(v: float) -> str:
    return f"{v:g}"
