"""``loco bench TARGET [--out FILE]``: side-by-side speed measurements, printed and written as JSON."""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import time
from pathlib import Path

NAME = "bench"
HELP = (
    "benchmarks: sim (vs scipy RK45), estimator, control (step cost, closed loop), graph (ROS 2 nodes), "
    "hil (PCC emulator and bridge vs a UDP floor), "
    "period (the cost model of one PCC period), sweep (Dask local cluster vs a sequential loop), "
    "realtime (real time in both deployments, lock-step, offline, controller step, against their targets), "
    "cdr (the generated CDR codecs vs rosbags' on a period's messages)"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from loco_bench import TARGETS

    parser.add_argument("target", choices=sorted(TARGETS), help="what to measure")
    parser.add_argument("--out", type=Path, help="JSON file to write (default out/bench/TARGET.json)")
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        help="simulated seconds (default: the whole scenario; graph realtime: 60 s)",
    )
    parser.add_argument("--substeps", type=int, default=1, help="sim: integrator steps per PCC period (default 1)")
    parser.add_argument("--quick", action="store_true", help="a short run for a smoke check, not for numbers")


def run(args: argparse.Namespace) -> int:
    from loco_bench import TARGETS
    from loco_core.errors import LocoError

    module = importlib.import_module(TARGETS[args.target])
    started = time.time()
    result = module.run(args)
    report = {
        "target": args.target,
        "started_unix": started,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "results": result,
    }
    out = args.out or Path("out") / "bench" / f"{args.target}.json"
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=2) + "\n")
    except OSError as error:
        raise LocoError(f"{out}: cannot write: {error.strerror}") from None
    print(json.dumps(result, indent=2))
    print(f"wrote {out}")
    return 0
