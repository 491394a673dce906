"""Planner throughput: training samples/s and sampling latency (batch 1 and batch 64), as ratios.

The planners are built from the YAML configs exactly as `feax fit` builds them (the default
configs/il.yaml and the paper-size configs/paper/il.yaml on top of it), each fed scenes with
BEV rasters of its own datamodule's raster size. Baseline: the default config, measured in the
same process on the same device; every other figure is also printed as a ratio to it.

    python bench/bench_planner.py [--device cpu|cuda] [--threads 1] [--repeats 5] [--train-batch 32]
        [--configs il.yaml paper/il.yaml] [--precision 32|bf16]
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch
import yaml

ROOT = Path(__file__).resolve().parents[1]


def deep_merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) and "class_path" not in v else v
    return out


def load_config(names: list[str]) -> dict:
    cfg: dict = {}
    for n in names:
        cfg = deep_merge(cfg, yaml.safe_load((ROOT / "configs" / n).read_text()))
    return cfg


def build_planner(cfg: dict):
    """Instantiate model.init_args.planner through jsonargparse (as LightningCLI would)."""
    import feax.components  # noqa: F401  (short class names)
    from jsonargparse import ArgumentParser

    from feax.planner import DiffusionPlanner

    parser = ArgumentParser(exit_on_error=False)
    parser.add_argument("--planner", type=DiffusionPlanner)
    ns = parser.parse_object({"planner": cfg["model"]["init_args"]["planner"]})
    return parser.instantiate(ns).planner


def make_batch(n: int, raster_cfg: dict | None, seed: int = 0):
    from feax.data.raster import RasterConfig, bev_raster
    from feax.data.scene import collate_scenes
    from feax.testing import AgentSpec, straight_road_scene

    rng = np.random.default_rng(seed)
    scenes = [
        straight_road_scene(token=f"b{i}", speed=float(rng.uniform(2, 14)), num_lanes=1 + i % 3, agents=[AgentSpec(x=20.0 + i % 7, y=0.0, speed=3.0, track_id=1)])
        for i in range(n)
    ]
    extras = None
    if raster_cfg is not None:
        rc = RasterConfig(**raster_cfg)
        extras = [{"bev": bev_raster(s, rc)} for s in scenes]
    return collate_scenes(scenes, extras)


def median_ms(fn, repeats: int, device: torch.device, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def measure(names: list[str], args, device: torch.device) -> dict[str, float]:
    cfg = load_config(names)
    planner = build_planner(cfg).to(device)
    if planner.normalizer.source == "datamodule":  # plausible synthetic ranges; speed does not depend on them
        planner.normalizer.set_ranges([-1.0, -20.0, -1.6], [60.0, 20.0, 1.6])
    bev = cfg.get("data", {}).get("init_args", {}).get("bev")
    autocast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=args.precision == "bf16")
    opt = torch.optim.AdamW(planner.parameters(), lr=1e-4)
    train_batch = make_batch(args.train_batch, bev).to(device)

    def train_step():
        with autocast:
            loss = planner.loss(train_batch)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    out = {"params_M": sum(p.numel() for p in planner.parameters()) / 1e6}
    planner.train()
    out["train_samples_per_s"] = args.train_batch / (median_ms(train_step, args.repeats, device) / 1e3)
    planner.eval()
    for b in (1, 64):
        batch = make_batch(b, bev, seed=1).to(device)
        for guided in (False, True):
            def sample():
                with autocast:
                    planner.sample(batch, 1, generator=torch.Generator(device=device).manual_seed(0), guidance=guided)

            out[f"sample_b{b}{'_guided' if guided else ''}_ms"] = median_ms(sample, args.repeats, device)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (keep 1 on a shared machine)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--train-batch", type=int, default=32)
    ap.add_argument("--precision", choices=["32", "bf16"], default="32")
    ap.add_argument("--configs", nargs="+", default=["il.yaml", "paper/il.yaml"], help="each is applied on top of il.yaml")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    results = {}
    for name in args.configs:
        names = ["il.yaml"] if name == "il.yaml" else ["il.yaml", name]
        results[name] = measure(names, args, device)
    base = results[args.configs[0]]
    keys = list(base)
    print(f"device={device} threads={args.threads} precision={args.precision} train_batch={args.train_batch} repeats={args.repeats}")
    print(f"baseline: {args.configs[0]} (ratios are value / baseline value)")
    print(f"{'metric':<28}" + "".join(f"{n:>22}" for n in results))
    for k in keys:
        row = f"{k:<28}"
        for n, r in results.items():
            row += f"{r[k]:>12.2f} ({r[k] / base[k]:>6.2f}x)"
        print(row)


if __name__ == "__main__":
    main()
