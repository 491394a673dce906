"""`feax compare RUN...`: several evaluation runs side by side in one Markdown table (the ablation table)."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "put several evaluation runs side by side in one Markdown table"
DESCRIPTION = """\
Each RUN is an evaluation folder written by `feax test` with the ResultsWriter callback
(summary.json or results.csv), a summary.json or a results.csv. One row per run: NC, DAC, TTC,
C, EP, PDMS, drivable-area and curvature violation rates (%), curvature violations per t0 speed
bucket (scenes), scored scenes.

example:
  feax compare runs/eps/evaluation runs/x0/evaluation --names eps x0 --out ablation.md --plots figs/
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("runs", nargs="+", help="evaluation folders, summary.json or results.csv files")
    parser.add_argument("--names", nargs="+", help="row names (default: each summary's name)")
    parser.add_argument("--out", help="also write the table to this Markdown file")
    parser.add_argument("--plots", help="folder for the PDMS subscore bars and speed-bucket bars of all runs")


def run(args: argparse.Namespace) -> int:
    from feax import evaluation as ev  # startup
    from feax.errors import FeaxError  # startup

    if args.names is not None and len(args.names) != len(args.runs):
        raise FeaxError(f"--names: {len(args.names)} names for {len(args.runs)} runs")
    summaries = []
    for r in args.runs:
        try:
            summaries.append(ev.load_summary(r))
        except (FileNotFoundError, ValueError) as exc:
            raise FeaxError(str(exc)) from exc
    names = args.names or _unique([s.get("name") or Path(r).name for s, r in zip(summaries, args.runs)], args.runs)
    table = ev.compare_markdown(summaries, names)
    print(table, end="")
    if args.out:
        from feax.io import write_text_atomic  # startup

        p = write_text_atomic(args.out, table)
        print(f"wrote {p}")
    if args.plots:
        from feax import viz  # startup

        folder = Path(args.plots)
        subs = {n: s["scores"] for n, s in zip(names, summaries)}
        buckets = {
            n: {b["bucket"]: b["curvature_violations"] for b in s["speed_buckets"]} for n, s in zip(names, summaries)
        }
        print(f"wrote {viz.save_png(folder / 'subscores.png', viz.plot_subscores(subs))}")
        print(f"wrote {viz.save_png(folder / 'speed_buckets.png', viz.plot_speed_buckets(buckets))}")
    return 0


def _unique(names: list[str], runs: list[str]) -> list[str]:
    """Run names, falling back to the given paths where two runs share a name."""
    if len(set(names)) == len(names):
        return names
    return [n if names.count(n) == 1 else r for n, r in zip(names, runs)]
