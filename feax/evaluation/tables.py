"""The Markdown tables of an evaluation: the summary (main table, violations, feasibility per
bucket, failure causes, scene types) and the comparison of several runs' summaries.

Pure formatting of `feax.evaluation.report.summarise`'s dictionary: every number comes from there.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from feax.evaluation.scene_types import scene_type_markdown
from feax.modules.il import describe_protocol

MAIN_TABLE = (("NC", "nc"), ("DAC", "dac"), ("TTC", "ttc"), ("C", "comfort"), ("EP", "ep"), ("PDMS", "pdms"))


def _pct(v: float | None, digits: int = 2) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100.0 * v:.{digits}f}"


def summary_markdown(summary: Mapping[str, Any]) -> str:
    """The summary as Markdown: main table, violations, speed buckets, failure causes."""
    s, v = summary["scores"], summary["violations"]
    title = f"# Evaluation: {summary['name']}" if summary.get("name") else "# Evaluation"
    protocol = summary.get("protocol")
    lines = [
        title,
        "",
        *([f"Protocol: {describe_protocol(protocol)}.", ""] if protocol else []),
        f"{summary['num_scenes']} scenes, {summary['num_valid']} scored"
        + (f", **{summary['num_failed']} failed** (excluded from the means)" if summary["num_failed"] else "")
        + ". Scores and rates in %.",
        "",
        "| " + " | ".join(h for h, _ in MAIN_TABLE) + " | DA viol. | curv. viol. |",
        "|" + "---|" * (len(MAIN_TABLE) + 2),
        "| "
        + " | ".join(_pct(s[k]) for _, k in MAIN_TABLE)
        + f" | {_pct(v['drivable_area_rate'])} | {_pct(v['curvature_rate'])} |",
        "",
        f"DA viol.: {v['drivable_area_count']} scene(s) whose plan puts a footprint corner off the drivable area at some "
        f"planned pose (exact polygon test). Curv. viol.: {v['curvature_count']} scene(s) with |kappa| above the adaptive "
        f"bound at some plan point (faithful: the paper's definition). DAC 0 after simulation: {v['dac_zero_count']} "
        "scene(s) (the paper's DA column equals 100 - DAC).",
        "",
        *feasibility_table(summary),
    ]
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
        *scene_type_markdown(summary.get("failure_causes_by_scene_type", [])),
    ]
    return "\n".join(lines)


def feasibility_table(summary: Mapping[str, Any]) -> list[str]:
    """Markdown lines: the four feasibility numbers (%) per bucket and over all scenes."""
    v = summary["violations"]
    lines = [
        "Feasibility (% of the bucket's scenes): faithful = the paper's curvature flag (any plan point); "
        "physical = points slower than 0.5 m/s ignored; expert = the expert's faithful flag through the same estimator "
        "(physical in brackets); DA = plan footprint off the drivable area. Standstill: the expert moves < 0.5 m in 4 s; "
        "the other scenes by t0 speed.",
        "",
        "| bucket | scenes | curv. faithful | curv. physical | expert curv. | DA viol. |",
        "|---|---|---|---|---|---|",
    ]

    def cells(n, faithful, physical, expert, expert_phys, drivable) -> str:
        exp = _pct(expert) if expert is not None else "n/a"
        if expert_phys is not None:
            exp += f" ({_pct(expert_phys)})"
        return f"{n} | {_pct(faithful)} | {_pct(physical)} | {exp} | {_pct(drivable)}"

    for b in summary["speed_buckets"]:
        lines.append(
            f"| {b['bucket']} | "
            + cells(
                b["scenes"],
                b.get("faithful_rate"),
                b.get("physical_rate"),
                b.get("expert_rate"),
                b.get("expert_physical_rate"),
                b.get("drivable_rate"),
            )
            + " |"
        )
    lines.append(
        "| all | "
        + cells(
            summary["num_valid"],
            v.get("curvature_rate"),
            v.get("curvature_physical_rate"),
            v.get("expert_curvature_rate"),
            v.get("expert_curvature_physical_rate"),
            v.get("drivable_area_rate"),
        )
        + " |"
    )
    return lines


def _pct1(p: float) -> str:
    return "n/a" if math.isnan(p) else f"{p:.2f}"


def compare_markdown(summaries: Sequence[Mapping[str, Any]], names: Sequence[str] | None = None) -> str:
    """Several runs side by side (the ablation table): one row per run.

    Columns: NC, DAC, TTC, C, EP, PDMS, DA viol. (plan off the drivable area), curv. viol.
    (faithful), curv. phys. (physical; n/a for an older summary) (all %), faithful curvature
    violations per bucket (counts), scored scenes.
    """
    if not summaries:
        raise ValueError("compare: no runs")
    names = list(names) if names is not None else [s.get("name") or f"run {i}" for i, s in enumerate(summaries)]
    if len(names) != len(summaries):
        raise ValueError(f"compare: {len(names)} names for {len(summaries)} runs")
    buckets = [b["bucket"] for b in summaries[0]["speed_buckets"]]
    head = [
        "run",
        *(h for h, _ in MAIN_TABLE),
        "DA viol.",
        "curv. viol.",
        "curv. phys.",
        *(f"curv. {b}" for b in buckets),
        "scenes",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, s in zip(names, summaries):
        by = {b["bucket"]: b["curvature_violations"] for b in s["speed_buckets"]}
        viol = s["violations"]
        cells = [
            name,
            *(_pct(s["scores"][k]) for _, k in MAIN_TABLE),
            _pct(viol["drivable_area_rate"]),
            _pct(viol["curvature_rate"]),
            _pct(viol.get("curvature_physical_rate")),
        ]
        cells += [str(by.get(b, "n/a")) for b in buckets]
        cells.append(f"{s['num_valid']}" + (f" ({s['num_failed']} failed)" if s.get("num_failed") else ""))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
