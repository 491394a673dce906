"""Throughput of the synthetic generator (issue 3 target: 20,000 train scenes in < 5 min on 2 cores).

Measures, in this process:
  1. scenes per second on one core (draw + simulate + checks, no PDM-Closed), per scene type;
  2. the same through `generate_dataset` with `--workers` processes (shards written, manifest,
     checksums), wall clock, and the projected time for 20,000 train scenes;
  3. the PDM-Closed reference per scene as a ratio to the scene itself (why train references are
     opt-in).
On a machine shared with other jobs, per-core figures are what to compare; the script prints
the load average so that the reader can judge.

    python bench/bench_generate.py [--scenes 400] [--workers 2] [--reference 16] [--tiny]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from collections import defaultdict

import numpy as np
import torch
from _timing import measure


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=400, help="scenes for the single-core and the multi-process runs")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--reference", type=int, default=16, help="scenes to time PDM-Closed on (0: skip)")
    ap.add_argument(
        "--tiny", action="store_true", help="6 scenes, 1 worker, 1 reference: a smoke run, not a measurement"
    )
    args = ap.parse_args(argv)
    if args.tiny:
        args.scenes, args.workers, args.reference = 6, 1, 1
    torch.set_num_threads(1)
    from feax.data.synthetic.generate import generate_dataset, generate_shard_scenes
    from feax.data.synthetic.maps import TRAIN_RANGES
    from feax.data.synthetic.scenes import SCENE_MIX, Rejected, generate_scene

    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    # 1. one core, per type
    per_type: dict[str, list[float]] = defaultdict(list)
    kinds = list(SCENE_MIX)
    p = np.array([SCENE_MIX[k] for k in kinds])
    rng = np.random.default_rng(0)
    made = 0

    def draw_all() -> None:
        nonlocal made
        for i in range(args.scenes):
            kind = kinds[int(rng.choice(len(kinds), p=p / p.sum()))]
            t = time.perf_counter()
            try:
                generate_scene(np.random.default_rng([1, i]), f"b{i}", TRAIN_RANGES, kind=kind)
                made += 1
            except Rejected:
                pass
            per_type[kind].append(time.perf_counter() - t)

    t1 = measure(draw_all, repeats=1, warmup=0)
    dt1, cpu1 = t1.wall_s, t1.cpu_s
    if made == 0:
        raise SystemExit(f"all {args.scenes} drafts were rejected: draw more scenes (--scenes)")
    rate1 = made / dt1
    print(
        f"\n1. one core: {made} scenes in {dt1:.2f} s = {rate1:.1f} scenes/s/core ({1000 / rate1:.2f} ms/scene); "
        f"aim 200 scenes/s/core -> ratio {rate1 / 200:.2f}"
    )
    print(
        f"   CPU time {cpu1:.2f} s = {made / cpu1:.1f} scenes per CPU-second (what one free core would do; "
        f"wall/CPU {dt1 / cpu1:.2f} shows the contention)"
    )
    for k in kinds:
        if per_type[k]:
            print(f"   {k:13s} {1000 * np.mean(per_type[k]):6.2f} ms/draft  ({len(per_type[k])} drafts)")
    # 2. the real pipeline with worker processes
    out = tempfile.mkdtemp(prefix="feax-bench-gen-")
    try:
        import resource

        t = time.perf_counter()
        ch0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        generate_dataset(
            out,
            {"train": args.scenes},
            seed=0,
            shard_size=50,
            workers=args.workers,
            progress=False,
            reference_splits=(),
        )
        dt2 = time.perf_counter() - t
        ch1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu2 = (ch1.ru_utime + ch1.ru_stime) - (ch0.ru_utime + ch0.ru_stime)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    rate2 = args.scenes / dt2
    proj = 20000 / rate2
    print(
        f"\n2. generate_dataset, {args.workers} workers: {args.scenes} scenes in {dt2:.2f} s = {rate2:.1f} scenes/s "
        f"({rate2 / args.workers:.1f} per worker); projected 20,000 train scenes: {proj:.0f} s = {proj / 60:.1f} min "
        f"(target 5 min -> ratio {proj / 300:.2f}); parallel efficiency vs step 1: {rate2 / (args.workers * rate1):.2f}"
    )
    if args.workers > 1 and cpu2 > 0:
        per_cpu = args.scenes / cpu2
        print(
            f"   worker CPU time {cpu2:.2f} s = {per_cpu:.1f} scenes per CPU-second (incl. shard writing and checksums); "
            f"on {args.workers} free cores 20,000 scenes would take {20000 / (per_cpu * args.workers) / 60:.1f} min"
        )
    # 3. PDM-Closed reference cost relative to the scene
    if args.reference:
        from feax.data.synthetic.generate import add_reference

        scenes, _, _ = generate_shard_scenes(0, "test", 0, args.reference, args.reference, with_reference=False)
        t3 = measure(lambda: add_reference(scenes), repeats=1, warmup=0)
        dt3 = t3.wall_s / len(scenes)
        print(
            f"\n3. PDM-Closed reference: {1000 * dt3:.1f} ms/scene = {dt3 * rate1:.1f}x the scene itself "
            f"(CPU: {1000 * t3.cpu_s / len(scenes):.1f} ms/scene = {t3.cpu_s / len(scenes) * made / cpu1:.1f}x)"
        )
    print(f"\nload average after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
