"""Cost of the feasibility components as ratios to the denoiser forward of the default config.

Measures, in one process and on one device:
  - SDF build per scene (paper window 301 x 451 at 0.2 m, OpenCV on the CPU),
  - guidance cost per guided DDIM step (`guide` with DrivableAreaGuidance, SDF cached),
  - regulariser forward + backward per training step (AdaptiveCurvatureRegulariser),
  - the planner's full sampling call with and without guidance,
each against one forward of the denoiser of configs/il.yaml (whatever denoiser it names). Scenes:
the PDMS conformance fixture (10 real-looking scenes, tiled to the batch size).

    python bench/bench_feasibility.py [--device cuda] [--batch 32] [--samples 1] [--repeats 20]
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
import yaml

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT.parent / "shared" / "data" / "pdms-conformance" / "scenes"


def _clock(device: torch.device):
    # on a shared CPU, wall time of long calls includes time waiting for a core; the process's
    # CPU time does not (and sums all threads); on CUDA only wall time means anything
    return time.perf_counter if device.type == "cuda" else time.process_time


def timer(fn, repeats: int, device: torch.device, warmup: int = 3) -> float:
    """Median time of fn() in milliseconds: wall (CUDA, synchronised) or process CPU time (CPU)."""
    clock = _clock(device)
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t0 = clock()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append((clock() - t0) * 1e3)
    return statistics.median(times)


def interleaved(fns, repeats: int, device: torch.device, warmup: int = 2) -> list[float]:
    """Median ms of each fn (clock as `timer`), run round-robin so load changes hit all alike."""
    clock = _clock(device)
    for _ in range(warmup):
        for fn in fns:
            fn()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            if device.type == "cuda":
                torch.cuda.synchronize()
            t0 = clock()
            fn()
            if device.type == "cuda":
                torch.cuda.synchronize()
            times[i].append((clock() - t0) * 1e3)
    return [statistics.median(t) for t in times]


def build_planner(config: Path):
    """The DiffusionPlanner of a LightningCLI config (normalisation forced to the NAVSIM constants)."""
    from jsonargparse import ArgumentParser

    import feax.components  # noqa: F401  (registers the short names)
    from feax.planner import DiffusionPlanner

    cfg = yaml.safe_load(config.read_text())
    planner_cfg = cfg["model"]["init_args"]["planner"]
    planner_cfg["init_args"]["normalization"] = "navsim"
    parser = ArgumentParser(exit_on_error=False)
    parser.add_argument("--planner", type=DiffusionPlanner)
    ns = parser.parse_object({"planner": planner_cfg})
    bev = cfg.get("data", {}).get("init_args", {}).get("bev")
    return parser.instantiate(ns).planner, bev


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "il.yaml")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--batch", type=int, default=32, help="scenes per call")
    ap.add_argument("--samples", type=int, default=1, help="G samples per scene at inference")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    dev = torch.device(args.device)

    from feax.data.raster import SDF_WINDOW, RasterConfig, bev_raster, drivable_sdf, drivable_sdf_batch
    from feax.data.scene import collate_scenes, load_scenes
    from feax.guidance import DrivableAreaGuidance, GuidanceContext, guide
    from feax.regularisers import AdaptiveCurvatureRegulariser

    planner, bev_cfg = build_planner(args.config)
    planner = planner.to(dev).eval()
    base = load_scenes(FIXTURE) if FIXTURE.exists() else []
    if not base:
        from feax.testing import straight_road_scene

        base = [straight_road_scene(f"s{i}") for i in range(10)]
    scenes = [base[i % len(base)] for i in range(args.batch)]
    raster = RasterConfig(**bev_cfg) if bev_cfg else RasterConfig()
    batch = collate_scenes(scenes, [{"bev": bev_raster(s, raster)} for s in scenes]).to(dev)
    B, G, H = args.batch, args.samples, 8
    N = B * G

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

    t_den = timer(denoise, args.repeats, dev)

    # ---------------------------------------------------------------- SDF build
    t_sdf_scene = timer(lambda: drivable_sdf(scenes[0], SDF_WINDOW), args.repeats, dev)
    t_sdf_batch = timer(lambda: drivable_sdf_batch(batch, SDF_WINDOW), max(3, args.repeats // 4), dev, warmup=1)

    # ---------------------------------------------------------------- BEV raster (per training sample)
    t_bev = timer(lambda: bev_raster(scenes[1 % len(scenes)], raster), args.repeats, dev)

    # ---------------------------------------------------------------- guidance per guided step
    op = DrivableAreaGuidance(trigger="always").to(dev)  # every sample guided: the worst case
    ctx = GuidanceContext(batch, torch.arange(B, device=dev).repeat_interleave(G))
    op.sdf(ctx)  # built once per sampling call, as in the planner
    x0 = (torch.rand(N, H, 3, device=dev) * 2 - 1) * 0.3
    t_guide = timer(lambda: guide(x0, [op], ctx, 3, planner.guidance_schedule, planner.normalizer.denormalize), args.repeats, dev)

    # ---------------------------------------------------------------- regulariser per training step
    reg = AdaptiveCurvatureRegulariser()
    x_train = torch.randn(B, H, 3, device=dev) * 10

    def regularise():
        x = x_train.clone().requires_grad_(True)
        reg(x).backward()

    t_reg = timer(regularise, args.repeats, dev)

    # ---------------------------------------------------------------- whole planner call
    gen = lambda: torch.Generator(device=dev).manual_seed(0)  # noqa: E731
    # the SDF precomputed off the critical path (e.g. by data-loader workers into extras["sdf"])
    pre = batch.replace(extras={**batch.extras, "sdf": drivable_sdf_batch(batch, SDF_WINDOW)})
    t_plain, t_guided, t_pre = interleaved(
        [
            lambda: planner.sample(batch, G, generator=gen(), guidance=False),
            lambda: planner.sample(batch, G, generator=gen(), guidance=True),
            lambda: planner.sample(pre, G, generator=gen(), guidance=True),
        ],
        max(3, args.repeats // 2),
        dev,
    )
    K = planner.guidance_schedule.num_guided_steps

    dev_name = torch.cuda.get_device_name(dev) + ", wall time" if dev.type == "cuda" else f"cpu ({args.threads} torch thread), process CPU time"
    print(f"device {dev_name}; config {args.config.parent.name}/{args.config.name}; B = {B} scenes x G = {G} samples; denoiser {type(planner.denoiser).__name__}")
    print(f"{'item':<46}{'ms':>10}{'x denoiser fwd':>16}")
    rows = [
        ("denoiser forward, B*G rows (baseline)", t_den),
        ("SDF build, one scene (301 x 451)", t_sdf_scene),
        (f"SDF build, batch of {B} scenes", t_sdf_batch),
        (f"BEV raster, one scene {tuple(raster.shape)}", t_bev),
        ("guidance, one guided DDIM step (B*G rows)", t_guide),
        (f"regulariser fwd+bwd, training step (B = {B})", t_reg),
        ("planner.sample, no guidance", t_plain),
        (f"planner.sample, guidance on last {K} steps", t_guided),
        ("  same, SDF precomputed in extras['sdf']", t_pre),
    ]
    for name, ms in rows:
        print(f"{name:<46}{ms:>10.3f}{ms / t_den:>16.3f}")
    share = (t_sdf_batch + K * t_guide) / t_plain
    print(f"SDF + {K} guided steps as a share of the unguided planner call: {100 * share:.1f} %  (measured overhead of the guided call: {100 * (t_guided - t_plain) / t_plain:.1f} %)")
    print(f"{K} guided steps alone (SDF precomputed): {100 * K * t_guide / t_plain:.1f} %  (measured: {100 * (t_pre - t_plain) / t_plain:.1f} %)")


if __name__ == "__main__":
    main()
