"""`feax reference DIR`: fill the PDM-Closed `reference_trajectory` into scene files (the metric-cache step)."""

from __future__ import annotations

import argparse
import os
import sys
from concurrent.futures import ProcessPoolExecutor

HELP = "compute the PDM-Closed reference_trajectory of scene files in place (parallel)"
DESCRIPTION = (
    "Run the PDM-Closed reference planner (shared/specs/pdms.md section 12) on every scene under "
    "the given files/folders that lacks a reference_trajectory (all of them with --overwrite) and "
    "rewrite each file atomically. Files are processed in parallel worker processes."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("paths", nargs="+", help="scene .npz files / shards / folders (searched recursively)")
    parser.add_argument("--workers", type=int, default=None, help="worker processes (default: CPU count)")
    parser.add_argument("--overwrite", action="store_true", help="recompute scenes that already have a reference")


def process_file(path: str, overwrite: bool = False) -> tuple[str, int]:
    """Fill the references of one file; returns (path, number of scenes computed)."""
    import torch  # startup

    from feax.data.scene import read_scenes, write_scene, write_shard  # startup
    from feax.scoring.pdm_closed import pdm_closed_trajectory  # startup

    torch.set_num_threads(1)
    import numpy as np  # startup

    with np.load(path, allow_pickle=False) as z:
        shard = "num_vertices" in z.files
    scenes = read_scenes(path)
    todo = [i for i, s in enumerate(scenes) if overwrite or s.reference_trajectory is None]
    if not todo:
        return path, 0
    refs = pdm_closed_trajectory([scenes[i] for i in todo]).numpy().astype(np.float32)
    for i, r in zip(todo, refs):
        scenes[i].reference_trajectory = r
    if shard:
        write_shard(path, scenes)
    else:
        write_scene(path, scenes[0])
    return path, len(todo)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm  # startup

    from feax.data.scene import scene_files  # startup

    files = [str(f) for f in scene_files(args.paths)]
    if not files:
        print("no scene files found")
        return 1
    workers = args.workers or os.cpu_count() or 1
    if workers < 1:
        raise ValueError(f"feax reference: --workers must be >= 1, got {workers}")
    done = 0
    bar = tqdm(total=len(files), desc="reference", unit="file", disable=not sys.stderr.isatty())
    if workers == 1 or len(files) == 1:
        for f in files:
            done += process_file(f, args.overwrite)[1]
            bar.update(1)
    else:
        with ProcessPoolExecutor(max_workers=min(workers, len(files))) as pool:
            for _, n in pool.map(process_file, files, [args.overwrite] * len(files)):
                done += n
                bar.update(1)
    bar.close()
    print(f"computed {done} PDM-Closed reference(s) in {len(files)} file(s)")
    return 0
