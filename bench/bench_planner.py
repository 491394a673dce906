"""Planner throughput: training samples/s and sampling latency (batch 1 and batch 64), as ratios.

The planners are built from the YAML configs by `feax.evaluation.load_model`, the loader of the
CLI (the default configs/il.yaml and the paper-size configs/paper/il.yaml on top of it), each fed
scenes with BEV rasters of its own datamodule's raster size. Baseline: the first config, measured
in the same process on the same device; every other figure is also printed as a ratio to it.

    python bench/bench_planner.py [--device cpu|cuda] [--threads 1] [--repeats 5] [--train-batch 32]
        [--configs il.yaml paper/il.yaml] [--precision 32|bf16] [--tiny]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from _timing import clock_name, measure

ROOT = Path(__file__).resolve().parents[1]
# the trainer is built but unused here: keep it on one CPU process whatever the config asks for
TRAINER_OVERRIDES = [
    "--trainer.logger=false",
    "--trainer.accelerator=cpu",
    "--trainer.devices=1",
    "--trainer.strategy=auto",
]


def build(names: list[str]):
    """(planner, BEV raster config) of configs/<names...> applied in order, as `feax fit` builds them."""
    from feax.evaluation import load_model

    model, dm = load_model([str(ROOT / "configs" / n) for n in names], overrides=TRAINER_OVERRIDES)
    return model.planner, getattr(dm, "bev", None)


def make_batch(n: int, raster, seed: int = 0):
    from feax.data.raster import bev_raster
    from feax.data.scene import collate_scenes
    from feax.testing import AgentSpec, straight_road_scene

    rng = np.random.default_rng(seed)
    scenes = [
        straight_road_scene(
            token=f"b{i}",
            speed=float(rng.uniform(2, 14)),
            num_lanes=1 + i % 3,
            agents=[AgentSpec(x=20.0 + i % 7, y=0.0, speed=3.0, track_id=1)],
        )
        for i in range(n)
    ]
    extras = None if raster is None else [{"bev": bev_raster(s, raster)} for s in scenes]
    return collate_scenes(scenes, extras)


def measure_config(names: list[str], args, device: torch.device) -> dict[str, float]:
    planner, raster = build(names)
    planner = planner.to(device)
    if planner.normalizer.source == "datamodule":  # plausible synthetic ranges; speed does not depend on them
        planner.normalizer.set_ranges([-1.0, -20.0, -1.6], [60.0, 20.0, 1.6])
    autocast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=args.precision == "bf16")
    opt = torch.optim.AdamW(planner.parameters(), lr=1e-4)
    train_batch = make_batch(args.train_batch, raster).to(device)

    def train_step():
        with autocast:
            loss = planner.loss(train_batch)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    out = {"params_M": sum(p.numel() for p in planner.parameters()) / 1e6}
    planner.train()
    out["train_samples_per_s"] = args.train_batch / measure(train_step, args.repeats, args.warmup, device).seconds(
        device
    )
    planner.eval()
    for b in args.sample_batches:
        batch = make_batch(b, raster, seed=1).to(device)
        for guided in (False, True):

            def sample(batch=batch, guided=guided):
                with autocast:
                    planner.sample(batch, 1, generator=torch.Generator(device=device).manual_seed(0), guidance=guided)

            t = measure(sample, args.repeats, args.warmup, device)
            out[f"sample_b{b}{'_guided' if guided else ''}_ms"] = 1e3 * t.seconds(device)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (keep 1 on a shared machine)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--train-batch", type=int, default=32)
    ap.add_argument("--precision", choices=["32", "bf16"], default="32")
    ap.add_argument("--configs", nargs="+", help="each is applied on top of il.yaml (default: il.yaml paper/il.yaml)")
    ap.add_argument(
        "--tiny", action="store_true", help="il.yaml only, batch 2, 1 repeat: a smoke run, not a measurement"
    )
    args = ap.parse_args(argv)
    args.warmup, args.sample_batches = 2, (1, 64)
    if args.tiny:
        args.repeats, args.warmup, args.train_batch, args.sample_batches = 1, 0, 2, (1, 2)
    configs = args.configs or (["il.yaml"] if args.tiny else ["il.yaml", "paper/il.yaml"])
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    results = {
        name: measure_config(["il.yaml"] if name == "il.yaml" else ["il.yaml", name], args, device) for name in configs
    }
    base = results[configs[0]]
    print(
        f"device {device}, {clock_name(device)}; precision={args.precision} train_batch={args.train_batch} repeats={args.repeats}"
    )
    print(f"baseline: {configs[0]} (ratios are value / baseline value)")
    print(f"{'metric':<28}" + "".join(f"{n:>22}" for n in results))
    for k in base:
        print(f"{k:<28}" + "".join(f"{r[k]:>12.2f} ({r[k] / base[k]:>6.2f}x)" for r in results.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
