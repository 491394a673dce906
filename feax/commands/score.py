"""`feax score`: score a proposals file (any planner) with the batched NAVSIM v1 PDM scorer."""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

HELP = "score proposals (.npz) against scene files with the NAVSIM v1 PDM scorer -> CSV"
DESCRIPTION = (
    "Score a proposals file (tokens (S,), trajectories (S, K, 8, 3) in each scene's t0 rear-axle "
    "frame; shared/specs/scene-format.md) with the batched NAVSIM v1 PDM scorer, and/or the expert "
    "(--expert) and PDM-Closed (--pdm-closed) baselines. Writes one CSV row per (scene, proposal): "
    "token, proposal, nc, dac, ddc, ttc, ep, comfort, pdms, progress_m."
)
COLUMNS = ("token", "proposal", "nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms", "progress_m")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenes", required=True, nargs="+", help="scene .npz files / shards / folders")
    parser.add_argument("--proposals", default=None, help="proposals .npz (tokens, trajectories)")
    parser.add_argument("--out", required=True, help="output CSV path")
    parser.add_argument(
        "--expert", action="store_true", help="also score each scene's expert_future (proposal 'expert')"
    )
    parser.add_argument(
        "--pdm-closed", action="store_true", help="also score the PDM-Closed reference itself (proposal 'pdm_closed')"
    )
    parser.add_argument("--batch-size", type=int, default=64, help="scenes per scoring batch (default 64)")
    parser.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    parser.add_argument(
        "--nan-policy",
        choices=("raise", "fail"),
        default="raise",
        help="non-finite or implausible proposals (NaN / inf, over 1 km away, headings beyond 2 pi): "
        "error (default) or score 0 (rows counted as failed)",
    )
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")


def load_proposals(path: str | Path):
    """Read and check a proposals file: (tokens list, (S, K, 8, 3) float array). Errors name the file."""
    from feax.data.proposals import read_proposals  # startup

    return read_proposals(path)


def run(args: argparse.Namespace) -> int:
    import numpy as np  # startup
    import torch  # startup
    from tqdm import tqdm  # startup

    from feax.data.batch import collate_scenes  # startup
    from feax.data.limits import clip_text  # startup
    from feax.data.proposals import implausible_proposals  # startup
    from feax.data.scene import load_scenes  # startup
    from feax.errors import FeaxError  # startup
    from feax.io import atomic_open  # startup
    from feax.scoring import PDMScorer  # startup

    if args.threads:
        torch.set_num_threads(args.threads)
    if args.proposals is None and not (args.expert or args.pdm_closed):
        raise ValueError("feax score: give --proposals FILE and/or --expert / --pdm-closed")
    if args.batch_size < 1:
        raise ValueError(f"feax score: --batch-size must be >= 1, got {args.batch_size}")
    scenes = {}
    for s in load_scenes(args.scenes):
        if s.token in scenes:
            raise ValueError(f"feax score: scene token {s.token!r} appears in more than one scene file")
        scenes[s.token] = s
    if not scenes:
        raise ValueError(f"feax score: no scenes found under {' '.join(args.scenes)}")
    if args.proposals is not None:
        tokens, traj = load_proposals(args.proposals)
        missing = [t for t in tokens if t not in scenes]
        if missing:
            more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
            raise ValueError(f"feax score: proposals token {missing[0]!r} is not in the scenes{more}")
        # NaN / inf, or poses no planner means (1e30 m away): an error, or failed rows scored 0
        implausible = implausible_proposals(traj)
        if args.nan_policy == "raise":
            bad = implausible.any(1)
            if bad.any():
                i = int(np.nonzero(bad)[0][0])
                raise ValueError(
                    f"feax score: proposals for token {clip_text(tokens[i])!r} contain NaN/inf or implausible poses "
                    f"({int(bad.sum())} scene(s)); use --nan-policy fail to score them 0"
                )
        elif implausible.any():
            traj = np.where(implausible[:, :, None, None], np.nan, traj)  # the scorer fails non-finite proposals
    else:
        tokens, traj = list(scenes), None
    scorer = PDMScorer(dtype=args.dtype, nan_policy=args.nan_policy)
    rows: list[dict] = []
    failed = 0
    for start in tqdm(
        range(0, len(tokens), args.batch_size), desc="score", unit="batch", disable=not sys.stderr.isatty()
    ):
        toks = tokens[start : start + args.batch_size]
        batch = collate_scenes([scenes[t] for t in toks])
        ref = scorer.reference_poses(batch)
        batch = batch.replace(reference_trajectory=ref, has_reference=torch.ones(len(toks), dtype=torch.bool))
        parts, labels = [], []
        if traj is not None:
            parts.append(torch.from_numpy(np.ascontiguousarray(traj[start : start + args.batch_size])))
            labels += [str(k) for k in range(traj.shape[1])]
        if args.expert:
            parts.append(batch.expert_future[:, None])
            labels.append("expert")
        if args.pdm_closed:
            parts.append(ref[:, 5:41:5][:, None])  # the reference's own poses at 0.5 .. 4.0 s
            labels.append("pdm_closed")
        props = torch.cat([p.to(torch.float64) for p in parts], 1)
        res = scorer.score(batch, props)
        failed += int(res.failed.sum())
        cols = {k: getattr(res, k).cpu().numpy() for k in COLUMNS[2:]}
        for b, tok in enumerate(toks):
            for g, lab in enumerate(labels):
                row = {"token": tok, "proposal": lab}
                row.update({k: float(cols[k][b, g]) for k in COLUMNS[2:]})
                rows.append(row)
    for r in rows:  # never a NaN in the CSV: a non-finite score is a bug to report, not a number
        bad_cols = [k for k in COLUMNS[2:] if not math.isfinite(r[k])]
        if bad_cols:
            raise FeaxError(
                f"feax score: non-finite {', '.join(bad_cols)} for token {clip_text(r['token'])!r} proposal "
                f"{r['proposal']} (no CSV written; please report this input)"
            )
    out = Path(args.out)
    with atomic_open(out, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(COLUMNS))
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})
    _summary(rows, failed, out)
    return 0


def _summary(rows: list[dict], failed: int, out: Path) -> None:
    groups: dict[str, list[dict]] = {}
    for r in rows:
        key = r["proposal"] if r["proposal"] in ("expert", "pdm_closed") else "proposals"
        groups.setdefault(key, []).append(r)
    print(f"wrote {len(rows)} rows to {out}" + (f" ({failed} non-finite proposal(s) scored 0)" if failed else ""))
    names = ("nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms")
    print(f"{'':<10} {'n':>6} " + " ".join(f"{n:>7}" for n in names))
    for key, rs in groups.items():
        means = [sum(r[n] for r in rs) / len(rs) for n in names]
        print(f"{key:<10} {len(rs):>6} " + " ".join(f"{m:7.4f}" if math.isfinite(m) else "    nan" for m in means))
