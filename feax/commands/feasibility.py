"""`feax feasibility`: the trajectory-space feasibility report of any planner's proposals.

One CSV row per (scene, proposal): ``token, proposal, bucket, max_abs_curvature,
curvature_violation, curvature_violation_physical, expert_curvature_violation,
expert_curvature_violation_physical, drivable_violation, min_corner_sdf_m``. Curvature comes
from the shared estimator with its default settings (float64) on the 8 planned poses: the
faithful flag (any point, the paper's definition) and the physical one (points slower than
0.5 m/s ignored), and the same two for the scene's expert; the drivable violation from the
exact polygon test of the 8 footprints; the minimum corner distance from the drivable SDF
(paper window, 0.2 m). The bucket is standstill (the expert moves < 0.5 m in 4 s), else the t0
speed bucket (0-2 / >= 2 m/s); the command prints the four numbers per bucket
(`feax.metrics.functional` defines each).
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

HELP = "feasibility report (curvature / drivable-area violations, corner SDF) of a proposals file"
FLOAT_COLUMNS = ("max_abs_curvature", "min_corner_sdf_m")  # a NaN there would read as a number
COLUMNS = (
    "token",
    "proposal",
    "bucket",
    "max_abs_curvature",
    "curvature_violation",
    "curvature_violation_physical",
    "expert_curvature_violation",
    "expert_curvature_violation_physical",
    "drivable_violation",
    "min_corner_sdf_m",
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenes",
        required=True,
        nargs="+",
        type=Path,
        help="scene files / shards / folders holding every token of the proposals",
    )
    parser.add_argument(
        "--proposals", required=True, type=Path, help="proposals .npz: tokens (S,), trajectories (S, K, 8, 3)"
    )
    parser.add_argument("--out", required=True, type=Path, help="output CSV")
    parser.add_argument("--batch-size", type=int, default=32, help="scenes per batch (default: %(default)s)")


def read_proposals(path: Path):
    """(tokens list[str], trajectories (S, K, 8, 3) float32) of a proposals file; finite and
    plausible poses only (`feax.data.proposals.implausible_proposals`)."""
    from feax.data.proposals import read_proposals as read  # startup

    tokens, traj = read(path, finite=True)
    return tokens, traj.astype("float32")


def feasibility_rows(scenes, trajectories, batch_size: int = 32) -> list[tuple]:
    """Report rows (:data:`COLUMNS` order) for scenes[i] with proposals trajectories[i] ((S, K, H, 3) array)."""
    import numpy as np  # startup
    import torch  # startup

    from feax.data.batch import collate_scenes  # startup
    from feax.geometry.boxes import ego_footprint  # startup
    from feax.geometry.curvature import curvature_profile  # startup
    from feax.geometry.sdf import (  # startup
        SDF_WINDOW,
        drivable_sdf_batch,
        sample_grid_per_item,  # startup
    )
    from feax.metrics.functional import (  # startup
        curvature_flags,
        drivable_violation,
        feasibility_bucket,
        feasibility_bucket_labels,
    )

    labels = feasibility_bucket_labels()
    rows = []
    for start in range(0, len(scenes), batch_size):
        chunk = scenes[start : start + batch_size]
        batch = collate_scenes(chunk)
        traj = torch.from_numpy(np.ascontiguousarray(trajectories[start : start + len(chunk)]))  # (b, K, H, 3)
        b, K, H, _ = traj.shape
        kmax = curvature_profile(traj).max_abs_kappa
        faithful, physical = curvature_flags(traj)
        exp_faithful, exp_physical = curvature_flags(batch.expert_future)
        bucket = feasibility_bucket(batch)
        drv = drivable_violation(traj, batch)
        corners = ego_footprint(traj).reshape(b * K, H * 4, 2)
        index = torch.arange(b).repeat_interleave(K)
        sdf = (
            sample_grid_per_item(drivable_sdf_batch(batch, SDF_WINDOW), corners, index, SDF_WINDOW).amin(-1).view(b, K)
        )
        for i, scene in enumerate(chunk):
            for k in range(K):
                rows.append(
                    (
                        scene.token,
                        k,
                        labels[int(bucket[i])],
                        float(kmax[i, k]),
                        int(faithful[i, k]),
                        int(physical[i, k]),
                        int(exp_faithful[i]),
                        int(exp_physical[i]),
                        int(drv[i, k]),
                        float(sdf[i, k]),
                    )
                )
    return rows


def write_csv(path: Path, rows: list[tuple]) -> None:
    """Atomic CSV write (temporary file, then rename), UTF-8; refuses a row with a non-finite
    value (a NaN in the report would read as a number)."""
    from feax.data.limits import clip_text  # startup
    from feax.errors import FeaxError  # startup
    from feax.io import atomic_open  # startup: feax.io imports torch

    for r in rows:
        bad = [c for i, c in enumerate(COLUMNS) if c in FLOAT_COLUMNS and not math.isfinite(r[i])]
        if bad:
            raise FeaxError(
                f"non-finite {', '.join(bad)} for token {clip_text(r[0])!r} proposal {r[1]} "
                "(no CSV written; please report this input)"
            )
    with atomic_open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([r[0], r[1], r[2], f"{r[3]:.6g}", *r[4:9], f"{r[9]:.4f}"])


def bucket_summary(rows: list[tuple]) -> list[tuple[str, int, list[float]]]:
    """(bucket, proposals, [faithful %, physical %, expert %, drivable %]) per bucket, then "all"."""
    from feax.metrics.functional import feasibility_bucket_labels  # startup

    out = []
    for name in [*feasibility_bucket_labels(), "all"]:
        sel = [r for r in rows if name == "all" or r[2] == name]
        n = len(sel)
        out.append((name, n, [100.0 * sum(r[c] for r in sel) / n if n else float("nan") for c in (4, 5, 6, 8)]))
    return out


def run(args: argparse.Namespace) -> int:
    from feax.data.limits import clip_text  # startup
    from feax.data.scene import iter_scenes  # startup
    from feax.errors import FeaxError  # startup

    if args.batch_size < 1:
        raise FeaxError(f"--batch-size must be >= 1, got {args.batch_size}")
    tokens, traj = read_proposals(args.proposals)
    wanted = set(tokens)
    try:
        found = {s.token: s for s in iter_scenes(args.scenes) if s.token in wanted}
    except FileNotFoundError as exc:
        raise FeaxError(str(exc)) from None
    missing = [t for t in tokens if t not in found]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise FeaxError(
            f"proposals file {args.proposals}: token {clip_text(missing[0])!r}{more} not found under --scenes {' '.join(map(str, args.scenes))}"
        )
    ordered = [found[t] for t in tokens]
    rows = feasibility_rows(ordered, traj, args.batch_size)
    write_csv(args.out, rows)
    print(f"{len(rows)} proposals of {len(tokens)} scenes -> {args.out}")
    print("bucket        proposals  curv. faithful %  curv. physical %  expert curv. %  DA viol. %")
    for name, n, (faithful, physical, expert, drivable) in bucket_summary(rows):
        print(f"{name:<12} {n:10d} {faithful:17.2f} {physical:17.2f} {expert:15.2f} {drivable:11.2f}")
    return 0
