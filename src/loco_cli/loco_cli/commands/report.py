"""``loco report BAG --out DIR``: metrics.json and plots from any run's bag (offline, graph or replay).

A bag whose recorder died (no metadata.yaml, an MCAP without its footer) is first rebuilt as
`loco bag reindex` does, with one line saying so.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from loco_cli.commands.paths import output_directory

NAME = "report"
HELP = "compute metrics.json, report.md and (with --plots) the plots from a recorded bag"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=Path, help="bag directory (e.g. out/sec5_6/bag)")
    parser.add_argument(
        "--out", type=output_directory, required=True, help="directory for metrics.json and the PNG plots"
    )
    parser.add_argument(
        "--plots",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="also draw the PNG plots (default: not, as `loco offline` and `loco run`: metrics.json and report.md)",
    )


def run(args: argparse.Namespace) -> int:
    from loco_analysis.report import report
    from loco_bag.bag import ensure_readable

    reindexed = ensure_readable(args.bag)
    if reindexed is not None:
        print(f"{reindexed.line()} (its writer died before closing it)")
    result = report(args.bag, args.out, plots=args.plots, source=f"loco report {args.bag}")
    print(result.summary.table(), file=sys.stderr)  # stdout keeps the one-line result scripts read
    print(
        f"{result.metrics['scenario']}: {result.metrics['periods']} periods; wrote {args.out / 'metrics.json'}, "
        f"{result.path}"
    )
    return 0
