"""`feax curves RUN...`: learning curves (validation metrics per epoch) of training runs as a plot and a table."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "learning curves (val PDMS per epoch, ...) of training runs: PNG plot + Markdown table"
DESCRIPTION = """\
Each RUN is a training run's version folder (runs/il/version_0) or its metrics.csv, as
Lightning's CSVLogger writes it during `feax fit`. Draws every --metric of every run against
the epoch (1 = the validation after the first epoch) or the optimizer step, prints the values
as a Markdown table and writes the plot (and, with --table, the table) atomically.

examples:
  feax curves runs/il_long/version_0 --percent --out docs/figures/il_long_val_pdms.png
  feax curves runs/il/version_0 runs/il_long/version_0 --names default long --metric val/pdms val/dac
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("runs", nargs="+", help="version folders or metrics.csv files")
    parser.add_argument("--metric", nargs="+", default=["val/pdms"], help="metric columns (default val/pdms)")
    parser.add_argument("--names", nargs="+", help="run names (default: each run's path)")
    parser.add_argument("--x", choices=("epoch", "step"), default="epoch", help="x axis (default epoch)")
    parser.add_argument("--percent", action="store_true", help="draw and print values x 100 (PDMS and rates in %%)")
    parser.add_argument("--out", default="curves.png", help="PNG to write (default ./curves.png)")
    parser.add_argument("--table", help="also write the Markdown table to this file")
    parser.add_argument("--title", help="plot title (default: the metric names)")


def run(args: argparse.Namespace) -> int:
    from feax.errors import FeaxError  # startup
    from feax.evaluation.curves import curves_markdown, read_curve  # startup

    if args.names is not None and len(args.names) != len(args.runs):
        raise FeaxError(f"--names: {len(args.names)} names for {len(args.runs)} runs")
    names = args.names or [str(r) for r in args.runs]
    curves = {}
    for name, path in zip(names, args.runs):
        for metric in args.metric:
            label = name if len(args.metric) == 1 else (metric if len(args.runs) == 1 else f"{name} {metric}")
            try:
                curves[label] = read_curve(path, metric)
            except (FileNotFoundError, ValueError) as exc:
                raise FeaxError(str(exc)) from exc
    scale = 100.0 if args.percent else 1.0
    table = curves_markdown(curves, scale=scale, digits=2 if args.percent else 4)
    print(table, end="")

    from feax import viz  # startup
    from feax.io import write_text_atomic  # startup

    series = {label: ((c.epoch + 1) if args.x == "epoch" else c.step, scale * c.value) for label, c in curves.items()}
    img = viz.plot_lines(
        series,
        title=args.title or ", ".join(args.metric),
        xlabel="epoch" if args.x == "epoch" else "optimizer step",
        ylabel=(", ".join(args.metric) + (" (%)" if args.percent else "")),
        integer_x=args.x == "epoch",
    )
    print(f"wrote {viz.save_png(Path(args.out), img)}")
    if args.table:
        print(f"wrote {write_text_atomic(args.table, table)}")
    return 0
