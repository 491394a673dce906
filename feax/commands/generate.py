"""`feax generate`: write the synthetic benchmark (splits of shards, manifest, stats, report)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

HELP = "generate the synthetic driving benchmark (train / val / test / test-hard shards)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from feax.data.synthetic.generate import (  # startup
        DEFAULT_REFERENCE_SPLITS,
        DEFAULT_SIZES,
        REFERENCE_CPU_S,
    )

    parser.add_argument(
        "--out",
        default=None,
        help="dataset folder (default: $FEAX_DATA or ~/.cache/feax/synthetic-v<generator version>)",
    )
    parser.add_argument("--train", type=int, default=DEFAULT_SIZES["train"], help="train scenes (default %(default)s)")
    parser.add_argument("--val", type=int, default=DEFAULT_SIZES["val"], help="validation scenes (default %(default)s)")
    parser.add_argument("--test", type=int, default=DEFAULT_SIZES["test"], help="test scenes (default %(default)s)")
    parser.add_argument(
        "--test-hard",
        type=int,
        default=DEFAULT_SIZES["test-hard"],
        dest="test_hard",
        help="held-out hard scenes: tighter turns, narrower lanes, denser traffic (default %(default)s)",
    )
    parser.add_argument("--seed", type=int, default=0, help="master seed: same seed, same bytes (default %(default)s)")
    parser.add_argument("--shard-size", type=int, default=250, help="scenes per shard file (default %(default)s)")
    parser.add_argument("--workers", type=int, default=None, help="worker processes (default: all CPUs)")
    parser.add_argument(
        "--reference-splits",
        default=",".join(DEFAULT_REFERENCE_SPLITS),
        help="comma-separated splits that get the PDM-Closed reference at generation, or 'none' / 'all' "
        f"(default %(default)s; ~{REFERENCE_CPU_S} CPU-s per scene)",
    )
    parser.add_argument(
        "--curvature-filter",
        choices=("off", "faithful"),
        default="off",
        dest="curvature_filter",
        help="reject experts that break the adaptive curvature bound (faithful: the paper's definition, float64) "
        "or keep every expert as NAVSIM does (default %(default)s; docs/synthetic.md)",
    )
    parser.add_argument(
        "--report", action="store_true", help="write and print the dataset report (distributions, BEV PNGs)"
    )
    parser.add_argument(
        "--report-splits", default="train,test,test-hard", help="splits the report covers (default %(default)s)"
    )
    parser.add_argument(
        "--pictures", type=int, default=3, help="BEV pictures per scene type in the report (default %(default)s)"
    )
    parser.add_argument(
        "--compare",
        default=None,
        metavar="DIR",
        help="a folder of (real) scene files: the report compares each report split with it (map, traffic, ego "
        "statistics; written to report/<split>/compare.md and .json)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from feax.data.datamodule import default_data_root  # startup
    from feax.data.synthetic.generate import (  # startup
        generate_dataset,
        generation_plan,
        rejection_summary,
    )
    from feax.data.synthetic.manifest import SPLITS, DatasetIntegrityError  # startup

    out = Path(args.out).expanduser() if args.out else default_data_root()
    if args.compare is not None and not Path(args.compare).is_dir():
        print(f"feax generate: --compare {args.compare}: no such folder (give a folder of scene files)")
        return 2
    sizes = {"train": args.train, "val": args.val, "test": args.test, "test-hard": args.test_hard}
    for k, v in sizes.items():
        if v < 0:
            print(f"feax generate: --{k} must be >= 0, got {v}")
            return 2
    if args.shard_size < 1:
        print(f"feax generate: --shard-size must be >= 1, got {args.shard_size}")
        return 2
    spec = args.reference_splits.strip().lower()
    ref = (
        []
        if spec in ("", "none")
        else (list(SPLITS) if spec == "all" else [s.strip() for s in args.reference_splits.split(",") if s.strip()])
    )
    unknown = [s for s in ref if s not in SPLITS]
    if unknown:
        print(f"feax generate: --reference-splits: unknown split(s) {unknown}; splits are {', '.join(SPLITS)}")
        return 2
    plan = generation_plan(out, sizes, args.seed, args.shard_size, ref, args.workers, skip_hint=False)
    if plan:  # empty for a finished folder, which is only read (e.g. for --report / --compare)
        print(plan, flush=True)
    t0 = time.perf_counter()
    try:
        man = generate_dataset(
            out,
            sizes,
            seed=args.seed,
            shard_size=args.shard_size,
            workers=args.workers,
            progress=not args.no_progress,
            reference_splits=ref,
            curvature_filter=args.curvature_filter,
        )
    except DatasetIntegrityError as exc:
        print(f"feax generate: {exc}")
        return 1
    dt = time.perf_counter() - t0
    counts = man.counts()
    rej = rejection_summary(man)
    print(f"wrote {out}: " + ", ".join(f"{s} {counts.get(s, 0)}" for s in man.planned) + f" scenes in {dt:.1f} s")
    print(
        f"rejected drafts: {rej['rejected']} of {rej['drafts']} ({rej['rate_percent']:.1f} %): "
        + (", ".join(f"{k} {v}" for k, v in sorted(rej["reasons"].items())) or "none")
    )
    real = None
    if args.compare is not None:
        from feax.data.scene import load_scenes  # startup
        from feax.data.synthetic.compare import measure  # startup

        real_scenes = load_scenes(args.compare)
        if not real_scenes:
            print(f"feax generate: --compare {args.compare}: no scene files there")
            return 2
        real = measure(real_scenes)
    if args.report or real is not None:
        from feax.data.scene import read_scenes  # startup
        from feax.data.synthetic.compare import format_comparison, gaps  # startup
        from feax.data.synthetic.compare import measure as measure_split  # startup
        from feax.data.synthetic.report import build_report, format_report  # startup

        for split in [s.strip() for s in args.report_splits.split(",") if s.strip()]:
            if split not in man.shards or not man.shards[split]:
                continue
            scenes = [sc for e in man.shards[split] for sc in read_scenes(out / e.file)]
            rep = build_report(
                scenes,
                out / "report" / split,
                pictures_per_type=args.pictures,
                rejections=rejection_summary(man, split),
            )
            print()
            print(format_report(rep).replace("# Dataset report", f"# Dataset report: {split}"))
            print(f"(pictures and report.json in {out / 'report' / split})")
            if real is not None:
                syn = measure_split(scenes)
                table = format_comparison(syn, real, (f"synthetic {split} ({len(scenes)})", f"{args.compare}"))
                (out / "report" / split / "compare.md").write_text(table + "\n", encoding="utf-8")
                (out / "report" / split / "compare.json").write_text(
                    json.dumps(
                        {"synthetic": syn, "real": real, "compare": str(args.compare), "gaps": gaps(syn, real)},
                        indent=1,
                    )
                    + "\n",
                    encoding="utf-8",
                )
                print()
                print(f"# Synthetic {split} against {args.compare}")
                print()
                print(table)
                print(
                    "(gap: the real median lies outside the synthetic 5-95 % range; docs/synthetic.md says which gaps are closed and why the others stay)"
                )
    return 0
