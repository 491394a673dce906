"""`feax feasibility`: the trajectory-space feasibility report of any planner's proposals.

One CSV row per (scene, proposal): ``token, proposal, max_abs_curvature, curvature_violation,
drivable_violation, min_corner_sdf_m``. Curvature comes from the shared estimator with its
default settings on the 8 planned poses; the drivable violation from the exact polygon test
of the 8 footprints; the minimum corner distance from the drivable SDF (paper window, 0.2 m).
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

HELP = "feasibility report (curvature / drivable-area violations, corner SDF) of a proposals file"
COLUMNS = ("token", "proposal", "max_abs_curvature", "curvature_violation", "drivable_violation", "min_corner_sdf_m")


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
    """Report rows for scenes[i] with proposals trajectories[i] ((S, K, H, 3) array)."""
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
    from feax.metrics.violations import drivable_violation  # startup

    rows = []
    for start in range(0, len(scenes), batch_size):
        chunk = scenes[start : start + batch_size]
        batch = collate_scenes(chunk)
        traj = torch.from_numpy(np.ascontiguousarray(trajectories[start : start + len(chunk)]))  # (b, K, H, 3)
        b, K, H, _ = traj.shape
        prof = curvature_profile(traj)
        drv = drivable_violation(traj, batch)
        corners = ego_footprint(traj).reshape(b * K, H * 4, 2)
        index = torch.arange(b).repeat_interleave(K)
        sdf = (
            sample_grid_per_item(drivable_sdf_batch(batch, SDF_WINDOW), corners, index, SDF_WINDOW).amin(-1).view(b, K)
        )
        kmax = prof.max_abs_kappa
        for i, scene in enumerate(chunk):
            for k in range(K):
                rows.append(
                    (scene.token, k, float(kmax[i, k]), int(prof.violation[i, k]), int(drv[i, k]), float(sdf[i, k]))
                )
    return rows


def write_csv(path: Path, rows: list[tuple]) -> None:
    """Atomic CSV write (temporary file, then rename), UTF-8; refuses a row with a non-finite
    value (a NaN in the report would read as a number)."""
    from feax.data.limits import clip_text  # startup
    from feax.errors import FeaxError  # startup
    from feax.io import atomic_open  # startup: feax.io imports torch

    for r in rows:
        bad = [COLUMNS[i] for i in (2, 5) if not math.isfinite(r[i])]
        if bad:
            raise FeaxError(
                f"non-finite {', '.join(bad)} for token {clip_text(r[0])!r} proposal {r[1]} "
                "(no CSV written; please report this input)"
            )
    with atomic_open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([r[0], r[1], f"{r[2]:.6g}", r[3], r[4], f"{r[5]:.4f}"])


def run(args: argparse.Namespace) -> int:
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
            f"proposals file {args.proposals}: token {missing[0]!r}{more} not found under --scenes {' '.join(map(str, args.scenes))}"
        )
    ordered = [found[t] for t in tokens]
    rows = feasibility_rows(ordered, traj, args.batch_size)
    write_csv(args.out, rows)
    n = len(rows)
    curv = sum(r[3] for r in rows)
    drv = sum(r[4] for r in rows)
    print(
        f"{n} proposals of {len(tokens)} scenes: curvature violations {curv} ({100 * curv / max(n, 1):.2f} %), drivable-area violations {drv} ({100 * drv / max(n, 1):.2f} %) -> {args.out}"
    )
    # the paper's split by t0 ego speed
    speed = {s.token: float((s.ego_velocity.astype(float) ** 2).sum() ** 0.5) for s in ordered}
    for name, keep in (("0-2 m/s", lambda v: v < 2.0), (">=2 m/s", lambda v: v >= 2.0)):
        sel = [r for r in rows if keep(speed[r[0]])]
        print(
            f"  t0 speed {name:<8} {len(sel):6d} proposals, curvature violations {sum(r[3] for r in sel)}, drivable-area violations {sum(r[4] for r in sel)}"
        )
    return 0
