"""Figure for docs/feasibility.md: the drivable SDF of two conformance scenes, an off-road
proposal, and the same proposal after the default guidance schedule (last 3 of 5 DDIM steps,
the network's x0 estimate held fixed between steps).

    python bench/figure_feasibility.py [--out docs/figures/feasibility_guidance.png]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT.parent / "shared" / "data" / "pdms-conformance"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures" / "feasibility_guidance.png")
    ap.add_argument("--cases", nargs="+", default=["curve_narrow:2", "curve_left:6"], help="token:proposal pairs")
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from feax.data.normalizer import TrajectoryNormalizer
    from feax.data.raster import SDF_WINDOW
    from feax.data.scene import collate_scenes, load_scenes
    from feax.geometry.boxes import ego_footprint
    from feax.guidance import DrivableAreaGuidance, GuidanceContext, GuidanceSchedule, guide

    scenes = {s.token: s for s in load_scenes(FIXTURE / "scenes")}
    with np.load(FIXTURE / "proposals.npz") as z:
        tokens, traj = [str(t) for t in z["tokens"]], z["trajectories"]
    norm = TrajectoryNormalizer("navsim")
    schedule = GuidanceSchedule()
    fig, axes = plt.subplots(1, len(args.cases), figsize=(6.5 * len(args.cases), 5.2))
    for ax, case in zip(np.atleast_1d(axes), args.cases):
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
        sdf = op.sdf(ctx)[0].numpy()
        w = SDF_WINDOW
        im = ax.imshow(sdf, origin="lower", extent=(w.x_min, w.x_max, w.y_min, w.y_max), cmap="RdBu", vmin=-8, vmax=8)
        ax.contour(*np.meshgrid(*w.cell_centres()), sdf, levels=[0.0], colors="k", linewidths=0.8)
        for poses, colour, label in ((plan, "tab:red", "proposal"), (guided, "tab:green", "guided")):
            d = op.corner_distances(poses, ctx).min().item()
            for c in ego_footprint(poses[0]).numpy():
                ax.fill(c[:, 0], c[:, 1], facecolor="none", edgecolor=colour, linewidth=0.8)
            ax.plot(poses[0, :, 0], poses[0, :, 1], ".-", color=colour, label=f"{label}: min corner SDF {d:+.2f} m")
        xs, ys = plan[0, :, 0].numpy(), plan[0, :, 1].numpy()
        ax.set_xlim(min(xs.min(), 0) - 8, xs.max() + 8)
        ax.set_ylim(min(ys.min(), 0) - 10, max(ys.max(), 0) + 10)
        ax.set_aspect("equal")
        ax.set_title(f"{token}, proposal {k}")
        ax.set_xlabel("x (m, forward)")
        ax.set_ylabel("y (m, left)")
        ax.legend(loc="lower right", fontsize=8)
    fig.colorbar(im, ax=axes, label="drivable SDF (m)", shrink=0.8)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110, bbox_inches="tight")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
