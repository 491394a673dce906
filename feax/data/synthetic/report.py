"""Dataset report: distributions of a generated split and BEV pictures of a few scenes per type.

`feax generate --report` writes ``<root>/report/report.json``, ``report.md`` (the tables it also
prints) and ``report/<type>_<k>.png`` (OpenCV drawings, ego frame, x up).
"""

from __future__ import annotations

import json
import math
from collections import Counter, defaultdict
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np
import torch

from feax.data.scene import Scene
from feax.geometry.curvature import PHYSICAL_MIN_SPEED_MPS, STANDSTILL_PATH_M, curvature_profile
from feax.geometry.se2 import box_corners_np
from feax.io import write_text_atomic
from feax.types import PACIFICA, AgentType, PolygonType

# BGR colours
_COLOURS = {
    PolygonType.ROADBLOCK: (90, 90, 90),
    PolygonType.INTERSECTION: (110, 100, 80),
    PolygonType.CARPARK_AREA: (80, 100, 110),
}


def render_bev(
    scene: Scene,
    size_px: int = 480,
    extent_m: tuple[float, float, float, float] = (-25.0, 75.0, -50.0, 50.0),
    title: str = "",
) -> np.ndarray:
    """(H, W, 3) uint8 BGR picture of a scene in its t0 frame (x up, y left).

    Drivable polygons filled grey, lane outlines thin, route lanes tinted, centerline yellow,
    agents as boxes (vehicles blue, pedestrians red, static objects orange) with their 5 s
    trail, ego green with its history and expert future.
    """

    x0, x1, y0, y1 = extent_m
    scale = size_px / (x1 - x0)
    W = int(round((y1 - y0) * scale))
    img = np.full((size_px, W, 3), 30, np.uint8)

    def px(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, np.float64)
        u = (y1 - xy[..., 1]) * scale  # column: y to the left
        v = (x1 - xy[..., 0]) * scale  # row: x up
        return np.round(np.stack([u, v], -1) * 4).astype(np.int32)  # 2 fractional bits

    route = set(scene.route_lane_ids.tolist())
    for i in range(scene.num_polygons):
        t = int(scene.polygon_types[i])
        if t in _COLOURS:
            cv2.fillPoly(img, [px(scene.polygon(i))], _COLOURS[t], lineType=cv2.LINE_AA, shift=2)
    for i in range(scene.num_polygons):
        t = int(scene.polygon_types[i])
        if t in PolygonType.LANES:
            on = int(scene.polygon_ids[i]) in route
            cv2.polylines(
                img, [px(scene.polygon(i))], True, (150, 190, 150) if on else (140, 140, 140), 1, cv2.LINE_AA, shift=2
            )
    cv2.polylines(img, [px(scene.centerline[:, :2])], False, (0, 220, 255), 1, cv2.LINE_AA, shift=2)
    for n in range(scene.num_agents):
        t = int(scene.agent_types[n])
        col = (
            (255, 140, 40)
            if t == AgentType.VEHICLE
            else ((60, 60, 255) if t == AgentType.PEDESTRIAN else (0, 140, 255))
        )
        trail = scene.agent_boxes[::5, n, :2][scene.agent_valid[::5, n]]
        if len(trail) > 1:
            cv2.polylines(img, [px(trail)], False, tuple(int(c * 0.6) for c in col), 1, cv2.LINE_AA, shift=2)
        b = scene.agent_boxes[0, n]
        cv2.fillPoly(img, [px(box_corners_np(b))], col, cv2.LINE_AA, shift=2)
    ego = box_corners_np(np.array([PACIFICA.rear_axle_to_center, 0.0, 0.0, PACIFICA.length, PACIFICA.width]))
    cv2.fillPoly(img, [px(ego)], (60, 220, 60), cv2.LINE_AA, shift=2)
    for p in scene.expert_future:
        c = np.array([p[0], p[1]]) + PACIFICA.rear_axle_to_center * np.array([math.cos(p[2]), math.sin(p[2])])
        box = np.array([c[0], c[1], p[2], PACIFICA.length, PACIFICA.width])
        cv2.polylines(img, [px(box_corners_np(box))], True, (60, 220, 60), 1, cv2.LINE_AA, shift=2)
    cv2.polylines(img, [px(scene.ego_history[:, :2])], False, (200, 255, 200), 1, cv2.LINE_AA, shift=2)
    label = title or scene.token
    v = float(np.hypot(*scene.ego_velocity))
    cmd = ["left", "straight", "right", "unknown"][int(np.argmax(scene.driving_command))]
    cv2.putText(
        img,
        f"{label}  v0={v:.1f} m/s  cmd={cmd}",
        (6, 16),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        (255, 255, 255),
        1,
        cv2.LINE_AA,
    )
    return img


def scene_kind(scene: Scene) -> str:
    """Scene type recorded by the generator in ``log_name`` (``feax.data.synthetic-v1:<type>``)."""
    return scene.log_name.rsplit(":", 1)[-1] if ":" in scene.log_name else (scene.log_name or "unknown")


def scene_statistics(scene: Scene) -> dict[str, float]:
    """Per-scene figures the report aggregates, all measured on the stored scene (ego frame).

    - ``turn_or_tight_curve``: the command is left/right, or the route centerline within 60 m
      ahead turns faster than 1/50 m (heading change over any 10 m of arc > 0.2 rad).
    - ``stop_or_brake``: the expert, moving at t0 (> 1 m/s), comes to < 0.5 m/s within 4 s, or
      loses >= 2 m/s within some 1 s window (strong deceleration).
    - ``curvature_faithful`` / ``curvature_physical``: the expert's curvature flags as the
      evaluation reports them (the shared float64 estimator; physical ignores points slower
      than 0.5 m/s); ``standstill``: the expert moves less than 0.5 m in 4 s.
    """

    fut = scene.expert_future.astype(np.float64)
    v0 = float(np.hypot(*scene.ego_velocity))
    pts = np.concatenate([[[0.0, 0.0]], fut[:, :2]])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    path_len = float(seg.sum())
    # the stored (float32) future, as the evaluation reads it
    prof = curvature_profile(torch.from_numpy(scene.expert_future.astype(np.float32))[None])
    speeds = np.concatenate([[v0], seg / 0.5])
    stop = v0 > 1.0 and speeds[1:].min() < 0.5
    brake = bool((speeds[:-2] - speeds[2:]).max(initial=0.0) >= 2.0)
    cl = scene.centerline.astype(np.float64)
    i0 = int(np.argmin(np.linalg.norm(cl[:, :2], axis=1)))
    ahead = cl[i0:]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ahead[:, :2], axis=0), axis=1))])
    ahead, s = ahead[s <= 60.0], s[s <= 60.0]
    h = np.unwrap(ahead[:, 2])
    j = np.searchsorted(s, s + 10.0)
    valid = j < len(s)
    tight = bool(valid.any() and (np.abs(h[j[valid]] - h[valid]) > 0.2).any())
    cmd = int(np.argmax(scene.driving_command))
    return {
        "v_t0": v0,
        "path_length": path_len,
        "max_kappa": float(prof.max_abs_kappa[0]),
        "num_agents": float(scene.num_agents),
        "turn_or_tight_curve": float(tight or cmd in (0, 2)),
        "stop_or_brake": float(stop or brake),
        "curvature_faithful": float(prof.violation[0]),
        "curvature_physical": float(prof.violates(PHYSICAL_MIN_SPEED_MPS)[0]),
        "standstill": float(path_len < STANDSTILL_PATH_M),
    }


def _expert_curvature(stats: list[dict[str, float]], v0: np.ndarray) -> dict[str, dict[str, float]]:
    """Experts' faithful and physical curvature-violation rates (%) and scene shares per bucket
    (standstill, then t0 0-2 / >= 2 m/s for the moving experts) and over all scenes."""
    still = np.array([bool(s["standstill"]) for s in stats], bool)
    faithful = np.array([bool(s["curvature_faithful"]) for s in stats], bool)
    physical = np.array([bool(s["curvature_physical"]) for s in stats], bool)
    n = max(1, len(stats))
    out = {}
    for name, mask in (
        ("standstill", still),
        ("0-2 m/s", ~still & (v0 < 2.0)),
        (">=2 m/s", ~still & (v0 >= 2.0)),
        ("all", np.ones(len(stats), bool)),
    ):
        k = int(mask.sum())
        out[name] = {
            "scenes": k,
            "share": 100.0 * k / n,
            "faithful": 100.0 * float(faithful[mask].mean()) if k else float("nan"),
            "physical": 100.0 * float(physical[mask].mean()) if k else float("nan"),
        }
    return out


def _hist(values: Sequence[float] | np.ndarray, edges: Sequence[float]) -> list[tuple[str, int]]:
    counts, _ = np.histogram(values, bins=np.asarray(edges, np.float64))
    labels = [f"[{edges[i]:g}, {edges[i + 1]:g})" for i in range(len(edges) - 1)]
    return list(zip(labels, counts.tolist()))


def build_report(
    scenes: Iterable[Scene],
    out_dir: str | Path | None = None,
    pictures_per_type: int = 3,
    rejections: dict | None = None,
) -> dict:
    """Aggregate a split into the report dict; with `out_dir`, also write JSON, Markdown and PNGs."""
    scenes = list(scenes)
    stats = [scene_statistics(s) for s in scenes]
    kinds = [scene_kind(s) for s in scenes]
    v = np.array([s["v_t0"] for s in stats])
    kap = np.array([s["max_kappa"] for s in stats])
    n = max(1, len(scenes))
    type_counts = Counter(kinds)
    stop = [bool(st["stop_or_brake"]) for st in stats]
    turn = [bool(st["turn_or_tight_curve"]) for st in stats]
    rep = {
        "num_scenes": len(scenes),
        "scene_types": {k: {"count": c, "percent": 100.0 * c / n} for k, c in sorted(type_counts.items())},
        "t0_speed_mps": {
            "mean": float(v.mean()) if len(v) else 0.0,
            "hist": _hist(v, [0, 0.5, 2, 5, 8, 11, 14, 17, 20, 30]),
        },
        "expert_path_length_m": {
            "mean": float(np.mean([s["path_length"] for s in stats])) if stats else 0.0,
            "hist": _hist([s["path_length"] for s in stats], [0, 1, 5, 10, 20, 30, 45, 60, 80, 120]),
        },
        "max_expert_curvature_per_speed_bucket": {
            name: {
                "count": int(mask.sum()),
                "mean": float(kap[mask].mean()) if mask.any() else 0.0,
                "p95": float(np.percentile(kap[mask], 95)) if mask.any() else 0.0,
                "max": float(kap[mask].max()) if mask.any() else 0.0,
            }
            for name, mask in (("0-2 m/s", v < 2.0), (">=2 m/s", v >= 2.0))
        },
        "num_agents": {
            "mean": float(np.mean([s["num_agents"] for s in stats])) if stats else 0.0,
            "hist": _hist([s["num_agents"] for s in stats], [0, 1, 3, 5, 10, 20, 40, 80, 160, 400]),
        },
        "expert_curvature_percent": _expert_curvature(stats, v),
        "situations_percent": {
            "turn_or_curve_tighter_than_50m": 100.0 * sum(turn) / n,
            "stop_or_strong_deceleration": 100.0 * sum(stop) / n,
            "low_speed_t0_below_2mps": 100.0 * float((v < 2.0).mean()) if len(v) else 0.0,
        },
    }
    if rejections is not None:
        rep["rejections"] = rejections
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        by_kind: dict[str, list[int]] = defaultdict(list)
        for i, k in enumerate(kinds):
            by_kind[k].append(i)
        pics = []
        for k, idx in sorted(by_kind.items()):
            for j, i in enumerate(idx[:pictures_per_type]):
                name = f"{k}_{j}.png"
                cv2.imwrite(str(out / name), render_bev(scenes[i], title=f"{k} {scenes[i].token}"))
                pics.append(name)
        rep["pictures"] = pics
        write_text_atomic(out / "report.json", json.dumps(rep, indent=1, sort_keys=True) + "\n")
        write_text_atomic(out / "report.md", format_report(rep) + "\n")
    return rep


def format_report(rep: dict) -> str:
    """The report as Markdown tables (also printed by `feax generate --report`)."""
    lines = [f"# Dataset report ({rep['num_scenes']} scenes)", "", "| scene type | count | % |", "|---|---|---|"]
    for k, d in rep["scene_types"].items():
        lines.append(f"| {k} | {d['count']} | {d['percent']:.1f} |")
    lines += ["", "| situation | % of scenes |", "|---|---|"]
    for k, p in rep["situations_percent"].items():
        lines.append(f"| {k} | {p:.1f} |")
    for key, title in (
        ("t0_speed_mps", "t0 speed (m/s)"),
        ("expert_path_length_m", "expert path length over 4 s (m)"),
        ("num_agents", "agents per scene"),
    ):
        lines += ["", f"{title}: mean {rep[key]['mean']:.2f}", "", "| bin | count |", "|---|---|"]
        lines += [f"| {b} | {c} |" for b, c in rep[key]["hist"]]
    if "expert_curvature_percent" in rep:
        lines += [
            "",
            "Experts' curvature violations (the evaluation's definitions: faithful = any point above the adaptive "
            "bound; physical = points slower than 0.5 m/s ignored; standstill = the expert moves < 0.5 m in 4 s):",
            "",
            "| bucket | scenes | % of scenes | faithful % | physical % |",
            "|---|---|---|---|---|",
        ]
        for k, d in rep["expert_curvature_percent"].items():
            lines.append(f"| {k} | {d['scenes']} | {d['share']:.1f} | {d['faithful']:.2f} | {d['physical']:.2f} |")
    lines += ["", "| t0 speed bucket | scenes | mean max curvature (1/m) | p95 | max |", "|---|---|---|---|---|"]
    for k, d in rep["max_expert_curvature_per_speed_bucket"].items():
        lines.append(f"| {k} | {d['count']} | {d['mean']:.4f} | {d['p95']:.4f} | {d['max']:.4f} |")
    if "rejections" in rep:
        r = rep["rejections"]
        lines += [
            "",
            f"rejected drafts: {r.get('rejected', 0)} of {r.get('drafts', 0)} ({r.get('rate_percent', 0.0):.1f} %); reasons: "
            + ", ".join(f"{k} {v}" for k, v in sorted(r.get("reasons", {}).items())),
        ]
    return "\n".join(lines)
