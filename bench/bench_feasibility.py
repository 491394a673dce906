"""Cost of the feasibility components as ratios to the denoiser forward of the default config.

Measures, in one process and on one device:
  - SDF build per scene (paper window 301 x 451 at 0.2 m, OpenCV on the CPU),
  - guidance cost per guided DDIM step (`guide` with DrivableAreaGuidance, SDF cached),
  - regulariser forward + backward per training step (AdaptiveCurvatureRegulariser),
  - the planner's full sampling call with and without guidance,
each against one forward of the denoiser of the config (configs/il.yaml by default; built by
`feax.evaluation.load_model`, the loader of the CLI, with the NAVSIM normalisation constants).
Scenes: the PDMS conformance fixture (10 real-looking scenes, tiled to the batch size).

    python bench/bench_feasibility.py [--config configs/il.yaml] [--device cuda] [--batch 32]
        [--samples 1] [--repeats 20] [--threads 1] [--tiny]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from _timing import Timing, clock_name, measure, measure_interleaved, ratio_table

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "pdms-conformance" / "scenes"


def build_planner(configs: list[str], device: torch.device):
    """The DiffusionPlanner and BEV raster settings of LightningCLI configs, as `feax fit` builds
    them (normalisation set to the NAVSIM constants, so no dataset statistics are needed)."""
    from feax.evaluation import load_model

    model, dm = load_model(
        configs,
        overrides=["--model.init_args.planner.init_args.normalization=navsim", "--trainer.logger=false"],
    )
    return model.planner.to(device).eval(), getattr(dm, "bev", None)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--config", action="append", help="LightningCLI config(s), applied in order (default configs/il.yaml)"
    )
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--batch", type=int, default=32, help="scenes per call")
    ap.add_argument("--samples", type=int, default=1, help="G samples per scene at inference")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--tiny", action="store_true", help="2 scenes, 1 repeat: a smoke run, not a measurement")
    args = ap.parse_args(argv)
    if args.tiny:
        args.batch, args.samples, args.repeats = 2, 1, 1
    torch.set_num_threads(args.threads)
    dev = torch.device(args.device)
    configs = args.config or [str(ROOT / "configs" / "il.yaml")]

    from feax.data.raster import SDF_WINDOW, RasterConfig, bev_raster, drivable_sdf, drivable_sdf_batch
    from feax.data.scene import collate_scenes, load_scenes
    from feax.guidance import DrivableAreaGuidance, GuidanceContext, guide
    from feax.regularisers import AdaptiveCurvatureRegulariser

    planner, raster = build_planner(configs, dev)
    base = load_scenes(FIXTURE)
    scenes = [base[i % len(base)] for i in range(args.batch)]
    raster = raster or RasterConfig()
    batch = collate_scenes(scenes, [{"bev": bev_raster(s, raster)} for s in scenes]).to(dev)
    B, G, H = args.batch, args.samples, 8
    N = B * G
    reps = args.repeats
    warm = 0 if args.tiny else 3  # untimed calls before each measurement (lazy allocations, caches)

    # ---------------------------------------------------------------- denoiser forward (baseline)
    with torch.no_grad():
        tokens, mask = planner.encode(batch)
        ego = planner.ego_features(batch)
    tok_n, ego_n = tokens.repeat_interleave(G, 0), ego.repeat_interleave(G, 0)
    mask_n = None if mask is None else mask.repeat_interleave(G, 0)
    x_t = torch.randn(N, H, 3, device=dev)
    t_vec = torch.full((N,), 60, device=dev, dtype=torch.long)

    def denoise():
        with torch.no_grad():
            planner.predict(x_t, t_vec, tok_n, ego_n, mask_n)

    rows: list[tuple[str, Timing]] = [("denoiser forward, B*G rows (baseline)", measure(denoise, reps, warm, dev))]

    # ---------------------------------------------------------------- SDF, raster, guidance, regulariser
    rows.append(
        ("SDF build, one scene (301 x 451)", measure(lambda: drivable_sdf(scenes[0], SDF_WINDOW), reps, warm, dev))
    )
    t_sdf_batch = measure(lambda: drivable_sdf_batch(batch, SDF_WINDOW), max(1, reps // 4), min(warm, 1), dev)
    rows.append((f"SDF build, batch of {B} scenes", t_sdf_batch))
    rows.append(
        (
            f"BEV raster, one scene {tuple(raster.shape)}",
            measure(lambda: bev_raster(scenes[-1], raster), reps, warm, dev),
        )
    )
    op = DrivableAreaGuidance(trigger="always").to(dev)  # every sample guided: the worst case
    ctx = GuidanceContext(batch, torch.arange(B, device=dev).repeat_interleave(G))
    op.sdf(ctx)  # built once per sampling call, as in the planner
    x0 = (torch.rand(N, H, 3, device=dev) * 2 - 1) * 0.3
    schedule, denorm = planner.guidance_schedule, planner.normalizer.denormalize
    t_guide = measure(lambda: guide(x0, [op], ctx, 3, schedule, denorm), reps, warm, dev)
    rows.append(("guidance, one guided DDIM step (B*G rows)", t_guide))
    reg = AdaptiveCurvatureRegulariser()
    x_train = torch.randn(B, H, 3, device=dev) * 10

    def regularise():
        x = x_train.clone().requires_grad_(True)
        reg(x).backward()

    rows.append((f"regulariser fwd+bwd, training step (B = {B})", measure(regularise, reps, warm, dev)))

    # ---------------------------------------------------------------- whole planner call
    def gen():
        return torch.Generator(device=dev).manual_seed(0)

    # the SDF precomputed off the critical path (e.g. by data-loader workers into extras["sdf"])
    pre = batch.replace(extras={**batch.extras, "sdf": drivable_sdf_batch(batch, SDF_WINDOW)})
    t_plain, t_guided, t_pre = measure_interleaved(
        [
            lambda: planner.sample(batch, G, generator=gen(), guidance=False),
            lambda: planner.sample(batch, G, generator=gen(), guidance=True),
            lambda: planner.sample(pre, G, generator=gen(), guidance=True),
        ],
        max(1, reps // 2),
        min(warm, 1),
        dev,
    )
    K = planner.guidance_schedule.num_guided_steps
    rows += [
        ("planner.sample, no guidance", t_plain),
        (f"planner.sample, guidance on last {K} steps", t_guided),
        ("  same, SDF precomputed in extras['sdf']", t_pre),
    ]

    names = " + ".join(Path(c).name for c in configs)
    print(
        f"device {clock_name(dev)}; config {names}; B = {B} scenes x G = {G} samples; denoiser {type(planner.denoiser).__name__}"
    )
    print(ratio_table(rows, rows[0][1], dev))

    def s(t: Timing) -> float:
        return t.seconds(dev)

    share = (s(t_sdf_batch) + K * s(t_guide)) / s(t_plain)
    print(
        f"SDF + {K} guided steps as a share of the unguided planner call: {100 * share:.1f} %  "
        f"(measured overhead of the guided call: {100 * (t_guided.ratio(t_plain, dev) - 1):.1f} %)"
    )
    print(
        f"{K} guided steps alone (SDF precomputed): {100 * K * s(t_guide) / s(t_plain):.1f} %  "
        f"(measured: {100 * (t_pre.ratio(t_plain, dev) - 1):.1f} %)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
