"""Figure for docs/feasibility.md (OpenCV only, like feax.viz): for two conformance scenes, the
drivable SDF with an off-road proposal and the same proposal after the default guidance
schedule (last 3 of 5 DDIM steps, the network's x0 estimate held fixed between steps), next to
feax.viz's BEV rendering of the guided plan.

    python bench/figure_feasibility.py [--out docs/figures/feasibility_guidance.png] [--tiny]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "pdms-conformance"


def sdf_image(sdf: np.ndarray, window, view, limit_m: float = 8.0) -> np.ndarray:
    """SDF (rows y, cols x) on a RasterWindow as a BGR diverging map in viz's orientation (x up, y left)."""
    h, w = view.size
    # pixel centres of the view, back to metres, then nearest SDF cell
    rows, cols = np.mgrid[0:h, 0:w]
    x = view.x_range[1] - (rows + 0.5) / view.pixels_per_metre
    y = view.y_range[1] - (cols + 0.5) / view.pixels_per_metre
    i = np.clip(np.round((y - window.y_min) / window.resolution_m).astype(int), 0, window.height - 1)
    j = np.clip(np.round((x - window.x_min) / window.resolution_m).astype(int), 0, window.width - 1)
    d = np.clip(sdf[i, j] / limit_m, -1.0, 1.0)
    white = np.ones_like(d)
    inside = np.stack([white, 1 - 0.75 * d, 1 - d], -1)  # towards blue (BGR)
    outside = np.stack([1 + d, 1 + 0.75 * d, white], -1)  # towards red
    img = np.where((d >= 0)[..., None], inside, outside)
    img = (np.clip(img, 0, 1) * 255).astype(np.uint8)
    edge = (np.abs(sdf[i, j]) < window.resolution_m).astype(np.uint8)
    img[edge > 0] = (0, 0, 0)
    return img


def draw_plan(img, view, poses: np.ndarray, colour) -> None:
    from feax.geometry.boxes import ego_footprint

    for c in ego_footprint(torch.as_tensor(poses)).numpy():
        cv2.polylines(img, [view.to_int_pixels(c)], True, colour, 1, cv2.LINE_AA)
    cv2.polylines(img, [view.to_int_pixels(poses[:, :2])], False, colour, 2, cv2.LINE_AA)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures" / "feasibility_guidance.png")
    ap.add_argument("--cases", nargs="+", default=["curve_narrow:2", "curve_left:6"], help="token:proposal pairs")
    ap.add_argument("--tiny", action="store_true", help="the first case only (a smoke run)")
    args = ap.parse_args(argv)
    if args.tiny:
        args.cases = args.cases[:1]

    from feax.data.normalizer import TrajectoryNormalizer
    from feax.data.raster import SDF_WINDOW
    from feax.data.scene import collate_scenes, load_scenes
    from feax.guidance import DrivableAreaGuidance, GuidanceContext, GuidanceSchedule, guide
    from feax.viz import BEVView, render_scene, save_png, tile

    scenes = {s.token: s for s in load_scenes(FIXTURE / "scenes")}
    with np.load(FIXTURE / "proposals.npz") as z:
        tokens, traj = [str(t) for t in z["tokens"]], z["trajectories"]
    norm = TrajectoryNormalizer("navsim")
    schedule = GuidanceSchedule()
    panels = []
    for case in args.cases:
        token, k = case.split(":")
        plan = torch.from_numpy(traj[tokens.index(token), int(k)])[None]
        batch = collate_scenes([scenes[token]])
        ctx = GuidanceContext(batch, torch.zeros(1, dtype=torch.long))
        op = DrivableAreaGuidance()
        x = norm.normalize(plan)
        for i in range(5):
            j = schedule.guided_index(i, 5)
            if j is not None:
                x = guide(x, [op], ctx, j, schedule, norm.denormalize)
        guided = norm.denormalize(x)
        before, after = op.corner_distances(plan, ctx).min().item(), op.corner_distances(guided, ctx).min().item()
        view = BEVView(x_range=(-5.0, 45.0), y_range=(-15.0, 25.0), pixels_per_metre=8.0)
        img = sdf_image(op.sdf(ctx)[0].numpy(), SDF_WINDOW, view)
        draw_plan(img, view, plan[0].numpy(), (40, 40, 200))
        draw_plan(img, view, guided[0].numpy(), (40, 160, 40))
        for n, (text, colour) in enumerate(
            [
                (f"{token} #{k}: drivable SDF", (0, 0, 0)),
                (f"proposal: min corner {before:+.2f} m", (40, 40, 200)),
                (f"guided: min corner {after:+.2f} m", (40, 160, 40)),
            ]
        ):
            cv2.putText(img, text, (8, 20 + 18 * n), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
        panels.append(img)
        panels.append(
            render_scene(
                scenes[token],
                guided[0].numpy(),
                view=view,
                plan_before_guidance=plan[0].numpy(),
                title=f"{token} #{k} (feax.viz)",
            )
        )
    h = max(p.shape[0] for p in panels)
    panels = [
        cv2.copyMakeBorder(p, 0, h - p.shape[0], 0, 0, cv2.BORDER_CONSTANT, value=(255, 255, 255)) for p in panels
    ]
    save_png(args.out, tile(panels, columns=len(panels)))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
