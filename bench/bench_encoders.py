"""Scene encoders and candidate selection: CPU cost per training batch and per planned scene, as ratios.

Each variant is configs/il.yaml as `feax fit` builds it (`feax.evaluation.load_model`), with its
encoders replaced: "raster" (il.yaml as is), "vector" (VectorSceneEncoder alone), "raster+vector"
(both, tokens concatenated); a path names a further overlay YAML applied on top of il.yaml.
On scenes of a dataset split (default: the feax cache's train split; --tiny: hand-built scenes)
it measures:

- featurisation: the datamodule's per-item extras (the BEV raster where the variant has the
  raster encoder) for a training batch; the vector encoder featurises inside forward (counted
  in the step);
- train step: loss, backward and AdamW step of a batch;
- sampling: guided sampling of one plan per scene, per scene (batch 64);
- selection (first variant only): sampling G candidates per scene, and `ForecastPDMSelector`
  ranking them, per scene.

Figures are process-CPU ms (`_timing`), one torch thread unless --threads; the first variant is
the baseline and every figure also prints as a ratio to it.

    python bench/bench_encoders.py [--data ROOT] [--variants raster vector raster+vector OVERLAY.yaml]
        [--repeats 5] [--train-batch 32] [--candidates 16] [--threads 1] [--tiny]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from _timing import clock_name, measure

ROOT = Path(__file__).resolve().parents[1]
TRAINER_OVERRIDES = ["--trainer.logger=false", "--trainer.accelerator=cpu", "--trainer.devices=1"]
RASTER = {
    "class_path": "BEVRasterEncoder",
    "init_args": {"in_channels": 9, "channels": [16, 32, 64], "token_grid": 4},
}
VECTOR = {"class_path": "VectorSceneEncoder"}
VARIANTS = {"raster": None, "vector": [VECTOR], "raster+vector": [RASTER, VECTOR]}


def build(variant: str):
    """(planner, datamodule extras function) of one variant."""
    from feax.data.datamodule import _Extras
    from feax.evaluation import load_model

    configs = [str(ROOT / "configs" / "il.yaml")]
    overrides = list(TRAINER_OVERRIDES)
    if variant in VARIANTS:
        if VARIANTS[variant] is not None:
            overrides.append(f"--model.init_args.planner.init_args.encoders={json.dumps(VARIANTS[variant])}")
    else:
        configs.append(variant)
    model, dm = load_model(configs, overrides=overrides)
    planner = model.planner
    if planner.normalizer.source == "datamodule":  # plausible synthetic ranges; speed does not depend on them
        planner.normalizer.set_ranges([-1.0, -20.0, -1.6], [60.0, 20.0, 1.6])
    uses_raster = any(type(e).__name__ == "BEVRasterEncoder" for e in planner.encoders)
    return planner, _Extras(getattr(dm, "bev", None) if uses_raster else None), uses_raster


def load_scenes(args) -> list:
    if args.tiny:
        from feax.testing import AgentSpec, straight_road_scene

        rng = np.random.default_rng(0)
        return [
            straight_road_scene(
                token=f"b{i}",
                speed=float(rng.uniform(2, 14)),
                num_lanes=1 + i % 3,
                agents=[AgentSpec(x=20.0 + i % 7, y=0.0, speed=3.0, track_id=1)],
            )
            for i in range(4)
        ]
    from feax.data.datamodule import default_data_root
    from feax.data.scene import read_scenes
    from feax.data.synthetic.manifest import split_shard_files

    root = Path(args.data) if args.data else default_data_root()
    files = [f for f, _ in split_shard_files(root, args.split, verify=False)]
    return read_scenes(files[0])[: max(args.train_batch, args.eval_batch)]


def measure_variant(variant: str, scenes: list, args, select: bool) -> dict[str, float]:
    from feax.data.datamodule import collate
    from feax.selectors import ForecastPDMSelector

    planner, extras, uses_raster = build(variant)
    train_items = scenes[: args.train_batch]
    r: dict[str, float] = {}
    r["featurise_ms_per_batch"] = (
        1e3 * measure(lambda: [extras(s) for s in train_items], args.repeats, args.warmup).cpu_s if uses_raster else 0.0
    )
    train_batch = collate([(s, extras(s)) for s in train_items])
    opt = torch.optim.AdamW(planner.parameters(), lr=1e-4)

    def step() -> None:
        loss = planner.loss(train_batch)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    planner.train()
    r["train_step_ms"] = 1e3 * measure(step, args.repeats, args.warmup).cpu_s
    r["train_ms_per_batch"] = r["featurise_ms_per_batch"] + r["train_step_ms"]
    planner.eval()
    eval_batch = collate([(s, extras(s)) for s in scenes[: args.eval_batch]])
    B = eval_batch.batch_size

    def sample(G: int) -> torch.Tensor:
        with torch.no_grad():
            return planner.sample(eval_batch, G, noise=planner.initial_noise(eval_batch, G, 0))

    r["sample_ms_per_scene"] = 1e3 * measure(lambda: sample(1), args.repeats, args.warmup).cpu_s / B
    if select:
        G, sel = args.candidates, ForecastPDMSelector()
        cands = sample(G)
        r[f"sample_G{G}_ms_per_scene"] = 1e3 * measure(lambda: sample(G), 1, 0).cpu_s / B
        r[f"select_G{G}_ms_per_scene"] = (
            1e3 * measure(lambda: sel(cands, eval_batch), args.repeats, args.warmup).cpu_s / B
        )
    return r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="dataset root (default: the feax cache)")
    ap.add_argument("--split", default="train")
    ap.add_argument("--variants", nargs="+", default=["raster", "vector", "raster+vector"])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--train-batch", type=int, default=32)
    ap.add_argument("--candidates", type=int, default=16)
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (keep 1 on a shared machine)")
    ap.add_argument("--tiny", action="store_true", help="hand-built scenes, batch 2, G 2, 1 repeat: a smoke run")
    args = ap.parse_args(argv)
    args.warmup, args.eval_batch = 1, 64
    if args.tiny:
        args.repeats, args.warmup, args.train_batch, args.eval_batch, args.candidates = 1, 0, 2, 2, 2
    torch.set_num_threads(args.threads)
    scenes = load_scenes(args)
    results = {v: measure_variant(v, scenes, args, select=i == 0) for i, v in enumerate(args.variants)}
    base = results[args.variants[0]]
    print(f"{clock_name()}; train_batch={args.train_batch} eval_batch={args.eval_batch} repeats={args.repeats}; CPU ms")
    print(f"baseline: {args.variants[0]} (ratios are value / baseline value)")
    print(f"{'metric':<28}" + "".join(f"{Path(n).name:>24}" for n in results))
    for k in base:
        row = f"{k:<28}"
        for r in results.values():
            if k in r:
                ratio = r[k] / base[k] if base[k] else float("nan")
                row += f"{r[k]:>14.2f} ({ratio:>6.2f}x)"
            else:
                row += f"{'':>24}"
        print(row)
    return 0


if __name__ == "__main__":
    sys.exit(main())
