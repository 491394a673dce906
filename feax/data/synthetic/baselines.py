"""How well the synthetic benchmark discriminates: PDMS of the expert, PDM-Closed and a
constant-velocity extrapolation (NAVSIM navtest: human 94.8, constant velocity 20.6).

The three are scored with the project's NAVSIM-v1 scorer (`feax.scoring.PDMScorer`) against
each scene's PDM-Closed reference (computed on the fly where a scene has none).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from feax.data.batch import collate_scenes
from feax.data.scene import Scene
from feax.data.synthetic.report import scene_kind
from feax.scoring.pdm import PDMScorer
from feax.types import NUM_POSES, POSE_DT

BASELINES = ("expert", "pdm_closed", "constant_velocity")


def constant_velocity(scenes: Sequence[Scene]) -> np.ndarray:
    """(B, 8, 3) straight-ahead poses at the t0 speed (t = 0.5 ... 4.0 s)."""
    t = np.arange(1, NUM_POSES + 1) * POSE_DT
    out = np.zeros((len(scenes), NUM_POSES, 3), np.float32)
    for b, s in enumerate(scenes):
        out[b, :, 0] = float(np.hypot(*s.ego_velocity)) * t
    return out


def baseline_scores(scenes: Sequence[Scene], batch_size: int = 32) -> dict[str, dict[str, np.ndarray]]:
    """Per-scene subscores of the three baselines.

    Returns:
        baseline -> {"pdms", "nc", "dac", "ttc", "ep", "comfort": (B,) arrays, "kind": (B,) str}.
    """

    scorer = PDMScorer()
    cols = ("pdms", "nc", "dac", "ttc", "ep", "comfort")
    acc: dict[str, dict[str, list[np.ndarray]]] = {b: {c: [] for c in cols} for b in BASELINES}
    for i in range(0, len(scenes), batch_size):
        part = list(scenes[i : i + batch_size])
        batch = collate_scenes(part)
        ref = scorer.reference_poses(batch)
        props = torch.stack(
            [
                batch.expert_future.double(),
                ref[:, 5 : 5 * NUM_POSES + 1 : 5].double(),  # PDM-Closed poses at 0.5 ... 4.0 s
                torch.from_numpy(constant_velocity(part)).double(),
            ],
            1,
        )
        res = scorer.score(
            batch.replace(reference_trajectory=ref, has_reference=torch.ones(len(part), dtype=torch.bool)), props
        )
        for c in cols:
            v = getattr(res, c)
            for g, b in enumerate(BASELINES):
                acc[b][c].append(v[:, g].detach().cpu().numpy().astype(np.float64))
    out = {b: {c: np.concatenate(v) for c, v in d.items()} for b, d in acc.items()}
    kinds = np.array([scene_kind(s) for s in scenes])
    for b in out:
        out[b]["kind"] = kinds
    return out


def summarise(scores: dict[str, dict[str, np.ndarray]]) -> str:
    """Markdown table: mean subscores per baseline, then PDMS per scene type."""
    cols = ("pdms", "nc", "dac", "ttc", "ep", "comfort")
    lines = ["| baseline | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for b, d in scores.items():
        lines.append(f"| {b} | " + " | ".join(f"{d[c].mean():.3f}" for c in cols) + " |")
    kinds = sorted(set(next(iter(scores.values()))["kind"].tolist()))
    lines += ["", "| scene type | n | " + " | ".join(scores) + " |", "|---|---" + "|---" * len(scores) + "|"]
    for k in kinds:
        m = next(iter(scores.values()))["kind"] == k
        lines.append(
            f"| {k} | {int(m.sum())} | " + " | ".join(f"{d['pdms'][m].mean():.3f}" for d in scores.values()) + " |"
        )
    return "\n".join(lines)
