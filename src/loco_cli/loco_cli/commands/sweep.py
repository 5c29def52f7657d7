"""``loco sweep SPEC --out DIR``: a robustness sweep of offline closed loops on Dask; results, report, plots."""

from __future__ import annotations

import argparse
from pathlib import Path

from loco_cli.commands.paths import output_directory, positive_count

NAME = "sweep"
HELP = (
    "robustness sweep: many offline closed loops on Dask (local cluster or --scheduler); DIR/results.jsonl, report.md"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", type=Path, help="sweep file, e.g. config/sweeps/robustness.yaml")
    parser.add_argument(
        "--out", type=output_directory, required=True, help="output directory (results.jsonl, report.md, plots/)"
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running Dask scheduler, e.g. tcp://HOST:8786 (default: a local cluster)",
    )
    parser.add_argument(
        "--workers", type=positive_count, metavar="N", help="local cluster: worker processes (default: one per core)"
    )
    parser.add_argument("--resume", action="store_true", help="go on with DIR's sweep: skip the cases already there")
    parser.add_argument("--keep-bags", action="store_true", help="keep every case's bag (default: failed and worst)")
    parser.add_argument("--no-plots", action="store_true", help="skip the report's plots")


def run(args: argparse.Namespace) -> int:
    from loco_offline.progress import SweepStatus
    from loco_sweep.engine import RESULTS, SweepError, run_sweep, scheduler_address
    from loco_sweep.report import write_report
    from loco_sweep.spec import load_spec

    if args.scheduler is not None and args.workers:
        raise SweepError("--workers sizes the local cluster; a --scheduler's cluster has its own workers")
    if args.scheduler is not None:
        scheduler_address(args.scheduler)  # a malformed address: one line, before anything is written
    spec = load_spec(args.spec)
    bar = SweepStatus(f"sweep {spec.name}", args.out / RESULTS)
    try:
        outcome = run_sweep(
            spec,
            args.out,
            scheduler=args.scheduler,
            workers=args.workers,
            resume=args.resume,
            keep_bags=True if args.keep_bags else None,
            progress=bar,
        )
    finally:
        bar.close()
    report = write_report(outcome, plots=not args.no_plots)
    failed = len(outcome.failed)
    lost = len(outcome.rerun_after_lost_worker)
    print(
        f"sweep {spec.name}: {len(spec.cases)} cases, {outcome.ran} run, {outcome.skipped} already done, "
        f"{failed} failed"
        + (f", {lost} rerun after a lost worker" if lost else "")
        + f"; {outcome.wall_s:.0f} s wall"
        + (f" on {outcome.engine}" if outcome.engine else "")
    )
    print(f"wrote {args.out / 'results.jsonl'}, {report}" + ("" if args.no_plots else f", {args.out / 'plots'}/"))
    return 0
