"""Failure causes by scene type: which kind of scene the planner fails on, at a glance.

The scene type is what the scene's generator recorded in its ``log_name`` after the last ':'
(the synthetic generator writes ``feax.data.synthetic-v<N>:<type>``: straight, curve, merge,
lane_change, narrow, intersection, t_junction, carpark, highway); scenes without one (converted logs,
hand-built scenes) are "unknown". Each score-zero scene counts once, under its exclusive cause
(the ``failure_cause`` column: drivable_area = DAC 0 only, collision = NC 0 only, both, other),
so a type's four causes sum to its score-zero scenes.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from feax.metrics.functional import FAILURE_CAUSES, failure_cause

UNKNOWN = "unknown"


def scene_type(log_name: str) -> str:
    """The scene type in a log name: the text after its last ':', else "unknown".

    Example:
        >>> scene_type("feax.data.synthetic-v3:merge"), scene_type("2021.05.12.22.00.38_veh-35"), scene_type("")
        ('merge', 'unknown', 'unknown')
    """
    kind = log_name.rsplit(":", 1)[-1].strip() if ":" in log_name else ""
    return kind or UNKNOWN


def failure_causes_by_scene_type(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per scene type, over the valid rows: the scenes, their mean PDMS and the score-zero scenes by cause.

    Args:
        rows: result rows (`feax.evaluation.report.scene_rows` or read back from results.csv);
            a row without ``scene_type`` (an older CSV) counts as "unknown".

    Returns:
        [{"scene_type", "scenes", "pdms" (mean, fraction), "score_zero", "drivable_area",
        "collision", "both", "other"}], sorted by type name with "unknown" last.
    """
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for r in rows:
        if r.get("valid", True):
            groups.setdefault(str(r.get("scene_type") or UNKNOWN), []).append(r)
    out = []
    for kind in sorted(groups, key=lambda k: (k == UNKNOWN, k)):
        g = groups[kind]
        causes = [failure_cause(float(r["nc"]), float(r["dac"]), float(r["pdms"])) for r in g]
        pdms = [float(r["pdms"]) for r in g if not math.isnan(float(r["pdms"]))]
        entry: dict[str, Any] = {
            "scene_type": kind,
            "scenes": len(g),
            "pdms": sum(pdms) / len(pdms) if pdms else float("nan"),
            "score_zero": sum(c != "" for c in causes),
        }
        for c in FAILURE_CAUSES:
            entry[c] = causes.count(c)
        out.append(entry)
    return out


def scene_type_markdown(table: Sequence[Mapping[str, Any]]) -> list[str]:
    """The Markdown section of :func:`failure_causes_by_scene_type` (empty for no rows)."""
    if not table:
        return []
    lines = [
        "## Failure causes by scene type",
        "",
        "Score-zero scenes per scene type, each under one cause (DAC 0 only, NC 0 only, both, other).",
        "",
        "| scene type | scenes | PDMS % | PDMS 0 | DAC 0 only | NC 0 only | both | other |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for e in table:
        pdms = "n/a" if math.isnan(e["pdms"]) else f"{100.0 * e['pdms']:.1f}"
        lines.append(
            f"| {e['scene_type']} | {e['scenes']} | {pdms} | {e['score_zero']} | {e['drivable_area']} "
            f"| {e['collision']} | {e['both']} | {e['other']} |"
        )
    return [*lines, ""]
