"""``loco run SCENARIO --out DIR [--mode lockstep|realtime] [--replay BAG] [--pcc none|emulator|udp://HOST:PORT]``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from loco_cli.commands.paths import output_directory

NAME = "run"
COMPOSE_CHOICES = ("none", "all", "all+recorder")
"""loco_launch.graph.COMPOSITIONS's keys, written out so that `loco --help` does not import the launcher
(test/cli/test_loco_help.py holds them equal)."""
HELP = "run a scenario through the ROS 2 node graph (sim, estimator, controller, recorder); write DIR/bag, metrics"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", type=Path, nargs="?", help="scenario file (omit with --replay: the bag's own)")
    parser.add_argument(
        "--out", type=output_directory, required=True, help="output directory (must not hold a bag already)"
    )
    parser.add_argument(
        "--mode",
        choices=("lockstep", "realtime"),
        default=None,
        help="lockstep (default): deterministic, equals `loco offline`; realtime: wall-clock PCC "
        "timer (always with --pcc)",
    )
    parser.add_argument(
        "--replay", type=Path, metavar="BAG", help="republish the sensor topics of a recorded bag instead of simulating"
    )
    parser.add_argument(
        "--compose",
        choices=COMPOSE_CHOICES,
        default=None,
        help="nodes sharing one process (loco_ros.container; same nodes and topics, intra-process "
        "delivery): none (the default in lock-step), all (the sim or the bridge, estimator and "
        "controller), all+recorder (the whole graph: the default in real time and with --pcc)",
    )
    parser.add_argument(
        "--pcc",
        default="none",
        metavar="none|emulator|udp://HOST:PORT",
        help="what stands in for the PCC: none (default: the sim node), emulator (the PCC "
        "emulator behind the TRDP-format link and the bridge node), or udp://HOST:PORT (a "
        "real PCC: the bridge sends its commands there; no ground truth)",
    )
    parser.add_argument(
        "--plots",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="also draw the PNG plots (default: not; `loco report DIR/bag --out DIR --plots` draws them later)",
    )


def run(args: argparse.Namespace) -> int:
    from loco_launch.graph import REALTIME_COMPOSE, GraphConfig, run_graph
    from loco_cli.main import CliError
    from loco_analysis.report import report
    from loco_offline.runs import prepare_out_dir
    from loco_sim.truth_log import TRUTH_BAG

    if args.replay is None and args.scenario is None:
        raise CliError("a SCENARIO file is needed (or --replay BAG)")
    hil = args.pcc != "none"
    if hil:
        from loco_launch.graph import pcc_endpoint

        if args.pcc != "emulator":
            pcc_endpoint(args.pcc)  # GraphError (one line) for a bad address
        if args.replay is not None:
            raise CliError("--pcc and --replay exclude each other (a replay needs the sim node: --pcc none)")
        if args.mode == "lockstep":
            raise CliError("--pcc runs in real time (the PCC keeps its own clock): drop --mode lockstep")
    mode = args.mode or ("realtime" if hil else "lockstep")
    compose = args.compose or (REALTIME_COMPOSE if mode == "realtime" else "none")
    if args.replay is not None and not args.replay.is_dir():
        raise CliError(f"--replay {args.replay}: no such bag directory")
    if args.scenario is not None:
        from loco_core.scenario import load_scenario

        load_scenario(args.scenario)  # one-line error before any process starts
    if args.replay is None and args.pcc in ("none", "emulator") and (args.out / TRUTH_BAG).exists():
        raise CliError(f"{args.out / TRUTH_BAG}: already exists (choose a new --out directory)")
    bag = prepare_out_dir(args.out)
    result = run_graph(
        GraphConfig(scenario=args.scenario, out=args.out, mode=mode, replay=args.replay, compose=compose, pcc=args.pcc),
        status=True,
    )
    sim = result["sim"]
    source = f"replay of {args.replay}" if args.replay is not None else mode
    if hil:
        source += f", PCC: {args.pcc}"
    if compose != "none":
        source += f", composed: {compose}"
    timing = None
    if "periods_per_s" in sim:
        timing = {"periods_per_s": sim["periods_per_s"]}
        if mode == "realtime":
            timing.update({key: sim.get(key) for key in ("deadline_misses", "fallback_periods", "latency_s")})
    run_report = report(bag, args.out, plots=args.plots, timing=timing, source=f"loco run ({source})")
    metrics = run_report.metrics
    print(run_report.summary.table(), file=sys.stderr)  # stdout keeps the one-line result scripts read
    if args.pcc not in ("none", "emulator"):
        print(
            f"{metrics['scenario']} ({source}): {metrics['periods']} samples recorded over "
            f"{sim['duration_s']:g} s, graph on ROS domain {result['domain_id']}; skipped without ground "
            f"truth: {', '.join(metrics.get('skipped', {})) or 'nothing'}"
        )
        print(f"wrote {bag}, {args.out / 'metrics.json'}, {run_report.path}; logs in {args.out / 'logs'}")
        return 0
    latency = sim["latency_s"]
    line = (
        f"{metrics['scenario']} ({source}): {sim['periods']} periods in {sim['wall_s']:.1f} s "
        f"({sim['periods_per_s']:.0f} periods/s), graph on ROS domain {result['domain_id']}"
    )
    if mode == "realtime":
        line += (
            f"; deadline misses {sim['deadline_misses']}, fallback periods {sim['fallback_periods']}, "
            f"latency p50/p99 {1e3 * (latency['p50'] or 0):.2f}/{1e3 * (latency['p99'] or 0):.2f} ms"
        )
    print(line)
    print(f"wrote {bag}, {args.out / 'metrics.json'}, {run_report.path}; logs in {args.out / 'logs'}")
    return 0
