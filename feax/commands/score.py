"""`feax score`: score a proposals file (any planner) with the batched NAVSIM v1 PDM scorer."""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import Iterator

HELP = "score proposals (.npz) against scene files with the NAVSIM v1 PDM scorer -> CSV"
DESCRIPTION = (
    "Score a proposals file (tokens (S,), trajectories (S, K, 8, 3) in each scene's t0 rear-axle "
    "frame, optional names (S, K) or (K,); shared/specs/scene-format.md) with the batched NAVSIM v1 "
    "PDM scorer, and/or the expert (--expert) and PDM-Closed (--pdm-closed) baselines. Writes one CSV "
    "row per (scene, proposal): token, proposal (index; -1 expert, -2 pdm_closed), name, reference, "
    "nc, dac, ddc, ttc, ep, comfort, pdms, progress_m; the summary goes to stdout and to "
    "OUT.summary.json. Scenes without a stored reference_trajectory get PDM-Closed computed on the "
    "fly (about 0.01 s per scene); run `feax reference DIR` once to store them."
)
COLUMNS = ("token", "proposal", "name", "reference", "nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms", "progress_m")
SCORES = COLUMNS[4:]
EXPERT, PDM_CLOSED = -1, -2  # proposal index of the baseline rows
REFERENCES = ("stored", "pdm-closed", "expert")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenes", required=True, nargs="+", help="scene .npz files / shards / folders")
    parser.add_argument("--proposals", default=None, help="proposals .npz (tokens, trajectories, optional names)")
    parser.add_argument("--out", required=True, help="output CSV path (the summary goes next to it as .summary.json)")
    parser.add_argument(
        "--expert", action="store_true", help="also score each scene's expert_future (proposal -1, name 'expert')"
    )
    parser.add_argument(
        "--pdm-closed",
        action="store_true",
        help="also score the PDM-Closed reference itself (proposal -2, name 'pdm_closed')",
    )
    parser.add_argument(
        "--reference",
        choices=REFERENCES,
        default=None,
        help="what EP is normalised against: 'stored' (the scene's reference_trajectory; an error where "
        "missing), 'pdm-closed' (computed now for every scene), 'expert' (the logged future). "
        "Default: the stored reference where present, PDM-Closed computed for the others",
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
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch intra-op threads per process (default 1: more threads only help on an idle machine; "
        "use --workers for more cores)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=1,
        help="scoring processes, each with --threads threads (default 1; e.g. the number of free cores)",
    )


def load_proposals(path: str | Path):
    """Read and check a proposals file: (tokens list, (S, K, 8, 3) float array). Errors name the file."""
    from feax.data.proposals import read_proposals  # startup

    return read_proposals(path)


def load_names(path: str | Path, shape: tuple[int, int]) -> list[list[str]] | None:
    """The optional `names` of a proposals file as (S, K) strings (a (K,) array applies to every scene)."""
    import numpy as np  # startup

    from feax.data.proposals import ProposalsFormatError  # startup

    with np.load(path, allow_pickle=False) as z:
        if "names" not in z.files:
            return None
        names = np.asarray(z["names"])
    S, K = shape
    if names.shape == (K,):
        names = np.broadcast_to(names, (S, K))
    if names.shape != (S, K):
        raise ProposalsFormatError(
            f"proposals file {path}: 'names' must be (K={K},) or (S={S}, K={K}), got {names.shape}"
        )
    return [[str(n) for n in row] for row in names]


class _Progress:
    """Progress for batches: a bar on a terminal, else a line every 10 % or 30 s on stderr."""

    def __init__(self, total: int, what: str) -> None:
        self.total, self.done, self.what = total, 0, what
        self.t0 = self.last_t = time.monotonic()
        self.last_frac = 0.0
        self.bar = None
        if sys.stderr.isatty():
            from tqdm import tqdm  # startup

            self.bar = tqdm(total=total, desc=what, unit="scene")

    def update(self, n: int) -> None:
        self.done += n
        if self.bar is not None:
            self.bar.update(n)
            return
        now, frac = time.monotonic(), self.done / max(self.total, 1)
        if frac - self.last_frac >= 0.1 or now - self.last_t >= 30.0 or self.done == self.total:
            print(
                f"{self.what}: {self.done}/{self.total} scenes ({100 * frac:.0f} %), {now - self.t0:.0f} s",
                file=sys.stderr,
            )
            self.last_t, self.last_frac = now, frac

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _score_batch(task: tuple) -> tuple[list[dict], int, int]:
    """Score one batch of scenes; returns (rows, failed proposals, PDM-Closed references computed)."""
    import numpy as np  # startup
    import torch  # startup

    from feax.data.batch import collate_scenes  # startup
    from feax.scoring import PDMScorer  # startup
    from feax.scoring.simulator import proposal_reference_poses  # startup

    scenes, traj, names, opts = task
    scorer = PDMScorer(dtype=opts["dtype"], nan_policy=opts["nan_policy"])
    batch = collate_scenes(scenes)
    B = len(scenes)
    stored = batch.has_reference.bool()
    choice = opts["reference"]
    computed = 0
    pdm = None
    if opts["pdm_closed"] and choice == "expert":
        computed = int((~stored).sum())
        pdm = scorer.reference_poses(batch)  # the PDM-Closed row still scores PDM-Closed's poses
    if choice == "expert":
        exp41 = proposal_reference_poses(batch.expert_future.double())  # (B, 41, 3) at 0 .. 4 s
        ref = torch.cat([exp41, exp41[:, -1:].expand(B, 10, 3)], 1)  # held for 4 .. 5 s (never scored)
        kinds = ["expert"] * B
    else:
        if choice == "pdm-closed":
            batch = batch.replace(has_reference=torch.zeros(B, dtype=torch.bool))
        computed = int((~batch.has_reference.bool()).sum())
        ref = scorer.reference_poses(batch)
        kinds = ["stored" if (bool(stored[b]) and choice != "pdm-closed") else "pdm-closed" for b in range(B)]
    batch = batch.replace(reference_trajectory=ref, has_reference=torch.ones(B, dtype=torch.bool))
    parts: list = []
    labels: list[tuple[int, str | None]] = []
    if traj is not None:
        parts.append(torch.from_numpy(np.ascontiguousarray(traj)))
        labels += [(k, None) for k in range(traj.shape[1])]
    if opts["expert"]:
        parts.append(batch.expert_future[:, None])
        labels.append((EXPERT, "expert"))
    if opts["pdm_closed"]:
        pdm = ref if pdm is None else pdm
        parts.append(pdm[:, 5:41:5][:, None])  # the PDM-Closed reference's own poses at 0.5 .. 4.0 s
        labels.append((PDM_CLOSED, "pdm_closed"))
    props = torch.cat([p.to(torch.float64) for p in parts], 1)
    res = scorer.score(batch, props)
    cols = {k: getattr(res, k).cpu().double().tolist() for k in SCORES}  # (B, G) nested lists of floats
    rows = []
    for b, scene in enumerate(scenes):
        for g, (idx, label) in enumerate(labels):
            name = label if label is not None else (names[b][idx] if names is not None else "")
            row = {"token": scene.token, "proposal": idx, "name": name, "reference": kinds[b]}
            row.update({k: cols[k][b][g] for k in SCORES})
            rows.append(row)
    return rows, int(res.failed.sum()), computed


def _init_worker(threads: int) -> None:
    import torch  # startup

    torch.set_num_threads(threads)


def run(args: argparse.Namespace) -> int:
    import numpy as np  # startup
    import torch  # startup

    from feax.data.limits import clip_text  # startup
    from feax.data.proposals import implausible_proposals  # startup
    from feax.data.scene import load_scenes  # startup
    from feax.errors import FeaxError  # startup

    if args.threads < 1:
        raise FeaxError(f"feax score: --threads must be >= 1, got {args.threads}")
    if args.workers < 1:
        raise FeaxError(f"feax score: --workers must be >= 1, got {args.workers}")
    if args.proposals is None and not (args.expert or args.pdm_closed):
        raise FeaxError("feax score: give --proposals FILE and/or --expert / --pdm-closed")
    if args.batch_size < 1:
        raise FeaxError(f"feax score: --batch-size must be >= 1, got {args.batch_size}")
    torch.set_num_threads(args.threads)
    scenes = {}
    for s in load_scenes(args.scenes):
        if s.token in scenes:
            raise FeaxError(f"feax score: scene token {s.token!r} appears in more than one scene file")
        scenes[s.token] = s
    if not scenes:
        raise FeaxError(f"feax score: no scenes found under {' '.join(args.scenes)}")
    names = None
    if args.proposals is not None:
        tokens, traj = load_proposals(args.proposals)
        names = load_names(args.proposals, traj.shape[:2])
        missing = [t for t in tokens if t not in scenes]
        if missing:
            more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
            raise FeaxError(f"feax score: proposals token {clip_text(missing[0])!r} is not in the scenes{more}")
        # NaN / inf, or poses no planner means (1e30 m away): an error, or failed rows scored 0
        implausible = implausible_proposals(traj)
        if args.nan_policy == "raise":
            bad = implausible.any(1)
            if bad.any():
                i = int(np.nonzero(bad)[0][0])
                raise FeaxError(
                    f"feax score: proposals for token {clip_text(tokens[i])!r} contain NaN/inf or implausible poses "
                    f"({int(bad.sum())} scene(s)); use --nan-policy fail to score them 0"
                )
        elif implausible.any():
            traj = np.where(implausible[:, :, None, None], np.nan, traj)  # the scorer fails non-finite proposals
    else:
        tokens, traj = list(scenes), None
    without = sum(scenes[t].reference_trajectory is None for t in tokens)
    reference = args.reference
    if reference == "stored" and without:
        first = next(t for t in tokens if scenes[t].reference_trajectory is None)
        raise FeaxError(
            f"feax score: --reference stored, but {without} scene(s) have no reference_trajectory "
            f"(first: {first!r}); run `feax reference DIR` first, or use --reference pdm-closed"
        )
    n_compute = len(tokens) if reference == "pdm-closed" else (without if reference is None else 0)
    if reference == "expert" and args.pdm_closed:
        n_compute = without
    if n_compute:
        print(
            f"feax score: computing PDM-Closed references for {n_compute} scene(s)"
            + (" without a stored one (store them once with `feax reference DIR`)" if reference is None else ""),
            file=sys.stderr,
        )
    opts = {
        "dtype": args.dtype,
        "nan_policy": args.nan_policy,
        "reference": reference,
        "expert": args.expert,
        "pdm_closed": args.pdm_closed,
    }
    bs = args.batch_size
    tasks = [
        (
            [scenes[t] for t in tokens[i : i + bs]],
            None if traj is None else traj[i : i + bs],
            None if names is None else names[i : i + bs],
            opts,
        )
        for i in range(0, len(tokens), bs)
    ]
    progress = _Progress(len(tokens), "score")
    rows: list[dict] = []
    failed = 0
    if args.workers == 1 or len(tasks) == 1:
        results: Iterator[tuple[list[dict], int, int]] = map(_score_batch, tasks)
    else:
        from concurrent.futures import ProcessPoolExecutor  # startup

        pool = ProcessPoolExecutor(
            max_workers=min(args.workers, len(tasks)), initializer=_init_worker, initargs=(args.threads,)
        )
        results = pool.map(_score_batch, tasks)
    try:
        for task, (part, nfail, _) in zip(tasks, results):
            rows.extend(part)
            failed += nfail
            progress.update(len(task[0]))
    finally:
        progress.close()
        if args.workers > 1 and len(tasks) > 1:
            pool.shutdown()
    for r in rows:  # never a NaN in the CSV: a non-finite score is a bug to report, not a number
        bad_cols = [k for k in SCORES if not math.isfinite(r[k])]
        if bad_cols:
            raise FeaxError(
                f"feax score: non-finite {', '.join(bad_cols)} for token {clip_text(r['token'])!r} proposal "
                f"{r['proposal']} (no CSV written; please report this input)"
            )
    out = Path(args.out)
    _write_csv(out, rows)
    summary = _summary(rows)
    _write_summary(out, summary, failed, n_compute, reference)
    _print_summary(summary, failed, out, len(rows))
    return 0


def _write_csv(out: Path, rows: list[dict]) -> None:
    import csv  # startup

    from feax.io import atomic_open  # startup: feax.io imports torch

    with atomic_open(out, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(COLUMNS))
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})


def _summary(rows: list[dict]) -> dict[str, dict]:
    groups: dict[str, list[dict]] = {}
    for r in rows:
        key = r["name"] if r["proposal"] in (EXPERT, PDM_CLOSED) else "proposals"
        groups.setdefault(key, []).append(r)
    out = {}
    for key, rs in groups.items():
        out[key] = {"n": len(rs), **{n: sum(r[n] for r in rs) / len(rs) for n in SCORES if n != "progress_m"}}
    return out


def summary_path(out: Path) -> Path:
    """Where the JSON summary of a CSV goes: OUT.summary.json next to it."""
    return out.with_name(out.stem + ".summary.json")


def _write_summary(out: Path, summary: dict, failed: int, computed: int, reference: str | None) -> None:
    import json  # startup

    from feax.io import atomic_open  # startup: feax.io imports torch

    doc = {
        "csv": out.name,
        "reference": reference or "stored, else pdm-closed",
        "pdm_closed_computed": computed,
        "failed_proposals": failed,
        "groups": {k: {n: (v if math.isfinite(v) else None) for n, v in g.items()} for k, g in summary.items()},
    }
    with atomic_open(summary_path(out), "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1)
        fh.write(os.linesep)


def _print_summary(summary: dict, failed: int, out: Path, n_rows: int) -> None:
    print(f"wrote {n_rows} rows to {out}" + (f" ({failed} non-finite proposal(s) scored 0)" if failed else ""))
    names = ("nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms")
    print(f"{'':<10} {'n':>6} " + " ".join(f"{n:>7}" for n in names))
    for key, g in summary.items():
        vals = " ".join(f"{g[n]:7.4f}" if math.isfinite(g[n]) else "    nan" for n in names)
        print(f"{key:<10} {g['n']:>6} " + vals)
