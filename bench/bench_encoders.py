"""Scene encoders and candidate selection: CPU cost per training batch and per planned scene, as ratios.

For each planner config (applied on top of configs/il.yaml) it measures, on real scenes of a
dataset split (default: the feax cache's train split) and one torch thread:

- featurisation: the datamodule's per-item extras (the BEV raster where the config asks for
  one) for a batch, CPU ms; the vector encoder featurises inside its forward (counted there);
- train step: loss, backward and AdamW step of a batch, CPU ms;
- sampling: guided sampling of one plan per scene, CPU ms per scene (batch 64);
- selection (first config only): sampling G candidates per scene plus `ForecastPDMSelector`,
  CPU ms per scene, next to G = 1.

CPU time (time.process_time) is steadier than wall time on a shared machine. Baseline: the
first config; other figures also print as a ratio to it.

    python bench/bench_encoders.py [--data ROOT] [--configs il.yaml VECTOR.yaml ...] [--repeats 5] [--candidates 16]
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
import yaml

ROOT = Path(__file__).resolve().parents[1]


def deep_merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) and "class_path" not in v else v
    return out


def load_config(path: str) -> dict:
    base = yaml.safe_load((ROOT / "configs" / "il.yaml").read_text())
    planner = base["model"]["init_args"]["planner"]
    if isinstance(planner, str):  # il.yaml names the shared planner file
        base["model"]["init_args"]["planner"] = yaml.safe_load((ROOT / "configs" / planner).read_text())
    p = Path(path)
    p = p if p.is_absolute() or p.exists() else ROOT / "configs" / p
    if p.resolve() != (ROOT / "configs" / "il.yaml").resolve():
        base = deep_merge(base, yaml.safe_load(p.read_text()))
    return base


def build(cfg: dict):
    import feax.components  # noqa: F401  (short class names)
    from jsonargparse import ArgumentParser

    from feax.planner import DiffusionPlanner

    parser = ArgumentParser(exit_on_error=False)
    parser.add_argument("--planner", type=DiffusionPlanner)
    planner = parser.instantiate(parser.parse_object({"planner": cfg["model"]["init_args"]["planner"]})).planner
    if planner.normalizer.source == "datamodule":  # plausible ranges; speed does not depend on them
        planner.normalizer.set_ranges([-1.0, -20.0, -1.6], [60.0, 20.0, 1.6])
    return planner


def cpu_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        times.append((time.process_time() - t0) * 1e3)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="dataset root (default: the feax cache)")
    ap.add_argument("--split", default="train")
    ap.add_argument("--configs", nargs="+", default=["il.yaml"], help="planner configs on top of configs/il.yaml (paths or names under configs/)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--train-batch", type=int, default=32)
    ap.add_argument("--candidates", type=int, default=16)
    args = ap.parse_args()
    torch.set_num_threads(1)
    from feax.data.datamodule import _Extras, collate, default_data_root
    from feax.data.raster import RasterConfig
    from feax.data.scene import read_scenes
    from feax.data.synthetic.manifest import split_shard_files
    from feax.selectors import ForecastPDMSelector

    root = Path(args.data) if args.data else default_data_root()
    files = [f for f, _ in split_shard_files(root, args.split, verify=False)]
    scenes = read_scenes(files[0])[: max(args.train_batch, 64)]
    results: dict[str, dict[str, float]] = {}
    for name in args.configs:
        cfg = load_config(name)
        bev = cfg.get("data", {}).get("init_args", {}).get("bev")
        extras = _Extras(RasterConfig(**bev) if bev else None)
        train_items = scenes[: args.train_batch]
        r: dict[str, float] = {}
        r["featurise_ms_per_batch"] = cpu_ms(lambda: [extras(s) for s in train_items], max(1, args.repeats // 2)) if bev else 0.0
        train_batch = collate([(s, extras(s)) for s in train_items])
        planner = build(cfg)
        opt = torch.optim.AdamW(planner.parameters(), lr=1e-4)

        def step():
            loss = planner.loss(train_batch)["loss"]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        planner.train()
        r["train_step_ms"] = cpu_ms(step, args.repeats)
        r["train_ms_per_batch"] = r["featurise_ms_per_batch"] + r["train_step_ms"]
        planner.eval()
        eval_batch = collate([(s, extras(s)) for s in scenes[:64]])
        B = eval_batch.batch_size

        def sample(G):
            with torch.no_grad():
                return planner.sample(eval_batch, G, noise=planner.initial_noise(eval_batch, G, 0))

        r["sample_ms_per_scene"] = cpu_ms(lambda: sample(1), max(1, args.repeats // 2)) / B
        if not results:  # candidate selection, on the first config
            G = args.candidates
            sel = ForecastPDMSelector()
            cands = sample(G)
            r[f"sample_G{G}_ms_per_scene"] = cpu_ms(lambda: sample(G), 1) / B
            r[f"select_G{G}_ms_per_scene"] = cpu_ms(lambda: sel(cands, eval_batch), max(1, args.repeats // 2)) / B
        results[name] = r
    base = results[args.configs[0]]
    print(f"data={root} split={args.split} threads=1 repeats={args.repeats} train_batch={args.train_batch}; CPU ms (time.process_time)")
    print(f"baseline: {args.configs[0]} (ratios are value / baseline value)")
    print(f"{'metric':<28}" + "".join(f"{Path(n).name:>24}" for n in results))
    for k in base:
        row = f"{k:<28}"
        for r in results.values():
            v = r.get(k, float("nan"))
            row += f"{v:>12.1f} ({v / base[k] if base[k] else float('nan'):>6.2f}x)" if k in r else f"{'':>24}"
        print(row)


if __name__ == "__main__":
    main()
