"""Cost of reading a split of scene shards: the checked reader against a bare `numpy.load`.

Measures, interleaved in this process (process CPU time, medians over --repeats):
  1. ``numpy.load`` of every array of every shard: decompression alone, no checks (the floor);
  2. `feax.data.scene.read_scenes` as it is now: array headers checked against the read limits
     before allocating, every scene validated (format, physical ranges, text, centerline);
  3. with ``--before REV``: `read_scenes` of ``feax/data/scene.py`` at git revision REV (e.g. the
     commit before the checks), loaded from ``git show`` into this process.
Ratios are to 1 (and 3 to 2's "after / before").

    python bench/bench_read.py [--root DATASET] [--split test] [--before 107036b] [--repeats 5] [--tiny]

The default root is the default dataset (``$FEAX_DATA`` or ``~/.cache/feax/synthetic-v2``); its
test split is 1,000 scenes in 4 shards.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import types
from pathlib import Path

import numpy as np
import torch
from _timing import clock_name, measure_interleaved, ratio_table

REPO = Path(__file__).resolve().parents[1]


def _module_at(rev: str) -> types.ModuleType:
    """feax/data/scene.py at git revision `rev`, imported as a module of its own."""
    src = subprocess.run(
        ["git", "show", f"{rev}:feax/data/scene.py"], cwd=REPO, check=True, capture_output=True, text=True
    ).stdout
    path = Path(tempfile.mkdtemp(prefix="feax-bench-read-")) / f"scene_{rev}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(f"scene_{rev}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", default=None, help="dataset folder (default: the default dataset)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--before", default=None, help="git revision whose read_scenes to time too")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--tiny", action="store_true", help="a generated 6-scene split, 1 repeat: a smoke run")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    from feax.data.datamodule import default_data_root
    from feax.data.scene import read_scenes, scene_files
    from feax.data.synthetic.generate import generate_dataset

    if args.tiny:
        root = Path(tempfile.mkdtemp(prefix="feax-bench-read-"))
        generate_dataset(root, {args.split: 6}, shard_size=3, workers=1, progress=False, reference_splits=())
        args.repeats = 1
    else:
        root = Path(args.root).expanduser() if args.root else default_data_root()
    files = scene_files(root / args.split)
    if not files:
        raise SystemExit(f"no scene files under {root / args.split}")
    num_scenes = sum(len(read_scenes(f)) for f in files)
    mib = sum(f.stat().st_size for f in files) / 2**20
    print(f"{root / args.split}: {len(files)} file(s), {num_scenes} scenes, {mib:.1f} MiB on disk")
    print(f"load average: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs; clock: {clock_name()}")

    def bare() -> None:
        for f in files:
            with np.load(f, allow_pickle=False) as z:
                for k in z.files:
                    z[k]

    def checked() -> None:
        for f in files:
            read_scenes(f)

    fns = [bare, checked]
    names = ["numpy.load, no checks (baseline)", "read_scenes (checked, this tree)"]
    if args.before:
        old = _module_at(args.before)
        fns.append(lambda: [old.read_scenes(f) for f in files])
        names.append(f"read_scenes at {args.before}")
    timings = measure_interleaved(fns, repeats=args.repeats, warmup=1)
    print()
    print(ratio_table(list(zip(names, timings)), timings[0]))
    per_scene = 1e6 * timings[1].seconds() / num_scenes
    print(f"\nchecked read: {per_scene:.0f} us per scene")
    if args.before:
        print(f"after / before: {timings[1].ratio(timings[2]):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
