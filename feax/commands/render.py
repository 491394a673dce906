"""`feax render`: BEV pictures of chosen or worst scenes with their plans, and the evaluation plots."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

HELP = "BEV pictures of chosen or worst scenes with their plans (and the evaluation plots)"
DESCRIPTION = """\
Draw scenes in bird's-eye view: drivable area, lanes, route and centerline, agents with their
futures, the expert, the plan with its footprints and its violations marked.

Plans come from a proposals file (--proposals, or RUN/plans.npz with --run) or from a checkpoint
(--ckpt with --config), which also draws the plan before guidance and the sampler's x0
estimates. Scenes are chosen by --tokens, or the --worst N by PDMS (read from --results /
RUN/results.csv, else scored now).

examples:
  feax render --run runs/il/version_0/evaluation --scenes ~/.cache/feax/synthetic-v1/test --worst 8
  feax render --scenes DIR --proposals plans.npz --tokens tok1 tok2 --out pics/
  feax render --config configs/il.yaml --ckpt last.ckpt --scenes DIR --worst 4 --out pics/
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--scenes", nargs="+", required=True, help="scene files or folders")
    src = parser.add_argument_group("plans")
    src.add_argument("--run", help="an evaluation folder (plans.npz, results.csv) written by feax test")
    src.add_argument("--proposals", help="proposals file (.npz: tokens (S,), trajectories (S, K, 8, 3))")
    src.add_argument("--proposal", type=int, default=0, help="which of the K proposals to draw (default 0)")
    src.add_argument("--config", action="append", help="LightningCLI config(s) of the model (with --ckpt)")
    src.add_argument("--ckpt", help="checkpoint: plan with it and draw the plan before guidance and the x0 estimates")
    sel = parser.add_argument_group("which scenes")
    sel.add_argument("--tokens", nargs="+", help="scene tokens to draw")
    sel.add_argument("--worst", type=int, default=8, help="draw the N lowest-PDMS scenes (default 8; failed first)")
    sel.add_argument("--results", help="results CSV with PDMS per token (default RUN/results.csv)")
    out = parser.add_argument_group("output")
    out.add_argument("--out", default="renders", help="output folder (default ./renders)")
    out.add_argument("--pixels-per-metre", type=float, default=6.0, help="BEV scale (default 6)")
    out.add_argument("--no-expert", action="store_true", help="do not draw the expert")
    out.add_argument("--plots", action="store_true", help="also draw the curvature-vs-speed plot of all plans")
    out.add_argument("--columns", type=int, default=4, help="columns of the tiled overview (default 4)")


def run(args: argparse.Namespace) -> int:
    import numpy as np  # startup
    import torch  # startup

    from feax import evaluation as ev  # startup
    from feax import viz  # startup
    from feax.data.batch import collate_scenes  # startup
    from feax.data.limits import clip_text  # startup
    from feax.data.scene import load_scenes  # startup
    from feax.errors import FeaxError  # startup

    if args.worst < 1 and not args.tokens:
        raise FeaxError("--worst must be >= 1 (or give --tokens)")
    scenes = {s.token: s for s in load_scenes(args.scenes)}
    if not scenes:
        raise FeaxError(f"no scenes found in {' '.join(args.scenes)}")
    run_dir = Path(args.run) if args.run else None
    if run_dir is not None and not run_dir.is_dir():
        raise FeaxError(f"--run {run_dir}: not a folder")
    proposals = args.proposals or (str(run_dir / "plans.npz") if run_dir else None)
    results = args.results or (
        str(run_dir / "results.csv") if run_dir and (run_dir / "results.csv").is_file() else None
    )
    if args.ckpt is None and proposals is None:
        raise FeaxError("give --run, --proposals, or --ckpt with --config")

    plans: dict[str, np.ndarray] = {}
    if proposals is not None and args.ckpt is None:
        plans = _read_proposals(proposals, args.proposal)
        missing = [t for t in plans if t not in scenes]
        if missing:
            raise FeaxError(f"{proposals}: {len(missing)} token(s) not in the scenes, e.g. {clip_text(missing[0])!r}")

    # ---- choose scenes
    if args.tokens:
        unknown = [t for t in args.tokens if t not in scenes]
        if unknown:
            raise FeaxError(f"token {unknown[0]!r} is not in the scenes")
        chosen = list(args.tokens)
    else:
        if results is not None:
            rows = ev.read_results_csv(results)
        else:
            pool = list(plans) if plans else list(scenes)
            if args.ckpt is not None:
                raise FeaxError("--worst with --ckpt needs --results (or choose --tokens)")
            rows = []
            for i in range(0, len(pool), 64):
                toks = pool[i : i + 64]
                batch = collate_scenes([scenes[t] for t in toks])
                rows += ev.scene_rows(batch, torch.as_tensor(np.stack([plans[t] for t in toks])))
        rows = [r for r in rows if r["token"] in scenes and (args.ckpt is not None or r["token"] in plans)]
        rows.sort(key=lambda r: (-1.0 if not r["valid"] else r["pdms"], r["token"]))
        chosen = [r["token"] for r in rows[: args.worst]]
        by_token = {r["token"]: r for r in rows}
    if args.tokens:
        by_token = {}
        if results is not None:
            by_token = {r["token"]: r for r in ev.read_results_csv(results)}

    # ---- plans (and intermediates) for the chosen scenes
    inter: dict[str, dict[str, np.ndarray]] = {}
    if args.ckpt is not None:
        model, dm = ev.load_model(args.config or [], args.ckpt)
        planner = getattr(model, "eval_planner", None) or model.planner
        seed, guidance = int(getattr(model, "eval_seed", 0)), bool(getattr(model, "eval_guidance", True))
        extras = ev.extras_transform(dm)
        for i in range(0, len(chosen), 16):
            toks = chosen[i : i + 16]
            sc = [scenes[t] for t in toks]
            batch = collate_scenes(sc, [extras(s) for s in sc] if extras else None)
            out = ev.planner_intermediates(planner, batch, seed, guidance)
            for b, t in enumerate(toks):
                plans[t] = out["plan"][b].numpy()
                inter[t] = {
                    "plan_before_guidance": out["plan_before_guidance"][b].numpy(),
                    "x0_steps": out["x0_steps"][b].numpy(),
                }
    view = viz.BEVView(pixels_per_metre=args.pixels_per_metre)
    out_dir = Path(args.out)
    images = []
    for k, t in enumerate(chosen):
        row = by_token.get(t)
        info = ev._caption(row) if row else None
        mid = inter.get(t, {})
        img = viz.render_scene(
            scenes[t],
            plans.get(t),
            view=view,
            info=info,
            show_expert=not args.no_expert,
            plan_before_guidance=mid.get("plan_before_guidance"),
            x0_steps=mid.get("x0_steps"),
        )
        path = viz.save_png(out_dir / f"{k:02d}_{ev._safe(t)}.png", img)
        images.append(img)
        print(f"wrote {path}")
    if len(images) > 1:
        print(f"wrote {viz.save_png(out_dir / 'overview.png', viz.tile(images, args.columns))}")
    if args.plots and plans:
        from feax.geometry.curvature import curvature_profile  # startup

        arr = np.stack(list(plans.values())).astype(np.float32)
        prof = curvature_profile(torch.as_tensor(arr[..., :2]))
        img = viz.plot_curvature_vs_speed(prof.speed[:, 1:-1].numpy().ravel(), prof.kappa[:, 1:-1].numpy().ravel())
        print(f"wrote {viz.save_png(out_dir / 'curvature_vs_speed.png', img)}")
    return 0


def _read_proposals(path: str, proposal: int) -> dict[str, np.ndarray]:
    import numpy as np  # startup

    from feax.data.proposals import read_proposals  # startup
    from feax.errors import FeaxError  # startup

    tokens, traj = read_proposals(path)
    if not 0 <= proposal < traj.shape[1]:
        raise FeaxError(f"--proposal {proposal}: the file has {traj.shape[1]} proposal(s) per scene")
    traj = traj.astype(np.float64)
    return {t: traj[i, proposal] for i, t in enumerate(tokens)}
