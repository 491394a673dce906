"""`feax convert {navsim,commonroad}`: real datasets -> scene files (shared/specs/scene-format.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "convert NAVSIM/OpenScene logs + nuPlan maps or CommonRoad scenarios into scene files"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="source", required=True, metavar="SOURCE")

    nv = sub.add_parser(
        "navsim",
        help="OpenScene/NAVSIM log pickles + nuPlan GeoPackage maps (extra: navsim; unpickles the logs)",
        description=(
            "Convert OpenScene/NAVSIM logs and nuPlan maps into scene shards (docs/data.md). The logs are "
            "Python pickles (NAVSIM's format) and are unpickled, which executes any code a crafted log "
            "carries: convert only logs from a source you trust. This is the one feax reader that unpickles."
        ),
    )
    nv.add_argument(
        "--logs",
        required=True,
        type=Path,
        help="folder of log pickles, e.g. $OPENSCENE_DATA_ROOT/navsim_logs/test (unpickled: trusted files only)",
    )
    nv.add_argument(
        "--maps-root",
        required=True,
        type=Path,
        help="nuPlan map root ($NUPLAN_MAPS_ROOT) holding nuplan-maps-v1.0.json",
    )
    nv.add_argument(
        "--out", required=True, type=Path, help="output folder: one shard <log_name>.npz per log, plus reports"
    )
    nv.add_argument(
        "--scene-filter",
        type=Path,
        default=None,
        help="token list: a navsim split YAML (key 'tokens') or a text file, one token a line",
    )
    nv.add_argument(
        "--map-version", default="nuplan-maps-v1.0", help="name of the map version json (default: %(default)s)"
    )
    nv.add_argument(
        "--frame-interval",
        type=int,
        default=None,
        help="window stride in frames (navtest/navtrain 1, navmini 14; default: the filter's, else 1)",
    )
    nv.add_argument(
        "--allow-no-route",
        action="store_true",
        help="keep scenes whose current frame has no roadblock_ids (navsim drops them)",
    )
    nv.add_argument(
        "--allow-missing-annotations",
        action="store_true",
        help="convert frames without 'anns' with no agents (unfit for scoring)",
    )
    nv.add_argument("--workers", type=int, default=1, help="processes, one log at a time each")
    nv.add_argument("--overwrite", action="store_true", help="redo logs that already have a report")

    cr = sub.add_parser("commonroad", help="CommonRoad XML scenarios, recorded vehicles as ego (extra: commonroad)")
    cr.add_argument("inputs", nargs="+", type=Path, help="CommonRoad .xml files or folders of them")
    cr.add_argument(
        "--out", required=True, type=Path, help="output folder: one shard <scenario>.npz per file, plus reports"
    )
    cr.add_argument(
        "--stride", type=int, default=20, help="steps (0.1 s) between t0s of one ego (default: %(default)s)"
    )
    cr.add_argument(
        "--radius", type=float, default=100.0, help="half-size (m) of the square around the ego whose lanelets are kept"
    )
    cr.add_argument("--max-scenes-per-file", type=int, default=None)
    cr.add_argument("--workers", type=int, default=1)
    cr.add_argument("--overwrite", action="store_true", help="redo files that already have a report")


def _print_summary(result: dict, out: Path) -> None:
    print(
        f"converted {result['converted']} scenes into {out}"
        + (f" ({result['resumed']} units already done)" if result["resumed"] else "")
    )
    if result["skipped"]:
        reasons: dict[str, int] = {}
        for _, _, r in result["skipped"]:
            key = r.split(" at t =")[0]
            reasons[key] = reasons.get(key, 0) + 1
        print(f"skipped {len(result['skipped'])} scenes (all listed in {out / 'skipped.csv'}):")
        for r, n in sorted(reasons.items(), key=lambda kv: -kv[1])[:10]:
            print(f"  {n:6d}  {r}")
    if result.get("missing_tokens"):
        print(
            f"{len(result['missing_tokens'])} scene-filter tokens are in none of the logs (listed in {out / 'missing_tokens.txt'})"
        )
    for unit, err in result["errors"]:
        print(f"FAILED {unit}: {err}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    from feax.data.converters.common import run_conversion  # startup

    if args.source == "commonroad":
        from feax.data.converters.commonroad import convert_commonroad_file  # startup

        files = []
        for p in args.inputs:
            if p.is_dir():
                files.extend(sorted(p.glob("*.xml")))
            elif p.exists():
                files.append(p)
            else:
                raise FileNotFoundError(f"no such CommonRoad file or folder: {p}")
        if not files:
            raise FileNotFoundError(f"no .xml files in {', '.join(map(str, args.inputs))}")
        result = run_conversion(
            files,
            convert_commonroad_file,
            args.out,
            workers=args.workers,
            desc="commonroad",
            overwrite=args.overwrite,
            unit_name=lambda p: Path(p).stem,
            stride=args.stride,
            radius_m=args.radius,
            max_scenes=args.max_scenes_per_file,
        )
    else:
        from feax.data.converters.navsim import convert_navsim  # startup

        result = convert_navsim(
            logs=args.logs,
            maps_root=args.maps_root,
            out_dir=args.out,
            scene_filter=args.scene_filter,
            map_version=args.map_version,
            frame_interval=args.frame_interval,
            require_route=False if args.allow_no_route else None,
            allow_missing_annotations=args.allow_missing_annotations,
            workers=args.workers,
            overwrite=args.overwrite,
        )
    _print_summary(result, args.out)
    return 1 if result["errors"] or result["converted"] == 0 else 0
