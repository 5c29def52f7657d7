"""``loco compare SCENARIO --out DIR``: every controller on the same scenario and seed, one table."""

from __future__ import annotations

import argparse
from pathlib import Path

from loco_cli.commands.paths import output_directory

NAME = "compare"
HELP = (
    "run every controller (none, rule_based, pi_constant, pi_single_curve, seed, robust) on one scenario; table in DIR"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", type=Path, help="scenario file, e.g. config/scenarios/sec5_6.yaml")
    parser.add_argument(
        "--out", type=output_directory, required=True, help="output directory: one run per controller + table"
    )
    parser.add_argument("--plots", action="store_true", help="also write each run's plots")


def run(args: argparse.Namespace) -> int:
    from loco_analysis.comparison import compare_controllers

    table = compare_controllers(args.scenario, args.out, plots=args.plots)
    print(table)
    print(f"wrote {args.out / 'comparison.md'} and {args.out / 'comparison.json'}")
    return 0
