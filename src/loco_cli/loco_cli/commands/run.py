"""``loco run SCENARIO --out DIR [--mode lockstep|realtime] [--replay BAG]``: the ROS 2 node graph."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "run"
HELP = "run a scenario through the ROS 2 node graph (sim, estimator, controller, recorder); write DIR/bag, metrics"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", type=Path, nargs="?", help="scenario file (omit with --replay: the bag's own)")
    parser.add_argument("--out", type=Path, required=True, help="output directory (must not hold a bag already)")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                        help="lockstep: deterministic, equals `loco offline`; realtime: wall-clock PCC timer")
    parser.add_argument("--replay", type=Path, metavar="BAG",
                        help="republish the sensor topics of a recorded bag instead of simulating")
    parser.add_argument("--executor", choices=("events", "single_threaded"), default="events",
                        help="rclpy executor of every node (default: events)")
    parser.add_argument("--compose", choices=("none", "control", "all"), default="none",
                        help="nodes sharing one process (loco_ros.container; same nodes and topics, intra-process "
                             "delivery): none (default), control (estimator + controller), all (with the sim)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")


def run(args: argparse.Namespace) -> int:
    from loco_cli.graph import GraphConfig, run_graph
    from loco_cli.main import CliError
    from loco_cli.report import report_run
    from loco_cli.runs import prepare_out_dir

    if args.replay is None and args.scenario is None:
        raise CliError("a SCENARIO file is needed (or --replay BAG)")
    if args.replay is not None and not args.replay.is_dir():
        raise CliError(f"--replay {args.replay}: no such bag directory")
    if args.scenario is not None:
        from loco_core.scenario import load_scenario

        load_scenario(args.scenario)             # one-line error before any process starts
    bag = prepare_out_dir(args.out)
    result = run_graph(GraphConfig(scenario=args.scenario, out=args.out, mode=args.mode, replay=args.replay,
                                   executor=args.executor, compose=args.compose))
    metrics = report_run(bag, args.out, plots=not args.no_plots)
    sim = result["sim"]
    latency = sim["latency_s"]
    source = f"replay of {args.replay}" if args.replay is not None else args.mode
    if args.compose != "none":
        source += f", composed: {args.compose}"
    line = (f"{metrics['scenario']} ({source}): {sim['periods']} periods in {sim['wall_s']:.1f} s "
            f"({sim['periods_per_s']:.0f} periods/s), graph on ROS domain {result['domain_id']}")
    if args.mode == "realtime":
        line += (f"; deadline misses {sim['deadline_misses']}, fallback periods {sim['fallback_periods']}, "
                 f"latency p50/p99 {1e3 * (latency['p50'] or 0):.2f}/{1e3 * (latency['p99'] or 0):.2f} ms")
    print(line)
    print(f"wrote {bag}, {args.out / 'metrics.json'}; logs in {args.out / 'logs'}")
    return 0
