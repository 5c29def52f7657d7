"""``loco offline SCENARIO --out DIR``: the whole run in one process, no ROS runtime."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from loco_cli.commands.paths import output_directory

NAME = "offline"
HELP = "run a scenario in one process (sim + estimator + controller) and write DIR/bag, metrics.json, report.md"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", type=Path, help="scenario file, e.g. config/scenarios/sec3_8.yaml")
    parser.add_argument(
        "--out", type=output_directory, required=True, help="output directory (must not hold a bag already)"
    )
    parser.add_argument(
        "--plots",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="also draw the PNG plots (default: not; `loco report DIR/bag --out DIR --plots` draws them later)",
    )


def run(args: argparse.Namespace) -> int:
    from loco_analysis.report import report
    from loco_offline.runs import run_offline

    started = time.perf_counter()
    bag = run_offline(args.scenario, args.out)
    result = report(bag, args.out, plots=args.plots, source="loco offline")
    metrics = result.metrics
    print(result.summary.table(), file=sys.stderr)  # stdout keeps the one-line result scripts read
    print(
        f"{metrics['scenario']}: {metrics['duration_s']:.1f} s simulated in {time.perf_counter() - started:.1f} s; "
        f"wrote {args.out / 'bag'}, {args.out / 'metrics.json'}, {result.path}"
    )
    return 0
