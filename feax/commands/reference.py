"""`feax reference DIR`: fill the PDM-Closed `reference_trajectory` into scene files (the metric-cache step)."""

from __future__ import annotations

import argparse
import multiprocessing
import multiprocessing.context
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from typing import Any

HELP = "compute the PDM-Closed reference_trajectory of scene files in place (parallel)"
DESCRIPTION = (
    "Run the PDM-Closed reference planner (shared/specs/pdms.md section 12) on every scene under "
    "the given files/folders that lacks a reference_trajectory (all of them with --overwrite) and "
    "rewrite each file atomically. Files are processed in parallel worker processes. A file listed "
    "in a dataset manifest (feax generate) gets its new sha256 recorded there, in steps that keep "
    "the dataset verifiable if the run is killed; temporaries a killed run left are removed first."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("paths", nargs="+", help="scene .npz files / shards / folders (searched recursively)")
    parser.add_argument("--workers", type=int, default=None, help="worker processes (default: CPU count)")
    parser.add_argument("--overwrite", action="store_true", help="recompute scenes that already have a reference")


def _worker_imports() -> tuple[Any, Any, Any, Any]:
    """What `compute_file` needs (torch and the planner, imported on first use: `--help` stays
    light), with torch on one intra-op thread; the parent calls it before its pool forks."""
    import torch  # startup

    from feax.data.scene import read_scene_file, scene_file_bytes  # startup
    from feax.data.shard_rewrite import shard_bytes_with_references  # startup
    from feax.scoring.pdm_closed import pdm_closed_trajectory  # startup

    torch.set_num_threads(1)
    return read_scene_file, scene_file_bytes, shard_bytes_with_references, pdm_closed_trajectory


def compute_file(path: str, overwrite: bool = False) -> tuple[str, int, bytes | None]:
    """The references of one file: (path, number of scenes computed, the file's new bytes or None
    when nothing was missing). Writes nothing (the caller commits, see `commit_file`)."""
    import numpy as np  # startup

    read_scene_file, scene_file_bytes, shard_bytes_with_references, pdm_closed_trajectory = _worker_imports()
    scenes, arrays = read_scene_file(path)
    todo = [i for i, s in enumerate(scenes) if overwrite or s.reference_trajectory is None]
    if not todo:
        return path, 0, None
    refs = pdm_closed_trajectory([scenes[i] for i in todo]).numpy().astype(np.float32)
    if arrays is None:  # a single-scene file
        scenes[0].reference_trajectory = refs[0]
        return path, 1, scene_file_bytes(scenes, False)
    # a shard: only its reference key changes (its other arrays were validated when read)
    all_refs = np.full((len(scenes), refs.shape[1], 3), np.nan, np.float32)
    for i, s in enumerate(scenes):
        if s.reference_trajectory is not None:
            all_refs[i] = s.reference_trajectory
    all_refs[todo] = refs
    return path, len(todo), shard_bytes_with_references(arrays, all_refs, source=path)


def commit_file(path: str, data: bytes) -> None:
    """Replace `path` by `data` atomically; a manifest listing it records the new sha256."""
    from feax.data.synthetic.manifest import replace_shard  # startup

    replace_shard(path, data)


def process_file(path: str, overwrite: bool = False) -> tuple[str, int]:
    """Fill the references of one file; returns (path, number of scenes computed)."""
    path, n, data = compute_file(path, overwrite)
    if data is not None:
        commit_file(path, data)
    return path, n


def _fork_context() -> multiprocessing.context.BaseContext | None:
    """'fork' where the platform has it (workers share the parent's imports), else the default."""
    if "fork" in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("fork")
    return None


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm  # startup

    from feax.data.scene import scene_files  # startup
    from feax.io import remove_stale_temporaries  # startup

    files = [str(f) for f in scene_files(args.paths)]
    if not files:
        print("no scene files found")
        return 1
    workers = args.workers or os.cpu_count() or 1
    if workers < 1:
        raise ValueError(f"feax reference: --workers must be >= 1, got {workers}")
    # a killed run leaves the temporaries of its atomic writes; this run rewrites these files
    stale = [t for f in files for t in remove_stale_temporaries(f)]
    if stale:
        print(f"removed {len(stale)} temporary file(s) left by an interrupted run")
    done = 0
    bar = tqdm(total=len(files), desc="reference", unit="file", disable=not sys.stderr.isatty())
    # workers compute; this process alone writes, so manifest updates never race
    if workers == 1 or len(files) == 1:
        results = map(compute_file, files, [args.overwrite] * len(files))
        for path, n, data in results:
            if data is not None:
                commit_file(path, data)
            done += n
            bar.update(1)
    else:
        # Imported here, before the pool forks, so the workers inherit torch and the planner
        # instead of importing them again each (about 2.5 CPU-s per worker). Nothing has run a
        # torch op yet, so no intra-op thread pool exists to be broken by the fork.
        _worker_imports()

        with ProcessPoolExecutor(max_workers=min(workers, len(files)), mp_context=_fork_context()) as pool:
            for path, n, data in pool.map(compute_file, files, [args.overwrite] * len(files)):
                if data is not None:
                    commit_file(path, data)
                done += n
                bar.update(1)
    bar.close()
    print(f"computed {done} PDM-Closed reference(s) in {len(files)} file(s)")
    return 0
